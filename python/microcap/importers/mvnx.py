# SPDX-License-Identifier: GPL-3.0-or-later
"""Xsens MVN's MVNX files (format versions 3 and 4): one streaming parser (MvnxReader) and what is
made from it.

  import_mvnx(path, out_take)      the raw sensor orientations (and accelerations, rates) as a take
  motion_from_mvnx(path)           MVN's own solved segments as a Motion on the H-Anim LOA-1 skeleton

The reader streams the XML, so a long recording is never held as a tree: the header (version,
comment, frameRate, the segments with their points, the sensor labels) is read on opening, then
frames() gives one <frame> at a time, whose values are read when asked for. Segment points are
<pos_s> (version 3, MVN 4.x) or <pos_b> (version 4, MVN 2018-2019); mvnx_frames.py says what each
means and how the first is turned into the second. Every problem
raises the caller's error class (TakeError for import_mvnx, MotionError for motion_from_mvnx)
with a message naming the file, and the frame where there is one.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np

from .. import qmath
from .._core import quat as _quat
from ..motion import Motion, MotionError
from ..rig import load_skeleton
from ..take import HAS_ACCEL, HAS_COUNTER, HAS_RATE, HAS_TIME, TakeError
from .mvnx_frames import points_in_segment_frames, zero_pose_points
from .common import QUAT_PROBLEM, SensorStream, check_new_take, file_url, normalise, write_take, xml_errors

__all__ = ["MvnxReader", "MvnxFrame", "import_mvnx", "motion_from_mvnx", "read_segments", "mvnx_not_captured",
           "MVNX_SEGMENTS",
           "MVNX_JOINTS", "UPPER_BODY_NOT_CAPTURED"]


# ----------------------------------------------------------------------------------------------
# Reading


class MvnxReader:
    """Streams an MVNX file (module docstring). On opening: version, mvn_version (<mvn version>),
    comment, frame_rate (the subject's frameRate, 0 when absent), configuration (its
    configuration attribute, "" when absent: "FullBody", "UpperBody", ...), segments [{"label",
    "id", "points": {point label: (3,) float64}}], point_kind ("pos_s" or "pos_b", one per file)
    and sensor_labels [label or None] of <subject>; then frames(), once."""

    def __init__(self, path, error=ValueError):
        self.path = os.fspath(path)
        self.error = error
        self.ns = ""
        self.version = ""
        self.mvn_version = ""
        self.configuration = ""
        self.point_kind = ""
        self.comment = ""
        self.frame_rate = 0.0
        self.segments: List[dict] = []
        self.sensor_labels: List[Optional[str]] = []
        self._events = self._parse()
        self._stack: List[str] = []
        self._read_header()

    def _parse(self):
        with xml_errors(self.path, self.error):
            for event, el in ET.iterparse(self.path, events=("start", "end")):
                yield event, el

    def _read_header(self) -> None:
        """Up to <subject><frames> (or the end of the file)."""
        stack, subject, comment = self._stack, False, False
        for event, el in self._events:
            tag = el.tag.rsplit("}", 1)[-1]
            if event == "start":
                if not stack:
                    if tag != "mvnx":
                        raise self.error(f"{self.path}: root element is <{tag}>, not <mvnx>: not an "
                                         f"MVNX file")
                    self.ns = el.tag[:el.tag.index("}") + 1] if el.tag.startswith("{") else ""
                    self.version = el.get("version", "")
                stack.append(tag)
                if stack == ["mvnx", "subject"]:
                    subject = True
                    self.configuration = el.get("configuration", "")
                    try:
                        self.frame_rate = float(el.get("frameRate", "0"))
                    except ValueError:
                        raise self.error(f"{self.path}: <subject frameRate={el.get('frameRate')!r}> "
                                         f"is not a number") from None
                elif stack == ["mvnx", "subject", "frames"]:
                    return
                continue
            stack.pop()
            if tag == "mvn" and stack == ["mvnx"]:
                self.mvn_version = el.get("version", "")
            elif tag == "comment" and stack == ["mvnx"] and not comment:
                self.comment, comment = (el.text or "").strip(), True
            elif tag == "segment" and stack == ["mvnx", "subject", "segments"]:
                self.segments.append(self._segment(el))
            elif tag == "sensor" and stack == ["mvnx", "subject", "sensors"]:
                self.sensor_labels.append(el.get("label"))
        if not subject:
            raise self.error(f"{self.path}: no <subject> element")

    def _segment(self, el) -> dict:
        ns = self.ns
        label = el.get("label")
        if not label:
            raise self.error(f"{self.path}: a <segment> has no label")
        points = {}
        for point in el.iterfind(f"{ns}points/{ns}point"):
            kinds = [k for k in ("pos_s", "pos_b") if point.find(ns + k) is not None]
            if not kinds:
                raise self.error(f"{self.path}: segment {label}: point {point.get('label')} has neither "
                                 f"<pos_s> (MVNX version 3) nor <pos_b> (version 4)")
            if self.point_kind and kinds[0] != self.point_kind:
                raise self.error(f"{self.path}: segment {label}: point {point.get('label')} has <{kinds[0]}> "
                                 f"where the points before it have <{self.point_kind}>")
            self.point_kind = kinds[0]
            where = f"segment {label} point {point.get('label')}"
            points[point.get("label")] = self.floats(point.find(ns + kinds[0]), kinds[0], where, 3, 1)[0]
        return {"label": label, "id": el.get("id"), "points": points}

    def floats(self, el, what: str, where: str, per: int, count: int, of: str = "") -> np.ndarray:
        """The element's numbers as (count, per) float64; error when one does not parse or when
        there are not per * count of them (`of`: what the count counts, for the message)."""
        try:
            values = np.array((el.text or "").split(), np.float64)
        except ValueError:
            raise self.error(f"{self.path}: {where}: <{what}> holds a value that is not a number") from None
        if values.size != per * count:
            each = f" ({per} for each of {count} {of})" if of else ""
            raise self.error(f"{self.path}: {where}: <{what}> has {values.size} values, expected "
                             f"{per * count}{each}")
        return values.reshape(count, per)

    def frames(self) -> Iterator["MvnxFrame"]:
        """Every <frame> of <subject><frames> in file order, of any type ("normal", "npose",
        "tpose", ...); each is valid until the next one is asked for. Reads to the end of the
        file, so XML that breaks after the frames is still an error."""
        stack = self._stack
        inside = stack == ["mvnx", "subject", "frames"]
        for event, el in self._events:
            if event == "start":
                stack.append(el.tag.rsplit("}", 1)[-1])
                continue
            tag = stack.pop()
            if inside and tag == "frame" and stack == ["mvnx", "subject", "frames"]:
                yield self._frame(el)
                el.clear()

    def _frame(self, el) -> "MvnxFrame":
        try:
            index = int(el.get("index"))
            time_ms = float(el.get("time", "nan"))
        except (TypeError, ValueError):
            raise self.error(f"{self.path}: a <frame> has no integer index or numeric time "
                             f"(index={el.get('index')!r}, time={el.get('time')!r})") from None
        return MvnxFrame(self, el, index, el.get("type", "normal"), time_ms)


class MvnxFrame:
    """One <frame> while MvnxReader.frames() is on it: index, kind (its type), time_ms (its time
    attribute, NaN when absent), where ("frame index 3 (normal)", for messages), and its values
    on request: None where the frame has no such element. Quaternions come out x y z w (the file
    writes w x y z), as in the file otherwise (not normalised)."""

    def __init__(self, reader: MvnxReader, element, index: int, kind: str, time_ms: float):
        self._reader, self._element = reader, element
        self.index, self.kind, self.time_ms = index, kind, time_ms
        self.where = f"frame index {index} ({kind})"

    def _values(self, what: str, per: int, of: str, count: int) -> Optional[np.ndarray]:
        el = self._element.find(self._reader.ns + what)
        return None if el is None else self._reader.floats(el, what, self.where, per, count, of)

    def orientation(self) -> Optional[np.ndarray]:
        """(segments, 4) each segment's orientation, x y z w."""
        q = self._values("orientation", 4, "segments", len(self._reader.segments))
        return None if q is None else q[:, [1, 2, 3, 0]]

    def position(self) -> Optional[np.ndarray]:
        """(segments, 3) each segment's origin, metres, MVN's frame."""
        return self._values("position", 3, "segments", len(self._reader.segments))

    def sensor_orientation(self) -> Optional[np.ndarray]:
        """(sensors, 4) each sensor's orientation, x y z w."""
        q = self._values("sensorOrientation", 4, "sensors", len(self._reader.sensor_labels))
        return None if q is None else q[:, [1, 2, 3, 0]]

    def sensor_acceleration(self) -> Optional[np.ndarray]:
        """(sensors, 3) sensor frame, gravity included, m/s^2."""
        return self._values("sensorAcceleration", 3, "sensors", len(self._reader.sensor_labels))

    def sensor_angular_velocity(self) -> Optional[np.ndarray]:
        """(sensors, 3) rad/s."""
        return self._values("sensorAngularVelocity", 3, "sensors", len(self._reader.sensor_labels))


