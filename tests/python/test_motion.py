# SPDX-License-Identifier: GPL-3.0-or-later
"""microcap.motion: the Motion container, BVH and CSV output, and MVNX's own solved segments."""
import csv
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import microcap
from microcap import quat
from microcap.bvh import write_bvh
from microcap.importers.mvnx import MVNX_JOINTS, motion_from_mvnx
from microcap.motion import CSV_HEADER, Motion, MotionError, write_csv

AXES = {"Xrotation": (1, 0, 0), "Yrotation": (0, 1, 0), "Zrotation": (0, 0, 1)}


def random_motion(skeleton, frames=40, rate=30.0, seed=7):
    """Uniformly random (so large, any angle) local rotations and root displacements of ~1 m."""
    rng = np.random.default_rng(seed)
    J = skeleton.joint_count
    q = rng.normal(size=(frames, J, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    root = rng.uniform(-1, 1, size=(frames, 3)).astype(np.float32)
    times = np.arange(frames) / rate
    return Motion.from_local(skeleton, times, q, root)


def axis_rotation(axis, angle):
    angle = np.asarray(angle, np.float32)
    return quat.from_axis_angle(np.tile(np.float32(axis), angle.shape + (1,)), angle)


# ----------------------------------------------------------------------------------------------
# A small, independent BVH reader: channels applied in file order with microcap.quat, then FK.


def parse_bvh(path):
    tokens = open(path).read().split()
    assert tokens[0] == "HIERARCHY"
    names, parents, offsets, channels, ends = [], [], [], [], {}
    stack, i, last = [], 1, None
    while tokens[i] != "MOTION":
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append([])
            last = ("joint", len(names) - 1)
            i += 2
        elif t == "End":
            assert tokens[i + 1] == "Site"
            last = ("end", stack[-1])
            i += 2
        elif t == "{":
            stack.append(last[1] if last[0] == "joint" else None)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            v = np.array([float(x) for x in tokens[i + 1:i + 4]])
            if stack[-1] is None:
                ends[last[1]] = v
            else:
                offsets[stack[-1]] = v
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            channels[stack[-1]] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        else:
            raise AssertionError(f"unexpected token {t}")
    assert tokens[i + 1] == "Frames:" and tokens[i + 3] == "Frame" and tokens[i + 4] == "Time:"
    frames, frame_time = int(tokens[i + 2]), float(tokens[i + 5])
    values = np.array(tokens[i + 6:], np.float64)
    width = sum(len(c) for c in channels)
    assert values.size == frames * width
    return {"names": names, "parents": parents, "offsets": np.array(offsets), "channels": channels,
            "ends": ends, "frames": frames, "frame_time": frame_time,
            "motion": values.reshape(frames, width)}


def bvh_pose(bvh):
    """(local rotations (F, J, 4), world positions (F, J, 3)) from the file's channels:
    position channels are the root's place, rotations multiply in the order written."""
    F, J = bvh["frames"], len(bvh["names"])
    local = np.tile(np.float32([0, 0, 0, 1]), (F, J, 1))
    root_pos = np.zeros((F, 3))
    col = 0
    for j, chans in enumerate(bvh["channels"]):
        for c in chans:
            v = bvh["motion"][:, col]
            if c in AXES:
                local[:, j] = quat.multiply(local[:, j], axis_rotation(AXES[c], np.radians(v)))
            else:
                root_pos[:, "XYZ".index(c[0])] = v
            col += 1
    world_q = np.empty_like(local)
    world_p = np.empty((F, J, 3))
    for j, p in enumerate(bvh["parents"]):
        if p < 0:
            world_q[:, j] = local[:, j]
            world_p[:, j] = bvh["offsets"][j] + root_pos
        else:
            world_q[:, j] = quat.multiply(world_q[:, p], local[:, j])
            off = np.tile(bvh["offsets"][j].astype(np.float32), (F, 1))
            world_p[:, j] = world_p[:, p] + quat.rotate(world_q[:, p], off)
    return local, world_p


# ----------------------------------------------------------------------------------------------
# Motion


def test_from_local_fills_world_arrays(loa1):
    m = random_motion(loa1, frames=5)
    J = loa1.joint_count
    assert m.joint_names == list(loa1.joint_names) and m.frame_count == 5 and m.joint_count == J
    assert m.parents.dtype == np.int32 and m.parents[0] == -1
    assert m.times.dtype == np.float64
    for name, shape in (("rest_positions", (J, 3)), ("local_rotations", (5, J, 4)),
                        ("root_translations", (5, 3)), ("world_rotations", (5, J, 4)),
                        ("world_positions", (5, J, 3))):
        assert getattr(m, name).shape == shape and getattr(m, name).dtype == np.float32, name
    rot, pos = microcap.forward_kinematics(loa1, m.local_rotations, m.root_translations)
    np.testing.assert_allclose(m.world_positions, pos, atol=1e-6)
    np.testing.assert_allclose(m.world_positions[:, 0], loa1.rest_positions[0] + m.root_translations, atol=1e-6)
    # A child's world rotation is its parent's times its local one.
    knee, hip = loa1.index("l_knee"), loa1.index("l_hip")
    np.testing.assert_allclose(np.abs(np.sum(quat.multiply(m.world_rotations[:, hip], m.local_rotations[:, knee])
                                             * m.world_rotations[:, knee], axis=-1)), 1, atol=1e-5)
    assert [s[0] for s in m.sites] == list(loa1.site_names)
    assert m.sites[0][1] == loa1.index("skullbase")
    assert m.frame_rate == pytest.approx(30.0)


def test_from_local_without_root_translation(loa1):
    q = np.tile(np.float32([0, 0, 0, 1]), (2, loa1.joint_count, 1))
    m = Motion.from_local(loa1, [0.0, 0.1], q)
    np.testing.assert_allclose(m.world_positions[1], loa1.rest_positions, atol=1e-6)


@pytest.mark.parametrize("field,value,message", [
    ("local_rotations", lambda m: m.local_rotations[:, :-1],
     r"Motion.local_rotations: expected shape \(frames, joints, 4\) = \(3, 17, 4\), got \(3, 16, 4\)"),
    ("world_positions", lambda m: m.world_positions[:2],
     r"Motion.world_positions: expected shape .* = \(3, 17, 3\), got \(2, 17, 3\)"),
    ("root_translations", lambda m: m.root_translations[:, :2],
     r"Motion.root_translations: expected shape \(frames, 3\) = \(3, 3\), got \(3, 2\)"),
    ("rest_positions", lambda m: m.rest_positions[:5],
     r"Motion.rest_positions: expected shape \(joints, 3\) = \(17, 3\), got \(5, 3\)"),
    ("parents", lambda m: m.parents[:3], r"Motion.parents: expected shape \(joints,\) = \(17,\), got \(3,\)"),
    ("flags", lambda m: np.zeros(4, np.uint32), r"Motion.flags: expected shape \(frames,\) = \(3,\), got \(4,\)"),
    ("times", lambda m: np.zeros((3, 1)), r"Motion.times: expected 1 dimension"),
])
def test_validate_names_the_field_and_both_shapes(loa1, field, value, message):
    m = random_motion(loa1, frames=3)
    setattr(m, field, value(m))
    with pytest.raises(MotionError, match=message):
        m.validate()


def test_validate_refuses_nan_and_says_where(loa1):
    m = random_motion(loa1, frames=3)
    m.world_positions[1, 2, 0] = np.nan
    with pytest.raises(MotionError, match=r"Motion.world_positions: NaN at frame 1, joint 2 \(l_hip\)"):
        m.validate()
    m = random_motion(loa1, frames=3)
    m.times[2] = np.inf
    with pytest.raises(MotionError, match=r"Motion.times: infinite at frame 2"):
        m.validate()
    q = np.tile(np.float32([0, 0, 0, 1]), (2, loa1.joint_count, 1))
    q[1, 4, 3] = np.nan
    with pytest.raises(MotionError, match=r"local_rotations: NaN at frame 1, joint 4 \(l_talocrural\)"):
        Motion.from_local(loa1, [0.0, 0.1], q)


def test_validate_refuses_other_nonsense(loa1):
    m = random_motion(loa1, frames=3)
    m.times = np.array([0.0, 0.2, 0.1])
    with pytest.raises(MotionError, match="strictly increasing"):
        m.validate()
    m = random_motion(loa1, frames=3)
    m.local_rotations[0, 3] *= 1.1
    with pytest.raises(MotionError, match=r"unit quaternions.*frame 0, joint 3 \(l_knee\)"):
        m.validate()
    m = random_motion(loa1, frames=3)
    m.parents = m.parents.copy()
    m.parents[2] = 5
    with pytest.raises(MotionError, match=r"parents\[2\] \(l_hip\).*parents before children"):
        m.validate()
    m = random_motion(loa1, frames=3)
    m.joint_names[3] = "l_hip"
    with pytest.raises(MotionError, match="duplicate names l_hip"):
        m.validate()
    m = random_motion(loa1, frames=3)
    m.sites.append(("extra", 99, np.zeros(3)))
    with pytest.raises(MotionError, match=r"sites\[9\] \(extra\): expected a joint index"):
        m.validate()
    with pytest.raises(MotionError, match=r"Motion.local_rotations: expected shape .*\(2, 17, 4\), got \(2, 17, 3\)"):
        Motion.from_local(loa1, [0.0, 0.1], np.zeros((2, loa1.joint_count, 3), np.float32))


# ----------------------------------------------------------------------------------------------
# BVH


def test_bvh_text_structure(loa1, tmp_path):
    m = random_motion(loa1, frames=6, rate=60.0)
    path = tmp_path / "m.bvh"
    assert write_bvh(m, path) == 6
    text = path.read_text()
    lines = text.splitlines()
    assert lines[0] == "HIERARCHY" and lines[1] == "ROOT humanoid_root"
    assert lines[3].split() == ["OFFSET", "0.000000", "0.000000", "0.000000"]
    assert lines[4].split() == ["CHANNELS", "6", "Xposition", "Yposition", "Zposition",
                                "Zrotation", "Xrotation", "Yrotation"]
    joints = re.findall(r"^\s*JOINT (\S+)$", text, re.M)
    assert sorted(joints) == sorted(loa1.joint_names[1:])
    assert len(re.findall(r"CHANNELS 3 Zrotation Xrotation Yrotation$", text, re.M)) == loa1.joint_count - 1
    leaves = [n for j, n in enumerate(loa1.joint_names) if j not in set(loa1.parents.tolist())]
    assert len(re.findall(r"^\s*End Site$", text, re.M)) == len(leaves) == 5
    assert text.count("{") == text.count("}") == loa1.joint_count + len(leaves)
    motion_at = lines.index("MOTION")
    assert lines[motion_at + 1] == "Frames: 6"
    assert lines[motion_at + 2].startswith("Frame Time: ")
    assert float(lines[motion_at + 2].split()[2]) == pytest.approx(1 / 60, rel=1e-8)
    rows = lines[motion_at + 3:]
    assert len(rows) == 6 and all(len(r.split()) == 6 + 3 * (loa1.joint_count - 1) for r in rows)
    bvh = parse_bvh(path)
    rest = loa1.rest_positions
    for j, name in enumerate(bvh["names"]):
        k = loa1.index(name)
        p = loa1.parents[k]
        assert bvh["parents"][j] == (-1 if p < 0 else bvh["names"].index(loa1.joint_names[p]))
        if p >= 0:
            np.testing.assert_allclose(bvh["offsets"][j], rest[k] - rest[p], atol=1e-6)
    # End sites at the farthest site of each leaf: the skull vertex, forefoot tips, fingertips.
    sites = dict(zip(loa1.site_names, loa1.site_positions))
    for leaf, site in (("skullbase", "skull_vertex_tip"), ("l_talocrural", "l_forefoot_tip"),
                       ("r_radiocarpal", "r_carpal_distal_phalanx_3_tip")):
        j = bvh["names"].index(leaf)
        np.testing.assert_allclose(bvh["ends"][j], sites[site] - rest[loa1.index(leaf)], atol=1e-6)
    # The root's position channels are its absolute place.
    np.testing.assert_allclose(bvh["motion"][:, :3], m.world_positions[:, 0], atol=2e-6)


@pytest.mark.parametrize("length_scale", [1.0, 100.0])
def test_bvh_reread_positions_equal_world_positions(loa1, tmp_path, length_scale):
    m = random_motion(loa1, frames=60, seed=3)
    path = tmp_path / "m.bvh"
    write_bvh(m, path, length_scale=length_scale)
    bvh = parse_bvh(path)
    order = [loa1.index(n) for n in bvh["names"]]
    local, world = bvh_pose(bvh)
    err = np.abs(world / length_scale - m.world_positions[:, order]).max()
    assert err < 1e-4, f"re-read joint positions differ by {err} m"
    # Each joint's channels give back its local rotation (up to the sign of the quaternion).
    dots = np.abs(np.sum(local.astype(np.float64) * m.local_rotations[:, order], axis=-1))
    assert dots.min() > 1 - 1e-6
    assert bvh["frame_time"] == pytest.approx(1 / 30, rel=1e-8)


def test_bvh_euler_angles_are_the_generating_ones_and_continuous(loa1, tmp_path):
    """local = Rz(a) Rx(b) Ry(c) with a and c turning twice round: the file must hold a, b, c
    themselves (degrees), past +-180 without 360 degree jumps."""
    F, J = 200, loa1.joint_count
    t = np.linspace(0, 1, F)
    a = np.radians(-170 + 900 * t)       # -170 .. 730 degrees
    b = np.radians(70 * np.sin(5 * t))   # within +-70: away from gimbal lock
    c = np.radians(160 - 800 * t)        # 160 .. -640 degrees
    q = quat.multiply(quat.multiply(axis_rotation((0, 0, 1), a), axis_rotation((1, 0, 0), b)),
                      axis_rotation((0, 1, 0), c))
    local = np.tile(np.float32([0, 0, 0, 1]), (F, J, 1))
    knee = loa1.index("l_knee")
    local[:, knee] = q
    local[:, 0] = q
    m = Motion.from_local(loa1, t, local)
    path = tmp_path / "m.bvh"
    write_bvh(m, path, frame_time=t[1] - t[0])
    bvh = parse_bvh(path)
    j = bvh["names"].index("l_knee")
    col = 6 + 3 * (j - 1)
    for k, angles in ((0, bvh["motion"][:, 3:6]), (knee, bvh["motion"][:, col:col + 3])):
        np.testing.assert_allclose(angles, np.degrees(np.stack([a, b, c], -1)), atol=2e-3)
    # On random smooth motion (small steps), no channel jumps by more than the step allows.
    rng = np.random.default_rng(5)
    axis = rng.normal(size=(F, J, 3)).astype(np.float32)
    steps = quat.from_axis_angle(axis / np.linalg.norm(axis, axis=-1, keepdims=True),
                                 np.full((F, J), np.radians(2.0), np.float32))
    walk = np.empty_like(steps)
    walk[0] = steps[0]
    for f in range(1, F):
        walk[f] = quat.multiply(walk[f - 1], steps[f])
    m = Motion.from_local(loa1, np.arange(F) / 30.0, walk)
    write_bvh(m, path)
    angles = parse_bvh(path)["motion"][:, 3:]
    jumps = np.abs(np.diff(angles, axis=0))
    assert np.percentile(jumps, 99.9) < 45, "Euler channels jump"
    assert not (np.abs(jumps - 360) < 30).any()


def test_bvh_refuses_non_uniform_times_and_reports_progress(loa1, tmp_path):
    m = random_motion(loa1, frames=10)
    m.times[5] += 0.01
    with pytest.raises(MotionError, match=r"not uniform: frame 4 -> 5.*resample"):
        write_bvh(m, tmp_path / "m.bvh")
    m = random_motion(loa1, frames=5000)
    calls = []
    write_bvh(m, tmp_path / "m.bvh", progress=lambda done, total: calls.append((done, total)))
    assert len(calls) >= 4 and calls[-1] == (5000, 5000)
    assert all(b[0] >= a[0] for a, b in zip(calls, calls[1:])) and {t for _, t in calls} == {5000}
    with pytest.raises(MotionError, match="no frames"):
        write_bvh(Motion.from_local(loa1, np.zeros(0), np.zeros((0, loa1.joint_count, 4))), tmp_path / "e.bvh")


def test_bvh_single_frame_gets_a_frame_time(loa1, tmp_path):
    m = random_motion(loa1, frames=1)
    write_bvh(m, tmp_path / "one.bvh", frame_time=0.01)
    assert parse_bvh(tmp_path / "one.bvh")["frame_time"] == pytest.approx(0.01)


def test_project_bvh_reader_agrees(loa1, tmp_path):
    """microcap.bvh's own BVH reader (the simulator's input) reads our file back too."""
    from microcap.bvh import read_bvh
    m = random_motion(loa1, frames=8)
    write_bvh(m, tmp_path / "m.bvh")
    bvh = read_bvh(str(tmp_path / "m.bvh"))
    order = [loa1.index(n) for n in bvh.joints]
    dots = np.abs(np.sum(bvh.local_rotations() * m.local_rotations[:, order], axis=-1))
    assert dots.min() > 1 - 1e-5


# ----------------------------------------------------------------------------------------------
# CSV


def test_csv_header_and_values(loa1, tmp_path):
    m = random_motion(loa1, frames=4)
    path = tmp_path / "m.csv"
    assert write_csv(m, path) == 4 * loa1.joint_count
    with open(path, newline="") as f:
        assert f.readline() == "frame,time_s,joint,qw,qx,qy,qz,px,py,pz\n"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == CSV_HEADER
    assert len(rows) == 4 * loa1.joint_count
    for r in rows:
        f, j = int(r["frame"]), loa1.index(r["joint"])
        assert float(r["time_s"]) == pytest.approx(m.times[f], abs=1e-6)
        q = [float(r[k]) for k in ("qx", "qy", "qz", "qw")]
        np.testing.assert_allclose(q, m.world_rotations[f, j], atol=1e-7)
        np.testing.assert_allclose([float(r[k]) for k in ("px", "py", "pz")], m.world_positions[f, j], atol=1e-7)
    assert rows[loa1.joint_count]["frame"] == "1" and rows[loa1.joint_count]["joint"] == "humanoid_root"


# ----------------------------------------------------------------------------------------------
# MVNX


def mvnx_reference(path):
    """The fixture's segments, read here independently: labels, points, and per normal frame
    the orientations (w x y z as in the file) and positions (MVN's Z-up frame)."""
    root = ET.parse(path).getroot()
    ns = root.tag[:root.tag.index("}") + 1]
    sub = root.find(ns + "subject")
    labels = [s.get("label") for s in sub.iterfind(f"{ns}segments/{ns}segment")]
    points = {s.get("label"): {p.get("label"): np.array(p.find(ns + "pos_s").text.split(), float)
                               for p in s.iterfind(f"{ns}points/{ns}point")}
              for s in sub.iterfind(f"{ns}segments/{ns}segment")}
    q, p = [], []
    for fr in sub.iterfind(f"{ns}frames/{ns}frame"):
        if fr.get("type") == "normal":
            q.append(np.array(fr.find(ns + "orientation").text.split(), float).reshape(-1, 4))
            p.append(np.array(fr.find(ns + "position").text.split(), float).reshape(-1, 3))
    return labels, points, np.array(q), np.array(p)


def z_up_to_hanim(v):
    """MVN (X forward, Y left, Z up) -> H-Anim (X left, Y up, Z forward)."""
    v = np.asarray(v)
    return np.stack([v[..., 1], v[..., 2], v[..., 0]], -1)


def wxyz_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_mvnx_motion_is_plausible(meri, tmp_path):
    m = motion_from_mvnx(meri)
    assert m.joint_names == list(microcap.load_skeleton().joint_names)
    assert m.frame_count == 4
    np.testing.assert_allclose(m.times, np.arange(4) / 240.0)
    idx = {n: j for j, n in enumerate(m.joint_names)}
    pos = m.world_positions
    assert (pos[:, idx["skullbase"], 1] > pos[:, idx["vc4"], 1]).all()
    assert (pos[:, idx["vc4"], 1] > pos[:, idx["humanoid_root"], 1] + 0.4).all()
    lowest = np.argmin(pos[:, :, 1], axis=1)
    assert set(lowest.tolist()) <= {idx["l_talocrural"], idx["r_talocrural"]}
    assert (pos[:, [idx["l_talocrural"], idx["r_talocrural"]], 1] < 0.15).all()
    # The figure's left (+X) is MVN's left (+Y): left hip left of right hip, in MVN's heading.
    assert (pos[:, idx["l_hip"], 0] > pos[:, idx["r_hip"], 0]).all()
    for j in range(1, m.joint_count):
        bone = np.linalg.norm(pos[:, j] - pos[:, m.parents[j]], axis=-1)
        rest = np.linalg.norm(m.rest_positions[j] - m.rest_positions[m.parents[j]])
        assert (bone > 0.03).all(), m.joint_names[j]
        np.testing.assert_allclose(bone, rest, atol=1e-5)  # rigid bones
    write_bvh(m, tmp_path / "meri.bvh")
    assert parse_bvh(tmp_path / "meri.bvh")["frame_time"] == pytest.approx(1 / 240, rel=1e-6)


def test_mvnx_lengths_directions_and_places_follow_the_file(meri):
    m = motion_from_mvnx(meri)
    labels, points, q, p = mvnx_reference(meri)
    idx = {n: j for j, n in enumerate(m.joint_names)}
    pos = m.world_positions.astype(np.float64)
    # Segment lengths from the file's points.
    for joint, child, seg, point in (("l_hip", "l_knee", "LeftUpperLeg", "jLeftKnee"),
                                     ("r_knee", "r_talocrural", "RightLowerLeg", "jRightAnkle"),
                                     ("l_shoulder", "l_elbow", "LeftUpperArm", "jLeftElbow"),
                                     ("r_elbow", "r_radiocarpal", "RightForeArm", "jRightWrist")):
        bone = np.linalg.norm(m.rest_positions[idx[child]] - m.rest_positions[idx[joint]])
        assert bone == pytest.approx(np.linalg.norm(points[seg][point]), abs=1e-4), joint
    # The legs close in the fixture: LOA-1's thighs and calves point exactly along MVN's, and the
    # knees and ankles sit where MVN has them (up to the models' different hip widths).
    for joint, child, seg, start, end in (("l_hip", "l_knee", "LeftUpperLeg", "LeftUpperLeg", "LeftLowerLeg"),
                                          ("r_hip", "r_knee", "RightUpperLeg", "RightUpperLeg", "RightLowerLeg"),
                                          ("l_knee", "l_talocrural", "LeftLowerLeg", "LeftLowerLeg", "LeftFoot"),
                                          ("r_knee", "r_talocrural", "RightLowerLeg", "RightLowerLeg", "RightFoot")):
        ours = pos[:, idx[child]] - pos[:, idx[joint]]
        theirs = z_up_to_hanim(p[:, labels.index(end)] - p[:, labels.index(start)])
        cos = np.sum(ours * theirs, -1) / np.linalg.norm(ours, axis=-1) / np.linalg.norm(theirs, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.3, joint
        gap = np.linalg.norm(pos[:, idx[child]] - z_up_to_hanim(p[:, labels.index(end)]), axis=-1)
        assert gap.max() < 0.03, (child, gap)
    # The hip centres' midpoint is MVN's pelvis origin (pHipOrigin, between its hip points).
    mid = (pos[:, idx["l_hip"]] + pos[:, idx["r_hip"]]) / 2
    assert np.linalg.norm(mid - z_up_to_hanim(p[:, labels.index("Pelvis")]), axis=-1).max() < 1e-3
    # Where the file's orientations and positions agree (neck, legs), a segment points where
    # its MVN orientation turns the file's segment points as written. (The arms' <pos_s> do not
    # agree: they follow the positions, test_mvnx_versions.py.)
    for joint, child, seg, vec in (("l_knee", "l_talocrural", "LeftLowerLeg", points["LeftLowerLeg"]["jLeftAnkle"]),
                                   ("vc4", "skullbase", "Neck", points["Neck"]["jC1Head"])):
        s = labels.index(seg)
        for f in range(m.frame_count):
            theirs = z_up_to_hanim(wxyz_matrix(q[f, s]) @ vec)
            ours = pos[f, idx[child]] - pos[f, idx[joint]]
            cos = ours @ theirs / np.linalg.norm(ours) / np.linalg.norm(theirs)
            assert np.degrees(np.arccos(min(1.0, cos))) < 0.3, (joint, f)
    # The mapping covers every LOA-1 joint, each with a segment the file has.
    assert {j for j, _, _ in MVNX_JOINTS} == set(m.joint_names)
    assert {s for _, s, _ in MVNX_JOINTS} <= set(labels)


def test_mvnx_errors(tmp_path):
    bad = tmp_path / "bad.mvnx"
    bad.write_text("<notmvnx/>")
    with pytest.raises(MotionError, match="not <mvnx>"):
        motion_from_mvnx(bad)
    bad.write_text("<mvnx><subject")
    with pytest.raises(MotionError, match="not well-formed"):
        motion_from_mvnx(bad)
    with pytest.raises(MotionError, match="no such file"):
        motion_from_mvnx(tmp_path / "missing.mvnx")
    bad.write_text('<mvnx xmlns="http://www.xsens.com/mvn/mvnx"><subject frameRate="60"><segments>'
                   '<segment label="Pelvis"><points><point label="pHipOrigin"><pos_s>0 0 0</pos_s>'
                   '</point></points></segment></segments><frames><frame index="0" type="normal">'
                   '<orientation>1 0 0 0</orientation><position>0 0 1</position></frame></frames>'
                   '</subject></mvnx>')
    with pytest.raises(MotionError, match="no segment .*LeftFoot"):
        motion_from_mvnx(bad)
