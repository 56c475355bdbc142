# SPDX-License-Identifier: GPL-3.0-or-later
"""The simulator: a real recorded motion (BVH) turned into the sensor streams a suit would send.

For each chosen segment a virtual IMU is strapped on with a mounting offset; its reading is
composed as docs/conventions.md says, inverted: q_WS = q_HW* q_HB q_SB*, where q_HB is the
segment's orientation from the motion, q_SB the mounting offset and q_HW the sensor world's
alignment (Z-up east-north-up turned to H-Anim's Y-up, plus a heading offset). Drift turns the
sensor world about its vertical over time; noise is a small random rotation per sample. Frames
are then lost, reordered and duplicated on the way, as configured. The ground truth (segment
orientations at each sample, offsets, what was lost) is written beside the output.

The BVH's own frame is taken as the H-Anim frame (+Y up, the figure facing +Z, +X its left), as
CMU's captures are, and its rest pose (every channel zero, so every joint's world rotation the
identity) as H-Anim's rest pose. Segment orientations are BVH joint world rotations.

Protocols (SimulationOptions.protocol)
    microcap  MicroCap frames (docs/protocol.md), Q14, all sensors of an instant in one frame;
              sensor ids 0, 1, ... in the order of `sensors`; counter = sample index mod 65536,
              device time = the sample's time in µs (mod 2^32). Any sink.
    xbus      Xsens Xbus MTData2 messages (encoders.py): PacketCounter (sample index mod 65536),
              SampleTimeFine (10 kHz ticks) and Quaternion (east-north-up) in `precision`
              (float32, fp1220, fp1632 or float64). One Xsens device carries one sensor, and
              MicroCap's decoder reads only messages with bus id FF and reports each as sensor 0
              (it does not map an Xbus Master's bus ids to sensors), so several sensors could not
              be told apart: xbus takes exactly one sensor (`sensors` with one entry; on the
              command line --sensor JOINT), reported as sensor 0. File, serial or UDP sinks.
    slimevr   A SlimeVR tracker over UDP only (a datagram protocol: a file or a serial line keeps
              no datagram boundaries). It sends handshakes (packet number 0) once a second until
              the server answers with 3 "Hey OVR =D 5" (or fails after handshake_timeout_s, naming
              the address), then from the same socket rotation data, one packet per sensor and
              instant, numbered 1, 2, 3, ... in the order generated (instant by instant, sensors in
              order), or with `bundle` one bundle per instant holding every sensor, numbered
              1 + sample index. Sensor ids 0, 1, ... in the order of `sensors`; a MicroCap
              Source reports them as they are for the first tracker sending to its port. The
              connection is a real tracker's (slimevr_tracker.py): it drops a server silent for
              3 s (what it makes meanwhile is lost) and looks for it again, sends bundles only
              once the server's feature flags allow them (before, a bundle's packets go one by
              one), and repeats its sensor info until acknowledged; run()'s summary has its
              "tracker" counts (reconnects, timeouts, dropped_without_server, ...).
    The faults (loss, reorder, duplicate) act on what goes on the wire: frames, messages,
    datagrams (so for slimevr without bundles, single sensors' packets).

Calibration preludes (SimulationOptions.prelude = "KIND:SECONDS", SECONDS > 0, default 2)
    The performer holds a pose for SECONDS before the motion starts: every sample with
    time_s < SECONDS (exactly truth["prelude_samples"] samples, at 0, 1/rate, ...) has the pose's
    segment orientations, the next one is the motion's first frame (there is no transition), and
    the motion follows shifted by SECONDS. Each pose is made from the BVH's rest pose: legs,
    spine, head and clavicles stay as at rest (identity); each arm chain, the upper-arm joint and
    every joint below it (forearm, hand, fingers), is turned rigidly, all with the same world
    rotation R_side: the rotation about the axis d × t by the angle between d and t (atan2(|d×t|,
    d·t)), where d is that arm's rest direction, the rest OFFSET from the upper-arm joint to its
    first child joint (the elbow) and t the target direction. (Should d and t be opposite, the
    axis is +Z made perpendicular to d, so the arm swings through the side.) The forearm and
    hand keep their rest angles to the upper arm, so they point along t only if they are in line
    with the upper arm at rest, as in CMU's files.
    npose  t = (0, -1, 0) for both arms: arms hanging straight down; with a rest pose whose
           palms face down in a T-pose (or face the thighs with arms down), the palms face the
           thighs.
    tpose  t = (+1, 0, 0) for the left arm, (-1, 0, 0) for the right: arms straight out to the
           sides, horizontal (palms down from a rest pose with arms down and palms in).
    rest   the BVH rest pose itself, R = identity. NOTE: the rest pose of a BVH is whatever its
           OFFSETs say: CMU's 3ds Max-friendly files (e.g. 131_01.bvh) stand with arms hanging
           down and legs spread, not in a T-pose, so there npose is the rest pose.
    The upper-arm joints are those `sensors` maps to l_upperarm and r_upperarm, else "LeftArm"
    and "RightArm" where the BVH has them, else "LeftShoulder" and "RightShoulder" (CMU naming).
  With prelude_rig (the command line's default: the rig microcap convert uses), tpose and npose
    are that rig's own poses (rig file "poses", docs/calibration.md) held by this performer:
    each sensed segment gets the smallest world rotation that turns its BVH bone direction
    (segment_rest_direction) onto the direction the rig's pose gives that segment's bone (its
    joint frame's X turned by the pose); segments without a bone direction in the BVH or the rig
    stay at rest. Then the calibration pose the solver assumes is exactly the pose the simulated
    performer holds, bone for bone, and the BVH's own rest proportions (CMU's legs spread 20°
    outward at rest, for instance) do not enter the comparison.

The ground truth (run() writes it as .npz; simulate() returns it as a dict)
    time_s (N,)                   each sample's time, from 0 (the prelude's start)
    segment_orientation (N, S, 4) q_HB per sample and sensor, x y z w
    sensor_orientation (N, S, 4)  q_WS, what each sensor reports (before wire rounding)
    sensor_ids (S,), segments (S,), joints (S,)  sensor_ids[i] is the id the decoder reports for
                                  the sensor on H-Anim segment segments[i] (BVH joint joints[i])
    sensor_to_segment             the same as JSON text: {"0": "pelvis", ...}
    segment_rest_direction (S, 3) each segment's unit bone direction at rest (joint to its first
                                  child with a non-zero OFFSET), BVH/H-Anim axes
    counter (N, S)                the counter each sample carries, as the decoder reports it
    device_time_s (N,)            the device time on the wire (NaN where there is none: slimevr)
    lost_counters                 the counters of what was lost on purpose
    mounting_offset (S, 4), world_to_hanim (4,), drift_deg_per_min, noise_deg, protocol
    drift_rates_deg_per_min (S,)  each sensor's drift (all equal unless drift_per_sensor)
    prelude_kind ("none", "tpose", "npose", "rest"), prelude_seconds, prelude_samples,
    prelude_definition (text), and with a prelude prelude_orientation (S, 4): the pose's q_HB.
"""
from __future__ import annotations

