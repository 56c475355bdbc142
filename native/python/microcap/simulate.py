# SPDX-License-Identifier: GPL-3.0-or-later
"""The simulator: a real recorded motion (BVH) turned into the sensor streams a suit would send.

For each chosen segment a virtual IMU is strapped on with a mounting offset; its reading is
composed as docs/conventions.md says, inverted: q_WS = q_HW* q_HB q_SB*, where q_HB is the
segment's orientation from the motion, q_SB the mounting offset and q_HW the sensor world's
alignment (Z-up east-north-up turned to H-Anim's Y-up, plus a heading offset). Drift turns the
sensor world about its vertical over time; noise is a small random rotation per sample. Frames
are then lost, reordered and duplicated on the way, as configured. The ground truth (segment
orientations at each sample, offsets, what was lost) is written beside the output.
"""
from __future__ import annotations

import math
import re
import os
import socket
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

from . import _core
from . import quat

# BVH joint (CMU naming) -> H-Anim segment the sensor on it stands for.
DEFAULT_SENSORS: Dict[str, str] = {
    "Hips": "pelvis", "Chest": "l5", "Head": "skull",
    "LeftShoulder": "l_upperarm", "LeftElbow": "l_forearm", "LeftWrist": "l_carpal",
    "RightShoulder": "r_upperarm", "RightElbow": "r_forearm", "RightWrist": "r_carpal",
    "LeftHip": "l_thigh", "LeftKnee": "l_calf", "LeftAnkle": "l_talus",
    "RightHip": "r_thigh", "RightKnee": "r_calf", "RightAnkle": "r_talus",
}

# East-north-up (a sensor's world) to H-Anim (X = west, Y = up, Z = north): columns are the
# images of east, north and up.
ENU_TO_HANIM = quat.from_matrix(np.array([[-1, 0, 0], [0, 0, 1], [0, 1, 0]], np.float32))


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""


@dataclass
class Bvh:
    joints: List[str]
    parents: List[int]
    channels: List[List[str]]
    frame_time: float
    motion: np.ndarray  # (F, total channels)

    def local_rotations(self) -> np.ndarray:
        """(F, J, 4) x y z w: each joint's rotation from its channels, applied in file order
        (intrinsic, so Zrotation Yrotation Xrotation is Rz Ry Rx)."""
        frames = self.motion.shape[0]
        out = np.tile(np.float32([0, 0, 0, 1]), (frames, len(self.joints), 1))
        col = 0
        axes = {"Xrotation": [1, 0, 0], "Yrotation": [0, 1, 0], "Zrotation": [0, 0, 1]}
        for j, chans in enumerate(self.channels):
            for c in chans:
                if c in axes:
                    r = quat.from_axis_angle(np.tile(np.float32(axes[c]), (frames, 1)),
                                             np.radians(self.motion[:, col]).astype(np.float32))
                    out[:, j] = quat.multiply(out[:, j], r)
                col += 1
        return out

    def world_rotations(self) -> np.ndarray:
        local = self.local_rotations()
        world = np.empty_like(local)
        for j, p in enumerate(self.parents):
            world[:, j] = local[:, j] if p < 0 else quat.multiply(world[:, p], local[:, j])
        return world


