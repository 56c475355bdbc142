# SPDX-License-Identifier: GPL-3.0-or-later
"""Live capture: a sensor source posing a mapped armature at the scene's frame rate.

    start_live(armature_obj, "udp://127.0.0.1:6970?protocol=microcap", "auto")
    start_calibration("tpose", countdown_s=3)   # or calibrate_now("tpose")
    live_status()                               # per sensor: rate, missing, age, latency, quality
    start_recording(); stop_recording()         # a take beside the .blend (raw samples + packets)
    stop_live()

One session at a time (module state `_session`). The source reads on its own native thread
(microcap.Source); this module starts no Python thread. The pose is set from a bpy.app.timers
callback, tick(), which never waits. Each tick has three steps: _drain (what came since the last
tick into a short ring, for calibration and recording), _record (into the take being recorded)
and _pose (the source's snapshot, Source.latest(), solved for that one frame by the session's
microcap.solver.LiveSolver, which carries the solver's `hold` from tick to tick so a missing or
stale sensor holds its joint (docs/calibration.md); retargeted with retarget.py's plan onto the
pose bones' rotation_quaternion). Before calibration nothing is posed.

Undo, redo and loading files: the armature is looked up by name on every tick (Python
references to Blender data do not survive an undo step), so an undo never leaves a dangling
reference; if the armature is gone the session stops and says why. A load_pre handler (see
register()) stops the session before another file is loaded.

Calibration (LiveSolver.calibrate, built on microcap.calibration.calibrate): the last `seconds`
of the ring are put on one clock (microcap.frames.frames_from_take) and the pose (a rig pose:
"tpose", "npose") is calibrated on them with the session's heading. A countdown is checked by
the timer (no sleep). Heading reset turns the sensors' world about the vertical so that the
performer's current facing (the root's forward axis) becomes the character's forward; nudge()
turns one sensor's mounting by hand (Calibration.nudge). Sensors without a shared world
(worlds="per-sensor", or "auto" for SlimeVR, BNO08x-RVC and records flagged own-heading; chosen
at each calibration) each get a heading offset: reset_headings() (a held pose of about a second)
sets every offset and keeps the mountings (microcap.live_headings). Root motion
(root_motion="foot-contact", the default): the bone taking the root moves as the bake moves it,
from foot contact one frame at a time (root_motion.FootContact inside the LiveSolver, the same
steps as the bake's foot_contact_root_motion), starting from where it stands at each
calibration; its height, as the bake's, from the rig's own posed feet each tick (retarget.feet_lift:
the lowest point of either foot on the armature's floor, z = 0; causal, this tick's pose only),
so the feet stand on the floor whatever height the rig rests its root at; root_motion="none"
keeps the root bone at its location.

Latency figures: for every sample that is new at a tick, (time the bones were set) - (the
sample's arrival stamp, the steady clock = time.monotonic_ns()); work per tick is the tick's own
duration. Both kept in bounded rings (live_status()["latency_ms"], ["work_ms"]).
"""
from __future__ import annotations

import collections
import os
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from . import blender_frames, connections, mapping as mapping_mod, retarget
from .armature import require_armature
from .core import require
from .errors import LiveError, MicroCapBlenderError, NotAnArmatureError, SourceError
from .sensor_assignment import MAX_SENSORS, default_assignment, parse_assignment  # noqa: F401 (public here too)

RING_S = 40.0              # seconds of drained samples kept for calibration (pose + motion)
FIND_HEADINGS_S = 20.0     # seconds of motion after the pose that find each sensor's own heading
STALE_S = 0.2              # a sensor whose latest sample is older than this counts as missing
STATS_KEPT = 200_000       # latency samples kept (about 60 s of 17 sensors at 100 Hz, plus)
TICKS_KEPT = 20_000
REDRAW_EVERY_S = 0.25      # how often the sidebar is asked to redraw while live
DRAIN_MAX = 4096           # samples taken per tick (the rest waits for the next)


