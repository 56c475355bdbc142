# SPDX-License-Identifier: GPL-3.0-or-later
"""The Sensors panel's Assign Sensors (microcap.assign_sensors over
sensor_assignment.assign_take_sensors) and the batch path's assign="auto": a simulated CMU walk
whose 16 sensor ids come in random order, with no assignment, assigned from its T-pose and
motion (microcap assign --auto); a take the data cannot assign is refused with the sensors named
and left unchanged."""
import dataclasses
import os

import bpy
import pytest

from microcap import simulate
from microcap.performance import performance_bvh
from microcap.take import assign_segments, read_take
from microcap_blender import batch
from microcap_blender.errors import AssignmentError
from microcap_blender.sensor_assignment import assign_take_sensors

from test_operator_errors import scene  # noqa: F401  (the add-on enabled, the scene restored)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
WALK = os.path.join(os.path.dirname(ROOT), "shared", "data", "cmu_bvh", "131_01.bvh")


def _unassigned(motion, path, seed, prelude="tpose:2"):
    options = simulate.SimulationOptions(sensors=simulate.shuffled_sensors(seed), mount_deg=20,
                                         noise_deg=0.5, seed=seed, prelude=prelude,
                                         prelude_rig="hanim/loa1")
    truth = simulate.simulate_to_take(motion, options, path)
    names = [f"sensor {int(i)}" for i in truth["sensor_ids"]]
    assign_segments(path, {n: "" for n in names})
    return dict(zip(names, (str(s) for s in truth["segments"])))


@pytest.fixture(scope="module")
def walk_take(tmp_path_factory):
    if not os.path.isfile(WALK):
        pytest.skip(f"real test data not present: {WALK} is missing (it sits beside the project)")
    path = str(tmp_path_factory.mktemp("assign") / "walk.mctake")
    return path, _unassigned(WALK, path, 44)


def test_the_batch_path_assigns_without_changing_the_take(walk_take):
    path, _ = walk_take
    with pytest.raises(batch.ConvertFileError, match="no sensor is assigned"):
        batch.solve(path, root_motion="none")
    solved = batch.solve(path, root_motion="none", assign="auto")
    assert solved.motion.frame_count > 100
    assert not any(s["segment"] for s in read_take(path)["sensors"].values())
    with pytest.raises(batch.ConvertFileError, match="assign 'labels'"):
        batch.solve(path, assign="labels")


def test_assign_sensors_writes_the_take(scene, walk_take):
    path, expected = walk_take
    st = bpy.context.scene.microcap
    st.take_path = path
    assert bpy.ops.microcap.assign_sensors() == {"FINISHED"}
    stored = {s["name"]: s["segment"] for s in read_take(path)["sensors"].values()}
    assert stored == expected
    lines = st.assign_report.splitlines()
    assert len(lines) == 16 and all("confidence" in line for line in lines)


def test_a_still_suit_is_refused_naming_the_sensors(scene, tmp_path):
    bvh = performance_bvh()   # its first second holds the T-pose: played after 20 s of the pose
    still = dataclasses.replace(bvh, motion=bvh.motion[: int(1.0 / bvh.frame_time)])
    path = str(tmp_path / "still.mctake")
    names = list(_unassigned(still, path, 45, prelude="tpose:20"))
    with pytest.raises(AssignmentError, match="cannot tell apart") as caught:
        assign_take_sensors(path)
    assert any(n in str(caught.value) for n in names)
    assert not any(s["segment"] for s in read_take(path)["sensors"].values())
    bpy.context.scene.microcap.take_path = path
    with pytest.raises(RuntimeError, match="cannot tell apart"):
        bpy.ops.microcap.assign_sensors()
    with pytest.raises(RuntimeError, match="no such take file"):
        bpy.ops.microcap.assign_sensors(filepath=str(tmp_path / "missing.mctake"))
