# SPDX-License-Identifier: GPL-3.0-or-later
"""Bad input through the operators and the plain functions: an armature missing mapped bones, a
mesh instead of an armature, a take that does not exist, a source that is not there. The
operators report a clear message (an ERROR report: bpy.ops raises RuntimeError with it when
called from Python) and leave the scene unchanged; the functions raise errors.py's exceptions."""
import re

import addon_utils
import bpy
import pytest

from microcap_blender import armature, bake, live
from microcap_blender.errors import MissingBonesError, NotAnArmatureError, SourceError, TakeNotFoundError

from bake_support import SceneGuard

MODULE = "microcap_blender"
UDP = "udp://127.0.0.1:0?protocol=microcap"


@pytest.fixture
def scene():
    guard = SceneGuard()
    addon_utils.enable(MODULE, default_set=True)
    yield guard
    live.stop_live()
    addon_utils.disable(MODULE, default_set=True)
    guard.cleanup()


def counts():
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "actions", "armatures", "meshes")}, \
        sorted(o.name for o in bpy.data.objects)


def poses(obj):
    return {pb.name: (pb.rotation_mode, tuple(pb.rotation_quaternion)) for pb in obj.pose.bones}


def assert_refused(op, match, **props):
    before = counts()
    with pytest.raises(RuntimeError, match=match) as info:
        op(**props)
    assert counts() == before
    assert not live.is_running() and not bpy.app.timers.is_registered(live.tick)
    print(f"\n{op.idname_py()}: {info.value}")
    return str(info.value)


def armature_lacking_a_knee():
    arm = armature.create_hanim_armature(name="NoKnee")
    arm.data.bones["l_knee"].name = "knee_renamed"
    return arm


def mesh_object():
    obj = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def test_armature_missing_mapped_bones(scene):
    arm = armature_lacking_a_knee()
    before = poses(arm)
    msg = assert_refused(bpy.ops.microcap.live_start, "lacks bone", armature=arm.name, mapping="hanim", url=UDP)
    assert "'l_knee' (joint l_knee)" in msg
    assert_refused(bpy.ops.microcap.bake, "lacks bone", armature=arm.name, mapping="hanim",
                   filepath="/nonexistent/take.mctake")
    assert poses(arm) == before and arm.animation_data is None
    with pytest.raises(MissingBonesError):
        live.start_live(arm, UDP, "hanim")


def test_mesh_instead_of_armature(scene):
    mesh = mesh_object()
    bpy.context.scene.microcap.armature = None
    said = re.escape(f"'{mesh.name}' is a mesh, not an armature")
    assert_refused(bpy.ops.microcap.live_start, said, url=UDP, mapping="hanim")
    assert_refused(bpy.ops.microcap.bake, said, filepath="/nonexistent.mctake")
    assert_refused(bpy.ops.microcap.live_start, "no object 'Nope'", armature="Nope", url=UDP)
    assert mesh.animation_data is None
    with pytest.raises(NotAnArmatureError):
        live.start_live(mesh, UDP, "hanim")


def test_take_that_does_not_exist(scene, tmp_path):
    arm = armature.create_hanim_armature()
    missing = str(tmp_path / "no-such-take.mctake")
    assert_refused(bpy.ops.microcap.bake, "does not exist", armature=arm.name, filepath=missing, mapping="hanim")
    bpy.context.scene.microcap.take_path = ""
    assert_refused(bpy.ops.microcap.bake, "no take given", armature=arm.name, mapping="hanim")
    assert arm.animation_data is None
    with pytest.raises(TakeNotFoundError):
        bake.bake_take(arm, missing, "hanim")


def test_source_that_is_not_there(scene):
    arm = armature.create_hanim_armature()
    before = poses(arm)
    msg = assert_refused(bpy.ops.microcap.live_start, "cannot open source 'serial:///dev/does-not-exist'",
                         armature=arm.name, mapping="hanim", url="serial:///dev/does-not-exist")
    assert "No such file" in msg
    assert_refused(bpy.ops.microcap.live_start, "cannot open source", armature=arm.name, mapping="hanim",
                   url="file:///nonexistent/capture.bin?protocol=microcap")
    assert poses(arm) == before
    with pytest.raises(SourceError):
        live.start_live(arm, "serial:///dev/does-not-exist", "hanim")
    # Operators needing a session say so.
    assert_refused(bpy.ops.microcap.calibrate, "no live session")
    assert_refused(bpy.ops.microcap.record_start, "no live session")


def test_the_bake_operator_takes_the_panels_worlds(scene, monkeypatch, tmp_path):
    """The Bake button passes the panel's Worlds choice (or its own) to bake_take."""
    seen = []

    def fake_bake_take(*args, **kwargs):
        seen.append(kwargs.get("worlds"))
        raise bake.BakeError("stopped here by the test")

    monkeypatch.setattr(bake, "bake_take", fake_bake_take)
    arm = armature.create_hanim_armature()
    take = tmp_path / "any.mctake"
    take.write_bytes(b"")
    bpy.context.scene.microcap.worlds = "per-sensor"
    for kwargs in ({}, {"worlds": "shared"}):
        with pytest.raises(RuntimeError, match="stopped here by the test"):
            bpy.ops.microcap.bake(filepath=str(take), armature=arm.name, mapping="hanim", **kwargs)
    assert seen == ["per-sensor", "shared"]
