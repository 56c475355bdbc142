# SPDX-License-Identifier: GPL-3.0-or-later
"""`microcap convert`: any recording into a solved H-Anim motion (BVH or CSV).

    convert("walk.mctake", "walk.bvh", calibrate="tpose", root_motion="foot-contact")

Inputs: a take (.mctake, or any SQLite take), a raw capture as a source URL
(`file://capture.bin?protocol=xbus`), MVNX (its own solved segments by default, or its raw sensor
orientations with from_="sensors"), and the recordings the importers read (Xsens DOT CSV,
OpenSense/MTw text via its mapping .xml). Outputs: .bvh (write_bvh) and .csv (write_csv).

Every step is a plain function (frames.py, calibration.py, solver.py, root_motion.py, motion.py,
bvh.py), so scripts, tests, the add-on and `blender --background` run exactly what the command
line does.
"""
from __future__ import annotations

import os
import tempfile
import urllib.parse
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional

import numpy as np

from .bvh import write_bvh
from .calibration import Calibration, SensorCalibration, calibrate
from .frames import Frames, frames_from_take
from .heading import world_to_hanim
from .importers.mvnx import motion_from_mvnx, mvnx_not_captured
from .motion import Motion, write_csv
from .pose_source import take_pose_motion, take_pose_protocol
from .rig import load_skeleton
from .root_motion import foot_contact_root_motion
from .solver import SolveFlags, solve
from .take import TakeError, read_take
from .guided_step import GUIDED_STEPS
from .worlds import WORLDS, Worlds, estimate_worlds, resolve_worlds, shared_world_warning

CALIBRATIONS = ("tpose", "npose", "none")
ROOT_MOTIONS = ("none", "foot-contact")
FILTERS = ("off", "smooth", "predict")


class ConvertError(ValueError):
    """An input that cannot be converted; the message names the file and the problem."""


@dataclass
class ConvertOptions:
    rig: str = "hanim/loa1"
    calibrate: str = "tpose"          # a pose of the rig, or "none" (straps taken as aligned)
    root_motion: str = "none"
    filter_mode: str = "off"
    amount: float = 0.5
    source: str = "auto"              # MVNX: "segments" (the file's solve) or "sensors"
    rate_hz: Optional[float] = None   # output frame rate (default: the fastest sensor's)
    restrict: bool = True             # the dynamics model's degrees of freedom and limits
    heading_deg: Optional[float] = None
    height: Optional[float] = None    # subject height, metres (rig scaled to it)
    segment_lengths: Dict[str, float] = field(default_factory=dict)
    assignment: Dict[str, str] = field(default_factory=dict)  # sensor name or id -> segment
    # Find every sensor's segment from the pose and the motion after it (auto_assign.py), over
    # what the take says; refused when two sensors cannot be told apart.
    auto_assign: bool = False
    # Hand corrections of single mountings: (sensor name or segment, axis (3,), degrees).
    nudges: List[tuple] = field(default_factory=list)
    save_calibration: bool = False    # a take as input: store the calibration in it
    calibration_window_s: Optional[tuple] = None  # (start, end) seconds of the held pose
    worlds: str = "auto"              # auto, shared or per-sensor (worlds.py)
    guided_step: str = "none"         # the step done after the pose (guided_step.py): nsquat


@dataclass
class ConvertResult:
    motion: Motion
    calibration: Optional[Calibration]
    warnings: List[str]
    frames_with_missing_sensors: int
    frames_limited: int
    worlds: Optional[Worlds] = None   # per-sensor headings, when the sensors have their own
    not_captured: List[str] = field(default_factory=list)  # joints the recording has nothing for


def _input_kind(path: str) -> str:
    if path.startswith("file://"):
        return "capture"
    lower = path.lower()
    if lower.endswith(".mvnx"):
        return "mvnx"
    if os.path.isdir(path) or lower.endswith((".csv", ".xml", ".txt")):
        return "import"
    return "take"


def _take_from_capture(url: str, take_path: str) -> None:
    """A raw capture (file://PATH?protocol=NAME) decoded into a take, as `microcap record` would."""
    from ._core import Source
    from .take import TakeWriter

    parsed = urllib.parse.urlsplit(url)
    if "protocol" not in urllib.parse.parse_qs(parsed.query):
        raise ConvertError(f"{url}: name the capture's protocol (file://PATH?protocol=xbus)")
    source = Source(url)
    with TakeWriter(take_path, {"source": url}) as take:
        source_id = take.add_source(url, source.protocol)
        while True:
            take.append(source_id, source.drain())
            status = source.status()
            if status["state"] in ("finished", "failed"):
                break
        source.close()
        take.append(source_id, source.drain())
    if status["state"] == "failed":
        raise ConvertError(f"{url}: {status['message']}")


