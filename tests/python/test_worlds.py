# SPDX-License-Identifier: GPL-3.0-or-later
"""Sensors without a shared north (docs/calibration.md, "Sensors without a shared north"): each
sensor's own heading found at calibration and followed through the take (--worlds per-sensor),
against the simulator's truth and beside today's one-world solve (--worlds shared) of the same
take. Seeds here are not the ones the method was developed on."""
import math
import os

import numpy as np
import pytest

from microcap import evaluate, qmath
from microcap.calibration import calibrate
from microcap.causal_worlds import CausalWorlds
from microcap.convert import ConvertError, ConvertOptions, convert
from microcap.frames import Frames, frames_from_take
from microcap.performance import performance_bvh
from microcap.simulate import SimulationOptions, simulate_to_take
from microcap.solver import solve
from microcap.take import read_take
from microcap.worlds import estimate_worlds, resolve_worlds

SEED = 11


def _take(tmp_path_factory, motion, name, **options):
    path = str(tmp_path_factory.mktemp("worlds") / f"{name}.mctake")
    opts = dict(rate_hz=100, prelude_rig="hanim/loa1", mount_deg=20, noise_deg=0.5, seed=SEED)
    opts.update(options)
    truth = simulate_to_take(motion, SimulationOptions(**opts), path)
    return path, truth


def _solve_errors(skeleton, frames, cal, truth, restrict, last_s=None):
    """Limb-direction errors (evaluate.summary) after one global rotation fitted over the frames
    compared: the last `last_s` seconds, or all after the prelude."""
    solved = solve(skeleton, cal, frames, restrict=restrict)
    times = frames.start_s + frames.times
    world = solved["world_rotations"]
    if last_s:
        keep = times >= times[-1] - last_s
        world, times = world[keep], times[keep]
    return evaluate.summary(evaluate.bone_direction_errors(skeleton, world, truth, times=times))


def _print(title, s):
    print(f"\n{title}: mean {s['mean']:.2f} deg, worst {s['worst']:.1f} deg; "
          + ", ".join(f"{b} {v:.1f}" for b, v in s["per_bone"].items()))


@pytest.fixture(scope="module")
def performance():
    return performance_bvh()


def test_orientation_only_constant_headings_at_180(tmp_path_factory, performance, loa1):
    """The built-in performance, each sensor's world turned by its own angle in ±180 (what a
    SlimeVR suit does), orientations only: hinges, ranges of motion and the twist prior."""
    path, truth = _take(tmp_path_factory, performance, "orientation", heading_spread_deg=180)
    frames = frames_from_take(read_take(path))
    assert resolve_worlds("auto", frames) == "per-sensor"       # the records' own-heading flag
    worlds = estimate_worlds(loa1, frames, "tpose", drift=False)
    own = _solve_errors(loa1, worlds.apply(frames), worlds.calibration, truth, restrict=False)
    shared = _solve_errors(loa1, frames, calibrate(loa1, frames, "tpose"), truth, restrict=False)
    _print("orientation only, +-180 deg, per-sensor", own)
    _print("the same take, one shared world (today)", shared)
    assert shared["mean"] > 5 * own["mean"]         # the problem is real...
    assert own["mean"] <= 2.0 and own["worst"] <= 20.0   # ...and solved
    # Each sensor's heading against the reference's, as the truth has it.
    offsets = np.radians(truth["world_heading_deg"][0])
    truth_relative = np.degrees(np.angle(np.exp(1j * (offsets - offsets[worlds.reference]))))
    found = np.array([s.heading_deg for s in worlds.sensors])
    limbs = [i for i, s in enumerate(worlds.segments) if s.endswith(("thigh", "calf", "upperarm",
                                                                      "forearm"))]
    miss = np.degrees(np.angle(np.exp(1j * np.radians(found - truth_relative))))
    # The pelvis (the reference) is the weakest pinned without accelerations: compare the limbs
    # with each other through their mean.
    miss = miss[limbs] - np.mean(miss[limbs])
    assert np.abs(miss).max() < 5.0, miss


