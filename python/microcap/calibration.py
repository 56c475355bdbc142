# SPDX-License-Identifier: GPL-3.0-or-later
"""Calibration (paper section 2.2; docs/calibration.md): each sensor's mounting offset q_SB on its
segment from a static pose the performer holds, with the heading from heading.py, the twist about
each segment's own axis refined from the motion after the pose, and warnings for sensors that
moved, sit far from their expected mounting or look swapped.

    cal = calibrate(skeleton, frames, pose="tpose")           # mounting offsets + heading
    cal.nudge("l_forearm", (1, 0, 0), 5)                       # a hand correction of one strap

Composition order (docs/conventions.md): q_HB = q_HW q_WS q_SB. Quaternions are numpy float32
(..., 4) x, y, z, w.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np

from . import _core
from ._core import quat
from .frames import Frames
from .heading import estimate_heading, world_to_hanim

# A sensor moving more than this (RMS, degrees) during the calibration window is not still.
STILL_DEG = 2.0
# A mounting this far (degrees) from the expected one is reported; past UPSIDE_DOWN_DEG the sensor
# is most likely upside down or turned round on its strap.
FAR_FROM_EXPECTED_DEG = 60.0
UPSIDE_DOWN_DEG = 135.0
# Two sensors look swapped when their joints lose more than SWAP_MIN_DEG on average to the
# dynamics model and less than SWAP_RATIO of that with the sensors exchanged.
SWAP_MIN_DEG = 8.0
SWAP_RATIO = 0.3


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (radians) of the rotation between unit quaternions a and b, elementwise."""
    d = quat.multiply(quat.conjugate(a), b)
    return 2 * np.arctan2(np.linalg.norm(d[..., :3], axis=-1), np.abs(d[..., 3]))


@dataclass
class SensorCalibration:
    name: str
    segment: str
    mounting: np.ndarray          # q_SB (4,)
    stillness_deg: float          # RMS motion during the window
    samples: int
    deviation_deg: float          # angle between the mounting and the expected one
    warnings: List[str] = field(default_factory=list)
    twist_deg: float = 0.0        # twist about the segment's axis added by refine_mounting_twists
    # With --worlds per-sensor (worlds.py): the sensor's own heading at calibration against the
    # reference sensor's, how well the motion pinned it (1 sigma), and its drift (NaN: shared).
    world_heading_deg: float = float("nan")
    world_sigma_deg: float = float("nan")
    drift_deg_per_min: float = float("nan")
    # With a guided step (guided_step.py): 1 sigma of the heading from the step alone.
    step_sigma_deg: float = float("nan")