import fcntl
import json
import math
import os
import socket
import struct
import termios
import time
import tty
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np

from . import _core
from . import encoders
from .slimevr_tracker import SlimeVrTracker
from ._core import quat
from .bvh import Bvh, BvhError, read_bvh

# BVH joint (CMU naming) -> H-Anim segment the sensor on it stands for.
DEFAULT_SENSORS: Dict[str, str] = {
    "Hips": "pelvis", "Chest": "l5", "lowerneck": "c4", "Head": "skull",
    "LeftShoulder": "l_upperarm", "LeftElbow": "l_forearm", "LeftWrist": "l_carpal",
    "RightShoulder": "r_upperarm", "RightElbow": "r_forearm", "RightWrist": "r_carpal",
    "LeftHip": "l_thigh", "LeftKnee": "l_calf", "LeftAnkle": "l_talus",
    "RightHip": "r_thigh", "RightKnee": "r_calf", "RightAnkle": "r_talus",
}

PROTOCOLS: Dict[str, str] = {
    "microcap": "MicroCap frames, all sensors per frame (any sink)",
    "xbus": "Xsens Xbus MTData2, one sensor: choose it with --sensor (file, serial or udp)",
    "slimevr": "a SlimeVR tracker: handshake, then rotation data (udp only)",
}
PRELUDE_KINDS = ("tpose", "npose", "rest")
STREAM_SINKS = ("file://", "serial")  # byte streams: no datagram boundaries

# East-north-up (a sensor's world) to H-Anim (X = west, Y = up, Z = north): columns are the
# images of east, north and up.
ENU_TO_HANIM = quat.from_matrix(np.array([[-1, 0, 0], [0, 0, 1], [0, 1, 0]], np.float32))