@dataclass
class _Session:
    url: str
    source: object
    scene_name: str
    armature_name: str
    mapping: mapping_mod.Mapping
    plan: retarget.RetargetPlan
    frame_plan: retarget.FramePlan
    assignment: Dict[int, str]
    fps: float
    bones: List[str]                                   # plan's keyed bones, in plan order
    old_pose: Dict[str, tuple]                         # bone -> (rotation_mode, quaternion, location)
    solver: object                                     # microcap.solver.LiveSolver: the solve's state
    root_bone: Optional[str] = None                    # the bone taking the root motion, or None
    root_matrix: Optional[np.ndarray] = None           # (3, 3): its location = H-Anim translation @ it
    root_origin: Optional[np.ndarray] = None           # its location when live started
    root_up: Optional[np.ndarray] = None               # (3,) unit: the armature's up in its location
    ring: collections.deque = field(default_factory=collections.deque)
    last_arrival: np.ndarray = field(default_factory=lambda: np.zeros(MAX_SENSORS, np.int64))
    latency_sensor_ns: np.ndarray = field(default_factory=lambda: np.full(MAX_SENSORS, -1, np.int64))
    pending: Optional[dict] = None                     # countdown: {"pose", "due_ns", "seconds"}
    worlds: str = "auto"                               # the choice; the solver holds the resolved one
    finding_due_ns: Optional[int] = None               # per-sensor worlds: when the headings are due
    writer: object = None
    writer_source_id: int = 0
    take_path: Optional[str] = None
    message: str = ""
    warnings: List[str] = field(default_factory=list)
    latencies_ns: collections.deque = field(default_factory=lambda: collections.deque(maxlen=STATS_KEPT))
    work_ns: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TICKS_KEPT))
    ticks: int = 0
    posed_ticks: int = 0
    last_redraw: float = 0.0
    trace: Optional[list] = None                       # tests: per posed tick (readings, world)
    vmc_out: object = None                             # microcap.vmc_performer.VmcOut, or None


_session: Optional[_Session] = None
_last_message = ""          # why the last session ended (for the panel), kept after it ended


# ----------------------------------------------------------------------------------------------
# Starting and stopping


def is_running() -> bool:
    return _session is not None


def _scene_fps(scene) -> float:
    return float(scene.render.fps) / float(scene.render.fps_base or 1.0)


