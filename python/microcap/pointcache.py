# SPDX-License-Identifier: GPL-3.0-or-later
"""Deformed-mesh point caches (PC2, MDD): a skin deformed natively for every pose of a take and
written frame by frame, and read back. No Blender here: the add-on's deform.py gives the poses
and the mesh object's placement, and Blender's MeshCache modifier reads the files.

    write_point_cache("take.pc2", skin, world_rotations, world_positions, "pc2", fps=30)
    frames, header = read_point_cache("take.pc2")     # (K, V, 3) float32

  PC2  little-endian: "POINTCACHE2\\0" (12 bytes), int32 version 1, int32 points, float32 start
       frame, float32 sample rate (frames between samples: 1), int32 samples; then per sample
       the points' x, y, z as float32.
  MDD  big-endian: int32 frames, int32 points, float32 time of each frame in seconds (k / fps,
       from 0, as Blender's exporter writes them); then per frame the points' x, y, z as float32.

The layouts are those Blender's MeshCache modifier and its io_shape_mdd add-on read.
"""
from __future__ import annotations

import os
import queue
import struct
import sys
import threading
from typing import Callable, List, Optional, Tuple

import numpy as np

from . import qmath

FORMATS = ("pc2", "mdd")
PC2_SIGNATURE = b"POINTCACHE2\0"


class PointCacheError(ValueError):
    """A file that is neither a PC2 nor an MDD point cache."""


def fold_transform(local, rotations, positions):
    """Folds the H-Anim -> output transform `local` (4x4) into the poses, so the skin
    writes output coordinates itself: when local = [s Q | t] (a rotation Q, a uniform scale
    s > 0), s Q (R_j (p - C_j) + P_j) + t = s ((Q R_j)(p - C_j) + (Q P_j + t / s)): the
    rotations become q_Q q_j, the positions Q P_j + t / s, and the output is scaled by s.
    Returns (rotations, positions, s, None), or the poses unchanged and (1, (M^T, t)) for
    the per-vertex product when the transform shears or scales unevenly."""
    m = local[:3, :3]
    det = float(np.linalg.det(m))
    if det > 0:
        s = det ** (1.0 / 3.0)
        q_m = m / s
        if np.abs(q_m.T @ q_m - np.eye(3)).max() < 1e-6:
            q = qmath.from_matrix(q_m)
            rot = qmath.normalize(qmath.mul(q, rotations))
            pos = positions.astype(np.float64) @ q_m.T + local[:3, 3] / s
            return (np.ascontiguousarray(rot, np.float32), np.ascontiguousarray(pos, np.float32),
                    1.0 if abs(s - 1.0) < 1e-9 else s, None)
    return rotations, positions, 1.0, (np.ascontiguousarray(m.T, np.float32),
                                       local[:3, 3].astype(np.float32))


