# SPDX-License-Identifier: GPL-3.0-or-later
"""MVNX segment points in the frames the file's orientations describe.

An MVNX orientation q of a segment turns a point given in that segment's own frame into the
world: point = position(segment) + q p. Format version 4 (MVN 2018-2019) writes the points that
way, as <pos_b>, and its positions and orientations agree to 0.01 degrees.

Format version 3 writes <pos_s>: the points in MVN's zero pose, where every segment frame is
aligned with the world and the arms stretch out sideways. MVN 4.2 (the Meri-020 fixture) then
writes the arm segments' orientations for other segment frames: frames aligned with the world
when the arm hangs, the bone along the frame's -Z as in the legs. Applied to <pos_s> those
orientations put the arms 90 degrees away from the file's own segment positions (upper arm,
forearm), which are what MVN displays. The file says which frames it means in its npose frame:
its positions are the zero pose (every segment origin where the <pos_s> chain puts it), and its
orientations are each segment frame's orientation in that pose, q0. So the points in the
orientations' frames are p_b = q0* p_s, and q q0* p_s closes every joint of the fixture to 0.04
degrees. A segment takes that correction only where it makes the file's positions agree better
than the uncorrected points (a file whose frames already agree keeps its points); a segment with
no segment attached beyond it (hand, head, toes) takes what the segment it hangs from took.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import qmath

__all__ = ["zero_pose_points", "points_in_segment_frames", "segment_links", "bone_direction_errors"]

_ZERO_POSE_TOLERANCE_M = 0.005  # a pose frame's origins this close to the <pos_s> chain: the zero pose


def _chain(points: Dict[str, Dict[str, np.ndarray]]) -> Dict[str, np.ndarray]:
    """Each segment's origin in the zero pose (every orientation the identity), segments chained
    through their shared joint points ("j..." labels), the Pelvis (or first segment) at 0."""
    labels = list(points)
    if not labels:
        return {}
    first = "Pelvis" if "Pelvis" in points else labels[0]
    origin = {first: np.zeros(3)}
    todo = [first]
    while todo:
        seg = todo.pop(0)
        for other in labels:
            if other in origin:
                continue
            shared = [p for p in points[seg] if p.startswith("j") and p in points[other]]
            if shared:
                origin[other] = origin[seg] + points[seg][shared[0]] - points[other][shared[0]]
                todo.append(other)
    return origin


def zero_pose_points(points: Dict[str, Dict[str, np.ndarray]]) -> Dict[str, np.ndarray]:
    """Every point in MVN's zero pose (all orientations the identity), the Pelvis origin at 0."""
    origin = _chain(points)
    out: Dict[str, np.ndarray] = {}
    for seg in origin:
        for p, v in points[seg].items():
            out.setdefault(p, origin[seg] + v)
    return out


def segment_links(labels: List[str], points: Dict[str, Dict[str, np.ndarray]]) -> List[Tuple[int, int, str]]:
    """(segment, child segment, joint point) for every joint of the file: the child's origin is
    the joint point, which the segment also has (Pelvis -> L5 at jL5S1, ...)."""
    links = []
    for s, seg in enumerate(labels):
        for c, child in enumerate(labels):
            if c == s:
                continue
            for p, v in points[child].items():
                if p.startswith("j") and p in points[seg] and np.linalg.norm(v) < 1e-9 \
                        and np.linalg.norm(points[seg][p]) > 1e-9:
                    links.append((s, c, p))
    return links


def bone_direction_errors(labels, points, links, orientation, position) -> np.ndarray:
    """Degrees between q(segment) p(joint point) and position(child) - position(segment), (F, links),
    orientation (F, S, 4) x y z w and position (F, S, 3) as in the file."""
    errors = np.zeros((orientation.shape[0], len(links)))
    for k, (s, c, p) in enumerate(links):
        ours = qmath.rotate(orientation[:, s], points[labels[s]][p])
        theirs = position[:, c] - position[:, s]
        cos = np.sum(ours * theirs, -1) / np.maximum(
            np.linalg.norm(ours, axis=-1) * np.linalg.norm(theirs, axis=-1), 1e-12)
        errors[:, k] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return errors


def _zero_pose_frame(labels, points, poses) -> Optional[np.ndarray]:
    """The orientations (S, 4) of the first pose frame whose positions are the zero pose, or None."""
    origin = _chain(points)
    if len(origin) != len(labels):
        return None
    chain = np.array([origin[seg] for seg in labels])
    for orientation, position in poses:
        if position is None or orientation is None:
            continue
        gap = (position - position[0]) - (chain - chain[0])
        if np.linalg.norm(gap, axis=-1).max() < _ZERO_POSE_TOLERANCE_M:
            return qmath.normalize(orientation)
    return None


def points_in_segment_frames(labels: List[str], points: Dict[str, Dict[str, np.ndarray]], point_kind: str,
                             poses, orientation: np.ndarray, position: np.ndarray) -> Tuple[dict, List[str]]:
    """Every segment's points in the frame its orientations describe (module docstring), and the
    labels of the segments whose <pos_s> points were turned. point_kind "pos_b": as they are.
    poses: [(orientation (S, 4), position (S, 3))] of the file's pose frames, npose first;
    orientation (F, S, 4) x y z w, position (F, S, 3): the normal frames."""
    if point_kind == "pos_b":
        return points, []
    q0 = _zero_pose_frame(labels, points, poses)
    if q0 is None:
        return points, []
    corrected = {seg: {p: qmath.rotate(qmath.conj(q0[s]), v) for p, v in points[seg].items()}
                 for s, seg in enumerate(labels)}
    links = segment_links(labels, points)
    before = bone_direction_errors(labels, points, links, orientation, position).max(axis=0)
    after = bone_direction_errors(labels, corrected, links, orientation, position).max(axis=0)
    turn: Dict[int, bool] = {}
    for k, (s, _, _) in enumerate(links):
        turn[s] = turn.get(s, True) and after[k] < before[k]
    # A segment with no child follows the segment it hangs from (parents come first in MVN's list).
    parent = {c: s for s, c, _ in links}
    for s in range(len(labels)):
        if s not in turn:
            turn[s] = turn.get(parent.get(s, -1), False)
    out = {seg: (corrected[seg] if turn[s] else points[seg]) for s, seg in enumerate(labels)}
    return out, [seg for s, seg in enumerate(labels) if turn[s]]
