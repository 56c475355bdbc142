# SPDX-License-Identifier: GPL-3.0-or-later
"""VMC in: OSC 1.0 bundles (built here byte for byte, by the simulator's performer and by
Debian's liblo as a real peer) received as a pose source and mapped onto LOA-1."""
import shutil
import socket
import struct
import subprocess
import time

import numpy as np
import pytest

import microcap
from microcap import pose_source, qmath, vmc_performer

SACROILIAC = "sacroiliac"  # the Unity humanoid has no bone of its own for it (vmc_performer)


def osc_str(s):
    raw = s.encode() + b"\0"
    return raw + b"\0" * (-len(raw) % 4)


def bone_message(name, p, q):
    return osc_str("/VMC/Ext/Bone/Pos") + osc_str(",sfffffff") + osc_str(name) + struct.pack(">7f", *p, *q)


def bundle(*elements):
    return b"#bundle\0" + struct.pack(">Q", 1) + b"".join(struct.pack(">i", len(e)) + e for e in elements)


@pytest.fixture(scope="module")
def performance():
    """A second of the built-in performance (walking: every joint moving), 30 frames."""
    motion = microcap.performance.performance_motion(rate_hz=30.0)
    pick = slice(int(8.0 * 30), int(9.0 * 30))
    return motion.world_rotations[pick], motion.root_translations[pick]


def check_worlds(skeleton, motion, world_truth, root_truth, tolerance_deg):
    names = list(skeleton.joint_names)
    worst = {}
    for j, name in enumerate(names):
        if name == SACROILIAC:
            continue
        worst[name] = float(np.degrees(qmath.angle(motion.world_rotations[:, j], world_truth[:, j])).max())
    assert max(worst.values()) < tolerance_deg, worst
    assert np.abs(motion.root_translations - root_truth).max() < 1e-4


def test_a_hand_built_bundle_decodes_to_bones_in_hanim_axes():
    d = microcap.Decoder("vmc")
    s = np.sin(np.radians(15.0))
    got = d.feed(bundle(bone_message("LeftLowerArm", (0.3, 1.2, 0.1), (0.0, s, 0.0, np.cos(np.radians(15.0)))),
                        osc_str("/VMC/Ext/Blend/Apply") + osc_str(",")))
    names = pose_source.pose_skeleton("vmc")["bones"]
    assert [names[i & 0xFF] for i in got["sensor_id"]] == ["LeftLowerArm"]
    assert got["fields"][0] & pose_source.SAMPLE_POSE and got["fields"][0] & pose_source.SAMPLE_POSITION
    np.testing.assert_allclose(got["position"][0], (-0.3, 1.2, 0.1), atol=1e-6)  # X mirrored
    np.testing.assert_allclose(got["orientation"][0], (0.0, -s, 0.0, np.cos(np.radians(15.0))), atol=1e-6)
    assert d.stats["other_messages"] == 1
    d.feed(bone_message("Head", (0, 0, 0), (0, 0, 0, 1))[:-4])
    assert d.stats["dropped"]["malformed"] == 1
    assert "truncated" in d.stats["last_problem"]


def test_the_performer_round_trips_through_the_decoder_and_the_mapping(loa1, performance):
    world, root = performance
    humanoid = vmc_performer.Humanoid(loa1)
    decoder = microcap.Decoder("vmc")
    parts = [decoder.feed(humanoid.bundle(w, r, time_s=i / 30.0)) for i, (w, r) in enumerate(zip(world, root))]
    samples = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    motion = pose_source.pose_motion(loa1, "vmc", samples)
    assert motion.frame_count == len(world)
    np.testing.assert_allclose(np.diff(motion.times), 1 / 30.0, atol=1e-5)
    check_worlds(loa1, motion, world, root, 0.05)


def test_a_sensor_protocol_is_not_a_pose_source(loa1):
    assert not pose_source.is_pose_protocol("slimevr") and pose_source.is_pose_protocol("vmc")
    with pytest.raises(ValueError, match="not a pose source"):
        microcap.pose_source.PoseMapper(loa1, "microcap")
    with pytest.raises(ValueError, match=r"rotations: expected shape \(F, 56, 4\), got \(2, 3, 4\)"):
        microcap.pose_source.PoseMapper(loa1, "vmc").map(np.zeros((2, 3, 4), np.float32))