# ----------------------------------------------------------------------------------------------
# The sensors as a take

# MVN segment labels a sensor can sit on.
MVNX_SEGMENTS = {
    "Pelvis": "pelvis", "T8": "l5", "Sternum": "l5", "Head": "skull", "Neck": "c4",
    "RightShoulder": "r_clavicle", "LeftShoulder": "l_clavicle",
    "RightUpperArm": "r_upperarm", "LeftUpperArm": "l_upperarm",
    "RightForeArm": "r_forearm", "LeftForeArm": "l_forearm",
    "RightHand": "r_carpal", "LeftHand": "l_carpal",
    "RightUpperLeg": "r_thigh", "LeftUpperLeg": "l_thigh",
    "RightLowerLeg": "r_calf", "LeftLowerLeg": "l_calf",
    "RightFoot": "r_talus", "LeftFoot": "l_talus",
}


def import_mvnx(path: str, out_take: str, max_segment_frames: int = 1000) -> dict:
    """Imports an Xsens MVN MVNX file (format version 3 or 4, any configuration) into a new take.

    - One sensor per <sensors><sensor label>, sensor_key its position in that list (0..16),
      named by its label; segment from MVNX_SEGMENTS (Pelvis -> pelvis, T8 -> l5, Head -> skull,
      RightUpperArm -> r_upperarm, RightShoulder -> r_clavicle, LeftFoot -> l_talus, ...).
    - Every frame of type "normal" gives one sample per sensor: <sensorOrientation> (w x y z per
      sensor, in sensor order) -> x y z w, normalised; <sensorAcceleration> (sensor frame, gravity
      included, m/s^2) and <sensorAngularVelocity> (rad/s) where present. counter = the frame
      index; device_time_s = index / frameRate (the frame's "time" attribute is whole
      milliseconds, 0 4 8 12 at 240 Hz, too coarse); arrival_ns is synthesised from it, 0 at the
      first normal frame. A normal frame without <sensorOrientation> is skipped and counted;
      a file with none at all is a TakeError.
    - Frames of type "npose" / "tpose" (MVN's calibration poses, stored before the recording
      with index < 0) become events of that kind at arrival_ns 0, data {"index", "time_ms",
      "segments" (labels), "orientation_xyzw" [[x,y,z,w] per segment], "position" [[x,y,z] per
      segment], and "sensor_orientation_xyzw" {label: [x,y,z,w]} when the frame has sensor data
      (MVN 4.2 writes none for the pose frames)}.
    - The take schema has no table for solved segments, so MVN's segment model goes into one
      event of kind "mvnx_segments" at arrival_ns 0: {"frame_rate", "segments": [{"label", "id",
      "points": {point label: [x,y,z] as in the file}}], "point_kind" ("pos_s" or "pos_b"),
      "configuration", "frames": [{"index", "type", "time_s",
      "orientation_xyzw", "position"}], "frames_total", "frames_stored"}. It holds at most
      max_segment_frames frames (the MVNX test fixture has 6), so a long recording does not
      become one huge JSON value; the sensor samples are always complete.
    - Malformed XML, a root that is not <mvnx>, no sensors, or a frame whose value lists do not
      parse or have the wrong length raise TakeError naming the file (and the frame).
    """
    path = os.fspath(path)
    mvnx = MvnxReader(path, TakeError)
    frame_rate = mvnx.frame_rate
    segments = [{"label": s["label"], "id": s["id"],
                 "points": {label: p.tolist() for label, p in s["points"].items()}} for s in mvnx.segments]
    sensor_labels = mvnx.sensor_labels
    if not sensor_labels:
        raise TakeError(f"{path}: no <sensors><sensor label=...> entries")
    if None in sensor_labels:
        raise TakeError(f"{path}: a <sensor> has no label")
    seg_labels = [s["label"] for s in segments]
    n_sensors, n_segments = len(sensor_labels), len(segments)
    check_new_take(out_take)

    skipped: list = []
    rows = {k: [] for k in ("counter", "time", "q", "acc", "gyr", "fields")}
    per_sensor = [[] for _ in range(n_sensors)]  # row indices per sensor
    events, seg_frames, frames_total, type_counts = [], [], 0, {}
    first_index = None
    for frame in mvnx.frames():
        kind, index, time_ms = frame.kind, frame.index, frame.time_ms
        type_counts[kind] = type_counts.get(kind, 0) + 1
        time_s = index / frame_rate if frame_rate > 0 and index >= 0 else time_ms / 1000.0
        seg_q = seg_p = None
        if n_segments:
            seg_q = frame.orientation()
            seg_p = frame.position()
        frames_total += 1
        if seg_q is not None and len(seg_frames) < max_segment_frames:
            seg_frames.append({"index": index, "type": kind, "time_s": time_s,
                               "orientation_xyzw": seg_q.tolist(),
                               "position": seg_p.tolist() if seg_p is not None else None})
        sensor_q = frame.sensor_orientation()
        if kind != "normal":
            data = {"index": index, "time_ms": time_ms, "segments": seg_labels,
                    "orientation_xyzw": seg_q.tolist() if seg_q is not None else None,
                    "position": seg_p.tolist() if seg_p is not None else None}
            if sensor_q is not None:
                unit, st = normalise(sensor_q)
                data["sensor_orientation_xyzw"] = {lab: unit[i].tolist()
                                                   for i, lab in enumerate(sensor_labels) if st[i] == 0}
            events.append((kind, data, 0))
            continue
        if sensor_q is None:
            skipped.append({"file": path, "line": None, "frame": index,
                            "reason": "normal frame without <sensorOrientation>"})
            continue
        acc = frame.sensor_acceleration()
        gyr = frame.sensor_angular_velocity()
        unit, st = normalise(sensor_q)
        if first_index is None:
            first_index = index
        for i in range(n_sensors):
            if st[i] != 0:
                skipped.append({"file": path, "line": None, "frame": index,
                                "reason": f"sensor {sensor_labels[i]}: {QUAT_PROBLEM[int(st[i])]}"})
                continue
            per_sensor[i].append(len(rows["q"]))
            rows["counter"].append(index)
            rows["time"].append(time_s)
            rows["q"].append(unit[i])
            rows["acc"].append(acc[i] if acc is not None else (0.0, 0.0, 0.0))
            rows["gyr"].append(gyr[i] if gyr is not None else (0.0, 0.0, 0.0))
            rows["fields"].append(HAS_COUNTER | HAS_TIME | (HAS_ACCEL if acc is not None else 0)
                                  | (HAS_RATE if gyr is not None else 0))
    if not rows["q"]:
        raise TakeError(f"{path}: no normal frame with <sensorOrientation>: export the MVNX with sensor data")

    counter = np.array(rows["counter"], np.int64)
    time_s = np.array(rows["time"], np.float64)
    t0 = time_s[counter == first_index][0]
    arrival = np.round((time_s - t0) * 1e9).astype(np.int64)
    q, acc, gyr = np.array(rows["q"], np.float32), np.array(rows["acc"]), np.array(rows["gyr"])
    fields = np.array(rows["fields"], np.uint32)
    sensors, summary_sensors = [], []
    for i, label in enumerate(sensor_labels):
        idx = np.array(per_sensor[i], np.int64)
        s = SensorStream(label, MVNX_SEGMENTS.get(label), i, path)
        s.counter, s.device_time_s, s.arrival_ns = counter[idx], time_s[idx], arrival[idx]
        s.orientation = q[idx].reshape(-1, 4)
        s.acceleration, s.angular_rate = acc[idx].reshape(-1, 3), gyr[idx].reshape(-1, 3)
        s.fields = fields[idx]
        sensors.append(s)
        summary_sensors.append({"name": label, "segment": s.segment, "samples": len(s)})
    events.append(("mvnx_segments", {"frame_rate": frame_rate, "segments": segments, "frames": seg_frames,
                                     "point_kind": mvnx.point_kind, "configuration": mvnx.configuration,
                                     "frames_total": frames_total, "frames_stored": len(seg_frames)}, 0))
    meta = {"source": "import:mvnx", "importer": "microcap.importers.import_mvnx", "imported_from": path,
            "mvnx_version": mvnx.version, "mvn_version": mvnx.mvn_version,
            "configuration": mvnx.configuration, "frame_rate": str(frame_rate), "comment": mvnx.comment}
    written = write_take(out_take, meta, [(file_url(path), "mvnx", sensors)], events)
    return {"take": out_take, "samples": written, "sensors": summary_sensors, "frames": type_counts,
            "segments": n_segments, "skipped": skipped}


