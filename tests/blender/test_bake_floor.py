# SPDX-License-Identifier: GPL-3.0-or-later
"""The feet on the floor on every rig kind: the simulated CMU walk and the built-in performance
(its walk, squat and turn on the spot), each baked with mapping auto onto
the H-Anim armature, the armature Blender's BVH importer builds from the same walk (its hips
rest at the origin; its own action cleared), an A-pose metarig, Rigify deform bones and a
Mixamo-named rig, with and without foot-contact root motion. The floor is the armature's
z = 0 (retarget.py).

Planted, from the motion itself (not from the bake): a foot is planted while its ankle, in the
BVH's own animation (forward kinematics of the file, root translation included) or the
performance's own motion (ankle and toe tip), moves slower
than 0.1 m/s and the other foot's lowest point (ankle, toe, toe end) is at least 3 cm higher
than this one's (the other foot in the air: in a toe-off both touch the floor, and the CMU
file's floor height drifts, so heights are compared between the feet). Checked there: the
lowest point of the rig's foot (the foot bone's and its children's heads and tails, and its sole:
the point under the ankle on the rest floor, carried with the foot) in the performer's metres (rig
units over the bake's leg-length scale), within 2 cm of the floor."""
import math

import bpy
import numpy as np
import pytest
from mathutils import Vector

import microcap
from microcap import quat
from microcap.bvh import read_bvh
from microcap.convert import ConvertOptions

from microcap_blender import armature, bake, mapping
from microcap_blender.blender_compat import import_bvh

from bake_support import need_walk, simulate_walk_take
from test_bake import FPS, metarig_a_pose, scene  # noqa: F401 (scene: the fixture, 30 fps)

FLOOR_M = 0.02
PLANTED_M_PER_S = 0.1
OTHER_FOOT_ABOVE_M = 0.03
PRELUDE_S = 2.0            # simulate_walk_take's T-pose before the walk
CMU_UNIT_M = 0.056444      # the CMU BVH's length unit in metres
RIGS = ("hanim", "bvh_importer", "a_pose_metarig", "rigify_deform", "mixamo")


def _planted(times, ankles, lowest):
    """{side: (times, planted flags)}: the ankle slower than PLANTED_M_PER_S and the other foot's
    lowest point OTHER_FOOT_ABOVE_M higher or more (ankles (F, 3) and lowest (F,) per side, metres)."""
    dt = float(np.median(np.diff(times)))
    speed = {s: np.linalg.norm(np.gradient(ankles[s], dt, axis=0), axis=1) for s in "lr"}
    return {s: (times, (speed[s] < PLANTED_M_PER_S) & (lowest[o] > lowest[s] + OTHER_FOOT_ABOVE_M))
            for s, o in (("l", "r"), ("r", "l"))}


def cmu_truth():
    """The walk's feet from the BVH's own animation (forward kinematics, root translation included)."""
    bvh = read_bvh(need_walk())
    world = bvh.world_rotations()
    F = len(world)
    pos = np.zeros((F, len(bvh.joints), 3), np.float32)
    pos[:, 0] = bvh.motion[:, :3]  # the root's Xposition Yposition Zposition
    for j, p in enumerate(bvh.parents):
        if p >= 0:
            pos[:, j] = pos[:, p] + quat.rotate(world[:, p], np.broadcast_to(bvh.offsets[j], (F, 3)).astype(np.float32))
    ankles, lowest = {}, {}
    for side, ankle, toe in (("l", "LeftAnkle", "LeftToe"), ("r", "RightAnkle", "RightToe")):
        a, t = bvh.joints.index(ankle), bvh.joints.index(toe)
        end = pos[:, t] + quat.rotate(world[:, t], np.broadcast_to(bvh.end_sites[t], (F, 3)).astype(np.float32))
        lowest[side] = np.minimum(np.minimum(pos[:, a, 1], pos[:, t, 1]), end[:, 1]) * CMU_UNIT_M
        ankles[side] = pos[:, a] * CMU_UNIT_M
    return _planted(PRELUDE_S + np.arange(F) * bvh.frame_time, ankles, lowest)


