# SPDX-License-Identifier: GPL-3.0-or-later
"""Importers: real third-party IMU recordings into MicroCap takes (docs/take-format.md), one
module per format.

  import_xsens_dot_csv(paths, out_take)     Xsens DOT CSV exports, one sensor per file (xsens_dot.py)
  import_opensense(dir_or_mapping, out_take) Xsens MTw text exports + OpenSense myIMUMappings.xml
                                            (opensense.py)
  import_mvnx(path, out_take)               Xsens MVN MVNX (format 3 or 4) XML (mvnx.py, whose reader
                                            motion_from_mvnx shares)
  import_file(path, out_take)               any of the above, chosen by extension and content
  export_csv(take_path, out_csv)            a take's orientations as frame,time_s,sensor,qw,qx,qy,qz

Every importer parses and checks the whole input first and only then creates the take, so a
malformed input raises TakeError (the message names the file and what is wrong) and leaves no
half-written take behind. Rows that are individually unusable (a truncated line, a quaternion
that does not parse or is zero) are skipped and reported in the returned summary under
"skipped" as {"file", "line", "reason"}; nothing is filled in or interpolated, so real dropouts
stay visible as gaps in the counters.

Quaternions are converted to MicroCap's x, y, z, w order at the reader (the files are w, x, y, z;
docs/conventions.md) and normalised; the stored orientation is the sensor's own, sensor frame ->
the sensor's world (for Xsens: the east-north-up frame with Z up).

None of these files carries the recording machine's arrival clock, so arrival_ns is
synthesised from the file's own time base (described per importer), starting at 0 for the first
sample of the take and shared by all sensors of the take.

TakeWriter has no API for sensor names and segments, so after the writer has closed the take,
the importer sets sensors.name / sensors.segment with sqlite3 (common.label_sensors).
"""
from __future__ import annotations

import csv
import os
import re

import numpy as np

from ..take import TakeError, read_take
from .mvnx import MVNX_SEGMENTS, import_mvnx
from .opensense import OPENSIM_SEGMENTS, import_opensense
from .xsens_dot import DOT_SEGMENTS, import_xsens_dot_csv

__all__ = ["import_xsens_dot_csv", "import_opensense", "import_mvnx", "import_file", "export_csv",
           "DOT_SEGMENTS", "OPENSIM_SEGMENTS", "MVNX_SEGMENTS"]


def import_file(path: str, out_take: str) -> dict:
    """Imports one recording, chosen by what it is: a .csv -> Xsens DOT; a folder or an .xml with
    <XsensDataReaderSettings> -> OpenSense; a .mvnx (or an .xml whose root is <mvnx>) -> MVNX.
    Anything else is a TakeError saying what is accepted."""
    path = os.fspath(path)
    accepted = ("accepted: an Xsens DOT .csv, an OpenSense folder or its mapping .xml, an MVN .mvnx")
    if os.path.isdir(path):
        return import_opensense(path, out_take)
    if not os.path.isfile(path):
        raise TakeError(f"{path}: no such file or folder")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".csv":
        return import_xsens_dot_csv([path], out_take)
    if ext == ".mvnx":
        return import_mvnx(path, out_take)
    try:
        with open(path, "rb") as f:
            head = f.read(4096).decode("utf-8", "replace")
    except OSError as exc:
        raise TakeError(f"{path}: cannot be read ({exc.strerror})") from None
    if ext == ".xml" or head.lstrip().startswith("<"):
        if "XsensDataReaderSettings" in head:
            return import_opensense(path, out_take)
        if re.search(r"<mvnx[\s>]", head):
            return import_mvnx(path, out_take)
        raise TakeError(f"{path}: an XML file that is neither an OpenSense mapping "
                        f"(<XsensDataReaderSettings>) nor MVNX (<mvnx>); {accepted}")
    if ext == ".txt" and "PacketCounter" in head:
        raise TakeError(f"{path}: an Xsens MT text export needs its sensor mapping: import the folder "
                        f"or its OpenSense mapping .xml instead")
    raise TakeError(f"{path}: unknown recording format ({ext or 'no extension'}); {accepted}")


def export_csv(take_path: str, out_csv: str) -> int:
    """Writes a take's orientations as CSV, one row per sample, header
    frame,time_s,sensor,qw,qx,qy,qz (quaternion columns by name, docs/conventions.md).
    frame = the sample counter where the take has one, else a running index per sensor;
    time_s = device time where present, else arrival time, each relative to the earliest such
    time in the take (so the first sample is at 0); sensor = the sensor's name. Rows are sorted
    by time, then by sensor. Returns the number of rows written."""
    take = read_take(take_path)
    sensors = take["sensors"]
    dev_all = [s["device_time_s"][np.isfinite(s["device_time_s"])] for s in sensors.values()]
    arr_all = [s["arrival_ns"][s["arrival_ns"] >= 0] for s in sensors.values()]
    dev0 = min((float(d.min()) for d in dev_all if len(d)), default=0.0)
    arr0 = min((int(a.min()) for a in arr_all if len(a)), default=0)
    rows = []
    for order, (sid, s) in enumerate(sensors.items()):
        n = len(s["orientation"])
        frame = np.where(s["counter"] >= 0, s["counter"], np.arange(n))
        dev = s["device_time_s"]
        t = np.where(np.isfinite(dev), dev - dev0, (s["arrival_ns"] - arr0) * 1e-9)
        q = s["orientation"]
        name = s["name"] if s["name"] is not None else f"sensor {s['sensor_key']}"
        for i in range(n):
            rows.append((float(t[i]), order, int(frame[i]), name, q[i]))
    rows.sort(key=lambda r: (r[0], r[1]))
    try:
        f = open(out_csv, "w", newline="", encoding="utf-8")
    except OSError as exc:
        raise TakeError(f"{out_csv}: cannot be written ({exc.strerror})") from None
    with f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["frame", "time_s", "sensor", "qw", "qx", "qy", "qz"])
        for t, _, frame, name, q in rows:
            w.writerow([frame, f"{t:.6f}", name, *(f"{float(v):.9g}" for v in (q[3], q[0], q[1], q[2]))])
    return len(rows)
