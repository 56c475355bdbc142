# SPDX-License-Identifier: GPL-3.0-or-later
"""MicroCap: inertial motion capture for Blender. This is the package's public face; the native
core behind it (the C++ module _core) is private.

Here: the native types and functions (Decoder, Source, Skeleton, forward_kinematics, quat, ...),
rig files (load_skeleton), takes (read_take, TakeWriter) and skins (Skin). One module per stage or
format, each imported when first used (microcap.solver works after `import microcap`):

  frames       sensor readings on one clock (frames_from_take)
  calibration  mounting offsets from a held pose (calibrate)
  heading      the performer's heading and the sensor world's alignment (world_to_hanim)
  worlds       each sensor's own world: headings without a magnetometer (estimate_worlds)
  live_headings  each sensor's own heading in a live session (Reset Headings)
  solver       readings -> pose: solve() for a whole take, LiveSolver frame by frame, SolveFlags
  root_motion  the root's path from foot contact
  motion       the solved Motion (resample) and its CSV output
  bvh          BVH files, read and written
  importers    other programs' recordings into takes (Xsens DOT CSV, OpenSense, MVNX)
  pointcache   deformed-mesh point caches (PC2, MDD)
  pose_source  programs that stream their own solved skeleton (VMC): mapped onto LOA-1
  qmath        float64 quaternion helpers
  keyframes    keyframe reduction (reduce_keys, native)
  rig, take, skin, simulate, performance, encoders, evaluate, convert, cli

Quaternions are numpy float32 arrays (..., 4) in (x, y, z, w) order; positions are metres in the
H-Anim frame (+Y up, +Z forward, +X the figure's left). docs/conventions.md has every boundary.
"""
from __future__ import annotations

import os

try:
    from . import _core
except ImportError as exc:  # say exactly why, not just "No module named"
    raise ImportError(
        f"microcap: the native module microcap._core could not be loaded from "
        f"{os.path.dirname(__file__)}: {exc}. Build it with scripts/setup.sh; it must be built "
        f"for this Python ({__import__('sys').version.split()[0]})."
    ) from exc

from ._core import Decoder, Skeleton, Source, forward_kinematics, jacobian, protocols, restrict_rotations
from ._core import list_devices, quat, scan_devices
from .rig import DEFAULT_RIG, RIGS_DIR, load_skeleton, rig_path
from .take import TakeError, TakeWriter, read_take
from . import skin
from .skin import Skin

__version__ = _core.__version__
# Where the native module was loaded from (the add-on's preferences and tests show it).
NATIVE_MODULE_PATH = _core.__file__

# The package's stages and formats, imported when first used (PEP 562): `microcap.solver`,
# `microcap.bvh`... work after a plain `import microcap`, which stays quick.
SUBMODULES = ("auto_assign", "bvh", "calibration", "cli", "convert", "encoders", "evaluate", "frames",
              "heading", "importers", "keyframes", "live_headings", "motion", "offhinge", "performance",
              "pointcache", "pose_source", "qmath", "rig", "root_motion", "simulate", "skin", "solver", "take",
              "vmc_performer", "worlds")

__all__ = [
    "Decoder",
    "Skeleton",
    "Source",
    "TakeError",
    "TakeWriter",
    "decode",
    "list_devices",
    "scan_devices",
    "read_take",
    "protocols",
    "forward_kinematics",
    "jacobian",
    "load_skeleton",
    "quat",
    "restrict_rotations",
    "Skin",
    "rig_path",
    "RIGS_DIR",
    "NATIVE_MODULE_PATH",
    "importers",
    "skin",
]


def __getattr__(name: str):
    if name in SUBMODULES:
        import importlib
        return importlib.import_module(f"{__name__}.{name}")  # also sets it as an attribute
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(SUBMODULES))


def decode(protocol: str, data) -> dict:
    """Decodes a whole capture (bytes, or a path to a file) at once. Returns the sample arrays of
    Decoder.feed, plus "stats"."""
    if isinstance(data, (str, os.PathLike)):
        with open(data, "rb") as f:
            data = f.read()
    decoder = Decoder(protocol)
    samples = decoder.feed(data)
    samples["stats"] = decoder.stats
    return samples
