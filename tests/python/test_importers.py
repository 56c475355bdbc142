# SPDX-License-Identifier: GPL-3.0-or-later
"""Importers of real third-party recordings (../shared/data, read in place) into takes."""
import csv
import glob
import json
import os
import shutil
import sqlite3
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import microcap
from microcap import importers
from microcap.take import TakeError

MVNX_NS = "{http://www.xsens.com/mvn/mvnx}"


# ---------------------------------------------------------------------------------------------
# Independent readers of the raw files (deliberately simple, not the importers' code)

def dot_rows(path):
    lines = open(path, encoding="utf-8").read().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("PacketCounter"))
    return [line.split(",") for line in lines[start + 1:] if line.strip()]


def mtw_table(path):
    lines = [line for line in open(path).read().splitlines() if not line.startswith("//")]
    header = lines[0].split("\t")
    return header, [line.split("\t") for line in lines[1:] if line.strip()]


def events(take_path):
    db = sqlite3.connect(take_path)
    out = [(kind, json.loads(data) if data else None, ns)
           for ns, kind, data in db.execute("SELECT arrival_ns, kind, data FROM events ORDER BY rowid")]
    db.close()
    return out


def by_name(take):
    return {s["name"]: s for s in take["sensors"].values()}


@pytest.fixture
def dot_dir(shared_data):
    return os.path.join(shared_data, "xsens_dot_csv")


@pytest.fixture
def opensense_dir(shared_data):
    return os.path.join(shared_data, "opensense_xsens_mtw")


@pytest.fixture
def mvnx_path(shared_data):
    return os.path.join(shared_data, "mvnx_parser_fixture", "Meri-020.mvnx")


# ---------------------------------------------------------------------------------------------
# Xsens DOT CSV

DOT_SEGMENTS = {"Pelvis": "pelvis", "LFemur": "l_thigh", "RFemur": "r_thigh", "LTibia": "l_calf",
                "RTibia": "r_calf"}


def test_dot_csv_import(dot_dir, tmp_path):
    out = str(tmp_path / "dot.mctake")
    summary = importers.import_xsens_dot_csv(dot_dir, out)
    files = {os.path.basename(f).split("_")[0]: f for f in glob.glob(os.path.join(dot_dir, "*.csv"))}
    take = microcap.read_take(out)
    sensors = by_name(take)
    assert sorted(sensors) == sorted(DOT_SEGMENTS) and len(sensors) == 5
    assert summary["skipped"] == []
    assert take["meta"]["source"] == "import:xsens-dot-csv"
    for name, s in sensors.items():
        rows = dot_rows(files[name])
        assert s["segment"] == DOT_SEGMENTS[name]
        assert len(s["counter"]) == len(rows), name
        np.testing.assert_array_equal(s["counter"], [int(r[0]) for r in rows])  # as in the file, not filled
        w, x, y, z = (float(v) for v in rows[0][2:6])
        expected = np.array([x, y, z, w]) / np.linalg.norm([x, y, z, w])
        np.testing.assert_allclose(s["orientation"][0], expected, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(s["orientation"], axis=1), 1, atol=1e-6)
        # SampleTimeFine is microseconds: device time is it * 1e-6, 60 Hz steps (or multiples at gaps)
        np.testing.assert_allclose(s["device_time_s"], [int(r[1]) * 1e-6 for r in rows], atol=1e-9, rtol=0)
        steps = np.diff(s["device_time_s"]) / np.diff(s["counter"])
        np.testing.assert_allclose(steps, 1 / 60, atol=2e-6)
        assert np.isnan(s["acceleration"]).all(), "FreeAcc (gravity-free, global frame) is not stored"
        assert (s["status"] == 0).all()
    # LFemur: real dropouts, kept as gaps in the counters
    lfemur = sensors["LFemur"]
    assert (np.diff(lfemur["counter"]) > 1).any()
    others = [len(s["counter"]) for n, s in sensors.items() if n != "LFemur"]
    assert 0.4 < len(lfemur["counter"]) / np.median(others) < 0.6
    for n, s in sensors.items():
        if n != "LFemur":
            assert (np.diff(s["counter"]) == 1).all(), n
    # one synthesised arrival clock for all files, from the synchronised SampleTimeFine
    first = min(int(s["arrival_ns"][0]) for s in sensors.values())
    assert first == 0
    for s in sensors.values():
        np.testing.assert_allclose(s["arrival_ns"] * 1e-9,
                                   s["device_time_s"] - min(t["device_time_s"][0] for t in sensors.values()),
                                   atol=1e-6)
    assert summary["samples"] == sum(len(s["counter"]) for s in sensors.values())
    by_file = {os.path.basename(x["file"]).split("_")[0]: x for x in summary["sensors"]}
    assert by_file["LFemur"]["missing"] == by_file["LFemur"]["last_counter"] - by_file["LFemur"]["samples"]


