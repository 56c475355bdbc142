# SPDX-License-Identifier: GPL-3.0-or-later
"""Take files: written in 100 ms transactions, readable while growing and after a SIGKILL."""
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

import microcap
from test_sources import encode_frame, z_rotation


def synthetic(n, sensor=0, with_accel=False):
    fields = np.full(n, 1 | 2 | (4 if with_accel else 0), np.uint32)
    q = np.tile(np.float32([0, 0, 0, 1]), (n, 1))
    return {
        "sensor_id": np.full(n, sensor, np.uint32), "fields": fields,
        "counter": np.arange(n, dtype=np.uint64), "device_time_s": np.arange(n) * 0.01,
        "arrival_ns": np.arange(n, dtype=np.int64) * 10_000_000, "orientation": q,
        "acceleration": np.tile(np.float32([0, 0, 9.81]), (n, 1)),
        "angular_rate": np.zeros((n, 3), np.float32), "status": np.zeros(n, np.uint32),
    }


def test_write_and_read_back(tmp_path):
    path = str(tmp_path / "take.mctake")
    with microcap.TakeWriter(path, {"performer": "A. N. Other"}) as take:
        src = take.add_source("udp://127.0.0.1:6970", "microcap")
        take.append(src, synthetic(50, sensor=3, with_accel=True))
        take.append(src, synthetic(20, sensor=4))
        take.add_event("tpose", {"seconds": 2})
    t = microcap.read_take(path)
    assert t["meta"]["format"] == "microcap-take" and t["meta"]["performer"] == "A. N. Other"
    by_key = {s["sensor_key"]: s for s in t["sensors"].values()}
    assert sorted(by_key) == [3, 4]
    np.testing.assert_array_equal(by_key[3]["counter"], np.arange(50))
    np.testing.assert_allclose(by_key[3]["acceleration"][:, 2], 9.81, atol=1e-6)
    assert np.isnan(by_key[4]["acceleration"]).all(), "absent values read as NaN"
    assert by_key[4]["source_url"] == "udp://127.0.0.1:6970"
    with pytest.raises(microcap.TakeError, match="already exists"):
        microcap.TakeWriter(path)


