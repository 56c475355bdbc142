# SPDX-License-Identifier: GPL-3.0-or-later
"""Baking a solved motion onto an armature as an Action in its own NLA strip.

    result = bake_motion(armature_obj, motion, "auto")                   # a microcap Motion
    result = bake_take(armature_obj, "walk.mctake", "mixamo", calibrate="tpose")

What is written (only to the object given: its pose bones' rotation_mode, its animation data;
plus the new Action datablock):
  - one Action, F-curves grouped per bone: pose.bones["B"].rotation_quaternion (array_index 0..3
    = w x y z, blender_frames), and location for the bone taking the root motion (the others get
    one key at their rest location), keys written in bulk (keyframe_points.add once per curve,
    foreach_set of co and interpolation, then handles_recalc (3.6+) or FCurve.update()),
    LINEAR interpolation; a channel that stays constant (within 1e-6) is one key. Keyed bones:
    the mapped bones and the unmapped bones between them (at identity: rest relative to their
    parent), retarget.py. The motion is resampled, then retargeted BLOCK_FRAMES frames at a time
    (retarget.solve_frames): a 10-minute take at 100 Hz never makes full-length float64 arrays.
  - the motion resampled to the scene frame rate (or `fps`) by Motion.resample: frame
    frame_start + k is time times[0] + k / fps, rotations by slerp, the root translation
    linearly (a motion already at that rate is used as it is).
  - optional keyframe reduction: reduce_error_deg keeps, per bone, the fewest keys (recursive
    subdivision at the worst frame) such that the F-curves' linear interpolation, normalised as
    Blender does for a pose, is within reduce_error_deg of every frame's local rotation (and
    within reduce_error_location of its location, armature units). The bound is per bone's
    local rotation; down a chain the world error can add up.
  - a new NLA track on top of the object's tracks, named as the action, holding one strip of the
    same name from frame_start: takes stack, track above track. An active action the object had
    is pushed down into a track of its own first (as Blender's Push Down), since an active action
    is evaluated over the NLA and would hide the take.
  - pose bones that get keys are set to rotation_mode QUATERNION.

Linked and overridden armatures: the object must be local or a library override (Object >
Library Override > Make); a linked object (obj.library set) cannot be animated and raises
LinkedDataError. Its armature data may stay linked: only the bones' rest data are read, and
only the object's pose and animation data are written, never the armature data.

Errors raise before anything is created (NotAnArmatureError, LinkedDataError,
MissingBonesError, MappingError, BakeError, TakeNotFoundError: ValueErrors naming the object,
bone or file), and a failure while writing removes what was made, so the scene is unchanged.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional

import numpy as np

from . import action_compat, mapping as mapping_mod, retarget
from .armature import require_armature
from .core import require
from .errors import BakeError, MicroCapBlenderError, TakeNotFoundError


@dataclass
class BakeResult:
    action: object
    track: object
    strip: object
    mapping: mapping_mod.Mapping
    frame_start: int
    frame_count: int              # frames the take spans at the scene rate
    fps: float
    keys: int                     # keys written over all F-curves
    keys_per_bone: Dict[str, int]
    scale: float                  # root motion scale (retarget.py)
    scale_from: str
    unmapped_joints: List[str]
    warnings: List[str] = field(default_factory=list)


def reduce_keys(rotations, locations=None, max_error_deg: float = 0.5,
                max_error_location: float = 1e-3) -> np.ndarray:
    """Indices (sorted, first and last included) of the keys to keep so that linear
    interpolation of the kept quaternion components, normalised, stays within max_error_deg of
    every rotation (K, 4), and linear interpolation of locations (K, 3) within
    max_error_location. Quaternions must be hemisphere-continuous (qmath.continuous). The
    package's native microcap.keyframes.reduce_keys."""
    return require().keyframes.reduce_keys(rotations, locations, max_error_deg, max_error_location)


def _fps(scene, fps):
    if fps is not None:
        if not (isinstance(fps, (int, float)) and fps > 0 and math.isfinite(fps)):
            raise BakeError(f"fps must be a positive number, got {fps!r}")
        return float(fps)
    return float(scene.render.fps) / float(scene.render.fps_base)


def _default_skeleton(motion, skeleton):
    microcap = require()
    sk = skeleton if skeleton is not None else microcap.load_skeleton("hanim/loa1")
    if list(sk.joint_names) != list(motion.joint_names):
        raise BakeError(f"the motion's joints ({', '.join(motion.joint_names)}) are not the "
                        f"skeleton's ({', '.join(sk.joint_names)}): pass the motion's skeleton")
    return sk