@dataclass
class Calibration:
    pose: str
    heading_deg: float
    heading_observable: bool
    world_to_hanim: np.ndarray    # q_HW (4,)
    window: tuple                 # (first frame, end frame) of the static window
    sensors: List[SensorCalibration]
    warnings: List[str] = field(default_factory=list)
    worlds: str = "shared"        # or "per-sensor": the readings were turned by worlds.Worlds

    @property
    def segments(self) -> List[str]:
        return [s.segment for s in self.sensors]

    @property
    def mountings(self) -> np.ndarray:
        return np.array([s.mounting for s in self.sensors], np.float32).reshape(-1, 4)

    def nudge(self, sensor: str, axis: Sequence[float], degrees: float) -> None:
        """Turns one sensor's mounting by a small rotation in its segment's frame (q_SB <- q_SB n),
        for a strap the calibration got slightly wrong."""
        for s in self.sensors:
            if sensor in (s.name, s.segment):
                n = quat.from_axis_angle(np.float32(axis) / np.linalg.norm(axis),
                                         np.float32(math.radians(degrees)))
                s.mounting = quat.multiply(s.mounting, n).astype(np.float32)
                return
        raise KeyError(f"no calibrated sensor or segment '{sensor}' "
                       f"(sensors: {', '.join(s.name for s in self.sensors)})")

    def to_json(self) -> str:
        """Strict JSON (NaN figures are written as null)."""
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)

        return json.dumps(allow_nan=False, obj={
            "pose": self.pose, "heading_deg": num(self.heading_deg),
            "heading_observable": self.heading_observable,
            "world_to_hanim": [float(v) for v in self.world_to_hanim], "window": list(self.window),
            "warnings": self.warnings, "worlds": self.worlds,
            "sensors": [{"name": s.name, "segment": s.segment,
                         "mounting_xyzw": [float(v) for v in s.mounting],
                         "stillness_deg": num(s.stillness_deg), "samples": s.samples,
                         "deviation_deg": num(s.deviation_deg), "twist_deg": num(s.twist_deg),
                         "world_heading_deg": num(s.world_heading_deg),
                         "world_sigma_deg": num(s.world_sigma_deg),
                         "drift_deg_per_min": num(s.drift_deg_per_min),
                         "step_sigma_deg": num(s.step_sigma_deg),
                         "warnings": s.warnings}
                        for s in self.sensors]}, indent=1)

    @classmethod
    def from_json(cls, text: str) -> "Calibration":
        d = json.loads(text)
        return cls(d["pose"], _nan(d["heading_deg"]), d["heading_observable"],
                   np.float32(d["world_to_hanim"]), tuple(d["window"]),
                   [SensorCalibration(s["name"], s["segment"], np.float32(s["mounting_xyzw"]),
                                      _nan(s["stillness_deg"]), s["samples"], _nan(s["deviation_deg"]),
                                      s["warnings"], _nan(s.get("twist_deg", 0.0)),
                                      _nan(s.get("world_heading_deg")), _nan(s.get("world_sigma_deg")),
                                      _nan(s.get("drift_deg_per_min")), _nan(s.get("step_sigma_deg")))
                    for s in d["sensors"]], d["warnings"], d.get("worlds", "shared"))


def _nan(v):
    return float("nan") if v is None else float(v)


def find_still_window(frames: Frames, seconds: float = 1.0, search_s: float = 10.0) -> tuple:
    """The stillest window of `seconds` in the first `search_s` of the take: where the sensors'
    orientations change least per frame, among windows in which every assigned sensor reads at
    least half the time (real recordings have dropouts). Returns (first, end)."""
    dt = frames.frame_time
    n = max(2, int(round(seconds / dt)))
    limit = min(len(frames.times), max(n, int(round(search_s / dt))))
    if limit < n:  # a take shorter than the window: all of it (calibrate warns)
        n = limit
    q = frames.readings[:limit]
    valid = np.isfinite(q[..., 0])                                     # (F, S)
    pair = valid[1:] & valid[:-1]
    step = np.abs(np.sum(np.where(pair[..., None], q[1:] * q[:-1], 1.0), axis=-1))
    angle = 2 * np.arccos(np.clip(step, 0, 1))                        # per frame and sensor
    # Mean motion per valid step in each window, summed over sensors.
    csum_angle = np.concatenate([np.zeros((1, q.shape[1])), np.cumsum(angle, axis=0)])
    csum_pairs = np.concatenate([np.zeros((1, q.shape[1])), np.cumsum(pair, axis=0)])
    csum_valid = np.concatenate([np.zeros((1, q.shape[1])), np.cumsum(valid, axis=0)])
    starts = np.arange(0, limit - n + 1)
    moved = csum_angle[starts + n - 1] - csum_angle[starts]
    pairs = csum_pairs[starts + n - 1] - csum_pairs[starts]
    reading = csum_valid[starts + n] - csum_valid[starts]
    enough = np.all(reading >= 0.5 * n, axis=1) & np.all(pairs > 0, axis=1)
    if not enough.any():
        worst = frames.names[int(np.argmin(reading.max(axis=0)))]
        raise ValueError(f"no {seconds} s window of the first {search_s:.0f} s has every assigned "
                         f"sensor reading at least half the time (sensor '{worst}' is missing most); "
                         f"cannot calibrate")
    cost = np.where(enough, np.sum(moved / np.maximum(pairs, 1), axis=1), np.inf)
    first = int(np.argmin(cost))
    return first, first + n


