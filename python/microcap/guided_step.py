# SPDX-License-Identifier: GPL-3.0-or-later
"""The guided second step after the calibration pose, for sensors without a shared north
(docs/calibration.md §7, "The guided step"). Orientations alone cannot show a sensor's heading
while its joint hardly moves (the neck in a walk): a held pose never can. A turn of a segment
about a horizontal body axis that is known can: seen in the sensor's own world it is a turn
about that axis turned by the sensor's heading a_i,

    log(P_k P_{k-1}*) = Y(a_i) log(B_k B_{k-1}*)        (H-Anim axes, the sensor's north forward)

P_k the sensor's reading held in key pose k, B_k the segment's orientation in that key pose
(the rig's pose, turned as the step says). The horizontal part of the turn's axis gives a_i, for
every segment the step turns by enough about a horizontal axis, whatever its mounting.

"nsquat" (about 6 s after the T-pose; hold each key for half a second):
  1. arms down to the sides (the rig's N-pose): the arms turn about the forward axis;
  2. a squat, trunk leaning forward, chin to chest: pelvis, trunk, neck, head, arms (with the
     trunk), thighs and shins turn about the left-right axis;
  3. up onto the toes: everything back, the feet turn about the left-right axis;
  4. heels down, arms still down: the take's own motion follows.

    step = guided_step("nsquat")
    turns = step_turns(skeleton, frames, step, window)      # per sensor: (measured, expected)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import qmath
from .frames import Frames

# Simulated timing of each key (guided_orientations): the move to it, then its hold.
MOVE_S = 1.0
HOLD_S = 0.6
# A hold: every sensor turning slower than STILL_DEG_PER_S (over STILL_LAG_S) for MIN_HOLD_S.
STILL_DEG_PER_S = 12.0
STILL_LAG_S = 0.2
MIN_HOLD_S = 0.3
MERGE_S = 0.15
SEARCH_S = 20.0         # the step's holds are looked for this long after the calibration pose
# Only a key-to-key turn of a segment whose horizontal part is this large pins its heading.
MIN_TURN_DEG = 15.0
# How far a performer's turn strays from the step's axis (1 sigma, per key-to-key turn).
AXIS_SIGMA = math.radians(4.0)

LEFT = (1.0, 0.0, 0.0)      # H-Anim +X: the performer's left
FORWARD = (0.0, 0.0, 1.0)   # +Z
UPPER_BODY = ("l5", "c4", "skull", "l_upperarm", "l_forearm", "l_carpal", "r_upperarm",
              "r_forearm", "r_carpal")


@dataclass
class Key:
    """One key pose: the rig's pose `base` with segments turned on the world side by
    {segment: (axis (H-Anim), degrees)}."""
    base: str
    turns: Dict[str, Tuple[Tuple[float, float, float], float]]


@dataclass
class GuidedStep:
    name: str
    description: str
    keys: List[Key]         # after the calibration pose, in order


def _squat() -> Dict[str, Tuple[Tuple[float, float, float], float]]:
    turns = {s: (LEFT, 30.0) for s in UPPER_BODY}
    turns.update({"pelvis": (LEFT, 20.0), "c4": (LEFT, 50.0), "skull": (LEFT, 65.0),
                  "l_thigh": (LEFT, -75.0), "r_thigh": (LEFT, -75.0),
                  "l_calf": (LEFT, 35.0), "r_calf": (LEFT, 35.0)})
    return turns


STEPS = {"nsquat": GuidedStep(
    "nsquat", "arms down (N-pose), a squat leaning forward with the chin to the chest, up onto "
    "the toes, heels down; each held half a second",
    [Key("npose", {}), Key("npose", _squat()),
     Key("npose", {"l_talus": (LEFT, 30.0), "r_talus": (LEFT, 30.0)}), Key("npose", {})])}
GUIDED_STEPS = ("none",) + tuple(STEPS)


def guided_step(name: Optional[str]) -> Optional[GuidedStep]:
    """The step called `name` (None or "none": no step); ValueError naming the choices."""
    if not name or name == "none":
        return None
    if name not in STEPS:
        raise ValueError(f"guided step '{name}': expected {', '.join(GUIDED_STEPS)}")
    return STEPS[name]


def key_turn(key: Key, segment: str) -> np.ndarray:
    """(4,) the world-side turn the key gives a segment on top of its base pose."""
    axis, degrees = key.turns.get(segment, (LEFT, 0.0))
    half = math.radians(degrees) / 2
    return np.concatenate([np.asarray(axis, np.float64) * math.sin(half), [math.cos(half)]])


def key_pose_world(skeleton, key: Key) -> np.ndarray:
    """(J, 4) float64 world rotations of the rig's joints in a key pose."""
    world = np.asarray(skeleton.pose_world_rotations(key.base), np.float64)
    return np.array([qmath.mul(key_turn(key, s), world[j]) for j, s in enumerate(skeleton.segment_names)])