def read_bvh(path: str) -> Bvh:
    try:
        text = open(path).read()
    except OSError as exc:
        raise BvhError(f"{path}: {exc.strerror}") from exc
    tokens = text.split()
    joints, parents, channels, stack = [], [], [], []
    i = 0
    try:
        if tokens[0] != "HIERARCHY":
            raise BvhError(f"{path}: not a BVH file (it does not start with HIERARCHY)")
        i = 1
        while tokens[i] != "MOTION":
            t = tokens[i]
            if t in ("ROOT", "JOINT"):
                joints.append(tokens[i + 1])
                parents.append(stack[-1] if stack else -1)
                channels.append([])
                i += 2
            elif t == "End":
                joints.append(None)  # end sites have no channels; kept to balance braces
                parents.append(stack[-1])
                channels.append([])
                i += 2
            elif t == "{":
                stack.append(len(joints) - 1)
                i += 1
            elif t == "}":
                stack.pop()
                i += 1
            elif t == "OFFSET":
                i += 4
            elif t == "CHANNELS":
                n = int(tokens[i + 1])
                channels[-1] = tokens[i + 2:i + 2 + n]
                i += 2 + n
            else:
                raise BvhError(f"{path}: unexpected '{t}' in the hierarchy")
        # "Frames: N" and "Frame Time: T", however they are spaced.
        header = re.match(r"\s*MOTION\s+Frames:\s*(\S+)\s+Frame\s+Time:\s*(\S+)",
                          text[text.index("MOTION"):])
        if not header:
            raise BvhError(f"{path}: expected 'Frames: N' and 'Frame Time: T' after MOTION")
        frames = int(header.group(1))
        frame_time = float(header.group(2))
        values = np.array(text[text.index("MOTION") + header.end():].split(), dtype=np.float64)
        if frames < 1 or not frame_time > 0:
            raise BvhError(f"{path}: needs at least one frame and a positive frame time, got "
                           f"{frames} frames of {frame_time} s")
    except (IndexError, ValueError) as exc:
        if isinstance(exc, BvhError):
            raise
        raise BvhError(f"{path}: malformed BVH ({exc})") from exc
    width = sum(len(c) for c in channels)
    if width == 0 or values.size < frames * width:
        raise BvhError(f"{path}: {frames} frames of {width} channels need {frames * width} "
                       f"numbers, the file has {values.size}")
    keep = [k for k, name in enumerate(joints) if name is not None]
    remap = {old: new for new, old in enumerate(keep)}
    return Bvh(joints=[joints[k] for k in keep],
               parents=[remap.get(parents[k], -1) for k in keep],
               channels=[channels[k] for k in keep], frame_time=frame_time,
               motion=values[:frames * width].reshape(frames, width))


@dataclass
class SimulationOptions:
    rate_hz: float = 100.0
    sensors: Dict[str, str] = field(default_factory=lambda: dict(DEFAULT_SENSORS))
    mount_deg: float = 20.0       # size of each random mounting offset
    noise_deg: float = 0.0        # RMS of the per-sample orientation noise
    drift_deg_per_min: float = 0.0
    heading_deg: float = 0.0      # the sensor world's heading against H-Anim's
    loss: float = 0.0             # probability a frame is lost
    reorder: float = 0.0          # probability a frame is swapped with the next
    duplicate: float = 0.0        # probability a frame is sent twice
    prelude: Optional[str] = None  # "tpose:2": hold the BVH rest pose (CMU: a T-pose) for 2 s
    seed: int = 0


def _random_rotation(rng, angle_deg, n):
    axes = rng.normal(size=(n, 3)).astype(np.float32)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return quat.from_axis_angle(axes, np.float32(math.radians(angle_deg)))