def calibrate(skeleton, frames: Frames, pose: str = "tpose", window: Optional[tuple] = None,
              heading_deg: Optional[float] = None, expected_mountings: Optional[np.ndarray] = None,
              restrict_heading_search: bool = True, refine_twists: bool = True) -> Calibration:
    """Calibrates the assigned sensors of `frames` on the skeleton from a static pose (a name of
    Skeleton.pose_names: "tpose", "npose", or one the rig file defines).

    - window: (first, end) frames of the pose; default the stillest second of the first 10 s.
    - heading_deg: the performer's heading in the sensors' world, if known. A static pose cannot
      show it (a heading turns every mounting alike), so by default it is estimated from the
      motion that follows: the heading at which the knees and elbows move most like the hinges
      the dynamics model says they are (estimate_heading).
    - expected_mountings: (S, 4) how the straps are meant to sit (a suit's documented mountings),
      for the deviation figures and the upside-down and swapped warnings; without it those figures
      are NaN, since calibration absorbs any mounting. Sensors swapped between left and right are
      also found from the motion (_swapped_by_motion), expected mountings or not.
    - refine_twists: a held pose fixes each segment's direction well but its twist about its own
      long axis only as well as the performer matched the pose (palms, feet). With motion after
      the pose, each twist is refined so the joint above the segment moves within its degrees of
      freedom (refine_twists); the segment's direction, and so every bone direction, is unchanged."""
    off_rig = [f"sensor '{n}' is on '{g}', which rig '{skeleton.name}' does not have: ignored"
               for n, g in zip(frames.names, frames.segments)
               if g and g not in skeleton.segment_names and g not in skeleton.joint_names]
    frames = frames.assigned(skeleton)
    if not frames.segments:
        raise ValueError("no sensor is assigned to a segment of the rig; nothing to calibrate "
                         "(assign sensors with --assign SENSOR=SEGMENT)")
    if pose not in skeleton.pose_names:
        raise KeyError(f"rig '{skeleton.name}' has no pose '{pose}' (poses: "
                       f"{', '.join(skeleton.pose_names) or 'none'})")
    warnings: List[str] = list(frames.warnings) + off_rig
    expected = (None if expected_mountings is None
                else np.asarray(expected_mountings, np.float32).reshape(-1, 4))
    if expected is not None and expected.shape[0] != len(frames.segments):
        raise ValueError(f"expected_mountings: expected {len(frames.segments)} quaternions (one per "
                         f"assigned sensor), got {expected.shape[0]}")
    if window is None:
        # A sensor that hardly reads while the pose is held cannot be calibrated: it is left out
        # (with a warning) rather than keeping every other sensor from calibrating.
        search = frames.readings[:max(2, int(round(10.0 / frames.frame_time)))]
        reading = np.mean(np.isfinite(search[:, :, 0]), axis=0)
        alive = [i for i in range(len(frames.segments)) if reading[i] >= 0.1]
        for i in range(len(frames.segments)):
            if i not in alive:
                warnings.append(f"sensor '{frames.names[i]}' ({frames.segments[i]}) reads in only "
                                f"{100 * reading[i]:.0f} % of the first 10 s: left out of the "
                                f"calibration and the solve (its segment follows its parent)")
        if not alive:
            raise ValueError("no assigned sensor reads during the first 10 s; cannot calibrate")
        frames = frames.select(alive)
        expected = None if expected is None else expected[alive]
        window = find_still_window(frames)
    first, end = window
    if not (0 <= first < end <= len(frames.times)):
        raise ValueError(f"calibration window frames {first}-{end}: the take has {len(frames.times)} frames")
    pose_world = skeleton.pose_world_rotations(pose)
    if (end - first) * frames.frame_time < 0.5:
        warnings.append(f"calibration window: only {end - first} frames "
                        f"({(end - first) * frames.frame_time:.3f} s); hold the pose for a second "
                        f"or more for a reliable calibration")
    observable = True
    if heading_deg is None:
        heading_deg, observable = estimate_heading(skeleton, frames, pose, window,
                                                   use_limits=restrict_heading_search)
        if not observable:
            warnings.append("heading: the take has too little knee or elbow motion to tell which "
                            "way the performer faced at calibration; assumed the sensors' north "
                            "(pass a heading to set it)")
    q_hw = world_to_hanim(heading_deg)
    window_readings = np.ascontiguousarray(frames.readings[first:end])
    mountings, stillness, used = _core.calibrate(skeleton, pose_world, q_hw, frames.segments,
                                                 window_readings)
    # How far each strap sits from how it was meant to: only meaningful against a known intent
    # (a suit's documented mountings), since calibration absorbs any mounting.
    deviation = (np.degrees(angle_between(mountings, expected)) if expected is not None
                 else np.full(len(frames.segments), np.nan))
    static_mountings = mountings
    twists = np.zeros(len(frames.segments))
    if refine_twists:
        mountings, twists = refine_mounting_twists(skeleton, frames, q_hw, mountings, window)
    sensors = []
    for i, (name, segment) in enumerate(zip(frames.names, frames.segments)):
        s = SensorCalibration(name, segment, mountings[i], float(np.degrees(stillness[i])),
                              int(used[i]), float(deviation[i]), twist_deg=float(twists[i]))
        if used[i] == 0:
            s.warnings.append(f"sensor '{name}' ({segment}): no reading during the calibration "
                              f"window; its segment will follow its parent")
        elif s.stillness_deg > STILL_DEG:
            s.warnings.append(f"sensor '{name}' ({segment}): moved {s.stillness_deg:.1f} deg RMS "
                              f"during the calibration pose (more than {STILL_DEG}); calibrate again "
                              f"holding still")
        if expected is None:
            pass
        elif used[i] and s.deviation_deg > UPSIDE_DOWN_DEG:
            s.warnings.append(f"sensor '{name}' ({segment}): sits {s.deviation_deg:.0f} deg from its "
                              f"expected mounting: upside down or turned round on its strap?")
        elif used[i] and s.deviation_deg > FAR_FROM_EXPECTED_DEG:
            s.warnings.append(f"sensor '{name}' ({segment}): sits {s.deviation_deg:.0f} deg from "
                              f"its expected mounting")
        sensors.append(s)
    if expected is not None:
        warnings += _swapped_pairs(frames.segments, frames.names, mountings, expected, deviation)
    warnings += _swapped_by_motion(skeleton, frames, pose_world, q_hw, static_mountings, window)
    for s in sensors:
        warnings += s.warnings
    return Calibration(pose, float(heading_deg), observable, q_hw, (int(first), int(end)), sensors,
                       warnings)


