# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's bake, end to end: a take simulated from the CMU walk (131_01), solved by
microcap.convert's pipeline, baked onto (a) the H-Anim reference armature, (b) the armature
Blender's BVH importer builds from the same BVH, (c) a Rigify human metarig with A-pose arms and
rolled bones. Checked on every frame, per mapped bone's world direction (head -> tail):
  - solved without the dynamics model's restrictions (ConvertOptions.restrict=False: 3 DOF per
    joint), against the ground truth of the simulation (the BVH's own joint rotations and bone
    directions), within 2 degrees: this tests calibration, solve and retargeting together;
  - solved as by default (restricted: the dynamics model locks or limits wrists, ankles, knees,
    elbows, head), against the solver's own output (world rotation times the H-Anim segment's
    rest direction, in Blender's frame) within 2 degrees: this tests the retargeting of what
    the solver gives. (Against the truth, the restricted solve is off by more than 2 degrees
    where the walk moves a joint beyond the model: checked too, so the truth check can fail.)"""
import math

import addon_utils
import bpy
import numpy as np
import pytest
from mathutils import Matrix, Quaternion

import microcap
from microcap import quat

from microcap_blender import action_compat, armature, bake, mapping
from microcap_blender.blender_compat import import_bvh
from microcap_blender.errors import (BakeError, MissingBonesError, NotAnArmatureError,
                                     TakeNotFoundError)

from bake_support import (HANIM_TO_BLENDER, SceneGuard, angles_deg, evaluated_directions,
                          expected_directions, need_walk, simulate_walk_take, truth_directions)

TOLERANCE_DEG = 2.0
FPS = 30


@pytest.fixture(scope="module")
def walk_data(tmp_path_factory):
    need_walk()
    take, truth = simulate_walk_take(tmp_path_factory.mktemp("walk") / "walk.mctake", with_truth=True)
    return {"take": take, "truth": truth, "skeleton": microcap.load_skeleton(),
            "motion": bake.solve_take(take, "tpose").motion}


@pytest.fixture(scope="module")
def walk(walk_data):
    """(take path, solved Motion (the dynamics model's restrictions on), skeleton)."""
    return walk_data["take"], walk_data["motion"], walk_data["skeleton"]


@pytest.fixture(scope="module")
def walk_free(walk_data):
    """(take path, Motion solved unrestricted, the simulation's ground truth, skeleton)."""
    from microcap.convert import ConvertOptions
    motion = bake.solve_take(walk_data["take"], "tpose", ConvertOptions(restrict=False)).motion
    return walk_data["take"], motion, walk_data["truth"], walk_data["skeleton"]


@pytest.fixture
def scene():
    guard = SceneGuard()
    bpy.context.scene.render.fps = FPS
    bpy.context.scene.render.fps_base = 1.0
    yield guard
    guard.cleanup()


def frame_times(result, motion):
    frames = result.frame_start + np.arange(result.frame_count)
    times = motion.times[0] + np.arange(result.frame_count) / result.fps
    return frames, times


def check_directions(arm, result, motion, skeleton, label):
    bones = result.mapping.mapped
    frames, times = frame_times(result, motion)
    got = evaluated_directions(arm, list(bones.values()), frames)
    want = expected_directions(motion, skeleton, arm, bones, times)
    err = angles_deg(got, want)  # (K, N)
    worst = err.max(axis=0)
    report = ", ".join(f"{b} {w:.3f}" for b, w in zip(bones.values(), worst))
    print(f"\n{label}: worst direction error per bone over {len(frames)} frames (deg): {report}")
    assert err.max() < TOLERANCE_DEG, f"{label}: bones off the solved directions: {report}"
    return got, frames, times


def truth_errors(arm, result, motion, truth, skeleton):
    """(K, N) angles (deg) between the baked bones' evaluated world directions and the ground
    truth's, and the bone names."""
    bones = result.mapping.mapped
    frames, times = frame_times(result, motion)
    got = evaluated_directions(arm, list(bones.values()), frames)
    want = truth_directions(truth, skeleton, arm, bones, times)
    return angles_deg(got, want), list(bones.values())


def check_truth(arm, result, motion, truth, skeleton, label):
    err, names = truth_errors(arm, result, motion, truth, skeleton)
    worst = err.max(axis=0)
    report = ", ".join(f"{b} {w:.3f}" for b, w in zip(names, worst))
    print(f"\n{label}: worst direction error against the ground truth per bone over {len(err)} "
          f"frames (deg): {report}")
    assert len(err) > 200 and len(names) >= 16
    assert err.max() < TOLERANCE_DEG, f"{label}: bones off the ground truth: {report}"


def metarig_a_pose():
    """Rigify's human metarig with its arms lowered 40 degrees into an A-pose, the right arm's
    chain and other bones rolled, and the spine leaning: a rest pose unlike H-Anim's."""
    addon_utils.enable("rigify", default_set=True)
    before = set(bpy.data.objects)
    bpy.ops.object.armature_human_metarig_add()
    arm = next(o for o in bpy.data.objects if o not in before)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    eb = arm.data.edit_bones
    for side, sign in (("L", -1), ("R", 1)):
        pivot = eb[f"upper_arm.{side}"].head.copy()
        turn = Matrix.Rotation(math.radians(40) * sign, 3, "Y")  # about forward: arm down
        for name in (f"upper_arm.{side}", f"forearm.{side}", f"hand.{side}"):
            b = eb[name]
            roll = b.roll
            z = b.z_axis.copy()
            b.head = pivot + turn @ (b.head - pivot)
            b.tail = pivot + turn @ (b.tail - pivot)
            b.align_roll(turn @ z)
    for name, degrees in (("upper_arm.L", 70), ("forearm.R", -110), ("hand.L", 45), ("thigh.R", 35),
                          ("shin.L", -60), ("spine.001", 90), ("spine.004", -30), ("foot.R", 20)):
        eb[name].roll += math.radians(degrees)
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def test_reference_armature_bones(scene):
    """Bone heads at the joint centres, tails toward x_toward, bone Z along the joint frame's Z."""
    sk = microcap.load_skeleton()
    arm = armature.create_hanim_armature(sk)
    assert [b.name for b in arm.data.bones] == list(sk.joint_names)
    rest = np.asarray(sk.rest_positions)
    frames = np.asarray(sk.joint_frames, np.float32)
    for j, name in enumerate(sk.joint_names):
        bone = arm.data.bones[name]
        head_b = np.array(bone.head_local)
        np.testing.assert_allclose(head_b, [rest[j, 0], -rest[j, 2], rest[j, 1]], atol=1e-5, err_msg=name)
        if name in ("humanoid_root", "sacroiliac"):
            # Up (H-Anim +Y = Blender +Z), bone Z forward (Blender -Y), bone X the figure's left.
            np.testing.assert_allclose(np.array(bone.matrix_local.to_3x3()),
                                       [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-5, err_msg=name)
            continue
        m = np.array(bone.matrix_local.to_3x3())
        x = quat.rotate(frames[j], np.float32([1, 0, 0]))
        z = quat.rotate(frames[j], np.float32([0, 0, 1]))
        np.testing.assert_allclose(m[:, 1], [x[0], -x[2], x[1]], atol=1e-4, err_msg=name)
        np.testing.assert_allclose(m[:, 2], [z[0], -z[2], z[1]], atol=1e-4, err_msg=name)
    child = np.array(arm.data.bones["l_hip"].tail_local)
    np.testing.assert_allclose(child, np.array(arm.data.bones["l_knee"].head_local), atol=1e-5)


def test_bake_take_onto_the_hanim_armature(scene, walk):
    take, motion, sk = walk
    arm = armature.create_hanim_armature(sk)
    result = bake.bake_take(arm, take, "hanim", calibrate="tpose")
    assert result.unmapped_joints == []
    assert result.frame_count == int(math.floor((motion.times[-1] - motion.times[0]) * FPS + 1e-6)) + 1
    check_directions(arm, result, motion, sk, "H-Anim armature")
    # The reference armature turns exactly as the solved joints: full orientation and root place.
    frames, times = frame_times(result, motion)
    from bake_support import world_at
    world = world_at(motion, times)
    c = HANIM_TO_BLENDER
    worst = 0.0
    for k in range(0, len(frames), 7):
        bpy.context.scene.frame_set(int(frames[k]))
        ev = arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
        for j, name in enumerate(motion.joint_names):
            qb = quat.multiply(quat.multiply(c, world[k, j]), quat.conjugate(c))
            want = Quaternion((qb[3], qb[0], qb[1], qb[2])) @ arm.data.bones[name].matrix_local.to_quaternion()
            got = ev.pose.bones[name].matrix.to_quaternion()
            d = math.degrees(want.rotation_difference(got).angle)
            worst = max(worst, min(d, 360 - d))
    assert worst < 0.5, f"orientation off by {worst:.3f} deg"


def test_the_restricted_bake_is_off_the_truth_where_the_model_restricts(scene, walk_data):
    """The restricted solve (the default) departs from the ground truth by more than the
    tolerance at the joints the dynamics model restricts: the truth check below can fail."""
    motion, sk, truth = walk_data["motion"], walk_data["skeleton"], walk_data["truth"]
    arm = armature.create_hanim_armature(sk)
    result = bake.bake_motion(arm, motion, "hanim", action_name="walk restricted")
    err, names = truth_errors(arm, result, motion, truth, sk)
    worst = dict(zip(names, err.max(axis=0)))
    print("\nrestricted bake against the ground truth, worst per bone (deg): "
          + ", ".join(f"{b} {w:.1f}" for b, w in worst.items()))
    assert max(worst[b] for b in ("l_radiocarpal", "r_radiocarpal", "l_talocrural", "r_talocrural",
                                  "skullbase")) > TOLERANCE_DEG
    # Where the model gives 3 free DOF, the restricted solve is as true as the unrestricted.
    assert max(worst[b] for b in ("l_hip", "r_hip", "l_shoulder", "r_shoulder", "vl5")) < TOLERANCE_DEG


@pytest.mark.parametrize("rig", ["hanim", "bvh_importer", "a_pose_metarig"])
def test_unrestricted_bake_follows_the_ground_truth(scene, walk_free, rig):
    """(a), (b), (c) solved with 3 DOF per joint: every mapped bone within 2 degrees of the
    simulated performance's own bone direction on every frame."""
    take, motion, truth, sk = walk_free
    if rig == "hanim":
        from microcap.convert import ConvertOptions
        arm = armature.create_hanim_armature(sk)
        result = bake.bake_take(arm, take, "hanim", calibrate="tpose", options=ConvertOptions(restrict=False))
    elif rig == "bvh_importer":
        arm = import_bvh(need_walk())
        result = bake.bake_motion(arm, motion, "auto", action_name="walk on CMU, unrestricted")
        assert result.mapping.name == "CMU BVH"
    else:
        arm = metarig_a_pose()
        result = bake.bake_motion(arm, motion, "auto", action_name="walk on metarig, unrestricted")
        assert result.mapping.name != "CMU BVH" and "upper_arm.L" in result.mapping.mapped.values()
    check_truth(arm, result, motion, truth, sk, f"{rig}, unrestricted solve")


def test_bake_onto_the_bvh_importers_armature(scene, walk):
    take, motion, sk = walk
    arm = import_bvh(need_walk())
    bvh_action = arm.animation_data.action
    detected = mapping.auto_detect(arm)
    assert detected.preset == "cmu_bvh"
    bones = detected.mapping.mapped
    # The BVH's own animation, before the bake (BVH frame i is Blender frame 1 + i at 120 Hz).
    bvh_rate = 1.0 / 0.0083333
    prelude = 2.0
    result_probe_times = motion.times[0] + np.arange(int((motion.times[-1] - motion.times[0]) * FPS) + 1) / FPS
    in_bvh = result_probe_times >= prelude
    bvh_frames = 1 + np.round((result_probe_times[in_bvh] - prelude) * bvh_rate).astype(int)
    bvh_frames = np.minimum(bvh_frames, int(bvh_action.frame_range[1]))
    own = evaluated_directions(arm, list(bones.values()), bvh_frames)

    result = bake.bake_motion(arm, motion, "auto", action_name="walk on CMU")
    assert result.mapping.name == "CMU BVH"
    assert result.unmapped_joints == ["sacroiliac"]
    assert result.scale > 5, "the importer's armature is in CMU units: the root motion must be scaled up"
    # The importer's active action was pushed down under the take, not lost.
    tracks = list(arm.animation_data.nla_tracks)
    assert arm.animation_data.action is None
    assert [t.name for t in tracks] == [bvh_action.name, result.action.name]
    got, frames, times = check_directions(arm, result, motion, sk, "BVH importer armature")
    diff = angles_deg(got[in_bvh[:len(got)]], own[:int(in_bvh[:len(got)].sum())])
    print("BVH importer armature: bone directions against the BVH's own animation (deg), "
          "median / 95th percentile / max per bone: " + ", ".join(
              f"{b} {np.median(d):.1f}/{np.percentile(d, 95):.1f}/{d.max():.1f}"
              for b, d in zip(bones.values(), diff.T)))
    assert np.median(diff) < 15, "the solved walk should look like the BVH's own walk"


def test_bake_onto_an_a_pose_metarig(scene, walk):
    take, motion, sk = walk
    arm = metarig_a_pose()
    detected = mapping.auto_detect(arm)
    assert detected.preset == "blender_metarig"
    # The rest pose really differs from H-Anim's: a bake that ignored rest frames would be far off.
    frames = np.asarray(sk.joint_frames, np.float32)
    for joint, bone in (("l_shoulder", "upper_arm.L"), ("r_elbow", "forearm.R")):
        x = quat.rotate(frames[list(sk.joint_names).index(joint)], np.float32([1, 0, 0]))
        y = np.array(arm.data.bones[bone].matrix_local.col[1][:3])
        assert math.degrees(math.acos(np.clip(np.dot([x[0], -x[2], x[1]], y), -1, 1))) > 30, bone
    result = bake.bake_motion(arm, motion, detected.mapping, action_name="walk on metarig")
    check_directions(arm, result, motion, sk, "A-pose metarig")


def test_auto_detect_reports(scene):
    arm = armature.create_hanim_armature()
    d = mapping.auto_detect(arm)
    assert d.preset == "hanim" and d.unmapped == [] and len(d.matched) == 17
    arm2 = metarig_a_pose()
    d2 = mapping.auto_detect(arm2)
    assert d2.preset == "blender_metarig" and d2.unmapped == ["sacroiliac"]
    assert "not mapped: sacroiliac" in d2.report()
    # Remove a bone: the detection still picks the preset and names what it could not map.
    bpy.context.view_layer.objects.active = arm2
    bpy.ops.object.mode_set(mode="EDIT")
    arm2.data.edit_bones.remove(arm2.data.edit_bones["hand.R"])
    bpy.ops.object.mode_set(mode="OBJECT")
    d3 = mapping.auto_detect(arm2)
    assert d3.preset == "blender_metarig"
    assert d3.unmapped == ["sacroiliac", "r_radiocarpal"]
    assert d3.missing_bones == {"r_radiocarpal": "hand.R"}
    assert "r_radiocarpal (bone hand.R missing)" in d3.report()


# ----------------------------------------------------------------------------------------------
# Errors leave the scene as it was


def _state(obj=None):
    s = {"actions": sorted(a.name for a in bpy.data.actions),
         "objects": sorted(o.name for o in bpy.data.objects)}
    if obj is not None and obj.type == "ARMATURE":
        s["anim"] = None if obj.animation_data is None else (
            getattr(obj.animation_data.action, "name", None), [t.name for t in obj.animation_data.nla_tracks])
        s["modes"] = [pb.rotation_mode for pb in obj.pose.bones]
    return s


def small_motion(frames=12):
    sk = microcap.load_skeleton()
    rng = np.random.default_rng(2)
    q = np.zeros((frames, sk.joint_count, 4), np.float32)
    q[..., 3] = 1
    q[..., :3] = rng.normal(scale=0.1, size=(frames, sk.joint_count, 3))
    from microcap.motion import Motion
    return Motion.from_local(sk, np.arange(frames) / 30.0, q / np.linalg.norm(q, axis=-1, keepdims=True))


def test_missing_bones_raise_and_change_nothing(scene):
    arm = armature.create_hanim_armature()
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    arm.data.edit_bones["l_knee"].name = "knee_left"
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in arm.pose.bones:
        pb.rotation_mode = "XYZ"
    before = _state(arm)
    with pytest.raises(MissingBonesError, match=r"'l_knee' \(joint l_knee\)") as info:
        bake.bake_motion(arm, small_motion(), "hanim")
    assert isinstance(info.value, ValueError) and arm.name in str(info.value)
    assert info.value.missing == {"l_knee": "l_knee"}
    assert _state(arm) == before
    assert mapping.validate("hanim", arm) == [f"bone 'l_knee' (joint l_knee) is not in armature '{arm.name}'"]


def test_a_mesh_is_refused(scene):
    mesh = bpy.data.objects.new("NotARig", bpy.data.meshes.new("NotARig"))
    bpy.context.scene.collection.objects.link(mesh)
    before = _state()
    with pytest.raises(NotAnArmatureError, match="'NotARig' is a mesh"):
        bake.bake_motion(mesh, small_motion(), "hanim")
    with pytest.raises(NotAnArmatureError, match="'NotARig' is a mesh"):
        bake.bake_take(mesh, "/nonexistent.mctake", "hanim")
    assert mesh.animation_data is None and _state() == before


def test_a_missing_take_is_refused(scene, tmp_path):
    arm = armature.create_hanim_armature()
    before = _state(arm)
    missing = str(tmp_path / "no such take.mctake")
    with pytest.raises(TakeNotFoundError, match="no such take.mctake") as info:
        bake.bake_take(arm, missing, "hanim")
    assert isinstance(info.value, ValueError)
    assert _state(arm) == before


def test_a_failure_while_writing_leaves_nothing_behind(scene, monkeypatch):
    arm = armature.create_hanim_armature()
    for pb in arm.pose.bones:
        pb.rotation_mode = "ZXY"
    before = _state(arm)

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(action_compat, "push_to_nla", broken)
    with pytest.raises(BakeError, match="disk full"):
        bake.bake_motion(arm, small_motion(), "hanim", action_name="half made")
    assert "half made" not in bpy.data.actions
    assert _state(arm) == before


def test_a_take_without_a_shared_north_bakes_right_with_its_own_headings(scene, tmp_path):
    """A suit without a magnetometer (every sensor's world turned by its own angle in +-180,
    with accelerometers and gyros): bake_take(worlds="per-sensor") finds each sensor's heading
    and bakes the walk onto the truth; the same take baked as one world (worlds="shared") is far
    off it."""
    from microcap.convert import ConvertOptions
    from microcap.simulate import SimulationOptions, simulate_to_take
    take = str(tmp_path / "own.mctake")
    truth = simulate_to_take(need_walk(), SimulationOptions(
        rate_hz=100, prelude="tpose:2", prelude_rig="hanim/loa1", seed=7, loop=3, imu=True,
        heading_spread_deg=180, noise_deg=0.5), take)
    sk = microcap.load_skeleton()
    errors = {}
    for worlds in ("per-sensor", "shared"):
        arm = armature.create_hanim_armature(sk)
        options = ConvertOptions(restrict=False)
        result = bake.bake_take(arm, take, "hanim", calibrate="tpose", options=options, worlds=worlds,
                                action_name=f"own headings, {worlds}")
        motion = bake.solve_take(take, "tpose", options, worlds=worlds).motion
        if worlds == "per-sensor":
            check_directions(arm, result, motion, sk, "per-sensor worlds, against the solve")
            assert not any("worlds shared" in w for w in result.warnings), result.warnings
        else:
            assert any("worlds shared" in w for w in result.warnings), result.warnings
        errors[worlds], _ = truth_errors(arm, result, motion, truth, sk)
    own, shared = errors["per-sensor"], errors["shared"]
    print(f"\nown headings against the truth: per-sensor mean {own.mean():.2f} deg, 99th "
          f"percentile {np.percentile(own, 99):.1f}; shared mean {shared.mean():.2f} deg")
    assert own.mean() < 2.0 and np.percentile(own, 99) < 6.0
    assert shared.mean() > 5 * own.mean()