def start_live(armature_obj, url: str, mapping="auto", assignment=None, *, scene=None,
               packets: bool = True, register_timer: bool = True, trace: bool = False,
               root_motion: str = "foot-contact", restrict: bool = True, worlds: str = "auto",
               vmc_out: Optional[str] = None) -> dict:
    """Opens `url` (anything microcap.Source takes) and drives `armature_obj` through `mapping`
    (a mapping.Mapping, preset name or file, {joint: bone} dict, or "auto"). `assignment`: which
    segment each sensor id is on (parse_assignment). packets=True keeps raw packets so a take can
    be recorded. root_motion: "foot-contact" or "none" (module docstring). restrict: the dynamics
    model limits each joint's degrees of freedom (the default, as the bake); False poses every
    joint as its segment's sensor says. worlds: "auto", "shared" or "per-sensor" (module
    docstring). vmc_out: udp://HOST:PORT to send every posed tick's solved pose to as a VMC
    performer (Unity humanoid locals with the root; vmc_performer.VmcOut). The timer runs at
    the scene's frame rate. Raises NotAnArmatureError,
    MissingBonesError / MappingError, SourceError or LiveError before anything is changed.
    Returns live_status()."""
    global _session, _last_message
    import bpy

    if _session is not None:
        raise LiveError(f"a live session is already running ({_session.url} on "
                        f"'{_session.armature_name}'): stop it first")
    obj = require_armature(armature_obj, animated=True)
    scene = scene or bpy.context.scene
    if isinstance(mapping, str) and mapping == "auto" or mapping is None:
        resolved = mapping_mod.auto_detect(obj).mapping
    else:
        resolved = mapping_mod.check(mapping, obj)
    sensors = parse_assignment(assignment)
    if root_motion not in ("foot-contact", "none"):
        raise LiveError(f"root_motion must be 'foot-contact' or 'none', got {root_motion!r}")
    if worlds not in ("auto", "shared", "per-sensor"):
        raise LiveError(f"worlds must be 'auto', 'shared' or 'per-sensor', got {worlds!r}")
    if not isinstance(url, str) or not url.strip():
        raise SourceError("no source URL given (udp://HOST:PORT, serial:///dev/tty..., file://PATH, "
                          "usb://VID:PID, hid://VID:PID)")
    microcap = require()
    skeleton = microcap.load_skeleton("hanim/loa1")
    plan = retarget.plan(obj, resolved, skeleton, list(skeleton.joint_names), skeleton.rest_positions)
    fps = _scene_fps(scene)
    try:
        source = microcap.Source(url.strip(), packets=bool(packets))
    except (ValueError, OSError, RuntimeError) as exc:
        raise SourceError(f"cannot open source '{url}': {exc}") from None
    bones = retarget.frame_plan(plan).names
    old_pose = {}
    for n in bones:
        pb = obj.pose.bones[n]
        old_pose[n] = (pb.rotation_mode, tuple(pb.rotation_quaternion), tuple(pb.location))
    root_bone = next((b.name for b in plan.bones if b.root and b.keyed), None)
    if root_motion == "none":
        root_bone = None
    try:
        if microcap.pose_source.is_pose_protocol(source.protocol):  # VMC: the sender solved it
            solver = microcap.pose_source.PoseLiveSolver(skeleton, source.protocol,
                                                         root_motion=root_bone is not None)
            if assignment is None:  # its "sensors" are the bones LOA-1 takes, by their names
                sender = microcap.pose_source.pose_skeleton(source.protocol)
                used = set(sender["joints"].values())
                sensors = {i: name for i, name in enumerate(sender["bones"]) if name in used}
        else:
            solver = microcap.solver.LiveSolver(skeleton, restrict=restrict, root_motion=root_bone is not None)
        sender_out = microcap.vmc_performer.VmcOut(skeleton, vmc_out.strip()) if vmc_out else None
    except Exception:
        source.close()  # nothing is left running when the start fails
        raise
    _session = _Session(url=url.strip(), source=source, scene_name=scene.name, armature_name=obj.name,
                        mapping=resolved, plan=plan, frame_plan=retarget.frame_plan(plan),
                        assignment=sensors, fps=fps, bones=bones, old_pose=old_pose, solver=solver,
                        trace=[] if trace else None, root_bone=root_bone, worlds=worlds,
                        vmc_out=sender_out)
    if root_bone is not None:
        # retarget.root_location is linear in the translation: its rows for the unit vectors.
        _session.root_matrix = np.asarray(retarget.root_location(plan, np.eye(3)), np.float64)
        _session.root_origin = np.array(obj.pose.bones[root_bone].location, np.float64)
        if plan.feet:  # its height from the rig's posed feet, as the bake's (feet_lift)
            _session.root_up = np.asarray(retarget.root_location(plan, np.zeros((1, 3)), np.ones(1))[0], np.float64)
    _last_message = ""
    for n in bones:
        obj.pose.bones[n].rotation_mode = "QUATERNION"
    if register_timer and not bpy.app.timers.is_registered(tick):
        bpy.app.timers.register(tick, first_interval=0.0)
    return live_status()


