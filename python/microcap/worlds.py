# SPDX-License-Identifier: GPL-3.0-or-later
"""Each sensor's own world (docs/calibration.md, "Sensors without a shared north"). Sensors whose
fusion has no magnetometer (SlimeVR, BNO08x in RVC or game-rotation mode, MicroCap records
flagged "own heading") each report

    R_i(t) = Z(δ_i(t)) R̄_i(t)

with R̄_i in one shared Z-up world and δ_i(t) the sensor's own heading: anything at boot, drifting
after. Only differences matter, so δ_i is found relative to a reference sensor (the pelvis, or
the root-most sensed segment); Z(-δ_i) R_i then turns the take into a shared-world one, and the
calibration of the mountings, the performer's heading, the solve and root motion run on it as
they are.

    worlds = estimate_worlds(skeleton, frames, "tpose")     # headings at calibration and drift
    frames = worlds.apply(frames)                           # readings in the reference's world
    cal = calibrate(skeleton, frames, "tpose")              # as for any shared-world take

Stage one (calibration_headings.py) finds each sensor's heading at calibration from the motion
after the pose; stage two (drift.py) follows each one through the take.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from . import qmath
from .calibration import calibrate, find_still_window
from .calibration_headings import CAL_FRAMES, CAL_SECONDS, calibration_headings, mean_rotation, motion_after
from .drift import SUB_HZ, smooth_drift, subsample_step, twist_centres_at
from .joint_accel import EdgeAccel, centre_terms
from .frames import NO_SHARED_HEADING, Frames
from .guided_step import guided_step, pose_window
from .joint_constraints import CORR_S, edge_components, turn_about_z, wrap

WORLDS = ("auto", "shared", "per-sensor")
# A heading pinned worse than this (1 sigma, degrees) is reported, with what to do.
UNPINNED_DEG = 10.0
# A sensor whose turn since the pose differs from its parent's by less than this (degrees, in 95 %
# of the motion read) moved too little against it to pin anything: the priors alone (the twist's)
# would otherwise give it a sigma it has not earned.
STILL_JOINT_DEG = 3.0
MIN_MOTION_S = 5.0      # of motion after the pose, at least


def resolve_worlds(mode: str, frames: Frames) -> str:
    """"shared" or "per-sensor" for a --worlds choice: auto is per-sensor when any assigned sensor
    says it has no magnetometer (its protocol, frames.NO_SHARED_HEADING, or its own flag)."""
    if mode not in WORLDS:
        raise ValueError(f"worlds '{mode}': expected {', '.join(WORLDS)}")
    if mode != "auto":
        return mode
    own = list(frames.own_heading or [])
    for i, segment in enumerate(frames.segments):
        if not segment:
            continue
        protocol = frames.protocols[i] if i < len(frames.protocols) else ""
        if protocol in NO_SHARED_HEADING or (i < len(own) and own[i]):
            return "per-sensor"
    return "shared"


@dataclass
class SensorWorld:
    """One sensor's world against the reference's: its heading at calibration and how well it
    was pinned, its drift, and what to do when it could not be pinned."""
    name: str
    segment: str
    heading_deg: float              # δ_i at calibration, relative to the reference
    sigma_deg: float                # 1 sigma of it against the sensor above it (its own joint)
    drift_deg_per_min: float = 0.0  # relative to the reference, over the take
    drift_sigma_deg: float = 0.0    # the worst 1 sigma of the heading through the take
    step_sigma_deg: float = math.nan  # 1 sigma from the guided step alone (inf: not turned by it)
    warnings: List[str] = field(default_factory=list)


@dataclass
class Worlds:
    """Per-sensor headings over a take's frames: offsets[f, s] = δ_s(t_f) - δ_reference (radians)."""
    names: List[str]
    segments: List[str]
    reference: int
    offsets: np.ndarray             # (F, S) radians
    sensors: List[SensorWorld]
    window: tuple
    warnings: List[str] = field(default_factory=list)
    calibration: Optional[object] = None   # calibration.Calibration on the turned readings

    def apply(self, frames: Frames) -> Frames:
        """The same frames with each sensor's readings turned into the reference's world:
        Z(-δ_i(t)) R_i(t). Sensors are matched by segment; others pass unchanged."""
        index = {seg: i for i, seg in enumerate(self.segments)}
        readings = frames.readings.copy()
        for column, segment in enumerate(frames.segments):
            i = index.get(segment)
            if i is None:
                continue
            turn = turn_about_z(-self.offsets[:, i])
            readings[:, column] = qmath.mul(turn, readings[:, column].astype(np.float64)).astype(np.float32)
        out = frames.select(range(len(frames.segments)))
        out.readings = readings
        return out


