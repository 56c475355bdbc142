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

