# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's Mapping table through its operators: Auto-detect fills the joint -> bone table and
reports what it could not map, the user edits a joint, Save Preset writes a user preset the
Mapping field then names and live driving takes; bad edits are refused with the bone named."""
import json

import addon_utils
import bpy
import pytest

from microcap_blender import armature, live, mapping

from bake_support import SceneGuard

MODULE = "microcap_blender"


@pytest.fixture
def scene(tmp_path, monkeypatch):
    guard = SceneGuard()
    addon_utils.enable(MODULE, default_set=True)
    # User presets go to a folder of the test's, not the real Blender config.
    monkeypatch.setattr(mapping, "user_presets_dir", lambda: str(tmp_path / "presets"))
    yield guard
    live.stop_live()
    addon_utils.disable(MODULE, default_set=True)
    guard.cleanup()


def refused(op, match, **props):
    with pytest.raises(RuntimeError, match=match) as info:
        op(**props)
    print(f"\n{op.idname_py()}: {info.value}")


def test_detect_edit_save_and_drive(scene, tmp_path):
    arm = armature.create_hanim_armature(name="Custom")
    arm.data.bones["l_knee"].name = "knee_left_custom"
    st = bpy.context.scene.microcap
    st.armature = arm

    assert bpy.ops.microcap.mapping_detect() == {"FINISHED"}
    table = {r.joint: r.bone for r in st.joint_bones}
    print(f"\ndetect: {st.mapping_report}")
    assert st.mapping == "hanim" and len(table) == 17
    assert table["l_knee"] == "" and table["r_knee"] == "r_knee"
    assert "l_knee" in st.mapping_report and "16 of 17" in st.mapping_report

    # An edit naming a bone the armature lacks is refused, naming it; nothing is written.
    next(r for r in st.joint_bones if r.joint == "l_knee").bone = "no_such_bone"
    refused(bpy.ops.microcap.mapping_save, "'no_such_bone' \\(joint l_knee\\)", name="my_rig")
    assert not (tmp_path / "presets").exists()

    next(r for r in st.joint_bones if r.joint == "l_knee").bone = "knee_left_custom"
    assert bpy.ops.microcap.mapping_save(name="my rig") == {"FINISHED"}
    saved = tmp_path / "presets" / "my_rig.json"
    data = json.loads(saved.read_text())
    assert data["name"] == "my rig" and data["bones"]["l_knee"] == "knee_left_custom"
    assert st.mapping == "my_rig" and "my_rig" in mapping.list_presets()
    assert mapping.check("my_rig", arm).mapped["l_knee"] == "knee_left_custom"

    # Load puts a preset back into the table; live takes the saved one.
    st.mapping = "hanim"
    assert bpy.ops.microcap.mapping_load() == {"FINISHED"}
    assert {r.joint: r.bone for r in st.joint_bones}["l_knee"] == ""
    assert "missing bones: l_knee (joint l_knee)" in st.mapping_report
    status = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "my_rig")
    assert status["running"] and status["mapping"] == "my rig"


def test_mapping_operators_refuse_bad_input(scene):
    st = bpy.context.scene.microcap
    mesh = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    bpy.context.scene.collection.objects.link(mesh)
    st.armature = None
    bpy.context.view_layer.objects.active = mesh
    refused(bpy.ops.microcap.mapping_detect, f"'{mesh.name}' is a mesh, not an armature")
    arm = armature.create_hanim_armature(name="Plain")
    st.armature = arm
    st.joint_bones.clear()
    refused(bpy.ops.microcap.mapping_save, "the mapping table is empty")
    for b in arm.data.bones:
        b.name = "x_" + b.name
    refused(bpy.ops.microcap.mapping_detect, "no mapping preset matches any of its bones")
