# SPDX-License-Identifier: GPL-3.0-or-later
"""What a joint says about the headings of the two sensors either side of it (docs/calibration.md,
"Sensors without a shared north"): the tree of sensed segments and, per edge of it, the residuals
of the dynamics model's joint, which the calibration stage (calibration_headings.py), the
smoother and the live filter (drift.py) all use.

    reference, edges = sensor_tree(skeleton, segments)
    r = edge_residuals(edge, scales, parent_orientations, child_orientations, pose_local)

An edge's residuals, from the relative rotation q = q_parent* q_child seen in the child joint's
frame as twist about X and swing rotation-vector Y, Z (the coordinates the dynamics model limits):
- locked axes (a knee's twist and side swing, an elbow's side swing, a wrist's twist) stay where the
  calibration pose put them, whatever the joint does: with a wrong relative heading they move with
  flexion (a hinge seen from a turned world bends about a turned axis);
- free axes stay within the joint's range (0 inside, the distance beyond outside);
- the twist of a 3-DOF joint, averaged over a stretch of motion, stays near the middle of its
  range (a soft prior: nobody holds a limb turned in for minutes), which pins what the range alone
  cannot.
Quaternions are float64 (..., 4) x, y, z, w (qmath).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Sequence

import numpy as np

from . import qmath
from .heading import joint_frame_components

# Residual scales (radians) before a take's own are measured: a locked axis wobbles with noise and
# soft tissue by a degree or two; a range is soft by as much.
LOCKED_SIGMA = math.radians(2.0)
EXCESS_SIGMA = math.radians(2.0)
# Motion residuals decorrelate over about a quarter second: one independent sample per CORR_S.
CORR_S = 0.25
# The twist prior: over POSTURE_S of motion the mean twist of a joint lies within a sixth of its
# range of the range's centre.
POSTURE_S = 10.0
TWIST_PRIOR_FRACTION = 1.0 / 6.0


def yaw(angle) -> np.ndarray:
    """(..., 4) rotations by `angle` (radians, array) about H-Anim's vertical (+Y)."""
    a = np.asarray(angle, np.float64)
    z = np.zeros_like(a)
    return np.stack([z, np.sin(a / 2), z, np.cos(a / 2)], -1)


def turn_about_z(angle) -> np.ndarray:
    """(..., 4) rotations by `angle` (radians) about a sensor world's vertical (+Z)."""
    a = np.asarray(angle, np.float64)
    z = np.zeros_like(a)
    return np.stack([z, z, np.sin(a / 2), np.cos(a / 2)], -1)


def about_axis(axis: np.ndarray, angle) -> np.ndarray:
    """(..., 4) rotations by `angle` (radians, array) about a unit axis (3,)."""
    a = np.asarray(angle, np.float64)[..., None]
    return np.concatenate([np.asarray(axis, np.float64) * np.sin(a / 2), np.cos(a / 2)], -1)


def wrap(angle):
    """Angles (radians) into [-pi, pi)."""
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------------
# The sensor tree


@dataclass
class Edge:
    """Sensor `child` below sensor `parent` across `joints` (the child's joint first; more than
    one where segments between them carry no sensor, treated as one joint with the summed
    ranges, in the child joint's frame). No joints: nothing sensed above the child (no
    constraint)."""
    parent: int
    child: int
    joint: int                    # the child's joint: its frame holds the components
    joints: List[str]
    joint_frame: np.ndarray       # (4,)
    lo: np.ndarray                # (3,) radians, twist X, swing Y, swing Z
    hi: np.ndarray
    locked: np.ndarray            # (3,) bool: axes every joint of the path locks
    twist_sigma: float            # the posture prior on the mean twist (inf: none)

    @property
    def hinge(self) -> bool:
        return bool(self.locked.any())

    @property
    def constrained(self) -> bool:
        return bool(self.joints)


def sensor_joints(skeleton, segments: Sequence[str]) -> List[int]:
    """The joint whose segment each sensor is on."""
    names, segs = list(skeleton.joint_names), list(skeleton.segment_names)
    return [names.index(s) if s in names else segs.index(s) for s in segments]


