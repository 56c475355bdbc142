# SPDX-License-Identifier: GPL-3.0-or-later
"""Pose sources: programs that solve their own skeleton and stream it (VMC now; Rokoko and Xsens
MVN fit the same path) instead of raw sensors.

Their samples come through the same Source as sensors' (drain(), latest(), status(), the raw
packets a take keeps), marked by the SAMPLE_POSE field: each is one bone of the sender's skeleton,
sensor_id = actor << 8 | bone (the bone as `pose_skeleton(protocol)["bones"]` lists them),
its local rotation in the sender's frame made right-handed at the decoder, and its local position
(docs/conventions.md "Pose sources"). The samples of one sender packet share its counter.

The sender's skeleton is mapped onto the MicroCap rig (H-Anim LOA-1) once, in the native core
(`PoseMapper`, body/pose_map.h: through rest frames, as the retarget maps LOA-1 onto an
armature, the other way), and the result is what a solve gives: local rotations and the root's
translation, so live posing, bake and batch take it as they take a solved sensor pose. There is
no calibration: the sender has done it.

  PoseFrames       drained samples into the sender's frames (each bone holding its last value)
  pose_motion      a whole stream (a take's samples) into a Motion
  PoseLiveSolver   the live session's solver for a pose source (LiveSolver's face)
"""
from __future__ import annotations

import contextlib
import os
import pathlib
from dataclasses import dataclass
from typing import Optional

import numpy as np

from . import _core

# The native mapping of a pose protocol's skeleton onto a MicroCap skeleton: PoseMapper(skeleton,
# protocol).map(rotations (F, B, 4), positions (F, B, 3)) -> (local_rotations, root_translations).
PoseMapper = _core.PoseMapper
SAMPLE_POSE = int(_core.SAMPLE_POSE)
SAMPLE_POSITION = int(_core.SAMPLE_POSITION)


class PoseSourceError(ValueError):
    """A protocol that is not a pose source, or samples that carry no pose."""


def pose_skeleton(protocol: str) -> Optional[dict]:
    """The sender skeleton of `protocol` (names, parents, which bone each LOA-1 joint takes), or
    None for a sensor protocol."""
    return _core.pose_skeleton(protocol)


def is_pose_protocol(protocol: str) -> bool:
    return _core.pose_skeleton(protocol) is not None


def _require_skeleton(protocol: str) -> dict:
    sk = _core.pose_skeleton(protocol)
    if sk is None:
        raise PoseSourceError(f"protocol '{protocol}' is not a pose source (it sends sensor readings)")
    return sk


class PoseFrames:
    """A sender's bones over its packets: add() drained samples, get one frame per packet, every
    bone holding its last value (a sender may spread a frame over several packets) and resting
    (identity, no offset) until first heard."""

    def __init__(self, protocol: str, actor: int = 0):
        self.bone_names = list(_require_skeleton(protocol)["bones"])
        self.actor = int(actor)
        n = len(self.bone_names)
        self.rotations = np.zeros((n, 4), np.float32)
        self.rotations[:, 3] = 1.0
        self.positions = np.zeros((n, 3), np.float32)
        self.heard = np.zeros(n, bool)

    def add(self, samples: dict) -> dict:
        """samples: a drain() or read_take() sample dict. Returns {rotations (F, B, 4), positions
        (F, B, 3), counter (F,), device_time_s (F,), arrival_ns (F,)}, one frame per packet, in
        the order given."""
        ids = np.asarray(samples["sensor_id"], np.int64)
        fields = np.asarray(samples["fields"], np.int64)
        mine = ((fields & SAMPLE_POSE) != 0) & ((ids >> 8) == self.actor)
        idx = np.flatnonzero(mine)
        counter = np.asarray(samples["counter"])[idx]
        starts = np.flatnonzero(np.r_[True, counter[1:] != counter[:-1]]) if len(idx) else np.zeros(0, int)
        n = len(self.bone_names)
        rot = np.empty((len(starts), n, 4), np.float32)
        pos = np.empty((len(starts), n, 3), np.float32)
        bones = (ids[idx] & 0xFF).astype(np.int64)
        q = np.asarray(samples["orientation"], np.float32)[idx]
        p = np.asarray(samples["position"], np.float32)[idx] if "position" in samples else np.zeros((len(idx), 3), np.float32)
        has_p = (fields[idx] & SAMPLE_POSITION) != 0
        ends = np.r_[starts[1:], len(idx)]
        for f, (a, b) in enumerate(zip(starts, ends)):
            ok = bones[a:b] < n
            bb = bones[a:b][ok]
            self.rotations[bb] = q[a:b][ok]
            with_p = has_p[a:b][ok]
            self.positions[bb[with_p]] = p[a:b][ok][with_p]
            self.heard[bb] = True
            rot[f] = self.rotations
            pos[f] = self.positions
        return {"rotations": rot, "positions": pos, "counter": counter[starts],
                "device_time_s": np.asarray(samples["device_time_s"], np.float64)[idx][starts],
                "arrival_ns": np.asarray(samples["arrival_ns"], np.int64)[idx][starts]}


