# SPDX-License-Identifier: GPL-3.0-or-later
"""The Action API helper (legacy actions before 4.4, slotted ones from 4.4) and what the bake
writes with it: keys land, F-curves grouped per bone, the take in a named NLA strip, takes
stacking, keyframe reduction within its bound."""
import math

import bpy
import numpy as np
import pytest

import microcap
from microcap.motion import Motion

from microcap_blender import action_compat, armature, bake

from bake_support import SceneGuard


@pytest.fixture
def scene():
    guard = SceneGuard()
    yield guard
    guard.cleanup()


def wavy_motion(seconds=4.0, rate=100.0, seed=4):
    """Smooth, large joint motion (sums of sines) at `rate` Hz, with root travel."""
    sk = microcap.load_skeleton()
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    J = sk.joint_count
    amp = rng.uniform(0.2, 0.8, size=(J, 3))
    freq = rng.uniform(0.2, 1.5, size=(J, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(J, 3))
    v = amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase)  # (F, J, 3) rotation vectors
    ang = np.linalg.norm(v, axis=-1, keepdims=True)
    q = np.concatenate([np.sin(ang / 2) * v / np.maximum(ang, 1e-9), np.cos(ang / 2)], -1).astype(np.float32)
    root = np.stack([0.3 * t, 0.02 * np.sin(4 * t), 0.1 * np.sin(t)], -1).astype(np.float32)
    return Motion.from_local(sk, t, q, root)


def test_helper_writes_grouped_keys_and_a_named_strip(scene):
    obj = armature.create_hanim_armature()
    ch = action_compat.new_action("helper take", obj)
    assert ch.action.name == "helper take"
    if action_compat.LAYERED:
        assert ch.slot is not None and ch.channelbag is not None
    frames = np.arange(10, 20, dtype=float)
    for i in range(4):
        fc = ch.fcurve('pose.bones["l_knee"].rotation_quaternion', i, "l_knee")
        assert action_compat.write_keys(fc, frames, frames * (i + 1)) == 10
    fc = ch.fcurve('pose.bones["vl5"].location', 2, "vl5")
    action_compat.write_keys(fc, [10.0], [0.25])
    curves = action_compat.action_fcurves(ch.action)
    assert len(curves) == 5
    assert sorted(g.name for g in action_compat.action_groups(ch.action)) == ["l_knee", "vl5"]
    for fc in curves:
        assert fc.group is not None and fc.group.name in fc.data_path
    knee = [fc for fc in curves if "l_knee" in fc.data_path]
    assert [len(fc.keyframe_points) for fc in knee] == [10] * 4
    assert all(kp.interpolation == "LINEAR" for kp in knee[3].keyframe_points)
    assert knee[1].evaluate(12.5) == pytest.approx(25.0)  # linear between keys (2 * 12, 2 * 13)
    track, strip = action_compat.push_to_nla(obj, ch, "helper take", 10)
    assert track.name == "helper take" and strip.name == "helper take" and strip.action == ch.action
    assert strip.frame_start == pytest.approx(10) and strip.frame_end == pytest.approx(19)
    if action_compat.LAYERED:
        assert strip.action_slot == ch.slot
        # Another action active on obj, through its second slot: the take's F-curves are still
        # found for obj (through the strip's slot, not the active one of another action).
        other = bpy.data.actions.new("other action")
        other.slots.new(id_type="OBJECT", name="someone else")
        mine = other.slots.new(id_type="OBJECT", name=obj.name)
        obj.animation_data.action = other
        obj.animation_data.action_slot = mine
        assert len(action_compat.action_fcurves(ch.action, obj)) == 5
        obj.animation_data.action = None
        bpy.data.actions.remove(other)
    # The strip drives the bone.
    obj.pose.bones["l_knee"].rotation_mode = "QUATERNION"
    bpy.context.scene.frame_set(15)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    assert tuple(ev.pose.bones["l_knee"].rotation_quaternion) == pytest.approx((15, 30, 45, 60))
    action_compat.remove_action(ch.action)
    assert "helper take" not in bpy.data.actions