def bake_motion(armature_obj, motion, mapping="auto", action_name: str = "MicroCap take",
                fps: Optional[float] = None, reduce_error_deg: Optional[float] = None,
                progress: Optional[Callable[[int, int], None]] = None, *, frame_start: Optional[int] = None,
                skeleton=None, reduce_error_location: float = 1e-3, scene=None) -> BakeResult:
    """Bakes `motion` (microcap.motion.Motion) onto `armature_obj` (module docstring).

    mapping: a mapping.Mapping, a preset name or file, a {joint: bone} dict, or "auto"
    (mapping.auto_detect). fps: the rate keys are resampled to (default: the scene's).
    frame_start: the first frame (default: the scene's frame_start). skeleton: the motion's
    microcap.Skeleton (its joint frames give the segment directions; default hanim/loa1, whose
    directions a subject-fitted LOA-1 shares). progress(done, total) is called as it works."""
    import bpy

    say = progress or (lambda done, total: None)
    obj = require_armature(armature_obj, animated=True)
    scene = scene or bpy.context.scene
    if mapping is None or (isinstance(mapping, str) and mapping == "auto"):
        resolved = mapping_mod.auto_detect(obj).mapping
    else:
        resolved = mapping_mod.check(mapping, obj)
    _check_motion(motion, obj.name)
    if reduce_error_deg is not None and not (reduce_error_deg > 0 and math.isfinite(reduce_error_deg)):
        raise BakeError(f"reduce_error_deg must be a positive number of degrees, got {reduce_error_deg!r}")
    if not isinstance(action_name, str) or not action_name:
        raise BakeError(f"action_name must be a non-empty string, got {action_name!r}")
    rate = _fps(scene, fps)
    start = int(scene.frame_start if frame_start is None else frame_start)
    sk = _default_skeleton(motion, skeleton)
    plan = retarget.plan(obj, resolved, sk, motion.joint_names, motion.rest_positions)
    steps = len(plan.keyed) + 3
    say(0, steps)

    # Resample, retarget, reduce: numpy only, nothing in the scene yet.
    try:
        resampled = motion.resample(rate)
    except ValueError as exc:  # MotionError
        raise BakeError(f"cannot bake onto '{obj.name}': {exc}") from None
    say(1, steps)
    fp = retarget.frame_plan(plan)
    solved = _solve_blocks(plan, fp, resampled.world_rotations, resampled.root_translations)
    say(2, steps)
    K = resampled.frame_count
    frames = start + np.arange(K, dtype=np.float64)
    bones = [plan.bones[i] for i in fp.keyed]
    keep: Dict[str, Optional[np.ndarray]] = {}
    for n, b in enumerate(bones):
        if b.joint is None:
            keep[b.name] = np.arange(1)  # identity: one key
        elif reduce_error_deg is not None:
            loc = solved.location.T.astype(np.float64) if b.root and solved.location is not None else None
            keep[b.name] = reduce_keys(solved.rotation[n].T.astype(np.float64), loc,
                                       reduce_error_deg, reduce_error_location)
        else:
            keep[b.name] = None  # every frame

    # Write: a failure here removes what was made.
    channels = track = strip = pushed = None
    old_modes = {}
    keys = 0
    keys_per_bone: Dict[str, int] = {}
    writer = _KeyWriter(frames)
    try:
        channels = action_compat.new_action(action_name, obj)
        action = channels.action
        for n, b in enumerate(bones):
            idx = keep[b.name]
            path = f'pose.bones["{_escape(b.name)}"]'
            for i in range(4):
                fc = channels.fcurve(path + ".rotation_quaternion", i, b.name)
                keys += writer.write(fc, solved.rotation[n, i], idx, solved.rotation_spread[n, i])
            for i in range(3):
                fc = channels.fcurve(path + ".location", i, b.name)
                if b.root and solved.location is not None:
                    keys += writer.write(fc, solved.location[i], idx, solved.location_spread[i])
                else:
                    keys += writer.write(fc, None, idx[:1] if idx is not None else None, 0.0)
            keys_per_bone[b.name] = K if idx is None else len(idx)
            say(n + 3, steps)
        pushed = action_compat.push_down_active(obj)
        track, strip = action_compat.push_to_nla(obj, channels, action.name, start)
        for b in bones:
            pb = obj.pose.bones[b.name]
            old_modes[b.name] = pb.rotation_mode
            pb.rotation_mode = "QUATERNION"
    except Exception as exc:
        for name, mode in old_modes.items():
            obj.pose.bones[name].rotation_mode = mode
        if track is not None:
            action_compat.remove_nla_track(obj, track)
        if pushed is not None:
            action_compat.undo_push_down(obj, pushed)
        if channels is not None:
            action_compat.remove_action(channels.action)
        if isinstance(exc, MicroCapBlenderError):
            raise
        raise BakeError(f"baking onto '{obj.name}' failed: {type(exc).__name__}: {exc}") from exc
    say(steps, steps)
    unmapped = [j for j in resolved.bones if not resolved.bones[j]]
    return BakeResult(action=action, track=track, strip=strip, mapping=resolved, frame_start=start,
                      frame_count=K, fps=rate, keys=keys, keys_per_bone=keys_per_bone,
                      scale=plan.scale, scale_from=plan.scale_from, unmapped_joints=unmapped,
                      warnings=list(plan.warnings))


