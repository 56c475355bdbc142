# SPDX-License-Identifier: GPL-3.0-or-later
"""Take files: SQLite in WAL mode, schema in docs/take-format.md. A take is written in
transactions of at most 100 ms, so a crash loses at most the last 100 ms, and it can be read
while it grows."""
from __future__ import annotations

import json
import os
import sqlite3
import time
from typing import Mapping, Optional

import numpy as np

from . import _core

FORMAT = "microcap-take"
VERSION = 1
COMMIT_INTERVAL_S = 0.1

SCHEMA = _core.TAKE_SCHEMA  # native/src/take/take_writer.cpp: one schema for both writers

# SensorSample field bits (native/include/microcap/protocols/sample.h).
HAS_COUNTER, HAS_TIME, HAS_ACCEL, HAS_RATE, HAS_STATUS = 1, 2, 4, 8, 16
OWN_HEADING = 32  # the orientation's heading is the sensor's own (no magnetometer behind it)


class TakeError(Exception):
    """A take that cannot be opened or read: the message names the file."""


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class TakeWriter:
    """Appends samples to a new take. Commits at most every 100 ms (flush() forces one)."""

    def __init__(self, path: str, metadata: Optional[Mapping[str, str]] = None):
        if os.path.exists(path):
            raise TakeError(f"{path}: already exists; a take is never overwritten")
        self.path = path
        try:
            self._db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        except sqlite3.Error as exc:
            raise TakeError(f"{path}: cannot create the take ({exc})") from exc
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable to the last commit
        self._db.executescript(SCHEMA)
        meta = {"format": FORMAT, "version": str(VERSION), "created_utc": _utc_now()}
        meta.update({k: str(v) for k, v in (metadata or {}).items()})
        self._db.executemany("INSERT INTO meta VALUES (?, ?)", meta.items())
        self._sensor_ids: dict = {}
        self._db.execute("BEGIN")
        self._opened = time.monotonic()
        self.samples_written = 0
        self.packets_written = 0

    def add_source(self, url: str, protocol: str) -> int:
        cur = self._db.execute("INSERT INTO sources (url, protocol, opened_utc) VALUES (?, ?, ?)",
                               (url, protocol, _utc_now()))
        return int(cur.lastrowid)

    def _sensor(self, source_id: int, key: int) -> int:
        sid = self._sensor_ids.get((source_id, key))
        if sid is None:
            cur = self._db.execute("INSERT INTO sensors (source_id, sensor_key, name) VALUES (?, ?, ?)",
                                   (source_id, key, f"sensor {key}"))
            sid = self._sensor_ids[(source_id, key)] = int(cur.lastrowid)
        return sid

    def label_sensor(self, source_id: int, key: int, name: Optional[str] = None,
                     segment: Optional[str] = None) -> None:
        """Names a sensor and sets the H-Anim segment it is strapped to (its row is made if no
        sample has come yet). None leaves a field as it is."""
        sid = self._sensor(source_id, int(key))
        if name is not None:
            self._db.execute("UPDATE sensors SET name = ? WHERE id = ?", (name, sid))
        if segment is not None:
            self._db.execute("UPDATE sensors SET segment = ? WHERE id = ?", (segment or None, sid))

    def append(self, source_id: int, samples: Mapping[str, np.ndarray]) -> None:
        """Appends the arrays of Source.drain() / Decoder.feed()."""
        n = len(samples["sensor_id"])
        if n:
            # Column by column in numpy, NULL where the sample's field bit says the protocol does
            # not carry the value: a row at a time in Python would cost a recorder of 32 sensors
            # at 1000 Hz most of a core.
            fields = np.asarray(samples["fields"], np.uint32)
            keys, first, inverse = np.unique(np.asarray(samples["sensor_id"]), return_index=True,
                                             return_inverse=True)
            row_of = {}
            for k in np.argsort(first):  # a new sensor's row made in the order it first appears
                row_of[k] = self._sensor(source_id, int(keys[k]))
            ids = np.array([row_of[k] for k in range(len(keys))], np.int64)[inverse]

            def column(values, bit, kind=np.float64):
                out = np.asarray(values).astype(kind).astype(object)
                out[(fields & bit) == 0] = None
                return out.tolist()

            q = np.asarray(samples["orientation"], np.float64)
            a = np.asarray(samples["acceleration"], np.float64)
            g = np.asarray(samples["angular_rate"], np.float64)
            own = np.where((fields & OWN_HEADING) != 0, 1, None).tolist()
            rows = zip(ids.tolist(), np.asarray(samples["arrival_ns"], np.int64).tolist(),
                       column(samples["device_time_s"], HAS_TIME),
                       column(samples["counter"], HAS_COUNTER, np.int64),
                       *(q[:, k].tolist() for k in range(4)),
                       *(column(a[:, k], HAS_ACCEL) for k in range(3)),
                       *(column(g[:, k], HAS_RATE) for k in range(3)),
                       column(samples["status"], HAS_STATUS, np.int64), own)
            self._db.executemany("INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", rows)
            self.samples_written += n
        self._commit_when_due()

    def append_packets(self, source_id: int, packets: Mapping[str, np.ndarray]) -> None:
        """Appends the raw transport reads of Source.drain_packets(), in the same 100 ms
        transactions as the samples."""
        arrival, origin, offsets = packets["arrival_ns"], packets["origin"], packets["offsets"]
        n = len(arrival)
        if n:
            payload = memoryview(np.ascontiguousarray(packets["bytes"], np.uint8))
            bounds = offsets.tolist()
            self._db.executemany(
                "INSERT INTO packets (source_id, arrival_ns, bytes, origin) VALUES (?, ?, ?, ?)",
                ((source_id, a, payload[bounds[i]:bounds[i + 1]], o)
                 for i, (a, o) in enumerate(zip(arrival.tolist(), origin.tolist()))))
            self.packets_written += n
        self._commit_when_due()

    def _commit_when_due(self) -> None:
        if time.monotonic() - self._opened >= COMMIT_INTERVAL_S:
            self.flush()

    def add_event(self, kind: str, data: Optional[dict] = None, arrival_ns: Optional[int] = None):
        self._db.execute("INSERT INTO events VALUES (?, ?, ?)",
                         (arrival_ns if arrival_ns is not None else time.monotonic_ns(), kind,
                          json.dumps(data) if data is not None else None))

    def flush(self) -> None:
        self._db.execute("COMMIT")
        self._db.execute("BEGIN")
        self._opened = time.monotonic()

    def close(self) -> None:
        """Commits and turns the finished take into one self-contained file (no -wal beside it),
        so it can be copied and read anywhere."""
        if self._db is not None:
            self._db.execute("COMMIT")
            self._db.execute("PRAGMA journal_mode=DELETE")
            self._db.close()
            self._db = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def native_writer(path: str, metadata: Optional[Mapping[str, str]] = None):
    """The native take writer (native/src/take/take_writer.cpp), for `microcap record`'s native
    loop: TakeWriter's rows, transactions and errors (add_source, label_sensor, append,
    append_packets, flush, close, samples_written, packets_written); TakeWriter is the reference."""
    writer, error = _core.create_take(os.fspath(path), [(str(k), str(v)) for k, v in (metadata or {}).items()])
    if writer is None:
        raise TakeError(error)
    return writer


