# SPDX-License-Identifier: GPL-3.0-or-later
"""Mapping presets (rigs/mappings/*.json): every preset reads and covers LOA-1; prefixes
(Mixamo's numbered ones); user presets saved and read back; validation names missing bones."""
import json

import bpy
import pytest

import microcap
from microcap_blender import core, mapping
from microcap_blender.errors import MappingError, MissingBonesError

from bake_support import SceneGuard

PRESETS = ("hanim", "blender_metarig", "rigify_deform", "mixamo", "cmu_bvh", "mpfb_default")


@pytest.fixture
def scene():
    guard = SceneGuard()
    yield guard
    guard.cleanup()


def test_core_imports_the_package_once():
    assert core.microcap is microcap and core.error is None and core.source == "sys.path"
    assert core.require() is microcap


def test_every_preset_reads_and_covers_loa1():
    presets = mapping.list_presets(include_user=False)
    assert sorted(presets) == sorted(PRESETS)
    skeleton = microcap.load_skeleton()
    for name in PRESETS:
        m = mapping.load_preset(name)
        assert list(m.bones) == list(skeleton.joint_names), name
        assert len(m.mapped) >= 15, name


def test_mixamo_prefix_is_a_pattern():
    m = mapping.load_preset("mixamo")
    names = [b.replace("mixamorig:", "mixamorig7:") for b in m.mapped.values()] + ["mixamorig7:Spine1"]
    resolved, missing = mapping.resolve(m, names)
    assert missing == {} and resolved.bones["l_knee"] == "mixamorig7:LeftLeg"
    d = mapping.auto_detect(names)
    assert d.preset == "mixamo" and d.unmapped == ["sacroiliac"]


def test_user_preset_round_trip_and_errors(tmp_path):
    m = mapping.load_preset("cmu_bvh")
    m.bones["vl5"] = "Chest2"
    path = mapping.save_preset(m, str(tmp_path / "mine.json"), name="My CMU")
    back = mapping.load_preset(path)
    assert back.name == "My CMU" and back.bones["vl5"] == "Chest2" and back.bones == m.bones
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "microcap-mapping", "version": 1, "name": "x",
                               "bones": {"l_knee": "A", "r_knee": "A"}}))
    with pytest.raises(MappingError, match="bone A is mapped twice"):
        mapping.load_preset(str(bad))
    bad.write_text(json.dumps({"format": "microcap-mapping", "version": 1, "name": "x",
                               "bones": {"l_kneee": "A"}}))
    with pytest.raises(MappingError, match="not LOA-1 joints: l_kneee"):
        mapping.load_preset(str(bad))
    with pytest.raises(MappingError, match="no mapping preset 'nope'"):
        mapping.load_preset("nope")


def test_validation_names_the_missing_bone(scene):
    data = bpy.data.armatures.new("Partial")
    obj = bpy.data.objects.new("Partial", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for name in ("Hips", "LeftHip", "LeftKnee"):
        b = data.edit_bones.new(name)
        b.tail = (0, 0, 1)
    bpy.ops.object.mode_set(mode="OBJECT")
    messages = mapping.validate("cmu_bvh", obj)
    assert "bone 'LeftAnkle' (joint l_talocrural) is not in armature 'Partial'" in messages
    assert len(messages) == 13
    with pytest.raises(MissingBonesError, match="'RightWrist' \\(joint r_radiocarpal\\)"):
        mapping.check("cmu_bvh", obj)
    d = mapping.auto_detect(obj)
    assert d.preset == "cmu_bvh" and d.matched == ["humanoid_root", "l_hip", "l_knee"]