def _performance_truth(sk):
    """The built-in performance's feet from its own motion (H-Anim, metres): ankle and toe tip."""
    from microcap.performance import performance_motion
    m = performance_motion()
    names, sites = list(m.joint_names), list(sk.site_names)
    ankles, lowest = {}, {}
    for side in "lr":
        j = names.index(f"{side}_talocrural")
        tip = sk.site_positions[sites.index(f"{side}_forefoot_tip")] - sk.rest_positions[j]
        toe = m.world_positions[:, j] + quat.rotate(m.world_rotations[:, j], np.broadcast_to(tip, (len(m.times), 3)).astype(np.float32))
        ankles[side] = np.asarray(m.world_positions[:, j], np.float64)
        lowest[side] = np.minimum(ankles[side][:, 1], toe[:, 1])
    return _planted(np.asarray(m.times, np.float64), ankles, lowest)


@pytest.fixture(scope="module", params=["cmu_walk", "performance"])
def take(request, tmp_path_factory):
    """(the take solved with and without foot contact, planted flags from its truth, first time checked)."""
    from microcap.simulate import SimulationOptions, simulate_to_take
    sk = microcap.load_skeleton()
    path = tmp_path_factory.mktemp("floor") / "take.mctake"
    if request.param == "cmu_walk":
        need_walk()
        simulate_walk_take(path, seed=21)
        planted, after = cmu_truth(), PRELUDE_S + 1.0  # the prelude and its blend into the walk
    else:
        simulate_to_take(None, SimulationOptions(rate_hz=100, seed=29), str(path))
        planted, after = _performance_truth(sk), 3.0  # after its T-pose and arms coming down
    motions = {kind: bake.solve_take(str(path), "tpose", ConvertOptions(root_motion=kind)).motion
               for kind in ("none", "foot-contact")}
    return request.param, motions, planted, after


def _renamed(arm, source_preset, target_preset):
    """The armature with the bones `source_preset` maps renamed to `target_preset`'s names."""
    source, target = mapping.load_preset(source_preset).mapped, mapping.load_preset(target_preset).mapped
    for joint, bone in source.items():
        if joint in target and bone in arm.data.bones:
            arm.data.bones[bone].name = target[joint]
    return arm


def make_rig(kind, skeleton):
    if kind == "hanim":
        return armature.create_hanim_armature(skeleton)
    if kind == "bvh_importer":
        arm = import_bvh(need_walk())
        arm.animation_data.action = None  # as a user would: the rig without its own walk,
        for pb in arm.pose.bones:          # and its pose cleared (the toes keep the walk's last
            pb.rotation_mode = "QUATERNION"  # pose otherwise, and the bake keys no toes)
            pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pb.location = (0.0, 0.0, 0.0)
        return arm
    if kind == "a_pose_metarig":
        return metarig_a_pose()
    before = set(bpy.data.objects)
    bpy.ops.object.armature_human_metarig_add()
    arm = next(o for o in bpy.data.objects if o not in before)
    return _renamed(arm, "blender_metarig", "rigify_deform" if kind == "rigify_deform" else "mixamo")


def foot_contact_points(arm, foot_bones):
    """{side: (bone names, the sole under the ankle in the foot bone's own frame)} for the foot
    bones {side: name}: the foot bone and its children, and the point straight below its head on
    the rest floor (the feet's lowest rest point)."""
    feet = {s: arm.data.bones[b] for s, b in foot_bones.items()}
    names = {s: [b.name for b in [foot] + list(foot.children_recursive)] for s, foot in feet.items()}
    floor = min(min(b.head_local[2], b.tail_local[2]) for s in names for n in names[s]
                for b in [arm.data.bones[n]])
    return {s: (names[s], feet[s].matrix_local.inverted() @ Vector((feet[s].head_local[0], feet[s].head_local[1], floor, 1.0)))
            for s in feet}


def lowest_now(arm, contact, foot_bones):
    """{side: the lowest point of the evaluated foot now} (world z, rig units)."""
    ev = arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
    m = ev.matrix_world
    out = {}
    for s, (names, sole) in contact.items():
        z = [(m @ getattr(ev.pose.bones[n], end)).z for n in names for end in ("head", "tail")]
        z.append((m @ (ev.pose.bones[foot_bones[s]].matrix @ sole)).z)
        out[s] = min(z)
    return out