def calibrated_orientations(calibration, frames: Frames) -> np.ndarray:
    """(F, S, 4) float64 segment orientations q_HW R q_SB of the calibration's sensors (matched
    by segment; NaN where a sensor has no reading)."""
    index = {seg: i for i, seg in enumerate(frames.segments)}
    readings = frames.readings[:, [index[s.segment] for s in calibration.sensors]].astype(np.float64)
    q = qmath.mul(qmath.mul(np.asarray(calibration.world_to_hanim, np.float64), readings),
                  calibration.mountings.astype(np.float64)[None])
    return q


def pose_components(edges, orientations: np.ndarray, window: tuple) -> List[np.ndarray]:
    """Each edge's joint-frame components in the held pose, as solved."""
    held = mean_rotation(orientations[window[0]:window[1]])
    return [edge_components(e, held[e.parent], held[e.child]) for e in edges]


def _drift_accel(stage, turned: Frames, cal) -> Optional[list]:
    """Per edge the joint-centre constraint over the frames the drift is read at (every
    drift.subsample_step), starting from the lever arms found at calibration; None without
    accelerations."""
    if not any(lever is not None for lever in stage.levers):
        return None
    rows = np.arange(0, len(turned.times), subsample_step(turned.times))
    world = qmath.mul(np.asarray(cal.world_to_hanim, np.float64), turned.readings.astype(np.float64))
    a, b = centre_terms(world, turned.accelerations, turned.angular_rates, turned.frame_time)
    a, b = a[rows], b[rows]
    out = []
    for e, lever in zip(stage.edges, stage.levers):
        out.append(None if lever is None else EdgeAccel(
            a[:, e.parent], b[:, e.parent], a[:, e.child], b[:, e.child], lever,
            correlated=max(CORR_S * SUB_HZ, 1.0)))
    return out


def shared_world_warning(frames: Frames) -> List[str]:
    """The warning for solving sensors that say their heading is their own as one world."""
    own = [n for i, (n, g) in enumerate(zip(frames.names, frames.segments)) if g and (
        (i < len(frames.protocols) and frames.protocols[i] in NO_SHARED_HEADING)
        or (i < len(frames.own_heading) and frames.own_heading[i]))]
    if not own:
        return []
    return [f"worlds shared: {len(own)} sensors ({', '.join(own[:4])}{', ...' if len(own) > 4 else ''}) "
            f"have their own heading (no magnetometer) and are solved as one world, so the "
            f"heading differences between them go into the pose (--worlds auto or per-sensor "
            f"finds each one's)"]


def _what_to_do(skeleton, stage, i: int, frames: Frames) -> str:
    """Why sensor i's heading could not be pinned, and what to do about it."""
    edge = next((e for e in stage.edges if e.child == i), None)
    segment = frames.segments[i]
    if edge is None:
        return ""
    if not edge.joints:
        return (f"no sensed segment joins '{segment}' to the others; put a sensor on the segment "
                f"above it, or check its assignment (--assign)")
    if len(edge.joints) > 1:
        between = [skeleton.segment_names[list(skeleton.joint_names).index(j)] for j in edge.joints[1:]]
        return (f"the segment between it and '{frames.segments[edge.parent]}' carries no sensor "
                f"({', '.join(between)}): put one there for a firm heading")
    return (f"'{segment}' hardly moved against '{frames.segments[edge.parent]}' after the pose: "
            f"after the pose, walk and move that joint ({edge.joints[0]}) for half a minute, or "
            f"calibrate again")


@dataclass
class HeadingsAtCalibration:
    """Stage one on a take (headings_at_calibration): each sensor's heading against the
    reference's at calibration, the calibration on the readings turned by them, and which
    sensors it could not pin."""
    stage: object                   # calibration_headings.CalibrationHeadings
    relative: np.ndarray            # (S,) radians, δ_i - δ_reference at calibration
    turned: Frames                  # the readings turned by them
    calibration: object             # calibration.Calibration of `turned`
    unpinned: List[int]             # pinned worse than UNPINNED_DEG, or still
    window: tuple
    still: List[int] = field(default_factory=list)   # hardly moved against the sensor above


