# SPDX-License-Identifier: GPL-3.0-or-later
"""Sensors that assign themselves (microcap.auto_assign, `microcap assign TAKE --auto`,
docs/calibration.md §1): simulated suits whose 16 sensor ids come in random order, with their
assignment cleared, then found again from the T-pose and the motion after it. Seeds 40-43 were
not used in development; bench/bench_assign.py runs 20 seeds per case."""
import os

import pytest

from microcap import auto_assign, cli, simulate
from microcap.frames import Frames
from microcap.take import assign_segments, read_take


def _options(seed, spread=0.0, prelude="tpose:2"):
    return simulate.SimulationOptions(sensors=simulate.shuffled_sensors(seed), mount_deg=20,
                                      noise_deg=0.5, seed=seed, prelude=prelude,
                                      prelude_rig="hanim/loa1", heading_spread_deg=spread,
                                      drift_deg_per_min=2 if spread else 0,
                                      drift_per_sensor=bool(spread))


def _frames(motion, seed, spread=0.0, seconds=None, prelude="tpose:2"):
    """The simulated readings as Frames with no sensor assigned, and the truth {name: segment}."""
    _, truth = simulate.simulate(motion, _options(seed, spread, prelude))
    readings, times = truth["sensor_orientation"], truth["time_s"]
    if seconds is not None:
        keep = times <= seconds
        readings, times = readings[keep], times[keep]
    names = [f"sensor {int(i)}" for i in truth["sensor_ids"]]
    frames = Frames(times, readings, names, [None] * len(names), [int(i) for i in truth["sensor_ids"]])
    return frames, dict(zip(names, (str(s) for s in truth["segments"])))


def _check_right(loa1, motion, seed, spread):
    frames, expected = _frames(motion, seed, spread)
    found = auto_assign.auto_assign(loa1, frames)
    wrong = {n: (s, expected[n]) for n, s in found.assignment.items() if s != expected[n]}
    assert not wrong, f"seed {seed}, spread {spread}: wrong (found, true): {wrong}"
    assert not found.ambiguous
    assert min(found.confidence.values()) >= auto_assign.MIN_CONFIDENCE


@pytest.mark.parametrize("spread", [0.0, 180.0])
def test_cmu_walk_in_random_order_is_assigned_right(loa1, cmu_motion, spread):
    for seed in (40, 41):
        _check_right(loa1, cmu_motion, seed, spread)


def test_a_suit_standing_still_is_refused_naming_the_sensors(loa1):
    # Twenty seconds of the held T-pose and nothing else: gravity tells the arms from the rest,
    # nothing tells the legs or the trunk apart.
    frames, _ = _frames(None, 42, prelude="tpose:25", seconds=22.0)
    found = auto_assign.auto_assign(loa1, frames)
    assert found.ambiguous
    named = {n for pair in found.ambiguous for n in pair}
    assert named <= set(frames.names) and len(named) >= 2
    message = auto_assign.describe_ambiguity(found)
    assert all(n in message for n in named) and "nothing written" in message


def test_too_little_motion_and_a_suit_of_another_size_are_refused(loa1):
    frames, _ = _frames(None, 43, seconds=5.0)
    with pytest.raises(auto_assign.AssignError, match="follow the pose"):
        auto_assign.auto_assign(loa1, frames)
    with pytest.raises(auto_assign.AssignError, match="16 sensors and the suit 3 segments"):
        auto_assign.auto_assign(loa1, frames, segments=["pelvis", "l_thigh", "r_thigh"])


def _unassigned_take(tmp_path, motion, seed, spread=0.0):
    path = str(tmp_path / f"suit-{seed}.mctake")
    truth = simulate.simulate_to_take(motion, _options(seed, spread), path)
    names = [f"sensor {int(i)}" for i in truth["sensor_ids"]]
    assign_segments(path, {n: "" for n in names})
    return path, dict(zip(names, (str(s) for s in truth["segments"])))


def test_assign_auto_writes_the_take_and_convert_then_works(tmp_path, cmu_motion, capsys):
    take, expected = _unassigned_take(tmp_path, cmu_motion, 40)
    out = str(tmp_path / "walk.bvh")
    assert cli.main(["convert", take, "--out", out]) == 1
    assert "no sensor is assigned" in capsys.readouterr().err
    # convert --assign auto finds them without changing the take
    assert cli.main(["convert", take, "--out", out, "--assign", "auto"]) == 0
    assert os.path.getsize(out) > 0
    assert not any(s["segment"] for s in read_take(take)["sensors"].values())
    capsys.readouterr()
    assert cli.main(["assign", take, "--auto"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == 16 and all("confidence" in line for line in printed)
    stored = {s["name"]: s["segment"] for s in read_take(take)["sensors"].values()}
    assert stored == expected
    assert cli.main(["convert", take, "--out", out]) == 0


def test_assign_auto_refuses_and_writes_nothing_when_ambiguous(tmp_path, capsys):
    import dataclasses

    from microcap.performance import performance_bvh
    bvh = performance_bvh()   # its first second holds the T-pose: played after 20 s of the pose
    still = dataclasses.replace(bvh, motion=bvh.motion[: int(1.0 / bvh.frame_time)])
    path = str(tmp_path / "still.mctake")
    truth = simulate.simulate_to_take(still, _options(42, prelude="tpose:20"), path)
    names = [f"sensor {int(i)}" for i in truth["sensor_ids"]]
    assign_segments(path, {n: "" for n in names})
    assert cli.main(["assign", path, "--auto"]) == 1
    err = capsys.readouterr().err
    assert "cannot tell apart" in err and "nothing written" in err
    assert any(n in err for n in names)
    assert not any(s["segment"] for s in read_take(path)["sensors"].values())
    assert cli.main(["assign", path, "x=pelvis", "--auto"]) == 2