def _foot_heights(arm, result, frames):
    """{side: (K,) lowest point of the baked foot per frame, in the performer's metres}."""
    foot_bones = {s: result.mapping.bones[f"{s}_talocrural"] for s in "lr"}
    contact = foot_contact_points(arm, foot_bones)
    out = {s: np.empty(len(frames)) for s in "lr"}
    for k, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        for s, z in lowest_now(arm, contact, foot_bones).items():
            out[s][k] = z / result.scale
    return out


def planted_heights(heights, times, planted, rig, per_foot=10, total=10):
    """The lowest points of the planted feet: heights {side: (K,)} at `times`, planted as
    cmu_truth or _performance_truth give it (at least `per_foot` frames of each foot, `total` in all)."""
    errors = []
    for s in "lr":
        t, still = planted[s]
        on = np.interp(times, t, still.astype(float)) > 0.99
        assert on.sum() >= per_foot, f"{rig}: too few planted frames of the {s} foot to check"
        errors.append(np.abs(heights[s][on]))
    assert sum(len(e) for e in errors) >= total, f"{rig}: too few planted frames to check"
    return np.concatenate(errors)


@pytest.mark.parametrize("root_motion", ["none", "foot-contact"])
@pytest.mark.parametrize("rig", RIGS)
def test_the_feet_stand_on_the_floor_while_planted(scene, take, rig, root_motion):
    import addon_utils
    addon_utils.enable("rigify", default_set=True)
    kind, motions, planted, after = take
    motion = motions[root_motion]
    arm = make_rig(rig, microcap.load_skeleton())
    result = bake.bake_motion(arm, motion, "auto", action_name=f"{kind}, {root_motion}")
    times = np.arange(motion.times[0], motion.times[-1], 1.0 / FPS)
    pick = np.flatnonzero(times > after)  # every scene frame from there on
    heights = _foot_heights(arm, result, result.frame_start + pick)
    err = planted_heights(heights, times[pick], planted, rig)
    print(f"\n{kind} on {rig}, root motion {root_motion}: planted foot's lowest point above the floor "
          f"over {len(err)} frames: median {np.median(err) * 100:.1f} cm, worst {err.max() * 100:.1f} cm "
          f"(scale {result.scale:.3f}, {result.scale_from})")
    assert err.max() < FLOOR_M, f"{kind} on {rig}: a planted foot is {err.max() * 100:.1f} cm off the floor"


@pytest.mark.parametrize("rig", ("a_pose_metarig", "bvh_importer"))
def test_a_foot_stands_flat_where_the_performer_stands_flat(scene, rig):
    """At H-Anim's rest pose (every world rotation the identity: the performer's feet flat) the
    baked foot keeps its own rest pitch: its bone's drop from head to tail is its rest drop (the
    rigs slope their foot bone unlike LOA-1's ankle -> toe tip, 16 deg down), turned only about
    the vertical."""
    from microcap_blender import retarget
    sk = microcap.load_skeleton()
    arm = make_rig(rig, sk)
    resolved = mapping.auto_detect(arm).mapping
    plan = retarget.plan(arm, resolved, sk, sk.joint_names, sk.rest_positions)
    pose = retarget.bone_world(retarget.frame_plan(plan), np.tile([0.0, 0.0, 0.0, 1.0], (1, len(sk.joint_names), 1)))
    for side in "lr":
        bone = arm.data.bones[resolved.mapped[f"{side}_talocrural"]]
        i = plan.index(bone.name)
        rest = np.array(bone.tail_local - bone.head_local)
        posed = quat.rotate(quat.multiply(pose[0, i].astype(np.float32), quat.conjugate(plan.bones[i].rest.astype(np.float32))),
                            rest.astype(np.float32))
        pitch = [math.degrees(math.atan2(v[2], math.hypot(v[0], v[1]))) for v in (rest, posed)]
        print(f"\n{rig} {bone.name}: rest pitch {pitch[0]:.1f} deg, at the performer's rest {pitch[1]:.1f} deg")
        assert abs(pitch[1] - pitch[0]) < 0.1, f"{rig}: {bone.name} tilted {pitch[1] - pitch[0]:.1f} deg"