CONSTANT_CHANNEL = 1e-6  # a channel varying less than this (0.0001 deg of rotation) is one key
BLOCK_FRAMES = 1024      # frames retargeted at a time (small temporaries, reused)
_LINEAR = action_compat.LINEAR  # KeyframeInterpolation LINEAR, as foreach_set takes it


@dataclass
class _Solved:
    rotation: np.ndarray         # (N, 4, K) float32 w x y z local rotation per keyed bone (fp.names)
    rotation_spread: np.ndarray  # (N, 4) float64 max |value - first value| per channel
    location: Optional[np.ndarray]         # (3, K) float32 of the root bone, or None
    location_spread: Optional[np.ndarray]  # (3,)


def _solve_blocks(plan, fp, world, root, block: int = BLOCK_FRAMES) -> _Solved:
    """Retargets (retarget.solve_frames) the resampled motion's world rotations (K, J, 4) and
    root translations (K, 3) BLOCK_FRAMES frames at a time into the arrays the F-curves are
    written from: the same values as retarget.solve on the whole motion, without its full-size
    float64 temporaries (which cost more than the arithmetic on them)."""
    K, N = len(world), len(fp.names)
    rotation = np.empty((N, 4, K), np.float32)
    spread = np.zeros((N, 4))
    takes_root = any(plan.bones[i].root for i in fp.keyed)
    location = np.empty((3, K), np.float32) if takes_root else None
    loc_spread = np.zeros(3) if takes_root else None
    state: dict = {}
    first = first_loc = None
    for s in range(0, K, block):
        frames = world[s:s + block].astype(np.float64)
        pose = retarget.bone_world(fp, frames)
        local = retarget.continuous_blocks(retarget.local_rotations(fp, pose), state)
        wxyz = local[..., (3, 0, 1, 2)]  # (k, N, 4)
        if first is None:
            first = wxyz[0].copy()
        np.maximum(spread, np.abs(wxyz - first).max(axis=0), out=spread)
        rotation[:, :, s:s + len(frames)] = wxyz.transpose(1, 2, 0)
        if takes_root:
            loc = retarget.root_location(plan, root[s:s + block].astype(np.float64),
                                         retarget.feet_lift(plan, pose))  # feet on the floor
            if first_loc is None:
                first_loc = loc[0].copy()
            np.maximum(loc_spread, np.abs(loc - first_loc).max(axis=0), out=loc_spread)
            location[:, s:s + len(frames)] = loc.T
    return _Solved(rotation, spread, location, loc_spread)


class _KeyWriter:
    """Writes an F-curve's keys in bulk (action_compat.write_points) from buffers shared by all
    curves of a bake.
    A channel within CONSTANT_CHANNEL of its first value is one key."""

    def __init__(self, frames):
        self.frames = np.asarray(frames, np.float64)
        self.co = np.empty((len(frames), 2), np.float32)
        self.co[:, 0] = self.frames
        self.linear = [_LINEAR] * len(frames)  # shared by the curves keyed on every frame

    def write(self, fcurve, values, idx=None, spread=0.0) -> int:
        """values (K,) (None: one key at 0), idx the frames to key (None: all), spread the
        channel's max deviation from its first value over all frames."""
        if values is None:
            co, n = np.array([self.frames[0], 0.0], np.float32), 1
        elif idx is None and spread > CONSTANT_CHANNEL:
            self.co[:, 1] = values
            co, n = self.co.ravel(), len(self.frames)
        else:
            i = np.arange(1) if idx is None else idx
            v = np.asarray(values)[i]
            if len(i) > 1 and np.abs(v.astype(np.float64) - float(v[0])).max() <= CONSTANT_CHANNEL:
                i, v = i[:1], v[:1]
            co = np.empty((len(i), 2), np.float32)
            co[:, 0] = self.frames[i]
            co[:, 1] = v
            co, n = co.ravel(), len(i)
        return action_compat.write_points(fcurve, co, self.linear if n == len(self.linear) else [_LINEAR] * n)


