# SPDX-License-Identifier: GPL-3.0-or-later
"""The reference character (microcap_blender.character, scripts/make_character.py): it loads,
every vertex's weights sum to 1, the head, hands and feet are rigid, and a baked pose deforms it."""
import os
import subprocess

import bpy
import numpy as np
import pytest

import microcap
from bake_support import SceneGuard
from microcap_blender import bake, character

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture
def scene():
    guard = SceneGuard()
    yield guard
    guard.cleanup()


def weights_of(body):
    names = [g.name for g in body.vertex_groups]
    W = np.zeros((len(body.data.vertices), len(names)))
    for v in body.data.vertices:
        for g in v.groups:
            W[v.index, g.group] = g.weight
    return names, W


def test_make_character_script_writes_a_loadable_cache(tmp_path):
    out = tmp_path / "character.blend"
    cmd = [bpy.app.binary_path, "-b", "--factory-startup", "--python",
           os.path.join(ROOT, "scripts", "make_character.py"), "--", "--out", str(out),
           "--build", os.path.dirname(os.path.dirname(microcap.__file__))]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "make_character: wrote" in run.stdout
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert "up to date" in again.stdout                     # cached: not rebuilt
    with bpy.data.libraries.load(str(out)) as (src, dst):
        names = list(src.objects)
    assert set(names) == {character.CHARACTER_NAME, character.CHARACTER_NAME + " Body"}
    # Opened, the file shows the character: its scene holds both objects.
    opened = subprocess.run(
        [bpy.app.binary_path, "-b", "--factory-startup", str(out), "--python-expr",
         "import bpy; print('SCENE', sorted(o.name for o in bpy.context.scene.objects))"],
        capture_output=True, text=True, timeout=300)
    assert f"SCENE {sorted(names)}" in opened.stdout, opened.stdout[-2000:] + opened.stderr[-2000:]
    assert character.blend_file_version(str(out)) == tuple(bpy.app.version[:2])
    # The same cache as a newer Blender would have written it (build/ is shared by 3.4, 4.3 and
    # 5.x): the script rebuilds it, since an older Blender cannot read a newer one's file.
    with open(out, "rb") as f:
        data = f.read()
    major, minor = bpy.app.version[:2]
    with open(out, "wb") as f:
        f.write(b"BLENDER17-01v%02d%02d" % (major + 1, minor) + data[17:])
    assert character.blend_file_version(str(out)) == (major + 1, minor)
    third = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert "make_character: wrote" in third.stdout, third.stdout + third.stderr
    assert character.blend_file_version(str(out)) == tuple(bpy.app.version[:2])


def test_weights_sum_to_one_and_rigid_parts_are_rigid(scene):
    arm, body = character.build_character()
    sk = microcap.load_skeleton()
    names, W = weights_of(body)
    assert names == list(sk.joint_names)                   # one group per H-Anim joint
    assert len(body.data.vertices) > 5000
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-5)
    for joint in character.RIGID:
        j = names.index(joint)
        touched = W[:, j] > 0
        assert touched.sum() > 100, joint
        # Rigid polygon group: weight exactly 1 on that joint, nothing else.
        np.testing.assert_allclose(W[touched, j], 1.0, atol=1e-6, err_msg=joint)
        assert (np.count_nonzero(W[touched] > 0, axis=1) == 1).all(), joint
    # Limbs and torso blend: vertices around the knee, elbow and waist share two joints.
    for a, b in (("l_hip", "l_knee"), ("r_shoulder", "r_elbow"), ("sacroiliac", "vl5")):
        ia, ib = names.index(a), names.index(b)
        shared = (W[:, ia] > 0.05) & (W[:, ib] > 0.05)
        assert shared.sum() > 50, (a, b)
        mid = W[shared, ia]
        assert mid.min() < 0.3 and mid.max() > 0.7       # falling off smoothly, not one step
    assert all(p.use_smooth for p in body.data.polygons)
    mods = [m for m in body.modifiers if m.type == "ARMATURE"]
    assert len(mods) == 1 and mods[0].object == arm and body.parent == arm


def test_a_baked_pose_deforms_it(scene):
    from microcap import performance

    arm, body = character.build_character()
    sk = microcap.load_skeleton()
    motion = performance.performance_motion(rate_hz=30, duration_s=4.0)
    result = bake.bake_motion(arm, motion, "hanim", fps=30, frame_start=1)
    rest = np.array([list(v.co) for v in body.data.vertices])
    names, W = weights_of(body)
    hand = W[:, names.index("l_radiocarpal")] > 0
    bpy.context.scene.frame_set(1)                          # T-pose: arms out
    dg = bpy.context.evaluated_depsgraph_get()
    ev = body.evaluated_get(dg)
    posed = np.array([list(v.co) for v in ev.to_mesh().vertices])
    ev.to_mesh_clear()
    moved = np.linalg.norm(posed - rest, axis=1)
    assert moved[hand].min() > 0.3                          # the hand went from the thigh to out sideways
    # The hand moved rigidly with its bone: pose matrix times the inverse rest matrix.
    pb = arm.evaluated_get(dg).pose.bones["l_radiocarpal"]
    M = np.array(pb.matrix) @ np.linalg.inv(np.array(arm.data.bones["l_radiocarpal"].matrix_local))
    want = rest[hand] @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(posed[hand], want, atol=1e-4)
    # And it is out to the figure's left (+X in Blender) at shoulder height.
    assert posed[hand][:, 0].mean() > 0.6
    assert abs(posed[hand][:, 2].mean() - 1.44) < 0.1
    assert result.frame_count == 121


def test_a_bake_onto_an_armature_in_no_scene_refuses_with_the_reason(scene):
    from microcap import performance
    from microcap_blender.errors import NotInSceneError

    arm, body = character.build_character()
    for collection in list(arm.users_collection):
        collection.objects.unlink(arm)
    assert not arm.users_scene
    motion = performance.performance_motion(rate_hz=30, duration_s=1.0)
    with pytest.raises(NotInSceneError, match=f"armature '{arm.name}' is in no scene, so nothing would show"):
        bake.bake_motion(arm, motion, "hanim", fps=30, frame_start=1)
    assert arm.animation_data is None or not arm.animation_data.nla_tracks, "nothing baked"


def test_a_cache_written_by_a_newer_blender_is_not_fresh(tmp_path):
    """build/ is shared by the Blender versions the tests run; an older Blender must rebuild a
    character file a newer one wrote (it cannot read it), and keep one it or an older one wrote."""
    path = str(tmp_path / "character.blend")
    bpy.data.libraries.write(path, set(), compress=False)
    major, minor = bpy.app.version[:2]
    assert character.blend_file_version(path) == (major, minor)
    assert character.is_fresh(path)
    with open(path, "rb") as f:
        data = f.read()
    newer = b"BLENDER17-01v%02d%02d" % (major + 1, minor)  # Blender 5's header layout
    with open(path, "wb") as f:
        f.write(newer + data[17:])
    assert character.blend_file_version(path) == (major + 1, minor)
    assert not character.is_fresh(path)
    with open(path, "wb") as f:
        f.write(b"\x28\xb5\x2f\xfd" + data[4:])  # zstd-compressed: the version is unknown
    assert character.blend_file_version(path) is None and not character.is_fresh(path)
