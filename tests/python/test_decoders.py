# SPDX-License-Identifier: GPL-3.0-or-later
"""Sensor decoders from Python, and `microcap decode`, on the real Xsens captures."""
import csv
import io
import os
import subprocess
import sys

import numpy as np
import pytest

import microcap
from microcap import cli


def xbus_capture(shared_data, name="testdata5"):
    return os.path.join(shared_data, "xsens_xbus", name, "output.bin")


def first_golden_quaternion(shared_data):
    """The first Quaternion (w, x, y, z) in testdata5/output.golden."""
    lines = open(os.path.join(shared_data, "xsens_xbus", "testdata5", "output.golden")).read().splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("Quaternion("))
    return [float(lines[i + 1 + c].split(":")[1]) for c in range(4)]


def test_protocols_and_unknown_names():
    assert {"microcap", "xbus"} <= set(microcap.protocols())
    with pytest.raises(ValueError, match=r"unknown protocol 'slimy' \(known: microcap xbus"):
        microcap.Decoder("slimy")


def test_decode_real_capture(shared_data):
    s = microcap.decode("xbus", xbus_capture(shared_data))
    assert len(s["sensor_id"]) == 92 and s["orientation"].shape == (92, 4)
    assert s["stats"]["frames"] == 100 and s["stats"]["dropped"]["bad_checksum"] == 0
    w, x, y, z = first_golden_quaternion(shared_data)
    np.testing.assert_allclose(s["orientation"][0], [x, y, z, w], atol=1e-6)
    assert s["counter"][0] == 43800
    np.testing.assert_allclose(np.diff(s["device_time_s"][:5]), 0.01, atol=1e-9)


def test_chunks_give_the_same_samples(shared_data):
    data = open(xbus_capture(shared_data), "rb").read()
    whole = microcap.decode("xbus", data)
    d = microcap.Decoder("xbus")
    parts = [d.feed(memoryview(data)[i:i + 13]) for i in range(0, len(data), 13)]
    orientation = np.concatenate([p["orientation"] for p in parts])
    np.testing.assert_array_equal(orientation, whole["orientation"])
    assert d.stats["samples"] == 92


def test_feed_refuses_what_is_not_bytes():
    d = microcap.Decoder("microcap")
    with pytest.raises(ValueError, match="expected contiguous bytes"):
        d.feed(np.zeros(4, np.float32))
    with pytest.raises(TypeError):
        d.feed("text")
    assert len(d.feed(b"")["sensor_id"]) == 0


def test_cli_decode_to_csv(shared_data, tmp_path):
    out = tmp_path / "decoded.csv"
    assert cli.main(["decode", "--protocol", "xbus", xbus_capture(shared_data), "--csv", str(out)]) == 0
    rows = list(csv.reader(open(out)))
    assert rows[0] == ["frame", "time_s", "sensor", "qw", "qx", "qy", "qz"]
    assert len(rows) == 93
    w, x, y, z = first_golden_quaternion(shared_data)
    assert rows[1][0] == "43800" and rows[1][2] == "0"
    np.testing.assert_allclose([float(v) for v in rows[1][3:]], [w, x, y, z], atol=1e-6)


def test_cli_errors(tmp_path, capsys):
    assert cli.main(["decode", "--protocol", "xbus", str(tmp_path / "missing.bin")]) == 1
    assert "missing.bin: no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["decode", "--protocol", "slimy", "x"])
    assert exit_info.value.code == 2


def test_command_runs_as_a_module(tmp_path):
    """`python3 -m microcap` (what build/bin/microcap runs) with an empty capture."""
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    done = subprocess.run([sys.executable, "-m", "microcap", "decode", "--protocol", "microcap", str(empty)],
                          capture_output=True, text=True, env=os.environ, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["frame,time_s,sensor,qw,qx,qy,qz"]
    assert "0 samples from 0 frames" in done.stderr
