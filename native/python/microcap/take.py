# SPDX-License-Identifier: GPL-3.0-or-later
"""Take files: SQLite in WAL mode, schema in docs/take-format.md. A take is written in
transactions of at most 100 ms, so a crash loses at most the last 100 ms, and it can be read
while it grows."""
from __future__ import annotations

import json
import os
import sqlite3
import time
import urllib.request
from typing import Mapping, Optional

import numpy as np

FORMAT = "microcap-take"
VERSION = 1
COMMIT_INTERVAL_S = 0.1

SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sources (id INTEGER PRIMARY KEY, url TEXT NOT NULL, protocol TEXT NOT NULL,
                      opened_utc TEXT NOT NULL);
CREATE TABLE sensors (id INTEGER PRIMARY KEY, source_id INTEGER NOT NULL REFERENCES sources(id),
                      sensor_key INTEGER NOT NULL, name TEXT, segment TEXT,
                      UNIQUE (source_id, sensor_key));
CREATE TABLE samples (sensor_id INTEGER NOT NULL REFERENCES sensors(id), arrival_ns INTEGER NOT NULL,
                      device_time_s REAL, counter INTEGER,
                      qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
                      ax REAL, ay REAL, az REAL, gx REAL, gy REAL, gz REAL, status INTEGER);
CREATE INDEX samples_by_sensor ON samples (sensor_id, arrival_ns);
CREATE TABLE packets (source_id INTEGER NOT NULL REFERENCES sources(id), arrival_ns INTEGER NOT NULL,
                      bytes BLOB NOT NULL);
CREATE TABLE calibrations (id INTEGER PRIMARY KEY, created_utc TEXT NOT NULL, method TEXT NOT NULL,
                           data TEXT NOT NULL);
CREATE TABLE events (arrival_ns INTEGER NOT NULL, kind TEXT NOT NULL, data TEXT);
"""

# SensorSample field bits (native/include/microcap/sample.h).
HAS_COUNTER, HAS_TIME, HAS_ACCEL, HAS_RATE, HAS_STATUS = 1, 2, 4, 8, 16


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

    def append(self, source_id: int, samples: Mapping[str, np.ndarray]) -> None:
        """Appends the arrays of Source.drain() / Decoder.feed()."""
        n = len(samples["sensor_id"])
        if n:
            fields = samples["fields"]
            q, a, g = samples["orientation"], samples["acceleration"], samples["angular_rate"]
            rows = []
            for i in range(n):
                f = int(fields[i])
                rows.append((
                    self._sensor(source_id, int(samples["sensor_id"][i])), int(samples["arrival_ns"][i]),
                    float(samples["device_time_s"][i]) if f & HAS_TIME else None,
                    int(samples["counter"][i]) if f & HAS_COUNTER else None,
                    float(q[i, 0]), float(q[i, 1]), float(q[i, 2]), float(q[i, 3]),
                    *((float(a[i, 0]), float(a[i, 1]), float(a[i, 2])) if f & HAS_ACCEL else (None,) * 3),
                    *((float(g[i, 0]), float(g[i, 1]), float(g[i, 2])) if f & HAS_RATE else (None,) * 3),
                    int(samples["status"][i]) if f & HAS_STATUS else None,
                ))
            self._db.executemany("INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", rows)
            self.samples_written += n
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


def read_take(path: str) -> dict:
    """A take's metadata and, per sensor, its samples as numpy arrays:
    {"meta": {...}, "sensors": {sensor id: {"name", "segment", "source_url", "arrival_ns",
    "device_time_s", "counter", "orientation" (N, 4) x y z w, "acceleration", "angular_rate",
    "status"}}}. Missing values are NaN (floats) or -1 (integers)."""
    if not os.path.isfile(path):
        raise TakeError(f"{path}: no such take file")
    try:
        # A URI, so the file opens read-only; quoted, so '#', '?' or '%' in a name stay the name.
        db = sqlite3.connect("file:" + urllib.request.pathname2url(os.path.abspath(path)) + "?mode=ro",
                             uri=True)
        meta = dict(db.execute("SELECT key, value FROM meta"))
    except sqlite3.DatabaseError as exc:
        raise TakeError(f"{path}: not a readable take ({exc})") from exc
    if meta.get("format") != FORMAT:
        raise TakeError(f"{path}: not a MicroCap take (format {meta.get('format')!r})")
    if int(meta.get("version", 0)) > VERSION:
        raise TakeError(f"{path}: take version {meta['version']} is newer than this MicroCap reads ({VERSION})")
    sensors = {}
    for sid, key, name, segment, url in db.execute(
            "SELECT s.id, s.sensor_key, s.name, s.segment, src.url FROM sensors s "
            "JOIN sources src ON src.id = s.source_id ORDER BY s.id"):
        rows = db.execute("SELECT arrival_ns, device_time_s, counter, qx, qy, qz, qw, ax, ay, az, "
                          "gx, gy, gz, status FROM samples WHERE sensor_id = ? ORDER BY rowid",
                          (sid,)).fetchall()
        table = np.array(rows, dtype=object).reshape(-1, 14)

        def column(cols, dtype, missing):
            out = table[:, cols]
            out = np.where(out == None, missing, out)  # noqa: E711 (elementwise None test)
            return out.astype(dtype)

        sensors[sid] = {
            "sensor_key": key, "name": name, "segment": segment, "source_url": url,
            "arrival_ns": column(0, np.int64, -1),
            "device_time_s": column(1, np.float64, np.nan),
            "counter": column(2, np.int64, -1),
            "orientation": column(slice(3, 7), np.float32, np.nan),
            "acceleration": column(slice(7, 10), np.float32, np.nan),
            "angular_rate": column(slice(10, 13), np.float32, np.nan),
            "status": column(13, np.int64, -1),
        }
    db.close()
    return {"meta": meta, "sensors": sensors}
