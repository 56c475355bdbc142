# SPDX-License-Identifier: GPL-3.0-or-later
"""Which sensor is on which segment, found from the calibration pose and the motion after it
(`microcap assign TAKE --auto`, docs/calibration.md §1).

    result = auto_assign(skeleton, frames, pose="tpose")
    result.assignment       # {sensor name: segment}
    result.confidence       # {sensor name: 0..1}
    result.ambiguous        # [(sensor, sensor)] pairs the data cannot tell apart (then refuse)

Only what no sensor's own heading changes is used, so it works with per-sensor worlds (no
magnetometer, each sensor's heading unknown):
- gravity in each sensor's frame while the pose is held, against the segment's in the rig's pose
  with the strap sitting the suit's way (the sensor's axes along its segment's, within about
  45°): arms out in a T-pose against legs and trunk upright;
- how fast sensors turn against each other (their world angular velocities compared at the
  relative heading that fits them best): segments joined by one joint turn most alike, and a
  hinge's two segments turn against each other about one axis (knees, elbows);
- down a leg the sensors get steadier (the planted foot stands still through the stance);
- the legs' sides last, from the arms they swing against (each arm with the opposite leg).
The assignment minimises one cost over permutations (pairwise exchanges from several starts);
each sensor's confidence is the logistic of how much more the best assignment that moves it
costs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import qmath
from .calibration import find_still_window
from .frames import Frames
from .joint_accel import rates_from_orientations
from .joint_constraints import sensor_tree

# The 16-sensor suit the simulator straps (simulate.DEFAULT_SENSORS), LOA-1 segment names.
STANDARD_SEGMENTS = ("pelvis", "l5", "c4", "skull", "l_upperarm", "l_forearm", "l_carpal",
                     "r_upperarm", "r_forearm", "r_carpal", "l_thigh", "l_calf", "l_talus",
                     "r_thigh", "r_calf", "r_talus")
MOTION_SECONDS = 20.0          # motion read after the pose
MIN_MOTION_S = 5.0
MIN_CONFIDENCE = 0.6           # below this: refused as ambiguous, naming the sensors
GRAVITY_SIGMA_DEG = 25.0       # a strap's and a pose's slack; the cost stops growing at 90°
TREE_WEIGHT = 10.0             # the joints' relative turning, against the mean pair's
SIDE_WEIGHT = 4.0              # an arm swinging with the leg of its own side (a correlation)
LIMB_ROOT_WEIGHT = 0.2
# Steadiness (median over RMS angular speed) falls down a leg: thigh above shank above foot.
STEADIER_BELOW = ("calf", "talus")
STEADY_WEIGHT = 10.0
RATE_HZ = 20.0                 # angular velocities compared at this rate
HINGE_GRID_DEG = 15.0


@dataclass
class AutoAssignment:
    assignment: Dict[str, str]
    confidence: Dict[str, float]
    ambiguous: List[Tuple[str, str]] = field(default_factory=list)
    cost: float = 0.0
    warnings: List[str] = field(default_factory=list)


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1)


def pose_gravity(frames: Frames, window: tuple) -> np.ndarray:
    """(S, 3) the world's up in each sensor's frame, averaged over the pose (Z-up worlds)."""
    q = np.asarray(frames.readings[window[0]:window[1]], np.float64)
    up = qmath.rotate(qmath.conj(q), np.broadcast_to([0.0, 0.0, 1.0], q.shape[:-1] + (3,)))
    return _unit(np.nanmean(up, axis=0))


def segment_gravity(skeleton, pose: str, segments: Sequence[str]) -> np.ndarray:
    """(G, 3) up (H-Anim +Y) in each segment's frame in the rig's pose."""
    world = np.asarray(skeleton.pose_world_rotations(pose), np.float64)
    names, segs = list(skeleton.joint_names), list(skeleton.segment_names)
    rows = [world[names.index(s) if s in names else segs.index(s)] for s in segments]
    q = np.asarray(rows)
    return qmath.rotate(qmath.conj(q), np.broadcast_to([0.0, 1.0, 0.0], (len(rows), 3)))


def world_rates(frames: Frames, first: int, end: int):
    """(F, S, 3) sensor-frame and world-frame angular velocities over frames first:end, at about
    RATE_HZ: a difference over 0.1 s keeps 0.5° of reading noise from swamping a trunk's turn."""
    step = max(1, int(round(1.0 / (RATE_HZ * frames.frame_time))))
    q = np.asarray(frames.readings[first:end:step], np.float64)
    omega = rates_from_orientations(q, frames.frame_time * step)
    world = qmath.rotate(q, np.nan_to_num(omega))
    ok = np.all(np.isfinite(omega), axis=-1)
    return np.where(ok[..., None], omega, 0.0), np.where(ok[..., None], world, 0.0), ok