def _swapped_pairs(segments, names, mountings, expected, deviation) -> List[str]:
    """Left/right pairs whose mountings each look like the other side's expected one: the
    sensors were most likely strapped on the wrong limbs (or assigned the wrong way round)."""
    out = []
    index = {s: i for i, s in enumerate(segments)}
    for i, s in enumerate(segments):
        if not s.startswith("l_"):
            continue
        j = index.get("r_" + s[2:])
        if j is None:
            continue
        crossed = np.degrees(angle_between(mountings[[i, j]], expected[[j, i]]))
        if (deviation[i] > FAR_FROM_EXPECTED_DEG and deviation[j] > FAR_FROM_EXPECTED_DEG
                and crossed.max() < 0.5 * min(deviation[i], deviation[j])):
            out.append(f"sensors '{names[i]}' ({s}) and '{names[j]}' ({segments[j]}) look swapped: "
                       f"each matches the other side's expected mounting")
    return out


def _swapped_by_motion(skeleton, frames: Frames, pose_world, q_hw, mountings, window,
                       max_frames=1500) -> List[str]:
    """Left/right pairs of sensors whose joints move far more like the dynamics model allows with
    the two sensors' readings exchanged (calibrated again that way): strapped on the wrong limbs,
    or assigned the wrong way round."""
    sample = _motion_sample(frames, window, max_frames)
    if sample is None:
        return []
    out = []
    names = list(skeleton.joint_names)
    segs = list(skeleton.segment_names)
    joint_of = [names.index(s) if s in names else segs.index(s) for s in frames.segments]
    # What each joint's box takes away (redistribute=False): the dynamics model's verdict on a
    # joint, which redistribution would hand on to other joints (docs/dynamics.md).
    base = _core.solve(skeleton, q_hw, frames.segments, mountings, sample,
                       redistribute=False)["removed_angles"]
    window_readings = np.ascontiguousarray(frames.readings[window[0]:window[1]])
    for i, seg in enumerate(frames.segments):
        if not seg.startswith("l_") or ("r_" + seg[2:]) not in frames.segments:
            continue
        j = frames.segments.index("r_" + seg[2:])
        joints = sorted({joint_of[i], joint_of[j]} |
                        {k for k in range(len(names)) if skeleton.parents[k] in (joint_of[i], joint_of[j])})
        before = float(np.mean(np.degrees(base[:, joints])))
        if before < SWAP_MIN_DEG:
            continue
        order = list(range(len(frames.segments)))
        order[i], order[j] = j, i
        swapped_window = np.ascontiguousarray(window_readings[:, order])
        m, _, _ = _core.calibrate(skeleton, pose_world, q_hw, frames.segments, swapped_window)
        after = float(np.mean(np.degrees(_core.solve(
            skeleton, q_hw, frames.segments, m, np.ascontiguousarray(sample[:, order]),
            redistribute=False)["removed_angles"][:, joints])))
        if after < SWAP_RATIO * before:
            out.append(f"sensors '{frames.names[i]}' ({seg}) and '{frames.names[j]}' "
                       f"({frames.segments[j]}) look swapped: exchanged, their joints lose "
                       f"{after:.1f} deg to the joint limits instead of {before:.1f} deg (if the "
                       f"pair above or below them is swapped too, exchange that one instead)")
    return out