# ----------------------------------------------------------------------------------------------
# MVN's own solved segments on the LOA-1 skeleton

# (LOA-1 joint, Xsens segment whose orientation drives it, (start, end) MVN points that give the
#  segment's direction and length in MVN's zero pose, or None). The points are looked up in any
# segment of the file (the joint points "j..." are shared by the two segments they connect).
MVNX_JOINTS: Tuple[Tuple[str, str, Optional[Tuple[str, str]]], ...] = (
    ("humanoid_root", "Pelvis", None),
    ("sacroiliac", "Pelvis", None),
    ("l_hip", "LeftUpperLeg", ("jLeftHip", "jLeftKnee")),
    ("l_knee", "LeftLowerLeg", ("jLeftKnee", "jLeftAnkle")),
    ("l_talocrural", "LeftFoot", ("jLeftAnkle", "pLeftToe")),
    ("r_hip", "RightUpperLeg", ("jRightHip", "jRightKnee")),
    ("r_knee", "RightLowerLeg", ("jRightKnee", "jRightAnkle")),
    ("r_talocrural", "RightFoot", ("jRightAnkle", "pRightToe")),
    ("vl5", "T8", ("jL5S1", "jT1C7")),
    ("vc4", "Neck", ("jT1C7", "jC1Head")),
    ("skullbase", "Head", ("jC1Head", "pTopOfHead")),
    ("l_shoulder", "LeftUpperArm", ("jLeftShoulder", "jLeftElbow")),
    ("l_elbow", "LeftForeArm", ("jLeftElbow", "jLeftWrist")),
    ("l_radiocarpal", "LeftHand", ("jLeftWrist", "pLeftTopOfHand")),
    ("r_shoulder", "RightUpperArm", ("jRightShoulder", "jRightElbow")),
    ("r_elbow", "RightForeArm", ("jRightElbow", "jRightWrist")),
    ("r_radiocarpal", "RightHand", ("jRightWrist", "pRightTopOfHand")),
)

