# SPDX-License-Identifier: GPL-3.0-or-later
"""microcap.keyframes: the native keyframe reduction keeps exactly the keys of the numpy reference
(random motions of fixed seeds, and the real CMU walk), holds its bound at every frame, and
refuses bad input by name."""
import math

import numpy as np
import pytest

from microcap import qmath
from microcap.keyframes import reduce_keys, reduce_keys_reference


def wandering(frames, seed, noise_deg=0.05):
    """Unit quaternions turning about a wandering axis, with sensor-like noise; continuous."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 100.0
    rotvec = np.zeros((frames, 3))
    for axis in range(3):
        for _ in range(3):
            rotvec[:, axis] += rng.uniform(0.05, 0.6) * np.sin(rng.uniform(0.2, 4.0) * t + rng.uniform(0, 6.3))
    rotvec += np.radians(noise_deg) * rng.standard_normal((frames, 3))
    return qmath.continuous(qmath.from_rotvec(rotvec))


def path(frames, seed):
    rng = np.random.default_rng(seed + 100)
    t = np.arange(frames) / 100.0
    return np.stack([0.3 * t, 0.02 * np.sin(6 * t + rng.uniform(0, 6)), 0.1 * np.cos(0.5 * t)], axis=1) \
        + 2e-4 * rng.standard_normal((frames, 3))


def interpolation_error(q, keep):
    """Per frame: the angle between q and the normalised lerp of the kept keys either side."""
    i = np.searchsorted(keep, np.arange(len(q)), side="right") - 1
    i = np.clip(i, 0, len(keep) - 2)
    a, b = keep[i], keep[i + 1]
    u = ((np.arange(len(q)) - a) / (b - a))[:, None]
    return qmath.angle(q[a] * (1 - u) + q[b] * u, q)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
@pytest.mark.parametrize("bound", [0.1, 0.5, 2.0])
def test_native_keeps_the_reference_keys(seed, bound):
    q = wandering(4000, seed)
    native = reduce_keys(q, None, bound)
    reference = reduce_keys_reference(q, None, bound)
    np.testing.assert_array_equal(native, reference)
    assert native[0] == 0 and native[-1] == len(q) - 1
    assert 2 < len(native) < len(q) * (0.3 if bound >= 0.5 else 0.8)  # 0.1 deg: near the noise
    worst = interpolation_error(q / np.linalg.norm(q, axis=1, keepdims=True), native).max()
    assert worst <= math.radians(bound) * (1 + 1e-9)
    assert worst > math.radians(bound) / 4, "the reduction should use the error it is allowed"


@pytest.mark.parametrize("seed", [5, 6])
def test_native_with_locations_keeps_the_reference_keys(seed):
    q, p = wandering(3000, seed), path(3000, seed)
    native = reduce_keys(q, p, 0.5, 1e-3)
    np.testing.assert_array_equal(native, reduce_keys_reference(q, p, 0.5, 1e-3))
    assert len(native) > len(reduce_keys(q, None, 0.5)), "the location bound should add keys"


def test_unnormalised_and_any_component_order():
    q = wandering(2000, 7) * np.random.default_rng(7).uniform(0.5, 2.0, (2000, 1))
    np.testing.assert_array_equal(reduce_keys(q, None, 0.3), reduce_keys_reference(q, None, 0.3))
    wxyz = q[:, [3, 0, 1, 2]]
    np.testing.assert_array_equal(reduce_keys(wxyz, None, 0.3), reduce_keys(q, None, 0.3))


def test_real_walk_keeps_the_reference_keys(cmu_motion):
    from microcap.bvh import read_bvh
    local = read_bvh(cmu_motion).local_rotations().astype(np.float64)
    checked = 0
    for j in range(1, local.shape[1], 3):
        q = qmath.continuous(local[:, j])
        if np.ptp(q, axis=0).max() < 1e-6:
            continue  # a joint that does not move
        np.testing.assert_array_equal(reduce_keys(q, None, 0.5), reduce_keys_reference(q, None, 0.5),
                                      err_msg=f"joint {j}")
        checked += 1
    assert checked >= 5


def test_short_and_constant_curves():
    for k in range(3):
        np.testing.assert_array_equal(reduce_keys(np.tile([0.0, 0, 0, 1], (k, 1))), np.arange(k))
    np.testing.assert_array_equal(reduce_keys(np.tile([0.0, 0, 0, 1], (50, 1))), [0, 49])


def test_bad_input_is_refused_by_name():
    q = wandering(10, 1)
    with pytest.raises(ValueError, match=r"rotations: expected shape \(K, 4\), got \(10, 3\)"):
        reduce_keys(q[:, :3])
    with pytest.raises(ValueError, match=r"locations: expected shape \(10, 3\), got \(9, 3\)"):
        reduce_keys(q, np.zeros((9, 3)))
    with pytest.raises(ValueError, match="max_error_rad must be a positive number"):
        reduce_keys(q, None, 0.0)
    bad = q.copy()
    bad[4] = 0.0
    with pytest.raises(ValueError, match="rotation of key 4 is not a unit quaternion"):
        reduce_keys(bad)
