# SPDX-License-Identifier: GPL-3.0-or-later
"""Helpers shared by the add-on's Blender tests: the simulated CMU walk, scene cleanup, bone
directions evaluated frame by frame, and the ground truth computed with microcap.quat (not with
the add-on's own arithmetic)."""
import json
import math
import os

import bpy
import numpy as np
import pytest

import microcap
from microcap import quat

SHARED = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..",
                                       "shared", "data"))
WALK_BVH = os.path.join(SHARED, "cmu_bvh", "131_01.bvh")
HANIM_TO_BLENDER = np.array([math.sin(math.pi / 4), 0, 0, math.cos(math.pi / 4)], np.float32)


def need_walk():
    if not os.path.isfile(WALK_BVH):
        pytest.skip(f"real test data not present: {WALK_BVH} is missing")
    return WALK_BVH


def simulate_walk_take(path, seed=3, with_truth=False):
    """The CMU walk simulated into a take at `path` (a 2 s T-pose first, as the H-Anim rig
    holds it); with_truth: (path, the simulation's ground truth dict) instead of the path."""
    from microcap.simulate import SimulationOptions, simulate_to_take
    truth = simulate_to_take(need_walk(), SimulationOptions(rate_hz=100, prelude="tpose:2",
                                                            prelude_rig="hanim/loa1", seed=seed), str(path))
    return (str(path), truth) if with_truth else str(path)


class SceneGuard:
    """Removes every object, armature, mesh and action made after it was created."""

    def __init__(self):
        self.before = {k: set(getattr(bpy.data, k)) for k in ("objects", "armatures", "meshes", "actions")}
        self.fps = (bpy.context.scene.render.fps, bpy.context.scene.render.fps_base)
        self.frame = bpy.context.scene.frame_current

    def snapshot(self):
        return {k: sorted(x.name for x in getattr(bpy.data, k)) for k in self.before}

    def cleanup(self):
        for kind in ("objects", "actions", "armatures", "meshes"):
            coll = getattr(bpy.data, kind)
            for item in list(coll):
                if item not in self.before[kind]:
                    coll.remove(item)
        bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = self.fps
        bpy.context.scene.frame_set(self.frame)


def loa1_frameless():
    """Joints the rig file gives no `frame` (no segment direction)."""
    with open(microcap.rig_path("hanim/loa1")) as f:
        rig = json.load(f)
    return {j["name"] for j in rig["joints"] if "frame" not in j}


def to_blender(v):
    v = np.asarray(v, np.float64)
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], -1)


def world_at(motion, times):
    """World rotations (K, J, 4) x y z w at `times`, slerped with microcap.quat.slerp."""
    return slerp_at(motion.times, motion.world_rotations, times)


def slerp_at(sample_times, rotations, times):
    """Rotations (F, J, 4) sampled at sample_times, slerped at `times` (K,): (K, J, 4)."""
    t = np.asarray(sample_times)
    q = quat.make_continuous(np.ascontiguousarray(rotations, np.float32))
    out = np.empty((len(times), q.shape[1], 4), np.float32)
    for k, tk in enumerate(times):
        i = int(np.clip(np.searchsorted(t, tk, side="right") - 1, 0, len(t) - 2))
        u = float(np.clip((tk - t[i]) / (t[i + 1] - t[i]), 0, 1))
        out[k] = quat.slerp(q[i], q[i + 1], u)
    return out


FEET = ("l_talocrural", "r_talocrural")


def foot_rest_direction(arm, bone, segment_direction):
    """A foot bone's rest direction as the bake aligns it (H-Anim frame, unit): the bone's own
    rest direction (its pitch: the sole stays flat) turned about the vertical to the horizontal
    heading of `segment_direction` (H-Anim frame), with microcap.quat (not retarget.py)."""
    y_b = np.array(arm.data.bones[bone].matrix_local.col[1][:3], np.float64)
    y = np.array([y_b[0], y_b[2], -y_b[1]])  # Blender -> H-Anim
    d = np.asarray(segment_direction, np.float64)
    yaw = math.atan2(d[0], d[2]) - math.atan2(y[0], y[2])  # about H-Anim's +Y (up)
    turn = np.array([0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)], np.float32)
    return quat.rotate(turn, y.astype(np.float32))