def _check_motion(motion, label):
    """What the bake reads of a Motion, checked (a cheaper subset of Motion.validate(), which
    every Motion built by from_local has passed): BakeError naming the field."""
    def fail(message):
        raise BakeError(f"cannot bake onto '{label}': Motion.{message}")

    try:
        times = np.asarray(motion.times, np.float64)
        world = np.asarray(motion.world_rotations)
        root = np.asarray(motion.root_translations)
        rest = np.asarray(motion.rest_positions)
        J = len(motion.joint_names)
    except (AttributeError, TypeError, ValueError) as exc:
        raise BakeError(f"cannot bake onto '{label}': not a microcap Motion ({exc})") from None
    F = times.shape[0] if times.ndim == 1 else -1
    if F < 1:
        fail(f"times: expected a non-empty 1-D array, got shape {times.shape}")
    if world.shape != (F, J, 4):
        fail(f"world_rotations: expected shape {(F, J, 4)}, got {world.shape}")
    if root.shape != (F, 3):
        fail(f"root_translations: expected shape {(F, 3)}, got {root.shape}")
    if rest.shape != (J, 3):
        fail(f"rest_positions: expected shape {(J, 3)}, got {rest.shape}")
    for name, arr in (("times", times), ("world_rotations", world), ("root_translations", root)):
        if not np.isfinite(arr).all():
            fail(f"{name}: NaN or infinite values")
    if F > 1 and not np.all(np.diff(times) > 0):
        fail("times: expected strictly increasing times")
    norms = np.einsum("fjk,fjk->fj", world, world)  # (float32 is ample for a 2e-3 bound)
    bad = np.argwhere(np.abs(norms - 1.0) > 2e-3)
    if len(bad):
        f, j = (int(v) for v in bad[0])
        fail(f"world_rotations: not a unit quaternion at frame {f}, joint {j} ({motion.joint_names[j]})")


def _escape(name: str) -> str:
    return name.replace("\\", "\\\\").replace('"', '\\"')


def solve_take(take_path: str, calibrate: str = "tpose", options=None, progress=None,
               worlds: Optional[str] = None):
    """microcap.convert's pipeline on a take (calibrate + solve, no file written): the
    ConvertResult. worlds: "auto", "shared" or "per-sensor" (convert --worlds; None: the
    options', auto by default). TakeNotFoundError when the file does not exist, BakeError when it
    cannot be solved."""
    convert_mod = require().convert
    path = os.fspath(take_path)
    if not path.startswith("file://") and not os.path.exists(path):
        raise TakeNotFoundError(f"take '{path}' does not exist")
    opts = dataclasses.replace(options) if options is not None else convert_mod.ConvertOptions()
    opts.calibrate = calibrate
    if worlds is not None:
        opts.worlds = worlds
    say = progress or (lambda message: None)
    try:
        return convert_mod.convert(path, None, opts, progress=say)
    except convert_mod.ConvertError as exc:
        raise BakeError(str(exc)) from None


def bake_take(armature_obj, take_path: str, mapping="auto", calibrate: str = "tpose",
              options=None, action_name: Optional[str] = None, worlds: Optional[str] = None,
              **bake_options) -> BakeResult:
    """Calibrates and solves a take with microcap.convert's pipeline (ConvertOptions `options`,
    calibrate as there: "tpose", "npose" or "none"; worlds as solve_take's: each sensor's own
    heading found and followed for suits without a magnetometer) and bakes the motion
    (bake_motion's options). The armature and mapping are checked before the take is solved."""
    obj = require_armature(armature_obj, animated=True)
    if not (isinstance(mapping, str) and mapping == "auto") and mapping is not None:
        mapping_mod.check(mapping, obj)
    path = os.fspath(take_path)
    if not os.path.exists(path):
        raise TakeNotFoundError(f"take '{path}' does not exist")
    result = solve_take(path, calibrate, options, worlds=worlds)
    microcap = require()
    opts = options
    skeleton = microcap.load_skeleton(opts.rig if opts else "hanim/loa1",
                                      opts.height if opts else None,
                                      opts.segment_lengths if opts else None)
    name = action_name or os.path.splitext(os.path.basename(path))[0]
    baked = bake_motion(obj, result.motion, mapping, action_name=name, skeleton=skeleton, **bake_options)
    baked.warnings = list(result.warnings) + baked.warnings
    return baked