def test_dot_csv_bad_rows_are_skipped_and_counted(dot_dir, tmp_path):
    src = glob.glob(os.path.join(dot_dir, "Pelvis_*.csv"))[0]
    lines = open(src, encoding="utf-8").read().split("\n")
    header = next(i for i, line in enumerate(lines) if line.startswith("PacketCounter"))
    n_rows = len(dot_rows(src))
    bad = {header + 3: lines[header + 3][:12],                                        # truncated line
           header + 5: lines[header + 5].replace(lines[header + 5].split(",")[3], "abc", 1),  # non-numeric
           header + 7: ",".join(lines[header + 7].split(",")[:2] + ["0", "0", "0", "0"]
                                + lines[header + 7].split(",")[6:])}                  # zero quaternion
    for i, text in bad.items():
        lines[i] = text
    last = max(i for i, line in enumerate(lines) if line.strip())
    lines[last] = lines[last][:20]                                                   # cut off mid-write
    path = tmp_path / "Pelvis_broken.csv"
    path.write_text("\n".join(lines), encoding="utf-8")
    out = str(tmp_path / "broken.mctake")
    summary = importers.import_xsens_dot_csv([str(path)], out)
    skipped = {x["line"]: x["reason"] for x in summary["skipped"]}
    assert sorted(skipped) == sorted([i + 1 for i in bad] + [last + 1])   # 1-based line numbers
    assert all(x["file"] == str(path) for x in summary["skipped"])
    assert "truncated" in skipped[header + 4] and "does not parse" in skipped[header + 6]
    assert "zero" in skipped[header + 8]
    s = by_name(microcap.read_take(out))["Pelvis"]
    assert len(s["counter"]) == n_rows - 4 == summary["samples"]
    assert np.isfinite(s["orientation"]).all()


def test_dot_csv_unusable_files_are_refused(dot_dir, tmp_path):
    not_dot = tmp_path / "notes.csv"
    not_dot.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(TakeError, match="notes.csv: no header line starting with PacketCounter"):
        importers.import_xsens_dot_csv([str(not_dot)], str(tmp_path / "x.mctake"))
    with pytest.raises(TakeError, match="missing.csv: no such file"):
        importers.import_xsens_dot_csv([str(tmp_path / "missing.csv")], str(tmp_path / "x.mctake"))
    assert not (tmp_path / "x.mctake").exists(), "a refused import leaves no take behind"
    header_only = tmp_path / "Head_empty.csv"
    header_only.write_text("PacketCounter,SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z,Status\n")
    with pytest.raises(TakeError, match="Head_empty.csv: no usable samples"):
        importers.import_xsens_dot_csv([str(header_only)], str(tmp_path / "x.mctake"))
    existing = tmp_path / "exists.mctake"
    existing.write_bytes(b"")
    with pytest.raises(TakeError, match="already exists"):
        importers.import_xsens_dot_csv(dot_dir, str(existing))


# ---------------------------------------------------------------------------------------------
# OpenSense (Xsens MTw text exports + myIMUMappings.xml)

OPENSIM_SEGMENTS = {"pelvis_imu": "pelvis", "torso_imu": "l5", "femur_r_imu": "r_thigh",
                    "femur_l_imu": "l_thigh", "tibia_r_imu": "r_calf", "tibia_l_imu": "l_calf",
                    "calcn_r_imu": "r_talus", "calcn_l_imu": "l_talus"}


def mapping_of(opensense_dir):
    root = ET.parse(os.path.join(opensense_dir, "myIMUMappings.xml")).getroot()
    prefix = root.find(".//trial_prefix").text.strip()
    return {e.find("name_in_model").text.strip():
            os.path.join(opensense_dir, "IMUData", prefix + e.get("name") + ".txt")
            for e in root.iter("ExperimentalSensor")}


