# SPDX-License-Identifier: GPL-3.0-or-later
"""The joint-centre constraint (docs/calibration.md, "Sensors without a shared north"): two sensors
either side of a joint see one acceleration of the joint's centre. For sensor i with specific
force f_i, angular rate ω_i and angular acceleration α_i (its own frame), and r_i the joint
centre from the sensor (its frame), the centre's specific force in that frame is

    g_i = f_i + α_i × r_i + ω_i × (ω_i × r_i)

and in the world, u_i = q_HS_i g_i (q_HS_i the sensor's orientation, its heading turned into the
shared world). With the right headings u_parent = u_child: the vertical parts agree whatever the
headings (gravity is along it), the horizontal parts turn with the relative heading, so every
horizontal acceleration of a joint (walking, arm swings) measures it, 3-DOF joints included.

For fixed headings the constraint is linear in the lever arms r_p, r_c (EdgeAccel.fit: least
squares over the frames, toward a prior), so a heading's cost can have the lever arms fitted
for it (heading_profile), and the fit's residual is the constraint's own noise. Vectors are
float64 (..., 3); orientations (..., 4) x, y, z, w.
"""
from __future__ import annotations

import math
from typing import List, Optional

import numpy as np

from . import qmath
from .joint_constraints import Edge

# How far lever arms found once (at calibration) may be off when fitted again (metres, 1 sigma).
LEVER_SIGMA_M = 0.05
# The least a joint-centre residual is trusted to (m/s², 1 sigma).
MIN_ACCEL_SIGMA = 0.05


def _skew(v):
    """(..., 3, 3) with skew(v) @ r = v × r."""
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def accel_edges(edges: List[Edge], frames) -> List[bool]:
    """Which edges the joint-centre constraint applies to: one joint between two sensors that
    both measure acceleration (the rate, where a sensor sends none, comes from its orientations:
    rates_from_orientations)."""
    if frames.accelerations is None:
        return [False] * len(edges)
    has = np.isfinite(frames.accelerations[..., 0]).mean(axis=0) > 0.5
    return [len(e.joints) == 1 and bool(has[e.parent]) and bool(has[e.child]) for e in edges]


def rates_from_orientations(orientations: np.ndarray, dt: float) -> np.ndarray:
    """(F, S, 3) angular rate in each sensor's frame (rad/s) from its orientations (F, S, 4),
    a central difference: q(t - dt)* q(t + dt) = exp(ω 2 dt / 2). NaN at the ends and next to a
    missing orientation. Any constant turn of the world on the left cancels, so turned or
    calibrated world orientations give the same rates. For sensors that send acceleration but no
    rate (SlimeVR's accel packets, BNO08x-RVC)."""
    q = np.asarray(orientations, np.float64)
    out = np.full(q.shape[:-1] + (3,), np.nan)
    if len(q) < 3:
        return out
    out[1:-1] = qmath.to_rotvec(qmath.mul(qmath.conj(q[:-2]), q[2:])) / (2.0 * dt)
    return out


# The constraint holds at every instant in the world frame, u_p(t) = Y(-x) u_c(t), so any one
# linear filter applied to both sides keeps it: the terms are low-passed in the world frame
# (a triangle LOWPASS_FRAMES either side, about 6 Hz at 100 Hz: a walk's accelerations pass),
# which takes out the accelerometers' noise and the angular acceleration's, a central difference.
LOWPASS_FRAMES = 8


def _trailing_mean(values: np.ndarray, width: int) -> np.ndarray:
    """Mean of each frame and the width - 1 before it (axis 0); NaN where any of them is NaN or
    there are too few."""
    bad = ~np.isfinite(values)
    zero = np.zeros((1,) + values.shape[1:])
    cs = np.cumsum(np.concatenate([zero, np.where(bad, 0.0, values)]), axis=0)
    cb = np.cumsum(np.concatenate([zero, bad]), axis=0)
    out = np.full(values.shape, np.nan)
    out[width - 1:] = (cs[width:] - cs[:-width]) / width
    out[width - 1:][(cb[width:] - cb[:-width]) > 0] = np.nan
    return out


def _lowpass(values: np.ndarray, half: int) -> np.ndarray:
    """values (F, ...) through a centred triangle reaching `half` frames either side (two
    trailing boxcars of half + 1, shifted back); NaN where any frame in reach is NaN."""
    out = _trailing_mean(_trailing_mean(values, half + 1), half + 1)
    centred = np.full(values.shape, np.nan)
    centred[:len(values) - half] = out[half:]
    return centred


def lowpass_at(values: np.ndarray, rows: np.ndarray, half: int = LOWPASS_FRAMES) -> np.ndarray:
    """_lowpass(values, half)[rows], made at those rows alone (a live bin's measured frames):
    the triangle's 2 half + 1 weights summed over the frames in reach; NaN where any of them is
    NaN or the triangle runs off the ends, as _lowpass."""
    rows = np.asarray(rows, np.int64)
    if len(values) <= 2 * half:
        return np.full((len(rows),) + values.shape[1:], np.nan)
    weights = (half + 1 - np.abs(np.arange(-half, half + 1))) / (half + 1) ** 2
    at = np.clip(rows, half, max(len(values) - half - 1, half))
    out = weights[0] * values[at - half]
    for j in range(1, 2 * half + 1):       # a few row-sized products: no (rows, F) weight matrix
        out += weights[j] * values[at - half + j]
    out[(rows < half) | (rows >= len(values) - half)] = np.nan
    return out


def _rates_and_alpha(world: np.ndarray, rates, dt: float):
    """Angular rates (F, S, 3) (a sensor's missing ones from its orientations) and their central
    difference, the angular accelerations (NaN at the ends)."""
    rates = np.asarray(rates, np.float64) if rates is not None else np.full(np.shape(world)[:-1] + (3,), np.nan)
    if not np.isfinite(rates).all():
        rates = np.where(np.isfinite(rates), rates, rates_from_orientations(world, dt))
    alpha = np.full_like(rates, np.nan)
    alpha[1:-1] = (rates[2:] - rates[:-2]) / (2 * dt)
    return rates, alpha


def centre_terms(world: np.ndarray, accelerations: np.ndarray, rates: np.ndarray, dt: float):
    """(A (F, S, 3, 3), b (F, S, 3)): u = A r + b, the specific force of a point r from each
    sensor (its frame) in the world, for sensors' world orientations (F, S, 4), specific forces
    (m/s²) and angular rates (rad/s) (F, S, 3), low-passed in the world frame (above); NaN where
    anything is missing. A sensor's missing rates come from its orientations
    (rates_from_orientations). The reference for frame_terms + lowpass_at (the live path)."""
    rates, alpha = _rates_and_alpha(world, rates, dt)
    rot = qmath.to_matrix(world)
    k = _skew(alpha) + _skew(rates) @ _skew(rates)
    a = _lowpass(rot @ k, LOWPASS_FRAMES)
    b = _lowpass(np.einsum("fsij,fsj->fsi", rot, np.asarray(accelerations, np.float64)), LOWPASS_FRAMES)
    return a, b


def frame_terms(world: np.ndarray, accelerations: np.ndarray, rates, dt: float, frames: slice):
    """centre_terms before the low-pass, at `frames` of the frames given (the rates and their
    differences read the frames either side): (A (n, S, 3, 3), b (n, S, 3)). In closed form,
    skew(ω)² = ω ωᵀ - |ω|² I and the products written out, which costs a third of the
    matrix products on a live bin (a few hundred frames)."""
    lo, hi = frames.indices(len(world))[:2]
    first, last = max(lo - 2, 0), min(hi + 2, len(world))
    rates, alpha = _rates_and_alpha(world[first:last], None if rates is None else rates[first:last], dt)
    keep = slice(lo - first, hi - first)
    rates, alpha = rates[keep], alpha[keep]
    rot = qmath.to_matrix(world[lo:hi])
    k = rates[..., :, None] * rates[..., None, :]
    k[..., [0, 1, 2], [0, 1, 2]] -= np.sum(rates * rates, axis=-1)[..., None]
    k[..., 0, 1] -= alpha[..., 2]
    k[..., 0, 2] += alpha[..., 1]
    k[..., 1, 0] += alpha[..., 2]
    k[..., 1, 2] -= alpha[..., 0]
    k[..., 2, 0] -= alpha[..., 1]
    k[..., 2, 1] += alpha[..., 0]
    a = rot[..., :, 0, None] * k[..., None, 0, :]
    a += rot[..., :, 1, None] * k[..., None, 1, :]
    a += rot[..., :, 2, None] * k[..., None, 2, :]
    acc = np.asarray(accelerations[lo:hi], np.float64)
    b = rot[..., 0] * acc[..., 0, None] + rot[..., 1] * acc[..., 1, None] + rot[..., 2] * acc[..., 2, None]
    return a, b


def _yaw_matrices(x) -> np.ndarray:
    """(..., 3, 3) Y(-x): turns by -x about H-Anim's +Y."""
    x = np.asarray(x, np.float64)
    c, s = np.cos(x), np.sin(x)
    z, o = np.zeros_like(x), np.ones_like(x)
    return np.stack([np.stack([c, z, -s], -1), np.stack([z, o, z], -1), np.stack([s, z, c], -1)], -2)


class EdgeAccel:
    """One edge's joint-centre constraint over a set of frames: u = A r + b for each side
    (centre_terms' A (F, 3, 3), b (F, 3) of the parent and the child), the lever arms (6,) and
    the constraint's noise (m/s²)."""

    def __init__(self, ap, bp, ac, bc, prior, prior_sigma=LEVER_SIGMA_M, correlated: float = 1.0):
        self.ap, self.bp, self.ac, self.bc = (np.array(m, np.float64) for m in (ap, bp, ac, bc))
        self.valid = (np.isfinite(self.ap).all(axis=(1, 2)) & np.isfinite(self.bp).all(axis=1)
                      & np.isfinite(self.ac).all(axis=(1, 2)) & np.isfinite(self.bc).all(axis=1))
        for m in (self.ap, self.bp, self.ac, self.bc):
            m[~self.valid] = 0.0
        self.prior = np.asarray(prior, np.float64)
        self.prior_sigma = prior_sigma
        self.lever = self.prior.copy()
        self.sigma = math.inf
        self.correlated = correlated
        self.covariance = np.eye(6) * prior_sigma ** 2

    def fit(self, x) -> float:
        """Least squares for the lever arms with u_p = Y(-x) u_c at relative headings x (scalar or
        per frame), the prior at prior_sigma; sets and returns the residual RMS (the noise)."""
        y = np.broadcast_to(_yaw_matrices(x), self.ap.shape)
        a = np.concatenate([self.ap, -(y @ self.ac)], axis=2)[self.valid].reshape(-1, 6)
        b = (np.einsum("fij,fj->fi", y, self.bc) - self.bp)[self.valid].reshape(-1)
        if len(b) < 12:
            self.sigma = math.inf
            return self.sigma
        residual = b - a @ self.prior
        gram, moment = a.T @ a, a.T @ residual
        # Twice: the noise first from the prior's fit, then from the fit's own residual. Frames
        # count as correlated over `correlated` of them; the covariance is large along what the
        # motion leaves unseen (a hinge's axis, two segments turning as one).
        noise = max(float(np.sqrt(np.mean(residual ** 2))), MIN_ACCEL_SIGMA)
        for _ in range(2):
            scale = 1.0 / (noise ** 2 * self.correlated)
            self.covariance = np.linalg.inv(gram * scale + np.eye(6) / self.prior_sigma ** 2)
            self.lever = self.prior + self.covariance @ moment * scale
            noise = max(float(np.sqrt(np.mean((b - a @ self.lever) ** 2))), MIN_ACCEL_SIGMA)
        self.sigma = noise
        return self.sigma

    def centres(self):
        """(u_p, u_c) (F, 3) with the current lever arms."""
        return (np.einsum("fij,j->fi", self.ap, self.lever[:3]) + self.bp,
                np.einsum("fij,j->fi", self.ac, self.lever[3:]) + self.bc)

    def residuals(self, x, weight: float):
        """Horizontal residuals and their derivatives in x (horizontal_residual), 0 where a frame
        is missing anything."""
        if not math.isfinite(self.sigma):
            return None
        up, uc = self.centres()
        r, j = horizontal_residual(up, uc, x, self.sigma, weight)
        return r * self.valid[:, None], j * self.valid[:, None]