# MVN's global frame (X forward as the subject faced at calibration, Y the subject's left, Z up)
# -> H-Anim (X left, Y up, Z forward): p_H = M p_X, a proper rotation (a cyclic permutation of the
# axes, -120 degrees about (1, 1, 1)); orientations as q_H = c q_X c*.
_XSENS_TO_HANIM_MATRIX = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], np.float32)
_XSENS_TO_HANIM = _quat.from_matrix(_XSENS_TO_HANIM_MATRIX)

_CERVICAL_BELOW_C4 = 3.0 / 7.0  # C7 -> C4 is 3 of the 7 cervical vertebrae


def read_segments(path) -> dict:
    """The solved-segment part of an MVNX file: {"frame_rate", "configuration", "labels" [S],
    "points" {segment: {point: (3,)}} in each segment's own frame (mvnx_frames.py), "turned" [the
    segments whose <pos_s> points were turned to agree with the file's positions], "index" (F,),
    "orientation" (F, S, 4) x y z w (as in the file, normalised), "position" (F, S, 3)} over the
    frames of type "normal"."""
    mvnx = MvnxReader(path, MotionError)
    labels = [s["label"] for s in mvnx.segments]
    if not labels:
        raise MotionError(f"{path}: no <segments><segment label=...> entries")
    index, orient, pos, poses = [], [], [], []
    for frame in mvnx.frames():
        if frame.kind != "normal":
            pose = (frame.orientation(), frame.position())
            poses.insert(0, pose) if frame.kind == "npose" else poses.append(pose)
            continue
        o, p = frame.orientation(), frame.position()
        if o is None or p is None:
            raise MotionError(f"{path}: {frame.where} has no <orientation> or <position>: export the "
                              f"MVNX with segment data")
        index.append(frame.index)
        orient.append(o)
        pos.append(p)
    if not index:
        raise MotionError(f"{path}: no frame of type normal with segment data")
    q = np.array(orient, np.float32)
    unit, status = _quat.normalize(q)
    if status.any():
        f, s = (int(v) for v in np.argwhere(status != 0)[0])
        raise MotionError(f"{path}: frame index {index[f]}: segment {labels[s]}: orientation is zero or not finite")
    position = np.array(pos, np.float64)
    points, turned = points_in_segment_frames(labels, {s["label"]: s["points"] for s in mvnx.segments},
                                              mvnx.point_kind, poses, unit.astype(np.float64),
                                              position)
    return {"frame_rate": mvnx.frame_rate, "configuration": mvnx.configuration, "labels": labels,
            "points": points, "turned": turned, "index": np.array(index, np.int64), "orientation": unit,
            "position": position}