def relative_speed(world: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(S, S) RMS angular speed of each sensor against each other (rad/s), their worlds turned
    against each other about the vertical by the angle that fits best (closed form)."""
    w = world * ok[..., None]
    n = max(1, int(np.count_nonzero(np.all(ok, axis=1))))
    power = np.einsum("fsk,fsk->s", w, w) / n
    zz = np.einsum("fs,ft->st", w[..., 2], w[..., 2]) / n
    a = (np.einsum("fs,ft->st", w[..., 0], w[..., 0]) + np.einsum("fs,ft->st", w[..., 1], w[..., 1])) / n
    b = (np.einsum("fs,ft->st", w[..., 0], w[..., 1]) - np.einsum("fs,ft->st", w[..., 1], w[..., 0])) / n
    d = power[:, None] + power[None, :] - 2 * (zz + np.hypot(a, b))
    return np.sqrt(np.maximum(d, 0))


def hinge_misfit(sensor_rates: np.ndarray, world: np.ndarray, ok: np.ndarray,
                 frames_q: np.ndarray) -> np.ndarray:
    """(S, S) RMS of the relative angular velocity of sensor b against sensor a off the one axis
    (fixed in b's frame) it turns about most (rad/s), at the relative heading that fits best: a
    hinge (knee, elbow) turns about one axis, two segments not joined by one do not."""
    q = np.asarray(frames_q, np.float64)                                  # (F, S, 4)
    inv = qmath.conj(q)
    flat = np.zeros_like(world)
    flat[..., :2] = world[..., :2]
    perp = np.stack([-world[..., 1], world[..., 0], np.zeros_like(world[..., 0])], -1)
    vert = np.zeros_like(world)
    vert[..., 2] = world[..., 2]
    # a's world vectors seen in b's frame: (F, A, B, 3)
    def seen(v):
        return qmath.rotate(inv[:, None, :, :], v[:, :, None, :])
    a_, b_, c_ = seen(flat), seen(perp), seen(vert)
    both = (ok[:, :, None] & ok[:, None, :])[..., None]
    best = np.full(a_.shape[1:3], np.inf)
    for x in np.radians(np.arange(0.0, 360.0, HINGE_GRID_DEG)):
        rel = (sensor_rates[:, None, :, :] - c_ - math.cos(x) * a_ - math.sin(x) * b_) * both
        moment = np.einsum("fabi,fabj->abij", rel, rel) / max(1, len(rel))
        off = np.linalg.eigvalsh(moment)[..., :2].sum(axis=-1)
        best = np.minimum(best, off)
    return np.sqrt(np.maximum(best, 0.0))


def swing_correlation(sensor_rates: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(S, S) correlation of the sensors' turning about their own X (with the strap the suit's
    way, a limb's swing forward and back, whatever the sensor's heading)."""
    swing = sensor_rates[..., 0] * ok
    swing = swing - swing.mean(axis=0)
    norm = np.sqrt(np.sum(swing ** 2, axis=0))
    return (swing.T @ swing) / np.maximum(np.outer(norm, norm), 1e-12)


def steadiness(sensor_rates: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(S,) median over RMS of each sensor's angular speed. Down a leg it falls: the thigh turns
    nearly all the time, the shank turns over the planted foot through the stance, and the foot
    stands still through the stance and turns fast in the swing."""
    speed = np.linalg.norm(sensor_rates, axis=-1)
    out = np.zeros(speed.shape[1])
    for i in range(speed.shape[1]):
        v = speed[ok[:, i], i]
        rms = float(np.sqrt(np.mean(v ** 2))) if v.size else 0.0
        out[i] = float(np.median(v)) / rms if rms > 0 else 0.0
    return out


def _limb_part(segment: str) -> str:
    return segment[2:] if segment[:2] in ("l_", "r_") else segment


def _side(segment: str) -> int:
    """+1 left, -1 right, 0 neither."""
    return 1 if segment.startswith("l_") else -1 if segment.startswith("r_") else 0


def _swing_pairs(segments: Sequence[str]) -> List[Tuple[int, int, int]]:
    """(arm segment, thigh segment, +1 on one side, -1 on opposite sides): in a walk each arm
    swings with the opposite leg."""
    arms = [i for i, s in enumerate(segments) if _limb_part(s) in ("upperarm", "forearm")]
    thighs = [i for i, s in enumerate(segments) if _limb_part(s) == "thigh"]
    return [(a, t, _side(segments[a]) * _side(segments[t])) for a in arms for t in thighs]


@dataclass
class _Problem:
    segments: List[str]
    gravity: np.ndarray           # (S, G) cost of sensor i on segment s
    edges: List[Tuple[int, int]]  # (parent segment, child segment)
    edge_costs: List[np.ndarray]  # per edge: (S, S) cost of sensor a as its parent, b as its child
    swing: np.ndarray             # (S, S) swing_correlation
    swing_pairs: List[Tuple[int, int, int]]

    def cost(self, perm: np.ndarray) -> float:
        """perm[s] = the sensor on segment s."""
        total = float(np.sum(self.gravity[perm, np.arange(len(perm))]))
        for (p, c), cost in zip(self.edges, self.edge_costs):
            total += cost[perm[p], perm[c]]
        return total

    def side_score(self, perm: np.ndarray) -> float:
        """How much more each arm swings with the opposite leg than with its own (> 0: the legs'
        sides are right, < 0: they are the other way round)."""
        return -float(sum(same * self.swing[perm[a], perm[t]] for a, t, same in self.swing_pairs))


def _descend(problem: _Problem, perm: np.ndarray) -> Tuple[np.ndarray, float]:
    """Pairwise exchanges of segments' sensors while any lowers the cost."""
    best = problem.cost(perm)
    n = len(perm)
    improved = True
    while improved:
        improved = False
        for a in range(n):
            for b in range(a + 1, n):
                perm[a], perm[b] = perm[b], perm[a]
                c = problem.cost(perm)
                if c < best - 1e-12:
                    best, improved = c, True
                else:
                    perm[a], perm[b] = perm[b], perm[a]
    return perm, best


def _mirror(segments: Sequence[str]) -> List[int]:
    """For each segment, the index of its other side's (itself in the middle)."""
    out = []
    for s in segments:
        other = ("r_" + s[2:]) if s.startswith("l_") else ("l_" + s[2:]) if s.startswith("r_") else s
        out.append(segments.index(other) if other in segments else segments.index(s))
    return out


def _alternatives(problem: _Problem, perm: np.ndarray):
    """Every assignment one exchange or one limb's side away: (cost, segments whose sensor moved)."""
    n = len(perm)
    for a in range(n):
        for b in range(a + 1, n):
            alt = perm.copy()
            alt[a], alt[b] = alt[b], alt[a]
            yield problem.cost(alt), (a, b)
    mirror = _mirror(problem.segments)
    limbs = {}
    for s, name in enumerate(problem.segments):
        if name.startswith("l_"):
            limb = "arm" if _limb_part(name) in ("upperarm", "forearm", "carpal") else "leg"
            limbs.setdefault(limb, []).append(s)
    for limb in limbs.get("arm", []) and [limbs["arm"]]:  # the legs' sides: solve_problem
        alt = perm.copy()
        for s in limb:
            alt[s], alt[mirror[s]] = perm[mirror[s]], perm[s]
        yield problem.cost(alt), tuple(limb) + tuple(mirror[s] for s in limb)


def _greedy(cost: np.ndarray) -> np.ndarray:
    """perm[s] = sensor, taking the cheapest (sensor, segment) left each time."""
    cost = cost.copy()
    perm = np.full(cost.shape[1], -1)
    for _ in range(cost.shape[1]):
        i, s = np.unravel_index(np.argmin(cost), cost.shape)
        perm[s] = i
        cost[i, :] = np.inf
        cost[:, s] = np.inf
    return perm


def build_problem(skeleton, frames: Frames, pose: str, window: tuple,
                  segments: Sequence[str]) -> _Problem:
    segments = list(segments)
    g = pose_gravity(frames, window)
    gs = segment_gravity(skeleton, pose, segments)
    angle = np.degrees(np.arccos(np.clip(g @ gs.T, -1, 1)))
    gravity = 0.5 * (np.minimum(angle, 90.0) / GRAVITY_SIGMA_DEG) ** 2
    end = min(len(frames.times), window[1] + int(round(MOTION_SECONDS / frames.frame_time)))
    sensor_rates, world, ok = world_rates(frames, window[1], end)
    speed = relative_speed(world, ok)
    steady = steadiness(sensor_rates, ok)
    step = max(1, int(round(1.0 / (RATE_HZ * frames.frame_time))))
    hinge = hinge_misfit(sensor_rates, world, ok, frames.readings[window[1]:end:step])
    off = speed[~np.eye(len(speed), dtype=bool)]
    scale = float(np.mean(off)) if off.size and np.mean(off) > 0 else 1.0
    reference, edges = sensor_tree(skeleton, segments)
    pairs, edge_costs = [], []
    for e in edges:
        if not e.constrained:
            continue
        # [a, b]: sensor a above, sensor b below. A limb's root joint (shoulder, hip) turns the
        # most and says least about which trunk sensor it hangs from: it weighs less.
        weight = LIMB_ROOT_WEIGHT if _limb_part(segments[e.child]) in ("upperarm", "thigh") else 1.0
        cost = TREE_WEIGHT * weight * (hinge if e.hinge else speed) / scale
        if _limb_part(segments[e.child]) in STEADIER_BELOW:
            cost = cost + STEADY_WEIGHT * np.maximum(0.0, steady[None, :] - steady[:, None])
        pairs.append((e.parent, e.child))
        edge_costs.append(cost)
    return _Problem(segments, gravity, pairs, edge_costs, swing_correlation(sensor_rates, ok),
                    _swing_pairs(segments))


def solve_problem(problem: _Problem, names: Sequence[str], starts: int = 24,
                  seed: int = 0) -> AutoAssignment:
    rng = np.random.default_rng(seed)
    best_perm, best = None, math.inf
    for k in range(starts):
        noise = rng.uniform(0, 2.0 if k else 0.0, problem.gravity.shape)
        perm, cost = _descend(problem, _greedy(problem.gravity + noise))
        if cost < best - 1e-12:
            best_perm, best = perm.copy(), cost
    # The sides of the legs: nothing above tells a left leg from a right one (mirror images
    # turn alike), so they are set last by the arms (sided by gravity in the pose) they swing
    # against, with their own confidence.
    mirror = _mirror(problem.segments)
    legs = [s for s, name in enumerate(problem.segments)
            if name.startswith("l_") and _limb_part(name) in ("thigh", "calf", "talus")]
    side = problem.side_score(best_perm)
    if side < 0:
        flipped = best_perm.copy()
        for s in legs:
            flipped[s], flipped[mirror[s]] = best_perm[mirror[s]], best_perm[s]
        best_perm, best, side = flipped, problem.cost(flipped), -side
    margin = np.full(len(best_perm), math.inf)
    closest = [None] * len(best_perm)
    for cost, moved in _alternatives(problem, best_perm):
        for s in moved:
            if cost - best < margin[s]:
                margin[s], closest[s] = cost - best, moved
    for s in legs:  # the legs' side: its own evidence, not the cost (which cannot see it)
        margin[s] = margin[mirror[s]] = min(margin[s], SIDE_WEIGHT * side)
        closest[s] = closest[mirror[s]] = (s, mirror[s])
    confidence = 1.0 / (1.0 + np.exp(-np.maximum(margin, 0)))
    assignment = {names[best_perm[s]]: problem.segments[s] for s in range(len(best_perm))}
    conf = {names[best_perm[s]]: float(confidence[s]) for s in range(len(best_perm))}
    ambiguous = []
    for s in range(len(best_perm)):
        if confidence[s] < MIN_CONFIDENCE and closest[s] is not None:
            pair = tuple(sorted({names[best_perm[t]] for t in closest[s]}))
            if pair not in ambiguous:
                ambiguous.append(pair)
    return AutoAssignment(assignment, conf, ambiguous, best)


class AssignError(ValueError):
    """The take cannot be assigned: too little motion, a suit the method does not know, or two
    sensors the data cannot tell apart (named; `result` then holds what was found)."""

    def __init__(self, message: str, result: Optional["AutoAssignment"] = None):
        super().__init__(message)
        self.result = result



def auto_assign(skeleton, frames: Frames, pose: str = "tpose", window: Optional[tuple] = None,
                segments: Optional[Sequence[str]] = None) -> AutoAssignment:
    """Finds the segment of every sensor of `frames` (assigned or not) from the held `pose`
    (a rig pose, held in the stillest second of the first 10 s unless `window` names its frames)
    and the motion after it. `segments`: the segments the suit's sensors are on (default the
    16-sensor suit, STANDARD_SEGMENTS). The result's `ambiguous` is non-empty when two sensors
    cannot be told apart; a caller must not write such an assignment."""
    segments = list(STANDARD_SEGMENTS if segments is None else segments)
    n = len(frames.names)
    if n != len(segments):
        raise AssignError(f"the take has {n} sensors and the suit {len(segments)} segments "
                          f"({', '.join(segments)}); name the suit's segments (--segments)")
    known = set(skeleton.segment_names) | set(skeleton.joint_names)
    unknown = [s for s in segments if s not in known]
    if unknown or len(set(segments)) != len(segments):
        raise AssignError(f"segments {', '.join(unknown) or 'repeated'}: expected each of the rig "
                          f"'{skeleton.name}''s segments at most once")
    if pose not in skeleton.pose_names:
        raise AssignError(f"rig '{skeleton.name}' has no pose '{pose}' (poses: "
                          f"{', '.join(skeleton.pose_names)})")
    if window is None:
        window = find_still_window(frames)
    silent = [frames.names[i] for i in range(n)
              if not np.isfinite(frames.readings[window[0]:window[1], i, 0]).any()]
    if silent:
        raise AssignError(f"sensor {', '.join(silent)} reads nothing while the pose is held; "
                          f"cannot assign it")
    after = (len(frames.times) - window[1]) * frames.frame_time
    if after < MIN_MOTION_S:
        raise AssignError(f"only {after:.1f} s follow the pose; walk and swing the arms for "
                          f"{MOTION_SECONDS:.0f} s after it so the sensors can be told apart")
    problem = build_problem(skeleton, frames, pose, window, segments)
    return solve_problem(problem, frames.names)


def _sensor_keys(take: dict) -> List[str]:
    """How assign_segments names each sensor: its name where unique, else its protocol id."""
    sensors = list(take["sensors"].values())
    labels = [s["name"] or f"sensor {s['sensor_key']}" for s in sensors]
    return [label if labels.count(label) == 1 else str(s["sensor_key"])
            for label, s in zip(labels, sensors)]


def assign_take(path: str, rig: str = "hanim/loa1", pose: str = "tpose",
                segments: Optional[Sequence[str]] = None, write: bool = True) -> AutoAssignment:
    """auto_assign on a take file; with write, stores the assignment in the take (as
    `microcap assign` does) unless it is ambiguous, in which case nothing is written and
    AssignError names the sensors."""
    from .frames import frames_from_take
    from .rig import load_skeleton
    from .take import assign_segments, read_take

    skeleton = load_skeleton(rig)
    take = read_take(path)
    frames = frames_from_take(take)
    result = auto_assign(skeleton, frames, pose, segments=segments)
    if result.ambiguous:
        raise AssignError(describe_ambiguity(result), result)
    if write:
        keys = dict(zip(frames.names, _sensor_keys(take)))
        assign_segments(path, {keys[name]: seg for name, seg in result.assignment.items()},
                        list(skeleton.segment_names))
    return result


def describe_ambiguity(result: AutoAssignment) -> str:
    """Why nothing is written: the sensors that cannot be told apart, each with the segment it
    would be on, and what to do."""
    def named(sensors):
        return " and ".join(f"{n} ({result.assignment.get(n, '?')}?)" for n in sensors)
    pairs = "; ".join(named(pair) for pair in result.ambiguous)
    return (f"cannot tell apart {pairs} (confidence below {MIN_CONFIDENCE:.2f}); nothing written. "
            f"Hold the pose, then walk and swing the arms for {MOTION_SECONDS:.0f} s, or name "
            f"those sensors by hand (microcap assign TAKE SENSOR=SEGMENT)")


def report_lines(result: AutoAssignment) -> List[str]:
    """One line per sensor: its segment and confidence, the least sure first."""
    order = sorted(result.assignment, key=lambda k: result.confidence[k])
    return [f"{name}: {result.assignment[name]} (confidence {result.confidence[name]:.3f})"
            for name in order]
