# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH files, read and written: the simulator's input and `microcap convert`'s output.

    bvh = read_bvh("131_01.bvh")           # joints, channels, OFFSETs and the motion (F, channels)
    world = bvh.world_rotations()          # (F, J, 4) joint world rotations, file's frame
    write_bvh(motion, "take.bvh")          # a Motion (motion.py): Y-up like H-Anim, metres

Reading takes the file's channels in file order (intrinsic rotations, as BVH readers apply them);
writing puts every joint's local rotation in "Zrotation Xrotation Yrotation" channels with
continuous Euler angles (euler_zxy). A file that cannot be read raises BvhError naming the file
and what is wrong; a motion that cannot be written raises MotionError.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional

import numpy as np

from . import qmath
from ._core import euler_zxy as _euler_zxy
from ._core import quat
from .motion import TABLE_BUFFER_BYTES, Motion, MotionError, uniform_step, write_table

__all__ = ["Bvh", "BvhError", "read_bvh", "write_bvh", "euler_zxy", "euler_zxy_reference",
           "BVH_ROTATION_CHANNELS"]


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""


# ----------------------------------------------------------------------------------------------
# Reading


@dataclass
class Bvh:
    """A BVH file's hierarchy and motion, as read_bvh reads it (End Sites folded into end_sites)."""
    joints: List[str]
    parents: List[int]
    channels: List[List[str]]
    frame_time: float
    motion: np.ndarray  # (F, total channels)
    offsets: Optional[np.ndarray] = None  # (J, 3): each joint's rest OFFSET from its parent
    end_sites: Dict[int, np.ndarray] = field(default_factory=dict)  # joint -> its End Site OFFSET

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

    def children(self, j: int) -> List[int]:
        return [k for k, p in enumerate(self.parents) if p == j]

    def descendants(self, j: int) -> List[int]:
        out, todo = [], [j]
        while todo:
            k = todo.pop()
            out.append(k)
            todo += self.children(k)
        return sorted(out)

    def bone_vector(self, j: int) -> np.ndarray:
        """The rest vector from joint j along its segment: the OFFSET of its first child joint (in
        file order), or of its End Site; where that OFFSET is zero (a joint at the same place,
        like CMU's lhand), the first non-zero OFFSET further down that first-child line. Zero if
        there is none."""
        node = j
        while True:
            kids = self.children(node)
            if kids:
                node = kids[0]
                v = self.offsets[node]
            elif node in self.end_sites:
                v = self.end_sites[node]
                node = None
            else:
                return np.zeros(3)
            if np.linalg.norm(v) > 1e-9:
                return np.asarray(v, np.float64)
            if node is None:
                return np.zeros(3)


def read_bvh(path: str) -> Bvh:
    try:
        text = open(path).read()
    except OSError as exc:
        raise BvhError(f"{path}: {exc.strerror}") from exc
    tokens = text.split()
    joints, parents, channels, offsets, stack = [], [], [], [], []
    i = 0
    try:
        if not tokens or tokens[0] != "HIERARCHY":
            raise BvhError(f"{path}: not a BVH file (it does not start with HIERARCHY)")
        i = 1
        while tokens[i] != "MOTION":
            t = tokens[i]
            if t in ("ROOT", "JOINT"):
                joints.append(tokens[i + 1])
                parents.append(stack[-1] if stack else -1)
                channels.append([])
                offsets.append([0.0, 0.0, 0.0])
                i += 2
            elif t == "End":
                joints.append(None)  # end sites have no channels; kept to balance braces
                parents.append(stack[-1])
                channels.append([])
                offsets.append([0.0, 0.0, 0.0])
                i += 2
            elif t == "{":
                stack.append(len(joints) - 1)
                i += 1
            elif t == "}":
                stack.pop()
                i += 1
            elif t == "OFFSET":
                offsets[stack[-1]] = [float(v) for v in tokens[i + 1:i + 4]]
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
    end_sites = {remap[parents[k]]: np.array(offsets[k]) for k, name in enumerate(joints)
                 if name is None and parents[k] in remap}
    return Bvh(joints=[joints[k] for k in keep],
               parents=[remap.get(parents[k], -1) for k in keep],
               channels=[channels[k] for k in keep], frame_time=frame_time,
               motion=values[:frames * width].reshape(frames, width),
               offsets=np.array([offsets[k] for k in keep], np.float64).reshape(-1, 3),
               end_sites=end_sites)


