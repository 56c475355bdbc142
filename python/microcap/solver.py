# SPDX-License-Identifier: GPL-3.0-or-later
"""From sensor orientations to a solved H-Anim pose (paper section 2.2; docs/calibration.md): a
whole take at once with solve(), or one frame at a time with LiveSolver, which carries what the
next frame needs (the held pose, the world alignment, the mountings, foot contact).

    frames = frames_from_take(read_take("walk.mctake"))       # frames.py: one clock
    cal = calibrate(skeleton, frames, pose="tpose")           # calibration.py: mountings, heading
    solved = solve(skeleton, cal, frames)                     # (F, J) rotations and positions
    missing = solved["flags"] & SolveFlags.SENSOR_MISSING     # per frame

    live = LiveSolver(skeleton, root_motion=True)             # a live session's tick
    live.calibrate(frames_of_the_held_pose, "tpose")
    pose = live.solve(sensor_ids, orientations, fresh)        # the latest reading of each sensor

Composition order (docs/conventions.md): q_HB = q_HW q_WS q_SB. q_HW turns the sensors' common
Z-up world into H-Anim's Y-up frame and holds the performer's heading; q_SB is each sensor's
mounting offset. Quaternions are numpy float32 (..., 4) x, y, z, w.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from . import _core
from . import qmath
from .calibration import Calibration, calibrate
from .frames import Frames
from .calibration_headings import mean_rotation
from .joint_constraints import sensor_joints, wrap
from .live_headings import MAX_SENSOR_IDS, LiveWorlds, SensorHeadings, pose_offsets
from .root_motion import FootContact


class SolveFlags(enum.IntFlag):
    """What happened in a solved frame (solve()["flags"], Motion.flags, LivePose.flags); the
    native solver's values, so `flags & SolveFlags.LIMITED` works on its uint32 arrays."""
    NONE = 0
    SENSOR_MISSING = int(_core.SOLVE_SENSOR_MISSING)  # a sensor had no sample: its joint held
    LIMITED = int(_core.SOLVE_LIMITED)                # a segment left > 10 deg off by the limits
    NO_ROOT = int(_core.SOLVE_NO_ROOT)                # nothing sensed the root: it held


def solve(skeleton, calibration: Calibration, frames: Frames, restrict: bool = True,
          filter_mode: str = "off", amount: float = 0.5, root_translations=None,
          redistribute: bool = True) -> dict:
    """Solves every frame: readings -> (filtered) -> segment orientations -> local rotations ->
    restricted -> forward kinematics. With restrict, what a joint's limits forbid goes to its
    parent's twist (redistribute, docs/dynamics.md), or is clipped off each joint on its own
    (redistribute=False, the restriction before issue 14). Returns local_rotations, world_rotations (F, J, 4),
    world_positions (F, J, 3), removed_angles (F, J) radians, flags (F,) (SolveFlags) and hold
    (J, 4), plus "times" and "joint_names". Sensors are matched to the calibration by segment."""
    frames = frames.assigned(skeleton)
    index = {seg: i for i, seg in enumerate(frames.segments)}
    missing = [s.segment for s in calibration.sensors if s.segment not in index]
    if missing:
        raise ValueError(f"the calibration has sensors on {', '.join(missing)}, which the frames "
                         f"do not have")
    order = [index[s.segment] for s in calibration.sensors]
    readings = np.ascontiguousarray(frames.readings[:, order])
    if filter_mode != "off":
        readings = _core.filter_orientations(readings, filter_mode, amount, frames.frame_time)
    out = _core.solve(skeleton, calibration.world_to_hanim, calibration.segments,
                      calibration.mountings, readings, root_translations=root_translations,
                      restrict=restrict, redistribute=redistribute)
    out["times"] = frames.times
    out["joint_names"] = list(skeleton.joint_names)
    return out


# ----------------------------------------------------------------------------------------------
# One frame at a time



@dataclass
class LivePose:
    """One frame solved by LiveSolver.solve."""
    world_rotations: np.ndarray             # (J, 4) float32 x y z w
    world_positions: np.ndarray             # (J, 3) float32, the root at rest
    root_translation: Optional[np.ndarray]  # (3,) from foot contact so far, or None (root motion off)
    used: np.ndarray                        # (N,) bool: the given readings that went into the solve
    readings: np.ndarray                    # (1, S, 4) what was solved, per calibrated sensor (NaN:
                                            # none); the solver's own buffer: copy it to keep it
    flags: SolveFlags


