# SPDX-License-Identifier: GPL-3.0-or-later
"""A solved motion and its output formats: the output side of `microcap convert`.

  Motion                       the solved H-Anim skeleton and its motion (local and world arrays)
  Motion.from_local(...)       fills the world arrays from local rotations with forward kinematics
  Motion.resample(fps)         the motion at another frame rate (the add-on's bake and point cache)
  write_csv(motion, path)      frame,time_s,joint,qw,qx,qy,qz,px,py,pz (world, H-Anim frame)
  write_table(file, values...) rows of numbers as printf-exact text (native; CSV and BVH use it)

  (BVH is bvh.write_bvh; an MVNX file's own solved segments are importers.mvnx.motion_from_mvnx.)

Conventions are docs/conventions.md: quaternions (x, y, z, w) in numpy, Hamilton products,
active rotations; positions in metres in the H-Anim frame (+Y up, +Z forward, +X the figure's
left); a joint's local rotation is relative to its parent in the rest frame, so

    R_world(i) = R_world(parent) * R_local(i)
    P_world(i) = P_world(parent) + R_world(parent) (C_i - C_parent),  P_world(root) = C_root + T

Every problem with a motion or an input file raises MotionError (a ValueError) whose message names
the field, frame, joint or file.
"""
from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np

from . import qmath
from ._core import format_table_into as _format_table_into
from ._core import forward_kinematics as _forward_kinematics
from ._core import quat as _quat

__all__ = ["Motion", "MotionError", "frame_times", "uniform_step", "write_csv", "CSV_HEADER",
           "format_table", "write_table"]


class MotionError(ValueError):
    """A motion that is malformed or cannot be written, or an input that cannot be read."""


Site = Tuple[str, int, np.ndarray]  # (site name, joint index, rest position (3,))

_UNIT_TOLERANCE = 1e-3  # as the forward-kinematics job (docs/conventions.md)


# ----------------------------------------------------------------------------------------------
# Motion


