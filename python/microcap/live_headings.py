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

from typing import List, Optional, Sequence

import numpy as np

from . import _core
from . import qmath
from .frames import measured_motion
from .joint_constraints import turn_about_z, wrap


def _turns(offsets: np.ndarray) -> np.ndarray:
    """(S, 4) float32 Z(-δ): what takes a reading back into the reference's world."""
    return np.ascontiguousarray(turn_about_z(-np.asarray(offsets, np.float64)), np.float32)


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


class LiveWorlds:
    """The forward-only heading estimator (causal_worlds.CausalWorlds) fed from a live source:
    the samples a Source drains, whenever they come, put on a regular grid of `rate_hz` on the
    arrival clock (each sensor's latest sample at each grid instant; an instant is taken once
    `lag_s` has passed, so every sensor's sample for it has arrived), one update per instant.

    sensor_ids[k] is the id of the sensor on segments[k]. The first feed() starts at
    `since_ns`, the start of the held pose, which ends at pose_end_ns; after motion_s of motion
    the estimator calibrates (once, inside that feed: about a second), then follows each
    sensor's drift, one step of a bin's measurement a feed (CausalWorlds.measure). `offsets` (S,) radians, `drift_deg_per_min` (S,), `calibration`, `error`
    are the estimator's, in this object's sensor order."""

    def __init__(self, skeleton, sensor_ids: Sequence[int], segments: Sequence[str],
                 names: Sequence[str], pose: str, since_ns: int, pose_end_ns: int,
                 motion_s: float, rate_hz: float = 100.0, lag_s: float = 0.03):
        from .causal_worlds import CausalWorlds  # heavy: only per-sensor sessions need it
        self.sensor_ids = np.asarray(sensor_ids, np.int64)
        self._column_of = np.full(MAX_SENSOR_IDS, -1, np.int64)     # sensor id -> column
        self._column_of[self.sensor_ids] = np.arange(len(self.sensor_ids))
        self.step_ns = int(round(1e9 / rate_hz))
        self.lag_ns = int(lag_s * 1e9)
        self.next_ns = int(since_ns)
        self.since_ns = int(since_ns)
        count = len(self.sensor_ids)
        self.last = [np.full((count, w), np.nan, np.float32) for w in (4, 3, 3)]
        self._tail: Optional[dict] = None
        self.estimator = CausalWorlds(skeleton, segments, pose, rate_hz=rate_hz, names=names,
                                      pose_window_s=(0.0, (pose_end_ns - since_ns) * 1e-9),
                                      motion_s=motion_s, edges_per_tick=0)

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
    def offsets(self) -> np.ndarray:
        return np.radians(self.estimator.offsets_deg)

    @property
    def drift_deg_per_min(self) -> np.ndarray:
        return self.estimator.drift_deg_per_min

    def feed(self, samples: dict) -> int:
        """Drained columns (Source.drain(), one or several concatenated, in arrival order).
        Returns the grid instants updated. Samples newer than the last instant taken wait for
        the next feed."""
        keys = ("sensor_id", "arrival_ns", "fields", "orientation", "acceleration", "angular_rate")
        if self._tail is not None:
            samples = {k: np.concatenate([self._tail[k], samples[k]]) for k in keys}
        arrival = np.asarray(samples["arrival_ns"], np.int64)
        if not len(arrival):
            return 0
        latest, earliest = int(arrival.max()), int(arrival.min())
        due = np.arange(self.next_ns, latest - self.lag_ns + 1, self.step_ns, dtype=np.int64)
        if not len(due):
            self._tail = {k: samples[k] for k in keys}
            return 0
        # Each sensor's latest sample at each instant, all at once: the samples sorted by
        # (column, arrival), searched for (column, instant) keys.
        ids = np.asarray(samples["sensor_id"], np.int64)
        # np.clip's checks cost more than the two ufuncs on a tick's few hundred samples
        column = self._column_of[np.minimum(np.maximum(ids, 0), MAX_SENSOR_IDS - 1)]
        ours = np.flatnonzero(column >= 0)
        span = max(int(due[-1]), latest) - min(int(due[0]), earliest) + 1
        base = min(int(due[0]), earliest)
        ordered = column[ours] * span + (arrival[ours] - base)
        order = np.argsort(ordered, kind="stable")
        ordered, rows = ordered[order], ours[order]
        count = len(self.sensor_ids)
        wanted = np.arange(count)[None, :] * span + (due[:, None] - base)          # (G, S)
        at = np.searchsorted(ordered, wanted, side="right") - 1
        found = (at >= 0) & (ordered[np.maximum(at, 0)] // span == np.arange(count)[None, :]) \
            if len(ordered) else np.zeros(wanted.shape, bool)
        grid = []
        if len(rows):
            pick = rows[np.maximum(at, 0)]
            taken = {k: np.asarray(samples[k])[pick] for k in ("orientation", "fields", "acceleration",
                                                               "angular_rate")}
            columns = (taken["orientation"], *measured_motion(taken))   # only the samples taken
        else:
            columns = [last[None] for last in self.last]
        for taken, last in zip(columns, self.last):
            out = np.where(found[..., None], taken, last[None]).astype(np.float32, copy=False)
            last[:] = out[-1]
            grid.append(out)
        for g, t in enumerate(due):
            self.estimator.update((t - self.since_ns) * 1e-9, grid[0][g], grid[1][g], grid[2][g],
                                  turned=False)
        self.estimator.measure(1, steps=True)   # one step of a bin's measurement a feed: ticks stay light
        self.next_ns = int(due[-1]) + self.step_ns
        later = arrival > due[-1]
        self._tail = {k: np.asarray(samples[k])[later] for k in keys}
        return len(due)
