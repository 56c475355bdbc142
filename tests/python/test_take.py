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