def test_opensense_import(opensense_dir, tmp_path):
    out = str(tmp_path / "os.mctake")
    summary = importers.import_opensense(opensense_dir, out)
    assert summary["skipped"] == []
    take = microcap.read_take(out)
    sensors = by_name(take)
    mapping = mapping_of(opensense_dir)
    assert len(sensors) == 8 and sorted(sensors) == sorted(mapping)
    for name, s in sensors.items():
        assert s["segment"] == OPENSIM_SEGMENTS[name]
        header, rows = mtw_table(mapping[name])
        assert s["sensor_key"] == int(os.path.basename(mapping[name]).rsplit("_", 1)[1][:-4], 16)
        assert len(s["counter"]) == len(rows)
        np.testing.assert_array_equal(s["counter"], [int(r[0]) for r in rows])
        # Mat[i][j] is row i, column j: the stored quaternion gives back the file's matrix
        m = np.array([[[float(rows[k][header.index(f"Mat[{i}][{j}]")]) for j in (1, 2, 3)] for i in (1, 2, 3)]
                      for k in range(20)])
        np.testing.assert_allclose(microcap.quat.to_matrix(s["orientation"][:20]), m, atol=1e-5)
        acc = np.array([[float(r[header.index(f"Acc_{a}")]) for a in "XYZ"] for r in rows])
        np.testing.assert_allclose(s["acceleration"], acc, rtol=1e-6, atol=1e-5)
        # and that reading is physical: sensor-frame gravity turns into +Z up in the Xsens world
        up = microcap.quat.rotate(s["orientation"], s["acceleration"]).mean(axis=0)
        assert abs(up[0]) < 0.2 and abs(up[1]) < 0.2 and 9.6 < up[2] < 10.0, (name, up)
        assert np.isnan(s["device_time_s"]).all()
        np.testing.assert_array_equal(np.diff(s["arrival_ns"]), 10_000_000)   # 100 Hz update rate
    assert min(int(s["arrival_ns"][0]) for s in sensors.values()) == 0
    # the mapping file itself is accepted too
    again = importers.import_opensense(os.path.join(opensense_dir, "myIMUMappings.xml"),
                                       str(tmp_path / "b.mctake"))
    assert again["samples"] == summary["samples"]


