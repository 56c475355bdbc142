# SPDX-License-Identifier: GPL-3.0-or-later
"""Each sensor's heading drift through a take (docs/calibration.md, "Drift"; the second stage of
worlds.py), for sensors without a shared north.

After calibration every sensor's segment orientation is q_i(t) (the calibrated solve of the
readings turned by the headings found at calibration). A sensor whose world has since turned by
d_i(t) about the vertical (its gyro's bias, integrated) gives Y(-d_i(t)) q_i(t) instead. Across an
edge of the sensor tree only the difference x = d_child - d_parent shows, in the relative rotation
q_parent* Y(-x) q_child, so each edge is followed on its own: the joint's residuals
(joint_constraints.py, and the joint-centre accelerations where the take has them) linearised in
x, summed over bins of BIN_S into one measurement of x per bin with its information (a bin
where the joint did nothing carries none: it is weighted, never clamped), and a two-state
(x and its rate) random-walk model through the bins:

    x_k+1 = x_k + T r_k + w,  r_k+1 = r_k + v

Offline (smooth_drift) a Kalman filter forward and a Rauch-Tung-Striebel pass backward, repeated
with the residuals linearised again about the smoothed path; each sensor's drift is then the sum
of its edges' from the reference down.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List

import numpy as np

from . import qmath
from .joint_constraints import CORR_S, POSTURE_S, Edge, EdgeScales, edge_components, edge_terms, yaw

BIN_S = 2.0                       # seconds of motion per measurement
SUB_HZ = 20.0                     # frames per second the residuals are read at
STEP = math.radians(0.25)         # numerical derivative step
DEG_PER_MIN = math.radians(1.0) / 60.0     # radians per second
# The random walk: a bias (rate) that wanders by RATE_WALK deg/min per sqrt(minute), a heading
# that wanders by HEADING_WALK deg per sqrt(minute) beyond it, a rate prior of RATE_PRIOR deg/min.
RATE_WALK = 0.5
HEADING_WALK = 0.2
RATE_PRIOR = 10.0
START_SIGMA = math.radians(0.5)   # the drift at calibration is 0, within at least this


@dataclass
class EdgeBins:
    """Measurements of each edge's relative drift per bin: z (B, E) radians, information (B, E)
    (1 / variance), at times (B,) seconds."""
    times: np.ndarray
    z: np.ndarray
    information: np.ndarray


def _process(dt: float):
    """(F, Q) of the two-state model over dt seconds."""
    q_rate = (RATE_WALK * DEG_PER_MIN) ** 2 / 60.0          # (rad/s)^2 per second
    q_heading = math.radians(HEADING_WALK) ** 2 / 60.0      # rad^2 per second
    f = np.array([[1.0, dt], [0.0, 1.0]])
    q = q_rate * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]) + np.diag([q_heading * dt, 0.0])
    return f, q


def initial_state(count: int, start_sigma=None):
    """(x (E, 2), P (E, 2, 2)) at calibration: no drift yet, within start_sigma (per edge, radians:
    how well calibration found the edge's relative heading; at least START_SIGMA), any rate within
    RATE_PRIOR. The smoother may then move the start within what calibration left open, instead of
    taking a constant offset for a drift."""
    x = np.zeros((count, 2))
    start = np.maximum(np.broadcast_to(START_SIGMA if start_sigma is None else start_sigma, (count,)),
                       START_SIGMA)
    p = np.zeros((count, 2, 2))
    p[:, 0, 0] = start ** 2
    p[:, 1, 1] = (RATE_PRIOR * DEG_PER_MIN) ** 2
    return x, p


def predict(x, p, dt: float):
    f, q = _process(dt)
    return x @ f.T, f @ p @ f.T + q


def update(x, p, z, information):
    """One scalar measurement z of each edge's x with its information (0: none)."""
    r = 1.0 / np.maximum(information, 1e-12)
    s = p[:, 0, 0] + r
    k = p[:, :, 0] / s[:, None]                              # (E, 2)
    innovation = z - x[:, 0]
    x = x + k * innovation[:, None]
    p = p - k[:, :, None] * p[:, None, 0, :]
    return x, p


def smooth(bins: EdgeBins, start_time: float, start_sigma=None):
    """Forward Kalman filter and backward RTS pass over the bins: (x (B, E), rate (B, E),
    sigma (B, E)) at the bin times."""
    count = bins.z.shape[1]
    x, p = initial_state(count, start_sigma)
    t = start_time
    xs, ps, xp, pp = [], [], [], []
    for b, tb in enumerate(bins.times):
        x, p = predict(x, p, tb - t)
        xp.append(x)
        pp.append(p)
        x, p = update(x, p, bins.z[b], bins.information[b])
        xs.append(x)
        ps.append(p)
        t = tb
    xs, ps = np.array(xs), np.array(ps)
    for b in range(len(bins.times) - 2, -1, -1):
        f, _ = _process(bins.times[b + 1] - bins.times[b])
        gain = ps[b] @ f.T @ np.linalg.inv(pp[b + 1])         # (E, 2, 2)
        xs[b] = xs[b] + np.einsum("eij,ej->ei", gain, xs[b + 1] - xp[b + 1])
        ps[b] = ps[b] + gain @ (ps[b + 1] - pp[b + 1]) @ np.transpose(gain, (0, 2, 1))
    return xs[..., 0], xs[..., 1], np.sqrt(np.maximum(ps[..., 0, 0], 0.0))


# ----------------------------------------------------------------------------------------------
# Measurements


def edge_drift_terms(edge: Edge, scales: EdgeScales, parent, child, pose_components, x, weight):
    """Per frame, the edge's weighted residuals r (F, n) and their derivative j (F, n) in its
    relative drift, at drifts x (F,), for segment orientations parent, child (F, 4) as calibrated;
    and per frame the twist (F,) with its derivative, for the bins' twist prior. weight: each
    frame's share of an independent sample."""
    offsets = np.array([-STEP, 0.0, STEP])
    turned = qmath.mul(yaw(-(x[None, :] + offsets[:, None])), child[None])
    components = edge_components(edge, parent[None], turned)              # (3, F, 3)
    locked, excess, twist = edge_terms(edge, components, pose_components)
    per_frame = np.sqrt(weight)
    r = np.concatenate([locked * (per_frame / scales.locked_sigma),
                        excess[..., ~edge.locked] * (per_frame / scales.excess_sigma)], axis=-1)
    j = (r[2] - r[0]) / (2 * STEP)
    dt = (twist[2] - twist[0]) / (2 * STEP)
    return r[1], j, twist[1], dt


def bin_measurements(edges: List[Edge], scales: List[EdgeScales], orientations, pose_components,
                     times, x_lin, bin_s: float = BIN_S, accel=None, twist_centres=None) -> EdgeBins:
    """One measurement of each edge's relative drift per bin of bin_s seconds, from segment
    orientations (F, S, 4) at times (F,), linearised about x_lin (F, E). accel: per edge a
    joint_accel.EdgeAccel over the same frames, or None; an edge that has one is measured by the
    joint-centre constraint alone (calibration_headings._Model.residuals says why), its lever arms
    fitted again about x_lin first. twist_centres: per edge where the mean twist (against its
    range's centre, radians) stays (twist_centres_at), default 0."""
    frames = len(times)
    edges_n = len(edges)
    dt = float(np.median(np.diff(times))) if frames > 1 else 1.0 / SUB_HZ
    weight = min(dt / CORR_S, 1.0)
    index = np.floor((times - times[0]) / bin_s).astype(np.int64)
    count = int(index[-1]) + 1 if frames else 0
    jj = np.zeros((count, edges_n))
    jz = np.zeros((count, edges_n))
    for k, e in enumerate(edges):
        if not e.constrained:
            continue
        x = x_lin[:, k]
        parent, child = orientations[:, e.parent], orientations[:, e.child]
        valid = np.isfinite(parent[:, 0]) & np.isfinite(child[:, 0])
        if not valid.all():   # a frame without both readings says nothing
            parent = np.where(valid[:, None], parent, orientations[:, e.parent][valid][:1])
            child = np.where(valid[:, None], child, orientations[:, e.child][valid][:1])
        if not valid.any():
            continue
        constraint = accel[k] if accel is not None else None
        if constraint is not None and math.isfinite(constraint.fit(x)):
            r, j = constraint.residuals(x, weight)
            r, j = r.reshape(len(x), -1), j.reshape(len(x), -1)
        else:
            constraint = None
            r, j, twist, dtwist = edge_drift_terms(e, scales[k], parent, child, pose_components[k],
                                                   x, weight)
            r, j, twist, dtwist = r * valid[:, None], j * valid[:, None], twist * valid, dtwist * valid
        jj[:, k] = np.bincount(index, np.sum(j * j, axis=1), count)
        jz[:, k] = np.bincount(index, np.sum(j * (j * x[:, None] - r), axis=1), count)
        if constraint is None and math.isfinite(e.twist_sigma):
            n = np.maximum(np.bincount(index, valid, count), 1)
            w = math.sqrt(bin_s / POSTURE_S) / e.twist_sigma
            centre = 0.0 if twist_centres is None else float(twist_centres[k])
            mean_twist = w * (np.bincount(index, twist, count) / n - centre)
            mean_j = w * np.bincount(index, dtwist, count) / n
            mean_x = np.bincount(index, x, count) / n
            jj[:, k] += mean_j ** 2
            jz[:, k] += mean_j * (mean_j * mean_x - mean_twist)
    information = jj
    z = np.where(information > 0, jz / np.where(information > 0, information, 1.0), 0.0)
    centres = times[0] + (np.arange(count) + 0.5) * bin_s
    return EdgeBins(centres, z, information)


def path_matrix(edges: List[Edge], count: int) -> np.ndarray:
    """(S, E): 1 where edge k lies on sensor i's path from the reference down."""
    parent_edge = {e.child: k for k, e in enumerate(edges)}
    out = np.zeros((count, len(edges)))
    for i in range(count):
        node = i
        while node in parent_edge:   # a tree: every path ends at the reference
            k = parent_edge[node]
            out[i, k] = 1.0
            node = edges[k].parent
    return out


def sensor_drift(edges: List[Edge], edge_values: np.ndarray, count: int,
                 paths: Optional[np.ndarray] = None) -> np.ndarray:
    """Per sensor (..., S) the sum of its edges' values (..., E) from the reference down;
    `paths` the edges' path_matrix, when already made."""
    paths = path_matrix(edges, count) if paths is None else paths
    return np.asarray(edge_values, np.float64) @ paths.T


@dataclass
class DriftResult:
    offsets: np.ndarray          # (F, S) radians: each sensor's drift since calibration
    sigma: np.ndarray            # (F, S) radians
    rates: np.ndarray            # (S,) radians per second: the smoothed rate, averaged over the take
    edge_information: np.ndarray  # (E,) summed over the take


def subsample_step(times) -> int:
    """Every how many frames the residuals are read (SUB_HZ)."""
    return max(1, int(round(1.0 / (SUB_HZ * float(np.median(np.diff(times)))))))


def twist_centres_at(edges: List[Edge], orientations, rows) -> np.ndarray:
    """Per edge the mean twist (against its range's centre, radians) over the frames `rows` of
    calibrated orientations (F, S, 4): where the performer's habitual twist of each 3-DOF joint
    sits. Drift is measured as the departure from it, not from the range's centre, which the
    calibration's twist prior only approximately held (the habit's own offset would otherwise
    pull every loosely pinned edge off as the bins accumulate)."""
    out = np.zeros(len(edges))
    for k, e in enumerate(edges):
        if not e.constrained or not math.isfinite(e.twist_sigma):
            continue
        components = edge_components(e, orientations[rows, e.parent], orientations[rows, e.child])
        twist = components[..., 0] - 0.5 * (e.lo[0] + e.hi[0])
        out[k] = float(np.nanmean(twist)) if np.isfinite(twist).any() else 0.0
    return out


def smooth_drift(edges, scales, orientations, pose_components, times, start_time: float,
                 iterations: int = 3, accel=None, start_sigma=None, twist_centres=None) -> DriftResult:
    """Every sensor's drift since calibration over the frames at `times` (module docstring):
    orientations (F, S, 4) the calibrated segment orientations, read every subsample_step frames
    (as accel, per edge an EdgeAccel over those frames or None, must be); the result is
    interpolated back to every frame."""
    sub = slice(None, None, subsample_step(times))
    q, t = orientations[sub], times[sub]
    x_lin = np.zeros((len(t), len(edges)))
    for _ in range(iterations):
        bins = bin_measurements(edges, scales, q, pose_components, t, x_lin, accel=accel,
                                twist_centres=twist_centres)
        x, rate, sigma = smooth(bins, start_time, start_sigma)
        x_lin = np.stack([np.interp(t, np.concatenate([[start_time], bins.times]),
                                    np.concatenate([[0.0], x[:, k]])) for k in range(len(edges))], axis=1)
    grid = np.concatenate([[start_time], bins.times])
    at = np.stack([np.interp(times, grid, np.concatenate([[0.0], x[:, k]])) for k in range(len(edges))], axis=1)
    sig = np.stack([np.interp(times, grid, np.concatenate([[START_SIGMA], sigma[:, k]]))
                    for k in range(len(edges))], axis=1)
    count = orientations.shape[1]
    offsets = sensor_drift(edges, at, count)
    variance = sensor_drift(edges, sig ** 2, count)
    rates = sensor_drift(edges, rate.mean(axis=0), count)
    return DriftResult(offsets, np.sqrt(variance), rates, bins.information.sum(axis=0))