def read_take(path: str, packets: bool = False) -> dict:
    """A take's metadata and, per sensor, its samples as numpy arrays:
    {"meta": {...}, "sensors": {sensor id: {"name", "segment", "source_url", "arrival_ns",
    "device_time_s", "counter", "orientation" (N, 4) x y z w, "acceleration", "angular_rate",
    "status", "own_heading" (N,) bool: the sample says its heading is the sensor's own}}}. Missing values are NaN (floats) or -1 (integers). A stored orientation that is
    not finite or not of unit length (within 1e-3) reads as NaN too; each sensor's
    "bad_orientations" counts them. With packets=True, also "packets": the raw transport reads,
    {"source_id", "arrival_ns", "origin" (-1 where unknown), "bytes" (uint8, the payloads back to
    back), "offsets" (N + 1; packet i is bytes[offsets[i]:offsets[i + 1]])}.

    The native reader (native/src/take/take.cpp) checks every value against the schema; any problem
    raises TakeError naming the file. A take that is still being recorded reads as of its last
    commit."""
    take, error = _core.read_take(os.fspath(path), bool(packets))
    if take is None:
        raise TakeError(error)
    return take


def drained_samples(path: str) -> dict:
    """A take's samples as one Source.drain() gives them (the columns sensor_id, arrival_ns,
    fields, orientation, acceleration, angular_rate), in arrival order: a recorded session fed
    again to what a live tick feeds (live_headings.LiveWorlds, the tests and benchmarks)."""
    sensors = read_take(path)["sensors"]
    cols = {"sensor_id": [], "arrival_ns": [], "orientation": [], "acceleration": [], "angular_rate": []}
    for x in sensors.values():
        cols["sensor_id"].append(np.full(len(x["arrival_ns"]), int(x["sensor_key"]), np.int64))
        for k in ("arrival_ns", "orientation", "acceleration", "angular_rate"):
            cols[k].append(np.asarray(x[k]))
    out = {k: np.concatenate(v) for k, v in cols.items()}
    order = np.argsort(out["arrival_ns"], kind="stable")
    out = {k: v[order] for k, v in out.items()}
    out["fields"] = np.where(np.isfinite(out["acceleration"][:, 0]), HAS_ACCEL | HAS_RATE, 0).astype(np.uint32)
    return out