def _motion_sample(frames: Frames, window: tuple, max_frames: int) -> Optional[np.ndarray]:
    """Frames after the calibration window where every assigned sensor reads, thinned to at most
    max_frames; None when there are fewer than 10."""
    after = frames.readings[window[1]:]
    after = after[np.all(np.isfinite(after[:, :, 0]), axis=1)]
    if len(after) < 10:
        return None
    return np.ascontiguousarray(after[:: max(1, len(after) // max_frames)])


def refine_mounting_twists(skeleton, frames: Frames, q_hw: np.ndarray, mountings: np.ndarray,
                           window: tuple, max_frames: int = 600, max_twist_deg: float = 45.0):
    """Turns each sensor's mounting about its segment's long axis (the joint frame's X) by the
    angle that lets the joints at both ends of the segment move with the least taken away by the
    dynamics model, parents first. The segment's twist decides its own joint's twist (a knee
    cannot twist) and the axis its children bend about (an elbow bends about an axis fixed in the
    upper arm). Only when the motion after the window decides it: a flat cost keeps the twist at 0.

    The held pose is a constraint, not a cost to trade: a twist may not make a joint lose more to
    its limits in the held pose than the static calibration does (the pose defines the
    mountings; trading it for the motion's fit let motion the rig cannot follow, a wrist that
    twists, turn a forearm and leave the pose's wrist 12 deg past its limits). And a twist found
    for a segment is carried to the sensed segments below it along the same axis (forearm and
    hand below an upper arm): a limb held turned in the pose is turned as a whole, its elbow and
    wrist not twisted, so each child is refined from its parent's turn, not against it.
    Returns (mountings, twists in degrees)."""
    sample = _motion_sample(frames, window, max_frames)
    mountings = mountings.copy()
    twists = np.zeros(len(frames.segments))
    if sample is None:
        return mountings, twists
    held = frames.readings[window[0]:window[1]]
    held = np.ascontiguousarray(held[np.all(np.isfinite(held[:, :, 0]), axis=1)][:: max(1, len(held) // 100)])
    names, segs = list(skeleton.joint_names), list(skeleton.segment_names)
    joint_of = [names.index(s) if s in names else segs.index(s) for s in frames.segments]
    sensed = set(joint_of)
    # A mounting turns in the segment frame, whose rest axes (joint frame X, H-Anim frame) these are.
    pose_axes = quat.rotate(skeleton.joint_frames, np.float32([1, 0, 0]))
    limited = [j for j in range(len(names)) if np.any(np.abs(skeleton.dof_limits[j]) < math.pi - 1e-6)]
    order = sorted(range(len(joint_of)), key=lambda i: joint_of[i])  # parents before children
    axes = pose_axes / np.linalg.norm(pose_axes, axis=1, keepdims=True)

    def removed(readings, joints):
        out = _core.solve(skeleton, q_hw, frames.segments, mountings, readings, restrict=True,
                          redistribute=False)  # what each joint's own box takes away
        return out["removed_angles"][:, joints]

    def turn(i, deg):
        mountings[i] = quat.multiply(mountings[i], quat.from_axis_angle(
            axes[joint_of[i]], np.float32(math.radians(deg))))
        twists[i] += deg

    def limb_below(i):
        """The sensed segments below segment i along its axis (forearm and hand below an upper arm)."""
        out, frontier = [], [i]
        while frontier:
            p = frontier.pop()
            for c, jc in enumerate(joint_of):
                if (skeleton.parents[jc] == joint_of[p]
                        and abs(float(np.dot(axes[jc], axes[joint_of[i]]))) > math.cos(math.radians(15))):
                    out.append(c)
                    frontier.append(c)
        return out

    held_static = removed(held, slice(None)) if len(held) else None  # what the static calibration leaves
    for i in order:
        j = joint_of[i]
        axis = axes[j]
        # The joints this segment's twist moves: its own (if its parent is sensed) and its sensed
        # children's, where the dynamics model limits them.
        affected = [c for c in range(len(names)) if c > 0 and c in limited and c in sensed and
                    (c == j and skeleton.parents[c] in sensed or skeleton.parents[c] == j)]
        if j == 0 or not affected or names[j] == names[0]:
            continue
        base = mountings[i].copy()
        held_base = held_static[:, affected] if held_static is not None else None

        def cost(deg):
            mountings[i] = quat.multiply(base, quat.from_axis_angle(axis, np.float32(math.radians(deg))))
            c = float(np.mean(removed(sample, affected) ** 2)) + 1e-7 * deg * deg  # ties: the smallest turn
            if held_base is not None:  # the held pose no further past the limits (0.1 deg slack)
                excess = np.maximum(removed(held, affected) - held_base - math.radians(0.1), 0.0)
                c += 1e3 * float(np.mean(excess ** 2))
            return c

        grid = np.arange(-max_twist_deg, max_twist_deg + 1e-9, 10.0)
        costs = np.array([cost(d) for d in grid])
        if costs.max() - costs.min() < 1e-6:
            mountings[i] = base
            continue
        k = int(np.argmin(costs))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        for _ in range(10):  # to 0.2 deg of the 20 deg bracket
            m1, m2 = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
            if cost(m1) < cost(m2):
                hi = m2
            else:
                lo = m1
        best = 0.5 * (lo + hi)
        if cost(best) > cost(0.0):
            best = 0.0
        mountings[i] = base
        turn(i, best)
        for c in limb_below(i):  # the limb below along the same axis turns with it
            turn(c, best)
    return mountings.astype(np.float32), twists