def stop_live(reason: str = "stopped", restore_pose: bool = False) -> Optional[dict]:
    """Stops the session (closes the source and its thread, finishes a take being recorded,
    unregisters the timer). Safe to call when none runs. Returns the final live_status() (None
    when nothing ran). restore_pose puts the bones back as they were at start."""
    global _session, _last_message
    import bpy

    s = _session
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)
    if s is None:
        return None
    final = live_status()
    _session = None
    _last_message = reason
    try:
        if s.writer is not None:
            _finish_take(s)
    finally:
        try:
            s.source.close()
            if s.vmc_out is not None:
                s.vmc_out.close()
        finally:
            if restore_pose:
                obj = bpy.data.objects.get(s.armature_name)
                if obj is not None and obj.type == "ARMATURE":
                    for n, (mode, q, loc) in s.old_pose.items():
                        pb = obj.pose.bones.get(n)
                        if pb is not None:
                            pb.rotation_quaternion = q
                            pb.rotation_mode = mode
                            pb.location = loc
    final["running"] = False
    final["message"] = reason
    return final


# ----------------------------------------------------------------------------------------------
# The timer


def tick() -> Optional[float]:
    """The bpy.app.timers callback: one frame from the source onto the armature. Returns the
    interval to the next call (1 / scene fps), or None (unregisters) when no session runs."""
    s = _session
    if s is None:
        return None
    t0 = time.perf_counter_ns()
    try:
        _tick(s)
    except Exception as exc:  # never let an exception escape into Blender's timer loop
        stop_live(f"live stopped: {type(exc).__name__}: {exc}")
        return None
    if _session is None:
        return None
    s.work_ns.append(time.perf_counter_ns() - t0)
    s.ticks += 1
    return 1.0 / s.fps


def _tick(s: _Session) -> None:
    import bpy

    obj = bpy.data.objects.get(s.armature_name)
    if obj is None or obj.type != "ARMATURE":
        stop_live(f"live stopped: armature '{s.armature_name}' is no longer in the file")
        return
    fresh, packets = _drain(s)
    _record(s, fresh, packets)
    if s.pending is not None and time.monotonic_ns() >= s.pending["due_ns"]:
        pending, s.pending = s.pending, None
        try:
            calibrate_now(pending["pose"], pending["seconds"])
        except MicroCapBlenderError as exc:
            s.message = f"calibration failed: {exc}"
    if s.solver.tracker is not None:
        _track_headings(s, fresh)
    if s.solver.calibrated:
        _pose(s, obj)
    now_s = time.monotonic()
    if now_s - s.last_redraw >= REDRAW_EVERY_S:
        s.last_redraw = now_s
        _redraw_sidebars()


def _drain(s: _Session):
    """What the source received since the last tick: (samples, keeping the last RING_S in the
    ring for calibration; raw packets, or None when the source keeps none)."""
    fresh = s.source.drain(DRAIN_MAX)
    if len(fresh["sensor_id"]):
        s.ring.append(fresh)
        _trim_ring(s, fresh["arrival_ns"][-1])
    packets = s.source.drain_packets() if s.source.keeps_packets else None
    return fresh, packets


def _record(s: _Session, fresh: dict, packets) -> None:
    """The drained samples and packets into the take being recorded, if one is."""
    if s.writer is None:
        return
    if packets is not None:
        s.writer.append_packets(s.writer_source_id, packets)
    if len(fresh["sensor_id"]):
        s.writer.append(s.writer_source_id, fresh)


