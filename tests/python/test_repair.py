# SPDX-License-Identifier: GPL-3.0-or-later
"""`microcap repair`: what SQLite can still read of a cut or damaged take comes back, exactly as
it was, and the input is never written."""
import hashlib
import os
import sqlite3

import numpy as np
import pytest

import microcap
from microcap import cli
from test_take import synthetic

SENSORS = 3
PER_SENSOR = 4000


@pytest.fixture
def original(tmp_path):
    path = str(tmp_path / "original.mctake")
    with microcap.TakeWriter(path, {"performer": "P"}) as take:
        src = take.add_source("udp://127.0.0.1:6970", "microcap")
        for first in range(0, PER_SENSOR, 500):  # sensors interleaved, as a recorder writes them
            for sensor in range(SENSORS):
                batch = synthetic(500, sensor=sensor, with_accel=True)
                batch["counter"] += first
                batch["arrival_ns"] += first * 10_000_000
                take.append(src, batch)
                take.append_packets(src, {
                    "arrival_ns": batch["arrival_ns"][::50], "origin": np.zeros(10, np.uint32),
                    "offsets": np.arange(11, dtype=np.uint64) * 7,
                    "bytes": np.frombuffer(bytes(range(70)), np.uint8)})
    return path


def rows(path, table, columns):
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return db.execute(f"SELECT {columns} FROM {table} ORDER BY rowid").fetchall()
    finally:
        db.close()


SAMPLE_COLUMNS = "sensor_id, arrival_ns, counter, qx, qy, qz, qw, ax, ay, az"


def digest(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def check_repair(broken, tmp_path, original, capsys):
    before = digest(broken)
    with pytest.raises(microcap.TakeError):
        microcap.read_take(broken)  # refused whole: the reason for repair
    out = str(tmp_path / "repaired.mctake")
    assert cli.main(["repair", broken, "--out", out]) == 0
    message = capsys.readouterr().err
    assert digest(broken) == before and not os.path.exists(broken + "-wal"), "the input is never written"
    take = microcap.read_take(out, packets=True)  # the repaired take reads
    saved = rows(out, "samples", SAMPLE_COLUMNS)
    all_rows = rows(original, "samples", SAMPLE_COLUMNS)
    # Every saved sample is one of the original's, in the original's order.
    position = {r: i for i, r in enumerate(all_rows)}
    order = [position[r] for r in saved]
    assert order == sorted(order) and len(set(order)) == len(order)
    assert f"saved {len(saved)} samples" in message, message
    assert sum(len(s["counter"]) for s in take["sensors"].values()) == len(saved)
    assert take["meta"]["performer"] == "P"
    return len(saved), len(all_rows), order, message


def test_repair_a_cut_take_saves_what_lies_before_the_cut(original, tmp_path, capsys):
    cut = str(tmp_path / "cut.mctake")
    data = open(original, "rb").read()
    open(cut, "wb").write(data[: len(data) * 6 // 10])
    saved, total, order, message = check_repair(cut, tmp_path, original, capsys)
    # The samples are written in order; a cut at 60 % of the file keeps roughly half of them.
    assert total * 0.35 < saved < total, (saved, total)
    assert order == list(range(saved)), "a prefix"


def test_repair_a_damaged_take_saves_both_sides_of_the_damage(original, tmp_path, capsys):
    damaged = str(tmp_path / "damaged.mctake")
    data = bytearray(open(original, "rb").read())
    page = 4096
    middle = (len(data) // page // 2) * page
    data[middle: middle + 3 * page] = b"\xa5" * (3 * page)  # three pages of noise
    open(damaged, "wb").write(bytes(data))
    saved, total, order, message = check_repair(damaged, tmp_path, original, capsys)
    assert "damaged stretches" in message, message
    # Three pages hold a few hundred samples at most: the rest, before and after, come back.
    assert total - 600 < saved < total, (saved, total)
    assert order[-1] == total - 1, "rows after the damage too"


def test_repair_refuses_to_write_its_input(original, capsys):
    assert cli.main(["repair", original, "--out", original]) == 2
    assert "never written" in capsys.readouterr().err
