# SPDX-License-Identifier: GPL-3.0-or-later
"""The H-Anim reference armature: one bone per joint of a MicroCap skeleton, in Blender's frame.

    obj = create_hanim_armature(microcap.load_skeleton("hanim/loa1"))

Each bone, for joint j with rest centre c_j and joint frame J_j (Skeleton.joint_frames: the
rotation from the joint frame to the H-Anim frame; docs/conventions.md "Joint frames"):
  - head at C c_j (C = H-Anim -> Blender, +90 degrees about X);
  - tail at the joint's x_toward point (the child joint or end site the joint frame's X points
    at, so the bone's length is the segment's length): tail = C (c_j + L_j X_j);
  - roll such that the bone's local axes are fixed: bone Y = C X_j (along the segment),
    bone Z = C Z_j (the joint's main flexion axis), bone X = Y x Z = -C Y_j. So the bone's
    rest matrix is C J_j R with R the fixed turn taking (X, Y, Z) to (-Y, X, Z) (-90 deg about Z).
  - Joints without a segment direction (the rig gives them no `frame`, so their joint frame is
    the H-Anim frame: humanoid_root and sacroiliac in LOA-1) get a bone pointing up (H-Anim +Y)
    of nominal length height / 17.5 (0.1 m on the 1.75 m figure), with bone Z forward (H-Anim
    +Z) and bone X the figure's left.
The armature object sits at the origin with an identity transform; bones are parented as the
joints and not connected. No .blend is stored: the armature is always generated from the rig
file, so it follows the rig (and a skeleton fitted to a subject).
"""
from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np

from . import blender_frames, qmath
from .core import require
from .errors import LinkedDataError, MicroCapBlenderError, NotAnArmatureError, NotInSceneError, not_a

_ALONG_X_COS = 0.9999  # a child joint or site at most ~0.8 deg off the frame's X is x_toward


def require_armature(obj, animated: bool = False):
    """The object if it is an armature object, else NotAnArmatureError naming what it is: THE
    armature check of the add-on. animated=True (bake, live): it must also be one this file can
    animate, local or a library override, else LinkedDataError, and in a scene (a bake onto an
    armature no scene holds would move nothing anyone sees), else NotInSceneError."""
    if obj is None:
        raise NotAnArmatureError("no armature given: pick one in the panel or make it the active object")
    if getattr(obj, "type", None) != "ARMATURE":
        raise NotAnArmatureError(not_a(obj, "an armature"))
    if animated and obj.library is not None and getattr(obj, "override_library", None) is None:
        raise LinkedDataError(f"armature '{obj.name}' is linked from {obj.library.filepath}: make a "
                              f"library override of it (Object > Library Override > Make) and use that")
    if animated and not obj.users_scene:
        raise NotInSceneError(f"armature '{obj.name}' is in no scene, so nothing would show its motion: "
                              f"link it into the scene first (Object > Link/Transfer Data > Link "
                              f"Objects to Scene, or scene.collection.objects.link(obj))")
    return obj


def _skeleton(skeleton):
    if isinstance(skeleton, str) or skeleton is None:
        return require().load_skeleton(skeleton or "hanim/loa1")
    return skeleton


def segment_axes(skeleton) -> List[Tuple[Optional[np.ndarray], float, np.ndarray]]:
    """Per joint of a microcap.Skeleton: (segment direction (3,) in the H-Anim frame or None,
    segment length in metres, joint frame quaternion x y z w).

    The direction is the joint frame's X when a child joint or a site of the joint lies along
    it (that point is the rig's `x_toward`, docs/rig_format.md); the length is the distance to
    it. Joints without such a point (no `frame` in the rig) get None and the figure's height
    / 17.5 as a nominal length."""
    sk = _skeleton(skeleton)
    rest = np.asarray(sk.rest_positions, np.float64)
    frames = np.asarray(sk.joint_frames, np.float64)
    parents = list(sk.parents)
    site_joints = list(sk.site_joints)
    sites = np.asarray(sk.site_positions, np.float64).reshape(-1, 3)
    out = []
    for j in range(len(rest)):
        x = qmath.rotate(frames[j], [1.0, 0.0, 0.0])
        points = [rest[k] for k in range(len(rest)) if parents[k] == j]
        points += [sites[s] for s in range(len(sites)) if site_joints[s] == j]
        best = None
        for p in points:
            v = p - rest[j]
            n = np.linalg.norm(v)
            if n > 1e-6 and np.dot(v / n, x) > _ALONG_X_COS:
                best = n if best is None else min(best, n)
        if best is None:
            out.append((None, float(sk.height) / 17.5, frames[j]))
        else:
            out.append((x, float(best), frames[j]))
    return out


def hanim_bone_frames(skeleton):
    """Per joint: (head, tail, z_axis), all (3,) in Blender's frame: what create_hanim_armature
    builds (the bone's rest orientation has Y = tail - head, Z = z_axis)."""
    sk = _skeleton(skeleton)
    rest = np.asarray(sk.rest_positions, np.float64)
    out = []
    for j, (direction, length, frame) in enumerate(segment_axes(sk)):
        if direction is None:
            y_axis, z_axis = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
        else:
            y_axis, z_axis = direction, qmath.rotate(frame, [0.0, 0.0, 1.0])
        head = rest[j]
        tail = head + length * y_axis
        out.append((blender_frames.vectors_to_blender(head), blender_frames.vectors_to_blender(tail),
                    blender_frames.vectors_to_blender(z_axis)))
    return out


def create_hanim_armature(skeleton=None, name: str = "H-Anim", collection=None):
    """A new armature object with one bone per joint of `skeleton` (a microcap.Skeleton or a rig
    name, default "hanim/loa1"), named as the joints, in Blender's frame (module docstring).
    Linked to `collection` (default: the scene's master collection) and returned in object
    mode; the previously active object is active again afterwards."""
    import bpy

    sk = _skeleton(skeleton)
    names = list(sk.joint_names)
    parents = list(sk.parents)
    bones = hanim_bone_frames(sk)
    context = bpy.context
    scene = context.scene
    target = collection if collection is not None else scene.collection
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    target.objects.link(obj)
    view_layer = context.view_layer
    view_layer.update()
    temporary_link = False
    if obj.name not in view_layer.objects:  # the collection is not in this view layer
        scene.collection.objects.link(obj)
        temporary_link = True
    previous_active = view_layer.objects.active
    previous_mode = previous_active.mode if previous_active is not None else "OBJECT"
    try:
        if previous_active is not None and previous_mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        edit = {}
        for j, n in enumerate(names):
            head, tail, z_axis = bones[j]
            eb = data.edit_bones.new(n)
            eb.head = tuple(head)
            eb.tail = tuple(tail)
            eb.align_roll(tuple(z_axis))
            eb.use_connect = False
            if parents[j] >= 0:
                eb.parent = edit[names[parents[j]]]
            edit[n] = eb
        bpy.ops.object.mode_set(mode="OBJECT")
    except Exception as exc:
        if obj.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = previous_active
        bpy.data.objects.remove(obj)
        bpy.data.armatures.remove(data)
        raise MicroCapBlenderError(f"create_hanim_armature: building '{name}' failed: {exc}") from exc
    if temporary_link:
        scene.collection.objects.unlink(obj)
    view_layer.objects.active = previous_active
    obj["microcap_skeleton"] = str(sk.name)
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj
