# SPDX-License-Identifier: GPL-3.0-or-later
"""Vectorised quaternion arithmetic in numpy, float64, component order (x, y, z, w): MicroCap's
order (docs/conventions.md). Hamilton product, a * b applies b first, active rotations.

The one set of float64 helpers of the package and the add-on (microcap.quat is the native
float32 one). Nothing here knows about Blender or its (w, x, y, z) order: the add-on's
blender_frames.py is the one place that converts to and from Blender.
"""
from __future__ import annotations

import numpy as np

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def asq(q) -> np.ndarray:
    return np.asarray(q, np.float64)


def mul(a, b) -> np.ndarray:
    """Hamilton product a * b (rotate by b, then by a); broadcasts over leading axes. A
    constant (4,) operand against a batch goes through one 4x4 matrix product (fast path)."""
    a, b = asq(a), asq(b)
    if b.ndim == 1 and a.ndim > 1:
        return a @ right_matrix(b)
    if a.ndim == 1 and b.ndim > 1:
        return b @ left_matrix(a)
    shape = np.broadcast_shapes(a.shape, b.shape)
    out = np.empty(shape)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def right_matrix(b) -> np.ndarray:
    """M with (a * b) = a @ M for row quaternions a (x y z w)."""
    bx, by, bz, bw = b
    return np.array([[bw, -bz, by, -bx],
                     [bz, bw, -bx, -by],
                     [-by, bx, bw, -bz],
                     [bx, by, bz, bw]])


def left_matrix(a) -> np.ndarray:
    """M with (a * b) = b @ M for row quaternions b (x y z w)."""
    ax, ay, az, aw = a
    return np.array([[aw, az, -ay, -ax],
                     [-az, aw, ax, -ay],
                     [ay, -ax, aw, -az],
                     [ax, ay, az, aw]])


_CONJ = np.array([-1.0, -1.0, -1.0, 1.0])


def conj(q) -> np.ndarray:
    return asq(q) * _CONJ


def from_rotvec(v) -> np.ndarray:
    """Rotations (..., 4) from rotation vectors (..., 3): axis times angle in radians."""
    v = np.asarray(v, np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    safe = np.where(angle > 1e-12, angle, 1.0)
    return np.concatenate([v / safe * np.sin(angle / 2), np.cos(angle / 2)], -1)


def to_rotvec(q) -> np.ndarray:
    """Rotation vectors (..., 3) of rotations (..., 4), the short way round (angle in [0, pi]):
    from_rotvec's inverse. NaN where q has NaN."""
    q = asq(q)
    q = np.where(q[..., 3:] < 0, -q, q)
    sine = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sine, q[..., 3:])
    axis = np.where(sine > 1e-12, q[..., :3] / np.maximum(sine, 1e-12), 0.0)
    return axis * angle


def normalize(q) -> np.ndarray:
    q = asq(q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def rotate(q, v) -> np.ndarray:
    """q v q* for unit q (..., 4) and vectors (..., 3)."""
    q, v = asq(q), asq(v)
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def to_matrix(q) -> np.ndarray:
    """(..., 3, 3) rotation matrices m[row, col], v' = m v."""
    q = normalize(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def from_matrix(m) -> np.ndarray:
    """Unit quaternions (w >= 0) from rotation matrices (..., 3, 3); columns are scaled to unit
    length first, so a rotation with a uniform or per-axis scale gives its rotation."""
    m = np.asarray(m, np.float64)
    r = m / np.linalg.norm(m, axis=-2, keepdims=True)  # columns to unit length (drops scale)
    tr = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    cand = np.stack([
        np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1], 1 + tr], -1),
        np.stack([1 + r[..., 0, 0] - r[..., 1, 1] - r[..., 2, 2], r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 2, 1] - r[..., 1, 2]], -1),
        np.stack([r[..., 0, 1] + r[..., 1, 0], 1 - r[..., 0, 0] + r[..., 1, 1] - r[..., 2, 2], r[..., 1, 2] + r[..., 2, 1], r[..., 0, 2] - r[..., 2, 0]], -1),
        np.stack([r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1], 1 - r[..., 0, 0] - r[..., 1, 1] + r[..., 2, 2], r[..., 1, 0] - r[..., 0, 1]], -1),
    ], axis=-2)  # (..., 4 candidates, 4)
    diag = np.stack([tr, r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return np.where(q[..., 3:4] < 0, -q, q)


def swing(u, v) -> np.ndarray:
    """The smallest rotation taking direction u onto direction v (3,) -> (4,)."""
    u = asq(u) / np.linalg.norm(u)
    v = asq(v) / np.linalg.norm(v)
    d = float(np.dot(u, v))
    if d < -0.999999:
        axis = np.cross(u, [0.0, 0.0, 1.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(u, [1.0, 0.0, 0.0])
        axis /= np.linalg.norm(axis)
        return np.array([*axis, 0.0])
    return normalize(np.array([*np.cross(u, v), 1.0 + d]))


def continuous(q) -> np.ndarray:
    """A copy of q (T, ..., 4) with each quaternion negated where needed so that it stays in the
    previous one's hemisphere along axis 0 (interpolating keys then takes the short way)."""
    q = asq(q)
    if len(q) < 2:
        return q.copy()
    dots = np.einsum("...i,...i->...", q[1:], q[:-1])
    sign = np.ones(q.shape[:-1])
    sign[1:] = 1.0 - 2.0 * (np.cumsum(dots < 0, axis=0) % 2)
    return q * sign[..., None]


def angle(a, b) -> np.ndarray:
    """Angle in radians between rotations a and b (same shape (..., 4))."""
    d = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def slerp(a, b, t) -> np.ndarray:
    """Shortest-arc interpolation between a and b (..., 4) by t (...,)."""
    a, b = asq(a), asq(b)
    t = asq(t)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-6
    s_safe = np.where(small, 1.0, s)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / s_safe)
    wb = np.where(small, t, np.sin(t * theta) / s_safe)
    return normalize(wa * a + wb * b)


def resample(times, q, new_times) -> np.ndarray:
    """Slerp of the sequence q (F, ..., 4) sampled at increasing `times` (F,) at `new_times` (K,);
    times outside are held at the ends. Only the frames needed are read (and made float64), so
    a long float32 q can be resampled a block of new times at a time."""
    times = np.asarray(times, np.float64)
    new_times = np.asarray(new_times, np.float64)
    q = np.asarray(q)
    if len(times) == 1:
        return np.broadcast_to(asq(q[0]), (len(new_times),) + q.shape[1:]).copy()
    i = np.clip(np.searchsorted(times, new_times, side="right") - 1, 0, len(times) - 2)
    u = np.clip((new_times - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
    exact = (u < 1e-9) | (u > 1.0 - 1e-9)
    if np.all(exact):  # the new times are samples (same rate): no interpolation needed
        return q[np.where(u > 0.5, i + 1, i)].astype(np.float64)
    u = np.broadcast_to(u.reshape((-1,) + (1,) * (q.ndim - 2)), (len(new_times),) + q.shape[1:-1])
    return slerp(q[i], q[i + 1], u)


def resample_linear(times, v, new_times) -> np.ndarray:
    """Linear interpolation of v (F, ...) at new_times, held at the ends; float64, reading only
    the frames needed."""
    times = np.asarray(times, np.float64)
    v = np.asarray(v)
    if len(times) == 1:
        return np.broadcast_to(np.asarray(v[0], np.float64), (len(new_times),) + v.shape[1:]).copy()
    i = np.clip(np.searchsorted(times, new_times, side="right") - 1, 0, len(times) - 2)
    u = np.clip((np.asarray(new_times) - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
    u = u.reshape((-1,) + (1,) * (v.ndim - 1))
    return v[i] * (1 - u) + v[i + 1] * u