def heading_profile(accel: EdgeAccel, grid: np.ndarray, weight: float):
    """The joint-centre constraint as a cost of the relative heading alone, the lever arms
    fitted afresh for each x of the grid (a variable projection): (cost (G,), half the weighted
    squared residual above its least; lever arms (G, 6)). Sets accel.sigma to the best fit's."""
    rms, levers = [], []
    for x in grid:
        rms.append(accel.fit(float(x)))
        levers.append(accel.lever.copy())
    rms = np.array(rms)
    best = int(np.argmin(rms))
    accel.sigma, accel.lever = float(rms[best]), levers[best]
    frames = int(accel.valid.sum())
    cost = 0.5 * weight * 3 * frames * ((rms / rms[best]) ** 2 - 1.0)
    return cost, np.array(levers)


def horizontal_residual(u_parent: np.ndarray, u_child: np.ndarray, x, sigma: float, weight: float):
    """(r (..., F, 2), dr/dx (..., F, 2)) of u_parent - Y(-x) u_child in the horizontal plane (H-Anim
    X and Z), weighted, for relative headings x (..., F)."""
    c, s = np.cos(x), np.sin(x)
    # Y(-x) turns (X, Z) = (u_x, u_z) by -x about +Y: X' = c u_x - s u_z, Z' = s u_x + c u_z.
    vx = c * u_child[..., 0] - s * u_child[..., 2]
    vz = s * u_child[..., 0] + c * u_child[..., 2]
    scale = math.sqrt(weight) / sigma
    r = np.stack([u_parent[..., 0] - vx, u_parent[..., 2] - vz], -1) * scale
    j = np.stack([vz, -vx], -1) * scale
    return r, j


def edge_measurement(ap, bp, ac, bc, prior, x: float, weight: float, correlated: float = 1.0,
                     prior_sigma: float = LEVER_SIGMA_M, valid: Optional[np.ndarray] = None):
    """One measurement of an edge's relative heading from its joint-centre terms over a bin
    (centre_terms' A, b of the parent and the child at the bin's frames), linearised about the
    heading x: the lever arms fitted at x (EdgeAccel.fit), then the horizontal residuals'
    Gauss-Newton step, (z, information), as drift.bin_measurements makes it for one bin of an
    edge with a joint-centre constraint; None where too few frames have every term (the
    caller then measures the edge by its orientations). Written out for a live tick: the
    frames missing a term dropped instead of zeroed, Y(-x) one matrix, no EdgeAccel. `valid`
    (F,) the frames with every term, when the caller knows them (a live bin's, made once for
    every sensor)."""
    if valid is None:
        valid = (np.isfinite(ap).all(axis=(1, 2)) & np.isfinite(bp).all(axis=1)
                 & np.isfinite(ac).all(axis=(1, 2)) & np.isfinite(bc).all(axis=1))
    kept = int(valid.sum())
    if 3 * kept < 12:
        return None
    if kept < len(valid):
        ap, bp, ac, bc = ap[valid], bp[valid], ac[valid], bc[valid]
    c, s = math.cos(float(x)), math.sin(float(x))
    y = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])     # _yaw_matrices(x), one matrix
    a = np.concatenate([ap, -(y @ ac)], axis=2).reshape(-1, 6)
    b = (bc @ y.T - bp).reshape(-1)
    prior = np.asarray(prior, np.float64)
    residual = b - a @ prior
    gram, moment = a.T @ a, a.T @ residual
    noise = max(math.sqrt(float(residual @ residual) / len(b)), MIN_ACCEL_SIGMA)
    lever = prior
    for _ in range(2):     # as EdgeAccel.fit
        scale = 1.0 / (noise ** 2 * correlated)
        covariance = np.linalg.inv(gram * scale + np.eye(6) / prior_sigma ** 2)
        lever = prior + covariance @ moment * scale
        left = b - a @ lever
        noise = max(math.sqrt(float(left @ left) / len(b)), MIN_ACCEL_SIGMA)
    r, j = horizontal_residual(ap @ lever[:3] + bp, ac @ lever[3:] + bc, x, noise, weight)
    information = float(np.sum(j * j))
    z = float(np.sum(j * (j * x - r))) / information if information > 0 else 0.0
    return z, information