PRELUDE_DEFINITIONS = {
    "none": "no prelude",
    "rest": "the BVH rest pose: every joint's world rotation is the identity",
    "npose": "N-pose from the BVH rest pose: legs, spine, head and clavicles at rest (identity); "
             "each arm chain (upper-arm joint and every joint below it) turned rigidly by the "
             "rotation about d x t by the angle between d and t, d the arm's rest direction (the "
             "upper-arm joint's first child OFFSET), t = (0, -1, 0): arms straight down",
    "tpose": "T-pose from the BVH rest pose: legs, spine, head and clavicles at rest (identity); "
             "each arm chain (upper-arm joint and every joint below it) turned rigidly by the "
             "rotation about d x t by the angle between d and t, d the arm's rest direction (the "
             "upper-arm joint's first child OFFSET), t = (+1, 0, 0) for the left arm and "
             "(-1, 0, 0) for the right: arms straight out to the sides",
}


class SimulationError(ValueError):
    """Options that do not go together (a protocol and a sink, a protocol and its sensors)."""


@dataclass
class SimulationOptions:
    rate_hz: float = 100.0
    sensors: Dict[str, str] = field(default_factory=lambda: dict(DEFAULT_SENSORS))
    mount_deg: float = 20.0       # size of each random mounting offset
    noise_deg: float = 0.0        # RMS of the per-sample orientation noise
    drift_deg_per_min: float = 0.0
    # False: the sensors share one world, which turns at drift_deg_per_min (a suit fusing to one
    # heading). True: each sensor's world turns on its own, at drift_deg_per_min times a factor
    # drawn uniformly from [-1, 1] (magnetometer-free IMUs, each integrating its own gyro bias).
    drift_per_sensor: bool = False
    # Play the motion this many times, forward then backward then forward..., so it stays
    # continuous: a longer take from a short capture (for drift over minutes).
    loop: int = 1
    heading_deg: float = 0.0      # the sensor world's heading against H-Anim's
    loss: float = 0.0             # probability a wire unit (frame, message, datagram) is lost
    reorder: float = 0.0          # probability one is swapped with the next
    duplicate: float = 0.0        # probability one is sent twice
    prelude: Optional[str] = None  # "npose:2", "tpose:2" or "rest:2" (see the module docstring)
    # Hold the tpose/npose of this rig (a rig name or file) instead of the BVH-made one: every
    # sensed segment points its bone the way the rig's pose does (module docstring).
    prelude_rig: Optional[str] = None
    seed: int = 0
    protocol: str = "microcap"    # microcap, xbus or slimevr (see the module docstring)
    precision: str = "float32"    # xbus quaternion: float32, fp1220, fp1632 or float64
    bundle: bool = False          # slimevr: one bundle per instant instead of a packet per sensor


def parse_prelude(text: Optional[str]) -> Tuple[str, float]:
    """("none", 0.0) for no prelude, else (kind, seconds) from "KIND[:SECONDS]"."""
    if not text:
        return "none", 0.0
    kind, _, seconds = text.partition(":")
    usage = f"prelude '{text}': expected tpose:SECONDS, npose:SECONDS or rest:SECONDS"
    if kind not in PRELUDE_KINDS:
        raise SimulationError(f"{usage} (unknown pose '{kind}')")
    try:
        value = float(seconds) if seconds else 2.0
    except ValueError:
        raise SimulationError(f"{usage} ('{seconds}' is not a number)") from None
    if not (math.isfinite(value) and 0 < value <= 3600):
        raise SimulationError(f"{usage} (the seconds must be more than 0 and at most 3600)")
    return kind, value