def test_opensense_malformed(opensense_dir, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(TakeError, match=r"empty: no OpenSense mapping XML"):
        importers.import_opensense(str(empty), str(tmp_path / "x.mctake"))
    # broken mapping XML
    trial = tmp_path / "trial"
    shutil.copytree(opensense_dir, trial, copy_function=shutil.copyfile)
    for folder, _, names in os.walk(trial):  # the shared data is read-only; the copy must not be
        os.chmod(folder, 0o755)
    mapping = trial / "myIMUMappings.xml"
    text = mapping.read_text()
    mapping.write_text(text[: len(text) // 2])
    with pytest.raises(TakeError, match="myIMUMappings.xml: not well-formed XML"):
        importers.import_opensense(str(mapping), str(tmp_path / "x.mctake"))
    # a mapped sensor whose file is missing
    mapping.write_text(text)
    missing = trial / "IMUData" / "MT_012005D6_009-001_00B421E6.txt"
    data = missing.read_text()
    missing.unlink()
    with pytest.raises(TakeError, match="MT_012005D6_009-001_00B421E6.txt is not in"):
        importers.import_opensense(str(trial), str(tmp_path / "x.mctake"))
    assert not (tmp_path / "x.mctake").exists()
    # a non-numeric matrix entry and a truncated last line: skipped and counted
    lines = data.split("\n")
    header_at = next(i for i, line in enumerate(lines) if not line.startswith("//"))
    cells = lines[header_at + 2].split("\t")
    cells[-1] = "x.y"
    lines[header_at + 2] = "\t".join(cells)
    last = max(i for i, line in enumerate(lines) if line.strip())
    lines[last] = lines[last][:40]
    missing.write_text("\n".join(lines))
    summary = importers.import_opensense(str(trial), str(tmp_path / "ok.mctake"))
    skipped = sorted((os.path.basename(x["file"]), x["line"]) for x in summary["skipped"])
    assert skipped == sorted([(missing.name, header_at + 3), (missing.name, last + 1)])
    calcn_l = by_name(microcap.read_take(str(tmp_path / "ok.mctake")))["calcn_l_imu"]
    assert len(calcn_l["counter"]) == len(mtw_table(str(missing))[1]) - 2


# ---------------------------------------------------------------------------------------------
# MVNX

MVNX_SEGMENTS = {"Pelvis": "pelvis", "T8": "l5", "Head": "skull", "RightUpperArm": "r_upperarm",
                 "RightForeArm": "r_forearm", "RightHand": "r_carpal", "LeftUpperArm": "l_upperarm",
                 "LeftForeArm": "l_forearm", "LeftHand": "l_carpal", "RightUpperLeg": "r_thigh",
                 "RightLowerLeg": "r_calf", "RightFoot": "r_talus", "LeftUpperLeg": "l_thigh",
                 "LeftLowerLeg": "l_calf", "LeftFoot": "l_talus", "RightShoulder": "r_clavicle",
                 "LeftShoulder": "l_clavicle"}


def test_mvnx_import(mvnx_path, tmp_path):
    out = str(tmp_path / "mv.mctake")
    summary = importers.import_mvnx(mvnx_path, out)
    root = ET.parse(mvnx_path).getroot()
    labels = [s.get("label") for s in root.iter(MVNX_NS + "sensor")]
    frames = list(root.iter(MVNX_NS + "frame"))
    normal = [f for f in frames if f.get("type") == "normal"]
    take = microcap.read_take(out)
    sensors = take["sensors"]
    assert len(sensors) == 17 == len(labels)
    assert [s["name"] for s in sensors.values()] == labels
    for k, s in enumerate(sensors.values()):
        assert s["segment"] == MVNX_SEGMENTS[s["name"]]
        assert len(s["counter"]) == len(normal) == 4
        np.testing.assert_array_equal(s["counter"], [int(f.get("index")) for f in normal])
        np.testing.assert_allclose(s["device_time_s"], [int(f.get("index")) / 240 for f in normal])
        values = normal[0].find(MVNX_NS + "sensorOrientation").text.split()
        w, x, y, z = (float(v) for v in values[4 * k: 4 * k + 4])
        np.testing.assert_allclose(s["orientation"][0], np.array([x, y, z, w]) / np.linalg.norm([x, y, z, w]),
                                   atol=1e-6)
        # sensorAcceleration is the sensor-frame specific force: rotated to the world it points up
        up = microcap.quat.rotate(s["orientation"], s["acceleration"]).mean(axis=0)
        assert abs(up[0]) < 0.3 and abs(up[1]) < 0.3 and 9.5 < up[2] < 10.1, (s["name"], up)
        assert np.isfinite(s["angular_rate"]).all()
    assert summary["frames"] == {"npose": 1, "tpose": 1, "normal": 4}
    ev = events(out)
    kinds = [k for k, _, _ in ev]
    assert kinds.count("npose") == 1 and kinds.count("tpose") == 1 and kinds.count("mvnx_segments") == 1
    npose = next(d for k, d, _ in ev if k == "npose")
    assert len(npose["orientation_xyzw"]) == 23 and len(npose["position"]) == 23
    np.testing.assert_allclose(npose["orientation_xyzw"][0], [0, -0, 0, 1], atol=1e-6)  # file: w=1 first
    seg = next(d for k, d, _ in ev if k == "mvnx_segments")
    assert len(seg["segments"]) == 23
    assert all(s["points"] for s in seg["segments"])
    pelvis = seg["segments"][0]
    assert pelvis["label"] == "Pelvis"
    np.testing.assert_allclose(pelvis["points"]["jL5S1"], [-0.000075, 0.0, 0.096810])
    assert seg["frames_total"] == seg["frames_stored"] == len(frames) == 6
    assert [f["type"] for f in seg["frames"]] == [f.get("type") for f in frames]


def test_mvnx_malformed(mvnx_path, tmp_path):
    text = open(mvnx_path, encoding="utf-8").read()
    broken = tmp_path / "broken.mvnx"
    broken.write_text(text[: len(text) * 2 // 3], encoding="utf-8")
    with pytest.raises(TakeError, match=r"broken.mvnx: not well-formed XML \(.*line \d+"):
        importers.import_mvnx(str(broken), str(tmp_path / "x.mctake"))
    short = tmp_path / "short.mvnx"
    first = text.index("<sensorOrientation>") + len("<sensorOrientation>")
    short.write_text(text[:first] + text[first:].split(" ", 4)[4], encoding="utf-8")   # 4 values fewer
    with pytest.raises(TakeError, match=r"short.mvnx: frame index 0 \(normal\): "
                                        r"<sensorOrientation> has 64 values, expected 68"):
        importers.import_mvnx(str(short), str(tmp_path / "x.mctake"))
    word = tmp_path / "word.mvnx"
    word.write_text(text[:first] + "zero " + text[first:], encoding="utf-8")
    with pytest.raises(TakeError, match="word.mvnx: frame index 0 .*not a number"):
        importers.import_mvnx(str(word), str(tmp_path / "x.mctake"))
    other = tmp_path / "other.mvnx"
    other.write_text("<?xml version='1.0'?><svg/>")
    with pytest.raises(TakeError, match="other.mvnx: root element is <svg>, not <mvnx>"):
        importers.import_mvnx(str(other), str(tmp_path / "x.mctake"))
    assert not (tmp_path / "x.mctake").exists()


# ---------------------------------------------------------------------------------------------
# Dispatch and export

def test_import_file_dispatch(dot_dir, opensense_dir, mvnx_path, tmp_path):
    csv_file = glob.glob(os.path.join(dot_dir, "RTibia_*.csv"))[0]
    cases = [(csv_file, "import:xsens-dot-csv", 1), (opensense_dir, "import:opensense", 8),
             (os.path.join(opensense_dir, "myIMUMappings.xml"), "import:opensense", 8),
             (mvnx_path, "import:mvnx", 17)]
    for k, (path, source, n) in enumerate(cases):
        out = str(tmp_path / f"{k}.mctake")
        importers.import_file(path, out)
        take = microcap.read_take(out)
        assert take["meta"]["source"] == source and len(take["sensors"]) == n, path
    unknown = tmp_path / "capture.bin"
    unknown.write_bytes(b"\x00\x01\x02")
    with pytest.raises(TakeError, match=r"capture.bin: unknown recording format \(.bin\); accepted"):
        importers.import_file(str(unknown), str(tmp_path / "u.mctake"))
    txt = glob.glob(os.path.join(opensense_dir, "IMUData", "*.txt"))[0]
    with pytest.raises(TakeError, match="needs its sensor mapping"):
        importers.import_file(txt, str(tmp_path / "u.mctake"))
    with pytest.raises(TakeError, match="nowhere: no such file or folder"):
        importers.import_file(str(tmp_path / "nowhere"), str(tmp_path / "u.mctake"))


def test_export_csv(dot_dir, mvnx_path, tmp_path):
    take_path = str(tmp_path / "dot.mctake")
    importers.import_xsens_dot_csv(dot_dir, take_path)
    out = str(tmp_path / "dot.csv")
    n = importers.export_csv(take_path, out)
    take = microcap.read_take(take_path)
    total = sum(len(s["counter"]) for s in take["sensors"].values())
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["frame", "time_s", "sensor", "qw", "qx", "qy", "qz"]
    assert len(rows) - 1 == n == total
    times = [float(r[1]) for r in rows[1:]]
    assert times[0] == 0 and times == sorted(times)
    assert {r[2] for r in rows[1:]} == set(DOT_SEGMENTS)
    pelvis = [r for r in rows[1:] if r[2] == "Pelvis"]
    first = dot_rows(glob.glob(os.path.join(dot_dir, "Pelvis_*.csv"))[0])[0]
    assert pelvis[0][0] == first[0]
    np.testing.assert_allclose([float(v) for v in pelvis[0][3:]], [float(v) for v in first[2:6]], atol=1e-5)
    # MVNX: frame is the frame index, time from the 240 Hz frame rate
    mv = str(tmp_path / "mv.mctake")
    importers.import_mvnx(mvnx_path, mv)
    assert importers.export_csv(mv, str(tmp_path / "mv.csv")) == 68
    with open(tmp_path / "mv.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["frame"] for r in rows[::17]] == ["0", "1", "2", "3"]
    np.testing.assert_allclose([float(r["time_s"]) for r in rows[::17]], np.arange(4) / 240, atol=1e-6)
