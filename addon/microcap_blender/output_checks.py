# SPDX-License-Identifier: GPL-3.0-or-later
"""What batch wrote, checked before it is reported as converted (no bpy: plain file reads).

Every file must exist and be larger than an empty one of its kind; then one cheap structural check
per format, reading at most the file's head or a single pass over its bytes:

  blend  the "BLENDER" signature (or a zstd / gzip stream, a compressed .blend)
  bvh    HIERARCHY first, a MOTION block whose "Frames:" is the motion's frame count
  fbx    the binary FBX signature, and the records an animated character needs: bones
         (LimbNode), an AnimationStack with AnimationCurves, and a Skin deformer with a mesh
         (Geometry) when a mesh was exported
  mdd    the size that its header's frame and point counts give, one frame per baked frame
  pc2
  png    the PNG signature

check_output raises OutputCheckError naming the file and what is wrong with it.
"""
from __future__ import annotations

import os
import re
from typing import Optional

from .core import require

__all__ = ["OutputCheckError", "check_output"]

_SMALLEST = {"blend": 1024, "bvh": 64, "fbx": 8192, "mdd": 8, "pc2": 32, "png": 64}
_FBX_SIGNATURE = b"Kaydara FBX Binary  \x00"
_ZSTD, _GZIP = b"\x28\xb5\x2f\xfd", b"\x1f\x8b"


class OutputCheckError(ValueError):
    """A written file that does not hold what it should; the message names it."""


def check_output(fmt: str, path: str, frames: Optional[int] = None, mesh: bool = False,
                 points: Optional[int] = None) -> str:
    """Checks the file batch wrote for `fmt` (module docstring); returns a short description
    ("fbx: 41 bones, animation, skinned mesh, 812 KB"). frames: the frames it must hold (bvh, the
    point caches); mesh: an fbx must hold a skinned mesh; points: a point cache's vertex count."""
    fmt = fmt.split(":")[0]
    if not os.path.isfile(path):
        raise OutputCheckError(f"{path}: was not written")
    size = os.path.getsize(path)
    if size < _SMALLEST.get(fmt, 1):
        raise OutputCheckError(f"{path}: only {size} bytes, too small for a {fmt} file")
    kb = f"{size // 1024} KB"
    with open(path, "rb") as f:
        head = f.read(65536)
    if fmt == "blend":
        if not (head.startswith(b"BLENDER") or head.startswith(_ZSTD) or head.startswith(_GZIP)):
            raise OutputCheckError(f"{path}: not a .blend file (no BLENDER signature)")
        return f"blend: {kb}"
    if fmt == "bvh":
        return _check_bvh(path, head, frames) + f", {kb}"
    if fmt == "fbx":
        return _check_fbx(path, head, mesh) + f", {kb}"
    if fmt in ("mdd", "pc2"):
        return _check_point_cache(path, fmt, head, size, frames, points) + f", {kb}"
    if fmt == "png":
        if not head.startswith(b"\x89PNG\r\n\x1a\n"):
            raise OutputCheckError(f"{path}: not a PNG image")
        return f"png: {kb}"
    return f"{fmt}: {kb}"


def _check_bvh(path, head, frames) -> str:
    text = head.decode("ascii", "replace")
    if not text.lstrip().startswith("HIERARCHY"):
        raise OutputCheckError(f"{path}: not a BVH file (no HIERARCHY)")
    found = re.search(r"MOTION\s+Frames:\s*(\d+)", text)
    if not found:
        with open(path, "rb") as f:  # a hierarchy longer than the head: one pass over the file
            found = re.search(rb"MOTION\s+Frames:\s*(\d+)", f.read())
    if not found:
        raise OutputCheckError(f"{path}: a BVH file without a MOTION block")
    count = int(found.group(1))
    if frames is not None and count != frames:
        raise OutputCheckError(f"{path}: holds {count} frames, the motion has {frames}")
    return f"bvh: {count} frames"


def _check_fbx(path, head, mesh) -> str:
    if not head.startswith(_FBX_SIGNATURE):
        raise OutputCheckError(f"{path}: not a binary FBX file")
    with open(path, "rb") as f:
        data = f.read()
    bones = data.count(b"LimbNode")
    missing = [what for what, ok in (("bones (LimbNode)", bones > 0),
                                      ("an AnimationStack", b"AnimationStack" in data),
                                      ("AnimationCurves", data.count(b"AnimationCurve")
                                       > data.count(b"AnimationCurveNode"))) if not ok]
    if mesh:
        missing += [what for what, ok in (("a mesh (Geometry)", b"Geometry" in data),
                                          ("a Skin deformer", b"Skin" in data)) if not ok]
    if missing:
        raise OutputCheckError(f"{path}: the FBX holds no {', no '.join(missing)}: the exporter wrote "
                               f"nothing of the character")
    return f"fbx: {bones} bone records, animation" + (", skinned mesh" if mesh else "")


def _check_point_cache(path, fmt, head, size, frames, points) -> str:
    header = require().pointcache.read_header(head, fmt)
    if header is None:
        raise OutputCheckError(f"{path}: not a {fmt.upper()} file")
    K, V, expected, _ = header
    if K < 0 or V < 0 or size != expected:
        raise OutputCheckError(f"{path}: {size} bytes, its header ({K} frames x {V} points) says {expected}")
    if frames is not None and K != frames:
        raise OutputCheckError(f"{path}: holds {K} frames, the baked take has {frames}")
    if points is not None and V != points:
        raise OutputCheckError(f"{path}: holds {V} points, the mesh has {points}")
    return f"{fmt}: {K} frames x {V} points"