def test_orientation_only_drift_through_the_take(tmp_path_factory, performance, loa1):
    """The performance looped to about 100 s, orientations only, each world turned in ±180 and
    drifting at its own rate up to 2 deg/min: the hinges and ranges follow the drift (the
    figures of docs/calibration.md's table are the 10-minute ones, bench_heading.py)."""
    path, truth = _take(tmp_path_factory, performance, "drift", heading_spread_deg=180, loop=5,
                        drift_deg_per_min=2.0, drift_per_sensor=True)
    frames = frames_from_take(read_take(path))
    worlds = estimate_worlds(loa1, frames, "tpose")
    own = _solve_errors(loa1, worlds.apply(frames), worlds.calibration, truth, restrict=False, last_s=60)
    shared = _solve_errors(loa1, frames, calibrate(loa1, frames, "tpose"), truth, restrict=False,
                           last_s=60)
    _print("orientation only, drifting, per-sensor, last minute", own)
    _print("the same take, one shared world", shared)
    assert own["mean"] <= 5.0 and shared["mean"] > 2 * own["mean"]
    # The hinged limbs' drift rates (thighs and calves, upper arms and forearms), near the truth's.
    rates = truth["drift_rates_deg_per_min"]
    found = np.array([s.drift_deg_per_min for s in worlds.sensors])
    limbs = [i for i, g in enumerate(worlds.segments) if g.endswith(("thigh", "calf"))]
    assert np.abs(found - (rates - rates[worlds.reference]))[limbs].max() < 1.0


@pytest.fixture(scope="module")
def walk_with_drift(tmp_path_factory, shared_data_module):
    """The CMU walk looped to two minutes, 16 sensors with accelerometers and gyros, each world
    turned in ±180 and drifting at its own rate up to 2 deg/min, and the same motion with one
    shared world (the restricted baseline)."""
    motion = os.path.join(shared_data_module, "cmu_bvh", "131_01.bvh")
    own = _take(tmp_path_factory, motion, "own", prelude="tpose:2", loop=15, imu=True,
                heading_spread_deg=180, drift_deg_per_min=2.0, drift_per_sensor=True)
    shared = _take(tmp_path_factory, motion, "shared", prelude="tpose:2", loop=15, imu=True)
    return own, shared


@pytest.fixture(scope="module")
def shared_data_module():
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                        "..", "shared", "data")
    if not os.path.isdir(path):
        pytest.skip(f"real test data not present: {os.path.abspath(path)} is missing")
    return path


def test_accelerations_and_drift_through_the_take(walk_with_drift, loa1):
    """The main case in two minutes: convert --worlds per-sensor against --worlds shared of the
    same take, over the last minute; restricted against the restricted shared-world take."""
    (own_path, truth), (shared_path, shared_truth) = walk_with_drift
    frames = frames_from_take(read_take(own_path))
    worlds = estimate_worlds(loa1, frames, "tpose")
    turned = worlds.apply(frames)
    free = _solve_errors(loa1, turned, worlds.calibration, truth, restrict=False, last_s=60)
    limited = _solve_errors(loa1, turned, worlds.calibration, truth, restrict=True, last_s=60)
    baseline = _solve_errors(loa1, frames, calibrate(loa1, frames, "tpose"), truth, restrict=False,
                             last_s=60)
    one = frames_from_take(read_take(shared_path))
    one_world = _solve_errors(loa1, one, calibrate(loa1, one, "tpose"), shared_truth, restrict=True,
                              last_s=60)
    _print("imu, +-180 deg, 2 deg/min each: per-sensor, last minute", free)
    _print("the same, restricted", limited)
    _print("the same take, --worlds shared", baseline)
    _print("one shared world, no drift, restricted", one_world)
    assert baseline["mean"] > 5 * free["mean"]
    assert free["mean"] <= 1.5 and free["worst"] <= 10.0
    assert limited["mean"] <= one_world["mean"] + 0.5
    # The drift each sensor was found to have, against the truth's (relative to the reference).
    rates = truth["drift_rates_deg_per_min"]
    found = np.array([s.drift_deg_per_min for s in worlds.sensors])
    assert np.abs(found - (rates - rates[worlds.reference])).max() < 0.5
    assert all(s.sigma_deg < 5.0 for s in worlds.sensors)
    assert worlds.calibration.worlds == "per-sensor"
    assert all(math.isfinite(s.world_sigma_deg) for s in worlds.calibration.sensors)