def _pose(s: _Session, obj) -> None:
    """Solves the latest reading of every sensor (one older than STALE_S counts as missing) and
    sets the bones: rotations, and the root bone's location with root motion. Keeps the latency
    of every sample that is new since the last tick."""
    latest = s.source.latest()
    ids = latest["sensor_id"].astype(np.int64)
    arrival = latest["arrival_ns"]
    fresh = time.monotonic_ns() - arrival <= int(STALE_S * 1e9)
    if getattr(s.solver, "pose_source", False):  # its samples are bones, with positions
        pose = s.solver.solve(ids, latest["orientation"], fresh, latest["fields"], latest["position"])
    else:
        pose = s.solver.solve(ids, latest["orientation"], fresh)
    local, bone_pose = retarget.solve_frame_pose(s.frame_plan, pose.world_rotations)
    wxyz = blender_frames.xyzw_to_wxyz(local).tolist()
    bones = obj.pose.bones
    for n, q in zip(s.bones, wxyz):
        pb = bones.get(n)
        if pb is not None:
            pb.rotation_quaternion = q
    if pose.root_translation is not None:
        pb = bones.get(s.root_bone)
        if pb is not None:
            location = s.root_origin + pose.root_translation @ s.root_matrix
            if s.root_up is not None:  # the vertical: the lift that stands the posed feet on the floor
                lift = retarget.feet_lift(s.plan, bone_pose)[0]
                location += (lift - location @ s.root_up) * s.root_up
            pb.location = location.tolist()
    if s.vmc_out is not None:
        s.vmc_out.send(pose.world_rotations, pose.root_translation)
    done = time.monotonic_ns()
    use = pose.used
    new = use & (arrival > s.last_arrival[ids])
    if new.any():
        lat = done - arrival[new]
        s.latencies_ns.extend(lat.tolist())
        s.latency_sensor_ns[ids[new]] = lat
    s.last_arrival[ids] = np.maximum(s.last_arrival[ids], arrival)
    s.posed_ticks += 1
    if s.trace is not None:
        s.trace.append({"readings": pose.readings.copy(), "world": pose.world_rotations.copy(),
                        "set_ns": done, "sensor_id": ids[use].copy(),
                        "counter": latest["counter"][use].copy()})


def _trim_ring(s: _Session, newest_ns: int) -> None:
    limit = newest_ns - int(RING_S * 1e9)
    while s.ring and s.ring[0]["arrival_ns"][-1] < limit:
        s.ring.popleft()


def _redraw_sidebars() -> None:
    import bpy
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for window in wm.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


# ----------------------------------------------------------------------------------------------
# Calibration


def _need_session() -> _Session:
    if _session is None:
        raise LiveError("no live session is running: start one first")
    return _session


def _ring_frames(s: _Session, seconds: float):
    """The last `seconds` of the ring as microcap.frames.Frames (assigned sensors only)."""
    if not s.ring:
        raise LiveError("no samples have arrived from the source yet: nothing to calibrate on")
    samples = {k: np.concatenate([c[k] for c in s.ring]) for k in s.ring[0]}
    since = samples["arrival_ns"][-1] - int(seconds * 1e9)
    try:
        return require().frames.frames_from_samples(samples, s.assignment, s.source.protocol, since)
    except ValueError as exc:
        raise LiveError(f"the last {seconds:g} s of samples: {exc}") from None


def calibrate_now(pose: str = "tpose", seconds: float = 1.0,
                  find_headings_s: float = FIND_HEADINGS_S) -> dict:
    """Calibrates on the last `seconds` of live samples, the performer holding `pose` (a rig
    pose: "tpose" or "npose"). Replaces the session's calibration; the heading stays the
    session's (heading_reset() changes it). With per-sensor worlds the pose alone cannot tell a
    sensor's heading from its mounting: the performer then moves (walks, swings the arms) for
    find_headings_s, after which the heading estimator, fed every tick, finds every sensor's
    heading from the pose and that motion and follows each one's drift from then on
    (LiveSolver.track_headings; the pose's calibration poses meanwhile). Returns live_status()."""
    s = _need_session()
    pose = pose.lower()
    frames = _ring_frames(s, seconds)
    try:
        s.solver.worlds = require().worlds.resolve_worlds(s.worlds, frames)
        cal = s.solver.calibrate(frames, pose)
    except (ValueError, KeyError) as exc:
        raise LiveError(f"calibration ({pose}) failed: {exc}") from None
    s.warnings = list(cal.warnings)
    s.message = f"calibrated ({pose}) on {len(frames.times)} frames of {len(cal.sensors)} sensors"
    s.finding_due_ns = None
    if s.solver.worlds == "per-sensor":
        end = int(s.ring[-1]["arrival_ns"][-1])
        since = end - int(seconds * 1e9)
        samples = {k: np.concatenate([c[k] for c in s.ring]) for k in s.ring[0]}
        keep = samples["arrival_ns"] >= since
        s.solver.track_headings({k: v[keep] for k, v in samples.items()}, since, end, pose,
                                find_headings_s)
        s.finding_due_ns = time.monotonic_ns() + int(find_headings_s * 1e9)
        s.message += (f"; now move (walk, swing the arms) for {find_headings_s:g} s: each sensor's "
                      f"own heading is found from it")
    return live_status()