def load_frames(path: str, options: ConvertOptions, workdir: str) -> Frames:
    kind = _input_kind(path)
    take_path = path
    if kind == "capture":
        take_path = os.path.join(workdir, "capture.mctake")
        _take_from_capture(path, take_path)
    elif kind in ("import", "mvnx"):
        from .importers import import_file, import_xsens_dot_csv

        take_path = os.path.join(workdir, "import.mctake")
        entries = os.listdir(path) if os.path.isdir(path) else []
        csvs = sorted(os.path.join(path, e) for e in entries if e.lower().endswith(".csv"))
        if csvs and not any(e.lower().endswith(".xml") for e in entries):
            import_xsens_dot_csv(csvs, take_path)
        else:
            import_file(path, take_path)
    elif not os.path.isfile(path):
        raise ConvertError(f"{path}: no such file")
    take = read_take(take_path)
    frames = frames_from_take(take, rate_hz=options.rate_hz, assignment=options.assignment)
    if options.auto_assign:
        frames = _auto_assigned(path, frames, options)
    if not any(frames.segments):
        raise ConvertError(f"{path}: no sensor is assigned to a segment (sensors: "
                           f"{', '.join(frames.names)}); assign them with --assign NAME=SEGMENT")
    return frames


def _auto_assigned(path: str, frames: Frames, options: ConvertOptions) -> Frames:
    """The frames with every sensor's segment found by auto_assign (ConvertOptions.auto_assign)."""
    from .auto_assign import AssignError, auto_assign, describe_ambiguity

    if options.calibrate == "none":
        raise ConvertError(f"{path}: --assign auto finds the sensors from the calibration pose; "
                           f"give one (--calibrate tpose or npose)")
    try:
        found = auto_assign(load_skeleton(options.rig), frames, pose=options.calibrate)
    except AssignError as exc:
        raise ConvertError(f"{path}: --assign auto: {exc}") from None
    if found.ambiguous:
        raise ConvertError(f"{path}: --assign auto: {describe_ambiguity(found)}")
    frames.segments = [found.assignment[name] for name in frames.names]
    return frames


def _uncalibrated(skeleton, frames: Frames, heading_deg: float) -> Calibration:
    """Straps taken as aligned with their segments: q_SB = identity."""
    f = frames.assigned()
    sensors = [SensorCalibration(n, s, np.float32([0, 0, 0, 1]), float("nan"), 0, 0.0)
               for n, s in zip(f.names, f.segments)]
    return Calibration("none", heading_deg, False, world_to_hanim(heading_deg), (0, 0), sensors, [])


