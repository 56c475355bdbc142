# SPDX-License-Identifier: GPL-3.0-or-later
"""Each sensor's own heading, forward only, for a live session (docs/calibration.md, "Sensors
without a shared north"): the same model as worlds.estimate_worlds, fed one frame at a time and
never looking ahead. Headings at calibration come from the pose and the first motion_s seconds
of motion after it (worlds.headings_at_calibration on what was buffered, once); from then on
each edge's drift is followed by the Kalman filter forward alone (drift.py's model and
measurements, no RTS pass), one measurement per BIN_S of motion, extrapolated at its rate
between them.

    live = CausalWorlds(skeleton, segments, "tpose", rate_hz=100.0)
    for t, readings, accelerations, rates in stream:         # one frame per tick
        corrected = live.update(t, readings, accelerations, rates)
        # corrected: (S, 4) x, y, z, w readings in the reference sensor's world (the input,
        # unchanged, until live.calibrated); live.calibration: the mountings from the pose on
        # the turned readings (solver.LiveSolver's input), None before.

API
- CausalWorlds(skeleton, segments, pose="tpose", rate_hz=100.0, names=None, pose_window_s=None,
  motion_s=calibration_headings.CAL_SECONDS (30 s), heading_deg=None, edges_per_tick=1,
  auto_calibrate=True, reference=False)
  segments: the sensors' H-Anim segments, one per column of the readings (every one assigned);
  pose_window_s: (start, end) seconds, on update's clock from the first frame, of the held pose
  (None: the stillest second of the first 10 s, as offline); rate_hz: the rate frames come at.
- update(time_s, readings, accelerations=None, angular_rates=None, turned=True) -> (S, 4) float32
  (None with turned=False, for a caller that turns the readings by offsets_deg itself).
  readings (S, 4) x, y, z, w in each sensor's own world (NaN rows: no sample); accelerations,
  angular_rates (S, 3) in the sensor frame (m/s², rad/s) or None. A frame costs a few numpy
  operations; the one-off calibration fit runs inside the update that completes the buffer
  (about a second: call calibrate_now() from a worker thread instead, with auto_calibrate=False,
  to keep it off the tick); each bin's drift measurement is spread over the following ticks,
  edges_per_tick edges at a time; with edges_per_tick=0 the caller paces it with
  measure(count, steps=True), one step a call: the bin's inputs, then every sensor's joint-centre
  terms at once (the world orientations, TERMS_STEPS shares of the frames in closed form, the
  low-pass at the measured rows alone: joint_accel.frame_terms, lowpass_at), then one edge a
  step (joint_accel.edge_measurement), about 30 steps a bin of 120 ticks at 60 ticks a second
  (steps_due: a bin has steps left). Measured by bench/bench_live_heading.py through
  live_headings.LiveWorlds (17 sensors, 100 Hz, 60 ticks a second, CPU time per tick, the
  machine loaded): p99 0.59 ms against 2.25 ms on the reference path in the same run (median
  0.18 / 0.33 ms); the calibration fit 2-8 s. A bin whose steps are not all done when the next
  is due is finished then.
- reference=True: the pure-Python steps this replaced (each edge's joint-centre terms for its two
  sensors over the whole bin, drift.bin_measurements with a joint_accel.EdgeAccel), which the
  tests and the bench compare against.
- calibrated (bool), calibration (calibration.Calibration or None), error (str: why calibration
  was refused, the reason worlds.headings_at_calibration gave, or ""), offsets_deg (S,) each
  sensor's current heading correction against the reference, drift_deg_per_min (S,) its
  filtered drift rate, sigma_deg (S,) the filter's 1 sigma, sensors (List[worlds.SensorWorld]:
  the calibration's report per sensor, its heading and sigma; the live drift is
  drift_deg_per_min), offsets_rad (offsets_deg in radians), ready_to_calibrate (bool: enough is buffered for calibrate_now(), with
  auto_calibrate=False), reset(): start again (buffer, calibration and filter).
- run(frames) -> (F, S, 4): update over a whole Frames, frame by frame (the tests and the bench
  run the live path this way).
"""
from __future__ import annotations

