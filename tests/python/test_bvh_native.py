# SPDX-License-Identifier: GPL-3.0-or-later
"""The native halves of BVH and CSV output: euler_zxy (EulerZxyJob) against its numpy reference,
and the files write_bvh and write_csv make (format_table) byte for byte what numpy.savetxt and
Python's own formatting wrote before them."""
import io
import re

import numpy as np
import pytest

from microcap import quat
from microcap.bvh import euler_zxy, euler_zxy_reference, write_bvh
from microcap.motion import CSV_HEADER, Motion, format_table, write_csv


def random_walk(skeleton, frames, seed, step_deg=3.0):
    """Smooth random local rotations: each joint a random walk of step_deg a frame, drifting
    about an axis of its own (so angles run on past +-180 degrees)."""
    rng = np.random.default_rng(seed)
    J = skeleton.joint_count
    axis = rng.normal(size=(frames, J, 3)).astype(np.float32) + 2.0 * rng.normal(size=(1, J, 3)).astype(np.float32)
    steps = quat.from_axis_angle(axis / np.linalg.norm(axis, axis=-1, keepdims=True),
                                 np.full((frames, J), np.radians(step_deg), np.float32))
    walk = np.empty_like(steps)
    walk[0] = steps[0]
    for f in range(1, frames):
        walk[f] = quat.multiply(walk[f - 1], steps[f])
    root = np.cumsum(rng.normal(scale=0.01, size=(frames, 3)), axis=0).astype(np.float32)
    return Motion.from_local(skeleton, np.arange(frames) / 100.0, walk, root)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_native_euler_is_the_reference(loa1, seed):
    m = random_walk(loa1, 3000, seed, step_deg=[1.0, 4.0, 15.0][seed - 1])
    native = euler_zxy(m.local_rotations)
    reference = euler_zxy_reference(m.local_rotations)
    assert native.shape == reference.shape == (3000, loa1.joint_count, 3)
    np.testing.assert_allclose(native, reference, rtol=0, atol=1e-9)
    assert np.abs(native).max() > np.pi, "the walk should run past +-180 degrees somewhere"


def test_native_euler_at_gimbal_lock_and_random_rotations():
    rng = np.random.default_rng(9)
    q = rng.normal(size=(500, 5, 4)).astype(np.float32)
    q[100:110, 2] = [0.5, 0.5, 0.5, 0.5]     # x = +90 degrees exactly
    q[200:210, 3] = [0.5, -0.5, -0.5, 0.5]   # x = -90 degrees exactly
    q[0, 4] = [0.5, 0.5, 0.5, 0.5]           # locked on the first frame
    np.testing.assert_allclose(euler_zxy(q), euler_zxy_reference(q), rtol=0, atol=1e-9)


def test_native_euler_refuses_bad_input():
    with pytest.raises(ValueError, match=r"expected quaternions \(frames, joints, 4\)"):
        euler_zxy(np.zeros((4, 3)))
    q = np.tile(np.float32([0, 0, 0, 1]), (3, 2, 1))
    q[2, 1] = 0
    with pytest.raises(ValueError, match="frame 2, joint 1 is zero or not finite"):
        euler_zxy(q)


def savetxt_motion_block(m, names):
    """The motion block as write_bvh wrote it before: numpy.savetxt "%.6f" of the reference angles."""
    order = [m.joint_names.index(n) for n in names]
    angles = np.degrees(euler_zxy_reference(m.local_rotations[:, order]))
    data = np.concatenate([m.world_positions[:, 0].astype(np.float64), angles.reshape(m.frame_count, -1)], 1)
    out = io.StringIO()
    np.savetxt(out, data, fmt="%.6f", delimiter=" ")
    return out.getvalue()


@pytest.mark.parametrize("seed", [4, 5])
def test_bvh_motion_block_is_what_savetxt_wrote(loa1, tmp_path, seed):
    m = random_walk(loa1, 2500, seed)
    path = tmp_path / "m.bvh"
    write_bvh(m, path)
    text = path.read_text()
    names = re.findall(r"^\s*(?:ROOT|JOINT) (\S+)$", text, re.M)
    head, block = re.split(r"(?<=\nFrame Time: )\S+\n", text, maxsplit=1)
    assert head.endswith(f"MOTION\nFrames: {m.frame_count}\nFrame Time: ")
    assert block == savetxt_motion_block(m, names)


def old_write_csv(m):
    """write_csv as it was, one Python f-string per row (the reference for the native one)."""
    q, p = np.asarray(m.world_rotations, np.float32), np.asarray(m.world_positions, np.float32)
    out = [",".join(CSV_HEADER) + "\n"]
    for i in range(m.frame_count):
        prefix = f"{i},{m.times[i]:.6f},"
        qi, pi = q[i], p[i]
        out.append("".join(
            f"{prefix}{m.joint_names[j]},{qi[j, 3]:.9g},{qi[j, 0]:.9g},{qi[j, 1]:.9g},{qi[j, 2]:.9g},"
            f"{pi[j, 0]:.9g},{pi[j, 1]:.9g},{pi[j, 2]:.9g}\n" for j in range(m.joint_count)))
    return "".join(out)


def test_csv_is_what_the_python_writer_wrote(loa1, tmp_path):
    m = random_walk(loa1, 2100, 6)  # more than one CSV block
    m.world_positions[5, 3] = [1e-7, -0.0, 123456.7]  # exponents and signed zeros too
    path = tmp_path / "m.csv"
    assert write_csv(m, path) == 2100 * loa1.joint_count
    with open(path, newline="") as f:
        assert f.read() == old_write_csv(m)


def test_format_table_checks_its_input():
    with pytest.raises(ValueError, match=r"values: expected shape \(rows, 2\), got \(3, 3\)"):
        format_table(np.zeros((3, 3)), ["f6", "f6"])
    with pytest.raises(ValueError, match="expected 'f<precision>', 'g<precision>' or 's', got 'x6'"):
        format_table(np.zeros((3, 1)), ["x6"])
    with pytest.raises(ValueError, match="no labels"):
        format_table(np.zeros((3, 1)), ["s", "f6"])
    assert format_table(np.array([[1.0, 2.5], [1e300, -0.0]]), ["f1", "g3"], [], ";") == \
        b"1.0;2.5\n" + (b"%.1f;-0\n" % 1e300)
