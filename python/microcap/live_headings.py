# SPDX-License-Identifier: GPL-3.0-or-later
"""Each sensor's own heading in a live session (docs/calibration.md, "Sensors without a shared
north"): sensors without a magnetometer report R_i = Z(δ_i) R̄_i, R̄_i in the reference sensor's
world, so the live solver turns every reading by Z(-δ_i) before the solve. The offsets δ_i come
from the estimator (worlds.py) or from a Reset Headings: the performer holds a known pose for
about a second and each sensor's offset becomes the turn about the vertical that maps its reading,
through its mounting (kept), onto the pose's segment orientation. The reference sensor keeps its
offset, so the performer's facing is the reference's, as before the reset.
"""
from __future__ import annotations

import operator
from typing import List, Optional, Sequence

import numpy as np

from . import _core
from . import qmath
from .frames import measured_motion
from .take import HAS_ACCEL, HAS_RATE
from .joint_constraints import wrap


def _turns(offsets: np.ndarray) -> np.ndarray:
    """(S, 4) float32 Z(-δ): what takes a reading back into the reference's world
    (turn_about_z(-offsets), written out: a live tick makes it)."""
    half = np.asarray(offsets, np.float64) * -0.5
    out = np.zeros(half.shape + (4,), np.float32)
    out[..., 2] = np.sin(half)
    out[..., 3] = np.cos(half)
    return out


def pose_offsets(world_to_hanim: np.ndarray, mountings: np.ndarray, pose_segments: np.ndarray,
                 held: np.ndarray) -> np.ndarray:
    """(S,) radians: per sensor the δ_i whose Z(-δ_i) best turns its held reading onto the pose,
    q_HW Z(-δ_i) q_WS q_SB ≈ q_HB°, i.e. the twist about the sensor world's vertical of
    q_HW* q_HB° q_SB* q_WS* (NaN where a sensor has no held reading). The pose's facing is a
    common turn of every δ_i and cancels against the reference."""
    q_hw = np.asarray(world_to_hanim, np.float64)
    m = qmath.mul(qmath.mul(qmath.mul(qmath.conj(q_hw)[None], np.asarray(pose_segments, np.float64)),
                            qmath.conj(np.asarray(mountings, np.float64))), qmath.conj(held))
    return -2.0 * np.arctan2(m[:, 2], m[:, 3])


class SensorHeadings:
    """Per calibrated sensor, its heading offset δ_i (radians, against the reference sensor's
    world) and the quaternion Z(-δ_i) applied to its readings; with each change, how fast it has
    been drifting (°/min), from the offset it had before and the time between."""

    def __init__(self, names: Sequence[str], reference: int = 0):
        self.names = list(names)
        self.reference = int(reference)
        count = len(self.names)
        self.offsets = np.zeros(count, np.float64)
        self.turns = _turns(self.offsets)
        self.drift_deg_per_min = np.full(count, np.nan)
        self.changed_s: Optional[float] = None     # recording-clock time of the last change
        self.active = False                         # any offset set yet

    def set(self, offsets: np.ndarray, time_s: float, measured_drift: bool = True) -> None:
        """New offsets (S,) radians at time_s; NaN keeps a sensor's old one. With measured_drift
        the change since the previous offsets (which left every sensor aligned then) gives each
        sensor's drift rate."""
        new = np.where(np.isfinite(offsets), wrap(offsets), self.offsets)
        if measured_drift and self.active and self.changed_s is not None and time_s > self.changed_s:
            rate = np.degrees(wrap(new - self.offsets)) * 60.0 / (time_s - self.changed_s)
            self.drift_deg_per_min = np.where(np.isfinite(offsets), rate, self.drift_deg_per_min)
        self.offsets = new
        self.turns = _turns(new)
        self.changed_s = float(time_s)
        self.active = True

    def apply(self, readings: np.ndarray, columns: np.ndarray) -> None:
        """Turns readings[0, columns] (float32, in place) by their sensors' Z(-δ); a NaN reading
        (no sample) stays NaN."""
        if not self.active or not len(columns):
            return
        columns = columns[np.isfinite(readings[0, columns, 3])]
        readings[0, columns] = _core.quat.multiply(self.turns[columns], readings[0, columns])

    def describe(self) -> List[dict]:
        """Per sensor: name, offset_deg, drift_deg_per_min (None until measured), reference."""
        return [{"name": n, "offset_deg": float(np.degrees(o)),
                 "drift_deg_per_min": float(d) if np.isfinite(d) else None,
                 "reference": i == self.reference}
                for i, (n, o, d) in enumerate(zip(self.names, self.offsets, self.drift_deg_per_min))]



