# SPDX-License-Identifier: GPL-3.0-or-later
"""The built-in performance: a procedural motion on the H-Anim LOA-1 skeleton, made by code, that
`microcap simulate` plays when it is given no --motion.

    motion = performance_motion()          # a microcap.motion.Motion on LOA-1 (21 s at 60 Hz)
    bvh = performance_bvh()                # the same as a bvh.Bvh, for simulate()/run()
    write_performance_bvh("build/performance.bvh")

Timeline (seconds; every change is eased with a quintic smoothstep, so joint angles have
continuous velocity and acceleration):

    0.0 - 2.0    T-pose hold: exactly the rig's own `tpose` (rigs/hanim/loa1.json "poses"), the
                 calibration pose `microcap convert --calibrate tpose` expects
    2.0 - 3.0    the arms come down to a relaxed stand (arms hanging, elbows slightly bent)
    3.0 - 11.0   walking forward (+Z), 0.9 strides per second, starting and stopping smoothly:
                 hip, knee and ankle curves of a normal gait, pelvis turn, trunk counter-twist
                 and arm swing opposite to the legs
    11.0 - 13.6  both arms raised forward over the head and lowered again, looking up
    13.8 - 16.8  a squat (thighs about 70 degrees forward, heels down, arms held forward)
    17.0 - 20.0  a half turn on the spot (the root turns 180 degrees about the vertical) with
                 small steps in place
    20.0 - 21.0  standing relaxed

Joint rotations are written in each joint's frame (docs/dynamics.md: X along the segment, Z the
main flexion axis) as swing-twist parameters (twist about X, swing rotation vector (0, y, z)),
which is exactly what microcap.restrict_rotations clamps; every parameter stays inside the
rig's limits (with a margin), so restricting the performance removes nothing. The root path
(where the performer is) comes from microcap.root_motion.foot_contact_root_motion: the planted foot
stays put and the lower foot touches the floor.

As a BVH (performance_bvh), the joints carry CMU-style names so that the simulator's default
sensors (simulate.DEFAULT_SENSORS: Hips, Chest, lowerneck, Head, LeftShoulder, ...) sit on the
H-Anim segments they name: BVH_NAMES below. The BVH's rest pose is LOA-1's rest pose (every
world rotation the identity), its OFFSETs LOA-1's joint centres, in metres.
"""
from __future__ import annotations

import math
import os
from typing import Dict, Optional

import numpy as np

from . import qmath

DURATION_S = 21.0
DEFAULT_RATE_HZ = 60.0

# H-Anim LOA-1 joint -> the BVH joint name used for it (CMU naming where CMU has the joint, so
# simulate.DEFAULT_SENSORS apply unchanged).
BVH_NAMES: Dict[str, str] = {
    "humanoid_root": "HumanoidRoot", "sacroiliac": "Hips",
    "l_hip": "LeftHip", "l_knee": "LeftKnee", "l_talocrural": "LeftAnkle",
    "r_hip": "RightHip", "r_knee": "RightKnee", "r_talocrural": "RightAnkle",
    "vl5": "Chest", "vc4": "lowerneck", "skullbase": "Head",
    "l_shoulder": "LeftShoulder", "l_elbow": "LeftElbow", "l_radiocarpal": "LeftWrist",
    "r_shoulder": "RightShoulder", "r_elbow": "RightElbow", "r_radiocarpal": "RightWrist",
}

PHASES = (
    ("tpose", 0.0, 2.0), ("arms down", 2.0, 3.0), ("walk", 3.0, 11.0), ("arm raise", 11.0, 13.6),
    ("squat", 13.8, 16.8), ("turn", 17.0, 20.0), ("stand", 20.0, DURATION_S),
)


# ----------------------------------------------------------------------------------------------
# joint-frame swing-twist parameters (float64 quaternions, qmath)