# ----------------------------------------------------------------------------------------------
# Writing

BVH_ROTATION_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


def euler_zxy(q: np.ndarray, progress: Optional[Callable[[int, int], None]] = None) -> np.ndarray:
    """Angles (F, J, 3) in radians, columns (z, x, y), with R = Rz(z) Rx(x) Ry(y) for each
    quaternion of q (F, J, 4) (float32 x y z w), kept continuous along axis 0 (frames): the
    native EulerZxyJob (native/src/body/euler.cpp), the same rules as euler_zxy_reference below.
    progress(F, F) is called once when done."""
    q = np.asarray(q)
    if q.ndim != 3 or q.shape[-1] != 4:
        raise ValueError(f"euler_zxy: expected quaternions (frames, joints, 4), got shape {q.shape}")
    out = _euler_zxy(np.ascontiguousarray(q, np.float32))
    if progress:
        progress(q.shape[0], q.shape[0])
    return out


def euler_zxy_reference(q: np.ndarray, progress: Optional[Callable[[int, int], None]] = None) -> np.ndarray:
    """euler_zxy in numpy, one frame at a time over all joints (the tests' reference):
    angles (F, J, 3) in radians, columns (z, x, y), with R = Rz(z) Rx(x) Ry(y) for each
    quaternion of q (F, J, 4), kept continuous along axis 0 (frames).

    R = Rz Rx Ry is the *intrinsic* sequence Z, then the new X, then the new Y (equivalently the
    extrinsic sequence Y, X, Z about the parent's fixed axes): the matrix product of the channel
    rotations in the order "Zrotation Xrotation Yrotation" is written, which is how BVH readers
    apply a joint's channels (Blender's importer builds Euler(..., 'YXZ') for this order, i.e.
    Rz Rx Ry; read_bvh multiplies them in file order).

    Continuity: every rotation has two Euler triples, (z, x, y) and (z + pi, pi - x, y + pi), each
    up to multiples of 2 pi. Frame 0 takes the one with x in [-90, 90] degrees and z, y in
    (-180, 180]; every later frame takes the triple, shifted by whole turns, nearest to the
    previous frame's. So angles grow past +-180 degrees instead of jumping by 360. At gimbal lock
    (x = +-90 degrees) only z + y or z - y is defined; y keeps its previous value there.
    """
    q = np.asarray(q)
    F, J = q.shape[0], q.shape[1]
    out = np.empty((F, J, 3))
    two_pi = 2.0 * math.pi
    prev = None
    chunk = 2048
    for start in range(0, F, chunk):
        m = qmath.to_matrix(q[start:start + chunk])
        sx = np.clip(m[..., 2, 1], -1.0, 1.0)
        x = np.arcsin(sx)
        cx = np.sqrt(np.maximum(0.0, 1.0 - sx * sx))
        z = np.arctan2(-m[..., 0, 1], m[..., 1, 1])
        y = np.arctan2(-m[..., 2, 0], m[..., 2, 2])
        gimbal = cx < 1e-6
        # At x = +90: row 0 is [cos(z + y), 0, sin(z + y)]; at x = -90: [cos(z - y), 0, -sin(z - y)].
        combo = np.where(sx > 0, np.arctan2(m[..., 0, 2], m[..., 0, 0]),
                         np.arctan2(-m[..., 0, 2], m[..., 0, 0]))
        for i in range(m.shape[0]):
            zi, xi, yi, gi = z[i], x[i], y[i], gimbal[i]
            if gi.any():
                y_keep = prev[:, 2] if prev is not None else np.zeros(J)
                yi = np.where(gi, y_keep, yi)
                zi = np.where(gi, np.where(sx[i] > 0, combo[i] - yi, combo[i] + yi), zi)
            a = np.stack([zi, xi, yi], axis=-1)
            if prev is None:
                chosen = a
            else:
                b = np.stack([zi + math.pi, math.pi - xi, yi + math.pi], axis=-1)
                a = a + two_pi * np.round((prev - a) / two_pi)
                b = b + two_pi * np.round((prev - b) / two_pi)
                use_b = np.abs(b - prev).sum(-1) < np.abs(a - prev).sum(-1)
                chosen = np.where(use_b[:, None], b, a)
            out[start + i] = chosen
            prev = chosen
        if progress:
            progress(min(start + chunk, F), F)
    return out