@dataclass(eq=False)
class Motion:
    """The solved H-Anim skeleton and its motion over F frames of J joints.

    joint_names       [J] H-Anim joint names, parents before children
    parents           (J,) int32, -1 for the root (index 0)
    rest_positions    (J, 3) float32, rest joint centres, metres, H-Anim frame
    times             (F,) float64 seconds, strictly increasing
    local_rotations   (F, J, 4) float32 x y z w: each joint's rotation relative to its parent in
                      the rest frame (what microcap.forward_kinematics takes)
    root_translations (F, 3) float32: the root's displacement from its rest position
    world_rotations   (F, J, 4) float32 x y z w, world_positions (F, J, 3) float32 metres
    sites             [(site name, joint index, rest position (3,))], optional landmarks
    flags             (F,) uint32 per-frame solver flags (solver.SolveFlags), optional
    skeleton          the microcap.Skeleton it moves (from_local sets it), optional: resample
                      places new frames' joints with it

    Arrays are converted to these dtypes on construction; shapes and values are checked by
    validate(), which the writers call first.
    """

    joint_names: List[str]
    parents: np.ndarray
    rest_positions: np.ndarray
    times: np.ndarray
    local_rotations: np.ndarray
    root_translations: np.ndarray
    world_rotations: np.ndarray
    world_positions: np.ndarray
    sites: List[Site] = field(default_factory=list)
    flags: Optional[np.ndarray] = None
    skeleton: object = field(default=None, repr=False)

    _DTYPES = {"parents": np.int32, "rest_positions": np.float32, "times": np.float64,
               "local_rotations": np.float32, "root_translations": np.float32,
               "world_rotations": np.float32, "world_positions": np.float32, "flags": np.uint32}

    def __post_init__(self):
        self.joint_names = list(self.joint_names)
        for name, dtype in self._DTYPES.items():
            value = getattr(self, name)
            if value is None:
                continue
            try:
                setattr(self, name, np.asarray(value, dtype))
            except (TypeError, ValueError):
                pass  # ragged or not numeric: validate() names it
        self.sites = [tuple(s) for s in (self.sites or [])]

    @property
    def frame_count(self) -> int:
        return int(np.shape(self.times)[0]) if np.ndim(self.times) == 1 else 0

    @property
    def joint_count(self) -> int:
        return len(self.joint_names)

    @property
    def frame_rate(self) -> Optional[float]:
        """Frames per second when the times are uniform, else None."""
        try:
            return 1.0 / uniform_step(np.asarray(self.times, np.float64))
        except MotionError:
            return None

    def validate(self) -> "Motion":
        """Checks every field; raises MotionError naming the first problem ("Motion.times:
        expected shape (4,), got (5,)"). Returns self."""
        names = self.joint_names
        if not names:
            raise MotionError("Motion.joint_names: expected at least 1 joint, got 0")
        for j, n in enumerate(names):
            if not isinstance(n, str) or not n:
                raise MotionError(f"Motion.joint_names[{j}]: expected a non-empty string, got {n!r}")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise MotionError(f"Motion.joint_names: duplicate names {', '.join(dup)}")
        J = len(names)
        _check_array("parents", self.parents, (J,), "(joints,)", np.integer)
        parents = self.parents
        if parents[0] != -1:
            raise MotionError(f"Motion.parents[0]: the root comes first and has parent -1, got {parents[0]}")
        for j in range(1, J):
            if not 0 <= parents[j] < j:
                raise MotionError(f"Motion.parents[{j}] ({names[j]}): expected a joint index in "
                                  f"0..{j - 1} (parents before children), got {parents[j]}")
        _check_array("times", self.times, None, "(frames,)", np.floating, ndim=1)
        F = self.frame_count
        _check_array("rest_positions", self.rest_positions, (J, 3), "(joints, 3)")
        _check_array("local_rotations", self.local_rotations, (F, J, 4), "(frames, joints, 4)")
        _check_array("root_translations", self.root_translations, (F, 3), "(frames, 3)")
        _check_array("world_rotations", self.world_rotations, (F, J, 4), "(frames, joints, 4)")
        _check_array("world_positions", self.world_positions, (F, J, 3), "(frames, joints, 3)")
        if self.flags is not None:
            _check_array("flags", self.flags, (F,), "(frames,)", np.integer)
        for name in ("times", "rest_positions", "local_rotations", "root_translations",
                     "world_rotations", "world_positions"):
            _check_finite(name, getattr(self, name), names)
        if F > 1:
            steps = np.diff(self.times)
            bad = np.flatnonzero(steps <= 0)
            if len(bad):
                k = int(bad[0])
                raise MotionError(f"Motion.times: expected strictly increasing times, got "
                                  f"{self.times[k]!r} s at frame {k} then {self.times[k + 1]!r} s")
        for name in ("local_rotations", "world_rotations"):
            # Squared norms in the arrays' own float32 (a million joints in a take), against the
            # squared bounds; the one norm a message needs is taken in float64.
            q = np.asarray(getattr(self, name))
            n2 = np.einsum("...i,...i->...", q, q)
            off = np.argwhere((n2 < (1.0 - _UNIT_TOLERANCE) ** 2) | (n2 > (1.0 + _UNIT_TOLERANCE) ** 2))
            if len(off):
                f, j = (int(v) for v in off[0])
                norm = float(np.linalg.norm(np.asarray(q[f, j], np.float64)))
                raise MotionError(f"Motion.{name}: expected unit quaternions (within {_UNIT_TOLERANCE}), "
                                  f"got norm {norm:.6g} at frame {f}, joint {j} ({names[j]})")
        for k, site in enumerate(self.sites):
            if len(site) != 3:
                raise MotionError(f"Motion.sites[{k}]: expected (name, joint index, position), got {site!r}")
            name, joint, pos = site
            if not isinstance(name, str) or not name:
                raise MotionError(f"Motion.sites[{k}]: expected a name, got {name!r}")
            if not isinstance(joint, (int, np.integer)) or not 0 <= joint < J:
                raise MotionError(f"Motion.sites[{k}] ({name}): expected a joint index in 0..{J - 1}, got {joint!r}")
            p = np.asarray(pos, np.float64)
            if p.shape != (3,) or not np.isfinite(p).all():
                raise MotionError(f"Motion.sites[{k}] ({name}): expected 3 finite numbers, got {pos!r}")
        return self

    @classmethod
    def from_local(cls, skeleton, times, local_rotations, root_translations=None,
                   flags=None) -> "Motion":
        """A Motion on a microcap.Skeleton from its local rotations (F, J, 4) x y z w and root
        translations (F, 3) (zeros when None); the world arrays come from
        microcap.forward_kinematics. Local rotations are stored normalised."""
        names = list(skeleton.joint_names)
        J = len(names)
        times = np.asarray(times, np.float64)
        _check_array("times", times, None, "(frames,)", ndim=1)
        F = times.shape[0]
        local = np.ascontiguousarray(local_rotations, np.float32)
        _check_array("local_rotations", local, (F, J, 4), "(frames, joints, 4)")
        _check_finite("local_rotations", local, names)
        if root_translations is None:
            root = np.zeros((F, 3), np.float32)
        else:
            root = np.ascontiguousarray(root_translations, np.float32)
            _check_array("root_translations", root, (F, 3), "(frames, 3)")
            _check_finite("root_translations", root, names)
        unit, status = _quat.normalize(local)
        if status.any():
            f, j = (int(v) for v in np.argwhere(status != 0)[0])
            raise MotionError(f"Motion.local_rotations: zero or not finite at frame {f}, joint {j} ({names[j]})")
        try:
            world_rot, world_pos = _forward_kinematics(skeleton, unit, root)
        except ValueError as exc:
            raise MotionError(f"Motion.local_rotations: {exc}") from None
        sites = [(n, int(j), np.asarray(p, np.float32)) for n, j, p in
                 zip(skeleton.site_names, skeleton.site_joints, skeleton.site_positions)]
        motion = cls(joint_names=names, parents=np.asarray(skeleton.parents, np.int32),
                     rest_positions=np.asarray(skeleton.rest_positions, np.float32), times=times,
                     local_rotations=unit, root_translations=root, world_rotations=world_rot,
                     world_positions=world_pos, sites=sites, flags=flags, skeleton=skeleton)
        return motion.validate()

    def resample(self, fps: float) -> "Motion":
        """The motion at `fps` frames per second: frame k at times[0] + k / fps up to the last
        time (frame_times). World rotations by slerp between the frames either side (the
        shortest way), the root translation linearly, local rotations from those world
        rotations and world positions by forward kinematics on the motion's skeleton; flags are
        those of the frames either side. Where every new time is one of the motion's own (the
        same rate, or a whole fraction of it) its frames are taken as they are, and a motion
        already at `fps` is returned itself. Rotations are interpolated RESAMPLE_BLOCK frames at a
        time, so a long take makes no full-length float64 rotation arrays. MotionError for a bad rate, or when new
        frames are needed and the motion has no skeleton (make it with from_local)."""
        if not (isinstance(fps, (int, float)) and fps > 0 and math.isfinite(fps)):
            raise MotionError(f"Motion.resample: fps must be a positive number, got {fps!r}")
        times = np.asarray(self.times, np.float64)
        new_times = frame_times(times, fps) if len(times) > 1 else times[:1]
        if len(new_times) == len(times) and np.allclose(new_times, times, rtol=0, atol=1e-9):
            return self
        i = np.clip(np.searchsorted(times, new_times, side="right") - 1, 0, len(times) - 2)
        u = np.clip((new_times - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
        flags = None
        if np.all((u < 1e-9) | (u > 1.0 - 1e-9)):  # every new time is a frame: take them
            at = np.where(u > 0.5, i + 1, i)
            if self.flags is not None:
                flags = self.flags[at]
            return self._with_frames(new_times, self.local_rotations[at], self.root_translations[at],
                                     self.world_rotations[at], self.world_positions[at], flags)
        if self.skeleton is None:
            raise MotionError("Motion.resample: new frames need forward kinematics on the motion's "
                              "skeleton, and this Motion has none (make it with Motion.from_local)")
        K, J = len(new_times), self.joint_count
        world = np.empty((K, J, 4), np.float32)
        local = np.empty((K, J, 4), np.float32)
        parents = np.asarray(self.parents)[1:]
        for s in range(0, K, RESAMPLE_BLOCK):
            block = qmath.resample(times, self.world_rotations, new_times[s:s + RESAMPLE_BLOCK])
            world[s:s + RESAMPLE_BLOCK] = block
            local[s:s + RESAMPLE_BLOCK, 0] = block[:, 0]
            local[s:s + RESAMPLE_BLOCK, 1:] = qmath.mul(qmath.conj(block[:, parents]), block[:, 1:])
        root = qmath.resample_linear(times, self.root_translations, new_times).astype(np.float32)
        try:
            _, positions = _forward_kinematics(self.skeleton, local, root)
        except ValueError as exc:
            raise MotionError(f"Motion.resample: {exc}") from None
        if self.flags is not None:
            flags = self.flags[i] | self.flags[i + 1]
        return self._with_frames(new_times, local, root, world, positions, flags)

    def _with_frames(self, times, local, root, world, positions, flags) -> "Motion":
        return Motion(joint_names=self.joint_names, parents=self.parents,
                      rest_positions=self.rest_positions, times=times, local_rotations=local,
                      root_translations=root, world_rotations=world, world_positions=positions,
                      sites=self.sites, flags=flags, skeleton=self.skeleton)

    def children(self, j: int) -> List[int]:
        return [k for k in range(self.joint_count) if self.parents[k] == j]


RESAMPLE_BLOCK = 1024  # frames Motion.resample interpolates at a time (small float64 temporaries)


def frame_times(times, fps: float) -> np.ndarray:
    """Times of the frames at `fps` spanning `times`: times[0] + k / fps, k = 0..K-1."""
    t0, t1 = float(times[0]), float(times[-1])
    K = int(math.floor((t1 - t0) * fps + 1e-6)) + 1
    return t0 + np.arange(K) / fps


def _check_array(name, value, shape, meaning, kind=np.number, ndim=None):
    arr = np.asarray(value) if value is not None else None
    if arr is None or arr.dtype == object or not np.issubdtype(arr.dtype, kind):
        got = "None" if arr is None else f"dtype {arr.dtype}"
        raise MotionError(f"Motion.{name}: expected a numeric array {meaning}, got {got}")
    if ndim is not None and arr.ndim != ndim:
        raise MotionError(f"Motion.{name}: expected {ndim} dimension(s) {meaning}, got shape {arr.shape}")
    if shape is not None and arr.shape != tuple(shape):
        raise MotionError(f"Motion.{name}: expected shape {meaning} = {tuple(shape)}, got {arr.shape}")


def _check_finite(name, value, names):
    arr = np.asarray(value)
    if np.isfinite(arr).all():
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        where = [int(v) for v in np.argwhere(bad)[0]]
        what = "NaN" if np.isnan(arr[tuple(where)]) else "infinite"
        labels = {"times": ("frame",), "rest_positions": ("joint", "axis"),
                  "root_translations": ("frame", "axis")}.get(name, ("frame", "joint", "component"))
        parts = []
        for label, idx in zip(labels, where):
            part = f"{label} {idx}"
            if label == "joint" and idx < len(names):
                part += f" ({names[idx]})"
            parts.append(part)
        raise MotionError(f"Motion.{name}: {what} at {', '.join(parts)}")


def uniform_step(times: np.ndarray) -> float:
    """The frame time of uniform times; MotionError naming the worst step when they are not
    uniform within 0.1 % of the step (or 1 microsecond)."""
    if len(times) < 2:
        raise MotionError("Motion.times: one frame has no frame time")
    step = (times[-1] - times[0]) / (len(times) - 1)
    if not step > 0:
        raise MotionError(f"Motion.times: expected increasing times, got a mean step of {step!r} s")
    dev = np.abs(np.diff(times) - step)
    k = int(np.argmax(dev))
    if dev[k] > max(1e-3 * step, 1e-6):
        raise MotionError(
            f"Motion.times are not uniform: frame {k} -> {k + 1} is {times[k + 1] - times[k]:.6g} s, "
            f"the mean step is {step:.6g} s (allowed: 0.1 %); BVH has a single Frame Time, "
            f"so resample the motion to a fixed rate first")
    return float(step)


# ----------------------------------------------------------------------------------------------
# CSV

def write_table(file, values, columns, labels=(), separator: str = " ", buffer=None) -> None:
    """Writes the rows of `values` (R, numeric columns) to the binary `file` as text, each row
    ended by a newline: columns are "f<p>" (printf's %.<p>f), "g<p>" (%.<p>g) or "s"
    (labels[row % len(labels)], which takes no value), joined by `separator`. Byte for byte what
    printf (and Python's % formatting) writes: the native TextTableJob, through `buffer` (a
    bytearray, reused; one of TABLE_BUFFER_BYTES is made when None). ValueError for a bad column
    or shape."""
    values = np.ascontiguousarray(values, np.float64)
    columns, labels = list(columns), list(labels)
    buffer = bytearray(TABLE_BUFFER_BYTES) if buffer is None else buffer
    row = 0
    while row < len(values):
        try:
            rows, size = _format_table_into(values, columns, labels, separator, buffer, row)
        except ValueError as exc:
            if "does not fit" not in str(exc) or len(buffer) >= 1 << 30:
                raise
            buffer.extend(bytes(len(buffer)))  # a row longer than the buffer: twice the room
            continue
        file.write(memoryview(buffer)[:size])
        row += rows


def format_table(values, columns, labels=(), separator: str = " ") -> bytes:
    """write_table's text as bytes."""
    out = io.BytesIO()
    write_table(out, values, columns, labels, separator)
    return out.getvalue()


TABLE_BUFFER_BYTES = 1 << 20  # write_table's text goes out in pieces of at most this


CSV_HEADER = ("frame", "time_s", "joint", "qw", "qx", "qy", "qz", "px", "py", "pz")


def write_csv(motion: Motion, path) -> int:
    """Writes one row per frame and joint, header exactly frame,time_s,joint,qw,qx,qy,qz,px,py,pz:
    frame = 0-based frame index, time_s = the motion's time (seconds, 6 decimals), joint = the
    H-Anim joint name, then the joint's WORLD rotation (w first, as the header names it) and
    world position (metres), both in the H-Anim frame (+Y up, +Z forward, +X the figure's left).
    Rows go frame by frame, joints in the motion's order. Returns the number of rows."""
    motion.validate()
    F, J = motion.frame_count, motion.joint_count
    path = os.fspath(path)
    try:
        f = open(path, "wb")
    except OSError as exc:
        raise MotionError(f"{path}: cannot be written ({exc.strerror})") from None
    q = np.asarray(motion.world_rotations, np.float32)
    p = np.asarray(motion.world_positions, np.float32)
    times = np.asarray(motion.times, np.float64)
    # Natively formatted (format_table), byte for byte what f"{i},{t:.6f},{name},{v:.9g},..." wrote.
    columns = ["f0", "f6", "s"] + ["g9"] * 7
    buffer = bytearray(TABLE_BUFFER_BYTES)
    with f:
        f.write((",".join(CSV_HEADER) + "\n").encode("utf-8"))
        for start in range(0, F, CSV_BLOCK):
            stop = min(F, start + CSV_BLOCK)
            rows = np.empty((stop - start, J, 9))
            rows[:, :, 0] = np.arange(start, stop)[:, None]
            rows[:, :, 1] = times[start:stop, None]
            rows[:, :, 2] = q[start:stop, :, 3]
            rows[:, :, 3:6] = q[start:stop, :, :3]
            rows[:, :, 6:] = p[start:stop]
            write_table(f, rows.reshape(-1, 9), columns, motion.joint_names, ",", buffer)
    return F * J


CSV_BLOCK = 2048  # frames write_csv formats at a time
