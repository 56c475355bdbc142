# SPDX-License-Identifier: GPL-3.0-or-later
"""The native take writer and counter order (`microcap record`'s loop) against the Python
TakeWriter and CounterOrder, the reference: the same input gives the same take, read back with
Python's sqlite3 (a reader independent of both)."""
import sqlite3

import numpy as np
import pytest

import microcap
from microcap.record import CounterOrder, native_counter_order
from microcap.take import native_writer

TABLES = {  # each table's columns, without the creation times
    "meta": "key, value", "sources": "id, url, protocol", "sensors": "id, source_id, sensor_key, name, segment",
    "samples": "*", "packets": "*", "calibrations": "*", "events": "*",
}


def random_samples(rng, n, sensors=5):
    """A drained batch of every kind of sample: fields on and off (NULLs), own headings, big
    counters and statuses, float32 values that double cannot round-trip through text."""
    q = rng.normal(size=(n, 4)).astype(np.float32)
    return {
        "sensor_id": rng.integers(0, sensors, n).astype(np.uint32) * 7,
        "fields": rng.integers(0, 64, n).astype(np.uint32),
        "counter": rng.integers(0, 2**40, n).astype(np.uint64),
        "device_time_s": rng.normal(size=n) * 1e3,
        "arrival_ns": np.sort(rng.integers(0, 2**62, n)).astype(np.int64),
        "orientation": q / np.linalg.norm(q, axis=1, keepdims=True),
        "acceleration": rng.normal(size=(n, 3)).astype(np.float32) * 9.81,
        "angular_rate": rng.normal(size=(n, 3)).astype(np.float32),
        "status": rng.integers(0, 2**32, n).astype(np.uint32),
        "sequence": rng.integers(-5, 5, n).astype(np.int64),
    }


def random_packets(rng, n):
    sizes = rng.integers(0, 300, n)
    sizes[n // 2] = 0  # an empty datagram is a read too: a zero-length blob, not NULL
    return {"bytes": rng.integers(0, 256, int(sizes.sum())).astype(np.uint8),
            "offsets": np.r_[0, np.cumsum(sizes)].astype(np.uint64),
            "arrival_ns": np.sort(rng.integers(0, 2**62, n)).astype(np.int64),
            "origin": rng.integers(0, 4, n).astype(np.uint32)}


def tables(path):
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        out = {t: db.execute(f"SELECT {cols} FROM {t} ORDER BY rowid").fetchall() for t, cols in TABLES.items()}
        out["schema"] = db.execute("SELECT type, name, sql FROM sqlite_master ORDER BY name").fetchall()
        out["journal"] = db.execute("PRAGMA journal_mode").fetchone()
        return out
    finally:
        db.close()


def write(writer, rng):
    first = writer.add_source("udp://127.0.0.1:6969?protocol=microcap", "microcap")
    second = writer.add_source("file://x.bin", "xbus")
    writer.label_sensor(first, 14, segment="l_hip")  # before any sample of it
    for batch in range(4):
        writer.append(first if batch % 2 else second, random_samples(rng, 300))
        writer.append_packets(first, random_packets(rng, 40))
        writer.flush()
    writer.label_sensor(second, 7, name="left wrist", segment="")
    writer.append(first, random_samples(rng, 0))
    writer.close()


def test_the_native_writer_writes_the_python_writers_take(tmp_path):
    python, native = str(tmp_path / "python.mctake"), str(tmp_path / "native.mctake")
    meta = {"source": "udp://x", "performer": "A. N. Other"}
    write(microcap.TakeWriter(python, meta), np.random.default_rng(5))
    write(native_writer(native, meta), np.random.default_rng(5))
    expected, got = tables(python), tables(native)
    assert len(expected["samples"]) == 1200 and len(expected["packets"]) == 160
    assert any(None in row for row in expected["samples"]) and expected["packets"][20][2] == b""
    for table in expected:
        assert got[table] == expected[table], table
    t = microcap.read_take(native, packets=True)  # and the take reader takes it
    assert sum(len(s["counter"]) for s in t["sensors"].values()) == 1200


def test_the_native_writer_refuses_as_the_python_writer_does(tmp_path):
    path = str(tmp_path / "x.mctake")
    open(path, "w").close()
    with pytest.raises(microcap.TakeError, match="already exists"):
        native_writer(path)
    with pytest.raises(microcap.TakeError, match="cannot create the take"):
        native_writer(str(tmp_path / "no" / "such" / "dir.mctake"))
    writer = native_writer(str(tmp_path / "y.mctake"))
    with pytest.raises(ValueError, match="offsets: expected shape \\(11,\\), got \\(10,\\)"):
        writer.append_packets(1, dict(random_packets(np.random.default_rng(1), 10), offsets=np.zeros(10, np.uint64)))
    writer.close()
    with pytest.raises(ValueError, match="closed"):
        writer.append(1, random_samples(np.random.default_rng(1), 3))


def test_the_native_counter_order_is_the_python_one():
    rng = np.random.default_rng(11)
    hold = 50
    python, native = CounterOrder(hold), native_counter_order(hold)
    now = 0
    for step in range(60):
        n = int(rng.integers(0, 40))
        batch = random_samples(rng, n, sensors=3)
        # Arrivals up to now, sequences mostly rising with some late and some equal.
        batch["arrival_ns"] = np.sort(rng.integers(now - 10, now + 1, n)).astype(np.int64)
        batch["sequence"] = (step * 10 + rng.integers(-30, 10, n)).astype(np.int64)
        python.push(batch)
        native.push(batch)
        now += int(rng.integers(0, 40))
        everything = step == 59
        a, b = python.ready(now, everything=everything), native.ready(now, everything)
        assert python.holding == native.holding
        if a is None:
            assert len(b["sensor_id"]) == 0
            continue
        for key in ("sensor_id", "sequence", "arrival_ns"):
            np.testing.assert_array_equal(b[key], a[key], err_msg=f"step {step}: {key}")
    assert not native.holding