def _receive(source, frames, timeout=10.0):
    """Drains `source` until `frames` packets' bones came (or the timeout)."""
    parts, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        source.wait(0.1)
        part = source.drain()
        if len(part["sensor_id"]):
            parts.append(part)
            if len(np.unique(np.concatenate([p["counter"] for p in parts]))) >= frames:
                break
    assert parts, "nothing arrived from the peer"
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def test_liblo_sends_a_known_pose_that_the_receiver_poses(loa1, performance):
    liblo = pytest.importorskip("liblo", reason="python3-liblo (Debian) is not installed: no real OSC peer")
    world, root = performance
    humanoid = vmc_performer.Humanoid(loa1)
    frames = 5
    with microcap.Source("udp://127.0.0.1:0?protocol=vmc") as source:
        target = liblo.Address("127.0.0.1", source.local_port, liblo.UDP)
        for i in range(frames):
            b = liblo.Bundle()
            for name, p, q in humanoid.bones(world[i * 5], root[i * 5]):
                b.add(liblo.Message("/VMC/Ext/Bone/Pos", name, *[("f", float(v)) for v in (*p, *q)]))
            b.add(liblo.Message("/VMC/Ext/T", ("f", i * 0.1)))
            liblo.send(target, b)
            time.sleep(0.01)
        samples = _receive(source, frames)
        status = source.status()
    assert sum(status["decode"]["dropped"].values()) == 0, status["decode"]
    motion = pose_source.pose_motion(loa1, "vmc", samples)
    assert motion.frame_count == frames
    # H-Anim LOA-1 locals against the pose sent (the pelvis's turn goes into the thighs: compare
    # locals of every joint whose parent chain the Unity humanoid has as LOA-1 does).
    truth = microcap.quat.multiply(microcap.quat.conjugate(world[::5][:frames][:, loa1.parents[1:]]),
                                   world[::5][:frames][:, 1:])
    names = list(loa1.joint_names)[1:]
    for k, name in enumerate(names):
        parent = list(loa1.joint_names)[loa1.parents[k + 1]]
        if SACROILIAC in (name, parent):
            continue
        err = np.degrees(qmath.angle(motion.local_rotations[:, k + 1], truth[:, k])).max()
        assert err < 0.05, (name, err)
    check_worlds(loa1, motion, world[::5][:frames], root[::5][:frames], 0.05)


def test_oscsend_one_bone(loa1):
    oscsend = shutil.which("oscsend")
    if oscsend is None:
        pytest.skip("oscsend (Debian liblo-tools) is not installed: no real OSC peer")
    half = np.radians(20.0)
    with microcap.Source("udp://127.0.0.1:0?protocol=vmc") as source:
        # Unity: the head turned 40 degrees about its up axis (left-handed: toward the avatar's right).
        subprocess.run([oscsend, "127.0.0.1", str(source.local_port), "/VMC/Ext/Bone/Pos", "sfffffff",
                        "Head", "0", "0", "0", "0", repr(float(np.sin(half))), "0", repr(float(np.cos(half)))],
                       check=True, timeout=10)
        samples = _receive(source, 1)
    solver = pose_source.PoseLiveSolver(loa1, "vmc")
    pose = solver.solve(samples["sensor_id"], samples["orientation"], np.ones(len(samples["sensor_id"]), bool),
                        samples["fields"], samples["position"])
    head = list(loa1.joint_names).index("skullbase")
    # Mirrored into H-Anim's right-handed frame: -40 degrees about +Y (toward the figure's right, -X).
    want = np.array([0.0, -np.sin(half), 0.0, np.cos(half)])
    assert np.degrees(qmath.angle(pose.local_rotations[head], want)) < 0.05


def test_vmc_out_is_read_by_liblo_as_the_pose_sent(loa1, performance):
    """VmcOut (a live session's --vmc-out) sends a solved pose; liblo's server parses the bundle
    and what it got, mapped onto LOA-1 again, is the pose within 0.01 degrees."""
    liblo = pytest.importorskip("liblo", reason="python3-liblo (Debian) is not installed: no real OSC peer")
    world, root = performance
    server = liblo.Server()  # a free port of its choosing
    got = {}
    server.add_method("/VMC/Ext/Bone/Pos", "sfffffff", lambda path, args: got.__setitem__(args[0], args[1:]))
    server.add_method("/VMC/Ext/Root/Pos", "sfffffff", lambda path, args: got.__setitem__("<root>", args[1:]))
    out = vmc_performer.VmcOut(loa1, f"udp://127.0.0.1:{server.port}")
    try:
        assert out.send(world[7], root[7], time_s=0.5)
        deadline = time.monotonic() + 5.0
        while len(got) < len(vmc_performer.HUMANOID) + 1 and time.monotonic() < deadline:
            server.recv(50)
    finally:
        out.close()
        server.free()
    assert {"Hips", "LeftHand", "Head", "<root>"} <= set(got), sorted(got)
    names = pose_source.pose_skeleton("vmc")["bones"]
    rotations = np.tile(np.float32([0, 0, 0, 1]), (1, len(names), 1))
    positions = np.zeros((1, len(names), 3), np.float32)
    for name, values in got.items():
        b = names.index("Root") if name == "<root>" else names.index(name)
        x, y, z, qx, qy, qz, qw = values
        positions[0, b] = (-x, y, z)                      # Unity's left-handed frame, mirrored
        rotations[0, b] = qmath.normalize(np.array([qx, -qy, -qz, qw]))
    local, translation = microcap.pose_source.PoseMapper(loa1, "vmc").map(rotations, positions)
    received, _ = microcap.forward_kinematics(loa1, local[0], translation[0])
    for j, name in enumerate(loa1.joint_names):
        if name != SACROILIAC:
            assert np.degrees(qmath.angle(received[j], world[7][j])) < 0.01, name
    np.testing.assert_allclose(translation[0], root[7], atol=1e-5)