def check_options(options: SimulationOptions, sink: Optional[str] = None) -> None:
    """Raises SimulationError when the protocol, its options, the sensors and the sink do not go
    together; says what to change."""
    p = options.protocol
    if p not in PROTOCOLS:
        raise SimulationError(f"protocol '{p}': expected one of {', '.join(PROTOCOLS)}")
    if options.precision not in encoders.XBUS_PRECISIONS:
        raise SimulationError(f"precision '{options.precision}': expected one of "
                              f"{', '.join(encoders.XBUS_PRECISIONS)}")
    if options.precision != "float32" and p != "xbus":
        raise SimulationError(f"precision {options.precision} is for xbus only ({p} has its own "
                              f"fixed encoding)")
    if options.bundle and p != "slimevr":
        raise SimulationError(f"bundles are for slimevr only, not {p}")
    if not options.sensors:
        raise SimulationError("no sensors to simulate")
    n = len(options.sensors)
    if p == "microcap" and n > 24:
        raise SimulationError(f"at most 24 sensors fit a MicroCap frame, got {n}")
    if p == "slimevr" and n > 256:
        raise SimulationError(f"a SlimeVR tracker's sensor ids are bytes: at most 256 sensors, got {n}")
    if p == "xbus" and n != 1:
        raise SimulationError(
            f"xbus carries one sensor, got {n}: an Xsens device sends bus id FF and MicroCap's xbus "
            f"decoder reports every message as sensor 0 (it maps no Xbus Master bus ids to "
            f"sensors), so several could not be told apart. Choose the one to simulate with "
            f"--sensor JOINT (in Python sensors={{JOINT: SEGMENT}}), e.g. --sensor Hips")
    parse_prelude(options.prelude)
    if sink is not None:
        if p == "slimevr" and sink.startswith(STREAM_SINKS):
            raise SimulationError(
                f"sink '{sink}': slimevr is a UDP datagram protocol (a tracker sends each packet "
                f"as one datagram, and a file or a serial line keeps no datagram boundaries): "
                f"send it to udp://HOST:PORT")
        if not sink.startswith(("udp://", "file://")) and sink != "serial":
            raise SimulationError(f"sink '{sink}': expected udp://HOST:PORT, file://PATH or serial")
        if sink.startswith("udp://"):
            _udp_address(sink)


def _random_rotation(rng, angle_deg, n):
    axes = rng.normal(size=(n, 3)).astype(np.float32)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return quat.from_axis_angle(axes, np.float32(math.radians(angle_deg)))


def swing_between(d, t) -> np.ndarray:
    """The rotation (x y z w, float64) about d × t by the angle between d and t: the smallest one
    that turns direction d onto direction t. Opposite directions turn about +Z made
    perpendicular to d (or +X if d is along Z)."""
    d = np.asarray(d, np.float64) / np.linalg.norm(d)
    t = np.asarray(t, np.float64) / np.linalg.norm(t)
    axis = np.cross(d, t)
    s, c = np.linalg.norm(axis), float(np.dot(d, t))
    if s < 1e-12:
        if c > 0:
            return np.array([0.0, 0.0, 0.0, 1.0])
        for fallback in ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]):
            axis = np.asarray(fallback) - np.dot(fallback, d) * d
            if np.linalg.norm(axis) > 1e-6:
                break
        s = np.linalg.norm(axis)
    angle = math.atan2(s, c)
    return np.concatenate([axis / s * math.sin(angle / 2), [math.cos(angle / 2)]])


def upper_arm_joints(bvh: Bvh, sensors: Dict[str, str]) -> Dict[str, str]:
    """{"left": joint, "right": joint}: the BVH joints that move each upper arm."""
    by_segment = {seg: joint for joint, seg in sensors.items()}
    out = {}
    for side, segment, names in (("left", "l_upperarm", ("LeftArm", "LeftShoulder")),
                                 ("right", "r_upperarm", ("RightArm", "RightShoulder"))):
        candidates = [by_segment[segment]] if segment in by_segment else list(names)
        found = [c for c in candidates if c in bvh.joints]
        if not found:
            raise BvhError(f"a prelude pose needs the {side} upper arm: no joint "
                           f"{' or '.join(candidates)} (map one to {segment} in the sensors)")
        out[side] = found[0]
    return out


PRELUDE_TARGETS = {"npose": {"left": (0.0, -1.0, 0.0), "right": (0.0, -1.0, 0.0)},
                   "tpose": {"left": (1.0, 0.0, 0.0), "right": (-1.0, 0.0, 0.0)}}


def prelude_pose(bvh: Bvh, kind: str, sensors: Dict[str, str]) -> np.ndarray:
    """(J, 4) float32 world rotations of every BVH joint in a prelude pose (module docstring)."""
    world = np.tile(np.float64([0, 0, 0, 1]), (len(bvh.joints), 1))
    if kind == "rest":
        return world.astype(np.float32)
    for side, joint in upper_arm_joints(bvh, sensors).items():
        j = bvh.joints.index(joint)
        d = bvh.bone_vector(j)
        if not np.linalg.norm(d) > 0:
            raise BvhError(f"joint {joint} has no rest direction (its children's OFFSETs are zero)")
        world[bvh.descendants(j)] = swing_between(d, PRELUDE_TARGETS[kind][side])
    return world.astype(np.float32)


