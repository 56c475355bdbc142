# SPDX-License-Identifier: GPL-3.0-or-later
"""MVNX in the versions people have (issue 15 item 1): the shared fixture (MVN 4.2, format 3,
<pos_s>) follows its own segment positions on every segment; a format-4 file (MVN 2019, <pos_b>)
and an upper-body one, both built here from the fixture's structure in a temporary folder, solve
as the original does, the upper body's legs reported as not captured."""
import os
import xml.etree.ElementTree as ET

import numpy as np

from microcap.convert import ConvertOptions, convert
from microcap.importers import import_mvnx
from microcap.importers.mvnx import UPPER_BODY_NOT_CAPTURED, motion_from_mvnx, mvnx_not_captured, read_segments

NS = "http://www.xsens.com/mvn/mvnx"
Q = "{" + NS + "}"
LEGS = ("RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe", "LeftUpperLeg", "LeftLowerLeg",
        "LeftFoot", "LeftToe")


def values(el):
    return np.array(el.text.split(), float)


def rotate_wxyz(q, v):
    w, u = q[0], np.asarray(q[1:])
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def links(root):
    """(segment, child, joint point) from the file's own <joints>: connector1 is the segment
    the joint point belongs to, connector2 the child whose origin it is."""
    labels = [s.get("label") for s in root.iter(Q + "segment")]
    out = []
    for joint in root.iter(Q + "joint"):
        a, p = joint.find(Q + "connector1").text.split("/")
        b, _ = joint.find(Q + "connector2").text.split("/")
        out.append((labels.index(a), labels.index(b), p))
    return labels, out


def write(root, path):
    ET.register_namespace("", NS)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return str(path)


def version4(meri, path, upper_body=False):
    """The fixture as MVN 2019 writes it: <mvnx version="4">, <mvn version="2019.0.0">, every
    point as <pos_b> (in the frame the orientations describe: the npose frame's orientation q0,
    whose positions are the zero pose, taken off the zero-pose point, p_b = q0* p_s). With
    upper_body: configuration="UpperBody", the legs' segments held at the first normal frame's
    values and their sensors left out, as an upper-body suit records."""
    root = ET.parse(meri).getroot()
    root.set("version", "4")
    root.find(Q + "mvn").set("version", "2019.0.0")
    subject = root.find(Q + "subject")
    frames = list(subject.iter(Q + "frame"))
    npose = next(f for f in frames if f.get("type") == "npose")
    q0 = values(npose.find(Q + "orientation")).reshape(-1, 4)
    for s, segment in enumerate(subject.iter(Q + "segment")):
        for point in segment.iter(Q + "point"):
            pos = point.find(Q + "pos_s")
            pos.tag = Q + "pos_b"
            conj = q0[s] * [1, -1, -1, -1]
            pos.text = " ".join(f"{v:.6f}" for v in rotate_wxyz(conj, values(pos)))
    if upper_body:
        subject.set("configuration", "UpperBody")
        labels = [s.get("label") for s in subject.iter(Q + "segment")]
        sensors = subject.find(Q + "sensors")
        n = len(sensors)
        kept = [i for i, s in enumerate(sensors) if s.get("label") not in LEGS]
        for s in [s for s in sensors if s.get("label") in LEGS]:
            sensors.remove(s)
        first = next(f for f in frames if f.get("type") == "normal")
        legs = [labels.index(s) for s in LEGS]
        for f in frames:
            for el in f:
                tag = el.tag[len(Q):]
                v = values(el)
                if tag.startswith("sensor"):
                    rows = v.reshape(n, -1)[kept]
                    el.text = " ".join(f"{x:.6f}" for x in rows.ravel())
                elif tag in ("orientation", "position") and f.get("type") == "normal":
                    rows = v.reshape(len(labels), -1)
                    rows[legs] = values(first.find(el.tag)).reshape(len(labels), -1)[legs]
                    el.text = " ".join(f"{x:.6f}" for x in rows.ravel())
    return write(root, path)


def test_every_segment_of_the_fixture_follows_the_files_positions(meri):
    """The file's segment positions are what MVN shows. Each joint of the file (from its own
    <joints>): the segment's orientation applied to the joint point, from the points as read,
    points where the child segment's position is, within 1 degree, arms included."""
    root = ET.parse(meri).getroot()
    labels, joints = links(root)
    data = read_segments(meri)
    assert data["labels"] == labels
    worst = {}
    for s, c, p in joints:
        for f in range(len(data["index"])):
            q = data["orientation"][f, s].astype(np.float64)
            ours = rotate_wxyz(q[[3, 0, 1, 2]], data["points"][labels[s]][p])
            theirs = data["position"][f, c] - data["position"][f, s]
            cos = ours @ theirs / np.linalg.norm(ours) / np.linalg.norm(theirs)
            worst[(labels[s], labels[c])] = max(worst.get((labels[s], labels[c]), 0.0),
                                                float(np.degrees(np.arccos(min(1.0, cos)))))
    assert len(worst) == 22
    assert max(worst.values()) < 1.0, {k: round(v, 2) for k, v in worst.items() if v > 1.0}
    # The points as written (pos_s) disagree by 90 degrees at the arms: the fault the reader corrects.
    assert set(data["turned"]) == {"RightUpperArm", "RightForeArm", "RightHand", "LeftUpperArm",
                                   "LeftForeArm", "LeftHand"}
    print(f"\nMeri-020: worst bone direction against the file's positions {max(worst.values()):.3f} deg "
          f"over {len(worst)} joints")