def _track_headings(s: _Session, fresh: dict) -> None:
    """Per-sensor worlds: this tick's samples into the heading estimator (LiveSolver.feed_headings);
    says when it found the headings or why it could not."""
    try:
        result = s.solver.feed_headings(fresh)
    except Exception as exc:  # the estimator failing ends the estimate, not the live session
        s.solver.tracker, result = None, f"{type(exc).__name__}: {exc}"
    if result == "calibrated":
        s.finding_due_ns = None
        cal = s.solver.calibration
        s.warnings = list(cal.warnings)
        s.message = (f"found each sensor's own heading ({cal.pose} and the motion after it); "
                     f"drift followed from now on")
    elif result:
        s.finding_due_ns = None
        s.message = f"finding the sensors' own headings failed: {result}"


def start_calibration(pose: str = "tpose", countdown_s: float = 3.0, seconds: float = 1.0) -> dict:
    """Calibrates after a countdown, checked by the timer (never sleeps): at countdown end the
    last `seconds` are used. countdown_s 0 calibrates now."""
    s = _need_session()
    pose_names = s.solver.skeleton.pose_names
    if pose.lower() not in pose_names:
        raise LiveError(f"no calibration pose '{pose}' (poses: {', '.join(pose_names)})")
    if countdown_s <= 0:
        return calibrate_now(pose, seconds)
    s.pending = {"pose": pose.lower(), "seconds": float(seconds),
                 "due_ns": time.monotonic_ns() + int(countdown_s * 1e9)}
    s.message = f"hold the {pose} pose"
    return live_status()


def cancel_calibration() -> None:
    if _session is not None:
        _session.pending = None


def heading_reset() -> float:
    """Turns the sensors' world about the vertical so that the performer's current facing (the
    solved root's forward axis, H-Anim +Z) becomes forward. Returns the turn in degrees."""
    s = _need_session()
    try:
        turned = s.solver.heading_reset()
    except ValueError as exc:
        raise LiveError(str(exc)) from None
    s.message = f"heading reset: turned {turned:.1f} deg"
    return turned


def reset_headings(pose: Optional[str] = None, seconds: float = 1.0) -> dict:
    """Reset Headings: the performer has held `pose` (default: the calibration's) for the last
    `seconds`; every sensor's heading offset is set from it, the mountings kept
    (LiveSolver.reset_headings). Only for sensors without a shared world. Returns live_status()."""
    s = _need_session()
    if not s.solver.calibrated:
        raise LiveError("reset headings needs a calibrated session (calibrate first)")
    if s.solver.worlds != "per-sensor":
        raise LiveError("reset headings is for sensors without a shared world (worlds per-sensor); "
                        "these share one: use Heading Reset to turn the performer's facing")
    pose = (pose or s.solver.calibration.pose).lower()
    frames = _ring_frames(s, seconds)
    try:
        change = s.solver.reset_headings(frames, pose)
    except ValueError as exc:
        raise LiveError(str(exc)) from None
    names = s.solver.headings.names
    done = np.flatnonzero(np.isfinite(change))
    worst = int(done[np.argmax(np.abs(change[done]))])
    s.message = (f"headings reset ({pose}): {len(done)} of {len(names)} sensors, the largest turn "
                 f"{change[worst]:.1f} deg ({names[worst]})")
    return live_status()


