# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch conversion (scripts/batch_convert.py, microcap_blender.batch): three inputs, one of
them corrupt, run through `blender -b` as a user would: two outputs, one clear error, a
non-zero exit code; the .blend files open and hold an Action whose bone directions match the
solver's output within 1 degree."""
import os
import subprocess

import bpy
import numpy as np
import pytest

import microcap
from bake_support import SceneGuard, angles_deg, evaluated_directions, expected_directions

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


def run_batch(args, timeout=900):
    cmd = [bpy.app.binary_path, "-b", "--factory-startup", "--python",
           os.path.join(ROOT, "scripts", "batch_convert.py"), "--", *args, "--build", BUILD]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def converted(inputs):
    d, takes, bad = inputs
    out = d / "out"
    run = run_batch([takes[0], bad, takes[1], "--out", str(out), "--formats", "blend,bvh,mdd", "--jobs", "2"])
    return run, out


def test_two_outputs_one_clear_error_and_a_failing_exit_code(converted, inputs):
    run, out = converted
    d, takes, bad = inputs
    assert run.returncode == 1, run.stdout[-3000:] + run.stderr[-2000:]
    text = run.stdout
    assert sorted(os.listdir(out)) == ["walk1.blend", "walk1.bvh", "walk2.blend", "walk2.bvh"]
    assert "batch_convert summary: 2 converted, 0 up to date, 1 failed (3 inputs" in text
    failed = [line for line in text.splitlines() if line.strip().startswith("FAILED")]
    assert len(failed) == 1 and "broken.mctake" in failed[0] and "not a readable take" in failed[0]
    assert "mdd: not yet" in text                          # the native mesh cache is not built yet
    assert "[job 1/2]" in text and "[job 2/2]" in text     # two Blender processes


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
    from microcap.simulate import read_bvh
    bvh = read_bvh(str(out / f"{stem}.bvh"))
    assert bvh.motion.shape[0] == motion.frame_count