def sensor_tree(skeleton, segments: Sequence[str]):
    """(reference sensor index, [Edge], one per other sensor) over the sensors on `segments`. A
    sensor's parent is the nearest sensed segment above it; an unsensed root follows the centre of
    gravity's segment (the solver's rule), so the pelvis is the parent of what hangs from the
    root. The reference is the sensor nearest the root; a sensor with nothing sensed above it
    hangs from the reference through no joint."""
    joints = sensor_joints(skeleton, segments)
    parents = list(skeleton.parents)
    names = list(skeleton.joint_names)
    sensor_at = {j: i for i, j in enumerate(joints)}
    cog = names.index(skeleton.centre_of_gravity) if skeleton.centre_of_gravity in names else -1
    root_follows = 0 not in sensor_at and cog in sensor_at
    if root_follows:
        sensor_at[0] = sensor_at[cog]

    def depth(j):
        d = 0
        while parents[j] >= 0:
            j, d = parents[j], d + 1
        return d

    reference = min(range(len(joints)), key=lambda i: (depth(joints[i]), joints[i]))
    limits = np.asarray(skeleton.dof_limits, np.float64)
    frames = np.asarray(skeleton.joint_frames, np.float64)
    edges = []
    for i, j in enumerate(joints):
        if i == reference:
            continue
        path, k = [j], parents[j]
        while k >= 0 and (k not in sensor_at or sensor_at[k] == i):
            path.append(k)
            k = parents[k]
        if k < 0:
            edges.append(Edge(reference, i, j, [], frames[j], np.full(3, -math.pi),
                              np.full(3, math.pi), np.zeros(3, bool), math.inf))
            continue
        lo = np.sum([limits[p, :, 0] for p in path], axis=0)
        hi = np.sum([limits[p, :, 1] for p in path], axis=0)
        locked = np.all([limits[p, :, 1] - limits[p, :, 0] < 1e-9 for p in path], axis=0)
        span = hi[0] - lo[0]
        twist_sigma = (TWIST_PRIOR_FRACTION * span if not locked[0] and span < 2 * math.pi - 1e-6
                       else math.inf)
        edges.append(Edge(sensor_at[k], i, j, [names[p] for p in path], frames[j], lo, hi,
                          locked, twist_sigma))
    return reference, edges


def bone_axes(skeleton, segments: Sequence[str]) -> List[np.ndarray]:
    """Each sensor's segment axis (its joint frame's X, rest H-Anim axes), or None for a segment
    without one (the pelvis: its joint frame is the H-Anim frame)."""
    out = []
    for j in sensor_joints(skeleton, segments):
        frame = np.asarray(skeleton.joint_frames[j], np.float64)
        out.append(None if np.allclose(np.abs(frame), [0, 0, 0, 1], atol=1e-6)
                   else qmath.rotate(frame, [1.0, 0.0, 0.0]))
    return out


# ----------------------------------------------------------------------------------------------
# Residuals


@dataclass
class EdgeScales:
    """Each residual's scale for one edge (radians)."""
    locked_sigma: float = LOCKED_SIGMA
    excess_sigma: float = EXCESS_SIGMA


def edge_components(edge: Edge, parent: np.ndarray, child: np.ndarray) -> np.ndarray:
    """(..., 3) joint-frame components of the relative rotation of two segment orientations."""
    return joint_frame_components(qmath.mul(qmath.conj(parent), child), edge.joint_frame)


def edge_terms(edge: Edge, components: np.ndarray, pose_components: np.ndarray):
    """(locked (..., L), excess (..., 3), twist (...,)) from joint-frame components (..., 3) and the
    pose's (broadcasting against them): the
    locked axes' departure from the pose's, how far each free axis is beyond its range, the
    twist's departure from its range's centre (radians)."""
    locked = components[..., edge.locked] - pose_components[..., edge.locked]
    free = ~edge.locked
    excess = (np.maximum(edge.lo - components, 0) + np.maximum(components - edge.hi, 0)) * free
    twist = components[..., 0] - 0.5 * (edge.lo[0] + edge.hi[0])
    return locked, excess, twist


def edge_residuals(edge: Edge, scales: EdgeScales, components: np.ndarray,
                   pose_components: np.ndarray, seconds: float) -> np.ndarray:
    """The edge's weighted residuals (..., n) over frames (axis -2 of components (..., F, 3)) that
    span `seconds`, so that half their squared sum is the negative log-likelihood: the per-frame
    ones count as one independent sample per CORR_S, the twist prior as one per POSTURE_S."""
    if not edge.constrained:
        return np.zeros(components.shape[:-2] + (0,))
    locked, excess, twist = edge_terms(edge, components, pose_components[..., None, :])
    frames = components.shape[-2]
    per_frame = math.sqrt(max(seconds / CORR_S, 1.0) / frames)
    parts = [(per_frame / scales.locked_sigma) * locked.reshape(locked.shape[:-2] + (-1,)),
             (per_frame / scales.excess_sigma) * excess[..., ~edge.locked].reshape(excess.shape[:-2] + (-1,))]
    if math.isfinite(edge.twist_sigma):
        weight = math.sqrt(max(seconds / POSTURE_S, 1.0)) / edge.twist_sigma
        parts.append(weight * np.mean(twist, axis=-1)[..., None])
    return np.concatenate(parts, axis=-1)