def simulate(motion_path: str, options: SimulationOptions):
    """Returns (frames: list of (counter, time_s, bytes)), the ground truth dict, in send order."""
    bvh = read_bvh(motion_path)
    missing = [j for j in options.sensors if j not in bvh.joints]
    if missing:
        raise BvhError(f"{motion_path}: no joint {', '.join(missing)} for a sensor "
                       f"(joints: {', '.join(bvh.joints)})")
    if len(options.sensors) > 24:
        raise ValueError(f"at most 24 sensors fit a frame, got {len(options.sensors)}")
    rng = np.random.default_rng(options.seed)
    world = bvh.world_rotations()
    cols = [bvh.joints.index(j) for j in options.sensors]
    segment_q = world[:, cols]  # (F, S, 4)
    if options.prelude:
        kind, _, seconds = options.prelude.partition(":")
        if kind != "tpose":
            raise ValueError(f"prelude '{kind}': only tpose (the BVH rest pose) is supported")
        hold = int(round(float(seconds or 2) / bvh.frame_time))
        rest = np.tile(np.float32([0, 0, 0, 1]), (hold, len(cols), 1))
        segment_q = np.concatenate([rest, segment_q])
    frames_in = segment_q.shape[0]
    duration = (frames_in - 1) * bvh.frame_time
    times = np.arange(0.0, duration + 1e-9, 1.0 / options.rate_hz)
    # Resample: normalised lerp between neighbouring motion frames (motion is 120 Hz or more).
    f = times / bvh.frame_time
    i0 = np.minimum(f.astype(int), frames_in - 1)
    i1 = np.minimum(i0 + 1, frames_in - 1)
    a = (f - i0).astype(np.float32)[:, None, None]
    q0, q1 = segment_q[i0], segment_q[i1]
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    truth_q = (1 - a) * q0 + a * q1
    truth_q /= np.linalg.norm(truth_q, axis=-1, keepdims=True)

    n_sensors = len(cols)
    mount = _random_rotation(rng, options.mount_deg, n_sensors)  # q_SB per sensor
    heading = quat.from_axis_angle(np.float32([0, 1, 0]), np.float32(math.radians(options.heading_deg)))
    q_hw = quat.multiply(heading, ENU_TO_HANIM)  # sensor world -> H-Anim
    q_wh = quat.conjugate(q_hw)
    readings = quat.multiply(quat.multiply(np.broadcast_to(q_wh, truth_q.shape).copy(), truth_q),
                             np.broadcast_to(quat.conjugate(mount), truth_q.shape).copy())
    if options.drift_deg_per_min:
        drift = quat.from_axis_angle(np.tile(np.float32([0, 0, 1]), (len(times), 1)),
                                     np.radians(options.drift_deg_per_min * times / 60).astype(np.float32))
        readings = quat.multiply(np.repeat(drift[:, None], n_sensors, axis=1), readings)
    if options.noise_deg:
        sigma = math.radians(options.noise_deg) / math.sqrt(3)
        rv = rng.normal(scale=sigma, size=readings.shape[:-1] + (3,)).astype(np.float32)
        angle = np.linalg.norm(rv, axis=-1)
        noise = quat.from_axis_angle(np.where(angle[..., None] > 0, rv, [1, 0, 0]).astype(np.float32),
                                     angle.astype(np.float32))
        readings = quat.multiply(readings, noise)

    ids = np.arange(n_sensors, dtype=np.uint32)
    packets = [(k, float(t), _core.encode_microcap_frame(k & 0xFFFF, int(round(t * 1e6)), ids, readings[k]))
               for k, t in enumerate(times)]
    sent, lost = [], []
    k = 0
    while k < len(packets):
        if rng.random() < options.loss:
            lost.append(packets[k][0])
            k += 1
            continue
        if k + 1 < len(packets) and rng.random() < options.reorder:
            sent += [packets[k + 1], packets[k]]
            k += 2
            continue
        sent.append(packets[k])
        if rng.random() < options.duplicate:
            sent.append(packets[k])
        k += 1
    truth = {
        "time_s": times, "segments": np.array(list(options.sensors.values())),
        "joints": np.array(list(options.sensors)), "sensor_ids": ids,
        "segment_orientation": truth_q.astype(np.float32), "mounting_offset": mount,
        "world_to_hanim": q_hw, "lost_counters": np.array(lost, dtype=np.int64),
        "drift_deg_per_min": options.drift_deg_per_min, "noise_deg": options.noise_deg,
    }
    return sent, truth


def run(motion_path: str, sink: str, options: SimulationOptions, realtime: bool = True,
        truth_path: Optional[str] = None, progress=None) -> dict:
    """Simulates and sends to `sink` (udp://HOST:PORT, file://PATH, or "serial", which makes a
    pseudo-terminal and reports its path through progress). Returns a summary; writes the ground
    truth to truth_path (default: beside a file sink, else microcap-simulation-truth.npz)."""
    packets, truth = simulate(motion_path, options)
    if truth_path is None:
        truth_path = (sink[len("file://"):] + ".truth.npz") if sink.startswith("file://") \
            else "microcap-simulation-truth.npz"
    np.savez(truth_path, **truth)
    send, close = _open_sink(sink, progress)
    start = time.monotonic()
    try:
        for counter, t, frame in packets:
            if realtime:
                delay = start + t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            send(frame)
    finally:
        close()
    return {"frames_sent": len(packets), "frames_lost": len(truth["lost_counters"]),
            "sensors": len(truth["sensor_ids"]), "truth": truth_path}


def _open_sink(sink: str, progress):
    if sink.startswith("udp://"):
        host, _, port = sink[len("udp://"):].rpartition(":")
        address = (host or "127.0.0.1", int(port))
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        return (lambda b: s.sendto(b, address)), s.close
    if sink.startswith("file://"):
        f = open(sink[len("file://"):], "wb")
        return f.write, f.close
    if sink == "serial":
        master, slave = os.openpty()
        name = os.ttyname(slave)
        if progress:
            progress(f"serial: streaming on {name} (open serial://{name}?protocol=microcap)")
        return (lambda b: os.write(master, b)), (lambda: (os.close(master), os.close(slave)))
    raise ValueError(f"sink '{sink}': expected udp://HOST:PORT, file://PATH or serial")