def _end_site(motion: Motion, j: int) -> np.ndarray:
    """The End Site OFFSET of a joint without children: its farthest site (a fingertip, the
    forefoot tip, the skull vertex), else 5 cm on along its parent's segment direction."""
    rest = np.asarray(motion.rest_positions, np.float64)
    own = [np.asarray(p, np.float64) - rest[j] for _, jj, p in motion.sites if jj == j]
    own = [v for v in own if np.linalg.norm(v) > 1e-6]
    if own:
        return max(own, key=np.linalg.norm)
    p = motion.parents[j]
    d = rest[j] - rest[p] if p >= 0 else np.array([0.0, 1.0, 0.0])
    n = np.linalg.norm(d)
    return 0.05 * (d / n if n > 1e-9 else np.array([0.0, 1.0, 0.0]))


def write_bvh(motion: Motion, path, progress: Optional[Callable[[int, int], None]] = None, *,
              length_scale: float = 1.0, frame_time: Optional[float] = None) -> int:
    """Writes the motion as BVH; returns the number of frames written.

    - Skeleton: the motion's own H-Anim joints and names. ROOT is the root joint with 6 channels
      "Xposition Yposition Zposition Zrotation Xrotation Yrotation"; every other joint has the 3
      rotation channels "Zrotation Xrotation Yrotation". OFFSETs are rest_positions(j) -
      rest_positions(parent); a joint without children gets an End Site at its farthest site (or
      5 cm along its segment). Joints are written depth first, children in index order.
    - Frame: BVH is Y-up like H-Anim and H-Anim has no rest rotations, so no frame change is
      written: the file's axes are H-Anim's (+Y up, +Z forward, +X the figure's left), and the
      rotation channels of a joint are its local rotation exactly. Blender's importer with its
      default axes (forward -Z, up Y) turns it into Blender's Z-up frame, the same +90 degrees
      about X as docs/conventions.md.
    - Unit: METRES (length_scale=1), so Blender's importer needs its default scale 1.0 and the
      armature comes in at real size. Tools that expect centimetres (MotionBuilder, most game
      engines) want length_scale=100 here, or their own import scale.
    - Root position: the ROOT's OFFSET is 0 0 0 and its position channels hold the root's absolute
      position, C_root + T. Readers disagree on whether root position channels add to the ROOT
      OFFSET (three.js) or replace it (Blender, MotionBuilder); with a zero OFFSET both give the
      same place. (Cost: Blender's rest armature stands with the root at the origin.)
    - Rotations: degrees, R_local = Rz(z) Rx(x) Ry(y), i.e. intrinsic Z-X'-Y'' in the channel
      order written, the matrix product of the channels in file order, which is how BVH readers
      apply them (see euler_zxy). Angles stay continuous from frame to frame (no 360 degree
      jumps; they may exceed +-180).
    - Frame Time: the times' uniform step (0.1 % tolerance); non-uniform times are a MotionError
      (resample first). A single frame needs frame_time (seconds), else 1/30 s is written.
      frame_time, when given, is used and must agree with uniform times.
    - progress(frames_done, frames_total) is called as the angles are computed and as the frames
      are written, and once at the end with (F, F).
    """
    motion.validate()
    F, J = motion.frame_count, motion.joint_count
    if F == 0:
        raise MotionError("write_bvh: the motion has no frames")
    if not (math.isfinite(length_scale) and length_scale > 0):
        raise MotionError(f"write_bvh: length_scale must be a positive number, got {length_scale!r}")
    for n in motion.joint_names:
        if any(c.isspace() for c in n) or n in ("{", "}"):
            raise MotionError(f"write_bvh: joint name {n!r} cannot be written in BVH (it holds white space)")
    times = np.asarray(motion.times, np.float64)
    if F >= 2:
        step = uniform_step(times)
        if frame_time is not None and abs(frame_time - step) > max(1e-3 * step, 1e-6):
            raise MotionError(f"write_bvh: frame_time {frame_time} s disagrees with the times' step {step:.6g} s")
    else:
        step = 1.0 / 30.0 if frame_time is None else float(frame_time)
    if not step > 0:
        raise MotionError(f"write_bvh: frame_time must be positive, got {step!r}")

    # Depth-first order (BVH nests children inside their parent); channels follow it.
    order: List[int] = []
    todo = [0]
    kids = [motion.children(j) for j in range(J)]
    while todo:
        j = todo.pop()
        order.append(j)
        todo.extend(reversed(kids[j]))

    rest = np.asarray(motion.rest_positions, np.float64) * length_scale
    lines = ["HIERARCHY"]

    def fmt(v):
        return " ".join(f"{float(c):.6f}" for c in v)

    def emit(j, depth):
        pad = "\t" * depth
        if j == 0:
            lines.append(f"ROOT {motion.joint_names[j]}")
            lines.append("{")
            lines.append(f"\tOFFSET {fmt((0.0, 0.0, 0.0))}")
            lines.append("\tCHANNELS 6 Xposition Yposition Zposition " + " ".join(BVH_ROTATION_CHANNELS))
        else:
            lines.append(f"{pad}JOINT {motion.joint_names[j]}")
            lines.append(pad + "{")
            lines.append(f"{pad}\tOFFSET {fmt(rest[j] - rest[motion.parents[j]])}")
            lines.append(f"{pad}\tCHANNELS 3 " + " ".join(BVH_ROTATION_CHANNELS))
        for k in kids[j]:
            emit(k, depth + 1)
        if not kids[j]:
            lines.append(f"{pad}\tEnd Site")
            lines.append(pad + "\t{")
            lines.append(f"{pad}\t\tOFFSET {fmt(_end_site(motion, j) * length_scale)}")
            lines.append(pad + "\t}")
        lines.append(pad + "}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {F}", f"Frame Time: {step:.9g}"]

    # Progress counts frames: half for the angles, half for writing them.
    done = [0, 0]

    def report():
        if progress:
            progress((done[0] + done[1]) // 2, F)

    def angles_progress(n, _):
        done[0] = n
        report()

    angles = np.degrees(euler_zxy(motion.local_rotations[:, order], angles_progress))  # (F, J, 3)
    root_pos = np.asarray(motion.world_positions[:, 0], np.float64) * length_scale
    data = np.concatenate([root_pos, angles.reshape(F, 3 * J)], axis=1)
    path = os.fspath(path)
    header = ("\n".join(lines) + "\n").encode("ascii")
    try:
        f = open(path, "wb")
    except OSError as exc:
        raise MotionError(f"{path}: cannot be written ({exc.strerror})") from None
    columns = ["f6"] * data.shape[1]  # "%.6f" each, as numpy.savetxt wrote them (write_table)
    buffer = bytearray(TABLE_BUFFER_BYTES)
    with f:
        f.write(header)
        chunk = 1024
        for start in range(0, F, chunk):
            write_table(f, data[start:start + chunk], columns, buffer=buffer)
            done[1] = min(start + chunk, F)
            report()
    return F
