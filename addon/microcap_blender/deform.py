# SPDX-License-Identifier: GPL-3.0-or-later
"""A Blender mesh on MicroCap's native skin (docs/skinning.md): binding, splitting the rigid
polygon groups off, and a native deformed-mesh point cache (PC2 / MDD).

    skin = bind_mesh(mesh_obj, armature_obj, skeleton)             # a microcap Skin
    pieces = split_polygon_groups(mesh_obj, armature_obj, skeleton)  # head, hands... on their bones
    export_point_cache(mesh_obj, armature_obj, motion, "take.pc2")   # every frame, natively
    add_mesh_cache(copy_obj, "take.pc2")                             # Blender reads it back

Spaces. The mesh's vertices (object local space) are taken to the armature object's space
(M_arm^-1 M_mesh), where the armature's bones are, and from there into the H-Anim frame with
blender_frames (the one frame conversion; Blender -> H-Anim is -90 degrees about X). The skin's
joint rest centres are the skeleton's: binding checks that the bone each vertex group follows
has its rest head at the joint's rest centre (within rest_tolerance), since the native
deformation turns vertices about the skeleton's joints, not about the bones. The reference
armature (armature.create_hanim_armature) of the same skeleton always fits; a mapped armature
fits when its rest pose and proportions are the skeleton's.

Weights. Vertex groups are named after H-Anim joints, or after the bones a mapping
(mapping.py: a Mapping, a preset name, a {joint: bone} dict, or "auto") gives the joints. Every
vertex group must name a joint (or a mapped bone): others raise SkinBindError naming the group,
unless listed in ignore_groups. NaN or negative weights and vertices without weight raise
SkinBindError naming the vertex and the group. Rows are normalised as Blender's Armature
modifier does (weights divided by their sum).

Polygon groups. A vertex with at least `threshold` of its weight on one joint rides that joint
rigidly (its other weights dropped); a polygon whose vertices all ride one joint is in that
joint's polygon group (Skin.polygon_joints). split_polygon_groups() moves each group into an
object of its own parented to its bone (parent_type BONE), so Blender's Armature modifier only
deforms the blended rest. With weights of exactly 1 on the rigid parts the split mesh looks the
same as the unsplit one in every pose; a rigid vertex with weight w < 1 on its joint moves by
at most (1 - w) times the distance between the two joints' transforms of it.

Point cache. export_point_cache() resamples the motion to the scene frame rate exactly as
bake.bake_motion does (Motion.resample: world rotations by slerp, the root translation
linearly, joint positions by forward kinematics of those rotations), and microcap.pointcache
deforms the skin natively for every frame and writes the vertices, as PC2 or MDD (its docstring
has the layouts Blender's MeshCache modifier reads), in the mesh object's local space (the frame
the MeshCache modifier overwrites). The cache is the armature-space deformation of the mesh at
the moment of export: the armature object's and the mesh object's current transforms place it.
read_point_cache (microcap.pointcache) reads one back.

Errors are the add-on's (errors.py) ValueErrors naming the object, group, vertex or file:
SkinBindError, SplitError and PointCacheError (re-exported here). Nothing is left behind when
one is raised.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import blender_frames, mapping as mapping_mod
from .armature import require_armature
from .core import require
from .errors import (MicroCapBlenderError, NotAnArmatureError, PointCacheError,  # noqa: F401
                     SkinBindError, SplitError, not_a)


# ----------------------------------------------------------------------------------------------
# Objects and spaces


def _check_mesh(obj, error=SkinBindError):
    if obj is None:
        raise error("no object given: expected a mesh object")
    if getattr(obj, "type", None) != "MESH":
        raise error(not_a(obj, "a mesh"))
    return obj


def _matrix(m) -> np.ndarray:
    return np.array([[m[r][c] for c in range(4)] for r in range(4)], np.float64)


def _hanim_to_blender_matrix() -> np.ndarray:
    """The 4x4 matrix of blender_frames' H-Anim -> Blender change of frame (its columns are the
    images of the H-Anim axes)."""
    out = np.eye(4)
    out[:3, :3] = blender_frames.vectors_to_blender(np.eye(3)).T
    return out


def hanim_from_local(mesh_obj, armature_obj) -> np.ndarray:
    """4x4: the mesh object's local coordinates -> the H-Anim frame of the skeleton the
    armature carries: C^-1 M_arm^-1 M_mesh (module docstring)."""
    c = _hanim_to_blender_matrix()
    return np.linalg.inv(c) @ np.linalg.inv(_matrix(armature_obj.matrix_world)) @ _matrix(mesh_obj.matrix_world)


def _skeleton(skeleton):
    if skeleton is None or isinstance(skeleton, str):
        return require().load_skeleton(skeleton or "hanim/loa1")
    return skeleton


def _resolve_bones(armature_obj, joint_names, mapping) -> Dict[str, str]:
    """{joint: bone name} used for the vertex groups: the joints themselves without a mapping."""
    if mapping is None:
        return {j: j for j in joint_names}
    if isinstance(mapping, str) and mapping == "auto":
        resolved = mapping_mod.auto_detect(armature_obj).mapping
    else:
        resolved = mapping_mod.check(mapping, armature_obj)
    return {j: b for j, b in resolved.mapped.items() if j in joint_names}


# ----------------------------------------------------------------------------------------------
# Reading the mesh


@dataclass
class MeshData:
    """What bind_mesh reads of a mesh, in the mesh object's local space (Blender's frame)."""
    positions: np.ndarray            # (V, 3) float32
    normals: np.ndarray              # (V, 3) float32
    polygon_offsets: np.ndarray      # (P + 1,) uint32
    polygon_vertices: np.ndarray     # (sum of polygon sizes,) uint32
    groups: Dict[str, Tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # name: (idx, w)


def read_mesh(mesh_obj) -> MeshData:
    """Vertices, vertex normals and polygons with foreach_get, and the vertex groups' weights
    (vertex index, weight) per group name."""
    obj = _check_mesh(mesh_obj)
    mesh = obj.data
    V = len(mesh.vertices)
    pos = np.empty(V * 3, np.float32)
    nrm = np.empty(V * 3, np.float32)
    mesh.vertices.foreach_get("co", pos)
    mesh.vertices.foreach_get("normal", nrm)
    P = len(mesh.polygons)
    starts = np.empty(P, np.int64)
    totals = np.empty(P, np.int64)
    mesh.polygons.foreach_get("loop_start", starts)
    mesh.polygons.foreach_get("loop_total", totals)
    loops = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", loops)
    offsets = np.zeros(P + 1, np.int64)
    np.cumsum(totals, out=offsets[1:])
    if P and not np.array_equal(starts, offsets[:-1]):  # polygons' loops not in polygon order
        loops = loops[np.repeat(starts - offsets[:-1], totals) + np.arange(offsets[-1])]
    elif P:
        loops = loops[:offsets[-1]]
    # Vertex groups: Blender has no bulk access to them, so one pass over the vertices.
    names = [g.name for g in obj.vertex_groups]
    vid: List[int] = []
    gid: List[int] = []
    wts: List[float] = []
    for v in mesh.vertices:
        i = v.index
        for e in v.groups:
            vid.append(i)
            gid.append(e.group)
            wts.append(e.weight)
    vid_a = np.asarray(vid, np.int64)
    gid_a = np.asarray(gid, np.int64)
    w_a = np.asarray(wts, np.float32)
    groups = {}
    if len(gid_a):
        order = np.argsort(gid_a, kind="stable")
        gid_s = gid_a[order]
        bounds = np.searchsorted(gid_s, np.arange(len(names) + 1))
        for g, name in enumerate(names):
            sel = order[bounds[g]:bounds[g + 1]]
            groups[name] = (vid_a[sel], w_a[sel])
    else:
        groups = {name: (np.zeros(0, np.int64), np.zeros(0, np.float32)) for name in names}
    return MeshData(pos.reshape(V, 3), nrm.reshape(V, 3), offsets.astype(np.uint32),
                    loops.astype(np.uint32), groups)


# ----------------------------------------------------------------------------------------------
# Binding


def bind_mesh(mesh_obj, armature_obj, skeleton=None, mapping=None, threshold: float = 0.999, *,
              ignore_groups: Sequence[str] = (), rest_tolerance: Optional[float] = 0.01,
              normals: bool = True):
    """A microcap Skin of `mesh_obj` (its rest mesh, object mode data) on `skeleton` (a
    microcap.Skeleton or rig name; default hanim/loa1), with the vertex groups named after the
    joints (mapping=None) or after the bones `mapping` gives them on `armature_obj`.

    threshold: a vertex with at least this share of its weight on one joint is rigid.
    ignore_groups: vertex group names to leave out (non-deforming groups).
    rest_tolerance: metres a bone's rest head may be from its joint's rest centre (None: not
    checked). SkinBindError (module docstring) otherwise."""
    microcap = require()
    obj = _check_mesh(mesh_obj)
    arm = require_armature(armature_obj)
    sk = _skeleton(skeleton)
    if not (isinstance(threshold, (int, float)) and 0.5 < threshold <= 1.0):
        raise SkinBindError(f"threshold must be in (0.5, 1], got {threshold!r}")
    if obj.mode == "EDIT":
        raise SkinBindError(f"mesh '{obj.name}' is in edit mode: bind it in object mode")
    joint_names = list(sk.joint_names)
    bones = _resolve_bones(arm, joint_names, mapping)
    joint_of_group = {b: j for j, b in bones.items()}
    data = read_mesh(obj)
    V = len(data.positions)
    if V == 0:
        raise SkinBindError(f"mesh '{obj.name}' has no vertices")
    if not data.groups:
        raise SkinBindError(f"mesh '{obj.name}' has no vertex groups: weight it to the bones "
                            f"of '{arm.name}' (vertex groups named as the bones) first")
    ignore = set(ignore_groups)
    weights = {}
    what = "H-Anim joint" if mapping is None else "bone the mapping gives a joint"
    for name, (idx, w) in data.groups.items():
        if name in ignore:
            continue
        if name not in joint_of_group:
            raise SkinBindError(f"mesh '{obj.name}': vertex group '{name}' names no {what} of "
                                f"'{sk.name}' ({len(idx)} vertices): rename it, or list it in "
                                f"ignore_groups")
        bad = np.flatnonzero(~np.isfinite(w) | (w < 0))
        if len(bad):
            k = int(bad[0])
            raise SkinBindError(f"mesh '{obj.name}': vertex {int(idx[k])} has weight {float(w[k])!r} "
                                f"in vertex group '{name}': weights must be finite and not negative")
        weights[joint_of_group[name]] = (idx, w)
    if not weights:
        raise SkinBindError(f"mesh '{obj.name}': every vertex group is ignored")
    # Bones away from their joints: the native skin turns about the joints.
    if rest_tolerance is not None:
        rest = np.asarray(sk.rest_positions, np.float64)
        for joint in weights:
            bone = arm.data.bones.get(bones[joint])
            if bone is None:
                raise SkinBindError(f"mesh '{obj.name}': vertex group '{bones[joint]}' (joint {joint}) "
                                    f"has no bone in armature '{arm.name}'")
            head = blender_frames.vectors_from_blender(np.array(bone.head_local, np.float64))
            d = float(np.linalg.norm(head - rest[joint_names.index(joint)]))
            if d > rest_tolerance:
                raise SkinBindError(
                    f"armature '{arm.name}': bone '{bone.name}' (joint {joint}) has its rest head "
                    f"{d:.4f} m from the joint's rest centre in skeleton '{sk.name}' (tolerance "
                    f"{rest_tolerance} m): bind on an armature in the skeleton's rest pose and "
                    f"proportions (armature.create_hanim_armature of the same skeleton)")
    m = hanim_from_local(obj, arm)
    pos = (data.positions.astype(np.float64) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
    nrm = None
    if normals:
        n = data.normals.astype(np.float64) @ np.linalg.inv(m[:3, :3])  # inverse transpose
        length = np.linalg.norm(n, axis=1, keepdims=True)
        zero = np.flatnonzero(length[:, 0] < 1e-12)
        if len(zero):  # a loose vertex or a degenerate corner: any unit normal does
            n[zero] = (0.0, 1.0, 0.0)
            length[zero] = 1.0
        nrm = np.ascontiguousarray(n / length, np.float32)
    try:
        return microcap.skin.build(sk, np.ascontiguousarray(pos), nrm, weights,
                                   polygons=(data.polygon_offsets, data.polygon_vertices),
                                   threshold=float(threshold))
    except ValueError as exc:
        text = str(exc)
        for joint, bone in bones.items():  # the native message names joints; say the group
            if bone != joint:
                text = text.replace(f"'{joint}'", f"'{bone}' (joint {joint})")
        raise SkinBindError(f"mesh '{obj.name}': {text}") from None


# ----------------------------------------------------------------------------------------------
# Splitting the polygon groups


def _bone_parent_matrix_rest(armature_obj, bone) -> np.ndarray:
    """The world matrix a BONE-parented child gets at the rest pose: the armature object, the
    bone's rest matrix, moved to the bone's tail (Blender parents to the tail)."""
    tail = np.eye(4)
    tail[1, 3] = bone.length
    return _matrix(armature_obj.matrix_world) @ _matrix(bone.matrix_local) @ tail


def split_polygon_groups(mesh_obj, armature_obj, skeleton=None, mapping=None,
                         threshold: float = 0.999, *, skin=None, ignore_groups: Sequence[str] = (),
                         rest_tolerance: Optional[float] = 0.01,
                         name_format: str = "{object}.{bone}") -> List[object]:
    """Moves the rigid polygon groups of `mesh_obj` (polygons whose vertices all ride one joint)
    into new mesh objects, one per joint, parented to its bone (parent_type BONE) at the same
    world placement, and leaves the blended rest in `mesh_obj` with its Armature modifier.
    Returns the new objects (sorted by joint index; empty when nothing is rigid).

    The pieces are copies of the object (materials, other modifiers, custom properties) with
    their polygons only and the Armature modifiers deforming by `armature_obj` removed; UVs and
    other attributes follow the polygons (bmesh). Vertices a piece shares with the rest are
    duplicated, so the seams stay closed. A mesh datablock used by other objects is copied for
    `mesh_obj` first (theirs stays whole). Each piece has custom properties microcap_joint and
    microcap_split_from. Only bpy.data and bmesh are used (no operators), so an operator can wrap
    the call as one undo step. Object-level animation is not copied to the pieces (their
    transform is the bone's). When every polygon is rigid the original object is left with the
    loose geometry it had (none, usually) and still deforms nothing visible. skin: a Skin bound from this mesh (bind_mesh), else made here with
    the other arguments (as bind_mesh's). SplitError / SkinBindError; on failure nothing
    changes."""
    import bmesh
    import bpy
    from mathutils import Matrix

    obj = _check_mesh(mesh_obj, SplitError)
    arm = require_armature(armature_obj)
    if obj.mode != "OBJECT":
        raise SplitError(f"mesh '{obj.name}' is in {obj.mode.lower()} mode: split in object mode")
    sk = _skeleton(skeleton)
    if skin is None:
        skin = bind_mesh(obj, arm, sk, mapping, threshold, ignore_groups=ignore_groups,
                         rest_tolerance=rest_tolerance, normals=False)
    mesh = obj.data
    polygon_joints = np.asarray(skin.polygon_joints, np.int64)
    if skin.vertex_count != len(mesh.vertices) or len(polygon_joints) != len(mesh.polygons):
        raise SplitError(f"the skin has {skin.vertex_count} vertices and {len(polygon_joints)} polygons, "
                         f"mesh '{obj.name}' {len(mesh.vertices)} and {len(mesh.polygons)}: bind it again")
    joint_names = list(sk.joint_names)
    bones = _resolve_bones(arm, joint_names, mapping)
    joints = [int(j) for j in np.unique(polygon_joints[polygon_joints >= 0])]
    if not joints:
        return []
    for j in joints:
        if bones.get(joint_names[j]) not in arm.data.bones:
            raise SplitError(f"joint {joint_names[j]} has rigid polygons but no bone in '{arm.name}'")
        if arm.data.bones[bones[joint_names[j]]].use_relative_parent:
            raise SplitError(f"bone '{bones[joint_names[j]]}' of '{arm.name}' has Relative Parenting "
                             f"on: turn it off to parent the split pieces to it")

    bpy.context.view_layer.update()  # matrix_world up to date
    world = _matrix(obj.matrix_world)
    basis_inv = np.linalg.inv(_matrix(obj.matrix_basis))
    collections = list(obj.users_collection) or [bpy.context.scene.collection]

    def keep_only(target_mesh, keep_faces: np.ndarray, drop_loose: bool):
        """Deletes the polygons not kept, with the edges and vertices only they used; with
        drop_loose also every edge and vertex left without a polygon (a piece takes no loose
        geometry; the rest keeps what it had)."""
        bm = bmesh.new()
        try:
            bm.from_mesh(target_mesh)
            bm.faces.ensure_lookup_table()
            doomed = [bm.faces[i] for i in np.flatnonzero(~keep_faces)]
            if doomed:
                bmesh.ops.delete(bm, geom=doomed, context="FACES")
            if drop_loose:
                loose_v = [v for v in bm.verts if not v.link_faces]
                if loose_v:
                    bmesh.ops.delete(bm, geom=loose_v, context="VERTS")
                loose_e = [e for e in bm.edges if not e.link_faces]
                if loose_e:
                    bmesh.ops.delete(bm, geom=loose_e, context="EDGES")
            bm.to_mesh(target_mesh)
        finally:
            bm.free()
        target_mesh.update()

    created = []
    new_meshes = []
    original_mesh = obj.data
    try:
        for j in joints:
            bone = arm.data.bones[bones[joint_names[j]]]
            piece_mesh = mesh.copy()
            new_meshes.append(piece_mesh)
            keep_only(piece_mesh, polygon_joints == j, True)
            piece = obj.copy()
            piece.data = piece_mesh
            piece.animation_data_clear()
            for mod in [m for m in piece.modifiers if m.type == "ARMATURE" and m.object == arm]:
                piece.modifiers.remove(mod)
            piece.name = piece_mesh.name = name_format.format(object=obj.name, bone=bone.name,
                                                              joint=joint_names[j])
            for coll in collections:
                coll.objects.link(piece)
            created.append(piece)
            piece.parent = arm
            piece.parent_type = "BONE"
            piece.parent_bone = bone.name
            inv = np.linalg.inv(_bone_parent_matrix_rest(arm, bone)) @ world @ basis_inv
            piece.matrix_parent_inverse = Matrix(inv.tolist())
            piece["microcap_joint"] = joint_names[j]
            piece["microcap_split_from"] = obj.name
        # The rest: the original object loses the rigid polygons (and what only they used).
        if mesh.users > 1:
            obj.data = mesh.copy()
            new_meshes.append(obj.data)
            mesh = obj.data
        keep_only(mesh, polygon_joints < 0, False)
    except Exception as exc:
        if obj.data != original_mesh:
            obj.data = original_mesh
        for piece in created:
            bpy.data.objects.remove(piece)
        for m in new_meshes:
            if m.users == 0:
                bpy.data.meshes.remove(m)
        if isinstance(exc, MicroCapBlenderError):
            raise
        raise SplitError(f"splitting '{obj.name}' failed: {type(exc).__name__}: {exc}") from exc
    return created


# ----------------------------------------------------------------------------------------------
# Point cache


@dataclass
class PointCacheResult:
    path: str
    format: str
    frame_start: int
    frame_count: int
    fps: float
    vertex_count: int
    seconds: float            # time spent deforming and writing


def _pose_frames(motion, rate: float):
    """World rotations (K, J, 4) and positions (K, J, 3), float32, of the motion at the scene
    frames: Motion.resample, as bake.bake_motion resamples (world rotations by slerp, the root
    translation linearly), the positions by forward kinematics of the resampled rotations."""
    try:
        resampled = motion.resample(rate)
    except ValueError as exc:  # MotionError
        raise PointCacheError(str(exc)) from None
    return (np.ascontiguousarray(resampled.world_rotations, np.float32),
            np.ascontiguousarray(resampled.world_positions, np.float32))


def _feet_on_the_floor(arm, mapping, skeleton, motion, rotations, positions, block: int = 1024):
    """The positions raised or lowered frame by frame as bake.bake_motion places the root
    (retarget.feet_lift: the armature's posed feet on its floor), so the cache and a baked action
    of the same motion coincide; as they are when the armature's feet are not mapped."""
    from . import retarget

    try:
        resolved = (mapping_mod.auto_detect(arm).mapping if mapping is None or mapping == "auto"
                    else mapping_mod.check(mapping, arm))
        plan = retarget.plan(arm, resolved, _skeleton(skeleton), motion.joint_names, motion.rest_positions)
    except MicroCapBlenderError:
        return positions
    if not plan.feet or not any(b.root and b.keyed for b in plan.bones):
        return positions
    positions = positions.copy()  # (resample may hand back the motion's own array)
    fp = retarget.frame_plan(plan)
    rest_height = float(np.asarray(motion.rest_positions, np.float64)[0, 1])
    for s in range(0, len(rotations), block):
        lift = retarget.feet_lift(plan, retarget.bone_world(fp, rotations[s:s + block].astype(np.float64)))
        # The bake's root rises by `lift` (armature units) from its rest height; the motion's by T_y.
        rise = lift / plan.scale - (positions[s:s + block, 0, 1] - rest_height)
        positions[s:s + block, :, 1] += rise[:, None].astype(np.float32)
    return positions


def _check_motion_for(motion, skin, label):
    try:
        J = len(motion.joint_names)
        world = np.asarray(motion.world_rotations)
        times = np.asarray(motion.times, np.float64)
        rest = np.asarray(motion.rest_positions, np.float64)
    except (AttributeError, TypeError, ValueError) as exc:
        raise PointCacheError(f"'{label}': not a microcap Motion ({exc})") from None
    if times.ndim != 1 or len(times) < 1:
        raise PointCacheError(f"'{label}': Motion.times: expected a non-empty 1-D array, got shape {times.shape}")
    if J != skin.joint_count:
        raise PointCacheError(f"'{label}': the motion has {J} joints, the skin's skeleton {skin.joint_count}")
    if world.shape != (len(times), J, 4):
        raise PointCacheError(f"'{label}': Motion.world_rotations: expected shape {(len(times), J, 4)}, "
                              f"got {world.shape}")
    off = np.linalg.norm(rest + np.asarray(skin.inverse_rest_translations, np.float64), axis=1)
    if off.max() > 1e-4:
        j = int(off.argmax())
        raise PointCacheError(f"'{label}': the motion's rest centre of joint {motion.joint_names[j]} is "
                              f"{off[j]:.4f} m from the skin's: bind the mesh on the motion's skeleton")
    for name in ("world_rotations", "world_positions", "root_translations"):
        if not np.isfinite(np.asarray(getattr(motion, name))).all():
            raise PointCacheError(f"'{label}': Motion.{name}: NaN or infinite values")


def export_point_cache(mesh_obj, armature_obj, motion, path, format: str = "pc2", skin=None,
                       progress: Optional[Callable[[int, int], None]] = None, *, skeleton=None,
                       mapping=None, threshold: float = 0.999, fps: Optional[float] = None,
                       frame_start: Optional[int] = None, threads: Optional[int] = None,
                       scene=None) -> PointCacheResult:
    """Writes the deformed mesh of every scene frame of `motion` (microcap.motion.Motion) to a
    PC2 or MDD file at `path`, deformed natively (Skin.deform), in the mesh object's local
    space (module docstring). Blender's depsgraph is not evaluated.

    skin: from bind_mesh (else bound here with skeleton, mapping and threshold). fps: the frame
    rate to resample to (default the scene's), frame_start: the first frame (default the
    scene's frame_start; the PC2 header's start frame), both as bake.bake_motion so the cache
    lines up with a baked action. progress(done, total) every few frames. threads: deforming
    threads (default: one core fewer than the machine has, at least 1: the file is written from
    another thread at the same time; on 2 cores one deforming thread exports 1.5x faster than
    two). Written to a temporary file then renamed: a failure leaves no partial file."""
    import bpy

    t_start = time.perf_counter()
    obj = _check_mesh(mesh_obj, PointCacheError)
    arm = require_armature(armature_obj)
    pointcache = require().pointcache
    fmt = str(format).lower()
    if fmt not in pointcache.FORMATS:
        raise PointCacheError(f"format must be one of {', '.join(pointcache.FORMATS)}, got {format!r}")
    scene = scene or bpy.context.scene
    if fps is None:
        rate = float(scene.render.fps) / float(scene.render.fps_base)
    elif isinstance(fps, (int, float)) and fps > 0 and math.isfinite(fps):
        rate = float(fps)
    else:
        raise PointCacheError(f"fps must be a positive number, got {fps!r}")
    start = int(scene.frame_start if frame_start is None else frame_start)
    if skin is None:
        skin = bind_mesh(obj, arm, skeleton, mapping, threshold, normals=False)
    V = len(obj.data.vertices)
    if skin.vertex_count != V:
        raise PointCacheError(f"the skin has {skin.vertex_count} vertices, mesh '{obj.name}' {V}: bind it again")
    _check_motion_for(motion, skin, obj.name)
    rotations, positions = _pose_frames(motion, rate)
    positions = _feet_on_the_floor(arm, mapping, skeleton, motion, rotations, positions)
    K = len(rotations)
    bpy.context.view_layer.update()
    local = np.linalg.inv(hanim_from_local(obj, arm))
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise PointCacheError(f"cannot write '{path}': folder '{folder}' does not exist")
    try:
        pointcache.write_point_cache(path, skin, rotations, positions, fmt, transform=local,
                                     frame_start=start, fps=rate, threads=threads, progress=progress)
    except OSError as exc:
        raise PointCacheError(f"cannot write point cache '{path}': {exc}") from None
    return PointCacheResult(path=path, format=fmt, frame_start=start, frame_count=K, fps=rate,
                            vertex_count=V, seconds=time.perf_counter() - t_start)


def add_mesh_cache(obj, path, frame_start: Optional[int] = None, name: str = "MicroCap cache",
                   disable_armature: bool = True):
    """A MeshCache modifier reading `path` (PC2 or MDD by its extension) on `obj`, first in its
    stack, cache frame 0 at scene frame `frame_start` (default the scene's): the exported take
    plays back without the armature. disable_armature: turns the object's Armature modifiers
    off (viewport and render), as they would deform the cached vertices again."""
    import bpy

    _check_mesh(obj, PointCacheError)
    path = os.path.abspath(os.fspath(path))
    fmt = os.path.splitext(path)[1].lower().lstrip(".")
    if fmt not in require().pointcache.FORMATS:
        raise PointCacheError(f"'{path}': expected a .pc2 or .mdd file")
    mod = obj.modifiers.new(name, "MESH_CACHE")
    mod.cache_format = fmt.upper()
    mod.filepath = path
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = float(bpy.context.scene.frame_start if frame_start is None else frame_start)
    mod.frame_scale = 1.0
    mod.deform_mode = "OVERWRITE"
    mod.interpolation = "LINEAR"
    mod.forward_axis = "POS_Y"
    mod.up_axis = "POS_Z"
    if obj.modifiers[0] != mod:
        if hasattr(obj.modifiers, "move"):  # Blender 4.x
            obj.modifiers.move(len(obj.modifiers) - 1, 0)
        else:
            with bpy.context.temp_override(object=obj, active_object=obj):
                bpy.ops.object.modifier_move_to_index(modifier=mod.name, index=0)
    if disable_armature:
        for m in obj.modifiers:
            if m.type == "ARMATURE":
                m.show_viewport = m.show_render = False
    return mod
