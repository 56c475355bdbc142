# SPDX-License-Identifier: GPL-3.0-or-later
"""Accuracy of a solve against the simulator's ground truth (docs/calibration.md): the directions
of the solved bones against the recorded motion's own, after one best-fit global rotation, so
neither the two skeletons' proportions nor the world frame's choice enter.

    truth = simulate_to_take("131_01.bvh", options, "sim.mctake")
    ... calibrate and solve the take ...
    errors = bone_direction_errors(skeleton, solved["world_rotations"], truth)
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from ._core import quat

# The bones the accuracy figures are about: hip->knee, knee->ankle, shoulder->elbow,
# elbow->wrist, the spine and the neck, named by the H-Anim segment each is.
COMPARED_BONES = ("l_thigh", "r_thigh", "l_calf", "r_calf", "l_upperarm", "r_upperarm",
                  "l_forearm", "r_forearm", "l5", "c4")


def best_fit_rotation(solved: np.ndarray, true: np.ndarray) -> np.ndarray:
    """The rotation matrix R minimising sum |R solved_i - true_i|^2 over unit vectors (N, 3)
    (Kabsch, without reflection)."""
    u, _, vt = np.linalg.svd(solved.T.astype(np.float64) @ true.astype(np.float64))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def bone_direction_errors(skeleton, world_rotations: np.ndarray, truth: dict,
                          bones: Sequence[str] = COMPARED_BONES, skip_prelude: bool = True,
                          times: Optional[np.ndarray] = None) -> Dict[str, np.ndarray]:
    """{segment: (N,) angle in degrees} between each solved bone (the segment's joint-frame X,
    turned by its solved world rotation) and the motion's bone (the truth's rest direction turned
    by the truth's segment orientation), per solved frame after the prelude. `times` are the
    solved frames' times on the truth's clock (Frames.start_s + Frames.times for a take made by
    simulate_to_take); each frame is compared with the truth's sample nearest in time (without
    them, frame i with sample i)."""
    segments = [str(s) for s in truth["segments"]]
    names = list(skeleton.segment_names)
    truth_t = np.asarray(truth["time_s"], np.float64)
    if times is None:
        index = np.arange(min(world_rotations.shape[0], len(truth_t)))
    else:
        times = np.asarray(times, np.float64)[:world_rotations.shape[0]]
        after = np.clip(np.searchsorted(truth_t, times), 1, len(truth_t) - 1)
        index = np.where(np.abs(truth_t[after] - times) < np.abs(truth_t[after - 1] - times),
                         after, after - 1)
    frames = np.arange(len(index))
    if skip_prelude:
        keep = index >= int(truth["prelude_samples"])
        frames, index = frames[keep], index[keep]
    x_axes = quat.rotate(skeleton.joint_frames, np.float32([1, 0, 0]))
    pairs = {}
    for bone in bones:
        if bone not in segments or bone not in names:
            continue
        i, k = segments.index(bone), names.index(bone)
        true = quat.rotate(np.ascontiguousarray(truth["segment_orientation"][index, i]),
                           np.float32(truth["segment_rest_direction"][i]))
        solved = quat.rotate(np.ascontiguousarray(world_rotations[frames, k]), x_axes[k])
        pairs[bone] = (true / np.linalg.norm(true, axis=1, keepdims=True),
                       solved / np.linalg.norm(solved, axis=1, keepdims=True))
    if not pairs:
        raise ValueError("none of the compared bones is both simulated and in the skeleton")
    r = best_fit_rotation(np.concatenate([p[1] for p in pairs.values()]),
                          np.concatenate([p[0] for p in pairs.values()]))
    return {bone: np.degrees(np.arccos(np.clip(np.sum(true * (solved @ r.T), axis=1), -1.0, 1.0)))
            for bone, (true, solved) in pairs.items()}


def summary(errors: Dict[str, np.ndarray]) -> dict:
    """Mean over everything, the worst frame (the largest error of any bone in a frame) and the
    mean per bone, in degrees."""
    table = np.stack(list(errors.values()), axis=1)
    return {"mean": float(table.mean()), "worst": float(table.max()),
            "worst_frame_mean": float(table.mean(axis=1).max()),
            "per_bone": {b: float(e.mean()) for b, e in errors.items()}}


# The points the redistribution must keep where the sensors put them (issue 14): fingertips and
# toe tips of LOA-1 (rigs/hanim/loa1.json sites).
LIMB_END_SITES = ("l_carpal_distal_phalanx_3_tip", "r_carpal_distal_phalanx_3_tip",
                  "l_forefoot_tip", "r_forefoot_tip")


def site_positions(skeleton, world_rotations: np.ndarray, world_positions: np.ndarray,
                   sites: Sequence[str] = LIMB_END_SITES) -> np.ndarray:
    """(F, len(sites), 3) positions of the skeleton's named sites in a solve's pose."""
    names = list(skeleton.site_names)
    index = [names.index(s) for s in sites]
    joints = np.asarray(skeleton.site_joints)[index]
    offsets = np.asarray(skeleton.site_positions)[index] - np.asarray(skeleton.rest_positions)[joints]
    rot = np.ascontiguousarray(world_rotations[:, joints], np.float32)
    return world_positions[:, joints] + quat.rotate(rot, np.broadcast_to(offsets.astype(np.float32), rot.shape[:-1] + (3,)).copy())


def planted_foot_slide(skeleton, reference: tuple, solved: tuple) -> np.ndarray:
    """How much more the planted foot slides in a `solved` pose than in a `reference` one (the
    unrestricted solve, which is the motion), root motion on (microcap.root_motion), metres per
    frame. Each is (world_rotations, world_positions) with the root at rest. Where the
    reference's foot carries the contact (its share above 0.9 on two frames running, the same
    lowest point on both), the horizontal difference between that point's motion in the two,
    each moved by its own root path from foot contact."""
    from .root_motion import _FootPoints, foot_contact_root_motion

    points = _FootPoints(skeleton)

    def moving(pose):
        root, left_share = foot_contact_root_motion(skeleton, *pose)
        return points(*pose) + root[:, None, None, :], left_share

    ref_world, left_share = moving(reference)
    world, _ = moving(solved)
    shares = np.stack([left_share, 1.0 - left_share], axis=1)              # (F, 2)
    lowest = np.argmin(points(*reference)[..., 1], axis=-1)                 # (F, 2)
    slides = []
    for foot in range(2):
        planted = (shares[:-1, foot] > 0.9) & (shares[1:, foot] > 0.9) & \
                  (lowest[:-1, foot] == lowest[1:, foot])
        k = np.flatnonzero(planted)
        p = lowest[k, foot]
        moved = (world[k + 1, foot, p] - world[k, foot, p]) - (ref_world[k + 1, foot, p] - ref_world[k, foot, p])
        slides.append(np.hypot(moved[:, 0], moved[:, 2]))
    return np.concatenate(slides)