def nudge(sensor: str, axis, degrees: float) -> None:
    """Turns one sensor's mounting (by segment or sensor name) by `degrees` about `axis` in its
    segment's frame (Calibration.nudge)."""
    s = _need_session()
    try:
        s.solver.nudge(sensor, axis, degrees)
    except KeyError as exc:
        raise LiveError(str(exc.args[0])) from None
    except ValueError as exc:
        raise LiveError(str(exc)) from None


# ----------------------------------------------------------------------------------------------
# Recording


def default_take_path() -> str:
    """A new take file beside the saved .blend: <blend stem>-YYYYmmdd-HHMMSS.mctake."""
    import bpy
    if not bpy.data.filepath:
        raise LiveError("save the .blend file first: takes are recorded beside it (or give a path)")
    folder = os.path.dirname(bpy.data.filepath)
    stem = os.path.splitext(os.path.basename(bpy.data.filepath))[0]
    path = os.path.join(folder, f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}.mctake")
    n = 1
    while os.path.exists(path):
        path = os.path.join(folder, f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}-{n}.mctake")
        n += 1
    return path


def start_recording(path: Optional[str] = None) -> str:
    """Starts writing every sample (and raw packet, when the source keeps them) to a new take
    (microcap.TakeWriter), sensors labelled with their segments. Returns the path."""
    s = _need_session()
    if s.writer is not None:
        raise LiveError(f"already recording to {s.take_path}")
    microcap = require()
    path = os.path.abspath(path or default_take_path())
    if os.path.exists(path):
        raise LiveError(f"{path} already exists; a take is never overwritten")
    try:
        writer = microcap.TakeWriter(path, {"recorded_by": "microcap_blender live", "url": s.url})
    except microcap.TakeError as exc:
        raise LiveError(str(exc)) from None
    sid = writer.add_source(s.url, s.source.protocol)
    for key, seg in s.assignment.items():
        writer.label_sensor(sid, key, name=f"sensor {key}", segment=seg)
    s.writer, s.writer_source_id, s.take_path = writer, sid, path
    s.message = f"recording to {path}"
    return path


def _finish_take(s: _Session) -> str:
    writer, s.writer = s.writer, None
    try:
        rest = s.source.drain()
        if len(rest["sensor_id"]):
            writer.append(s.writer_source_id, rest)
        if s.source.keeps_packets:
            writer.append_packets(s.writer_source_id, s.source.drain_packets())
    finally:
        writer.close()
    cal = s.solver.calibration
    if cal is not None:
        require().take.add_calibration(writer.path, f"live {cal.pose}", cal.to_json())
    return writer.path


def stop_recording() -> str:
    """Finishes the take being recorded; returns its path."""
    s = _need_session()
    if s.writer is None:
        raise LiveError("not recording")
    path = _finish_take(s)
    s.message = f"take saved: {path}"
    return path


# ----------------------------------------------------------------------------------------------
# Status


def _percentiles(values, scale):
    if not values:
        return {"median": None, "p99": None, "max": None, "count": 0}
    a = np.fromiter(values, np.float64, len(values)) * scale
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "count": int(len(a))}


