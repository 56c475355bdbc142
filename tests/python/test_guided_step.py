# SPDX-License-Identifier: GPL-3.0-or-later
"""The guided step after the T-pose (guided_step.py, docs/calibration.md §7 "The guided step"):
orientations only, the CMU walk, where the neck hardly moves against the chest, so the motion
alone leaves its heading to the joint's range. Seed 29 was not used while developing."""
import math
import os
import time

import numpy as np
import pytest

from microcap.calibration_headings import calibration_headings
from microcap.frames import frames_from_take
from microcap.guided_step import STEPS, guided_orientations, pose_window, step_seconds
from microcap.joint_constraints import wrap
from microcap.simulate import SimulationError, SimulationOptions, simulate_to_take
from microcap.take import read_take
from microcap.worlds import headings_at_calibration

SEED = 29
WALK = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                    "..", "shared", "data", "cmu_bvh", "131_01.bvh")


def _walk(tmp_path, prelude, loop=2):
    if not os.path.isfile(WALK):
        pytest.skip(f"real test data not present: {os.path.abspath(WALK)} is missing")
    path = str(tmp_path / "walk.mctake")
    truth = simulate_to_take(WALK, SimulationOptions(
        rate_hz=100, prelude=prelude, prelude_rig="hanim/loa1", mount_deg=20, noise_deg=0.5,
        seed=SEED, loop=loop, heading_spread_deg=180, drift_deg_per_min=2.0,
        drift_per_sensor=True), path)
    return frames_from_take(read_take(path)), truth


def _heading_errors(stage, frames, truth):
    """Per sensor (degrees): stage one's heading against the reference's, minus the truth's."""
    segments = list(truth["segments"])
    true = np.radians(truth["world_heading_deg"][stage.window[0]])
    true = np.array([true[segments.index(s)] for s in frames.segments])
    found = stage.headings - stage.headings[stage.reference]
    return np.degrees(np.abs(wrap(found - (true - true[stage.reference]))))


def test_the_step_pins_every_heading_the_walk_alone_does_not(tmp_path, loa1):
    frames, truth = _walk(tmp_path, "tpose:2+nsquat")
    frames = frames.assigned(loa1)
    assert truth["prelude_samples"] == int(round((2 + step_seconds(STEPS["nsquat"])) * 100))
    window = pose_window(frames)
    start = time.perf_counter()
    guided = calibration_headings(loa1, frames, "tpose", window, step=STEPS["nsquat"])
    plain = calibration_headings(loa1, frames, "tpose", window)
    took = time.perf_counter() - start
    with_step, without = _heading_errors(guided, frames, truth), _heading_errors(plain, frames, truth)
    print(f"\nheading error at calibration (deg), {took:.1f} s for both:\n" + "\n".join(
        f"  {s:11s} with the step {a:6.2f} (step alone 1 sigma {math.degrees(g):.1f}), "
        f"without {b:6.2f}" for s, a, g, b in zip(frames.segments, with_step, guided.step_sigma, without)))
    # Every sensor within 6 deg with the step; without its constraints the same stretch leaves
    # headings far off.
    assert with_step.max() <= 6.0
    assert without.max() > 15.0
    # The report: every sensor turned by the step, each pinned to a few degrees by it alone.
    assert np.all(np.degrees(guided.step_sigma) < 5.0)
    assert plain.step_sigma is None


def test_a_take_without_the_step_is_refused_when_one_is_named(tmp_path, loa1):
    frames, _ = _walk(tmp_path, "tpose:2", loop=1)
    with pytest.raises(ValueError, match="guided step: 0 of its 4 held poses found"):
        headings_at_calibration(loa1, frames.assigned(loa1), "tpose", step=STEPS["nsquat"])


def test_the_simulated_step_holds_each_key_and_needs_a_rig_tpose():
    keys = np.tile(np.float64([0, 0, 0, 1]), (5, 1, 1))
    keys[1:, 0] = [0, 0, math.sin(0.5), math.cos(0.5)]      # key 1 on: 1 rad about z
    q = guided_orientations(keys, np.array([0.0, 0.5, 1.0, 1.5]))
    angle = 2 * np.arccos(np.clip(np.abs(q[:, 0, 3]), 0, 1))
    assert angle[0] == pytest.approx(0.0) and angle[1] == pytest.approx(0.5, abs=1e-9)
    assert angle[2] == pytest.approx(1.0) and angle[3] == pytest.approx(1.0)   # held
    for bad in (dict(prelude="npose:2+nsquat", prelude_rig="hanim/loa1"),
                dict(prelude="tpose:2+nsquat", prelude_rig="hanim/loa1", imu=True),
                dict(prelude="tpose:2+nsquat"), dict(prelude="tpose:2+bow", prelude_rig="hanim/loa1")):
        with pytest.raises(SimulationError, match="prelude"):
            simulate_to_take(None, SimulationOptions(**bad), "/nonexistent/never-written.mctake")