def _swing_twist_params(q):
    """(x twist, y, z) radians of a joint-frame rotation q = swing(0, y, z) * twist(x)."""
    q = np.asarray(q, np.float64)
    q = np.where(q[..., 3:4] < 0, -q, q)
    twist = 2.0 * np.arctan2(q[..., 0], q[..., 3])
    t = qmath.from_rotvec(np.stack([twist, np.zeros_like(twist), np.zeros_like(twist)], -1))
    s = qmath.mul(q, qmath.conj(t))
    s = np.where(s[..., 3:4] < 0, -s, s)
    vn = np.linalg.norm(s[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(vn, s[..., 3])
    scale = np.where(vn > 1e-12, angle / np.where(vn > 1e-12, vn, 1.0), 2.0)
    return np.stack([twist, s[..., 1] * scale, s[..., 2] * scale], -1)


def _compose(params_rad, joint_frames):
    """Local rotations (F, J, 4) in the H-Anim frame from joint-frame swing-twist parameters."""
    x, y, z = np.moveaxis(params_rad, -1, 0)
    zero = np.zeros_like(x)
    twist = qmath.from_rotvec(np.stack([x, zero, zero], -1))
    swing = qmath.from_rotvec(np.stack([zero, y, z], -1))
    q_joint = qmath.mul(swing, twist)
    J = np.broadcast_to(joint_frames, q_joint.shape)
    return qmath.mul(qmath.mul(J, q_joint), qmath.conj(J))


# ----------------------------------------------------------------------------------------------
# easing

def _ramp(t, t0, t1):
    """0 before t0, 1 after t1, quintic smoothstep between (C2 continuous)."""
    u = np.clip((np.asarray(t, np.float64) - t0) / (t1 - t0), 0.0, 1.0)
    return u * u * u * (u * (6 * u - 15) + 10)


def _window(t, a, b, c, d):
    """Rises over [a, b], holds, falls over [c, d]."""
    return _ramp(t, a, b) * (1.0 - _ramp(t, c, d))


def _bump(phase, centre, k):
    """A smooth periodic bump (von Mises): 1 at `centre`, falling off with concentration k."""
    return np.exp(k * (np.cos(phase - centre) - 1.0))


# ----------------------------------------------------------------------------------------------

def _pose_locals(skeleton, kind: str) -> np.ndarray:
    world = np.asarray(skeleton.pose_world_rotations(kind), np.float64)
    parents = list(skeleton.parents)
    out = np.empty_like(world)
    for j, p in enumerate(parents):
        out[j] = world[j] if p < 0 else qmath.mul(qmath.conj(world[p]), world[j])
    return out


def pose_parameters(skeleton, kind: str) -> np.ndarray:
    """(J, 3) joint-frame swing-twist parameters (degrees) of one of the rig's poses."""
    frames = np.asarray(skeleton.joint_frames, np.float64)
    local = _pose_locals(skeleton, kind)
    q_joint = qmath.mul(qmath.mul(qmath.conj(frames), local), frames)
    return np.degrees(_swing_twist_params(q_joint))


def held_then_relaxed(t, skeleton):
    """The opening every procedural motion shares: the T-pose held to 2 s, then by 3 s a relaxed
    stand. Returns the (F, J, 3) parameters (degrees), add(joint, axis, value) adding to them, and
    the knee's rest bend (degrees) the poses straighten."""
    names = list(skeleton.joint_names)
    ix = {n: i for i, n in enumerate(names)}
    n_pose, t_pose = pose_parameters(skeleton, "npose"), pose_parameters(skeleton, "tpose")
    P = np.broadcast_to(n_pose, (len(t), len(names), 3)).copy()

    def add(joint, axis, value):
        P[:, ix[joint], "xyz".index(axis)] += value

    # T-pose hold, then a relaxed stand (arms a little away from the thighs, elbows soft).
    w_t = 1.0 - _ramp(t, 2.0, 3.0)
    P += w_t[:, None, None] * (t_pose - n_pose)[None]
    relaxed = 1.0 - w_t
    for side, sign in (("l", 1.0), ("r", -1.0)):
        add(f"{side}_shoulder", "y", sign * 6.0 * relaxed)
        add(f"{side}_elbow", "z", 10.0 * relaxed)
    # The rig's poses straighten the knee but leave the ankle, so their feet point 18 degrees
    # up; standing, the ankle turns them flat again (the T-pose hold stays the rig's own).
    knee_rest_bend = -float(n_pose[ix["l_knee"], 2])
    for side in ("l", "r"):
        add(f"{side}_talocrural", "z", knee_rest_bend * relaxed)
    return P, add, knee_rest_bend


def performance_parameters(times, skeleton):
    """(F, J, 3) joint-frame swing-twist parameters (degrees) and the root's heading and forward
    lean (F,), (F,) degrees: the choreography of the module docstring."""
    t = np.asarray(times, np.float64)
    ix = {n: i for i, n in enumerate(skeleton.joint_names)}
    P, add, knee_rest_bend = held_then_relaxed(t, skeleton)
    lean = np.zeros(len(t))
    heading = np.zeros(len(t))

    # Walk: the hip swings the thigh about 18 degrees either way; the knee flexes in swing;
    # in stance the ankle keeps the foot flat on the floor (it turns against the leg), then
    # pushes off; the pelvis turns with the legs, the trunk against them, the arms swing
    # opposite to the legs.
    e = _window(t, 3.0, 3.8, 10.2, 11.0)
    walk_lean = 2.0
    phase = 2 * math.pi * 0.9 * (t - 3.0)
    for side, sign, ph in (("l", 1.0, phase), ("r", -1.0, phase + math.pi)):
        hip_z = -(4.0 + 18.0 * np.sin(ph))                                 # flexion is -Z
        knee = 5.0 + 58.0 * _bump(ph, -0.15, 2.2)                        # swing-phase flexion
        stance = 1.0 / (1.0 + np.exp(-6.0 * (np.cos(ph - math.pi) + 0.2)))
        flat = -(walk_lean + hip_z + knee)                                # foot parallel to floor
        ankle = stance * flat - (1.0 - stance) * (knee_rest_bend + 8.0) + 10.0 * _bump(ph, -1.7, 3.0)
        add(f"{side}_hip", "z", e * hip_z)
        add(f"{side}_knee", "z", e * knee)
        add(f"{side}_talocrural", "z", e * ankle)
        add(f"{side}_shoulder", "z", e * (4.0 - 16.0 * np.sin(ph)))         # arm swing, opposite leg
        add(f"{side}_elbow", "z", e * (6.0 + 8.0 * (1.0 - np.sin(ph)) / 2))
        add(f"{side}_radiocarpal", "z", e * 4.0)
    add("sacroiliac", "y", -e * 5.0 * np.sin(phase))                         # pelvis turns with the legs
    add("sacroiliac", "z", e * 2.5 * np.sin(phase))                          # and drops on the swing side
    add("vl5", "x", e * 6.0 * np.sin(phase))                                 # trunk counter-twist
    add("vl5", "z", e * 3.0)
    lean += e * walk_lean

    # Arm raise: both arms forward and up over the head, looking up.
    a = _window(t, 11.0, 12.2, 12.6, 13.6)
    for side in ("l", "r"):
        add(f"{side}_shoulder", "z", 165.0 * a)
        add(f"{side}_elbow", "z", -6.0 * a)
    add("vl5", "z", -8.0 * a)
    add("skullbase", "z", -14.0 * a)

    # Squat: root leans 25 degrees, thighs 70 degrees forward, shanks 20, heels down, arms held
    # forward horizontally, head up to look ahead.
    s = _window(t, 13.8, 15.0, 15.6, 16.8)
    lean += 25.0 * s
    for side, sign in (("l", 1.0), ("r", -1.0)):
        add(f"{side}_hip", "z", -95.0 * s)
        add(f"{side}_hip", "y", -sign * 10.0 * s)                            # knees a little apart
        add(f"{side}_knee", "z", 108.0 * s)
        add(f"{side}_talocrural", "z", -38.0 * s)
        add(f"{side}_shoulder", "z", 120.0 * s)
        add(f"{side}_elbow", "z", 8.0 * s)
    add("vl5", "z", 15.0 * s)
    add("vc4", "z", -20.0 * s)
    add("skullbase", "z", -10.0 * s)

    # Turn on the spot: the root turns 180 degrees while the feet step in place.
    heading += 180.0 * _ramp(t, 17.2, 19.6)
    e_t = _window(t, 17.0, 17.4, 19.4, 19.8)
    step = np.sin(2 * math.pi * 1.1 * (t - 17.0))
    for side, lift in (("l", np.maximum(step, 0.0) ** 3), ("r", np.maximum(-step, 0.0) ** 3)):
        add(f"{side}_hip", "z", -28.0 * e_t * lift)
        add(f"{side}_knee", "z", 48.0 * e_t * lift)
        add(f"{side}_talocrural", "z", 10.0 * e_t * lift)
        add(f"{side}_shoulder", "z", 8.0 * e_t * lift)
    add("vl5", "x", 8.0 * e_t * (_ramp(t, 17.0, 18.0) - _ramp(t, 18.8, 19.8)))  # lead with the trunk
    add("vc4", "x", 10.0 * e_t * (_ramp(t, 17.0, 17.8) - _ramp(t, 18.8, 19.8)))  # and the eyes
    P[:, ix["humanoid_root"]] = 0.0
    return P, heading, lean


def performance_local_rotations(times, skeleton, parameters=None):
    """(F, J, 4) float64 local rotations x y z w of the performance at `times` on `skeleton`
    (without the root translation); `parameters` another choreography in the form of
    performance_parameters (microcap.offhinge)."""
    P, heading, lean = (parameters or performance_parameters)(times, skeleton)
    frames = np.asarray(skeleton.joint_frames, np.float64)
    local = _compose(np.radians(P), frames)
    # The root: heading about +Y, then a forward lean about +X (the body's own pitch).
    zeros = np.zeros_like(heading)
    yaw = qmath.from_rotvec(np.stack([zeros, np.radians(heading), zeros], -1))
    pitch = qmath.from_rotvec(np.stack([np.radians(lean), zeros, zeros], -1))
    local[:, 0] = qmath.mul(yaw, pitch)
    # The T-pose hold is the rig's pose exactly (the composition above reproduces it to rounding).
    hold = np.asarray(times) < 2.0
    if hold.any():
        local[hold] = _pose_locals(skeleton, "tpose")[None]
    return local


def performance_motion(rate_hz: float = DEFAULT_RATE_HZ, skeleton=None, duration_s: float = DURATION_S,
                       local_rotations=None):
    """The built-in performance as a microcap.motion.Motion on `skeleton` (default LOA-1), with
    its root path from foot contact. `local_rotations(times, skeleton)` makes another procedural
    motion the same way (microcap.offhinge)."""
    from ._core import forward_kinematics
    from .motion import Motion
    from .rig import load_skeleton
    from .root_motion import foot_contact_root_motion

    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate must be a positive number, got {rate_hz!r}")
    sk = skeleton if skeleton is not None else load_skeleton("hanim/loa1")
    times = np.arange(int(round(duration_s * rate_hz)) + 1) / rate_hz
    local = np.ascontiguousarray((local_rotations or performance_local_rotations)(times, sk), np.float32)
    world_rot, world_pos = forward_kinematics(sk, local, np.zeros((len(times), 3), np.float32))
    root, _ = foot_contact_root_motion(sk, world_rot, world_pos)
    return Motion.from_local(sk, times, local, root)


def _renamed(motion):
    from .motion import Motion

    return Motion(joint_names=[BVH_NAMES.get(n, n) for n in motion.joint_names],
                  parents=motion.parents, rest_positions=motion.rest_positions, times=motion.times,
                  local_rotations=motion.local_rotations, root_translations=motion.root_translations,
                  world_rotations=motion.world_rotations, world_positions=motion.world_positions,
                  sites=motion.sites)


def performance_bvh(rate_hz: float = DEFAULT_RATE_HZ, motion=None):
    """The performance as a bvh.Bvh (joints named BVH_NAMES, in LOA-1's order), which
    simulate.simulate(), run() and simulate_to_take() accept in place of a BVH file's path."""
    from .bvh import Bvh, euler_zxy

    m = motion if motion is not None else performance_motion(rate_hz)
    names = [BVH_NAMES.get(n, n) for n in m.joint_names]
    parents = [int(p) for p in m.parents]
    rest = np.asarray(m.rest_positions, np.float64)
    offsets = np.array([rest[j] - rest[p] if p >= 0 else np.zeros(3) for j, p in enumerate(parents)])
    children = {p for p in parents if p >= 0}
    end_sites = {}
    for j in range(len(names)):
        if j in children:
            continue
        own = [np.asarray(p, np.float64) - rest[j] for _, jj, p in m.sites if jj == j]
        own = [v for v in own if np.linalg.norm(v) > 1e-6]
        if own:
            end_sites[j] = max(own, key=np.linalg.norm)
    angles = np.degrees(euler_zxy(m.local_rotations))  # (F, J, 3): z, x, y
    data = np.concatenate([np.asarray(m.world_positions[:, 0], np.float64),
                           angles.reshape(len(m.times), -1)], axis=1)
    channels = [["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]]
    channels += [["Zrotation", "Xrotation", "Yrotation"] for _ in names[1:]]
    step = float(m.times[1] - m.times[0]) if len(m.times) > 1 else 1.0 / rate_hz
    bvh = Bvh(joints=names, parents=parents, channels=channels, frame_time=step, motion=data,
              offsets=offsets, end_sites=end_sites)
    bvh.name = "built-in performance"  # what the simulator calls it in takes and messages
    return bvh


def write_performance_bvh(path: str, rate_hz: float = DEFAULT_RATE_HZ) -> str:
    """Writes the performance as a BVH file (joints named BVH_NAMES, metres, Y up) that
    `microcap simulate --motion` and Blender's importer read. Returns the path."""
    from .bvh import write_bvh

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write_bvh(_renamed(performance_motion(rate_hz)), path)
    return path
