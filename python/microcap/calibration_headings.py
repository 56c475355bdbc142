# SPDX-License-Identifier: GPL-3.0-or-later
"""Each sensor's heading at calibration, for sensors without a shared north (docs/calibration.md,
"Sensors without a shared north"; the first stage of worlds.py).

A held pose cannot show a sensor's heading: turning it turns the sensor's mounting the other way
and the pose still comes out exact. What it changes is the motion that follows: with sensor i's
world turned by a_i (about the vertical) against the performer's facing, its segment's
orientation comes out as

    q_HB_i(t) = Y(-a_i) A_i(t) Y(a_i) B_i T_i(τ_i)

A_i(t) = P_i(t) P_i°* the sensor's own turn since the pose (its readings in H-Anim axes), B_i the
pose's segment orientation, T_i a turn by τ_i about the segment's own axis (how far the performer's
limb was twisted from the rig's pose: palms, feet; refine_mounting_twists's job in a shared world,
here estimated with the heading because both turn a segment that was upright in the pose about the
same axis). The joints (joint_constraints.py) then say which a_i, τ_i fit: hinges strongly (both
sensors), ranges and twist priors weakly. Searched over the whole circle (a 2-D search per hinge,
then sweeps that turn a sensor alone or with everything below it), then refined by damped
Gauss-Newton on all of them at once; the inverse of its information matrix gives each sensor's
sigma.

    headings = calibration_headings(skeleton, frames, "tpose", window)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from . import qmath
from .frames import Frames
from .guided_step import step_residuals, step_sigma, step_turns
from .heading import ENU_TO_HANIM
from .joint_accel import EdgeAccel, accel_edges, centre_terms, heading_profile
from .joint_constraints import (CORR_S, EdgeScales, Edge, about_axis, bone_axes, edge_components,
                                edge_residuals, edge_terms, sensor_joints, sensor_tree, wrap, yaw)

# Stage one reads the motion of this many seconds after the pose, at most CAL_FRAMES frames.
CAL_SECONDS = 30.0
CAL_FRAMES = 300
# How far a performer's limbs are twisted from the rig's pose, 1 sigma.
TWIST_SIGMA = math.radians(20.0)
# The joint-centre cost is tabulated at this step (degrees) of relative heading; the lever arms
# start from 0, within this (metres).
ACCEL_GRID_DEG = 2.0
STAGE_LEVER_SIGMA_M = 0.3
# Within this of its best relative heading the constraint is taken as quadratic.
NEAR = math.radians(10.0)
# How well two fitted joint centres place a bone (metres, 1 sigma), soft tissue included. Only
# bones level in the pose (within asin(LEVEL)) are used: an upright one shows no heading.
BONE_SIGMA_M = 0.02
LEVEL = 0.5
# A joint whose model puts two step-pinned sensors this many of the step's sigmas from what the
# step says is overruled by the step (overrule_edges).
OVERRULE_SIGMAS = 3.0
STEP_PINNED = math.radians(8.0)     # both sensors' step sigmas together, at most


def hanim_readings(readings: np.ndarray) -> np.ndarray:
    """Readings (..., 4) in H-Anim axes with the sensors' north forward: q_HW0 R."""
    return qmath.mul(np.asarray(ENU_TO_HANIM, np.float64), np.asarray(readings, np.float64))


def mean_rotation(q: np.ndarray) -> np.ndarray:
    """Normalised sum in one hemisphere over axis 0 of (N, ..., 4), NaN rows ignored."""
    q = np.asarray(q, np.float64)
    ok = np.isfinite(q[..., 0])
    first = np.argmax(ok, axis=0)
    ref = np.take_along_axis(q, first[None, ..., None], axis=0)[0]
    sign = np.where(np.sum(np.where(ok[..., None], q, 0.0) * ref, axis=-1) < 0, -1.0, 1.0)
    total = np.sum(np.where(ok[..., None], q * sign[..., None], 0.0), axis=0)
    return qmath.normalize(total)