def test_bake_groups_per_bone_and_takes_stack(scene):
    obj = armature.create_hanim_armature()
    bpy.context.scene.render.fps = 25
    motion = wavy_motion(seconds=2.0)
    first = bake.bake_motion(obj, motion, "hanim", action_name="take 1")
    second = bake.bake_motion(obj, motion, "hanim", action_name="take 2", frame_start=100)
    assert [t.name for t in obj.animation_data.nla_tracks] == ["take 1", "take 2"]  # second on top
    assert [s.name for s in obj.animation_data.nla_tracks["take 2"].strips] == ["take 2"]
    assert second.strip.frame_start == pytest.approx(100)
    curves = action_compat.action_fcurves(first.action)
    groups = {}
    for fc in curves:
        groups.setdefault(fc.group.name, []).append((fc.data_path.split(".")[-1], fc.array_index))
    assert sorted(groups) == sorted(motion.joint_names)
    for bone, channels in groups.items():
        assert sorted(channels) == [("location", 0), ("location", 1), ("location", 2),
                                    ("rotation_quaternion", 0), ("rotation_quaternion", 1),
                                    ("rotation_quaternion", 2), ("rotation_quaternion", 3)], bone
        assert all(fc.data_path.startswith(f'pose.bones["{bone}"]') for fc in curves if fc.group.name == bone)
    K = first.frame_count
    assert K == 2 * 25 - 1 + 1 or K == int(math.floor((motion.times[-1] - motion.times[0]) * 25 + 1e-6)) + 1
    rot = [fc for fc in curves if fc.group.name == "l_elbow" and "rotation" in fc.data_path]
    assert all(len(fc.keyframe_points) == K for fc in rot)
    root_loc = [fc for fc in curves if fc.group.name == "humanoid_root" and "location" in fc.data_path]
    assert all(len(fc.keyframe_points) == K for fc in root_loc)
    other_loc = [fc for fc in curves if fc.group.name == "l_elbow" and "location" in fc.data_path]
    assert [len(fc.keyframe_points) for fc in other_loc] == [1, 1, 1]
    assert all(obj.pose.bones[n].rotation_mode == "QUATERNION" for n in motion.joint_names)
    # Root travel: 0.3 m/s along H-Anim X (the figure's left, Blender +X), scale 1.
    assert first.scale == pytest.approx(1.0, abs=1e-6)
    x_curve = next(fc for fc in root_loc if fc.array_index == 0)
    assert x_curve.evaluate(1 + 25) == pytest.approx(0.3, abs=1e-3)


def quaternion_track(action, bone, frames):
    curves = sorted((fc for fc in action_compat.action_fcurves(action)
                     if fc.data_path == f'pose.bones["{bone}"].rotation_quaternion'), key=lambda f: f.array_index)
    q = np.array([[fc.evaluate(float(f)) for fc in curves] for f in frames])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_keyframe_reduction_within_its_bound(scene):
    obj = armature.create_hanim_armature()
    bpy.context.scene.render.fps = 100
    motion = wavy_motion(seconds=6.0)
    full = bake.bake_motion(obj, motion, "hanim", action_name="full")
    bound = 0.5
    reduced = bake.bake_motion(obj, motion, "hanim", action_name="reduced", reduce_error_deg=bound)
    assert reduced.keys < full.keys / 3, (reduced.keys, full.keys)
    frames = full.frame_start + np.arange(full.frame_count)
    worst = 0.0
    for bone in motion.joint_names:
        a = quaternion_track(full.action, bone, frames)
        b = quaternion_track(reduced.action, bone, frames)
        err = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=1)), 0, 1)))
        worst = max(worst, err.max())
        assert reduced.keys_per_bone[bone] < full.keys_per_bone[bone]
    print(f"\nkeyframe reduction at {bound} deg: {reduced.keys} keys instead of {full.keys}, "
          f"worst local rotation error {worst:.3f} deg")
    assert worst <= bound + 1e-3
    assert worst > bound / 10, "the reduction should use the error it is allowed"


