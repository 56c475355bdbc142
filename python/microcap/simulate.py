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
    microcap  MicroCap frames (docs/protocol.md), Q14, all sensors of an instant in one frame
              (more than fit, as with the IMU's acceleration and rate, 10 a frame: several frames
              of the same counter and time); sensor ids 0, 1, ... in the order of `sensors`;
              counter = sample index mod 65536, device time = the sample's time in µs (mod 2^32);
              every record carries the own-heading flag when the worlds are the sensors' own
              (own_heading), and with imu its acceleration and angular rate. Any sink.
    xbus      Xsens Xbus MTData2 messages (encoders.py): PacketCounter (sample index mod 65536),
              SampleTimeFine (10 kHz ticks) and Quaternion (east-north-up) in `precision`
              (float32, fp1220, fp1632 or float64), with imu Acceleration and RateOfTurn in the
              same precision. One Xsens device carries one sensor, and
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
              1 + sample index. With imu each rotation packet is followed by an accel packet of
              the same sensor (type 4, numbered next), or the bundle holds both. Sensor ids 0, 1,
              ... in the order of `sensors`; a MicroCap Source reports them as they are for the
              first tracker sending to its port. The connection is a real tracker's
              (slimevr_tracker.py): it drops a server silent for 3 s (what it makes meanwhile is
              lost) and looks for it again, sends bundles only once the server's feature flags
              allow them (before, a bundle's packets go one by one), and repeats its sensor info
              until acknowledged; run()'s summary has its "tracker" counts (reconnects, timeouts,
              dropped_without_server, ...).
    bno08x-rvc  A BNO08x in UART-RVC mode (encoders.py): 19-byte frames of yaw, pitch, roll
              (0.01°) and acceleration (mg), index = sample index mod 256, no device clock and no
              sensor id, so one sensor (--sensor JOINT), reported as sensor 0. Its acceleration
              is the IMU's with imu, else gravity alone as the orientation says. Its fusion has no
              magnetometer: own_heading is always true (give each sensor's stream its own
              heading with heading_spread_deg and a seed of its own). File, serial or UDP sinks.
    The faults (loss, reorder, duplicate, jitter) act on what goes on the wire: frames, messages,
    datagrams (so for slimevr without bundles, single sensors' packets). Jitter delays each unit
    by a uniform 0 to jitter_ms after its sample's time (its own generator) and sends them in the
    order they are then due, so a late unit is overtaken, as on Wi-Fi.

Accelerometers and gyroscopes (SimulationOptions.imu; the physics is microcap/imu_model.py's)
    Each sensor sits at a strap point on its segment and measures the specific force (gravity
    included) and the angular rate in its own frame, from the motion made smooth (a C² spline
    through the BVH's frames, differentiated exactly), with noise and bias; lengths in metres by
    motion_unit_m (default: guessed from the figure's height). The segment orientations are then
    the smooth motion's too (not frame-to-frame blends), a loop turns back smoothly, and the
    prelude's pose blends into the motion over its first second, so nothing jumps. The IMU's
    random draws (strap points, noise, biases) come from a generator of their own.

Sensor worlds (heading_deg, heading_spread_deg, drift_deg_per_min, drift_per_sensor)
    By default every sensor shares one world, turned heading_deg against H-Anim (a suit fusing
    with a magnetometer). heading_spread_deg > 0 gives each sensor a world of its own, turned about
    its vertical by an angle uniform in ±heading_spread_deg (a magnetometer-free IMU boots with an
    arbitrary heading); drift turns each world further at drift_deg_per_min (shared) or, with
    drift_per_sensor, at drift_deg_per_min times a factor uniform in [-1, 1] per sensor. The
    spread is drawn from a generator of its own (seeded from seed), so a take with a spread has
    the same mounts, noise and faults as the one without.

Calibration preludes (SimulationOptions.prelude = "KIND:SECONDS", SECONDS > 0, default 2)
    The performer holds a pose for SECONDS before the motion starts: every sample with
    time_s < SECONDS (exactly truth["prelude_samples"] samples, at 0, 1/rate, ...) has the pose's
    segment orientations, the next one is the motion's first frame (there is no transition;
    with imu the pose blends into the motion over its first second), and the motion follows
    shifted by SECONDS. Each pose is made from the BVH's rest pose: legs,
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
  tpose:S+STEP (with prelude_rig, without imu): the guided step STEP (guided_step.py, "nsquat")
    follows the held T-pose: each key pose reached in a second and held 0.6 s; the prelude's
    samples (truth["prelude_samples"]) then cover the step too.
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
    jitter_ms                     the largest delay a unit was given on its way
    mounting_offset (S, 4), world_to_hanim (4,), drift_deg_per_min, noise_deg, protocol
    drift_rates_deg_per_min (S,)  each sensor's drift (all equal unless drift_per_sensor)
    world_heading_deg (N, S)      the heading of each sensor's world against the shared world
                                  (world_to_hanim) at each sample, degrees, drift included and
                                  unwrapped: the reading is q_WS = Z(δ) q_WH q_HB q_SB* (then
                                  noise), Z(δ) the turn by δ about the sensor world's vertical
    heading_spread_deg, world_heading_offset_deg (S,)  each sensor's heading at time 0
    own_heading                   True when the sensors do not share one world (heading spread,
                                  drift per sensor, or a protocol without a magnetometer: slimevr,
                                  bno08x-rvc): MicroCap records then carry the own-heading flag
    lost_samples (K, 2)           (sample index, sensor column) of every sample lost on the way
  With imu (N samples, S sensors; metres, seconds, H-Anim frame unless said):
    imu, motion_unit_m            True; metres per BVH unit
    strap_point (S, 3), strap_fraction (S,)  each strap point from its segment's joint in the
                                  segment's rest frame, and its fraction along the bone
    segment_position (N, S, 3), strap_position (N, S, 3)  each segment's joint and strap point
    specific_force (N, S, 3)      the true specific force, sensor frame, m/s² (gravity included)
    angular_velocity (N, S, 3)    the true angular rate, sensor frame, rad/s
    sensor_acceleration, sensor_angular_rate (N, S, 3)  what the sensors report: the true values
                                  plus noise and bias, saturated at ±16 g and ±2000 °/s (before
                                  wire rounding)
    accel_bias (S, 3), gyro_bias (S, 3), accel_noise_rms, gyro_noise_rms, imu_saturated_samples (S,)
    prelude_blend_seconds, loop_turn_seconds
    prelude_kind ("none", "tpose", "npose", "rest"), prelude_seconds, prelude_samples,
    prelude_definition (text), and with a prelude prelude_orientation (S, 4): the pose's q_HB.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np

from . import _core
from . import encoders
from . import wire_units
from ._core import quat
from . import imu_model, qmath
from .guided_step import guided_orientations, guided_step, key_turn, step_seconds
from .bvh import Bvh, BvhError, read_bvh
from .imu_model import ImuNoise
from .sinks import open_sink, udp_address

# BVH joint (CMU naming) -> H-Anim segment the sensor on it stands for.
DEFAULT_SENSORS: Dict[str, str] = {
    "Hips": "pelvis", "Chest": "l5", "lowerneck": "c4", "Head": "skull",
    "LeftShoulder": "l_upperarm", "LeftElbow": "l_forearm", "LeftWrist": "l_carpal",
    "RightShoulder": "r_upperarm", "RightElbow": "r_forearm", "RightWrist": "r_carpal",
    "LeftHip": "l_thigh", "LeftKnee": "l_calf", "LeftAnkle": "l_talus",
    "RightHip": "r_thigh", "RightKnee": "r_calf", "RightAnkle": "r_talus",
}



def shuffled_sensors(seed: int) -> Dict[str, str]:
    """DEFAULT_SENSORS in an order drawn from `seed`, as a suit put on without looking at the labels."""
    items = list(DEFAULT_SENSORS.items())
    return dict(items[k] for k in np.random.default_rng([seed, 4]).permutation(len(items)))


PROTOCOLS: Dict[str, str] = {
    "microcap": "MicroCap frames, all sensors per frame (any sink)",
    "xbus": "Xsens Xbus MTData2, one sensor: choose it with --sensor (file, serial or udp)",
    "slimevr": "a SlimeVR tracker: handshake, then rotation data (udp only)",
    "bno08x-rvc": "a BNO08x in UART-RVC mode, one sensor: choose it with --sensor (file, serial or udp)",
    "vmc": "a VMC performer: the solved pose as a Unity humanoid, OSC bundles (udp only; vmc_performer.py)"}
PRELUDE_KINDS = ("tpose", "npose", "rest")
NO_MAGNETOMETER = ("slimevr", "bno08x-rvc")  # protocols whose fusion has none: headings are own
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
    # Each sensor's world turned about its vertical by its own angle, uniform in ± this (degrees,
    # at most 180): magnetometer-free IMUs, each booting with its own heading.
    heading_spread_deg: float = 0.0
    loss: float = 0.0             # probability a wire unit (frame, message, datagram) is lost
    reorder: float = 0.0          # probability one is swapped with the next
    duplicate: float = 0.0        # probability one is sent twice
    jitter_ms: float = 0.0        # each unit leaves up to this late (uniform), overtaken if need be
    prelude: Optional[str] = None  # "npose:2", "tpose:2" or "rest:2" (see the module docstring)
    # Hold the tpose/npose of this rig (a rig name or file) instead of the BVH-made one: every
    # sensed segment points its bone the way the rig's pose does (module docstring).
    prelude_rig: Optional[str] = None
    seed: int = 0
    protocol: str = "microcap"    # microcap, xbus, slimevr or bno08x-rvc (module docstring)
    precision: str = "float32"    # xbus numbers: float32, fp1220, fp1632 or float64
    bundle: bool = False          # slimevr: one bundle per instant instead of a packet per sensor
    # Accelerometers and gyroscopes (microcap.imu_model): specific force and angular rate of each
    # strap point from the motion's smooth kinematics, with noise and bias, sent wherever the
    # protocol carries them.
    imu: bool = False
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    motion_unit_m: Optional[float] = None  # metres per BVH unit; None: guessed from the figure


def own_heading(options: SimulationOptions) -> bool:
    """True when the sensors' worlds are their own (no magnetometer to share one heading)."""
    return (bool(options.heading_spread_deg) or bool(options.drift_per_sensor)
            or options.protocol in NO_MAGNETOMETER)


def parse_prelude(text: Optional[str]) -> Tuple[str, float]:
    """("none", 0.0) for no prelude, else (kind, seconds) from "KIND[:SECONDS]"."""
    if not text:
        return "none", 0.0
    kind, _, seconds = text.partition("+")[0].partition(":")
    usage = f"prelude '{text}': expected tpose:SECONDS, npose:SECONDS or rest:SECONDS (tpose may add +STEP)"
    if kind not in PRELUDE_KINDS:
        raise SimulationError(f"{usage} (unknown pose '{kind}')")
    try:
        value = float(seconds) if seconds else 2.0
    except ValueError:
        raise SimulationError(f"{usage} ('{seconds}' is not a number)") from None
    if not (math.isfinite(value) and 0 < value <= 3600):
        raise SimulationError(f"{usage} (the seconds must be more than 0 and at most 3600)")
    return kind, value


def prelude_step(options: SimulationOptions):
    """The guided step after the prelude's pose ("tpose:2+nsquat", guided_step.py), or None."""
    name = (options.prelude or "").partition("+")[2]
    if not name:
        return None
    try:
        step = guided_step(name)
    except ValueError as e:
        raise SimulationError(f"prelude '{options.prelude}': {e}") from None
    if parse_prelude(options.prelude)[0] != "tpose" or not options.prelude_rig or options.imu:
        raise SimulationError(f"prelude '{options.prelude}': a guided step follows a tpose held "
                              f"as a rig's pose (--prelude-rig), without --imu (its accelerations "
                              f"are not simulated)")
    return step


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
    if p in ("microcap", "slimevr") and n > 256:
        raise SimulationError(f"{p} sensor ids are bytes: at most 256 sensors, got {n}")
    if p == "xbus" and n != 1:
        raise SimulationError(
            f"xbus carries one sensor, got {n}: an Xsens device sends bus id FF and MicroCap's xbus "
            f"decoder reports every message as sensor 0 (it maps no Xbus Master bus ids to "
            f"sensors), so several could not be told apart. Choose the one to simulate with "
            f"--sensor JOINT (in Python sensors={{JOINT: SEGMENT}}), e.g. --sensor Hips")
    if p == "bno08x-rvc" and n != 1:
        raise SimulationError(
            f"bno08x-rvc carries one sensor, got {n}: a UART-RVC stream is one BNO08x (its frames "
            f"have no sensor id). Choose it with --sensor JOINT, e.g. --sensor LeftKnee")
    if options.motion_unit_m is not None and not (math.isfinite(options.motion_unit_m)
                                                  and options.motion_unit_m > 0):
        raise SimulationError(f"motion unit {options.motion_unit_m}: expected metres per BVH unit, "
                              f"more than 0")
    if not (math.isfinite(options.heading_spread_deg) and 0 <= options.heading_spread_deg <= 180):
        raise SimulationError(f"heading spread {options.heading_spread_deg:g}: expected 0 to 180 "
                              f"degrees (each sensor's heading is uniform in ± the spread)")
    if not (math.isfinite(options.jitter_ms) and 0 <= options.jitter_ms <= 10000):
        raise SimulationError(f"jitter {options.jitter_ms:g} ms: expected 0 to 10000")
    if options.drift_per_sensor and not options.drift_deg_per_min:
        raise SimulationError("drift per sensor draws each sensor's rate from ± the drift: give "
                              "a drift rate too (--drift DEG_PER_MIN)")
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
            try:
                udp_address(sink)
            except ValueError as exc:
                raise SimulationError(str(exc)) from None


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
    (counter, time_s, bytes) with counter as the decoder reports it and time_s when it leaves
    (its sample's time, plus any jitter); truth as the module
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
    kind, pose_s = parse_prelude(options.prelude)
    step = prelude_step(options)  # the guided step follows the held pose, before the motion
    prelude_s = pose_s + (step_seconds(step) if step else 0.0)

    # Sample k at k / rate, from the prelude's start to the motion's last frame.
    duration = prelude_s + (motion_q.shape[0] - 1) * bvh.frame_time
    times = np.arange(int(math.floor(duration * options.rate_hz + 1e-9)) + 1) / options.rate_hz
    in_prelude = times < prelude_s - 1e-9
    truth_q = np.empty((len(times), len(cols), 4), np.float32)
    pose = None
    if kind != "none":
        if options.prelude_rig and kind != "rest":
            pose = rig_prelude_pose(bvh, kind, options.sensors, options.prelude_rig)
        else:
            pose = prelude_pose(bvh, kind, options.sensors)[cols]
    kin = unit_m = None
    if options.imu:  # the smooth motion (imu_model), its orientations as well as its accelerations
        unit_m = options.motion_unit_m or imu_model.motion_unit_m(bvh)
        held = None  # every joint's world rotation in the held pose (imu_model.kinematics)
        if pose is not None:
            rig_pose = options.prelude_rig and kind != "rest"  # unsensed joints then at rest
            held = (np.tile([0.0, 0.0, 0.0, 1.0], (len(bvh.joints), 1)) if rig_pose
                    else prelude_pose(bvh, kind, options.sensors).astype(np.float64))
            held[cols] = pose
        kin = imu_model.kinematics(bvh, cols, times, unit_m, options.loop, prelude_s, held)
        truth_q[:] = kin.rotation
    else:
        truth_q[~in_prelude] = _resample(motion_q, (times[~in_prelude] - prelude_s) / bvh.frame_time)
        if pose is not None:
            truth_q[in_prelude] = pose
        if step:
            segments = list(options.sensors.values())
            keys = [pose] + [[qmath.mul(key_turn(key, s), q) for s, q in zip(segments, rig_prelude_pose(
                bvh, key.base, options.sensors, options.prelude_rig).astype(np.float64))] for key in step.keys]
            moving = in_prelude & (times >= pose_s - 1e-9)
            truth_q[moving] = guided_orientations(np.array(keys), times[moving] - pose_s)

    n_sensors = len(cols)
    mount = _random_rotation(rng, options.mount_deg, n_sensors)  # q_SB per sensor
    heading = quat.from_axis_angle(np.float32([0, 1, 0]), np.float32(math.radians(options.heading_deg)))
    q_hw = quat.multiply(heading, ENU_TO_HANIM)  # sensor world -> H-Anim
    q_wh = quat.conjugate(q_hw)
    readings = quat.multiply(quat.multiply(np.broadcast_to(q_wh, truth_q.shape).copy(), truth_q),
                             np.broadcast_to(quat.conjugate(mount), truth_q.shape).copy())
    drift_rates = np.full(n_sensors, options.drift_deg_per_min)
    if options.drift_deg_per_min and options.drift_per_sensor:
        drift_rates = options.drift_deg_per_min * rng.uniform(-1.0, 1.0, n_sensors)
    heading0 = np.zeros(n_sensors)
    if options.heading_spread_deg:  # its own generator: the main one's draws stay as they were
        spread = options.heading_spread_deg
        heading0 = np.random.default_rng([options.seed, 1]).uniform(-spread, spread, n_sensors)
    world_heading = heading0[None, :] + times[:, None] * drift_rates[None, :] / 60
    if options.drift_deg_per_min or options.heading_spread_deg:
        angles = np.radians(world_heading).astype(np.float32)
        turn = quat.from_axis_angle(np.tile(np.float32([0, 0, 1]), angles.shape + (1,)), angles)
        readings = quat.multiply(turn, readings)  # Z(δ) on the world side
    if options.noise_deg:
        sigma = math.radians(options.noise_deg) / math.sqrt(3)
        rv = rng.normal(scale=sigma, size=readings.shape[:-1] + (3,)).astype(np.float32)
        angle = np.linalg.norm(rv, axis=-1)
        noise = quat.from_axis_angle(np.where(angle[..., None] > 0, rv, [1, 0, 0]).astype(np.float32),
                                     angle.astype(np.float32))
        readings = quat.multiply(readings, noise)

    imu_truth, accel, rate = {}, None, None
    if kin is not None:
        imu_truth = _imu_truth(bvh, cols, kin, truth_q, mount, drift_rates, unit_m, options)
        accel, rate = imu_truth["sensor_acceleration"], imu_truth["sensor_angular_rate"]
    elif options.protocol == "bno08x-rvc":  # its frames always carry acceleration: gravity, still
        accel = imu_model.sensor_frame(truth_q, mount, np.broadcast_to(imu_model.UP * imu_model.GRAVITY,
                                                                       truth_q.shape[:-1] + (3,)))

    ids = np.arange(n_sensors, dtype=np.uint32)
    wire = wire_units.encode_units(options.protocol, times, ids, readings, accel, rate,
                                   own_heading(options), options.precision, options.bundle)
    units, counters, device_time = wire.units, wire.counters, wire.device_time_s
    sent, lost, lost_samples = [], [], []
    k = 0
    while k < len(units):
        if rng.random() < options.loss:
            lost.append(units[k][0])
            lost_samples += [(wire.carried[k][0], c) for c in wire.carried[k][1]]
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
    if options.jitter_ms:  # late units: each leaves up to jitter_ms after its sample, in that order
        delay = np.random.default_rng([options.seed, 3]).uniform(0, options.jitter_ms / 1e3, len(sent))
        leave = np.array([u[1] for u in sent]) + delay
        sent = [(sent[i][0], float(leave[i]), sent[i][2]) for i in np.argsort(leave, kind="stable")]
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
        "lost_samples": np.array(lost_samples, dtype=np.int64).reshape(-1, 2),
        "jitter_ms": options.jitter_ms,
        "drift_deg_per_min": options.drift_deg_per_min, "noise_deg": options.noise_deg,
        "drift_rates_deg_per_min": drift_rates,
        "world_heading_deg": world_heading, "heading_spread_deg": options.heading_spread_deg,
        "world_heading_offset_deg": heading0, "own_heading": own_heading(options),
        "prelude_kind": kind, "prelude_seconds": prelude_s, "guided_step": step.name if step else "",
        "prelude_samples": int(np.count_nonzero(in_prelude)),
        "prelude_definition": PRELUDE_DEFINITIONS[kind] + (
            f" (held as rig {options.prelude_rig}'s pose: each sensed segment's bone turned onto "
            f"the rig pose's bone direction)" if options.prelude_rig and kind in ("tpose", "npose") else ""),
        "prelude_rig": options.prelude_rig or "",
    }
    if pose is not None:
        truth["prelude_orientation"] = pose
    truth.update(imu_truth)
    return sent, truth


def _imu_truth(bvh, cols, kin, segment_q, mount, drift_rates, unit_m, options) -> dict:
    """The IMU part of the truth (module docstring), sensors' readings included."""
    rng = np.random.default_rng([options.seed, 2])  # its own: the main generator's draws stay
    strap, fraction = imu_model.strap_points(bvh, cols, unit_m, rng)
    strap_position, strap_acceleration = imu_model.strap_motion(kin, strap)
    q_hb = np.asarray(segment_q, np.float64)
    force = imu_model.sensor_frame(q_hb, mount, strap_acceleration + imu_model.UP * imu_model.GRAVITY)
    omega = imu_model.sensor_frame(q_hb, mount, kin.angular_velocity)
    out = {"imu": True, "motion_unit_m": unit_m, "strap_point": strap, "strap_fraction": fraction,
           "segment_position": kin.position.astype(np.float32),
           "strap_position": strap_position.astype(np.float32),
           "specific_force": force.astype(np.float32), "angular_velocity": omega.astype(np.float32),
           "prelude_blend_seconds": imu_model.PRELUDE_BLEND_S if options.prelude else 0.0,
           "loop_turn_seconds": imu_model.LOOP_TURN_S if options.loop > 1 else 0.0}
    out.update(imu_model.add_noise(force, omega, options.rate_hz, drift_rates, options.imu_noise, rng))
    return out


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
    send, close, report = open_sink(sink, options.protocol, options.seed, len(options.sensors),
                                    progress, handshake_timeout_s)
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


def simulate_to_take(motion_path, options: SimulationOptions, take_path: str) -> dict:
    """Simulates, decodes what went on the wire as a receiver would (so the wire's rounding, the
    losses and the reordering all apply) and records it into a new take, with each sensor's
    segment assigned from the ground truth, as a recording from this suit would be assigned.
    Returns the ground truth. The sample clock is the device's time (arrival_ns = device time)."""
    from .take import TakeWriter

    if options.protocol == "slimevr":
        raise SimulationError("simulate_to_take decodes a byte stream; slimevr is a UDP "
                              "datagram protocol (use microcap, xbus or bno08x-rvc)")
    bvh, label = _motion_bvh(motion_path)
    units, truth = simulate(bvh, options)
    decoder = _core.Decoder(options.protocol)
    samples = decoder.feed(b"".join(unit[2] for unit in units))
    # The receiver's clock: the device's own time of each sample (no network delay here),
    # unwrapped where the device clock comes round, since a recording clock never does.
    device = np.asarray(samples["device_time_s"], np.float64).copy()
    counter = samples["counter"].astype(np.int64)
    if options.protocol == "bno08x-rvc" and len(counter):  # no device clock: the frame index,
        steps = (np.diff(counter) + 128) % 256 - 128     # unwrapped the nearest way round
        device = (counter[0] + np.concatenate([[0], np.cumsum(steps)])) / options.rate_hz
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
