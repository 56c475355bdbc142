# SPDX-License-Identifier: GPL-3.0-or-later
"""microcap.quat: batches of (x, y, z, w) quaternions, statuses for bad ones, checked shapes."""
import numpy as np
import pytest

from microcap import quat


def random_unit(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4)).astype(np.float32)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_normalize_and_statuses():
    q = np.array([[1, 2, 3, 4], [0, 0, 0, 0], [np.nan, 0, 0, 1], [0, np.inf, 0, 1]], np.float32)
    unit, status = quat.normalize(q)
    np.testing.assert_allclose(unit[0], np.array([1, 2, 3, 4]) / np.sqrt(30), rtol=1e-6)
    assert status.tolist() == [0, 2, 1, 1]
    np.testing.assert_array_equal(unit[1:], [[0, 0, 0, 1]] * 3)  # refused: identity, not NaN
    assert quat.status_message(2) == "quaternion has zero norm"
    np.testing.assert_allclose(quat.norm(q[:1]), [np.sqrt(30)], rtol=1e-6)


def test_axis_angle_round_trip_matches_equations_15_to_18():
    q = random_unit(500)
    axis, angle, status = quat.to_axis_angle(q)
    assert not status.any()
    np.testing.assert_allclose(angle, 2 * np.arccos(np.clip(q[:, 3], -1, 1)), atol=2e-3)
    back = quat.from_axis_angle(axis, angle)
    np.testing.assert_allclose(back, q, atol=1e-5)
    axis, angle, _ = quat.to_axis_angle(np.array([0, 0, 0, 1], np.float32))
    assert axis.tolist() == [1, 0, 0] and angle == 0


def test_products_matrices_and_broadcasting():
    a, b = random_unit(100, 1), random_unit(100, 2)
    ab = quat.multiply(a, b)
    v = np.random.default_rng(3).normal(size=(100, 3)).astype(np.float32)
    np.testing.assert_allclose(quat.rotate(ab, v), quat.rotate(a, quat.rotate(b, v)), atol=1e-5)
    m = quat.to_matrix(a)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", m, v), quat.rotate(a, v), atol=1e-5)
    back = quat.from_matrix(m)
    np.testing.assert_allclose(np.abs(np.sum(back * a, axis=1)), 1, atol=1e-5)
    # One quaternion against a batch.
    z90 = np.array([0, 0, np.sqrt(0.5), np.sqrt(0.5)], np.float32)
    np.testing.assert_allclose(quat.rotate(z90, np.array([[1, 0, 0], [0, 1, 0]], np.float32)),
                               [[0, 1, 0], [-1, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(quat.multiply(a, quat.conjugate(a))[:, 3], 1, atol=1e-6)


def test_swing_twist_slerp_and_continuity():
    q = random_unit(50, 4)
    swing, twist = quat.swing_twist(q, np.array([1, 0, 0], np.float32))
    np.testing.assert_allclose(np.abs(np.sum(quat.multiply(swing, twist) * q, axis=1)), 1, atol=1e-5)
    np.testing.assert_allclose(twist[:, 1:3], 0, atol=1e-6)
    mid = quat.slerp(np.array([0, 0, 0, 1], np.float32), -z_rotation(1.0), 0.5)
    np.testing.assert_allclose(np.abs(mid), np.abs(z_rotation(0.5)), atol=1e-6)
    seq = np.repeat(z_rotation(0.1)[None], 6, axis=0)
    seq[1::2] *= -1
    fixed = quat.make_continuous(seq)
    assert (np.sum(fixed[1:] * fixed[:-1], axis=1) > 0).all()


def z_rotation(angle):
    return np.array([0, 0, np.sin(angle / 2), np.cos(angle / 2)], np.float32)


def test_shapes_are_checked_with_expected_and_got():
    with pytest.raises(ValueError, match=r"q: expected shape \(\.\.\., 4\) .*got \(10, 3\)"):
        quat.normalize(np.zeros((10, 3), np.float32))
    with pytest.raises(ValueError, match=r"b: expected shape \(5, 4\) to match a, or a single value, got \(4, 4\)"):
        quat.multiply(random_unit(5), random_unit(4))
    with pytest.raises(ValueError, match="axis: expected a unit vector"):
        quat.swing_twist(random_unit(2), np.array([2, 0, 0], np.float32))


def test_continuity_is_per_joint_over_time():
    """(T, J, 4): axis 0 is time, each joint its own stream."""
    t = np.linspace(-0.35, 0.35, 8, dtype=np.float32)
    smooth = np.stack([np.sin(t / 2), 0 * t, 0 * t, np.cos(t / 2)], axis=-1)  # about X
    flipping = np.repeat(np.array([[1, 0, 0, 0]], np.float32), 8, axis=0)   # 180 deg about X
    flipping[1::2] *= -1
    seq = np.stack([smooth, flipping], axis=1)
    fixed = quat.make_continuous(seq)
    np.testing.assert_array_equal(fixed[:, 0], smooth)   # already continuous: untouched
    assert (np.sum(fixed[1:, 1] * fixed[:-1, 1], axis=-1) > 0).all()


def test_non_finite_input_is_refused_by_name():
    good = random_unit(3)
    bad = good.copy()
    bad[2, 1] = np.nan
    for call in (lambda: quat.multiply(good, bad), lambda: quat.rotate(bad, np.zeros(3, np.float32)),
                 lambda: quat.to_matrix(bad), lambda: quat.swing_twist(bad, np.float32([1, 0, 0])),
                 lambda: quat.slerp(bad, good, 0.5), lambda: quat.make_continuous(bad)):
        with pytest.raises(ValueError, match=r"\[2\] \(flat index over the leading axes\) is not finite"):
            call()
    with pytest.raises(ValueError, match="t: expected a finite number"):
        quat.slerp(good, good, float("nan"))
    with pytest.raises(ValueError, match="angle\\[0\\].*not finite"):
        quat.from_axis_angle(np.float32([[1, 0, 0]]), np.float32([np.inf]))


def test_one_angle_for_many_axes():
    axes = np.eye(3, dtype=np.float32)
    q = quat.from_axis_angle(axes, np.float32(np.pi / 2))
    np.testing.assert_allclose(q[:, 3], np.cos(np.pi / 4), atol=1e-7)


def test_misaligned_arrays_are_refused_not_read():
    raw = np.zeros(4 * 4 * 3 + 1, np.uint8)[1:].view(np.float32).reshape(3, 4)
    with pytest.raises(ValueError, match="not aligned to 4 bytes"):
        quat.normalize(raw)


def test_float64_rotation_vectors_round_trip_the_short_way():
    """qmath.to_rotvec is from_rotvec's inverse with the angle in [0, pi] (q and -q alike), zero
    for the identity, NaN where the rotation is NaN (a missing reading stays missing)."""
    from microcap import qmath

    v = np.random.default_rng(7).normal(size=(200, 3))
    v *= (np.linspace(0.0, 0.999 * np.pi, 200) / np.linalg.norm(v, axis=-1))[:, None]
    q = qmath.from_rotvec(v)
    np.testing.assert_allclose(qmath.to_rotvec(q), v, atol=1e-9)
    np.testing.assert_allclose(qmath.to_rotvec(-q), v, atol=1e-9)
    assert np.all(qmath.to_rotvec([0.0, 0.0, 0.0, 1.0]) == 0.0)
    assert np.isnan(qmath.to_rotvec([np.nan] * 4)).all()
