# SPDX-License-Identifier: GPL-3.0-or-later
"""The import, export, info and devices verbs of `microcap`, called as the terminal calls them."""
import csv
import os

from microcap import cli


def test_import_a_folder_of_dot_files_export_and_info(shared_data, tmp_path, capsys):
    take = str(tmp_path / "dot.mctake")
    assert cli.main(["import", os.path.join(shared_data, "xsens_dot_csv"), "--out", take]) == 0
    assert cli.main(["info", take]) == 0
    out = capsys.readouterr().out
    assert out.count("sensor '") == 5 and "'LFemur' (l_thigh)" in out and "60.0 Hz" in out
    rows = list(csv.reader(open(_export(take, tmp_path))))
    assert rows[0] == ["frame", "time_s", "sensor", "qw", "qx", "qy", "qz"]
    assert len(rows) - 1 == 195 + 381 + 382 + 381 + 382


def _export(take, tmp_path):
    out = str(tmp_path / "out.csv")
    assert cli.main(["export", take, "--csv", out]) == 0
    return out


def test_info_on_a_raw_capture_and_on_nonsense(shared_data, tmp_path, capsys):
    assert cli.main(["info", os.path.join(shared_data, "xsens_xbus", "testdata5", "output.bin")]) == 0
    assert "xbus capture, 92 samples from 100 frames" in capsys.readouterr().out
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 10)
    assert cli.main(["info", str(junk)]) == 1
    assert "neither a take nor a capture" in capsys.readouterr().err
    assert cli.main(["info", str(tmp_path / "missing")]) == 1


def test_info_takes_a_source_url_as_the_other_verbs_do(shared_data, tmp_path, capsys):
    capture = os.path.join(shared_data, "xsens_xbus", "testdata5", "output.bin")
    assert cli.main(["info", f"file://{os.path.abspath(capture)}?protocol=xbus"]) == 0
    assert "xbus capture, 92 samples from 100 frames" in capsys.readouterr().out
    assert cli.main(["info", "udp://127.0.0.1:0?protocol=microcap"]) == 1
    assert "info reads files" in capsys.readouterr().err
    text = tmp_path / "notes.txt"
    text.write_text("neither a take nor a capture\n")
    assert cli.main(["info", str(text)]) == 1
    assert cli.main(["info", f"file://{text}?protocol=xbus"]) == 1
    assert "no xbus samples" in capsys.readouterr().err


def test_import_errors_name_the_input(tmp_path, capsys):
    bad = tmp_path / "bad.mvnx"
    bad.write_text("<mvnx><broken")
    assert cli.main(["import", str(bad), "--out", str(tmp_path / "t.mctake")]) == 1
    assert "bad.mvnx" in capsys.readouterr().err


def test_devices_without_any_attached(capsys):
    assert cli.main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "No supported sensor devices found" in out or "://" in out  # or a real device with its URL


def test_info_reports_orientations_that_read_as_nan(tmp_path, capsys):
    import sqlite3

    import numpy as np

    import microcap

    take = str(tmp_path / "bad.mctake")
    n = 4
    with microcap.TakeWriter(take) as w:
        w.append(w.add_source("file://x", "xbus"), {
            "sensor_id": np.zeros(n, np.uint32), "fields": np.ones(n, np.uint32),
            "counter": np.arange(n, dtype=np.uint64), "device_time_s": np.zeros(n),
            "arrival_ns": np.arange(n, dtype=np.int64) * 10**7,
            "orientation": np.tile(np.float32([0, 0, 0, 1]), (n, 1)),
            "acceleration": np.zeros((n, 3), np.float32), "angular_rate": np.zeros((n, 3), np.float32),
            "status": np.zeros(n, np.uint32)})
    db = sqlite3.connect(take)
    db.execute("UPDATE samples SET qw = 0.5 WHERE rowid = 2")
    db.commit()
    db.close()
    assert cli.main(["info", take]) == 0
    out = capsys.readouterr().out
    assert "4 samples" in out and "1 orientations not unit quaternions (read as NaN)" in out
