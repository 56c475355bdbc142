# SPDX-License-Identifier: GPL-3.0-or-later
"""The live solver's per-sensor headings (microcap/live_headings.py, LiveSolver.reset_headings):
a suit calibrated once, then every sensor restarted with a heading of its own (what a
magnetometer-free suit does after a power cycle), put right by one held pose that keeps the
mountings. Solved frame by frame as a live session does, against the simulator's truth."""
import numpy as np
import pytest

from microcap import evaluate
from microcap.calibration import find_still_window
from microcap.frames import Frames, frames_from_take
from microcap.live_headings import SensorHeadings
from microcap.performance import performance_bvh
from microcap.simulate import SimulationOptions, simulate_to_take
from microcap.solver import LiveSolver
from microcap.take import drained_samples, read_take


def _take(tmp_path_factory, name, **options):
    opts = SimulationOptions(rate_hz=100, prelude="tpose:2", prelude_rig="hanim/loa1", mount_deg=20,
                             noise_deg=0.5, seed=11, **options)
    path = str(tmp_path_factory.mktemp("headings") / f"{name}.mctake")
    truth = simulate_to_take(performance_bvh(), opts, path)
    frames = frames_from_take(read_take(path)).assigned()
    frames.path = path
    return frames, truth


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """The same performer, mounts and noise; once in one shared world, once with every sensor's
    world turned by its own angle in ±180° and drifting at its own rate (±2°/min), with
    accelerometers and gyroscopes."""
    return (_take(tmp_path_factory, "shared"),
            _take(tmp_path_factory, "own", heading_spread_deg=180, drift_deg_per_min=2,
                  drift_per_sensor=True, imu=True))


def _live_errors(loa1, solver, frames, truth):
    """Mean and worst limb-direction error, solving one frame at a time as a live tick does."""
    ids = np.asarray(frames.sensor_ids, np.int64)
    fresh = np.ones(len(ids), bool)
    world = np.stack([solver.solve(ids, frames.readings[f], fresh).world_rotations.copy()
                      for f in range(len(frames.times))])
    s = evaluate.summary(evaluate.bone_direction_errors(loa1, world, truth,
                                                        times=frames.start_s + frames.times))
    return s["mean"], s["worst"]


def _pose(frames: Frames) -> Frames:
    first, end = find_still_window(frames)
    return Frames(frames.times[first:end], frames.readings[first:end], frames.names, frames.segments,
                  frames.sensor_ids, frames.protocols, frames.start_s)


def test_reset_headings_puts_restarted_sensors_right_and_keeps_the_mountings(takes, loa1):
    (shared, shared_truth), (own, own_truth) = takes
    solver = LiveSolver(loa1, restrict=False, worlds="per-sensor")
    solver.calibrate(_pose(shared), "tpose")
    mountings = solver.calibration.mountings.copy()
    baseline = _live_errors(loa1, solver, shared, shared_truth)
    before = _live_errors(loa1, solver, own, own_truth)
    change = solver.reset_headings(_pose(own), "tpose")
    after = _live_errors(loa1, solver, own, own_truth)
    print(f"\nlive, 16 sensors, ±180° own headings, drift ±2°/min: mean / worst {before[0]:.1f} / "
          f"{before[1]:.0f}° before Reset Headings, {after[0]:.2f} / {after[1]:.1f}° after; the same "
          f"suit in one shared world {baseline[0]:.2f} / {baseline[1]:.1f}°")
    np.testing.assert_array_equal(solver.calibration.mountings, mountings)
    assert before[0] > 5
    assert after[0] < baseline[0] + 0.5 and after[1] < baseline[1] + 3.0
    # Each offset is the sensor's own turn against the reference's, at the held pose.
    ref = solver.headings.reference
    assert solver.calibration.sensors[ref].segment == "pelvis" and change[ref] == 0
    column = {name: k for k, name in enumerate(own.names)}
    order = [column[s.name] for s in solver.calibration.sensors]
    pose_end = find_still_window(own)[1] - 1
    truth_row = np.searchsorted(own_truth["time_s"], own.start_s + own.times[pose_end])
    truth_columns = {str(s): k for k, s in enumerate(own_truth["segments"])}
    true = own_truth["world_heading_deg"][truth_row][[truth_columns[own.segments[k]] for k in order]]
    expected = (true - true[ref] + 180) % 360 - 180
    got = np.degrees(solver.headings.offsets)
    assert np.abs((got - expected + 180) % 360 - 180).max() < 2.0


def test_shared_worlds_ignore_the_offsets(takes, loa1):
    """worlds="shared" is the solve as before: offsets set by a reset do not touch it."""
    (shared, shared_truth), _ = takes
    plain = LiveSolver(loa1, restrict=False)
    plain.calibrate(_pose(shared), "tpose")
    plain.headings.set(np.radians(np.arange(len(plain.sensor_ids)) * 10.0), 1.0)
    reference = LiveSolver(loa1, restrict=False)
    reference.calibrate(_pose(shared), "tpose")
    assert _live_errors(loa1, plain, shared, shared_truth) == _live_errors(loa1, reference, shared,
                                                                            shared_truth)


