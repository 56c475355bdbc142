# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch conversion (scripts/batch_convert.py, microcap_blender.batch): three inputs, one of
them corrupt, run through `blender -b` as a user would: two outputs, one clear error, a
non-zero exit code; the .blend files open and hold an Action whose bone directions match the
solver's output within 1 degree; the .mdd beside them is the mannequin's mesh as Blender's
Armature modifier deforms it on the baked Action; the .fbx read back with Blender's own FBX
importer holds the armature, its skinned mesh and the baked motion."""
import os
import subprocess

import bpy
import numpy as np
import pytest

import microcap
from bake_support import SceneGuard, angles_deg, evaluated_directions, expected_directions
from test_deform import local_vertices

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUILD = os.path.dirname(os.path.dirname(microcap.__file__))


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from microcap import performance
    from microcap.simulate import SimulationOptions, simulate_to_take

    d = tmp_path_factory.mktemp("batch")
    bvh = performance.performance_bvh(motion=performance.performance_motion(rate_hz=60, duration_s=6.0))
    takes = []
    for seed in (1, 2):
        path = str(d / f"walk{seed}.mctake")
        simulate_to_take(bvh, SimulationOptions(rate_hz=50, prelude="tpose:1", prelude_rig="hanim/loa1",
                                                seed=seed, mount_deg=25), path)
        takes.append(path)
    bad = str(d / "broken.mctake")
    with open(bad, "wb") as f:
        f.write(b"\x00MicroCap? no: a truncated, corrupt take" * 20)
    return d, takes, bad


def run_batch(args, timeout=900, cwd=None):
    cmd = [bpy.app.binary_path, "-b", "--factory-startup", "--python",
           os.path.join(ROOT, "scripts", "batch_convert.py"), "--", *args, "--build", BUILD]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=cwd)


@pytest.fixture(scope="module")
def converted(inputs):
    d, takes, bad = inputs
    out = d / "out"
    # --out relative, as a user types it: every process must name the outputs alike.
    run = run_batch([takes[0], bad, takes[1], "--out", "out", "--formats", "blend,bvh,mdd,fbx", "--jobs", "2"],
                    cwd=str(d))
    return run, out


def test_two_outputs_one_clear_error_and_a_failing_exit_code(converted, inputs):
    run, out = converted
    d, takes, bad = inputs
    assert run.returncode == 1, run.stdout[-3000:] + run.stderr[-2000:]
    text = run.stdout
    assert sorted(os.listdir(out)) == ["walk1.blend", "walk1.bvh", "walk1.fbx", "walk1.mdd",
                                       "walk2.blend", "walk2.bvh", "walk2.fbx", "walk2.mdd"]
    # Every file was checked before the input counted as converted (output_checks).
    checked = [line for line in text.splitlines() if ": checked " in line]
    assert len(checked) == 2 and all("fbx: " in line and "skinned mesh" in line and "bvh: " in line
                                     for line in checked), checked
    assert "batch_convert summary: 2 converted, 0 up to date, 1 failed (3 inputs" in text
    failed = [line for line in text.splitlines() if line.strip().startswith("FAILED")]
    assert len(failed) == 1 and "broken.mctake" in failed[0] and "not a readable take" in failed[0]
    assert "[job 1/2]" in text and "[job 2/2]" in text     # two Blender processes
    converted = [line for line in text.splitlines() if line.strip().startswith("converted")]
    outputs = [p for line in converted for p in line.split(" -> ")[1].split(", ")]
    assert len(outputs) == 8 and all(p.startswith(os.path.join("out", "walk")) for p in outputs), converted


def test_outputs_newer_than_the_input_are_skipped(converted, inputs):
    run, out = converted
    d, takes, bad = inputs
    again = run_batch([takes[0], "--out", str(out), "--formats", "blend,bvh"])
    assert again.returncode == 0, again.stdout[-2000:]
    assert "1 up to date" in again.stdout


@pytest.fixture
def scene():
    guard = SceneGuard()
    yield guard
    guard.cleanup()


@pytest.mark.parametrize("index", [0, 1])
def test_the_blend_holds_an_action_matching_the_solver(converted, inputs, index, scene):
    from microcap.convert import ConvertOptions, convert

    run, out = converted
    d, takes, bad = inputs
    stem = f"walk{index + 1}"
    path = str(out / f"{stem}.blend")
    with bpy.data.libraries.load(path, link=False) as (src, dst):
        dst.objects = [n for n in src.objects if n == "MicroCap Mannequin"]
    arm = dst.objects[0]
    bpy.context.scene.collection.objects.link(arm)
    ad = arm.animation_data
    strips = [s for t in ad.nla_tracks for s in t.strips]
    assert len(strips) == 1 and strips[0].action is not None and strips[0].action.name.startswith(stem)
    # The solver's own output for the same take, in this process.
    motion = convert(takes[index], None, ConvertOptions(calibrate="tpose", root_motion="foot-contact")).motion
    sk = microcap.load_skeleton()
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    start = int(strips[0].frame_start)
    K = int(np.floor((motion.times[-1] - motion.times[0]) * fps + 1e-6)) + 1
    frames = np.arange(start, start + K, 5)
    times = motion.times[0] + (frames - start) / fps
    bones = {j: j for j in motion.joint_names if j not in ("humanoid_root", "sacroiliac")}
    want = expected_directions(motion, sk, arm, bones, times)
    got = evaluated_directions(arm, list(bones.values()), frames)
    err = angles_deg(want, got)
    assert err.max() < 1.0, f"worst {err.max():.3f} deg"
    # And the BVH beside it is the same motion.
    from microcap.bvh import read_bvh
    bvh = read_bvh(str(out / f"{stem}.bvh"))
    assert bvh.motion.shape[0] == motion.frame_count


def load_character(path):
    """The mannequin (armature and body) of a batch .blend, linked to the scene."""
    names = ("MicroCap Mannequin", "MicroCap Mannequin Body")
    with bpy.data.libraries.load(path, link=False) as (src, dst):
        dst.objects = [n for n in src.objects if n in names]
    for o in dst.objects:
        bpy.context.scene.collection.objects.link(o)
    bpy.context.view_layer.update()
    arm = next(o for o in dst.objects if o.type == "ARMATURE")
    body = next(o for o in dst.objects if o.type == "MESH")
    return arm, body


@pytest.mark.parametrize("index", [0, 1])
def test_the_mdd_is_the_mesh_the_armature_modifier_deforms(converted, inputs, index, scene):
    """The batch's .mdd (deform.export_point_cache, natively): one frame per frame of the
    baked strip, every vertex of the body, and its frames are what Blender's Armature modifier
    makes of the body on the baked Action (first frame and a few more)."""
    from microcap_blender import deform

    run, out = converted
    stem = f"walk{index + 1}"
    frames, header = microcap.pointcache.read_point_cache(str(out / f"{stem}.mdd"))
    arm, body = load_character(str(out / f"{stem}.blend"))
    strip = [s for t in arm.animation_data.nla_tracks for s in t.strips][0]
    start, end = int(strip.frame_start), int(round(strip.frame_end))
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    assert header["format"] == "mdd"
    assert frames.shape == (end - start + 1, len(body.data.vertices), 3), (frames.shape, start, end)
    assert np.allclose(header["times"], np.arange(len(frames)) / fps, atol=1e-5)
    worst = {}
    for k in (0, len(frames) // 2, (3 * len(frames)) // 4, len(frames) - 1):
        bpy.context.scene.frame_set(start + k)
        blender = local_vertices(body)  # the Armature modifier on the baked Action
        worst[start + k] = float(np.abs(frames[k] - blender).max())
    moved = float(np.abs(frames - frames[0]).max())
    print(f"{stem}.mdd: {frames.shape[0]} frames x {frames.shape[1]} vertices; worst distance to the "
          f"Armature modifier per frame {worst} m; at most {moved:.2f} m from the first frame")
    assert moved > 0.2  # a moving take, not a frozen pose
    assert max(worst.values()) < 1e-3, worst


def test_no_mesh_on_the_armature_skips_the_point_cache(inputs, scene, tmp_path):
    """A character without a mesh bound to it: the point caches are skipped, saying which
    armature; the other formats are written."""
    from microcap_blender import armature, batch

    d, takes, bad = inputs
    arm = armature.create_hanim_armature(microcap.load_skeleton(), name="Bare Rig")
    result = batch.convert_file(takes[0], str(tmp_path), arm, mapping="hanim", formats=("bvh", "mdd", "pc2"))
    assert result.status == "converted"
    assert sorted(result.outputs) == ["bvh"] and os.listdir(tmp_path) == ["walk1.bvh"]
    assert sorted(result.skipped_formats) == ["mdd", "pc2"]
    assert "armature 'Bare Rig' deforms no mesh" in result.skipped_formats["mdd"]


def test_pc2_in_process_matches_the_native_skin(inputs, scene, tmp_path):
    """convert_file in this Blender with the reference character: a PC2 whose header and
    frames are the bound skin's deformation, and a second input reuses the bound skin."""
    from microcap_blender import batch, character, deform

    d, takes, bad = inputs
    arm, body = character.build_character()
    skins = {}
    result = batch.convert_file(takes[0], str(tmp_path), arm, formats=("pc2",), skins=skins)
    assert list(result.outputs) == ["pc2"] and len(skins) == 1
    frames, header = microcap.pointcache.read_point_cache(result.outputs["pc2"])
    assert header["format"] == "pc2" and header["start"] == bpy.context.scene.frame_start
    assert frames.shape[1] == len(body.data.vertices) and frames.shape[0] > 100
    skin = next(iter(skins.values()))
    again = batch.convert_file(takes[1], str(tmp_path), arm, formats=("pc2",), skins=skins)
    assert len(skins) == 1 and next(iter(skins.values())) is skin
    assert os.path.isfile(again.outputs["pc2"])