def test_convert_chooses_the_worlds_and_shared_is_todays_solve(walk_with_drift, tmp_path):
    (own_path, truth), (shared_path, _) = walk_with_drift
    auto = convert(own_path, None, ConvertOptions())
    assert auto.worlds is not None and auto.calibration.worlds == "per-sensor"
    forced = convert(own_path, None, ConvertOptions(worlds="shared"))
    assert forced.worlds is None and any("worlds shared" in w for w in forced.warnings)
    # A shared-world take (no own-heading flag) takes the shared path under auto, unchanged.
    plain_auto = convert(shared_path, None, ConvertOptions())
    plain_shared = convert(shared_path, None, ConvertOptions(worlds="shared"))
    assert plain_auto.worlds is None
    np.testing.assert_array_equal(plain_auto.motion.local_rotations, plain_shared.motion.local_rotations)
    with pytest.raises(ConvertError, match="per-sensor .* calibration pose"):
        convert(own_path, None, ConvertOptions(worlds="per-sensor", calibrate="none"))
    with pytest.raises(ConvertError, match="worlds 'north'"):
        convert(own_path, None, ConvertOptions(worlds="north"))


def test_too_little_motion_is_refused_and_an_unpinnable_sensor_is_named(tmp_path_factory,
                                                                         performance, loa1):
    # The performance's first 2.5 s: the T-pose and the arms coming down, then nothing.
    still_path, _ = _take(tmp_path_factory, performance, "still", heading_spread_deg=180, imu=True)
    frames = frames_from_take(read_take(still_path))
    short = frames.select(range(len(frames.segments)))
    short.times, short.readings = frames.times[:300], frames.readings[:300]
    short.accelerations, short.angular_rates = frames.accelerations[:300], frames.angular_rates[:300]
    short.readings[250:] = short.readings[249]
    # The pose is the take's first second (the frozen tail would be stiller still).
    with pytest.raises(ValueError, match="too little motion after the calibration pose"):
        estimate_worlds(loa1, short, "tpose", window=(0, 100))
    # A wrist held rigid to the forearm after the pose (its turn since the pose is the forearm's):
    # its heading is named as unpinned, with what to do.
    rigid = frames.select(range(len(frames.segments)))
    f, c = frames.segments.index("l_forearm"), frames.segments.index("l_carpal")
    held = frames.readings[50].astype(np.float64)
    rigid.readings[:, c] = qmath.mul(qmath.mul(frames.readings[:, f].astype(np.float64),
                                               qmath.conj(held[f])), held[c])
    worlds = estimate_worlds(loa1, rigid, "tpose", window=(0, 100), drift=False)
    named = [w for w in worlds.warnings if "l_carpal" in w]
    assert named and "hardly moved" in named[0] and "l_radiocarpal" in named[0], worlds.warnings
    assert not any("l_forearm" in w.split(":")[0] for w in worlds.warnings), worlds.warnings
    # Without the thigh's sensor the calf hangs from the pelvis through an unsensed segment.
    no_thigh = frames.select(range(len(frames.segments)))
    no_thigh.segments = [None if s == "l_thigh" else s for s in frames.segments]
    worlds = estimate_worlds(loa1, no_thigh, "tpose", drift=False)
    named = [w for w in worlds.warnings if "l_calf" in w]
    assert named and "l_thigh" in named[0] and "put one there" in named[0], worlds.warnings


def test_auto_is_per_sensor_where_the_protocol_or_the_sensor_says_so():
    def frames(protocols, own=()):
        n = len(protocols)
        return Frames(np.zeros(2), np.zeros((2, n, 4), np.float32), [f"s{i}" for i in range(n)],
                      ["pelvis"] * n, list(range(n)), list(protocols), own_heading=list(own))

    assert resolve_worlds("auto", frames(["xbus"])) == "shared"
    assert resolve_worlds("auto", frames(["microcap"], [False])) == "shared"
    assert resolve_worlds("auto", frames(["microcap"], [True])) == "per-sensor"
    assert resolve_worlds("auto", frames(["slimevr"])) == "per-sensor"
    assert resolve_worlds("auto", frames(["bno08x-rvc"])) == "per-sensor"
    assert resolve_worlds("shared", frames(["slimevr"])) == "shared"
    with pytest.raises(ValueError, match="expected auto, shared, per-sensor"):
        resolve_worlds("magnetic", frames(["xbus"]))