def test_loa1_bones_follow_the_files_positions(meri):
    """The solved LOA-1 motion: every bone with an MVN segment between two segment origins
    (thighs, calves, upper arms, forearms, neck) points where MVN's positions do, within 1 degree."""
    m = motion_from_mvnx(meri)
    labels, _ = links(ET.parse(meri).getroot())
    p = read_segments(meri)["position"]
    idx = {n: j for j, n in enumerate(m.joint_names)}
    pos = m.world_positions.astype(np.float64)
    for joint, child, start, end in (("l_hip", "l_knee", "LeftUpperLeg", "LeftLowerLeg"),
                                     ("r_knee", "r_talocrural", "RightLowerLeg", "RightFoot"),
                                     ("l_shoulder", "l_elbow", "LeftUpperArm", "LeftForeArm"),
                                     ("r_shoulder", "r_elbow", "RightUpperArm", "RightForeArm"),
                                     ("l_elbow", "l_radiocarpal", "LeftForeArm", "LeftHand"),
                                     ("r_elbow", "r_radiocarpal", "RightForeArm", "RightHand"),
                                     ("vc4", "skullbase", "Neck", "Head")):
        ours = pos[:, idx[child]] - pos[:, idx[joint]]
        d = p[:, labels.index(end)] - p[:, labels.index(start)]
        theirs = np.stack([d[:, 1], d[:, 2], d[:, 0]], -1)  # MVN Z-up -> H-Anim
        cos = np.sum(ours * theirs, -1) / np.linalg.norm(ours, axis=-1) / np.linalg.norm(theirs, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1.0, joint


def test_version4_pos_b_solves_as_the_original(meri, tmp_path):
    v4 = version4(meri, tmp_path / "meri-2019.mvnx")
    data = read_segments(v4)
    assert data["turned"] == []  # <pos_b> is already in the orientations' frames
    original, again = motion_from_mvnx(meri), motion_from_mvnx(v4)
    np.testing.assert_allclose(again.world_positions, original.world_positions, atol=2e-5)
    dots = np.abs(np.sum(again.world_rotations.astype(np.float64) * original.world_rotations, -1))
    assert np.degrees(2 * np.arccos(np.clip(dots, 0, 1))).max() < 0.2  # points written to 1 um
    assert mvnx_not_captured(v4) == []
    # The sensors path and convert read it too.
    summary = import_mvnx(v4, str(tmp_path / "v4.mctake"))
    assert len(summary["sensors"]) == 17
    result = convert(v4, str(tmp_path / "v4.bvh"))
    assert result.not_captured == [] and os.path.getsize(tmp_path / "v4.bvh") > 1000


def test_upper_body_solves_its_upper_body_and_reports_the_legs(meri, tmp_path):
    upper = version4(meri, tmp_path / "upper.mvnx", upper_body=True)
    assert mvnx_not_captured(upper) == list(UPPER_BODY_NOT_CAPTURED)
    original, m = motion_from_mvnx(meri), motion_from_mvnx(upper)
    legs = [j for j, n in enumerate(m.joint_names) if n in UPPER_BODY_NOT_CAPTURED]
    body = [j for j in range(m.joint_count) if j not in legs]
    np.testing.assert_allclose(m.world_positions[:, body], original.world_positions[:, body], atol=2e-5)
    np.testing.assert_allclose(np.abs(m.local_rotations[:, legs, 3]), 1.0, atol=1e-6)  # held at rest
    result = convert(upper, str(tmp_path / "upper.bvh"))
    assert result.not_captured == list(UPPER_BODY_NOT_CAPTURED)
    assert any("not captured" in w and "UpperBody" in w for w in result.warnings), result.warnings
    # Its raw sensors: 11, none on the legs (9 on LOA-1 segments: the clavicles have none); the
    # solve holds the legs and says so, no error.
    assert len(import_mvnx(upper, str(tmp_path / "upper.mctake"))["sensors"]) == 11
    sensors = convert(upper, None, ConvertOptions(source="sensors", calibrate="npose"))
    assert len(sensors.calibration.sensors) == 9
    assert sensors.not_captured == list(UPPER_BODY_NOT_CAPTURED)
    assert np.all(np.isfinite(sensors.motion.world_positions))