def rig_prelude_pose(bvh: Bvh, kind: str, sensors: Dict[str, str], rig: str) -> np.ndarray:
    """(S, 4) float32 world rotations of the sensed segments holding the rig's pose `kind`: for
    each, the smallest rotation turning its BVH bone direction onto the rig pose's direction of
    that segment's bone (module docstring)."""
    from .rig import load_skeleton

    skeleton = load_skeleton(rig)
    if kind not in skeleton.pose_names:
        raise SimulationError(f"rig '{skeleton.name}' has no pose '{kind}' "
                              f"(poses: {', '.join(skeleton.pose_names) or 'none'})")
    pose_world = skeleton.pose_world_rotations(kind)
    x_axes = quat.rotate(skeleton.joint_frames, np.float32([1, 0, 0]))
    segments = list(skeleton.segment_names)
    out = []
    for joint, segment in sensors.items():
        if segment not in segments:
            raise SimulationError(f"segment '{segment}' (sensor on {joint}) is not in rig "
                                  f"'{skeleton.name}'")
        k = segments.index(segment)
        d = bvh.bone_vector(bvh.joints.index(joint))
        has_axis = np.any(np.abs(skeleton.joint_frames[k] - np.float32([0, 0, 0, 1])) > 1e-6)
        if not np.linalg.norm(d) > 0 or not has_axis:
            out.append(np.float64([0, 0, 0, 1]))  # no bone to point (pelvis, sacrum): at rest
            continue
        target = quat.rotate(pose_world[k], x_axes[k])
        out.append(swing_between(d, target))
    return np.array(out, np.float32)