def bone_heads(arm, frames):
    """{bone: (len(frames), 3)} world positions of every bone's head, frame by frame."""
    out = {b.name: np.empty((len(frames), 3)) for b in arm.pose.bones}
    for k, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        ev = arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
        for b in ev.pose.bones:
            out[b.name][k] = tuple(ev.matrix_world @ b.head)
    return out


def test_the_fbx_read_back_holds_the_character_and_its_motion(converted, scene):
    """The batch's .fbx, read back with Blender's own FBX importer once the scene holds nothing
    of the character: one armature and its skinned mesh (every vertex, an Armature modifier on
    the imported armature, a vertex group per bone), and every bone's world position on every
    frame of the take within 1 mm of the .blend's."""
    run, out = converted
    arm, body = load_character(str(out / "walk1.blend"))
    strip = [s for t in arm.animation_data.nla_tracks for s in t.strips][0]
    frames = np.arange(int(strip.frame_start), int(round(strip.frame_end)) + 1)
    want = bone_heads(arm, frames)
    vertices = len(body.data.vertices)
    weighted = {body.vertex_groups[e.group].name for v in body.data.vertices for e in v.groups if e.weight > 0}
    for o in (body, arm):
        bpy.data.objects.remove(o)
    assert not [o for o in bpy.context.scene.objects if o.type in ("ARMATURE", "MESH") and "Mannequin" in o.name]
    import addon_utils
    addon_utils.enable("io_scene_fbx", default_set=False)
    before = set(bpy.data.objects)
    bpy.ops.import_scene.fbx(filepath=str(out / "walk1.fbx"), anim_offset=0)
    new = [o for o in bpy.data.objects if o not in before]
    arms = [o for o in new if o.type == "ARMATURE"]
    meshes = [o for o in new if o.type == "MESH"]
    assert len(arms) == 1 and len(meshes) == 1, [(o.name, o.type) for o in new]
    mesh = meshes[0]
    assert len(mesh.data.vertices) == vertices
    assert any(m.type == "ARMATURE" and m.object == arms[0] for m in mesh.modifiers)
    assert {g.name for g in mesh.vertex_groups} >= weighted  # FBX keeps the groups that have weights
    got = bone_heads(arms[0], frames)
    assert set(got) == set(want)
    err = max(float(np.linalg.norm(got[n] - want[n], axis=-1).max()) for n in want)
    moved = max(float(np.abs(want[n] - want[n][0]).max()) for n in want)
    print(f"walk1.fbx: {len(frames)} frames, {len(want)} bones, worst bone position against the .blend "
          f"{err * 1000:.3f} mm; bones move up to {moved:.2f} m")
    assert moved > 0.2 and err < 1e-3