def pose_motion(skeleton, protocol: str, samples: dict, actor: int = 0, times=None):
    """Every packet of one actor in `samples` (a take's or a drain's) as a motion.Motion of
    `skeleton`: one frame per packet, at `times` (seconds, one per frame) or else the sender's
    own clock where it gives one, else arrival. Raises PoseSourceError when no packet carried a
    pose of that actor."""
    from .motion import Motion

    frames = PoseFrames(protocol, actor).add(samples)
    if not len(frames["counter"]):
        raise PoseSourceError(f"no {protocol} pose samples of actor {actor} in the samples given")
    mapper = PoseMapper(skeleton, protocol)
    local, root = mapper.map(frames["rotations"], frames["positions"])
    if times is None:
        t = frames["device_time_s"]
        if not (len(t) < 2 or np.all(np.diff(t) > 0)):
            t = (frames["arrival_ns"] - frames["arrival_ns"][0]) * 1e-9
        times = t - t[0]
    return Motion.from_local(skeleton, np.asarray(times, np.float64), local, root)


@dataclass
class PosePose:
    """One frame from PoseLiveSolver.solve (what LiveSolver's LivePose has that the live tick reads)."""
    world_rotations: np.ndarray             # (J, 4) float32
    world_positions: np.ndarray             # (J, 3)
    local_rotations: np.ndarray             # (J, 4)
    root_translation: Optional[np.ndarray]  # (3,), or None without root motion
    used: np.ndarray                        # (N,) bool: the given samples that went in
    readings: np.ndarray                    # (1, B, 4) the sender's bones as solved (its buffer)


class PoseLiveSolver:
    """The live session's solver for a pose source: the latest sample of each bone (a Source's
    latest()) mapped onto the skeleton, every tick. Always 'calibrated' (the sender calibrates);
    no heading tracker."""

    calibrated = True
    pose_source = True
    tracker = None          # what a live session asks of LiveSolver, answered for a pose source
    calibration = None
    headings = None
    sensor_ids: list = []
    worlds = "shared"
    heading_deg = 0.0

    def __init__(self, skeleton, protocol: str, actor: int = 0, root_motion: bool = True):
        self.skeleton = skeleton
        self.protocol = protocol
        self.actor = int(actor)
        self.root_motion = bool(root_motion)
        self.mapper = PoseMapper(skeleton, protocol)
        n = self.mapper.bone_count
        self._rotations = np.zeros((1, n, 4), np.float32)
        self._rotations[..., 3] = 1.0
        self._positions = np.zeros((1, n, 3), np.float32)

    def calibrate(self, frames, pose):
        raise ValueError(f"a {self.protocol} source needs no calibration: its sender has calibrated")

    def solve(self, sensor_ids, orientations, fresh, fields=None, positions=None) -> PosePose:
        """sensor_ids (N,), orientations (N, 4), fresh (N,) bool, fields (N,) and positions (N, 3)
        as latest() gives them. A bone not fresh keeps the value it last had."""
        ids = np.asarray(sensor_ids, np.int64)
        use = np.asarray(fresh, bool) & ((ids >> 8) == self.actor) & ((ids & 0xFF) < self.mapper.bone_count)
        if fields is not None:
            use &= (np.asarray(fields, np.int64) & SAMPLE_POSE) != 0
        bones = ids[use] & 0xFF
        self._rotations[0, bones] = np.asarray(orientations, np.float32)[use]
        if positions is not None:
            self._positions[0, bones] = np.asarray(positions, np.float32)[use]
        local, root = self.mapper.map(self._rotations, self._positions)
        world, where = _core.forward_kinematics(self.skeleton, local[0], root[0] if self.root_motion else None)
        return PosePose(world_rotations=world, world_positions=where, local_rotations=local[0],
                        root_translation=root[0].copy() if self.root_motion else None, used=use,
                        readings=self._rotations)


