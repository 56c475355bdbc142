# SPDX-License-Identifier: GPL-3.0-or-later
"""A character linked from a library .blend and made a library override (what an animator gets
from Object > Library Override > Make): baking and live posing drive the override without making
it local. The H-Anim reference armature is saved to a library file in a collection, the local
copies are removed (the file the test then works in holds none of it), the collection is linked
back and overridden with ID.override_hierarchy_create (the same call in Blender 3.4 and 4.3; the
armature object made user-editable, as Make does for armatures). Then:
  - the simulated CMU walk, solved unrestricted, is baked onto the override: every mapped bone's
    evaluated world direction within 2 degrees of the ground truth on every frame, and the
    object is still an override of the linked one, its armature data still not local, no local
    copy made;
  - live posing (retarget.solve_frame, set as live.py sets it) poses the override the same way.
A plain linked object (no override) is refused with LinkedDataError and nothing changes."""
import bpy
import numpy as np
import pytest

import microcap

from microcap_blender import armature, bake, blender_frames, mapping, retarget
from microcap_blender.errors import LinkedDataError

from bake_support import (SceneGuard, angles_deg, evaluated_directions, need_walk,
                          simulate_walk_take, truth_directions)

TOLERANCE_DEG = 2.0
FPS = 30
COLLECTION = "MicroCap Character"


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """Path of a library .blend holding COLLECTION with the H-Anim reference armature."""
    path = str(tmp_path_factory.mktemp("library") / "character.blend")
    guard = SceneGuard()
    coll = bpy.data.collections.new(COLLECTION)
    arm = armature.create_hanim_armature(microcap.load_skeleton(), name="Character", collection=coll)
    data = arm.data
    bpy.data.libraries.write(path, {coll}, fake_user=True)
    bpy.data.objects.remove(arm)
    bpy.data.armatures.remove(data)
    bpy.data.collections.remove(coll)
    guard.cleanup()
    return path


@pytest.fixture
def scene():
    guard = SceneGuard()
    bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = FPS, 1.0
    colls_before = set(bpy.data.collections)
    libs_before = set(bpy.data.libraries)
    yield guard
    for c in list(bpy.data.collections):
        if c not in colls_before:
            bpy.data.collections.remove(c)
    guard.cleanup()
    for lib in list(bpy.data.libraries):
        if lib not in libs_before:
            bpy.data.libraries.remove(lib)
    bpy.data.orphans_purge(do_local_ids=True, do_linked_ids=True, do_recursive=True)


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    from microcap.convert import ConvertOptions
    need_walk()
    take, truth = simulate_walk_take(tmp_path_factory.mktemp("walk") / "walk.mctake", with_truth=True)
    motion = bake.solve_take(take, "tpose", ConvertOptions(restrict=False)).motion
    return motion, truth, microcap.load_skeleton()


def link_collection(path):
    assert COLLECTION not in bpy.data.collections
    with bpy.data.libraries.load(path, link=True) as (source, target):
        assert COLLECTION in source.collections
        target.collections = [COLLECTION]
    linked = target.collections[0]
    assert linked.library is not None
    return linked


def override_character(path):
    """The armature object of a library override of the linked collection."""
    linked = link_collection(path)
    context = bpy.context
    root = linked.override_hierarchy_create(context.scene, context.view_layer)
    assert root is not None and root.override_library is not None
    obj = next(o for o in root.all_objects if o.type == "ARMATURE")
    obj.override_library.is_system_override = False  # user-editable, as Make does for armatures
    return obj


def assert_still_overridden(obj):
    assert obj.library is None and obj.override_library is not None, "the object was made local"
    assert obj.override_library.reference.library is not None
    data = obj.data
    assert data.library is not None or data.override_library is not None, "the armature data was made local"
    plain_local = [o.name for o in bpy.data.objects if o.type == "ARMATURE" and o.library is None
                   and o.override_library is None]
    assert plain_local == [], f"local copies made: {plain_local}"


def test_bake_onto_a_library_override(scene, library, walk):
    motion, truth, sk = walk
    obj = override_character(library)
    assert_still_overridden(obj)
    result = bake.bake_motion(obj, motion, "auto", action_name="walk on override")
    assert result.mapping.name == mapping.load_preset("hanim").name and result.unmapped_joints == []
    assert_still_overridden(obj)
    assert result.action.library is None  # the take is local data of this file
    assert [t.name for t in obj.animation_data.nla_tracks][-1] == result.action.name
    bones = result.mapping.mapped
    frames = result.frame_start + np.arange(result.frame_count)
    times = motion.times[0] + np.arange(result.frame_count) / result.fps
    got = evaluated_directions(obj, list(bones.values()), frames)
    want = truth_directions(truth, sk, obj, bones, times)
    err = angles_deg(got, want)
    print(f"\nlibrary override: worst direction error against the ground truth over {len(frames)} "
          f"frames: {err.max():.3f} deg")
    assert len(frames) > 200 and err.max() < TOLERANCE_DEG


def test_live_posing_a_library_override(scene, library, walk):
    motion, truth, sk = walk
    obj = override_character(library)
    resolved = mapping.check("hanim", obj)
    fp = retarget.frame_plan(retarget.plan(obj, resolved, sk, list(motion.joint_names), motion.rest_positions))
    for n in fp.names:
        obj.pose.bones[n].rotation_mode = "QUATERNION"
    bones = resolved.mapped
    worst = 0.0
    for k in range(250, len(motion.times), 97):  # after the T-pose prelude
        wxyz = blender_frames.xyzw_to_wxyz(retarget.solve_frame(fp, motion.world_rotations[k])).tolist()
        for n, q in zip(fp.names, wxyz):
            obj.pose.bones[n].rotation_quaternion = q
        bpy.context.view_layer.update()
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = ev.matrix_world
        got = np.array([[np.array(mw @ ev.pose.bones[b].tail) - np.array(mw @ ev.pose.bones[b].head)
                         for b in bones.values()]])
        got /= np.linalg.norm(got, axis=-1, keepdims=True)
        want = truth_directions(truth, sk, obj, bones, motion.times[k:k + 1])
        worst = max(worst, float(angles_deg(got, want).max()))
    print(f"\nlive posing a library override: worst direction error {worst:.3f} deg")
    assert worst < TOLERANCE_DEG
    assert_still_overridden(obj)


def test_a_linked_object_without_override_is_refused(scene, library):
    linked = link_collection(library)
    obj = next(o for o in linked.all_objects if o.type == "ARMATURE")
    assert obj.library is not None and obj.override_library is None
    actions = set(bpy.data.actions)
    with pytest.raises(LinkedDataError, match="library override"):
        bake.bake_motion(obj, _still_motion(), "hanim")
    assert set(bpy.data.actions) == actions and obj.animation_data is None


def _still_motion(frames=5):
    from microcap.motion import Motion
    sk = microcap.load_skeleton()
    q = np.zeros((frames, sk.joint_count, 4), np.float32)
    q[..., 3] = 1
    return Motion.from_local(sk, np.arange(frames) / 30.0, q)