def _resample(segment_q: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Normalised lerp between neighbouring motion frames at fractional frame indexes."""
    frames_in = segment_q.shape[0]
    i0 = np.minimum(frame.astype(int), frames_in - 1)
    i1 = np.minimum(i0 + 1, frames_in - 1)
    a = (frame - i0).astype(np.float32)[:, None, None]
    q0, q1 = segment_q[i0], segment_q[i1]
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    out = (1 - a) * q0 + a * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _motion_bvh(motion) -> Tuple[Bvh, str]:
    """(the Bvh, a label naming it) for a motion given as a BVH path, a Bvh, or None: the
    built-in performance (microcap.performance: a T-pose, a walk, an arm raise, a squat and a
    turn on the LOA-1 skeleton, made by code)."""
    if motion is None:
        from .performance import performance_bvh
        motion = performance_bvh()
    if isinstance(motion, Bvh):
        return motion, getattr(motion, "name", None) or "motion"
    return read_bvh(motion), os.fspath(motion)


def simulate(motion_path, options: SimulationOptions):
    """Returns (units, truth): units are what goes on the wire in send order, each
    (counter, time_s, bytes) with counter as the decoder reports it; truth as the module
    docstring says. motion_path: a BVH file, a Bvh, or None for the built-in performance
    (microcap.performance, whose joints carry the names DEFAULT_SENSORS expect)."""
    check_options(options)
    bvh, motion_path = _motion_bvh(motion_path)
    missing = [j for j in options.sensors if j not in bvh.joints]
    if missing:
        raise BvhError(f"{motion_path}: no joint {', '.join(missing)} for a sensor "
                       f"(joints: {', '.join(bvh.joints)})")
    rng = np.random.default_rng(options.seed)
    cols = [bvh.joints.index(j) for j in options.sensors]
    motion_q = bvh.world_rotations()[:, cols]  # (F, S, 4)
    if options.loop < 1:
        raise SimulationError(f"loop must be at least 1, got {options.loop}")
    if options.loop > 1:  # forward, backward, forward...: no jump where the passes meet
        forward = np.arange(motion_q.shape[0])
        passes = [forward] + [(forward[::-1] if k % 2 else forward)[1:] for k in range(1, options.loop)]
        motion_q = motion_q[np.concatenate(passes)]
    kind, prelude_s = parse_prelude(options.prelude)

    # Sample k at k / rate, from the prelude's start to the motion's last frame.
    duration = prelude_s + (motion_q.shape[0] - 1) * bvh.frame_time
    times = np.arange(int(math.floor(duration * options.rate_hz + 1e-9)) + 1) / options.rate_hz
    in_prelude = times < prelude_s - 1e-9
    truth_q = np.empty((len(times), len(cols), 4), np.float32)
    truth_q[~in_prelude] = _resample(motion_q, (times[~in_prelude] - prelude_s) / bvh.frame_time)
    pose = None
    if kind != "none":
        if options.prelude_rig and kind != "rest":
            pose = rig_prelude_pose(bvh, kind, options.sensors, options.prelude_rig)
        else:
            pose = prelude_pose(bvh, kind, options.sensors)[cols]
        truth_q[in_prelude] = pose

    n_sensors = len(cols)
    mount = _random_rotation(rng, options.mount_deg, n_sensors)  # q_SB per sensor
    heading = quat.from_axis_angle(np.float32([0, 1, 0]), np.float32(math.radians(options.heading_deg)))
    q_hw = quat.multiply(heading, ENU_TO_HANIM)  # sensor world -> H-Anim
    q_wh = quat.conjugate(q_hw)
    readings = quat.multiply(quat.multiply(np.broadcast_to(q_wh, truth_q.shape).copy(), truth_q),
                             np.broadcast_to(quat.conjugate(mount), truth_q.shape).copy())
    drift_rates = np.full(n_sensors, options.drift_deg_per_min)
    if options.drift_deg_per_min:
        if options.drift_per_sensor:
            drift_rates = options.drift_deg_per_min * rng.uniform(-1.0, 1.0, n_sensors)
        angles = np.radians(times[:, None] * drift_rates[None, :] / 60).astype(np.float32)
        drift = quat.from_axis_angle(np.tile(np.float32([0, 0, 1]), angles.shape + (1,)), angles)
        readings = quat.multiply(drift, readings)
    if options.noise_deg:
        sigma = math.radians(options.noise_deg) / math.sqrt(3)
        rv = rng.normal(scale=sigma, size=readings.shape[:-1] + (3,)).astype(np.float32)
        angle = np.linalg.norm(rv, axis=-1)
        noise = quat.from_axis_angle(np.where(angle[..., None] > 0, rv, [1, 0, 0]).astype(np.float32),
                                     angle.astype(np.float32))
        readings = quat.multiply(readings, noise)

    ids = np.arange(n_sensors, dtype=np.uint32)
    units, counters, device_time = _encode(options, times, ids, readings)
    sent, lost = [], []
    k = 0
    while k < len(units):
        if rng.random() < options.loss:
            lost.append(units[k][0])
            k += 1
            continue
        if k + 1 < len(units) and rng.random() < options.reorder:
            sent += [units[k + 1], units[k]]
            k += 2
            continue
        sent.append(units[k])
        if rng.random() < options.duplicate:
            sent.append(units[k])
        k += 1
    segments = list(options.sensors.values())
    rest_dir = np.array([bvh.bone_vector(j) for j in cols], np.float64)
    norms = np.linalg.norm(rest_dir, axis=1, keepdims=True)
    rest_dir = np.where(norms > 0, rest_dir / np.where(norms > 0, norms, 1), 0)
    truth = {
        "protocol": options.protocol,
        "time_s": times, "segments": np.array(segments),
        "joints": np.array(list(options.sensors)), "sensor_ids": ids,
        "sensor_to_segment": json.dumps({str(int(i)): s for i, s in zip(ids, segments)}),
        "segment_orientation": truth_q, "sensor_orientation": readings.astype(np.float32),
        "segment_rest_direction": rest_dir.astype(np.float32),
        "counter": counters, "device_time_s": device_time,
        "mounting_offset": mount,
        "world_to_hanim": q_hw, "lost_counters": np.array(lost, dtype=np.int64),
        "drift_deg_per_min": options.drift_deg_per_min, "noise_deg": options.noise_deg,
        "drift_rates_deg_per_min": drift_rates,
        "prelude_kind": kind, "prelude_seconds": prelude_s,
        "prelude_samples": int(np.count_nonzero(in_prelude)),
        "prelude_definition": PRELUDE_DEFINITIONS[kind] + (
            f" (held as rig {options.prelude_rig}'s pose: each sensed segment's bone turned onto "
            f"the rig pose's bone direction)" if options.prelude_rig and kind in ("tpose", "npose") else ""),
        "prelude_rig": options.prelude_rig or "",
    }
    if pose is not None:
        truth["prelude_orientation"] = pose
    return sent, truth


def _encode(options: SimulationOptions, times, ids, readings):
    """(units, counter (N, S), device_time_s (N,)) for the protocol."""
    n, s = readings.shape[:2]
    index = np.arange(n, dtype=np.uint64)
    if options.protocol == "microcap":
        us = np.round(times * 1e6).astype(np.int64)
        units = [(k & 0xFFFF, float(t), _core.encode_microcap_frame(k & 0xFFFF, int(us[k]), ids, readings[k]))
                 for k, t in enumerate(times)]
        counters = np.repeat((index & np.uint64(0xFFFF))[:, None], s, axis=1)
        return units, counters, (us % (1 << 32)) / 1e6
    if options.protocol == "xbus":
        units = [(k & 0xFFFF, float(t), encoders.xbus_mtdata2(k, float(t), readings[k, 0], options.precision))
                 for k, t in enumerate(times)]
        ticks = np.round(times * encoders.XBUS_TICKS_PER_SECOND).astype(np.int64) % (1 << 32)
        return (units, (index & np.uint64(0xFFFF))[:, None].copy(),
                ticks / encoders.XBUS_TICKS_PER_SECOND)
    # slimevr: packet numbers from 1 (the handshakes carry 0)
    units = []
    if options.bundle:
        for k, t in enumerate(times):
            inner = [(encoders.SLIMEVR_ROTATION_DATA, encoders.slimevr_rotation_body(int(i), readings[k, j]))
                     for j, i in enumerate(ids)]
            units.append((k + 1, float(t), encoders.slimevr_bundle(k + 1, inner)))
        counters = np.repeat((index + np.uint64(1))[:, None], s, axis=1)
    else:
        counters = (index[:, None] * np.uint64(s) + np.arange(s, dtype=np.uint64)[None, :] + np.uint64(1))
        for k, t in enumerate(times):
            for j, i in enumerate(ids):
                number = int(counters[k, j])
                units.append((number, float(t), encoders.slimevr_rotation(number, int(i), readings[k, j])))
    return units, counters, np.full(n, np.nan)


def run(motion_path, sink: str, options: SimulationOptions, realtime: bool = True,
        truth_path: Optional[str] = None, progress=None, handshake_timeout_s: float = 5.0) -> dict:
    """Simulates and sends to `sink` (udp://HOST:PORT, file://PATH, or "serial", which makes a
    pseudo-terminal and reports its path through progress), in real time or as fast as possible
    (over UDP that can overflow a receiver's socket buffer; the truth says what was sent). For
    slimevr it first shakes hands with the server (TimeoutError naming the address if none
    answers within handshake_timeout_s). Returns a summary; writes the ground truth to truth_path
    (default: beside a file sink, else microcap-simulation-truth.npz)."""
    check_options(options, sink)
    if motion_path is None or isinstance(motion_path, Bvh):
        motion_path = _motion_bvh(motion_path)[0]  # made once (the performance takes a moment)
    units, truth = simulate(motion_path, options)
    if truth_path is None:
        truth_path = (sink[len("file://"):] + ".truth.npz") if sink.startswith("file://") \
            else "microcap-simulation-truth.npz"
    send, close, report = _open_sink(sink, options, progress, handshake_timeout_s)
    try:
        np.savez(truth_path, **truth)
        start = time.monotonic()
        for counter, t, unit in units:
            if realtime:
                delay = start + t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            send(unit)
    finally:
        close()
    return {"frames_sent": len(units), "frames_lost": len(truth["lost_counters"]),
            "sensors": len(truth["sensor_ids"]), "truth": truth_path,
            "protocol": options.protocol, **report()}


def _udp_address(sink: str) -> Tuple[str, int]:
    host, _, port = sink[len("udp://"):].rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 < number < 65536:
        raise SimulationError(f"sink '{sink}': expected udp://HOST:PORT with a port 1..65535")
    return host or "127.0.0.1", number


def _open_sink(sink: str, options: SimulationOptions, progress, handshake_timeout_s: float):
    """(send, close, report): report() is what the sink adds to run()'s summary."""
    if sink.startswith("udp://"):
        address = _udp_address(sink)
        if options.protocol != "slimevr":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            return (lambda b: s.sendto(b, address)), s.close, dict
        # A tracker's connection, as its firmware keeps it (slimevr_tracker.py); sensor ids are
        # 0, 1, ... in the order of `sensors`, as _encode numbers them.
        mac = bytes([0x02, 0x4D, 0x43]) + int(options.seed & 0xFFFFFF).to_bytes(3, "big")  # locally administered
        tracker = SlimeVrTracker(address, range(len(options.sensors)), mac)
        try:
            tracker.connect(handshake_timeout_s)
        except BaseException:
            tracker.close()
            raise
        return tracker.send, tracker.close, lambda: {"tracker": tracker.summary()}
    if sink.startswith("file://"):
        f = open(sink[len("file://"):], "wb")
        return f.write, f.close, dict
    if sink == "serial":
        pty = _PseudoTerminal(progress)
        if progress:
            progress(f"serial: streaming on {pty.name} (open serial://{pty.name}?protocol={options.protocol})")
        return pty.write, pty.close, dict
    raise SimulationError(f"sink '{sink}': expected udp://HOST:PORT, file://PATH or serial")


class _PseudoTerminal:
    """The serial sink: a pseudo-terminal in raw mode (a new one is cooked, CR turned to LF and
    echoed, which would mangle bytes written before a reader sets its own mode). Like a line with
    nobody listening, it does not wait for ever: once the terminal has taken nothing for a second,
    what it will not take is dropped (and reported through progress at the end) until it takes
    bytes again. Closing waits up to 2 s for a reader to take what is still queued."""

    def __init__(self, progress=None):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.name = os.ttyname(self.slave)
        self.progress = progress
        self.dropped_bytes = 0
        self.stuck_since = None

    def write(self, data: bytes):
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.master, view):]
                self.stuck_since = None
            except BlockingIOError:
                now = time.monotonic()
                self.stuck_since = self.stuck_since or now
                if now - self.stuck_since > 1.0:
                    self.dropped_bytes += len(view)
                    return
                time.sleep(0.001)

    def queued(self) -> int:
        return struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0]

    def close(self):
        # The kernel hands written bytes to the reading side a moment later, so "nothing
        # queued" counts only when seen twice, 20 ms apart.
        give_up, empty = time.monotonic() + 2.0, 0
        try:
            while empty < 2 and time.monotonic() < give_up:
                time.sleep(0.02)
                empty = empty + 1 if not self.queued() else 0
        finally:
            os.close(self.master)
            os.close(self.slave)
        if self.dropped_bytes and self.progress:
            self.progress(f"serial: {self.dropped_bytes} bytes dropped: nobody read {self.name}")