def test_bad_takes_are_named(tmp_path):
    with pytest.raises(microcap.TakeError, match="no such take file"):
        microcap.read_take(str(tmp_path / "missing.mctake"))
    junk = tmp_path / "junk.mctake"
    junk.write_bytes(b"not a database at all" * 100)
    with pytest.raises(microcap.TakeError, match="junk.mctake: not a readable take"):
        microcap.read_take(str(junk))
    good = str(tmp_path / "good.mctake")
    with microcap.TakeWriter(good) as take:
        take.append(take.add_source("file://x", "xbus"), synthetic(5000))
    cut = tmp_path / "cut.mctake"
    cut.write_bytes(open(good, "rb").read()[: os.path.getsize(good) // 2])
    try:
        t = microcap.read_take(str(cut))  # the good part, or a clear error; never a crash
        assert sum(len(s["counter"]) for s in t["sensors"].values()) <= 5000
    except microcap.TakeError as exc:
        assert "cut.mctake" in str(exc)


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sigkill_mid_take_loses_at_most_the_last_100_ms(tmp_path):
    path = str(tmp_path / "killed.mctake")
    port = free_udp_port()
    recorder = subprocess.Popen(
        [sys.executable, "-m", "microcap", "record", f"udp://127.0.0.1:{port}?protocol=microcap",
         "--out", path], env=os.environ, stderr=subprocess.PIPE, text=True)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        deadline = time.monotonic() + 20
        while not os.path.exists(path) and time.monotonic() < deadline:
            time.sleep(0.01)  # the take exists once the source listens
        assert os.path.exists(path), "recorder did not start"
        sent_at = []
        for c in range(300):  # 1.5 s at 200 Hz
            tx.sendto(encode_frame(c, c * 5000, [(0, z_rotation(0.01 * c))]), ("127.0.0.1", port))
            sent_at.append(time.monotonic())
            time.sleep(0.005)
        killed_at = time.monotonic()
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    t = microcap.read_take(path)
    counters = next(iter(t["sensors"].values()))["counter"]
    np.testing.assert_array_equal(counters, np.arange(len(counters)), err_msg="a prefix, in order")
    # Every sample sent more than 300 ms before the kill (100 ms commits plus scheduling slack).
    must_have = sum(1 for s in sent_at if s < killed_at - 0.3)
    assert len(counters) >= must_have, (len(counters), must_have)


def test_names_with_uri_characters(tmp_path):
    for name in ("take#1.mctake", "take?x.mctake", "50%25.mctake"):
        path = str(tmp_path / name)
        with microcap.TakeWriter(path) as take:
            take.append(take.add_source("file://x", "xbus"), synthetic(3))
        assert len(next(iter(microcap.read_take(path)["sensors"].values()))["counter"]) == 3
    assert sorted(os.listdir(tmp_path)) == sorted(["take#1.mctake", "take?x.mctake", "50%25.mctake"])


def test_record_refuses_a_bad_out_without_a_traceback(tmp_path, capsys):
    from microcap import cli

    existing = tmp_path / "exists.mctake"
    existing.write_bytes(b"")
    assert cli.main(["record", "udp://127.0.0.1:0?protocol=microcap", "--out", str(existing)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert cli.main(["record", "udp://127.0.0.1:0", "--out", "/nonexistent/dir/x.mctake"]) == 1
    assert "cannot create the take" in capsys.readouterr().err
    assert cli.main(["record", "udp://127.0.0.1:0?protocl=xbus", "--out", str(tmp_path / "y")]) == 1
    assert "unknown option 'protocl'" in capsys.readouterr().err


def test_a_recorded_take_holds_the_datagrams_sent_and_they_decode_to_its_samples(tmp_path):
    import threading

    from microcap import cli
    from microcap.take import packet_bytes

    path = str(tmp_path / "raw.mctake")
    port = free_udp_port()
    result = []
    recorder = threading.Thread(target=lambda: result.append(cli.main(
        ["record", f"udp://127.0.0.1:{port}?protocol=microcap", "--out", path, "--duration", "2.5"])))
    recorder.start()
    try:
        deadline = time.monotonic() + 20
        while not os.path.exists(path) and time.monotonic() < deadline:
            time.sleep(0.01)  # the take exists once the source listens
        sent = [encode_frame(c, c * 5000, [(i, z_rotation(0.01 * c + i)) for i in range(3)])
                for c in range(150)]
        sent.insert(70, b"not a frame at all")  # raw means raw: kept, though it decodes to nothing
        sent.insert(30, b"")  # an empty datagram is a read too
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for datagram in sent:
                tx.sendto(datagram, ("127.0.0.1", port))
                time.sleep(0.001)
    finally:
        recorder.join(timeout=30)
    assert result == [0]
    take = microcap.read_take(path, packets=True)
    p = take["packets"]
    assert [packet_bytes(p, i) for i in range(len(p["arrival_ns"]))] == sent, "every datagram, in order"
    assert (p["origin"] == 0).all() and (np.diff(p["arrival_ns"]) >= 0).all()
    assert p["offsets"].shape == (len(sent) + 1,) and p["bytes"].dtype == np.uint8

    # Decoding the stored packets again gives the samples table.
    decoder = microcap.Decoder("microcap")
    again = {}
    for i in range(len(sent)):
        s = decoder.feed(packet_bytes(p, i))
        for k in range(len(s["sensor_id"])):
            again.setdefault(int(s["sensor_id"][k]), []).append(
                (int(s["counter"][k]), int(p["arrival_ns"][i]), s["orientation"][k]))
    by_key = {s["sensor_key"]: s for s in take["sensors"].values()}
    assert sorted(by_key) == sorted(again) == [0, 1, 2]
    for key, rows in again.items():
        stored = by_key[key]
        assert len(rows) == len(stored["counter"]) == 150
        np.testing.assert_array_equal(stored["counter"], [r[0] for r in rows])
        np.testing.assert_array_equal(stored["arrival_ns"], [r[1] for r in rows])
        np.testing.assert_array_equal(stored["orientation"], np.array([r[2] for r in rows]))


def test_a_take_reads_as_of_its_last_commit_while_it_grows(tmp_path):
    path = str(tmp_path / "growing.mctake")
    with microcap.TakeWriter(path) as take:
        src = take.add_source("udp://127.0.0.1:6970", "microcap")
        take.append(src, synthetic(40))
        take.flush()
        assert os.path.exists(path + "-wal"), "being written, in WAL mode"
        first = microcap.read_take(path)
        take.append(src, synthetic(25))  # not committed yet: within the 100 ms
        assert len(next(iter(microcap.read_take(path)["sensors"].values()))["counter"]) == 40
        take.flush()
        grown = microcap.read_take(path)
    assert len(next(iter(first["sensors"].values()))["counter"]) == 40
    assert len(next(iter(grown["sensors"].values()))["counter"]) == 65


def _edited_take(tmp_path, name, sql, n=5):
    import sqlite3

    path = str(tmp_path / name)
    with microcap.TakeWriter(path) as take:
        take.append(take.add_source("file://x", "xbus"), synthetic(n, with_accel=True))
    db = sqlite3.connect(path)
    db.executescript(sql)
    db.close()
    return path


def test_values_of_the_wrong_kind_are_named(tmp_path):
    text = _edited_take(tmp_path, "text.mctake", "UPDATE samples SET qz = 'north' WHERE rowid = 3")
    with pytest.raises(microcap.TakeError, match=r"text.mctake: damaged take \(samples row 3: qz is TEXT, expected REAL\)"):
        microcap.read_take(text)
    orphan = _edited_take(tmp_path, "orphan.mctake", "DELETE FROM sources")
    with pytest.raises(microcap.TakeError, match=r"orphan.mctake: damaged take \(sensor 1 refers to source 1"):
        microcap.read_take(orphan)
    newer = _edited_take(tmp_path, "newer.mctake", "UPDATE meta SET value = '7' WHERE key = 'version'")
    with pytest.raises(microcap.TakeError, match="newer.mctake: take version 7 is newer than this MicroCap reads"):
        microcap.read_take(newer)


def test_orientations_that_are_not_unit_read_as_nan(tmp_path):
    path = _edited_take(tmp_path, "q.mctake", "UPDATE samples SET qw = 3 WHERE rowid IN (2, 4)")
    s = next(iter(microcap.read_take(path)["sensors"].values()))
    assert s["bad_orientations"] == 2
    assert np.isnan(s["orientation"][[1, 3]]).all() and not np.isnan(s["orientation"][[0, 2, 4]]).any()
    assert s["orientation"].dtype == np.float32 and s["orientation"].shape == (5, 4)
    assert s["counter"].dtype == np.int64 and s["device_time_s"].dtype == np.float64