def convert(input_path: str, output_path: Optional[str], options: Optional[ConvertOptions] = None,
            progress: Optional[Callable[[str], None]] = None) -> ConvertResult:
    """Solves `input_path` and writes `output_path` (.bvh or .csv; None: only return it)."""
    options = options or ConvertOptions()
    say = progress or (lambda message: None)
    if options.root_motion not in ROOT_MOTIONS:
        raise ConvertError(f"root motion '{options.root_motion}': expected {' or '.join(ROOT_MOTIONS)}")
    if options.filter_mode not in FILTERS:
        raise ConvertError(f"filter '{options.filter_mode}': expected {', '.join(FILTERS)}")
    if options.worlds not in WORLDS:
        raise ConvertError(f"worlds '{options.worlds}': expected {', '.join(WORLDS)}")
    if options.guided_step not in GUIDED_STEPS:
        raise ConvertError(f"guided step '{options.guided_step}': expected {', '.join(GUIDED_STEPS)}")
    if output_path is not None and not output_path.lower().endswith((".bvh", ".csv")):
        raise ConvertError(f"{output_path}: the output must end in .bvh or .csv")
    kind = _input_kind(input_path)
    warnings: List[str] = []
    calibration = None
    worlds = None
    not_captured: List[str] = []
    try:
        if kind == "mvnx":
            not_captured = mvnx_not_captured(input_path)
            if not_captured:
                warnings.append(f"{input_path}: an UpperBody MVN recording: {', '.join(not_captured)} "
                                f"not captured, held at rest")
        if kind == "mvnx" and options.source in ("auto", "segments"):
            say(f"{input_path}: the file's own solved segments (use --from sensors to solve its sensors)")
            motion = motion_from_mvnx(input_path, rig=options.rig)
            missing = limited = 0
        elif kind == "take" and take_pose_protocol(input_path):
            say(f"{input_path}: a pose source's take ({take_pose_protocol(input_path)}): the "
                f"sender's own solved skeleton, from its packets (no calibration)")
            skeleton = load_skeleton(options.rig, options.height, options.segment_lengths)
            motion = take_pose_motion(input_path, skeleton)
            missing = limited = 0
        else:
            skeleton = load_skeleton(options.rig, options.height, options.segment_lengths)
            with tempfile.TemporaryDirectory(prefix="microcap-convert-") as workdir:
                frames = load_frames(input_path, options, workdir)
            say(f"{input_path}: {len(frames.times)} frames at {1 / frames.frame_time:.1f} Hz from "
                f"{sum(1 for s in frames.segments if s)} assigned sensors")
            mode = resolve_worlds(options.worlds, frames)
            if mode == "per-sensor" and options.calibrate == "none":
                if options.worlds == "per-sensor":
                    raise ConvertError(f"{input_path}: --worlds per-sensor finds each sensor's "
                                       f"heading from a calibration pose; give one (--calibrate "
                                       f"tpose or npose)")
                mode = "shared"
            if mode == "shared":
                warnings += shared_world_warning(frames)
                if options.guided_step != "none":
                    warnings.append(f"guided step {options.guided_step}: not used, the sensors "
                                    f"share one world (it pins per-sensor headings)")
            if options.calibrate == "none":
                calibration = _uncalibrated(skeleton, frames.assigned(skeleton), options.heading_deg or 0.0)
                warnings += frames.warnings
            else:
                window = None
                if options.calibration_window_s is not None:
                    start, end = options.calibration_window_s
                    window = (int(round(start / frames.frame_time)),
                              min(len(frames.times), int(round(end / frames.frame_time))))
                if mode == "per-sensor":
                    say(f"{input_path}: each sensor's own heading, from the {options.calibrate} "
                        f"pose and the motion after it")
                    worlds = estimate_worlds(skeleton, frames, options.calibrate, window=window,
                                             heading_deg=options.heading_deg,
                                             step=options.guided_step)
                    frames = worlds.apply(frames)
                    calibration = worlds.calibration
                    for w in worlds.sensors:
                        say(f"  {w.name} ({w.segment}): heading {w.heading_deg:+.1f} deg against "
                            f"{worlds.segments[worlds.reference]}, 1 sigma {w.sigma_deg:.1f} deg, "
                            f"drift {w.drift_deg_per_min:+.2f} deg/min"
                            + (f", from the guided step alone {w.step_sigma_deg:.1f} deg"
                               if w.step_sigma_deg == w.step_sigma_deg else ""))
                else:
                    calibration = calibrate(skeleton, frames, options.calibrate,
                                            heading_deg=options.heading_deg, window=window)
                say(f"calibrated in the {options.calibrate} pose over frames {calibration.window[0]}-"
                    f"{calibration.window[1]}, heading {calibration.heading_deg:.1f} deg")
            for sensor, axis, degrees in options.nudges:
                calibration.nudge(sensor, axis, degrees)
            if options.save_calibration:
                if kind != "take":
                    raise ConvertError(f"{input_path}: only a take keeps a calibration (import "
                                       f"or record it into one first)")
                from .take import add_calibration
                add_calibration(input_path, calibration.pose, calibration.to_json())
            warnings += calibration.warnings
            solved = solve(skeleton, calibration, frames, restrict=options.restrict,
                           filter_mode=options.filter_mode, amount=options.amount)
            root = None
            if options.root_motion == "foot-contact":
                root, _ = foot_contact_root_motion(skeleton, solved["world_rotations"],
                                                   solved["world_positions"])
            motion = Motion.from_local(skeleton, frames.times, solved["local_rotations"], root,
                                       flags=solved["flags"])
            missing = int(np.count_nonzero(solved["flags"] & SolveFlags.SENSOR_MISSING))
            limited = int(np.count_nonzero(solved["flags"] & SolveFlags.LIMITED))
    except ConvertError:
        raise
    except (TakeError, ValueError, KeyError) as exc:  # MotionError is a ValueError
        message = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        raise ConvertError(message if message.startswith(input_path) else f"{input_path}: {message}") from exc
    if output_path is not None:
        total = motion.frame_count

        def report(done, all_frames=total):
            if done == all_frames or done % 10000 == 0:
                say(f"writing {output_path}: {done}/{all_frames} frames")

        if output_path.lower().endswith(".bvh"):
            write_bvh(motion, output_path, progress=report)
        else:
            write_csv(motion, output_path)
    return ConvertResult(motion, calibration, warnings, missing, limited, worlds, not_captured)