def write_point_cache(path, skin, world_rotations, world_positions, format: str = "pc2", *,
                      transform=None, frame_start: float = 0.0, fps: float = 1.0,
                      threads: Optional[int] = None,
                      progress: Optional[Callable[[int, int], None]] = None) -> int:
    """Deforms `skin` (a microcap Skin) for each pose, world_rotations (K, J, 4) and
    world_positions (K, J, 3) float32 in the H-Anim frame, and writes the vertices, placed by
    `transform` (4x4 from the H-Anim frame to the file's space; default none), as a PC2 (start
    frame frame_start) or MDD (frame times k / fps) file at `path` (module docstring). Returns
    the number of frames written.

    threads: deforming threads (default: one core fewer than the machine has, at least 1: the
    file is written from another thread at the same time; on 2 cores one deforming thread
    exports 1.5x faster than two). progress(done, total) every few frames. Written to
    `path`.partial and renamed: a failure (OSError, or whatever stopped it) leaves no file."""
    fmt = str(format).lower()
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    rotations, positions = world_rotations, world_positions
    scale, post = 1.0, None
    if transform is not None:
        rotations, positions, scale, post = fold_transform(np.asarray(transform, np.float64),
                                                           rotations, positions)
    K, V = len(rotations), skin.vertex_count
    say = progress or (lambda done, total: None)
    every = max(1, K // 100)
    path = os.fspath(path)
    partial = path + ".partial"
    deform_threads = threads if threads is not None else max(1, (os.cpu_count() or 1) - 1)
    deformed = np.empty((V, 3), np.float32)
    turned = np.empty((V, 3), np.float32) if post is not None else None
    little = sys.byteorder == "little"
    # Frames go to the file from a writer thread (file writes release the GIL, as the skin
    # does), so writing one frame overlaps deforming the next; a few buffers circulate.
    dtype = ">f4" if fmt == "mdd" else "<f4"
    free: "queue.Queue" = queue.Queue()
    full: "queue.Queue" = queue.Queue()
    for _ in range(4):
        free.put(np.empty((V, 3), dtype))
    failure: List[BaseException] = []

    def writer(f):
        while True:
            buf = full.get()
            if buf is None:
                return
            if not failure:
                try:
                    f.write(buf.data)
                except BaseException as exc:  # reported by the main thread
                    failure.append(exc)
            free.put(buf)

    try:
        with open(partial, "wb") as f:
            if fmt == "pc2":
                f.write(struct.pack("<12siiffi", PC2_SIGNATURE, 1, V, float(frame_start), 1.0, K))
            else:
                f.write(struct.pack(">2i", K, V))
                f.write((np.arange(K, dtype=np.float64) / fps).astype(">f4").tobytes())
            say(0, K)
            thread = threading.Thread(target=writer, args=(f,), name="microcap point cache", daemon=True)
            thread.start()
            try:
                for k in range(K):
                    if failure:
                        break
                    buf = free.get()
                    direct = post is None and scale == 1.0 and buf.dtype == np.float32 \
                        and buf.dtype.byteorder in ("=", "<" if little else ">")
                    target = buf if direct else deformed
                    skin.deform(rotations[k], positions[k], out_positions=target, normals=False,
                                threads=deform_threads)
                    if post is not None:  # not a similarity: the matrix per vertex
                        np.matmul(deformed, post[0], out=turned)
                        np.add(turned, post[1], out=buf)
                    elif scale != 1.0:
                        np.multiply(deformed, scale, out=buf)
                    elif not direct:
                        buf[...] = deformed
                    full.put(buf)
                    if (k + 1) % every == 0:
                        say(k + 1, K)
            finally:
                full.put(None)
                thread.join()
            if failure:
                raise failure[0]
        os.replace(partial, path)
    except BaseException:
        if os.path.exists(partial):
            os.remove(partial)
        raise
    say(K, K)
    return K


def read_header(head: bytes, fmt: str) -> Tuple[int, int, int, dict]:
    """(frames K, points V, the size the whole file must have, the header's other fields) of a
    `fmt` ("pc2" or "mdd") file from its first bytes; None for a PC2 without its signature or
    an MDD shorter than its header. For read_point_cache and for the batch's output check,
    which reads only the head of what it wrote."""
    if fmt == "pc2":
        if len(head) < 32 or not head.startswith(PC2_SIGNATURE):
            return None
        _, version, V, start, rate, K = struct.unpack("<12siiffi", head[:32])
        return K, V, 32 + 12 * K * V, {"version": version, "start": start, "sample_rate": rate}
    if len(head) < 8:
        return None
    K, V = struct.unpack(">2i", head[:8])
    return K, V, 8 + 4 * K + 12 * K * V, {}


def read_point_cache(path) -> Tuple[np.ndarray, dict]:
    """(frames (K, V, 3) float32, header) of a PC2 or MDD file (by its signature): for checks
    and scripts; Blender itself reads them with the MeshCache modifier."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        data = f.read()
    if data[:12] == PC2_SIGNATURE:
        K, V, _, fields = read_header(data, "pc2")
        frames = np.frombuffer(data, "<f4", K * V * 3, 32).reshape(K, V, 3)
        return frames.astype(np.float32), {"format": "pc2", "version": fields["version"], "points": V,
                                           "start": fields["start"], "sample_rate": fields["sample_rate"],
                                           "samples": K}
    header = read_header(data, "mdd")
    if header is None:
        raise PointCacheError(f"'{path}' is neither a PC2 nor an MDD file")
    K, V, expected, _ = header
    if K < 0 or V < 0 or len(data) != expected:
        raise PointCacheError(f"'{path}' is neither a PC2 nor an MDD file (size {len(data)})")
    times = np.frombuffer(data, ">f4", K, 8).astype(np.float64)
    frames = np.frombuffer(data, ">f4", K * V * 3, 8 + 4 * K).reshape(K, V, 3)
    return frames.astype(np.float32), {"format": "mdd", "points": V, "frames": K, "times": times}