def step_seconds(step: GuidedStep) -> float:
    """How long the simulated step lasts."""
    return len(step.keys) * (MOVE_S + HOLD_S)


def guided_orientations(keys: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N, S, 4) the simulated performer's segment orientations at t (N,) seconds after the
    calibration pose: from key k-1 to key k in MOVE_S (eased, slerp), then held HOLD_S. keys
    (K + 1, S, 4): the calibration pose, then each key pose."""
    keys = np.asarray(keys, np.float64)
    period = MOVE_S + HOLD_S
    k = np.clip((t // period).astype(int), 0, len(keys) - 2)
    u = np.clip((t - k * period) / MOVE_S, 0.0, 1.0)
    eased = u * u * (3 - 2 * u)
    return qmath.slerp(keys[k], keys[k + 1], eased[:, None])


def _still_runs(frames: Frames, first: int, end: int) -> List[tuple]:
    """(first, end) frame ranges in [first, end) where every sensor turns slower than
    STILL_DEG_PER_S, gaps under MERGE_S closed."""
    lag = max(1, int(round(STILL_LAG_S / frames.frame_time)))
    q = frames.readings[first:end].astype(np.float64)
    speed = np.degrees(qmath.angle(q[lag:], q[:-lag])) / (lag * frames.frame_time)
    moving = np.any(~(speed < STILL_DEG_PER_S), axis=1)          # NaN (a gap) counts as moving
    still = np.concatenate([~moving, np.zeros(lag, bool)])       # frame f: still from f to f + lag
    runs, start = [], None
    for f, s in enumerate(np.append(still, False)):
        if s and start is None:
            start = f
        elif not s and start is not None:  # frames start..f-1 each begin a still 0.2 s
            runs.append((first + start, first + f))
            start = None
    merged = []  # a noisy frame or two does not end a hold
    for r in runs:
        if merged and r[0] - merged[-1][1] < MERGE_S / frames.frame_time:
            merged[-1] = (merged[-1][0], r[1])
        else:
            merged.append(r)
    return merged


def pose_window(frames: Frames, seconds: float = 1.0) -> tuple:
    """The calibration pose's window before a guided step: the last `seconds` of the first
    stretch held that long (the stillest second of the first 10 s, calibration's default, could
    be a pose of the take's own after the step); ValueError when there is none in SEARCH_S."""
    need = int(round(seconds / frames.frame_time))
    for a, b in _still_runs(frames, 0, min(len(frames.times), int(round(SEARCH_S / frames.frame_time)))):
        if b - a >= need:
            return (b - need, b)
    raise ValueError(f"guided step: no pose held still for {seconds:g} s in the first {SEARCH_S:g} s; "
                     f"hold the calibration pose before the step")


def find_holds(frames: Frames, window: tuple, count: int) -> List[tuple]:
    """The first `count` (first, end) frame ranges after the calibration pose's window where
    every sensor holds still (the stretch still running at the window's end is the pose's own);
    ValueError saying how many were found."""
    end = min(len(frames.times), window[1] + int(round(SEARCH_S / frames.frame_time)))
    merged = _still_runs(frames, window[0], end)
    shortest = MIN_HOLD_S / frames.frame_time
    holds = [r for r in merged if r[0] > window[1] - 1 and r[1] - r[0] >= shortest]
    if len(holds) < count:
        raise ValueError(f"guided step: {len(holds)} of its {count} held poses found in the "
                         f"{SEARCH_S:g} s after the calibration pose; do the step right after the "
                         f"pose and hold each of its poses still for half a second")
    return holds[:count]


@dataclass
class StepTurns:
    """Per sensor, each key-to-key turn: (measured rotation vector in the sensor's world, H-Anim
    axes with its north forward (3,), the step's horizontal axis (3,) unit, the step's angle about
    it (radians))."""
    turns: List[List[Tuple[np.ndarray, np.ndarray, float]]]
    holds: List[tuple]


def step_turns(skeleton, frames: Frames, step: GuidedStep, pose: str, window: tuple,
               hanim_readings, mean_rotation, sensor_joints: Sequence[int]) -> StepTurns:
    """What the step shows of each sensor (the module docstring's equation): the turns between
    its held poses as measured and as the step makes them. frames: assigned sensors;
    hanim_readings, mean_rotation: calibration_headings' (passed in, no import cycle)."""
    holds = find_holds(frames, window, len(step.keys))
    held = [hanim_readings(mean_rotation(frames.readings[a:b])) for a, b in [window] + holds]
    poses = [np.asarray(skeleton.pose_world_rotations(pose), np.float64)]
    poses += [key_pose_world(skeleton, key) for key in step.keys]
    out = [[] for _ in frames.segments]
    for k in range(1, len(held)):
        measured = qmath.to_rotvec(qmath.mul(held[k], qmath.conj(held[k - 1])))
        expected = qmath.to_rotvec(qmath.mul(poses[k], qmath.conj(poses[k - 1])))
        for i, j in enumerate(sensor_joints):
            horizontal = expected[j] * np.array([1.0, 0.0, 1.0])
            size = float(np.linalg.norm(horizontal))
            if size >= math.radians(MIN_TURN_DEG) and np.all(np.isfinite(measured[i])):
                out[i].append((measured[i], horizontal / size, size))
    return StepTurns(out, holds)


def step_residuals(turns, a) -> np.ndarray:
    """(..., 2 n) the step's residuals for one sensor's heading a (radians, array): for each turn
    the measured rotation vector brought into the performer's frame, m = Y(-a) d, across the
    step's axis h (the horizontal component perpendicular to it) and, when it turns the wrong way
    round, along it; in units of AXIS_SIGMA times the step's angle."""
    a = np.asarray(a, np.float64)
    out = []
    for measured, axis, size in turns:
        half = -a / 2
        yaw = np.stack([np.zeros_like(a), np.sin(half), np.zeros_like(a), np.cos(half)], -1)
        m = qmath.rotate(yaw, measured)
        across = m[..., 0] * axis[2] - m[..., 2] * axis[0]
        along = m[..., 0] * axis[0] + m[..., 2] * axis[2]
        scale = AXIS_SIGMA * size
        out += [across / scale, np.minimum(along, 0.0) / scale]
    return np.stack(out, -1) if out else np.zeros(a.shape + (0,))


def step_sigma(turns, a: float) -> float:
    """1 sigma (radians) of a heading from the step alone at a (inf: the step did not turn it)."""
    information = 0.0
    for measured, axis, size in turns:
        m = qmath.rotate(np.array([0.0, math.sin(-a / 2), 0.0, math.cos(-a / 2)]), measured)
        information += (float(np.hypot(m[0], m[2])) / (AXIS_SIGMA * size)) ** 2
    return 1.0 / math.sqrt(information) if information > 0 else math.inf
