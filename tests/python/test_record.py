# SPDX-License-Identifier: GPL-3.0-or-later
"""`microcap record` against a faulty stream: every delivered sample kept, in counter order; the
losses told per sensor; SIGTERM ends a take as Ctrl-C does; an idle recorder sleeps."""
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

import microcap
from microcap.record import HOLD_NS
from microcap.take import packet_bytes
from test_take import free_udp_port


def start_recorder(path, port, *extra):
    recorder = subprocess.Popen(
        [sys.executable, "-m", "microcap", "record", f"udp://127.0.0.1:{port}?protocol=microcap",
         "--out", path, *extra], env=os.environ, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not os.path.exists(path) and time.monotonic() < deadline:
        time.sleep(0.01)  # the take exists once the source listens
    if not os.path.exists(path):
        recorder.kill()
        pytest.fail(f"recorder did not start: {recorder.communicate()[1]}")
    return recorder


def stop_with_sigterm(recorder):
    recorder.send_signal(signal.SIGTERM)
    try:
        _, err = recorder.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        recorder.kill()
        pytest.fail("recorder did not end on SIGTERM")
    return recorder.returncode, err


@pytest.fixture(scope="module")
def faulty_recording(tmp_path_factory):
    """The simulator's built-in performance at 50 Hz over UDP with 10 % reordered, 10 %
    duplicated and 10 % lost frames, recorded and ended with SIGTERM."""
    tmp = tmp_path_factory.mktemp("record")
    path = str(tmp / "faulty.mctake")
    port = free_udp_port()
    recorder = start_recorder(path, port)
    try:
        sim = subprocess.run(
            [sys.executable, "-m", "microcap", "simulate", "--to", f"udp://127.0.0.1:{port}",
             "--rate", "50", "--fast", "--reorder", "0.1", "--duplicate", "0.1", "--loss", "0.1",
             "--seed", "7", "--truth", str(tmp / "truth.npz")],
            env=os.environ, capture_output=True, text=True, timeout=120)
        assert sim.returncode == 0, sim.stderr
        time.sleep(0.5)  # the last datagrams through the reader
    finally:
        code, err = stop_with_sigterm(recorder)
    return path, code, err


def delivered(path):
    """Per sensor, the counters of the samples in the take's raw packets, in arrival order:
    what the network delivered, duplicates and reordered ones included."""
    packets = microcap.read_take(path, packets=True)["packets"]
    decoder = microcap.Decoder("microcap")
    out = {}
    for i in range(len(packets["arrival_ns"])):
        s = decoder.feed(packet_bytes(packets, i))
        for sensor, counter in zip(s["sensor_id"].tolist(), s["counter"].tolist()):
            out.setdefault(sensor, []).append(counter)
    return out


def test_recording_keeps_every_delivered_sample_in_counter_order(faulty_recording):
    path, code, err = faulty_recording
    assert code == 0, err
    arrived = delivered(path)
    assert len(arrived) == 16, sorted(arrived)
    # Read with SQLite itself, not the take reader: the table's own row order.
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    rows = db.execute("SELECT sensors.sensor_key, samples.counter, samples.arrival_ns FROM samples "
                      "JOIN sensors ON sensors.id = samples.sensor_id ORDER BY samples.rowid").fetchall()
    db.close()
    stored, stamps = {}, {}
    for key, counter, arrival_ns in rows:
        stored.setdefault(key, []).append(counter)
        stamps.setdefault(key, []).append(arrival_ns)
    reordered = written_late = 0
    for key, counters in arrived.items():
        reordered += sum(1 for i in range(1, len(counters)) if counters[i] < max(counters[:i]))
        assert sorted(stored[key]) == sorted(set(counters)), f"sensor {key}: every unique sample, once"
        # In counter order, except a sample that came more than HOLD_NS after a successor already
        # written (a machine under load can delay one that long): it follows the ones written.
        for i in range(1, len(stored[key])):
            successors = [stamps[key][j] for j in range(i) if stored[key][j] > stored[key][i]]
            if successors:
                written_late += 1
                waited = stamps[key][i] - max(successors)
                assert waited > HOLD_NS - 1_000_000, (
                    f"sensor {key}: counter {stored[key][i]} written after a successor that came only "
                    f"{waited / 1e6:.1f} ms before it (the recorder holds {HOLD_NS / 1e6:.0f} ms)")
    assert reordered > 50, "the stream was reordered (else this test shows nothing)"
    assert written_late < reordered / 10, f"{written_late} of {reordered} late samples out of order"


def test_the_summary_gives_missing_duplicate_and_late_per_sensor(faulty_recording):
    path, code, err = faulty_recording
    arrived = delivered(path)
    lines = {int(m[1]): m for m in re.finditer(
        r"sensor (\d+)\S*: (\d+) samples, (\d+) missing, (\d+) duplicates dropped, (\d+) late", err)}
    assert sorted(lines) == sorted(arrived), err
    for key, counters in arrived.items():
        unique = set(counters)
        seen, late = set(), 0
        for i, c in enumerate(counters):
            if c not in seen and seen and c < max(seen):
                late += 1
            seen.add(c)
        m = lines[key]
        expected = (len(unique), max(unique) - min(unique) + 1 - len(unique),
                    len(counters) - len(unique), late)
        assert tuple(int(v) for v in m.groups()[1:]) == expected, (key, m[0])
    total_missing = sum(int(m[3]) for m in lines.values())
    assert total_missing > 0 and f"{total_missing} missing" in err.splitlines()[0], err


def test_sigterm_closes_the_take_and_prints_its_summary(faulty_recording):
    path, code, err = faulty_recording
    assert code == 0, err
    assert re.search(r"faulty.mctake: \d+ samples from 16 sensors", err), err
    assert not os.path.exists(path + "-wal"), "closed: one self-contained file"


def cpu_seconds(pid):
    """User + system CPU time of a process so far (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs /proc to read a process's CPU time")
def test_an_idle_recorder_blocks_and_still_takes_what_comes(tmp_path):
    import socket

    from test_sources import encode_frame, z_rotation

    path = str(tmp_path / "idle.mctake")
    port = free_udp_port()
    recorder = start_recorder(path, port)
    try:
        time.sleep(0.5)  # past start-up
        before = cpu_seconds(recorder.pid)
        time.sleep(3.0)
        idle = cpu_seconds(recorder.pid) - before
        # Then data: it is taken at once (committed within the 100 ms transactions).
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for c in range(20):
                tx.sendto(encode_frame(c, c * 10000, [(0, z_rotation(0.01 * c))]), ("127.0.0.1", port))
                time.sleep(0.002)
        deadline = time.monotonic() + 10
        seen = 0
        while time.monotonic() < deadline and seen < 20:
            time.sleep(0.05)
            db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            seen = db.execute("SELECT count(*) FROM samples").fetchone()[0]
            db.close()
    finally:
        code, err = stop_with_sigterm(recorder)
    # Polling every 10 ms cost 0.25 s of CPU in 3 s; blocking costs next to nothing.
    assert idle < 0.05, f"{idle:.3f} s of CPU in 3 s idle"
    assert seen == 20 and code == 0, err