MAX_SENSOR_IDS = 256  # sensor ids a source reports: 0..255 (microcap.Source's kMaxSensors)
GRID_WAIT_NS = 25_000_000   # feeds closer than this alternate the grid and a measurement step
_arrival = operator.itemgetter(0)


class LiveWorlds:
    """The forward-only heading estimator (causal_worlds.CausalWorlds) fed from a live source:
    the samples a Source drains, whenever they come, put on a regular grid of `rate_hz` on the
    arrival clock (each sensor's latest sample at each grid instant; an instant is taken once
    `lag_s` has passed, so every sensor's sample for it has arrived), one update per instant.

    sensor_ids[k] is the id of the sensor on segments[k]. The first feed() starts at
    `since_ns`, the start of the held pose, which ends at pose_end_ns; after motion_s of motion
    the estimator calibrates (once, inside that feed: about a second), then follows each
    sensor's drift, one step of a bin's measurement a feed (CausalWorlds.measure), on feeds
    apart from the grid's while they come often enough (feed()). `offsets` (S,) radians,
    `drift_deg_per_min` (S,), `calibration`, `error` are the estimator's, in this object's sensor
    order. reference=True: the grid made by numpy (grid_reference), a step in every feed and the
    estimator's pure-Python reference steps (CausalWorlds(reference=True)), as before the lean
    grid; the tests and the bench compare against it."""

    def __init__(self, skeleton, sensor_ids: Sequence[int], segments: Sequence[str],
                 names: Sequence[str], pose: str, since_ns: int, pose_end_ns: int,
                 motion_s: float, rate_hz: float = 100.0, lag_s: float = 0.03,
                 reference: bool = False):
        from .causal_worlds import CausalWorlds  # heavy: only per-sensor sessions need it
        self.sensor_ids = np.asarray(sensor_ids, np.int64)
        self._column_of = np.full(MAX_SENSOR_IDS, -1, np.int64)     # sensor id -> column
        self._column_of[self.sensor_ids] = np.arange(len(self.sensor_ids))
        self.step_ns = int(round(1e9 / rate_hz))
        self.lag_ns = int(lag_s * 1e9)
        self.next_ns = int(since_ns)
        self.since_ns = int(since_ns)
        count = len(self.sensor_ids)
        nan = float("nan")
        self._last = [[[nan] * w for _ in range(count)] for w in (4, 3, 3)]  # per sensor its latest
        self._waiting: list = []        # samples not yet on the grid: (arrival, column, o, a, r)
        self._latest_ns = int(since_ns)   # the latest arrival taken
        self._step_waits = False         # the last feed did the grid alone: the next does a step
        self._drained: List[dict] = []   # drained columns a step's feed kept for the grid's
        self._newest_ns = int(since_ns)  # the newest arrival fed
        self._column_list = self._column_of.tolist()
        self._nan3 = [nan] * 3
        self.reference = reference
        self.estimator = CausalWorlds(skeleton, segments, pose, rate_hz=rate_hz, names=names,
                                      pose_window_s=(0.0, (pose_end_ns - since_ns) * 1e-9),
                                      motion_s=motion_s, edges_per_tick=0, reference=reference)

    @property
    def calibrated(self) -> bool:
        return self.estimator.calibrated

    @property
    def error(self) -> str:
        return self.estimator.error

    @property
    def calibration(self):
        return self.estimator.calibration

    @property
    def changes(self) -> tuple:
        """Changes with each feed that did the grid (and with the calibration): a caller that
        reads offsets and drift_deg_per_min then sees a step's measurement a feed later, never
        on a step's own feed, which stays light."""
        return self.next_ns, self.estimator.calibrated

    @property
    def offsets(self) -> np.ndarray:
        return self.estimator.offsets_rad

    @property
    def drift_deg_per_min(self) -> np.ndarray:
        return self.estimator.drift_deg_per_min

    def feed(self, samples: dict) -> int:
        """Drained columns (Source.drain(), one or several concatenated, in arrival order; numpy
        arrays). Returns the grid instants updated. Samples newer than the last instant taken
        wait for the next feed. A feed does the grid's instants or one step of a bin's
        measurement, not both, while a step is due and feeds come less than GRID_WAIT_NS
        apart (on the arrival clock): at 60 ticks a second the two alternate (a step's feed only
        keeps the samples for the next), at 30 or fewer each feed does both. A tick stays
        light."""
        estimator = self.estimator
        if self.reference:      # as before: the grid and a step in every feed
            self._take_reference(samples)
            due, grid = self.grid()
            for g, t in enumerate(due):
                estimator.update((t - self.since_ns) * 1e-9, grid[0][g], grid[1][g], grid[2][g], turned=False)
            estimator.measure(1, steps=True)
            return len(due)
        arrival = samples["arrival_ns"]
        before = self._newest_ns
        if len(arrival):
            self._drained.append(samples)
            self._newest_ns = max(self._newest_ns, int(arrival[-1]))
        often = self._newest_ns - before < GRID_WAIT_NS     # feeds come close enough to alternate
        if self._step_waits and often and estimator.steps_due:
            self._step_waits = False    # the last feed did the grid alone: this one a step alone
            estimator.measure(1, steps=True)
            return 0
        for drained in self._drained:
            self._take(drained)
        self._drained.clear()
        due, grid = self.grid()
        for g, t in enumerate(due):
            estimator.update((t - self.since_ns) * 1e-9, grid[0][g], grid[1][g], grid[2][g], turned=False)
        self._step_waits = often and estimator.steps_due
        if not self._step_waits:
            estimator.measure(1, steps=True)
        return len(due)

    def _take(self, samples: dict) -> None:
        """The drained samples of this object's sensors onto the waiting list, as plain tuples
        (arrival, column, orientation, acceleration, angular rate; NaN where the sample's fields
        say it carries none, frames.measured_motion): a tick brings a few dozen, for which a
        loop over lists costs far less than numpy's calls (inside Blender's tick, with cold
        caches, each costs several microseconds)."""
        arrival = samples["arrival_ns"].tolist()
        if not arrival:
            return
        column_of, nan3, waiting = self._column_list, self._nan3, self._waiting
        ordered = not waiting or arrival[0] >= waiting[-1][0]
        for sensor, t, fields, q, acc, rate in zip(
                samples["sensor_id"].tolist(), arrival, samples["fields"].tolist(),
                samples["orientation"].tolist(), samples["acceleration"].tolist(),
                samples["angular_rate"].tolist()):
            column = column_of[sensor] if 0 <= sensor < MAX_SENSOR_IDS else -1
            if column >= 0:
                waiting.append((t, column, q, acc if fields & HAS_ACCEL else nan3,
                                rate if fields & HAS_RATE else nan3))
        self._ordered(ordered, arrival)

    def _take_reference(self, samples: dict) -> None:
        """_take made with numpy (frames.measured_motion, the columns looked up at once)."""
        ids = np.asarray(samples["sensor_id"], np.int64)
        if not len(ids):
            return
        column = self._column_of[np.clip(ids, 0, MAX_SENSOR_IDS - 1)]
        column[(ids < 0) | (ids >= MAX_SENSOR_IDS)] = -1
        acc, rate = measured_motion(samples)
        arrival = np.asarray(samples["arrival_ns"], np.int64)
        ours = np.flatnonzero(column >= 0)
        ordered = not self._waiting or int(arrival[0]) >= self._waiting[-1][0]
        self._waiting.extend(zip(arrival[ours].tolist(), column[ours].tolist(),
                                 np.asarray(samples["orientation"])[ours].tolist(), acc[ours].tolist(),
                                 rate[ours].tolist()))
        self._ordered(ordered, arrival.tolist())

    def _ordered(self, ordered: bool, arrival: list) -> None:
        if not ordered or any(a > b for a, b in zip(arrival, arrival[1:])):
            self._waiting.sort(key=_arrival)    # stable: of two at one instant, the later drained wins
        self._latest_ns = max(self._latest_ns, max(arrival))

    def grid(self):
        """The grid instants due (list of ns) and, per instant, each sensor's latest
        orientation, acceleration and rate at it ((G, S, 4), (G, S, 3), (G, S, 3) float32; a
        sensor with none yet: NaN), from the samples waiting (those later than the last instant
        wait on). The reference is grid_reference (the same, vectorised with numpy)."""
        if self.reference:
            return self.grid_reference()
        due = range(self.next_ns, self._latest_ns - self.lag_ns + 1, self.step_ns)
        if not len(due):
            return [], None
        waiting, (last_o, last_a, last_r) = self._waiting, self._last
        rows, used = ([], [], []), 0
        for t in due:
            while used < len(waiting) and waiting[used][0] <= t:
                _, c, last_o[c], last_a[c], last_r[c] = waiting[used]
                used += 1
            rows[0].append(list(last_o))
            rows[1].append(list(last_a))
            rows[2].append(list(last_r))
        del waiting[:used]
        self.next_ns = due[-1] + self.step_ns
        return list(due), [np.array(r, np.float32) for r in rows]

    def grid_reference(self):
        """grid() as numpy makes it for all the waiting samples at once: sorted by (column,
        arrival), searched for (column, instant) keys (the tests compare the two)."""
        due = np.arange(self.next_ns, self._latest_ns - self.lag_ns + 1, self.step_ns, dtype=np.int64)
        if not len(due):
            return [], None
        waiting, count = self._waiting, len(self.sensor_ids)
        arrival = np.array([w[0] for w in waiting], np.int64).reshape(-1)
        column = np.array([w[1] for w in waiting], np.int64).reshape(-1)
        values = [np.array([w[k] for w in waiting], np.float32).reshape(-1, width)
                  for k, width in ((2, 4), (3, 3), (4, 3))]
        last = [np.array(v, np.float32).reshape(count, -1) for v in self._last]
        base = min(int(due[0]), int(arrival.min())) if len(arrival) else int(due[0])
        span = max(int(due[-1]), int(arrival.max()) if len(arrival) else 0) - base + 1
        ordered = column * span + (arrival - base)
        order = np.argsort(ordered, kind="stable")
        ordered = ordered[order]
        wanted = np.arange(count)[None, :] * span + (due[:, None] - base)          # (G, S)
        at = np.searchsorted(ordered, wanted, side="right") - 1
        found = (at >= 0) & (ordered[np.maximum(at, 0)] // span == np.arange(count)[None, :]) \
            if len(ordered) else np.zeros(wanted.shape, bool)
        pick = order[np.maximum(at, 0)] if len(ordered) else None
        grid = []
        for k, (value, old) in enumerate(zip(values, last)):
            out = np.where(found[..., None], value[pick], old[None]) if pick is not None else \
                np.repeat(old[None], len(due), 0)
            self._last[k] = out[-1].tolist()
            grid.append(out.astype(np.float32))
        used = int(np.sum(arrival <= due[-1]))
        del waiting[:used]
        self.next_ns = int(due[-1]) + self.step_ns
        return due.tolist(), grid