def packet_bytes(packets: Mapping[str, np.ndarray], i: int) -> bytes:
    """Packet i of read_take(..., packets=True)["packets"] (or Source.drain_packets()) as bytes."""
    offsets = packets["offsets"]
    return packets["bytes"][int(offsets[i]):int(offsets[i + 1])].tobytes()


def _match_sensor(sensors: list, key: str) -> list:
    """The sensor rows (id, source_id, sensor_key, name, segment) a user's name for a sensor
    means: its name, its protocol id ("3"), or SOURCE:ID ("2:3") when several sources share ids."""
    source, _, sensor_key = key.rpartition(":")
    hits = [r for r in sensors if r[3] == key]
    if not hits and sensor_key.isdigit():
        hits = [r for r in sensors if r[2] == int(sensor_key) and (not source or str(r[1]) == source)]
    return hits


def assign_segments(path: str, assignment: Mapping[str, str], segments=None) -> list:
    """Sets which H-Anim segment each sensor of a finished take is strapped to: {sensor: segment},
    the sensor by name, protocol id or SOURCE:ID, the segment "" to clear it. `segments`, when
    given, are the names allowed (a rig's). Everything is checked first, so a bad entry changes
    nothing; returns [(sensor name, old segment, new segment)]."""
    if not os.path.isfile(path):
        raise TakeError(f"{path}: no such take file")
    db = sqlite3.connect(path, isolation_level=None)
    try:
        rows = db.execute("SELECT id, source_id, sensor_key, name, segment FROM sensors").fetchall()
        changes = []
        for key, segment in assignment.items():
            hits = _match_sensor(rows, str(key))
            if not hits:
                known = ", ".join(f"{r[3]} (id {r[2]})" for r in rows) or "none"
                raise TakeError(f"{path}: no sensor '{key}' (sensors: {known})")
            if len(hits) > 1:
                raise TakeError(f"{path}: '{key}' names {len(hits)} sensors of different sources; "
                                f"write SOURCE:ID ({', '.join(f'{r[1]}:{r[2]}' for r in hits)})")
            if segment and segments is not None and segment not in segments:
                raise TakeError(f"{path}: segment '{segment}' for sensor '{key}' is not one of the "
                                f"rig's: {', '.join(segments)}")
            changes.append((hits[0], segment or None))
        taken = {r[4]: r[3] for r in rows if r[4]}
        for row, segment in changes:
            taken.pop(row[4], None)
        for row, segment in changes:
            if segment and segment in taken:
                raise TakeError(f"{path}: segment '{segment}' would carry two sensors ('{taken[segment]}' "
                                f"and '{row[3]}'); one sensor per segment")
            if segment:
                taken[segment] = row[3]
        db.execute("BEGIN")
        for row, segment in changes:
            db.execute("UPDATE sensors SET segment = ? WHERE id = ?", (segment, row[0]))
        db.execute("COMMIT")
        return [(row[3], row[4], segment) for row, segment in changes]
    except sqlite3.Error as exc:
        raise TakeError(f"{path}: cannot change the take ({exc})") from exc
    finally:
        db.close()


def add_calibration(path: str, method: str, data: str) -> int:
    """Stores a calibration (JSON text, microcap.calibration.Calibration.to_json) in a finished take's
    `calibrations` table; returns its id. The take's samples are untouched, so it can be
    calibrated again at any time."""
    if not os.path.isfile(path):
        raise TakeError(f"{path}: no such take file")
    db = sqlite3.connect(path, isolation_level=None)
    try:
        cur = db.execute("INSERT INTO calibrations (created_utc, method, data) VALUES (?, ?, ?)",
                         (_utc_now(), method, data))
        return int(cur.lastrowid)
    except sqlite3.Error as exc:
        raise TakeError(f"{path}: cannot store the calibration ({exc})") from exc
    finally:
        db.close()
