# SPDX-License-Identifier: GPL-3.0-or-later
"""`microcap repair TAKE --out NEW`: every row SQLite can still read of a truncated or damaged take,
into a new take. The input is never written: SQLite reads a copy of it (and of its -wal), made in
a temporary folder.

SQLite's own `.recover` (the sqlite3 shell, or the recovery extension) reads the file page by page
through the `sqlite_dbpage` table, which Debian 12's libsqlite3 is built without (`.recover` fails
there with "no such table: sqlite_dbpage"). So each table is read through SQLite's b-tree in rowid
order, and where a page is damaged the scan steps over it: a seek past the damage (doubling the
step, then bisecting back to the first rowid that reads) finds where the table reads again. What
lies on damaged pages is lost; everything else comes back, in its order."""
from __future__ import annotations

import os
import shutil
import sqlite3
import tempfile

from .take import SCHEMA, TakeError

TABLES = ("meta", "sources", "sensors", "samples", "packets", "calibrations", "events")
MIN_ROWID, MAX_ROWID = -(1 << 63), (1 << 63) - 1


def _seek(db, table: str, after: int):
    """The first rowid after `after` that SQLite can reach; None past the end; raises where the
    b-tree is damaged."""
    row = db.execute(f"SELECT rowid FROM {table} WHERE rowid > ? ORDER BY rowid LIMIT 1", (after,)).fetchone()
    return None if row is None else row[0]


def _readable_after(db, table: str, after: int):
    """The first rowid past the damage that begins after `after`, or None if nothing reads there."""
    step = 1
    while True:  # a seek further on each time, doubling, until one reaches readable pages
        probe = after + step
        if probe >= MAX_ROWID:
            return None
        try:
            _seek(db, table, probe)
            break
        except sqlite3.DatabaseError:
            step *= 2
    lo, hi = after, probe  # a seek after lo fails, after hi works: close in on the damage's end
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            _seek(db, table, mid)
            hi = mid
        except sqlite3.DatabaseError:
            lo = mid
    try:
        return _seek(db, table, hi)
    except sqlite3.DatabaseError:
        return None


def salvage_rows(db, table: str, columns: list) -> tuple:
    """(rows in rowid order, damaged stretches stepped over) of one table."""
    select = f"SELECT rowid, {', '.join(columns)} FROM {table} WHERE rowid >= ? ORDER BY rowid"
    rows, gaps, start = [], 0, MIN_ROWID
    while start is not None:
        last = start - 1 if start > MIN_ROWID else MIN_ROWID
        try:
            for row in db.execute(select, (start,)):
                rows.append(row[1:])
                last = row[0]
            break  # read to the end
        except sqlite3.DatabaseError:
            gaps += 1
            start = _readable_after(db, table, last)
    return rows, gaps


def _columns(db, table: str) -> list:
    try:
        return [r[1] for r in db.execute(f"PRAGMA table_info({table})")]
    except sqlite3.DatabaseError:
        return []


def repair_take(path: str, out: str) -> dict:
    """Writes what can be read of take `path` into the new take `out`; returns
    {table: (rows saved, damaged stretches stepped over)}. Raises TakeError when nothing is
    readable or `out` exists."""
    if not os.path.isfile(path):
        raise TakeError(f"{path}: no such take file")
    if os.path.exists(out):
        raise TakeError(f"{out}: already exists; a take is never overwritten")
    with tempfile.TemporaryDirectory(prefix="microcap-repair-") as tmp:
        copy = os.path.join(tmp, "input.mctake")
        shutil.copyfile(path, copy)
        if os.path.isfile(path + "-wal"):  # a recorder that was killed: its last commits
            shutil.copyfile(path + "-wal", copy + "-wal")
        try:
            db = sqlite3.connect(f"file:{copy}", uri=True, isolation_level=None)
            # A cut file is shorter than its header says; SQLite refuses it whole unless the
            # schema is writable, and then reads the pages there are (as .recover does). Only
            # the copy is opened, and nothing is written to it.
            db.execute("PRAGMA writable_schema = ON")
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_schema WHERE type = 'table'")}
        except sqlite3.DatabaseError as exc:
            raise TakeError(f"{path}: nothing can be saved: its schema does not read ({exc})") from exc
        if "samples" not in tables:
            raise TakeError(f"{path}: not a MicroCap take (no samples table)")
        saved, report = {}, {}
        for table in TABLES:
            columns = _columns(db, table) if table in tables else []
            rows, gaps = salvage_rows(db, table, columns) if columns else ([], 0)
            saved[table] = (columns, rows)
            report[table] = (len(rows), gaps)
        db.close()
    _write(out, saved, report)
    return report


def _write(out: str, saved: dict, report: dict) -> None:
    """The new take: its own schema, the rows saved, and none that refer to a lost row."""
    sources = {r[saved["sources"][0].index("id")] for r in saved["sources"][1]}
    sensor_cols, sensor_rows = saved["sensors"]
    sensor_rows = [r for r in sensor_rows if r[sensor_cols.index("source_id")] in sources]
    sensors = {r[sensor_cols.index("id")] for r in sensor_rows}
    saved["sensors"] = (sensor_cols, sensor_rows)
    for table, key, known in (("samples", "sensor_id", sensors), ("packets", "source_id", sources)):
        cols, rows = saved[table]
        if cols:
            kept = [r for r in rows if r[cols.index(key)] in known]
            report[f"{table} orphaned"] = len(rows) - len(kept)
            saved[table] = (cols, kept)
            report[table] = (len(kept), report[table][1])
    try:
        db = sqlite3.connect(out, isolation_level=None)
    except sqlite3.Error as exc:
        raise TakeError(f"{out}: cannot create the take ({exc})") from exc
    try:
        db.executescript(SCHEMA)
        db.execute("BEGIN")
        for table in TABLES:
            cols, rows = saved[table]
            if rows:
                db.executemany(f"INSERT INTO {table} ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})", rows)
        db.execute("COMMIT")
    finally:
        db.close()


def describe_repair(path: str, out: str, report: dict) -> str:
    parts = [f"{report[t][0]} {t if t != 'meta' else 'meta entries'}" for t in ("samples", "packets", "sensors", "sources", "meta")]
    gaps = sum(report[t][1] for t in TABLES)
    orphans = report.get("samples orphaned", 0) + report.get("packets orphaned", 0)
    return (f"{out}: saved {', '.join(parts)} from {path}"
            + (f"; stepped over {gaps} damaged stretches (what they held is lost)" if gaps else "; nothing was damaged")
            + (f"; {orphans} rows of sensors or sources that were lost left out" if orphans else ""))