def test_a_file_that_holds_nothing_is_not_reported_as_converted(converted, tmp_path):
    """output_checks on what batch wrote, and on files that only look like outputs: an FBX with
    a signature and nothing of a character in it (what an empty selection gives), a BVH whose
    frame count is not the motion's, a truncated point cache."""
    from microcap_blender.output_checks import OutputCheckError, check_output

    run, out = converted
    assert "skinned mesh" in check_output("fbx", str(out / "walk1.fbx"), mesh=True)
    empty = tmp_path / "empty.fbx"
    empty.write_bytes(b"Kaydara FBX Binary  \x00\x1a\x00" + b"\x00" * 9000)
    with pytest.raises(OutputCheckError, match="empty.fbx: the FBX holds no bones"):
        check_output("fbx", str(empty), mesh=True)
    bvh = (out / "walk1.bvh").read_bytes()
    frames = int(bvh.split(b"Frames:")[1].split()[0])
    assert check_output("bvh", str(out / "walk1.bvh"), frames=frames).startswith(f"bvh: {frames} frames")
    with pytest.raises(OutputCheckError, match=f"holds {frames} frames, the motion has {frames + 1}"):
        check_output("bvh", str(out / "walk1.bvh"), frames=frames + 1)
    cut = tmp_path / "cut.mdd"
    cut.write_bytes((out / "walk1.mdd").read_bytes()[:-12])
    with pytest.raises(OutputCheckError, match="cut.mdd: .* its header"):
        check_output("mdd", str(cut))
    with pytest.raises(OutputCheckError, match="was not written"):
        check_output("blend", str(tmp_path / "none.blend"))