@dataclass
class CalibrationHeadings:
    """Stage one's result, per sensor: its heading at calibration against the performer's facing
    and its segment twist (radians), the sigma of its heading against the sensor above it in the
    tree (radians; 0 for the reference)."""
    headings: np.ndarray
    twists: np.ndarray
    sigma: np.ndarray
    reference: int
    edges: List[Edge]
    window: tuple
    seconds: float                  # of motion read
    scales: List[EdgeScales]
    levers: List[Optional[np.ndarray]]   # per edge: the joint-centre lever arms (6,), or None
    warnings: List[str] = field(default_factory=list)
    # With a guided step: per sensor the 1 sigma (radians) of its heading from the step alone
    # (inf: the step did not turn it); None without one.
    step_sigma: Optional[np.ndarray] = None
    # The frame where the take's own motion starts: the pose's window's end, or after the step.
    motion_start: int = 0


class _Model:
    """The calibration-stage model (module docstring) over a sample of frames after the pose."""

    def __init__(self, skeleton, frames: Frames, pose: str, window: tuple, rows, seconds, step=None):
        self.reference, self.edges = sensor_tree(skeleton, frames.segments)
        # The guided step's turns per sensor (guided_step.py): what it says of each heading.
        self.step = None if step is None else step_turns(
            skeleton, frames, step, pose, window, hanim_readings, mean_rotation,
            sensor_joints(skeleton, frames.segments))
        # Edges whose joint model (ranges, locked axes) the guided step overrules (overrule_edges).
        self.overruled = [False] * len(self.edges)
        self.step_alone = self.step_pinned = None
        pose_world = np.asarray(skeleton.pose_world_rotations(pose), np.float64)
        p0 = mean_rotation(hanim_readings(frames.readings[window[0]:window[1]]))
        sample = hanim_readings(frames.readings[rows])
        self.held = p0                                                            # (S, 4)
        self.turns = qmath.mul(sample, qmath.conj(p0)[None])                      # (F, S, 4)
        self.centres = np.asarray(skeleton.rest_positions, np.float64)
        self.joints = sensor_joints(skeleton, frames.segments)
        # Per sensor: (segment-frame unit vector between two joint centres, the same measured in
        # the sensor's frame from its fitted lever arms, sigma radians) (bone_directions).
        self.bones: List[list] = [[] for _ in frames.segments]
        self.pose = pose_world[sensor_joints(skeleton, frames.segments)]          # (S, 4)
        self.axes = bone_axes(skeleton, frames.segments)
        # How upright each segment's axis stood in the pose (the cosine with the vertical).
        self.upright = np.array([0.0 if x is None else float(qmath.rotate(self.pose[i], x)[1])
                                 for i, x in enumerate(self.axes)])
        self.seconds = seconds
        self.scales = [EdgeScales() for _ in self.edges]
        self.count = len(frames.segments)
        # The joint-centre constraint, where the take has accelerations: a cost of each edge's
        # relative heading alone (joint_accel.heading_profile), looked up by interpolation.
        self.accel_grid = _grid(ACCEL_GRID_DEG)
        self.accel_fit: List[Optional[tuple]] = [None] * len(self.edges)
        self.accel_cost: List[Optional[np.ndarray]] = [None] * len(self.edges)
        self.accel: List[Optional[EdgeAccel]] = [None] * len(self.edges)
        usable = accel_edges(self.edges, frames)
        self.lever_fits: List[Optional[EdgeAccel]] = [None] * len(self.edges)
        if any(usable):
            every = np.arange(rows[0], rows[-1] + 1)
            every = every[np.all(np.isfinite(frames.readings[every, :, 0]), axis=1)]
            span = slice(every[0], every[-1] + 1)
            rates = None if frames.angular_rates is None else frames.angular_rates[span]
            design = centre_terms(hanim_readings(frames.readings[span]), frames.accelerations[span],
                                  rates, frames.frame_time)
            weight = max(seconds / CORR_S, 1.0) / len(rows)

            def constraint(k, at):
                e, pick = self.edges[k], at - every[0]
                spacing = max(float(np.median(np.diff(at))), 1.0) * frames.frame_time
                return EdgeAccel(design[0][pick, e.parent], design[1][pick, e.parent],
                                 design[0][pick, e.child], design[1][pick, e.child],
                                 np.zeros(6), STAGE_LEVER_SIGMA_M, max(CORR_S / spacing, 1.0))

            self.accel_fit: List[Optional[tuple]] = [None] * len(self.edges)
            for k in range(len(self.edges)):
                if not usable[k]:
                    continue
                accel = constraint(k, rows)
                if accel.valid.sum() < 20:
                    continue
                self.accel_cost[k], _ = heading_profile(accel, self.accel_grid, weight)
                self.accel[k] = accel
                x0, information = _minimum(self.accel_grid, self.accel_cost[k])
                # Each half of the stretch on its own: how far apart their headings fall is the
                # honest measure of the constraint's precision (its errors are correlated over
                # far longer than noise is), where it says more than the curvature.
                halves = []
                for part in (rows[: len(rows) // 2], rows[len(rows) // 2:]):
                    local = x0 + np.radians(np.arange(-10.0, 10.25, 0.5))
                    cost, _ = heading_profile(constraint(k, part), local, 2 * weight)
                    halves.append(_minimum(local, cost, periodic=False)[0])
                spread = (halves[0] - halves[1]) / 2
                self.accel_fit[k] = (x0, 1.0 / max(1.0 / information, spread ** 2))
                # Every frame of the stretch for the lever arms themselves (bone_directions).
                self.lever_fits[k] = constraint(k, every)

    def accel_residual(self, k: int, a_p, a_c) -> Optional[np.ndarray]:
        """(..., 1) the joint-centre constraint on the relative heading x = a_c - a_p: sqrt(I) (x -
        x0) near its best x0 (I its information), far from it the square root of twice its cost
        (the table's, scaled to I)."""
        table = self.accel_cost[k]
        if table is None:
            return None
        x0, information = self.accel_fit[k]
        x = wrap(np.asarray(a_c, np.float64) - np.asarray(a_p, np.float64))
        d = wrap(x - x0)
        grid = np.concatenate([self.accel_grid, [self.accel_grid[0] + 2 * math.pi]])
        cost = np.interp(x, grid, np.concatenate([table, table[:1]]))
        curvature = _minimum(self.accel_grid, table)[1]
        far = np.sqrt(2 * np.maximum(cost, 0.0) * information / curvature)
        return np.where(np.abs(d) < NEAR, math.sqrt(information) * d, far)[..., None]

    def segment(self, i: int, a, tau=0.0) -> np.ndarray:
        """q_HB of sensor i (..., F, 4) for headings a and twists tau (broadcasting arrays)."""
        a = np.asarray(a, np.float64)[..., None]
        turned = qmath.mul(qmath.mul(yaw(-a), self.turns[:, i]), yaw(a))
        return qmath.mul(turned, self.pose_segment(i, np.asarray(tau, np.float64)[..., None]))

    def pose_segment(self, i: int, tau) -> np.ndarray:
        if self.axes[i] is None:
            return np.broadcast_to(self.pose[i], np.shape(tau) + (4,))
        return qmath.mul(self.pose[i], about_axis(self.axes[i], tau))

    def residuals(self, k: int, a_p, t_p, a_c, t_c) -> np.ndarray:
        e = self.edges[k]
        accel = self.accel_residual(k, a_p, a_c)
        if accel is not None:
            # The joint-centre constraint is physics; the joint's ranges and locked axes are the
            # rig's model of a person, which a real joint (or a recording made on another
            # skeleton) follows only roughly: where the physics is measured it decides alone.
            return np.broadcast_to(accel, np.broadcast_shapes(np.shape(a_p), np.shape(a_c)) + (1,))
        components = edge_components(e, self.segment(e.parent, a_p, t_p), self.segment(e.child, a_c, t_c))
        pose = edge_components(e, self.pose_segment(e.parent, np.asarray(t_p, np.float64)),
                               self.pose_segment(e.child, np.asarray(t_c, np.float64)))
        out = edge_residuals(e, self.scales[k], components, pose, self.seconds)
        return 0.0 * out if self.overruled[k] else out

    def cost(self, k, a_p, a_c, t_p=0.0, t_c=0.0) -> np.ndarray:
        return 0.5 * np.sum(self.residuals(k, a_p, t_p, a_c, t_c) ** 2, axis=-1)

    def sensor_residuals(self, i: int, a, tau) -> np.ndarray:
        """(..., n) what sensor i says alone: its twist against the prior, and each bone its
        lever arms measured (the vector between two joint centres of its segment, in its own
        frame) against where the mounting q_SB = P_i°* Y(a) B_i T(tau) puts it."""
        a, tau = np.asarray(a, np.float64), np.asarray(tau, np.float64)
        out = [(tau / TWIST_SIGMA)[..., None]]
        if self.step is not None and self.step.turns[i]:
            out.append(step_residuals(self.step.turns[i], a))
        if self.bones[i]:
            mounting = qmath.mul(qmath.mul(qmath.conj(self.held[i]), yaw(a)), self.pose_segment(i, tau))
            for segment_vector, measured, whiten in self.bones[i]:
                out.append((qmath.rotate(mounting, segment_vector) - measured) @ whiten.T)
        return np.concatenate([np.broadcast_to(o, np.broadcast_shapes(a.shape, tau.shape) + o.shape[-1:])
                               for o in out], axis=-1)

    def sensor_cost(self, i: int, a, tau=0.0) -> np.ndarray:
        return 0.5 * np.sum(self.sensor_residuals(i, a, tau) ** 2, axis=-1)

    def total(self, a: np.ndarray, tau: np.ndarray) -> float:
        return float(sum(self.cost(k, a[e.parent], a[e.child], tau[e.parent], tau[e.child])
                         for k, e in enumerate(self.edges))
                     + sum(self.sensor_cost(i, a[i], tau[i]) for i in range(self.count)))

    def bone_directions(self, a: np.ndarray) -> None:
        """Measures each sensed segment's bones from the joint-centre constraint: the lever arms
        fitted at the current relative headings give the joint centres of the segment in the
        sensor's frame, and the vector between two of them is a bone of the rig seen from the
        sensor, whatever the strap point. Where the bone was level in the pose (arms in a T-pose,
        the hips across the pelvis, the shoulders across the chest) it shows the sensor's
        heading itself; upright ones are left out (they show none, and their fits are the
        poorest: two segments turning almost as one)."""
        ends = [[] for _ in range(self.count)]      # per sensor: (joint, lever arm, covariance)
        for k, e in enumerate(self.edges):
            accel = self.lever_fits[k]
            if accel is None or not math.isfinite(accel.fit(float(wrap(a[e.child] - a[e.parent])))):
                continue
            ends[e.parent].append((e.joint, accel.lever[:3], accel.covariance[:3, :3]))
            ends[e.child].append((e.joint, accel.lever[3:], accel.covariance[3:, 3:]))
        for i, found in enumerate(ends):
            self.bones[i] = []
            for n in range(len(found)):
                for m in range(n + 1, len(found)):
                    (j1, r1, c1), (j2, r2, c2) = found[n], found[m]
                    segment_vector = self.centres[j2] - self.centres[j1]
                    measured = r2 - r1
                    length = float(np.linalg.norm(segment_vector))
                    size = float(np.linalg.norm(measured))
                    level = abs(qmath.rotate(self.pose[i], segment_vector)[1]) < LEVEL * length
                    if length < 0.05 or size < 0.5 * length or not level:
                        continue
                    # Whitened by the two fits' covariance (what the motion left unseen weighs
                    # nothing), soft tissue on top; compared as directions (the subject's
                    # proportions are not the rig's).
                    covariance = (c1 + c2 + BONE_SIGMA_M ** 2 * np.eye(3)) / size ** 2
                    whiten = np.linalg.inv(np.linalg.cholesky(covariance))
                    self.bones[i].append((segment_vector / length, measured / size, whiten))

    def locked_scatter(self, k: int, a_p, a_c, t_p=0.0, t_c=0.0) -> float:
        """RMS of the edge's locked residuals at the given headings (at least 0.3 degrees)."""
        e = self.edges[k]
        components = edge_components(e, self.segment(e.parent, a_p, t_p), self.segment(e.child, a_c, t_c))
        pose = edge_components(e, self.pose_segment(e.parent, t_p), self.pose_segment(e.child, t_c))
        locked = edge_terms(e, components, pose)[0]
        return max(float(np.sqrt(np.mean(locked ** 2))), math.radians(0.3))


def _minimum(grid: np.ndarray, cost: np.ndarray, periodic: bool = True):
    """(x, information): the least of a tabulated cost, refined by a parabola through it and its
    two neighbours, and the parabola's curvature."""
    m = int(np.argmin(cost))
    n = len(cost)
    if not periodic:
        m = min(max(m, 1), n - 2)
    lo, mid, hi = cost[(m - 1) % n], cost[m], cost[(m + 1) % n]
    step = float(grid[1] - grid[0])
    curvature = max((lo - 2 * mid + hi) / step ** 2, 1e-9)
    shift = float(np.clip(0.5 * (lo - hi) / (lo - 2 * mid + hi + 1e-18), -1.0, 1.0)) * step
    return float(wrap(grid[m] + shift)), curvature


def _grid(step_deg: float) -> np.ndarray:
    return np.radians(np.arange(-180.0, 180.0, step_deg))


def _subtrees(edges: List[Edge], count: int) -> List[List[int]]:
    """Each sensor and every sensor below it."""
    children = [[] for _ in range(count)]
    for e in edges:
        children[e.parent].append(e.child)
    out = []
    for i in range(count):
        stack, members = [i], []
        while stack:
            j = stack.pop()
            members.append(j)
            stack += children[j]
        out.append(members)
    return out


def _initial(model: _Model, a: Optional[np.ndarray] = None,
             tau: Optional[np.ndarray] = None) -> np.ndarray:
    """Headings to start from, searched over the whole circle (module docstring): a 2-D search
    over each hinge's two sensors (their relative heading), then, sweeping from the leaves up, each
    sensor turned alone and each turned together with everything below it (a limb's common
    heading, which a hinge whose axis was upright in the pose cannot see, is then decided by the
    joints above it), while the total cost falls."""
    count = model.count
    grid = _grid(15.0)
    searched = a is not None
    a = np.zeros(count) if a is None else a.copy()
    tau = np.zeros(count) if tau is None else tau
    for k, e in enumerate(model.edges):
        if e.hinge and not searched:
            costs = model.cost(k, grid[:, None], grid[None, :])
            i, j = np.unravel_index(int(np.argmin(costs)), costs.shape)
            a[e.child] = a[e.parent] + wrap(grid[j] - grid[i])
            # The best this joint can do alone says how good a hinge it is (one the motion turns
            # about a locked axis, or a sensor on a segment the rig does not have, weighs less).
            model.scales[k].locked_sigma = model.locked_scatter(k, grid[i], grid[j])
    subtrees = _subtrees(model.edges, count)
    order = sorted(range(count), key=lambda i: len(subtrees[i]))     # leaves first
    touching = [[k for k, e in enumerate(model.edges) if e.child in members] for members in subtrees]
    single = [[k for k, e in enumerate(model.edges) if i in (e.parent, e.child)] for i in range(count)]
    zero = len(grid) // 2                                            # grid[zero] is no turn
    for _ in range(4):
        moved = False
        for i in order:
            for members, edges in (([i], single[i]), (subtrees[i], touching[i])):
                if not edges and not model.bones[members[0]] and not (
                        model.step and model.step.turns[members[0]]):
                    continue
                costs = np.zeros(len(grid))
                for k in edges:
                    e = model.edges[k]
                    costs += model.cost(k, a[e.parent] + grid * (e.parent in members),
                                        a[e.child] + grid * (e.child in members), tau[e.parent], tau[e.child])
                for m in members:
                    costs += model.sensor_cost(m, a[m] + grid, tau[m])
                best = int(np.argmin(costs))
                if costs[best] < costs[zero] - 1e-9:
                    a[members] = wrap(a[members] + grid[best])
                    moved = True
        if not moved:
            break
    return a


def _refine(model: _Model, a: np.ndarray, tau: np.ndarray, iterations: int = 20):
    """Levenberg-Marquardt over every sensor's heading a and twist (sensors without a segment axis
    keep theirs at 0), forward-difference Jacobians per edge and sensor. The twist is carried as
    s = tau + c a, c how upright the segment stood in the pose (model.upright): a segment upright
    in the pose turned by a about the vertical is the same as twisted by a about its axis, so
    with s held a heading moves along the valley the hinges leave, not across it. Returns
    (a, tau, information about (a, s))."""
    count = model.count
    up = model.upright
    free = np.array([[True, model.axes[i] is not None] for i in range(count)]).reshape(-1)
    x = np.stack([a, tau + up * a], axis=1).reshape(-1)
    step = math.radians(0.2)

    def unpack(v):
        v = v.reshape(count, 2)
        return v[:, 0], v[:, 1] - up * v[:, 0]

    def linearise(v):
        jtj = np.zeros((2 * count, 2 * count))
        jtr = np.zeros(2 * count)
        blocks = [(model.residuals, k, [e.parent, e.child]) for k, e in enumerate(model.edges)
                  if e.constrained]
        blocks += [(model.sensor_residuals, i, [i]) for i in range(count)]
        for function, key, members in blocks:
            cols = np.array([[2 * m, 2 * m + 1] for m in members]).reshape(-1)

            def evaluate(w):
                args = []
                for n, m in enumerate(members):
                    args += [w[2 * n], w[2 * n + 1] - up[m] * w[2 * n]]
                return function(key, *args)

            base_args = v[cols]
            base = evaluate(base_args)
            jac = np.stack([(evaluate(base_args + step * np.eye(len(cols))[n]) - base) / step
                            for n in range(len(cols))], axis=1)
            jtj[np.ix_(cols, cols)] += jac.T @ jac
            jtr[cols] += jac.T @ base
        return jtj, jtr

    lam = 1e-2
    current = model.total(*unpack(x))
    for _ in range(iterations):
        jtj, jtr = linearise(x)
        h = jtj[np.ix_(free, free)]
        improved = False
        for _ in range(8):
            move = np.zeros_like(x)
            move[free] = -np.linalg.solve(h + lam * (np.diag(np.diag(h)) + 1e-6 * np.eye(len(h))),
                                          jtr[free])
            move = np.clip(move, -math.radians(20), math.radians(20))
            trial = x + move
            cost = model.total(*unpack(trial))
            if cost < current:
                x, current, lam, improved = trial, cost, lam * 0.3, True
                break
            lam *= 10
        if not improved or np.max(np.abs(move)) < math.radians(0.01):
            break
    a, tau = unpack(x)
    return wrap(a), tau.copy(), linearise(x)[0]


def _valley(model: _Model, a: np.ndarray, tau: np.ndarray, reach_deg: float = 20.0):
    """Every heading turned together by the best of a fine range of angles, the twists of
    upright segments turned with them (s held, _refine): the performer's facing, which only
    segments level in the pose and the twist priors show, can sit in a shallow valley the
    Gauss-Newton does not cross."""
    turns = np.radians(np.arange(-reach_deg, reach_deg + 0.5, 1.0))
    costs = [model.total(a + g, tau - model.upright * g) for g in turns]
    g = turns[int(np.argmin(costs))]
    return a + g, tau - model.upright * g


def overrule_edges(model: _Model, a: Optional[np.ndarray] = None) -> List[int]:
    """Where the guided step decides alone (model.overruled), over edges without accelerations
    whose two sensors the step pins (to STEP_PINNED): a joint's ranges and locked axes are the
    rig's model of a person, which this performer's joint (a neck beyond the rig's range, a wrist
    that twists) may not follow, while the step is measured. With a None (before the solve): every
    such 3-DOF joint (its ranges bias far more than they add). With the solved headings a: each
    such hinge whose relative heading lies more than OVERRULE_SIGMAS of the step's sigma from what
    the step alone says. Returns the edges newly marked."""
    if model.step_alone is None:
        grid = np.radians(np.arange(-180.0, 180.0, 0.25))
        model.step_alone = np.array([grid[int(np.argmin(np.sum(step_residuals(t, grid) ** 2, axis=-1)))]
                                     if t else math.nan for t in model.step.turns])
        model.step_pinned = np.array([step_sigma(t, float(x)) if t else math.inf
                                      for t, x in zip(model.step.turns, model.step_alone)])
    alone, sigma = model.step_alone, model.step_pinned
    out = []
    for k, e in enumerate(model.edges):
        spread = math.hypot(sigma[e.parent], sigma[e.child])
        if (model.overruled[k] or not e.constrained or model.accel_cost[k] is not None
                or not spread <= STEP_PINNED or e.hinge != (a is not None)):
            continue
        if a is not None:
            gap = abs(float(wrap((a[e.child] - a[e.parent]) - (alone[e.child] - alone[e.parent]))))
            if not gap > OVERRULE_SIGMAS * spread:
                continue
        model.overruled[k] = True
        out.append(k)
    return out


def motion_after(frames: Frames, window: tuple, seconds: float, max_frames: int):
    """(rows (F,) of frames after the pose where every sensor reads, thinned; seconds spanned)."""
    end = min(len(frames.times), window[1] + int(round(seconds / frames.frame_time)))
    rows = window[1] + np.flatnonzero(np.all(np.isfinite(frames.readings[window[1]:end, :, 0]), axis=1))
    span = len(rows) * frames.frame_time
    return rows[:: max(1, len(rows) // max_frames)], span


def calibration_headings(skeleton, frames: Frames, pose: str, window: tuple,
                         seconds: float = CAL_SECONDS, step=None) -> Optional[CalibrationHeadings]:
    """Each sensor's heading at calibration against the performer's facing, and its segment's
    twist (module docstring), from the `seconds` of motion after the pose's `window` and, with
    a guided step (guided_step.GuidedStep, done right after the pose), what its turns say.
    frames: assigned sensors only. None when fewer than 10 frames follow the pose; ValueError
    when the step's held poses are not found."""
    rows, span = motion_after(frames, window, seconds, CAL_FRAMES)
    if len(rows) < 10:
        return None
    model = _Model(skeleton, frames, pose, window, rows, span, step)
    if model.step is not None:
        overrule_edges(model)
    a = _initial(model)
    tau = np.zeros(model.count)
    if any(accel is not None for accel in model.accel):
        a, tau, _ = _refine(model, a, tau)
        model.bone_directions(a)
        a = _initial(model, a, tau)
    for _ in range(2):
        a, tau, information = _refine(model, *_valley(model, a, tau))
        model.bone_directions(a)
        # The locked axes' own scatter (noise, soft tissue, how good a hinge the joint is) sets
        # their weight; then once more with it.
        for k, e in enumerate(model.edges):
            if e.hinge:
                model.scales[k].locked_sigma = model.locked_scatter(k, a[e.parent], a[e.child],
                                                                    tau[e.parent], tau[e.child])
    if model.step is not None and overrule_edges(model, a):
        a = _initial(model, a, tau)
        a, tau, information = _refine(model, *_valley(model, a, tau))
    a, tau, information = _refine(model, a, tau)
    # Only differences of headings matter: the reference's is held (its row and column out), so
    # the performer's facing, which only the weak priors see, does not swamp the differences
    # (their variances are small differences of huge numbers otherwise).
    keep = np.ones(len(information), bool)
    keep[2 * model.reference] = False
    keep[1::2] &= np.array([x is not None for x in model.axes])
    full = np.zeros_like(information)
    full[np.ix_(keep, keep)] = np.linalg.pinv(information[np.ix_(keep, keep)])
    covariance = full[0::2, 0::2]
    # Each sensor against the one above it: what its own joint pinned (the reference: 0).
    variance = np.zeros(model.count)
    for e in model.edges:
        p, c = e.parent, e.child
        variance[c] = covariance[c, c] + covariance[p, p] - 2 * covariance[c, p]
    levers = []
    for k, e in enumerate(model.edges):
        fit = model.lever_fits[k]
        levers.append(None if fit is None or not math.isfinite(fit.fit(float(wrap(a[e.child] - a[e.parent]))))
                      else fit.lever.copy())
    pinned = None if model.step is None else np.array(
        [step_sigma(model.step.turns[i], float(a[i])) for i in range(model.count)])
    return CalibrationHeadings(a, tau, np.sqrt(np.maximum(variance, 0.0)), model.reference,
                               model.edges, window, span, model.scales, levers, step_sigma=pinned,
                               motion_start=window[1] if model.step is None else model.step.holds[-1][1])