def decode_packets(protocol: str, packets: dict) -> dict:
    """Raw packets (Source.drain_packets() or a take's read_take(..., packets=True)["packets"])
    decoded again, one datagram per feed as the source decodes them, each sample stamped with its
    packet's arrival: the pose samples with their positions, which a take's sample rows do not
    keep (the packets are the pose source's record)."""
    decoder = _core.Decoder(protocol)
    offsets = np.asarray(packets["offsets"], np.int64)
    payload = np.ascontiguousarray(packets["bytes"], np.uint8)
    parts = []
    for i, arrival in enumerate(np.asarray(packets["arrival_ns"], np.int64)):
        got = decoder.feed(payload[offsets[i]:offsets[i + 1]])
        if len(got["sensor_id"]):
            got["arrival_ns"][:] = arrival
            parts.append(got)
    if not parts:
        return decoder.feed(b"")  # the columns, empty
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def take_pose_protocol(path: str) -> Optional[str]:
    """The pose protocol a take was recorded from ("vmc"), or None for a sensor take or a file
    that is not a take (read_take then says what is wrong with it). Reads only its sources."""
    import sqlite3

    try:
        uri = pathlib.Path(os.fspath(path)).resolve().as_uri() + "?mode=ro"
        with contextlib.closing(sqlite3.connect(uri, uri=True)) as db:
            protocols = [row[0] for row in db.execute("SELECT protocol FROM sources")]
    except sqlite3.Error:
        return None
    return next((p for p in protocols if isinstance(p, str) and is_pose_protocol(p)), None)


def take_pose_motion(path: str, skeleton, actor: int = 0):
    """A take recorded from a pose source (microcap record, or the add-on's Record) as a Motion of
    `skeleton`, from its raw packets. Raises PoseSourceError when the take has no pose source."""
    from .take import read_take

    take = read_take(path, packets=True)
    protocols = {int(x["source_id"]): x["protocol"] for x in take["sensors"].values()
                 if is_pose_protocol(x["protocol"])}
    packets = take.get("packets")
    if packets is None or not len(packets["arrival_ns"]):
        raise PoseSourceError(f"{path}: no raw packets: a pose source's take keeps its packets")
    if not protocols:
        raise PoseSourceError(f"{path}: no pose source (VMC) among its sources")
    source_id, protocol = next(iter(protocols.items()))
    keep = np.asarray(packets["source_id"], np.int64) == source_id
    offsets = np.asarray(packets["offsets"], np.int64)
    idx = np.flatnonzero(keep)
    chosen = {"arrival_ns": np.asarray(packets["arrival_ns"])[idx],
              "bytes": np.concatenate([packets["bytes"][offsets[i]:offsets[i + 1]] for i in idx]) if len(idx) else np.zeros(0, np.uint8),
              "offsets": np.r_[0, np.cumsum(offsets[idx + 1] - offsets[idx])]}
    return pose_motion(skeleton, protocol, decode_packets(protocol, chosen), actor)
