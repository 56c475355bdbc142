# SPDX-License-Identifier: GPL-3.0-or-later
"""Keyframe reduction: the fewest keys of a sampled curve whose linear interpolation stays within
an error bound of every sample (the add-on's bake, reduce_error_deg).

    keep = reduce_keys(rotations, locations, max_error_deg=0.5, max_error_location=1e-3)

reduce_keys runs the native KeyReductionJob (native/src/body/key_reduction.cpp);
reduce_keys_reference is the same recursive subdivision in numpy, one level of every segment at a
time, kept for the tests to compare the native one against.
"""
from __future__ import annotations

import math

import numpy as np

from . import qmath
from ._core import reduce_keys as _reduce_keys

__all__ = ["reduce_keys", "reduce_keys_reference"]


def reduce_keys(rotations, locations=None, max_error_deg: float = 0.5,
                max_error_location: float = 1e-3) -> np.ndarray:
    """Indices (sorted, first and last included) of the keys to keep so that linear
    interpolation of the kept quaternion components, normalised, stays within max_error_deg of
    every rotation (K, 4), and linear interpolation of locations (K, 3) within
    max_error_location. Quaternions must be hemisphere-continuous (qmath.continuous), in any
    fixed component order. ValueError for bad shapes, a bad bound or a zero rotation."""
    q = np.asarray(rotations, np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"rotations: expected shape (K, 4), got {q.shape}")
    if len(q) <= 2:
        return np.arange(len(q))
    with np.errstate(invalid="ignore", divide="ignore"):  # zero rows: the job names the key
        q = np.ascontiguousarray(q / np.linalg.norm(q, axis=1, keepdims=True))  # as the reference
    p = None if locations is None else np.ascontiguousarray(locations, np.float64)
    return np.flatnonzero(_reduce_keys(q, p, math.radians(max_error_deg), max_error_location))


def reduce_keys_reference(rotations, locations=None, max_error_deg: float = 0.5,
                          max_error_location: float = 1e-3) -> np.ndarray:
    """reduce_keys in numpy (the reference the tests compare the native job against)."""
    q = np.asarray(rotations, np.float64)
    K = len(q)
    if K <= 2:
        return np.arange(K)
    tol = math.radians(max_error_deg)
    cos2_tol = math.cos(tol / 2) ** 2  # err > 1 exactly where the angle exceeds tol
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    p = None if locations is None else np.asarray(locations, np.float64)
    keep = np.zeros(K, bool)
    keep[0] = keep[-1] = True
    seg_i, seg_j = np.array([0]), np.array([K - 1])
    # Recursive subdivision, one level of every segment at a time (vectorised): each segment
    # whose worst interior frame is beyond the bound is split there.
    while len(seg_i):
        long_enough = seg_j - seg_i >= 2
        seg_i, seg_j = seg_i[long_enough], seg_j[long_enough]
        if not len(seg_i):
            break
        counts = seg_j - seg_i - 1
        starts = np.cumsum(counts) - counts
        sid = np.repeat(np.arange(len(seg_i)), counts)
        k = seg_i[sid] + 1 + (np.arange(counts.sum()) - starts[sid])
        u = ((k - seg_i[sid]) / (seg_j[sid] - seg_i[sid]))[:, None]
        lerp = q[seg_i[sid]] * (1 - u) + q[seg_j[sid]] * u
        if p is None:
            # Rotations only: the angle to q[k] grows as cos^2 of the half angle,
            # (lerp . q_k)^2 / |lerp|^2 (q_k is unit), falls: rank and test by that, no arccos.
            dot = np.einsum("ij,ij->i", lerp, q[k])
            err = cos2_tol / np.maximum(dot * dot / np.einsum("ij,ij->i", lerp, lerp), 1e-300)
        else:
            err = qmath.angle(lerp, q[k]) / tol
            lp = p[seg_i[sid]] * (1 - u) + p[seg_j[sid]] * u
            err = np.maximum(err, np.linalg.norm(lp - p[k], axis=1) / max(max_error_location, 1e-12))
        worst = np.maximum.reduceat(err, starts)
        at_worst = np.flatnonzero(err == worst[sid])
        _, first = np.unique(sid[at_worst], return_index=True)
        split_at = k[at_worst[first]]          # one per segment, in segment order
        split = worst > 1.0
        m = split_at[split]
        keep[m] = True
        seg_i, seg_j = np.concatenate([seg_i[split], m]), np.concatenate([m, seg_j[split]])
    return np.flatnonzero(keep)