import statistics
from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np

from . import drift, qmath
from .calibration import find_still_window
from .calibration_headings import CAL_FRAMES, CAL_SECONDS, motion_after
from .frames import Frames
from .joint_accel import (LOWPASS_FRAMES, EdgeAccel, centre_terms, edge_measurement, frame_terms,
                          lowpass_at)
from .joint_constraints import CORR_S, turn_about_z
from .worlds import (calibrated_orientations, headings_at_calibration, pose_components,
                     sensor_reports)

SEARCH_S = 10.0        # the held pose is looked for in the first this many seconds
CORRELATED = max(CORR_S * drift.SUB_HZ, 1.0)   # joint-centre frames correlated over this many



TERMS_STEPS = 10       # the steps a bin's per-frame joint-centre terms are made in


@dataclass
class _BinTerms:
    """A bin's inputs to the joint-centre terms, and the terms as they are made: every sensor's
    at once (a sensor serves up to four edges): the world orientations, then per frame in
    TERMS_STEPS steps of frames, then low-passed at the measured rows alone (b, then A), each a
    step of its own before the first edge's."""
    readings: np.ndarray  # (F, S, 4) float32 each sensor's, in its own world
    to_hanim: np.ndarray  # (S, 4) q_HW Z(-δ_i): each sensor's world into H-Anim's
    acc: np.ndarray     # (F, S, 3)
    rate: np.ndarray    # (F, S, 3)
    rows: np.ndarray    # the frames measured
    world: Optional[np.ndarray] = None     # (F, S, 4) sensors' world orientations (first step)
    frame_a: Optional[np.ndarray] = None   # (F, S, 3, 3) joint_accel.frame_terms' A, made so far
    frame_b: Optional[np.ndarray] = None   # (F, S, 3)
    made: int = 0                          # frames of frame_a, frame_b made
    a: Optional[np.ndarray] = None         # (R, S, 3, 3) centre_terms' A at the rows
    b: Optional[np.ndarray] = None         # (R, S, 3)
    valid: Optional[np.ndarray] = None     # (R, S) every term of a sensor's row finite
    weight: float = 1.0                    # each row's weight: its spacing against CORR_S

    def step(self, dt: float) -> None:
        """The next step of the terms: the world orientations, a share of the frames, or the
        low-pass once all are made."""
        if self.world is None:
            self.world = qmath.mul(self.to_hanim[None], self.readings.astype(np.float64))
            return
        count = len(self.world)
        if self.frame_a is None:
            self.frame_a = np.empty(self.world.shape[:2] + (3, 3))
            self.frame_b = np.empty(self.world.shape[:2] + (3,))
        if self.made < count:
            end = min(count, self.made + -(-count // TERMS_STEPS))
            part = slice(self.made, end)
            self.frame_a[part], self.frame_b[part] = frame_terms(self.world, self.acc, self.rate, dt, part)
            self.made = end
            return
        if self.b is None:   # the low-pass in two steps, b's (the lighter) first
            self.b = lowpass_at(self.frame_b, self.rows)
            return
        a = lowpass_at(self.frame_a, self.rows)
        self.valid = np.isfinite(a).all(axis=(2, 3)) & np.isfinite(self.b).all(axis=2)
        self.a = a
        self.frame_a = self.frame_b = self.world = self.readings = None


def _segment_matrices(calibration, segments: Sequence[str], relative: np.ndarray):
    """(columns, (S, 4, 4)): calibrated_orientations of readings turned by Z(-relative) as one
    matrix per calibrated sensor, q_HW Z(-δ_i) R q_SB,i = R @ M_i for row quaternions R of the
    reading column columns[i] (the product chain of _queue's reference, made once)."""
    index = {seg: i for i, seg in enumerate(segments)}
    columns = [index[s.segment] for s in calibration.sensors]
    turns = turn_about_z(-np.asarray(relative, np.float64))[columns]
    left = qmath.mul(np.asarray(calibration.world_to_hanim, np.float64), turns)
    mountings = np.asarray(calibration.mountings, np.float64)
    matrices = np.stack([qmath.left_matrix(left[i]) @ qmath.right_matrix(mountings[i])
                         for i in range(len(columns))])
    return columns, matrices


class CausalWorlds:
    """Per-sensor headings, forward only (module docstring for the API)."""

    def __init__(self, skeleton, segments: Sequence[str], pose: str = "tpose", rate_hz: float = 100.0,
                 names: Optional[Sequence[str]] = None, pose_window_s: Optional[tuple] = None,
                 motion_s: float = CAL_SECONDS, heading_deg: Optional[float] = None,
                 edges_per_tick: int = 1, auto_calibrate: bool = True, reference: bool = False):
        self.skeleton, self.pose = skeleton, pose
        self.segments = list(segments)
        self.names = list(names) if names is not None else [f"sensor {i}" for i in range(len(segments))]
        self.rate_hz = float(rate_hz)
        self.pose_window_s, self.motion_s, self.heading_deg = pose_window_s, motion_s, heading_deg
        self.edges_per_tick = max(0, int(edges_per_tick))
        self.auto_calibrate = auto_calibrate
        self.reference = reference
        self._nan3 = np.full((len(self.segments), 3), np.nan, np.float32)
        self.reset()

    def reset(self) -> None:
        self.calibrated, self.calibration, self.error, self.sensors = False, None, "", []
        self._buffer: List[tuple] = []
        self._t0: Optional[float] = None
        self._last_t = 0.0
        self._window_found: Optional[tuple] = None
        self._window_searched = False
        self._relative = np.zeros(len(self.segments))
        self._edges: list = []
        self._state = None
        self._drift_of = None   # the state drift_deg_per_min was made from (and _drift it)
        self._recent: Optional[list] = None   # times, readings, acc, rates of the bin being filled
        self._recent_n = 0                     # (+ the frames before it its low-pass reaches)
        self._pending: List[tuple] = []    # (edge index, measurement inputs) still to measure
        self._due_bin: Optional[tuple] = None   # a finished bin's frames, its inputs not yet made
        self._bin_start = 0.0

    # ------------------------------------------------------------------------------------------

    @property
    def offsets_deg(self) -> np.ndarray:
        return np.degrees(self._offsets(self._last_t if self.calibrated else 0.0))

    @property
    def offsets_rad(self) -> np.ndarray:
        """offsets_deg in radians (what a live tick reads)."""
        return self._offsets(self._last_t if self.calibrated else 0.0)

    @property
    def drift_deg_per_min(self) -> np.ndarray:
        if not self.calibrated:
            return np.zeros(len(self.segments))
        if self._drift_of is not self._state:    # it changes only with a measurement
            self._drift_of = self._state
            self._drift = np.degrees(drift.sensor_drift(self._edges, self._state[0][:, 1], len(self.segments),
                                                        self._paths)) * 60.0
        return self._drift.copy()

    @property
    def sigma_deg(self) -> np.ndarray:
        if not self.calibrated:
            return np.full(len(self.segments), np.inf)
        variance = drift.sensor_drift(self._edges, self._state[1][:, 0, 0], len(self.segments), self._paths)
        return np.degrees(np.sqrt(np.maximum(variance, 0.0)))

    @property
    def steps_due(self) -> bool:
        """A bin's measurement has steps left (measure())."""
        return bool(self._pending) or self._due_bin is not None

    @property
    def ready_to_calibrate(self) -> bool:
        return not self.calibrated and not self.error and bool(self._buffer) and self._ready()

    def _offsets(self, t: float) -> np.ndarray:
        if not self.calibrated:
            return np.zeros(len(self.segments))
        x, _ = self._state
        edge = x[:, 0] + x[:, 1] * (t - self._state_t)
        return self._relative + drift.sensor_drift(self._edges, edge, len(self.segments), self._paths)

    def update(self, time_s: float, readings, accelerations=None, angular_rates=None,
               turned: bool = True) -> Optional[np.ndarray]:
        readings = np.asarray(readings, np.float32).reshape(len(self.segments), 4)
        nan3 = self._nan3   # never written to: _push copies
        acc = nan3 if accelerations is None else np.asarray(accelerations, np.float32).reshape(-1, 3)
        rate = nan3 if angular_rates is None else np.asarray(angular_rates, np.float32).reshape(-1, 3)
        if self._t0 is None:
            self._t0 = float(time_s)
        t = float(time_s) - self._t0
        self._last_t = t
        if not self.calibrated:
            if not self.error:
                self._buffer.append((t, readings, acc, rate))
                if self.auto_calibrate and self._ready():
                    self.calibrate_now()
            return readings
        out = None   # turned=False: a caller that applies offsets_deg itself (live_headings.LiveWorlds)
        if turned:
            out = qmath.mul(turn_about_z(-self._offsets(t)), readings.astype(np.float64)).astype(np.float32)
        self._track(t, readings, acc, rate)
        return out

    def run(self, frames: Frames) -> np.ndarray:
        """update over every frame of `frames` (its sensors in this object's order): (F, S, 4)."""
        out = np.empty_like(frames.readings)
        acc, rate = frames.accelerations, frames.angular_rates
        for f, t in enumerate(frames.times):
            out[f] = self.update(t, frames.readings[f], None if acc is None else acc[f],
                                 None if rate is None else rate[f])
        return out

    # ------------------------------------------------------------------------------------------
    # Calibration: once, on the buffered frames

    def _window(self, times: np.ndarray) -> Optional[tuple]:
        if self.pose_window_s is not None:
            first, end = (int(np.searchsorted(times, s)) for s in self.pose_window_s)
            return (first, end) if end > first else None
        if times[-1] < SEARCH_S:
            return None
        return find_still_window(self._frames(), search_s=SEARCH_S)

    def _ready(self) -> bool:
        t = self._buffer[-1][0]
        if t < (self.pose_window_s[1] if self.pose_window_s is not None else SEARCH_S):
            return False
        if not self._window_searched:
            self._window_searched = True
            try:
                self._window_found = self._window(np.array([b[0] for b in self._buffer]))
            except ValueError as exc:     # no window where every sensor reads: say so, go on
                self.error, self._buffer = f"no calibration pose found: {exc}", []
                return False
            if self._window_found is None:
                self.error, self._buffer = "no calibration pose in the frames given", []
        if self._window_found is None:
            return False
        end = self._buffer[self._window_found[1] - 1][0]
        return t >= end + self.motion_s

    def _frames(self) -> Frames:
        buffer = list(self._buffer)   # a snapshot: update() may append meanwhile (a worker thread)
        times = np.array([b[0] for b in buffer])
        stack = [np.stack([b[k] for b in buffer]) for k in (1, 2, 3)]
        has_imu = bool(np.isfinite(stack[1]).any())
        count = len(self.segments)
        return Frames(times, stack[0], list(self.names), list(self.segments), list(range(count)), [],
                      0.0, [], [True] * count, stack[1] if has_imu else None,
                      stack[2] if has_imu else None)

    def calibrate_now(self) -> bool:
        """Stage one on what has been buffered (the pose and the motion after it); True when the
        headings were found. On refusal `error` says why, the buffer is dropped and nothing more
        is buffered until reset(). Safe to run in a worker thread while update() goes on (frames
        that arrive meanwhile pass through unturned and are not measured)."""
        frames = self._frames()
        window = self._window_found or self._window(frames.times)
        if window is None:
            self.error = "no calibration pose in the frames buffered so far"
            return False
        try:
            found = headings_at_calibration(self.skeleton, frames, self.pose, window, self.heading_deg)
        except ValueError as exc:
            self.error, self._buffer = str(exc), []
            return False
        stage = found.stage
        self._relative, self._edges, self._scales = found.relative, stage.edges, stage.scales
        self._paths = drift.path_matrix(self._edges, len(self.segments))
        self.calibration = found.calibration
        self._to_segments = _segment_matrices(self.calibration, self.segments, self._relative)
        self._turn = turn_about_z(-self._relative)     # constant from here on: made once
        self._to_hanim = qmath.mul(np.asarray(self.calibration.world_to_hanim, np.float64)[None], self._turn)
        orientations = calibrated_orientations(self.calibration, found.turned)
        self._pose = pose_components(self._edges, orientations, window)
        rows, _ = motion_after(frames, window, CAL_SECONDS, CAL_FRAMES)
        self._twist_centres = drift.twist_centres_at(self._edges, orientations, rows)
        self._levers = stage.levers
        self._state = drift.initial_state(len(self._edges), np.array([stage.sigma[e.child] for e in self._edges]))
        self._state_t = float(frames.times[(window[0] + window[1]) // 2])
        self.sensors = sensor_reports(self.skeleton, frames, found, np.zeros(len(self.segments)),
                                      np.zeros(len(self.segments)))
        self._step = max(1, int(round(self.rate_hz / drift.SUB_HZ)))
        self._bin_start = float(frames.times[-1])
        self._buffer = []
        self.calibrated = True
        return True

    # ------------------------------------------------------------------------------------------
    # Drift: one measurement per bin, spread over the ticks after it

    def measure(self, count: int, steps: bool = False) -> int:
        """Measures up to `count` edges of the last bin (update() does edges_per_tick of them
        itself; with edges_per_tick=0 the caller paces them). With steps, `count` is in steps:
        the bin's inputs, each step of the joint-centre terms (_BinTerms.step) and each edge's
        measurement are one step each. Returns how many edges are still due."""
        for _ in range(count):
            if self._due_bin is not None:   # the bin's inputs first (a step of their own)
                self._queue(*self._due_bin)
                self._due_bin = None
                if steps:
                    continue
            if not self._pending:
                break
            terms = self._pending[-1][2]
            if steps and not self.reference and isinstance(terms, _BinTerms) and terms.a is None:
                terms.step(1.0 / self.rate_hz)
                continue
            self._measure(*self._pending.pop())
        return len(self._pending)

    def _edge_terms(self, k, terms: _BinTerms):
        """Edge k's joint-centre terms at the bin's rows, for its two sensors (A, b per side), and
        the rows where both have every term."""
        while terms.a is None:
            terms.step(1.0 / self.rate_hz)
        e = self._edges[k]
        return (terms.a[:, e.parent], terms.b[:, e.parent], terms.a[:, e.child], terms.b[:, e.child],
                terms.valid[:, e.parent] & terms.valid[:, e.child])

    def _track(self, t, readings, acc, rate) -> None:
        if self._pending or self._due_bin is not None:
            self.measure(self.edges_per_tick)
        self._push(t, readings, acc, rate)
        if t - self._bin_start < drift.BIN_S:
            return
        if self._pending or self._due_bin is not None:
            # the last bin still has steps (a caller pacing too few a bin): all of them now,
            # rather than lose its measurements
            self.measure(len(self._edges) + 1)
        history = 2 * LOWPASS_FRAMES + 2
        n = self._recent_n
        times = self._recent[0][:n].copy()
        columns = [c[:n].copy() for c in self._recent[1:]]
        rows = np.flatnonzero(times >= self._bin_start)[::self._step]
        keep = min(history, n)
        for c in self._recent:
            c[:keep] = c[n - keep:n]
        self._recent_n = keep
        self._bin_start = t
        self._pending, self._due_bin = [], (times, columns, rows)   # made by the next measure()

    def _push(self, t, readings, acc, rate) -> None:
        """One frame onto the bin being filled (arrays that grow when a bin outruns them)."""
        n = self._recent_n
        if self._recent is None or n == len(self._recent[0]):
            size = max(16, 2 * n, int(drift.BIN_S * self.rate_hz * 1.25) + 4 * LOWPASS_FRAMES)
            count = len(self.segments)
            grown = [np.empty(size), np.empty((size, count, 4), np.float32),
                     np.empty((size, count, 3), np.float32), np.empty((size, count, 3), np.float32)]
            if self._recent is not None:
                for new, old in zip(grown, self._recent):
                    new[:n] = old[:n]
            self._recent = grown
        for column, value in zip(self._recent, (t, readings, acc, rate)):
            column[n] = value
        self._recent_n = n + 1

    def _queue(self, times, columns, rows) -> None:
        """The bin's inputs from its frames: calibrated orientations (and joint-centre terms'
        inputs) at `rows`."""
        readings, acc, rate = columns
        turn = self._turn
        if self.reference:   # each sensor's turn, then calibrated_orientations
            turned = qmath.mul(turn[None], readings[rows].astype(np.float64))
            view = Frames(times[rows], turned.astype(np.float32), list(self.names), list(self.segments))
            orientations = calibrated_orientations(self.calibration, view)
        else:                # the same product chain, one 4x4 matrix a sensor (_segment_matrices)
            columns, matrices = self._to_segments
            orientations = np.einsum("fsj,sji->fsi", readings[rows][:, columns].astype(np.float64), matrices)
        terms = None
        if any(lever is not None for lever in self._levers) and np.isfinite(acc).any():
            # The joint-centre terms are made in a step of their own (measure()), for every
            # sensor at once: the work is spread over the ticks with the measurements.
            # every edge's rows alike: their spacing once a bin, not an edge (statistics.median:
            # numpy's costs more on a few dozen)
            spacing = np.diff(times[rows]).tolist()
            terms = _BinTerms(readings, self._to_hanim, acc, rate, rows,
                              weight=min(statistics.median(spacing) / CORR_S, 1.0) if spacing else 1.0)
        centre = float(times[rows].mean())
        self._pending = [(k, orientations, terms, times[rows], centre)
                         for k in range(len(self._edges)) if self._edges[k].constrained]

    def _measure(self, k, orientations, terms, times, centre) -> None:
        e = self._edges[k]
        x, p = self._state
        predicted = x[k, 0] + x[k, 1] * (centre - self._state_t)
        accel, measured = None, None
        if terms is not None and self._levers[k] is not None:
            if self.reference:
                a_p, b_p, a_c, b_c = self._reference_terms(k, terms)
                accel = [EdgeAccel(a_p, b_p, a_c, b_c, self._levers[k], correlated=CORRELATED)]
            else:
                both = np.isfinite(orientations[:, e.parent, 0]) & np.isfinite(orientations[:, e.child, 0])
                if not both.any():
                    measured = (0.0, 0.0)
                else:
                    *sides, valid = self._edge_terms(k, terms)
                    measured = edge_measurement(*sides, self._levers[k], predicted, terms.weight, CORRELATED,
                                                valid=valid)
        if measured is None:   # the reference, and the edges measured by their orientations
            bins = drift.bin_measurements([e], [self._scales[k]], orientations, [self._pose[k]], times,
                                          np.full((len(times), 1), predicted), bin_s=2 * drift.BIN_S + 1,
                                          accel=accel, twist_centres=self._twist_centres[k:k + 1])
            measured = (bins.z[0, 0], bins.information[0, 0])
        # Each edge keeps its own time: bring them all to it (the state is per edge), then update
        # this one.
        x, p = drift.predict(x, p, centre - self._state_t)
        xk, pk = drift.update(x[k:k + 1], p[k:k + 1], np.array([measured[0]]), np.array([measured[1]]))
        x[k], p[k] = xk[0], pk[0]
        self._state, self._state_t = (x, p), centre

    def _reference_terms(self, k, terms: _BinTerms):
        """Edge k's joint-centre terms as the reference makes them: centre_terms for its two
        sensors over the whole bin, then its rows."""
        e = self._edges[k]
        pair = [e.parent, e.child]
        if terms.world is None:
            terms.step(1.0 / self.rate_hz)
        a, b = centre_terms(terms.world[:, pair], terms.acc[:, pair], terms.rate[:, pair], 1.0 / self.rate_hz)
        rows = terms.rows
        return (a[rows, 0], b[rows, 0], a[rows, 1], b[rows, 1])