def test_the_causal_estimator_frame_by_frame(walk_with_drift, loa1):
    """worlds' forward-only twin (causal_worlds.CausalWorlds), fed one frame at a time as a live
    session would: the same take's last minute within the live goal, its drift rates near the
    truth's, nothing turned before it has calibrated."""
    (own_path, truth), _ = walk_with_drift
    frames = frames_from_take(read_take(own_path)).assigned(loa1)
    live = CausalWorlds(loa1, frames.segments, "tpose", rate_hz=1 / frames.frame_time,
                        names=frames.names)
    first = live.update(frames.times[0], frames.readings[0], frames.accelerations[0],
                        frames.angular_rates[0])
    np.testing.assert_array_equal(first, frames.readings[0])
    assert not live.calibrated and np.all(live.offsets_deg == 0)
    live.reset()
    corrected = frames.select(range(len(frames.segments)))
    corrected.readings = live.run(frames)
    assert live.calibrated and not live.error
    free = _solve_errors(loa1, corrected, live.calibration, truth, restrict=False, last_s=60)
    _print("causal, frame by frame, last minute", free)
    assert free["mean"] <= 2.5 and free["worst"] <= 15.0
    rates = truth["drift_rates_deg_per_min"]
    reference = frames.segments.index("pelvis")
    assert np.abs(live.drift_deg_per_min - (rates - rates[reference])).max() < 1.0
    assert all(math.isfinite(s.sigma_deg) for s in live.sensors)


def test_the_causal_estimator_refuses_a_take_without_motion(loa1):
    """Frames that never move after the pose: calibration is refused with the reason and the
    readings pass through unturned."""
    segments = ["pelvis", "l_thigh", "l_calf"]
    live = CausalWorlds(loa1, segments, "tpose", rate_hz=50, pose_window_s=(0.0, 1.0), motion_s=2.0)
    still = np.tile(np.float32([0, 0, 0, 1]), (3, 1))
    for f in range(200):
        out = live.update(f / 50, still)
    assert not live.calibrated and "too little motion" in live.error
    np.testing.assert_array_equal(out, still)
    # The one-off fit on demand (a live caller's worker thread), and a sensor that never reads.
    held = CausalWorlds(loa1, segments, "tpose", rate_hz=50, pose_window_s=(0.0, 1.0), motion_s=2.0,
                        auto_calibrate=False)
    for f in range(200):
        held.update(f / 50, still)
    assert not held.calibrated and not held.error and held.ready_to_calibrate
    assert not held.calibrate_now() and "too little motion" in held.error
    silent = CausalWorlds(loa1, segments, "tpose", rate_hz=50)
    dark = still.copy()
    dark[2] = np.nan
    for f in range(600):
        np.testing.assert_array_equal(silent.update(f / 50, dark), dark)
    assert not silent.calibrated and "no calibration pose" in silent.error


def test_accelerations_without_gyros_pin_the_headings_too(walk_with_drift, loa1):
    """SlimeVR's accel packets and BNO08x-RVC frames carry acceleration but no angular rate: the
    rate then comes from the orientations (joint_accel.rates_from_orientations), and the joint
    centres pin every heading about as well as with gyros; far better than orientations alone."""
    (own_path, truth), _ = walk_with_drift
    frames = frames_from_take(read_take(own_path)).assigned(loa1)
    errors = {}
    for name, rates, acc in (("gyros", frames.angular_rates, frames.accelerations),
                             ("no gyros", np.full_like(frames.angular_rates, np.nan), frames.accelerations),
                             ("orientations only", None, None)):
        take = frames.select(range(len(frames.segments)))
        take.angular_rates, take.accelerations = rates, acc
        worlds = estimate_worlds(loa1, take, "tpose", drift=False)
        errors[name] = _solve_errors(loa1, worlds.apply(take), worlds.calibration, truth,
                                     restrict=False, last_s=60)
        _print(f"imu, +-180 deg, {name}, last minute (no drift tracking)", errors[name])
    derived, gyros = errors["no gyros"], errors["gyros"]
    assert derived["mean"] <= gyros["mean"] + 0.3 and derived["worst"] <= gyros["worst"] + 3.0
    assert derived["mean"] < errors["orientations only"]["mean"] / 2