def simulate_to_take(motion_path, options: SimulationOptions, take_path: str) -> dict:
    """Simulates, decodes what went on the wire as a receiver would (so the wire's rounding, the
    losses and the reordering all apply) and records it into a new take, with each sensor's
    segment assigned from the ground truth, as a recording from this suit would be assigned.
    Returns the ground truth. The sample clock is the device's time (arrival_ns = device time)."""
    from .take import TakeWriter

    if options.protocol == "slimevr":
        raise SimulationError("simulate_to_take decodes a byte stream; slimevr is a UDP "
                              "datagram protocol (use microcap or xbus)")
    bvh, label = _motion_bvh(motion_path)
    units, truth = simulate(bvh, options)
    decoder = _core.Decoder(options.protocol)
    samples = decoder.feed(b"".join(unit[2] for unit in units))
    # The receiver's clock: the device's own time of each sample (no network delay here),
    # unwrapped where the device clock comes round, since a recording clock never does.
    device = np.asarray(samples["device_time_s"], np.float64).copy()
    wrap = {"microcap": 2.0 ** 32 * 1e-6, "xbus": 2.0 ** 32 / 1e4}.get(options.protocol)
    if wrap and len(device) > 1:
        device[1:] += wrap * np.cumsum(np.diff(device) < -0.5 * wrap)
    samples["arrival_ns"] = np.round(device * 1e9).astype(np.int64)
    with TakeWriter(take_path, {"source": f"simulated from {os.path.basename(label)}",
                                "simulation": truth["prelude_definition"]}) as take:
        source_id = take.add_source(f"simulate://{os.path.basename(label)}", options.protocol)
        for sensor_id, segment in zip(truth["sensor_ids"], truth["segments"]):
            take.label_sensor(source_id, int(sensor_id), name=f"sensor {int(sensor_id)}",
                              segment=str(segment))
        take.append(source_id, samples)
    return truth