def live_status() -> dict:
    """The session's state for the panel and tests: url, armature, calibration, recording,
    countdown, worlds (the resolved choice once calibrated), and per sensor {sensor_id, segment,
    rate_hz, missing, age_s, latency_ms (now - arrival of the sample last used), stillness_deg,
    quality, heading_deg and drift_deg_per_min (per-sensor worlds, else None)}; latency_ms /
    work_ms statistics;
    per connected device (a SlimeVR tracker) its link, battery and last reconnect
    (connections.describe)."""
    s = _session
    if s is None:
        return {"running": False, "message": _last_message, "sensors": [], "connections": []}
    st = s.source.status()
    calibration = s.solver.calibration
    cal = dict(zip(s.solver.sensor_ids, calibration.sensors)) if calibration is not None else {}
    own = s.solver.worlds == "per-sensor" and calibration is not None
    headings = dict(zip(s.solver.sensor_ids, s.solver.headings.describe())) if own else {}
    pose_source = getattr(s.solver, "pose_source", False)  # bones of a sender's skeleton (VMC)
    sensors = []
    seen = set()
    for x in st["sensors"]:
        sid = int(x["sensor_id"])
        seen.add(sid)
        sc = cal.get(sid)
        lat = int(s.latency_sensor_ns[sid]) if sid < MAX_SENSORS else -1
        sensors.append({
            "sensor_id": sid, "segment": s.assignment.get(sid), "rate_hz": float(x["rate_hz"]),
            "missing": int(x["missing"]), "samples": int(x["samples"]), "age_s": float(x["age_s"]),
            "latency_ms": lat * 1e-6 if lat >= 0 else None,
            "stillness_deg": float(sc.stillness_deg) if sc is not None else None,
            "quality": _quality(sc) if sc is not None else (
                "pose source" if pose_source else "not calibrated" if s.assignment.get(sid) else "not assigned"),
            "heading_deg": headings[sid]["offset_deg"] if sid in headings else None,
            "drift_deg_per_min": headings[sid]["drift_deg_per_min"] if sid in headings else None,
        })
    for sid, seg in sorted(s.assignment.items()):
        if sid not in seen:
            sensors.append({"sensor_id": sid, "segment": seg, "rate_hz": 0.0, "missing": 0, "samples": 0,
                            "age_s": -1.0, "latency_ms": None, "stillness_deg": None,
                            "quality": "no samples", "heading_deg": None, "drift_deg_per_min": None})
    countdown = None
    if s.pending is not None:
        countdown = max(0.0, (s.pending["due_ns"] - time.monotonic_ns()) * 1e-9)
    return {
        "running": True, "url": s.url, "local_port": int(s.source.local_port), "armature": s.armature_name, "mapping": s.mapping.name,
        "state": st["state"], "source_message": st["message"], "fps": s.fps,
        "calibrated": bool(s.solver.calibrated),  # a pose source's sender calibrates
        "pose": calibration.pose if calibration is not None else None,
        "heading_deg": s.solver.heading_deg, "countdown_s": countdown,
        "worlds": s.solver.worlds if calibration is not None else s.worlds,
        "countdown_pose": s.pending["pose"] if s.pending else None,
        "finding_headings_s": (max(0.0, (s.finding_due_ns - time.monotonic_ns()) * 1e-9)
                               if s.finding_due_ns is not None else None),
        "recording": s.writer is not None, "take_path": s.take_path,
        "message": s.message, "warnings": list(s.warnings), "ticks": s.ticks,
        "posed_ticks": s.posed_ticks, "sensors": sorted(sensors, key=lambda d: d["sensor_id"]),
        "connections": connections.describe_all(st["connections"], s.assignment),
        "latency_ms": _percentiles(s.latencies_ns, 1e-6), "work_ms": _percentiles(s.work_ns, 1e-6),
    }


def _quality(sc) -> str:
    if sc.samples == 0:
        return "no reading in the pose"
    if sc.stillness_deg > 2.0:
        return f"moved {sc.stillness_deg:.1f} deg"
    return "good"


# ----------------------------------------------------------------------------------------------
# Registration: the handlers this module adds (the timer is added by start_live)


def _on_load_pre(*_args):
    stop_live("live stopped: another file is being loaded")


def _ours(handler) -> bool:
    return handler is _on_load_pre or (getattr(handler, "__name__", "") == "_on_load_pre"
                                       and getattr(handler, "__module__", "") == __name__)


def register():
    import bpy
    # persistent: kept across file loads, so every later load stops a session too.
    bpy.app.handlers.persistent(_on_load_pre)
    if not any(_ours(h) for h in bpy.app.handlers.load_pre):
        bpy.app.handlers.load_pre.append(_on_load_pre)


def unregister():
    import bpy
    stop_live("the add-on was disabled")
    for h in list(bpy.app.handlers.load_pre):
        if _ours(h):
            bpy.app.handlers.load_pre.remove(h)
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)