class LiveSolver:
    """solve() one frame at a time, for a live session's tick: the pose from the latest reading of
    each sensor, with a missing or stale sensor holding its joint from frame to frame (the
    native solver's `hold`). Carries the calibration (world alignment, segments, mountings), the
    heading the next calibration starts from, a reused reading buffer and, with root_motion, the
    foot contact that walks the root (root_motion.FootContact, reset by every calibration) and,
    for sensors without a shared world (worlds="per-sensor"), each sensor's heading offset
    (`headings`, live_headings.SensorHeadings: set by reset_headings() or an estimator).
    Nothing is solved before a calibration (calibrate() or use_calibration())."""

    def __init__(self, skeleton, restrict: bool = True, root_motion: bool = False,
                 heading_deg: float = 0.0, worlds: str = "shared"):
        if worlds not in ("shared", "per-sensor"):
            raise ValueError(f"worlds '{worlds}': expected shared or per-sensor")
        self.skeleton = skeleton
        self.worlds = worlds
        self.headings: Optional[SensorHeadings] = None  # per calibrated sensor, set by use_calibration
        self.tracker: Optional[LiveWorlds] = None       # per-sensor worlds: the heading estimator
        self.restrict = bool(restrict)      # the dynamics model's joint limits
        self.heading_deg = float(heading_deg)
        self.foot_contact = FootContact(skeleton) if root_motion else None
        self.calibration: Optional[Calibration] = None
        self.sensor_ids: list = []          # per calibrated sensor: the id its readings carry
        self.last_world: Optional[np.ndarray] = None  # (J, 4) the last solved world rotations
        self._column_of = np.full(MAX_SENSOR_IDS, -1, np.int64)  # sensor id -> reading column
        self._readings = np.zeros((1, 0, 4), np.float32)
        self._hold = None                   # (J, 4), carried from frame to frame

    @property
    def calibrated(self) -> bool:
        return self.calibration is not None

    def calibrate(self, frames: Frames, pose: str) -> Calibration:
        """Calibrates on all of `frames`, the performer holding `pose` (a rig pose: "tpose",
        "npose"), with this solver's heading and no twist refinement (no motion follows the
        pose), then solves with it (use_calibration). frames.sensor_ids are the ids the later
        readings carry. ValueError / KeyError as calibration.calibrate."""
        cal = calibrate(self.skeleton, frames, pose, window=(0, len(frames.times)),
                        heading_deg=self.heading_deg, refine_twists=False)
        self.tracker = None  # a new pose starts the headings again (track_headings)
        ids = dict(zip(frames.names, frames.sensor_ids))
        self.use_calibration(cal, [ids[s.name] for s in cal.sensors])
        # The pose aligned every sensor: a later Reset Headings measures drift from here.
        self.headings.set(np.zeros(len(cal.sensors)), float(frames.start_s + frames.times[-1]),
                          measured_drift=False)
        return cal

    def use_calibration(self, calibration: Calibration, sensor_ids: Sequence[int]) -> None:
        """Solves with `calibration` from the next frame on; sensor_ids[i] is the id of
        calibration.sensors[i]. The held pose and the foot contact start again."""
        if len(sensor_ids) != len(calibration.sensors):
            raise ValueError(f"sensor_ids: expected {len(calibration.sensors)} (one per calibrated "
                             f"sensor), got {len(sensor_ids)}")
        self.calibration = calibration
        self.sensor_ids = [int(i) for i in sensor_ids]
        self._world_to_hanim = np.ascontiguousarray(calibration.world_to_hanim, np.float32)
        self._segments = list(calibration.segments)
        self._mountings = np.ascontiguousarray(calibration.mountings, np.float32)
        self._column_of = np.full(MAX_SENSOR_IDS, -1, np.int64)
        for column, sensor_id in enumerate(self.sensor_ids):
            self._column_of[sensor_id] = column
        self._readings = np.full((1, len(self._segments), 4), np.nan, np.float32)
        self._hold = None
        # The reference is the sensor nearest the root (joints run parents first).
        self._joints = sensor_joints(self.skeleton, self._segments)
        self.headings = SensorHeadings([s.name for s in calibration.sensors],
                                       reference=int(np.argmin(self._joints)) if self._joints else 0)
        if self.foot_contact is not None:
            self.foot_contact.reset()  # the performer walks on from where the character stands

    def solve(self, sensor_ids: np.ndarray, orientations: np.ndarray, fresh: np.ndarray) -> LivePose:
        """One frame from the latest reading of each sensor: sensor_ids (N,) int64,
        orientations (N, 4) q_WS x y z w, fresh (N,) bool (False: too old to use, so the sensor
        counts as missing). Sensors the calibration does not have are left out."""
        if self.calibration is None:
            raise ValueError("the live solver has no calibration yet: calibrate first")
        columns = self._column_of[sensor_ids] if len(sensor_ids) else sensor_ids
        used = (columns >= 0) & fresh
        readings = self._readings
        readings.fill(np.nan)
        readings[0, columns[used]] = orientations[used]
        if self.worlds == "per-sensor":
            self.headings.apply(readings, columns[used])
        out = _core.solve(self.skeleton, self._world_to_hanim, self._segments, self._mountings,
                          readings, hold=self._hold, restrict=self.restrict)
        self._hold = out["hold"]
        world = out["world_rotations"][0]
        positions = out["world_positions"][0]
        self.last_world = world
        root = self.foot_contact.update(world, positions) if self.foot_contact is not None else None
        return LivePose(world, positions, root, used, readings, SolveFlags(int(out["flags"][0])))

    def heading_reset(self) -> float:
        """Turns the sensors' world about the vertical so that the performer's current facing
        (the last solved root's forward axis, H-Anim +Z) becomes forward. Returns the turn in
        degrees. ValueError before a calibrated frame, or when the root lies flat."""
        if self.calibration is None or self.last_world is None:
            raise ValueError("heading reset needs a calibrated, posed session (calibrate first)")
        forward = qmath.rotate(self.last_world[0].astype(np.float64), [0.0, 0.0, 1.0])
        if math.hypot(forward[0], forward[2]) < 1e-3:
            raise ValueError("heading reset: the root is lying flat; its facing is undefined")
        yaw = math.atan2(forward[0], forward[2])    # about H-Anim +Y, from +Z toward +X
        turn = np.array([0.0, math.sin(-yaw / 2), 0.0, math.cos(-yaw / 2)])
        cal = self.calibration
        cal.world_to_hanim = qmath.mul(turn, cal.world_to_hanim.astype(np.float64)).astype(np.float32)
        cal.heading_deg = float(cal.heading_deg) - math.degrees(yaw)
        self.heading_deg = cal.heading_deg
        self._world_to_hanim = np.ascontiguousarray(cal.world_to_hanim, np.float32)
        return -math.degrees(yaw)

    def track_headings(self, samples: dict, since_ns: int, pose_end_ns: int, pose: str,
                       motion_s: float, rate_hz: float = 100.0) -> None:
        """Per-sensor worlds, after calibrate() on a held pose: the pose alone cannot tell a
        sensor's heading from its mounting, so the forward-only estimator
        (live_headings.LiveWorlds over causal_worlds.CausalWorlds) takes the samples from the
        pose's start (since_ns, on the arrival clock; it ends at pose_end_ns) and motion_s of
        ordinary motion after it (walking, arm swings), then calibrates (mountings, every sensor's
        heading, the performer's facing) and follows each sensor's drift. `samples`: drained
        columns from since_ns on; feed_headings() gives it the rest, tick by tick."""
        cal = self.calibration
        self.tracker = LiveWorlds(self.skeleton, self.sensor_ids, cal.segments,
                                  [x.name for x in cal.sensors], pose, since_ns, pose_end_ns,
                                  motion_s, rate_hz)
        self._tracker_segments = list(cal.segments)
        self._reset_bias = np.zeros(len(cal.segments))
        self._tracker_changes = None
        self.feed_headings(samples)

    def feed_headings(self, samples: dict) -> str:
        """The drained samples since the last call into the heading estimator (track_headings).
        Returns "calibrated" on the call that found the headings (the solve then uses its
        calibration), the estimator's reason when it refused (tracking stops; the pose's
        calibration stays), else "". From then on each sensor's offset and drift follow it."""
        tracker = self.tracker
        if tracker is None:
            return ""
        was = tracker.calibrated
        tracker.feed(samples)
        if tracker.error:
            self.tracker = None
            return tracker.error
        if not tracker.calibrated or (was and tracker.changes == self._tracker_changes):
            return ""     # a step's feed: the offsets follow at the next grid's (LiveWorlds.changes)
        self._tracker_changes = tracker.changes
        if not was:
            ids = dict(zip(self._tracker_segments, self.sensor_ids))
            cal = tracker.calibration
            self.use_calibration(cal, [ids[x.segment] for x in cal.sensors])
            self.heading_deg = float(cal.heading_deg)
            self._tracker_order = [self._tracker_segments.index(seg) for seg in self._segments]
        order = self._tracker_order
        self.headings.set((tracker.offsets + self._reset_bias)[order], tracker.next_ns * 1e-9,
                          measured_drift=False)
        self.headings.drift_deg_per_min = tracker.drift_deg_per_min[order]
        return "" if was else "calibrated"

    def reset_headings(self, frames: Frames, pose: str) -> np.ndarray:
        """Reset Headings: the performer holds `pose` (a rig pose) over `frames` (about a second,
        sensor ids as the readings carry them). Each calibrated sensor's heading offset becomes the
        turn about its world's vertical that maps its held reading, through its mounting (kept),
        onto the pose's segment orientation; the reference sensor keeps its offset, so the
        performer faces as before. A sensor absent from `frames` keeps its offset. Returns the
        change per calibrated sensor in degrees (NaN: kept). ValueError before a calibration, for
        an unknown pose, or when the reference sensor did not read."""
        if self.calibration is None:
            raise ValueError("reset headings needs a calibration (calibrate first)")
        if pose not in self.skeleton.pose_names:
            raise ValueError(f"no pose '{pose}' (poses: {', '.join(self.skeleton.pose_names)})")
        column = {sid: k for k, sid in enumerate(frames.sensor_ids)}
        held = np.full((len(self.sensor_ids), 4), np.nan)
        found = [i for i, sid in enumerate(self.sensor_ids) if sid in column]
        if found:
            held[found] = mean_rotation(frames.readings[:, [column[self.sensor_ids[i]] for i in found]])
        ref = self.headings.reference
        if not np.isfinite(held[ref, 0]):
            raise ValueError(f"reset headings: the reference sensor '{self.headings.names[ref]}' "
                             f"({self._segments[ref]}) sent nothing in the held pose")
        segments = np.asarray(self.skeleton.pose_world_rotations(pose), np.float64)[self._joints]
        raw = pose_offsets(self.calibration.world_to_hanim, self.calibration.mountings, segments, held)
        before = self.headings.offsets.copy()
        self.headings.set(raw - raw[ref] + before[ref], float(frames.start_s + frames.times[-1]))
        if self.tracker is not None and self.tracker.calibrated:
            # The estimator goes on following each sensor's drift from the reset's offsets.
            order = [self._segments.index(seg) for seg in self._tracker_segments]
            self._reset_bias = self.headings.offsets[order] - self.tracker.offsets
        change = np.degrees(wrap(self.headings.offsets - before))
        return np.where(np.isfinite(raw), change, np.nan)

    def nudge(self, sensor: str, axis, degrees: float) -> None:
        """Turns one sensor's mounting (by segment or sensor name) by `degrees` about `axis` in
        its segment's frame (Calibration.nudge), from the next frame on. ValueError before a
        calibration or for a zero axis or an angle that is not finite; KeyError naming the
        calibrated sensors for an unknown one."""
        if self.calibration is None:
            raise ValueError("nudge needs a calibration (calibrate first)")
        if not np.isfinite(degrees) or np.linalg.norm(np.asarray(axis, float)) < 1e-9:
            raise ValueError("nudge: give a non-zero axis and a finite angle")
        self.calibration.nudge(sensor, axis, degrees)
        self._mountings = np.ascontiguousarray(self.calibration.mountings, np.float32)