def _smallest_rotation(a, b):
    """The x y z w rotation taking unit vector a onto b about the axis perpendicular to both."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    axis = np.cross(a, b)
    n = float(np.linalg.norm(axis))
    if n < 1e-9:
        return np.float32([0, 0, 0, 1])
    half = math.atan2(n, float(a @ b)) / 2
    return np.float32(list(axis / n * math.sin(half)) + [math.cos(half)])


def expected_directions(motion, skeleton, arm, bones, times):
    """(K, N, 3) unit world directions (Blender frame) the mapped bones {joint: bone} should
    have: the solver's world rotation times the H-Anim segment's rest direction (joint frame X),
    into Blender's frame (for a foot, foot_rest_direction of it); for joints without a segment
    direction, the bone's own rest direction turned by the joint's world rotation (in Blender's
    frame)."""
    names = list(motion.joint_names)
    frames = np.asarray(skeleton.joint_frames, np.float32)
    frameless = loa1_frameless()
    world = world_at(motion, times)
    out = np.empty((len(times), len(bones), 3))
    for n, (joint, bone) in enumerate(bones.items()):
        j = names.index(joint)
        q = world[:, j]
        if joint in frameless:
            rest = arm.matrix_world.to_3x3() @ arm.data.bones[bone].matrix_local.to_3x3()
            y_blender = np.array(rest.col[1], np.float32)
            y_hanim = np.array([y_blender[0], y_blender[2], -y_blender[1]], np.float32)
            d = quat.rotate(q, np.broadcast_to(y_hanim, (len(q), 3)).copy())
        else:
            x = quat.rotate(frames[j], np.float32([1, 0, 0]))
            if joint in FEET:
                x = foot_rest_direction(arm, bone, x)
            d = quat.rotate(q, np.broadcast_to(x, (len(q), 3)).copy())
        d = to_blender(d)
        out[:, n] = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return out


def truth_directions(truth, skeleton, arm, bones, times):
    """(K, N, 3) unit world directions the mapped bones {joint: bone} have in the simulated
    performance itself (the ground truth, independent of the solver): the BVH joint's world
    rotation (truth["segment_orientation"] of the sensor on the joint's H-Anim segment, slerped
    at `times`) turning the BVH bone's rest direction (truth["segment_rest_direction"]; a foot:
    the rig's foot as the bake aligns it, foot_rest_direction, turned by the smallest rotation
    taking H-Anim's segment direction onto the BVH's); for
    joints without a segment direction (humanoid_root, sacroiliac) turning the bone's own rest
    direction, as the bake does. humanoid_root's segment (sacrum) carries no sensor: H-Anim's
    root and pelvis are one rigid piece under the pelvis sensor (the BVH's Hips), so it takes
    the pelvis's truth. H-Anim frame -> Blender's -> the armature object's world transform."""
    names = list(skeleton.joint_names)
    segment_of = dict(zip(names, skeleton.segment_names))
    sensed = [str(s) for s in truth["segments"]]
    frameless = loa1_frameless()
    frames = np.asarray(skeleton.joint_frames, np.float32)
    q_all = slerp_at(truth["time_s"], truth["segment_orientation"], times)
    to_world = np.array(arm.matrix_world.to_3x3(), np.float64)
    out = np.empty((len(times), len(bones), 3))
    for n, (joint, bone) in enumerate(bones.items()):
        segment = segment_of[joint]
        if segment not in sensed and joint == "humanoid_root":
            segment = "pelvis"
        s = sensed.index(segment)
        q = q_all[:, s]
        if joint in frameless:
            y_b = np.array(arm.data.bones[bone].matrix_local.col[1][:3], np.float64)
            rest_dir = np.array([y_b[0], y_b[2], -y_b[1]], np.float32)  # Blender -> H-Anim
        else:
            rest_dir = np.asarray(truth["segment_rest_direction"][s], np.float32)
            if joint in FEET:  # the rig's foot as the bake aligns it, taken into the truth's rest
                d = quat.rotate(frames[names.index(joint)], np.float32([1, 0, 0]))
                rest_dir = quat.rotate(_smallest_rotation(d, rest_dir), foot_rest_direction(arm, bone, d))
        d = quat.rotate(q, np.broadcast_to(rest_dir, (len(q), 3)).copy())
        d = to_blender(d) @ to_world.T
        out[:, n] = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return out


def evaluated_directions(arm, bone_names, frames):
    """(K, N, 3) unit world directions head -> tail of the evaluated pose bones at each frame."""
    scene = bpy.context.scene
    out = np.empty((len(frames), len(bone_names), 3))
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        ev = arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = ev.matrix_world
        for n, name in enumerate(bone_names):
            pb = ev.pose.bones[name]
            d = np.array(mw @ pb.tail) - np.array(mw @ pb.head)
            out[k, n] = d / np.linalg.norm(d)
    return out


def angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))