def test_drift_is_the_change_between_resets_over_the_time_between():
    h = SensorHeadings(["pelvis", "l_thigh", "r_thigh"])
    assert all(d["drift_deg_per_min"] is None for d in h.describe())
    h.set(np.radians([0.0, 170.0, -10.0]), 10.0)
    h.set(np.radians([0.0, -178.0, np.nan]), 40.0)   # 12° in 30 s, across ±180; one kept
    d = h.describe()
    assert d[0]["reference"] and d[0]["drift_deg_per_min"] == 0.0
    assert d[1]["drift_deg_per_min"] == pytest.approx(24.0) and d[1]["offset_deg"] == pytest.approx(-178.0)
    assert d[2]["drift_deg_per_min"] is None and d[2]["offset_deg"] == pytest.approx(-10.0)


def test_reset_headings_refuses_what_it_cannot_do(takes, loa1):
    (shared, _), _ = takes
    solver = LiveSolver(loa1, worlds="per-sensor")
    with pytest.raises(ValueError, match="calibrate first"):
        solver.reset_headings(_pose(shared), "tpose")
    solver.calibrate(_pose(shared), "tpose")
    with pytest.raises(ValueError, match="no pose 'apose'"):
        solver.reset_headings(_pose(shared), "apose")
    without_pelvis = _pose(shared).select([k for k, s in enumerate(shared.segments) if s != "pelvis"])
    with pytest.raises(ValueError, match="reference sensor .*pelvis.* sent nothing"):
        solver.reset_headings(without_pelvis, "tpose")
    with pytest.raises(ValueError, match="expected shared or per-sensor"):
        LiveSolver(loa1, worlds="auto")


def test_live_heading_estimator_calibrates_own_worlds_from_the_pose_and_the_motion_after(takes, loa1):
    """A first calibration of a magnetometer-free suit, as a live session makes it: the pose
    alone cannot tell a sensor's heading from its mounting; the estimator, fed tick by tick (30 per
    second) with what a source drains, finds them from the pose and the motion after it and then
    follows the drift; each tick solves the latest readings. With accelerations."""
    _, (own, own_truth) = takes
    samples = drained_samples(own.path)
    arrival = samples["arrival_ns"]
    first, end = find_still_window(own)
    pose_s = own.start_s + own.times[[first, end - 1]]
    pose_only = LiveSolver(loa1, restrict=False, worlds="per-sensor")
    pose_only.calibrate(_pose(own), "tpose")
    solver = LiveSolver(loa1, restrict=False, worlds="per-sensor")
    solver.calibrate(_pose(own), "tpose")
    since, pose_end = (int(t * 1e9) for t in pose_s)
    ticks = np.arange(pose_end, arrival[-1], int(1e9 / 30))
    cut = np.searchsorted(arrival, ticks, side="right")
    solver.track_headings({k: v[:cut[0]] for k, v in samples.items()}, since, pose_end, "tpose", 12.0)
    ids = np.asarray(own.sensor_ids, np.int64)
    fresh = np.ones(len(ids), bool)
    found_at, world, times, plain = None, [], [], []
    for k in range(1, len(ticks)):
        result = solver.feed_headings({key: v[cut[k - 1]:cut[k]] for key, v in samples.items()})
        assert result in ("", "calibrated"), result
        if result == "calibrated":
            found_at = k
        if found_at is not None:
            f = min(np.searchsorted(own.start_s + own.times, ticks[k] * 1e-9), len(own.times) - 1)
            world.append(solver.solve(ids, own.readings[f], fresh).world_rotations.copy())
            plain.append(pose_only.solve(ids, own.readings[f], fresh).world_rotations.copy())
            times.append(own.start_s + own.times[f])
    assert found_at is not None and solver.tracker.calibrated
    found = evaluate.summary(evaluate.bone_direction_errors(loa1, np.stack(world), own_truth, times=times))
    absorbed = evaluate.summary(evaluate.bone_direction_errors(loa1, np.stack(plain), own_truth, times=times))
    print(f"\nlive, ±180° own headings found tick by tick ({(ticks[found_at] - pose_end) * 1e-9:.0f} s "
          f"after the pose), with accelerations: {found['mean']:.2f} / {found['worst']:.1f}° after; "
          f"the pose alone {absorbed['mean']:.1f} / {absorbed['worst']:.0f}° (mean / worst)")
    assert found["mean"] < 2.0 and found["mean"] < absorbed["mean"] / 3
    assert solver.calibration.worlds == "per-sensor"
    assert np.isfinite(solver.headings.drift_deg_per_min).all()