# LOA-1 joints an upper-body MVN recording has no sensors for: its legs do not move.
UPPER_BODY_NOT_CAPTURED = ("l_hip", "l_knee", "l_talocrural", "r_hip", "r_knee", "r_talocrural")


def _not_captured(configuration: str) -> Tuple[str, ...]:
    return UPPER_BODY_NOT_CAPTURED if configuration.lower().startswith("upperbody") else ()


def mvnx_not_captured(path) -> List[str]:
    """The LOA-1 joints the MVNX file did not capture (its header only): the legs of a
    configuration="UpperBody" recording, nothing for a full body."""
    return list(_not_captured(MvnxReader(os.fspath(path), MotionError).configuration))


def motion_from_mvnx(path, rig: str = "hanim/loa1", scale_to_subject: bool = True) -> Motion:
    """An MVNX file's own solved segments (MVN's orientation and position of every segment in
    every frame of type "normal") as a Motion on the H-Anim LOA-1 skeleton.

    Joint mapping (MVNX_JOINTS): each LOA-1 joint takes the world orientation of the Xsens
    segment it moves:

        humanoid_root, sacroiliac  Pelvis         (sacroiliac's local rotation is the identity)
        l_hip / r_hip              LeftUpperLeg / RightUpperLeg
        l_knee / r_knee            LeftLowerLeg / RightLowerLeg
        l_talocrural / r_talocrural  LeftFoot / RightFoot
        vl5                        T8    (LOA-1's one trunk segment l5 carries the shoulders, as T8
                                          does; L5, L3 and T12 have no LOA-1 joint and their bend
                                          is folded into vl5)
        vc4                        Neck
        skullbase                  Head
        l_shoulder / r_shoulder    LeftUpperArm / RightUpperArm  (LeftShoulder / RightShoulder,
                                          the clavicles, have no LOA-1 joint: the shoulder joint
                                          rides on the trunk)
        l_elbow / r_elbow          LeftForeArm / RightForeArm
        l_radiocarpal / r_radiocarpal  LeftHand / RightHand
        (LeftToe / RightToe)       none: only the foot's length and direction use the toe tip

    Frames: MVN's global frame is Z up, X forward (the way the subject faced at calibration),
    Y the subject's left. H-Anim is Y up, Z forward, X the figure's left, so p_H = (y, z, x) of
    p_X: a proper rotation c (a cyclic permutation of the axes, -120 degrees about (1, 1, 1)),
    orientations q_H = c q_X c*. Heading and horizontal place are kept as recorded (no reset).

    Rest alignment: an MVN orientation q_X maps the segment's own points to the world (<pos_b>,
    or <pos_s> turned into the frames the orientations describe where the file's own segment
    positions say so: mvnx_frames.py; MVN 4.2 arms), and with all orientations the identity MVN's
    model stands in the pose those frames are aligned in. LOA-1's rest pose has its own,
    slightly tilted segments. So each joint gets a fixed rest
    alignment a_j, the smallest rotation taking its LOA-1 rest segment direction (the joint
    frame's X, toward its child joint or end site) onto c times the MVN direction between the
    points of MVNX_JOINTS in the zero pose; the joint's world rotation is

        R_world(j) = c q_X(segment) c* a_j

    so every LOA-1 segment points exactly where MVN's segment points (Pelvis: a = identity). The
    calibration frames (npose/tpose) are not used: their poses are MVN's, not H-Anim's rest.

    Subject scaling (scale_to_subject): the rig is loaded with microcap.load_skeleton(height=...,
    segment_lengths=...): height = top of head (pTopOfHead) above the lowest point of the zero
    pose; segment lengths from the same point pairs: l_thigh, l_calf, l_talus (ankle -> toe tip
    pToe), l_upperarm, l_forearm, l_carpal (wrist -> pTopOfHand), the right ones, skull (C1 ->
    pTopOfHead), and the spine: LOA-1's l5 runs from L5/S1 to C4 and c4 from C4 to the skull
    while MVN's Neck runs from C7/T1 to C1, so l5 = |jL5S1 jT1C7| + 3/7 |jT1C7 jC1Head| and c4 =
    4/7 |jT1C7 jC1Head| (C4 sits 3 of the 7 cervical vertebrae above C7). Hip and shoulder
    widths have no length in the rig and follow the height. A pair whose points are missing
    keeps the height-scaled length (and, for the direction, a = identity).

    Root: the root translation puts the LOA-1 hip centres' midpoint on MVN's (Pelvis position +
    its rotation times the midpoint of jLeftHip and jRightHip); both floors are at height 0.

    Times: frame index / frameRate (MVN's "time" attribute is whole milliseconds). Positions of
    the Motion are LOA-1's forward kinematics, not MVN's: they differ where the two models'
    proportions differ (hip width, the trunk's joints), and wherever the file's own positions
    disagree with its orientations.

    Upper body (configuration="UpperBody"): the legs were not captured (mvnx_not_captured); their
    joints hold LOA-1's rest (local identity) under the captured pelvis.
    """
    path = os.fspath(path)
    data = read_segments(path)
    labels, pts = data["labels"], data["points"]
    needed = sorted({seg for _, seg, _ in MVNX_JOINTS} - set(labels))
    if needed:
        raise MotionError(f"{path}: the MVNX has no segment {', '.join(needed)} (it has {', '.join(labels)}): "
                          f"a full-body MVN model is needed for LOA-1")
    zero = zero_pose_points(pts)

    def vec(a, b):
        if a in zero and b in zero:
            v = zero[b] - zero[a]
            if np.linalg.norm(v) > 1e-6:
                return v
        return None

    height = None
    lengths: Dict[str, float] = {}
    if scale_to_subject:
        if "pTopOfHead" in zero:
            height = float(zero["pTopOfHead"][2] - min(v[2] for v in zero.values()))
        segment_of = {"l_hip": "l_thigh", "l_knee": "l_calf", "l_talocrural": "l_talus",
                      "r_hip": "r_thigh", "r_knee": "r_calf", "r_talocrural": "r_talus",
                      "l_shoulder": "l_upperarm", "l_elbow": "l_forearm", "l_radiocarpal": "l_carpal",
                      "r_shoulder": "r_upperarm", "r_elbow": "r_forearm", "r_radiocarpal": "r_carpal",
                      "skullbase": "skull"}
        for joint, _, pair in MVNX_JOINTS:
            if joint in segment_of and pair and vec(*pair) is not None:
                lengths[segment_of[joint]] = float(np.linalg.norm(vec(*pair)))
        trunk, neck = vec("jL5S1", "jT1C7"), vec("jT1C7", "jC1Head")
        if trunk is not None and neck is not None:
            lengths["l5"] = float(np.linalg.norm(trunk) + _CERVICAL_BELOW_C4 * np.linalg.norm(neck))
            lengths["c4"] = float((1.0 - _CERVICAL_BELOW_C4) * np.linalg.norm(neck))
    try:
        skeleton = load_skeleton(rig, height=height, segment_lengths=lengths)
    except ValueError as exc:
        raise MotionError(f"{path}: fitting the rig {rig} to the subject failed: {exc}") from None
    names = list(skeleton.joint_names)
    mapping = {joint: (seg, pair) for joint, seg, pair in MVNX_JOINTS}
    missing = [n for n in names if n not in mapping]
    if missing:
        raise MotionError(f"{path}: rig {rig} has joints with no MVN segment: {', '.join(missing)} "
                          f"(motion_from_mvnx maps LOA-1)")
    J = len(names)
    parents = np.asarray(skeleton.parents, np.int64)
    rest = np.asarray(skeleton.rest_positions, np.float64)
    frames = np.asarray(skeleton.joint_frames, np.float32)
    c = _XSENS_TO_HANIM
    c_conj = _quat.conjugate(c)
    q_x = data["orientation"]  # (F, S, 4)
    F = q_x.shape[0]

    world = np.empty((F, J, 4), np.float32)
    for j, name in enumerate(names):
        seg, pair = mapping[name]
        align = np.array([0, 0, 0, 1], np.float32)
        if pair is not None and vec(*pair) is not None:
            u = _quat.rotate(frames[j], np.array([1, 0, 0], np.float32)).astype(np.float64)
            d = _XSENS_TO_HANIM_MATRIX.astype(np.float64) @ vec(*pair)
            align = qmath.swing(u, d).astype(np.float32)
        s = labels.index(seg)
        q = _quat.multiply(_quat.multiply(np.broadcast_to(c, (F, 4)).copy(), q_x[:, s]),
                           np.broadcast_to(c_conj, (F, 4)).copy())
        world[:, j] = _quat.multiply(q, np.broadcast_to(align, (F, 4)).copy())
    world = _quat.make_continuous(world)
    local = np.empty_like(world)
    local[:, 0] = world[:, 0]
    held = _not_captured(data["configuration"])
    for j in range(1, J):
        if names[j] in held:
            local[:, j] = (0, 0, 0, 1)
            continue
        local[:, j] = _quat.multiply(_quat.conjugate(world[:, parents[j]]), world[:, j])

    # Root: the LOA-1 hip midpoint onto MVN's hip midpoint.
    pelvis = labels.index("Pelvis")
    hips = [pts["Pelvis"].get("jLeftHip"), pts["Pelvis"].get("jRightHip")]
    hip_mid_s = (hips[0] + hips[1]) / 2 if all(h is not None for h in hips) else np.zeros(3)
    mvn_mid = data["position"][:, pelvis] + _quat.rotate(
        q_x[:, pelvis], np.broadcast_to(hip_mid_s.astype(np.float32), (F, 3)).copy()).astype(np.float64)
    mvn_mid_h = mvn_mid @ _XSENS_TO_HANIM_MATRIX.T.astype(np.float64)
    rest_mid = (rest[names.index("l_hip")] + rest[names.index("r_hip")]) / 2
    offset = np.broadcast_to((rest_mid - rest[0]).astype(np.float32), (F, 3)).copy()
    root = mvn_mid_h - rest[0] - _quat.rotate(world[:, 0], offset).astype(np.float64)

    rate = data["frame_rate"]
    index = data["index"]
    times = index / rate if rate > 0 else np.arange(F, dtype=np.float64)
    return Motion.from_local(skeleton, times.astype(np.float64), local, root.astype(np.float32))