def _still_joints(frames: Frames, stage) -> List[int]:
    """The sensors that hardly turned against the sensor above them after the pose (the
    difference of the two turns' angles since the pose, a lower bound of the joint's motion
    whatever the headings, under STILL_JOINT_DEG in 95 % of the motion read)."""
    rows, _ = motion_after(frames, stage.window, CAL_SECONDS, CAL_FRAMES)
    held = mean_rotation(frames.readings[stage.window[0]:stage.window[1]])
    turn = qmath.mul(frames.readings[rows].astype(np.float64), qmath.conj(held)[None])
    angle = np.degrees(2 * np.arccos(np.clip(np.abs(turn[..., 3]), 0.0, 1.0)))
    return [e.child for e in stage.edges if e.constrained and np.percentile(
        np.abs(angle[:, e.child] - angle[:, e.parent]), 95) < STILL_JOINT_DEG]


def headings_at_calibration(skeleton, frames: Frames, pose: str, window: Optional[tuple] = None,
                            heading_deg: Optional[float] = None, step=None) -> HeadingsAtCalibration:
    """Stage one of estimate_worlds on assigned frames (its arguments); ValueError with the reason
    and what to do when the motion after the pose pins too few sensors, or the guided step is
    not found."""
    try:
        if window is None:  # before a guided step: the first pose held, not the stillest second
            window = find_still_window(frames) if step is None else pose_window(frames)
        stage = calibration_headings(skeleton, frames, pose, window, step=step)
    except ValueError as e:
        raise ValueError(f"worlds per-sensor: {e}") from None
    if stage is None:
        raise ValueError("worlds per-sensor: too little motion after the calibration pose (the "
                         "take ends with it), so no sensor's heading can be found; after the pose, "
                         "walk and swing the arms for half a minute")
    r = stage.reference
    sigma = np.degrees(stage.sigma)
    others = [i for i in range(len(sigma)) if i != r]
    still = _still_joints(frames, stage)
    # A sensor the guided step pinned is pinned however little its joint moved otherwise.
    by_step = [] if stage.step_sigma is None else [
        i for i in others if np.degrees(stage.step_sigma[i]) <= UNPINNED_DEG]
    still = [i for i in still if i not in by_step]
    unpinned = [i for i in others if not sigma[i] <= UNPINNED_DEG or i in still]
    # Too little motion: too short a stretch after the pose, or most joints held still in it. A
    # sensor merely pinned loosely (a 3-DOF joint without accelerations, which only its range of
    # motion bounds) is named, not refused.
    if stage.seconds < MIN_MOTION_S or (others and len(still) > len(others) / 2):
        raise ValueError(
            f"worlds per-sensor: too little motion after the calibration pose to find the sensors' "
            f"own headings ({stage.seconds:.0f} s of motion read, {len(still)} of {len(others)} "
            f"joints hardly moved; {MIN_MOTION_S:g} s of motion at least); after the pose, walk "
            f"and swing the arms for half a minute, then convert again (or --worlds shared for "
            f"sensors that share a north)")
    relative = wrap(stage.headings - stage.headings[r])
    at_calibration = Worlds(list(frames.names), list(frames.segments), r,
                            np.broadcast_to(relative, (len(frames.times), len(relative))), [], window)
    turned = at_calibration.apply(frames)
    # The performer's facing in the reference's world as a shared-world take finds it (the knees,
    # calibration.estimate_heading), and the mountings' twists refined as there.
    cal = calibrate(skeleton, turned, pose, window=window, heading_deg=heading_deg)
    return HeadingsAtCalibration(stage, relative, turned, cal, unpinned, window, still)