def keyed_knee(obj):
    """obj's l_knee keyed by keyframe_insert (as a user would: Blender makes the active action,
    on 4.4+ a slotted one with its slot assigned) at (1, .5, 0, 0) on frame 1 and (1, 0, .5, 0)
    on frame 10; the pose itself is then put back to identity, so only the animation moves it."""
    pb = obj.pose.bones["l_knee"]
    pb.rotation_mode = "QUATERNION"
    for frame, q in ((1, (1, 0.5, 0, 0)), (10, (1, 0, 0.5, 0))):
        pb.rotation_quaternion = q
        pb.keyframe_insert("rotation_quaternion", frame=frame)
    pb.rotation_quaternion = (1, 0, 0, 0)
    return obj.animation_data.action


def knee_at(obj, frame):
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return tuple(ev.pose.bones["l_knee"].rotation_quaternion)


def test_push_down_keeps_the_active_action_playing_and_undo_restores_it(scene):
    obj = armature.create_hanim_armature()
    action = keyed_knee(obj)
    anim = obj.animation_data
    slot = getattr(anim, "action_slot", None)
    if action_compat.LAYERED:
        assert slot is not None
    if bpy.app.version >= (5, 0, 0):
        assert not hasattr(action, "fcurves"), "the legacy Action.fcurves is gone in 5.0"
    assert len(action_compat.action_fcurves(action, obj)) == 4
    track = action_compat.push_down_active(obj)
    assert anim.action is None and [t.name for t in anim.nla_tracks] == [action.name]
    strip = track.strips[0]
    assert strip.action == action
    if action_compat.LAYERED:
        assert strip.action_slot == slot, "the pushed-down strip must play the action's slot"
    assert knee_at(obj, 1) == pytest.approx((1, 0.5, 0, 0))
    assert knee_at(obj, 10) == pytest.approx((1, 0, 0.5, 0))
    action_compat.undo_push_down(obj, track)
    assert anim.action == action and len(anim.nla_tracks) == 0
    if action_compat.LAYERED:
        assert anim.action_slot == slot
    assert knee_at(obj, 1) == pytest.approx((1, 0.5, 0, 0))
    assert knee_at(obj, 10) == pytest.approx((1, 0, 0.5, 0))


def test_bake_over_an_active_action_pushes_it_down_and_a_failure_gives_it_back(scene, monkeypatch):
    obj = armature.create_hanim_armature()
    action = keyed_knee(obj)
    slot = getattr(obj.animation_data, "action_slot", None)
    motion = wavy_motion(seconds=1.0)
    real_push = action_compat.push_to_nla

    def broken(*args, **kwargs):  # after push_down_active: the active action is in a track then
        raise RuntimeError("disk full")

    monkeypatch.setattr(action_compat, "push_to_nla", broken)
    with pytest.raises(bake.BakeError, match="disk full"):
        bake.bake_motion(obj, motion, "hanim", action_name="broken take", frame_start=100)
    anim = obj.animation_data
    assert anim.action == action and "broken take" not in bpy.data.actions
    if action_compat.LAYERED:
        assert anim.action_slot == slot
    assert knee_at(obj, 10) == pytest.approx((1, 0, 0.5, 0))
    monkeypatch.setattr(action_compat, "push_to_nla", real_push)
    result = bake.bake_motion(obj, motion, "hanim", action_name="good take", frame_start=100)
    assert anim.action is None
    assert [t.name for t in anim.nla_tracks] == [action.name, "good take"]
    if action_compat.LAYERED:
        assert anim.nla_tracks[0].strips[0].action_slot == slot
        assert result.strip.action_slot is not None and result.strip.action_slot != slot
