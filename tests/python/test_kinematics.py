# SPDX-License-Identifier: GPL-3.0-or-later
"""forward_kinematics, restrict_rotations and jacobian from Python: results, zero-copy outputs,
the GIL released, and every buffer's shape checked."""
import threading

import numpy as np
import pytest

import microcap
from microcap import quat


def random_pose(frames, joints, seed=0):
    q = np.random.default_rng(seed).normal(size=(frames, joints, 4)).astype(np.float32)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def identity(frames, joints):
    return np.tile(np.array([0, 0, 0, 1], np.float32), (frames, joints, 1))


def test_rest_pose_and_root_translation(loa1):
    t = np.array([[0, 0, 0], [1, 2, 3]], np.float32)
    rot, pos = microcap.forward_kinematics(loa1, identity(2, len(loa1)), t)
    assert rot.shape == (2, 17, 4) and pos.shape == (2, 17, 3)
    np.testing.assert_allclose(pos[0], loa1.rest_positions, atol=1e-6)
    np.testing.assert_allclose(pos[1], loa1.rest_positions + t[1], atol=1e-6)
    rot1, pos1 = microcap.forward_kinematics(loa1, identity(1, len(loa1))[0])  # one frame, (J, 4)
    assert pos1.shape == (17, 3)


def test_world_rotations_compose_along_the_chain(loa1):
    local = random_pose(10, len(loa1))
    rot, pos = microcap.forward_kinematics(loa1, local)
    for j, p in enumerate(loa1.parents):
        if p < 0:
            continue
        np.testing.assert_allclose(np.abs(np.sum(quat.multiply(rot[:, p], local[:, j]) * rot[:, j], -1)),
                                   1, atol=1e-5)
        offset = loa1.rest_positions[j] - loa1.rest_positions[p]
        np.testing.assert_allclose(pos[:, j], pos[:, p] + quat.rotate(rot[:, p], offset), atol=1e-5)


def test_outputs_are_written_in_place_without_copies(loa1):
    local = random_pose(4, len(loa1))
    out_rot = np.empty((4, 17, 4), np.float32)
    out_pos = np.empty((4, 17, 3), np.float32)
    rot, pos = microcap.forward_kinematics(loa1, local, out_rotations=out_rot, out_positions=out_pos)
    assert np.shares_memory(rot, out_rot) and np.shares_memory(pos, out_pos)
    expected_rot, expected_pos = microcap.forward_kinematics(loa1, local)
    np.testing.assert_array_equal(out_pos, expected_pos)
    with pytest.raises(TypeError, match="out_positions: expected dtype float32, got float64"):
        microcap.forward_kinematics(loa1, local, out_positions=np.empty((4, 17, 3)))
    with pytest.raises(ValueError, match="C-contiguous"):
        microcap.forward_kinematics(loa1, local, out_positions=np.empty((4, 17, 6), np.float32)[..., :3])


def test_shapes_are_checked(loa1):
    with pytest.raises(ValueError, match=r"local_rotations: expected shape \(F, 17, 4\), got \(3, 16, 4\)"):
        microcap.forward_kinematics(loa1, random_pose(3, 16))
    with pytest.raises(ValueError, match=r"root_translations: expected shape \(3, 3\), got \(2, 3\)"):
        microcap.forward_kinematics(loa1, random_pose(3, 17), np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match=r"out_rotations: expected shape \(3, 17, 4\), got \(3, 17, 3\)"):
        microcap.forward_kinematics(loa1, random_pose(3, 17), out_rotations=np.empty((3, 17, 3), np.float32))


def test_bad_quaternions_are_named_not_propagated(loa1):
    local = random_pose(3, 17)
    local[2, loa1.index("l_elbow")] = [np.nan, 0, 0, 1]
    with pytest.raises(ValueError, match=r"local_rotations\[frame 2, joint 'l_elbow'\] is not finite"):
        microcap.forward_kinematics(loa1, local)
    local[2, loa1.index("l_elbow")] = [0, 0, 0, 2]
    with pytest.raises(ValueError, match="has norm 2; expected unit quaternions"):
        microcap.restrict_rotations(loa1, local)


def test_non_finite_root_translations_are_refused(loa1):
    t = np.zeros((3, 3), np.float32)
    t[1, 2] = np.inf
    with pytest.raises(ValueError, match=r"root_translations\[frame 1\] is not finite"):
        microcap.forward_kinematics(loa1, identity(3, 17), t)


def test_slightly_off_unit_quaternions_are_normalised(loa1):
    local = random_pose(5, 17, seed=4)
    _, exact = microcap.forward_kinematics(loa1, local)
    _, scaled = microcap.forward_kinematics(loa1, local * np.float32(1.0005))
    np.testing.assert_allclose(scaled, exact, atol=2e-6)
    restricted, _ = microcap.restrict_rotations(loa1, local * np.float32(0.9995))
    np.testing.assert_allclose(np.linalg.norm(restricted, axis=-1), 1, atol=1e-6)


def test_gil_is_released_during_forward_kinematics(loa1):
    local = random_pose(1, 17).repeat(300_000, axis=0)
    started, ticks = threading.Event(), [0]

    def work():
        started.set()
        microcap.forward_kinematics(loa1, local)

    worker = threading.Thread(target=work)
    worker.start()
    started.wait()
    while worker.is_alive():
        ticks[0] += 1
    worker.join()
    # Holding the GIL for the whole call would leave this thread a handful of iterations at most.
    assert ticks[0] > 1000, ticks[0]


def test_restrict_rotations(loa1):
    local = random_pose(200, 17, seed=5)
    restricted, removed = microcap.restrict_rotations(loa1, local)
    assert restricted.shape == local.shape and removed.shape == (200, 17)
    knee = loa1.index("l_knee")
    assert (removed[:, knee] > 1e-3).mean() > 0.9   # a hinge rejects nearly any random rotation
    assert np.all(removed[:, 0] == 0)               # the free root keeps everything
    again, removed_again = microcap.restrict_rotations(loa1, restricted)
    assert removed_again.max() < 2e-3


def test_jacobian_linear_rows_against_finite_differences(loa1):
    local = random_pose(1, 17, seed=9)[0]
    rot, pos = microcap.forward_kinematics(loa1, local)
    jac, chain = microcap.jacobian(loa1, rot, pos, "l_carpal_distal_phalanx_3_tip")
    assert chain == ["humanoid_root", "vl5", "l_shoulder", "l_elbow", "l_radiocarpal"]
    assert jac.shape == (6, 15)
    site = loa1.site_names.index("l_carpal_distal_phalanx_3_tip")
    wrist = loa1.index("l_radiocarpal")
    offset = loa1.site_positions[site] - loa1.rest_positions[wrist]

    def tip(l):
        r, p = microcap.forward_kinematics(loa1, l)
        return p[wrist] + quat.rotate(r[wrist], offset)

    elbow = loa1.index("l_elbow")
    frame = loa1.joint_frames[elbow]
    eps = 1e-3
    for axis in range(3):
        rv = np.zeros(3, np.float32)
        rv[axis] = 1
        numeric = []
        for sign in (1, -1):
            d = quat.from_axis_angle(rv, np.float32(sign * eps))
            l = local.copy()
            l[elbow] = quat.multiply(quat.multiply(quat.multiply(local[elbow], frame), d), quat.conjugate(frame))
            numeric.append(tip(l))
        np.testing.assert_allclose(jac[:3, 3 * 3 + axis], (numeric[0] - numeric[1]) / (2 * eps), atol=2e-3)
    with pytest.raises(KeyError, match="no joint or site 'tail'"):
        microcap.jacobian(loa1, rot, pos, "tail")