def sensor_reports(skeleton, frames: Frames, found: HeadingsAtCalibration, drift_rates,
                   drift_sigma) -> List[SensorWorld]:
    """Each sensor's SensorWorld (drift rates in radians per second, sigma in radians), also
    written into the calibration's report (found.calibration): its heading, sigma, drift and
    what to do where it could not be pinned."""
    stage, cal = found.stage, found.calibration
    sigma = np.degrees(stage.sigma)
    sensors = []
    by_segment = {s.segment: s for s in cal.sensors}
    for i, (n, g) in enumerate(zip(frames.names, frames.segments)):
        world = SensorWorld(n, g, math.degrees(found.relative[i]), float(sigma[i]),
                            math.degrees(drift_rates[i]) * 60.0,
                            math.hypot(float(sigma[i]), math.degrees(drift_sigma[i])))
        if stage.step_sigma is not None:
            world.step_sigma_deg = math.degrees(stage.step_sigma[i])
            if not world.step_sigma_deg <= UNPINNED_DEG:
                world.warnings.append(f"sensor '{n}' ({g}): the guided step did not turn it about a "
                                      f"horizontal axis (or only a little), so the step does not "
                                      f"pin its heading; do each of the step's moves fully")
        if i in found.unpinned:
            how = ("it hardly moved against the sensor above it" if i in found.still
                   else f"its own heading is pinned only to {sigma[i]:.0f} deg" if sigma[i] < 90
                   else "its own heading is hardly pinned by the motion (only its joint's range)")
            world.warnings.append(f"sensor '{n}' ({g}): {how}; "
                                  f"{_what_to_do(skeleton, stage, i, frames)}")
        sensors.append(world)
        report = by_segment.get(g)
        if report is not None:
            report.world_heading_deg, report.world_sigma_deg = world.heading_deg, world.sigma_deg
            report.drift_deg_per_min = world.drift_deg_per_min
            report.step_sigma_deg = world.step_sigma_deg
            report.warnings += world.warnings
    cal.worlds = "per-sensor"
    cal.warnings += [w for s in sensors for w in s.warnings]
    return sensors


def estimate_worlds(skeleton, frames: Frames, pose: str, window: Optional[tuple] = None,
                    heading_deg: Optional[float] = None, drift: bool = True,
                    step: Optional[str] = None) -> Worlds:
    """Each assigned sensor's heading over the take (module docstring), relative to the
    reference sensor, and the calibration that goes with it (Worlds.calibration: mountings
    from the pose with every sensor's reading turned into the reference's world, each sensor's
    heading, sigma and drift in its report). window: (first, end) frames of the calibration pose
    (default: the stillest second of the first 10 s); heading_deg: the performer's heading in the
    reference sensor's world, if known. A sensor pinned worse than UNPINNED_DEG is named with what
    to do; ValueError when the motion after the pose pins too few to solve. step: the guided
    step the performer did right after the pose (guided_step.GUIDED_STEPS), or None."""
    frames = frames.assigned(skeleton)
    found = headings_at_calibration(skeleton, frames, pose, window, heading_deg, guided_step(step))
    stage, cal, window = found.stage, found.calibration, found.window
    count, frame_count = len(found.relative), len(frames.times)
    offsets = np.broadcast_to(found.relative, (frame_count, count)).astype(np.float64)
    drift_rates, drift_sigma = np.zeros(count), np.zeros(count)
    if drift:
        orientations = calibrated_orientations(cal, found.turned)
        start = float(frames.times[(window[0] + window[1]) // 2])
        # The performer's habits from the take's own motion: a guided step's squat is no habit.
        rows, _ = motion_after(frames, (window[0], stage.motion_start), CAL_SECONDS, CAL_FRAMES)
        result = smooth_drift(stage.edges, stage.scales, orientations,
                              pose_components(stage.edges, orientations, window), frames.times,
                              start, accel=_drift_accel(stage, found.turned, cal),
                              start_sigma=np.array([stage.sigma[e.child] for e in stage.edges]),
                              twist_centres=twist_centres_at(stage.edges, orientations, rows))
        offsets = offsets + result.offsets
        drift_rates, drift_sigma = result.rates, result.sigma.max(axis=0)
        # The mountings again from the readings as they will be solved, drift taken out: the
        # twists refine_mounting_twists finds from the motion after the pose no longer carry it.
        final = Worlds(list(frames.names), list(frames.segments), stage.reference, offsets, [], window)
        found.calibration = cal = calibrate(skeleton, final.apply(frames), pose, window=window,
                                            heading_deg=heading_deg)
    sensors = sensor_reports(skeleton, frames, found, drift_rates, drift_sigma)
    out = Worlds(list(frames.names), list(frames.segments), stage.reference, offsets, sensors, window,
                 [w for s in sensors for w in s.warnings])
    out.calibration = cal
    return out
