# SPDX-License-Identifier: GPL-3.0-or-later
"""The sensor world's alignment with H-Anim and the performer's heading (paper section 3.2.1;
docs/calibration.md): q_HW turns the sensors' common Z-up world into H-Anim's Y-up frame and holds
the heading, which a held pose cannot show, so estimate_heading reads it from the motion after
the pose: the heading at which the knees (or elbows) bend most like the hinges they are.

    q_hw = world_to_hanim(heading_deg)
    heading_deg, observable = estimate_heading(skeleton, frames, "tpose", window)
"""
from __future__ import annotations

import math

import numpy as np

from . import _core, qmath
from ._core import quat
from .frames import Frames

# A sensor world is Z-up (east-north-up for Xsens, the Android/BNO08x convention likewise):
# east -> -X, north -> +Z, up -> +Y of H-Anim. A heading turns it further about H-Anim's +Y.
ENU_TO_HANIM = quat.from_matrix(np.array([[-1, 0, 0], [0, 0, 1], [0, 1, 0]], np.float32))
UP = np.float32([0, 1, 0])


def world_to_hanim(heading_deg: float) -> np.ndarray:
    """q_HW for a Z-up sensor world whose north is turned heading_deg about the vertical."""
    turn = quat.from_axis_angle(UP, np.float32(math.radians(heading_deg)))
    return quat.multiply(turn, ENU_TO_HANIM).astype(np.float32)


# Joints the heading is read from: hinges, whose locked axes must stay still however they bend.
# Knees first: they are true hinges. Elbows (whose carrying angle and forearm twist make them
# poorer hinges) are used only when no knee pair is sensed.
HINGE_JOINTS = (("l_knee", "r_knee"), ("l_elbow", "r_elbow"))


def _twist_and_swing(q: np.ndarray) -> np.ndarray:
    """(..., 3) twist angle about X and the swing's rotation-vector Y, Z of rotations q (..., 4)
    already in the joint frame, in q's own precision."""
    q = np.where(q[..., 3:4] < 0, -q, q)
    tn = np.sqrt(q[..., 3] ** 2 + q[..., 0] ** 2)
    tn = np.where(tn > 1e-9, tn, 1.0)
    tw, tx = q[..., 3] / tn, q[..., 0] / tn
    sw = q[..., 3] * tw + q[..., 0] * tx
    sy = q[..., 1] * tw - q[..., 2] * tx   # swing = q twist*, whose x part is zero
    sz = q[..., 2] * tw + q[..., 1] * tx
    s = np.sqrt(sy * sy + sz * sz)
    scale = np.where(s > 1e-7, 2 * np.arctan2(s, sw) / np.where(s > 1e-7, s, 1), 2.0)
    return np.stack([2 * np.arctan2(tx, tw), sy * scale, sz * scale], axis=-1)


def _joint_frame_components(local: np.ndarray, joint_frame: np.ndarray) -> np.ndarray:
    """(N, 3) twist angle about X and the swing's rotation-vector Y, Z of local rotations (N, 4)
    seen in a joint frame: the coordinates the dynamics model limits (docs/dynamics.md). float32,
    as estimate_heading has always read them (a shared-world solve stays bit for bit what it was)."""
    jf = np.broadcast_to(joint_frame, local.shape)
    return _twist_and_swing(quat.multiply(quat.multiply(quat.conjugate(jf), local), jf))


def joint_frame_components(local: np.ndarray, joint_frame: np.ndarray) -> np.ndarray:
    """The same for local rotations (..., 4) against one joint frame (4,), in float64."""
    jf = np.asarray(joint_frame, np.float64)
    return _twist_and_swing(qmath.mul(qmath.mul(qmath.conj(jf), np.asarray(local, np.float64)), jf))


def estimate_heading(skeleton, frames: Frames, pose: str, window: tuple, max_frames: int = 1500,
                     use_limits: bool = True) -> tuple:
    """The performer's heading (degrees) at calibration, from the motion after it.

    With the heading wrong by h, every solved segment turns as conjugated by h about the
    vertical, so a knee or elbow seems to bend about an axis turned by h and its locked axes move
    with its flexion. The estimate is the heading at which the locked axes of the hinges
    (HINGE_JOINTS: knee twist and side swing, elbow side swing) vary least over the take; of the
    two headings 180 degrees apart that fit a hinge equally, the one whose flexion stays within
    the joint's limits wins. Returns (heading, observable): not observable when the hinges hardly
    move (a static take)."""
    frames = frames.assigned(skeleton)
    first, end = window
    pose_world = skeleton.pose_world_rotations(pose)
    names = list(skeleton.joint_names)
    sensor_joints = set()
    for seg in frames.segments:
        for k, (jn, sn) in enumerate(zip(names, skeleton.segment_names)):
            if seg in (jn, sn):
                sensor_joints.add(k)
    parents = skeleton.parents
    hinges = []
    for group in HINGE_JOINTS:
        hinges = [names.index(j) for j in group if j in names]
        hinges = [j for j in hinges if j in sensor_joints and parents[j] in sensor_joints]
        if hinges:
            break
    if not hinges:
        return 0.0, False
    after = frames.readings[end:]
    usable = np.all(np.isfinite(after[:, :, 0]), axis=1)
    after = after[usable]
    if len(after) < 10:
        return 0.0, False
    after = np.ascontiguousarray(after[:: max(1, len(after) // max_frames)])
    window_readings = np.ascontiguousarray(frames.readings[first:end])
    locked = [np.array([lim[1] - lim[0] == 0 for lim in skeleton.dof_limits[j]]) for j in hinges]
    limits = [skeleton.dof_limits[j] for j in hinges]

    def score(h):
        q_hw = world_to_hanim(h)
        m, _, _ = _core.calibrate(skeleton, pose_world, q_hw, frames.segments, window_readings)
        out = _core.solve(skeleton, q_hw, frames.segments, m, after, restrict=False)
        spread, outside = 0.0, 0.0
        for j, lock, lim in zip(hinges, locked, limits):
            c = _joint_frame_components(out["local_rotations"][:, j], skeleton.joint_frames[j])
            spread += float(np.sum(np.var(c[:, lock], axis=0)))
            free = ~lock
            over = np.maximum(lim[free, 0] - c[:, free], 0) + np.maximum(c[:, free] - lim[free, 1], 0)
            outside += float(np.mean(over))
        return spread, outside

    coarse = np.arange(0.0, 360.0, 5.0)
    spreads = np.array([score(h)[0] for h in coarse])
    best = float(coarse[int(np.argmin(spreads))])
    # A hinge's axis has no sign: the heading half a turn away bends it the same way backwards.
    candidates = [best, (best + 180.0) % 360.0]
    refined = []
    for c in candidates:
        lo, hi = c - 5.0, c + 5.0
        for _ in range(14):  # golden-section search on the spread (0.618^14 of 10 deg: 0.01 deg)
            m1, m2 = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
            if score(m1)[0] < score(m2)[0]:
                hi = m2
            else:
                lo = m1
        refined.append(0.5 * (lo + hi))
    if use_limits:
        outside = [score(h)[1] for h in refined]
        heading = refined[int(np.argmin(outside))]
    else:
        heading = refined[0]
    # Observable when the best heading explains the hinges clearly better than the worst one.
    observable = bool(spreads.max() > 4.0 * max(spreads.min(), 1e-6) and
                      spreads.max() > math.radians(2.0) ** 2 * len(hinges))
    return float((heading + 180.0) % 360.0 - 180.0), observable

