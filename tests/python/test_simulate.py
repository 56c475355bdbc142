# SPDX-License-Identifier: GPL-3.0-or-later
"""The simulator on the real CMU capture: what it sends decodes back to the motion it was given,
its faults are what was asked, and a Source survives them."""
import csv
import json
import math
import os
import socket
import struct
import time

import numpy as np
import pytest

import microcap
from microcap import cli, encoders, quat
from microcap.bvh import BvhError, read_bvh
from microcap.simulate import DEFAULT_SENSORS, SimulationError, SimulationOptions, run, simulate


def angle_between(a, b):
    d = quat.multiply(quat.conjugate(a), b)
    return 2 * np.arctan2(np.linalg.norm(d[..., :3], axis=-1), np.abs(d[..., 3]))


def decoded_readings(path, sensors):
    s = microcap.decode("microcap", path)
    return s["orientation"].reshape(-1, sensors, 4), s["counter"].reshape(-1, sensors)


def test_reads_the_cmu_hierarchy(cmu_motion):
    bvh = read_bvh(cmu_motion)
    assert len(bvh.joints) == 31 and bvh.joints[0] == "Hips" and bvh.motion.shape == (994, 96)
    assert bvh.parents[bvh.joints.index("LeftKnee")] == bvh.joints.index("LeftHip")


def test_readings_compose_back_to_the_motion(cmu_motion, tmp_path):
    out = tmp_path / "sim.bin"
    summary = run(cmu_motion, f"file://{out}", SimulationOptions(rate_hz=100, heading_deg=37, seed=1),
                  realtime=False)
    truth = np.load(summary["truth"])
    readings, counters = decoded_readings(str(out), len(truth["sensor_ids"]))
    assert readings.shape[0] == len(truth["time_s"]) == summary["frames_sent"]
    # docs/conventions.md: q_HB = q_HW q_WS q_SB.
    q_hw = np.broadcast_to(truth["world_to_hanim"], readings.shape).copy()
    mount = np.broadcast_to(truth["mounting_offset"], readings.shape).copy()
    recomposed = quat.multiply(quat.multiply(q_hw, readings), mount)
    assert angle_between(recomposed, truth["segment_orientation"]).max() < 3e-4  # Q14 rounding
    # The mounting offsets are real: the raw readings are not the segment orientations.
    assert np.median(angle_between(readings, truth["segment_orientation"])) > 0.2


def test_noise_and_drift_are_what_was_asked(cmu_motion):
    clean, truth = simulate(cmu_motion, SimulationOptions(seed=2))
    noisy, _ = simulate(cmu_motion, SimulationOptions(seed=2, noise_deg=2.0, drift_deg_per_min=30))
    d = microcap.Decoder("microcap")
    a = d.feed(b"".join(f for _, _, f in clean))["orientation"].reshape(len(clean), -1, 4)
    b = microcap.Decoder("microcap").feed(b"".join(f for _, _, f in noisy))["orientation"].reshape(len(noisy), -1, 4)
    err = np.degrees(angle_between(a, b))
    early = err[:50]  # drift still small: mostly noise
    assert 1.4 < math.sqrt(np.mean(early ** 2)) < 2.8
    end_time = truth["time_s"][-1]
    assert abs(np.median(err[-20:]) - 30 * end_time / 60) < 1.5  # the drift angle, plus noise


# CMU naming: each arm segment's joint and the joint its rest direction points to.
ARM_CHILDREN = {"LeftShoulder": "LeftElbow", "LeftElbow": "LeftWrist", "LeftWrist": "LFingers",
                "RightShoulder": "RightElbow", "RightElbow": "RightWrist", "RightWrist": "RFingers"}


def rest_direction(bvh, joint, child):
    v = bvh.offsets[bvh.joints.index(child)]
    return (v / np.linalg.norm(v)).astype(np.float32)


def prelude_directions(truth, bvh, children):
    """{joint: (prelude samples, 3)}: each listed segment's rest direction turned by the truth."""
    n = int(truth["prelude_samples"])
    joints = truth["joints"].tolist()
    out = {}
    for joint, child in children.items():
        q = truth["segment_orientation"][:n, joints.index(joint)]
        out[joint] = quat.rotate(q, np.tile(rest_direction(bvh, joint, child), (n, 1)))
    return out


def test_npose_prelude_on_cmu(cmu_motion):
    _, truth = simulate(cmu_motion, SimulationOptions(prelude="npose:2"))
    bvh = read_bvh(cmu_motion)
    assert str(truth["prelude_kind"]) == "npose" and truth["prelude_seconds"] == 2.0
    t = truth["time_s"]
    assert truth["prelude_samples"] == 200 and t[200] == pytest.approx(2.0)
    assert (t[:200] < 2.0).all()
    for joint, d in prelude_directions(truth, bvh, ARM_CHILDREN).items():
        np.testing.assert_allclose(d, np.tile([0, -1, 0], (200, 1)), atol=1e-4, err_msg=joint)
    # CMU's 3ds Max-friendly rest pose already has the arms hanging down: the N-pose is the rest
    # pose, every segment at the identity; the prelude orientation is written out.
    held = truth["segment_orientation"][:200]
    np.testing.assert_allclose(np.abs(held[..., 3]), 1, atol=1e-6)
    np.testing.assert_allclose(truth["prelude_orientation"], held[0])
    # The motion starts right after, at its first frame.
    first = bvh.world_rotations()[0, [bvh.joints.index(j) for j in truth["joints"]]]
    assert angle_between(truth["segment_orientation"][200], first).max() < 1e-5
    # The rest directions in the truth are the OFFSETs'.
    joints = truth["joints"].tolist()
    for joint, child in ARM_CHILDREN.items():
        np.testing.assert_allclose(truth["segment_rest_direction"][joints.index(joint)],
                                   rest_direction(bvh, joint, child), atol=1e-6)


def test_tpose_prelude_on_cmu(cmu_motion):
    _, truth = simulate(cmu_motion, SimulationOptions(prelude="tpose:1.5", rate_hz=60))
    bvh = read_bvh(cmu_motion)
    n = int(truth["prelude_samples"])
    assert n == 90 and str(truth["prelude_kind"]) == "tpose"
    for joint, d in prelude_directions(truth, bvh, ARM_CHILDREN).items():
        side = 1 if joint.startswith("Left") else -1
        np.testing.assert_allclose(d, np.tile([side, 0, 0], (n, 1)), atol=1e-4, err_msg=joint)
    arms = [truth["joints"].tolist().index(j) for j in ARM_CHILDREN]
    others = [k for k in range(len(truth["joints"])) if k not in arms]
    np.testing.assert_allclose(np.abs(truth["segment_orientation"][:n, others, 3]), 1, atol=1e-6)
    _, rest = simulate(cmu_motion, SimulationOptions(prelude="rest:1"))
    np.testing.assert_allclose(np.abs(rest["segment_orientation"][:100, :, 3]), 1, atol=1e-6)


TPOSE_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT LeftHip
  {
    OFFSET 1 -1 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftKnee
    {
      OFFSET 0 -4 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 -4 0
      }
    }
  }
  JOINT Chest
  {
    OFFSET 0 2 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftCollar
    {
      OFFSET 0.5 2 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT LeftShoulder
      {
        OFFSET 1 0 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT LeftElbow
        {
          OFFSET 2.7 0.9 0.6
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT LeftWrist
          {
            OFFSET 2.7 0.9 0.6
            CHANNELS 3 Zrotation Yrotation Xrotation
            End Site
            {
              OFFSET 0.9 0.3 0.2
            }
          }
        }
      }
    }
    JOINT RightCollar
    {
      OFFSET -0.5 2 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT RightShoulder
      {
        OFFSET -1 0 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT RightElbow
        {
          OFFSET -3 0 0
          CHANNELS 3 Zrotation Yrotation Xrotation
          JOINT RightWrist
          {
            OFFSET -3 0 0
            CHANNELS 3 Zrotation Yrotation Xrotation
            End Site
            {
              OFFSET -1 0 0
            }
          }
        }
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.01
""" + "\n".join(" ".join(["0"] * 39) for _ in range(3)) + "\n"

TPOSE_SENSORS = {"Hips": "pelvis", "LeftKnee": "l_calf", "Chest": "l5", "LeftShoulder": "l_upperarm",
                 "LeftElbow": "l_forearm", "LeftWrist": "l_carpal", "RightShoulder": "r_upperarm",
                 "RightElbow": "r_forearm", "RightWrist": "r_carpal"}


def test_npose_from_a_tpose_rest(tmp_path):
    """A rest pose with the arms out (the left one a little up and forward): the N-pose turns
    each whole arm down, the palms (down at rest) then face the thighs, the rest stays."""
    path = tmp_path / "tpose.bvh"
    path.write_text(TPOSE_BVH)
    bvh = read_bvh(str(path))
    _, truth = simulate(str(path), SimulationOptions(prelude="npose:0.5", sensors=TPOSE_SENSORS))
    n = int(truth["prelude_samples"])
    assert n == 50
    children = {"LeftShoulder": "LeftElbow", "LeftElbow": "LeftWrist",
                "RightShoulder": "RightElbow", "RightElbow": "RightWrist"}
    for joint, d in prelude_directions(truth, bvh, children).items():
        np.testing.assert_allclose(d, np.tile([0, -1, 0], (n, 1)), atol=1e-4, err_msg=joint)
    joints = truth["joints"].tolist()
    wrist = lambda j: truth["segment_orientation"][0, joints.index(j)]
    # The hands' End Sites: the rest directions the truth reports for the carpals point down too.
    for j in ("LeftWrist", "RightWrist"):
        d = quat.rotate(wrist(j), truth["segment_rest_direction"][joints.index(j)])
        np.testing.assert_allclose(d, [0, -1, 0], atol=1e-4)
    # Palms down at rest (-Y) face the body's midline: +X for the right hand, which hangs at -X.
    np.testing.assert_allclose(quat.rotate(wrist("RightWrist"), np.float32([0, -1, 0])), [1, 0, 0], atol=1e-4)
    # The whole left arm turned as one: forearm and upper arm share one rotation.
    assert angle_between(wrist("LeftShoulder"), wrist("LeftElbow")) < 1e-6
    for j in ("Hips", "LeftKnee", "Chest"):
        np.testing.assert_allclose(abs(wrist(j)[3]), 1, atol=1e-6)
    # A T-pose from a T-pose rest: arms out along +-X.
    _, t = simulate(str(path), SimulationOptions(prelude="tpose:0.5", sensors=TPOSE_SENSORS))
    q = t["segment_orientation"][0, joints.index("LeftElbow")]
    np.testing.assert_allclose(quat.rotate(q, rest_direction(bvh, "LeftElbow", "LeftWrist")), [1, 0, 0], atol=1e-4)


def test_prelude_errors(cmu_motion):
    with pytest.raises(SimulationError, match="unknown pose 'apose'"):
        simulate(cmu_motion, SimulationOptions(prelude="apose:2"))
    with pytest.raises(SimulationError, match="more than 0"):
        simulate(cmu_motion, SimulationOptions(prelude="npose:0"))


def test_udp_with_loss_reordering_and_duplicates(cmu_motion):
    with microcap.Source("udp://127.0.0.1:0?protocol=microcap") as source:
        options = SimulationOptions(rate_hz=100, loss=0.1, reorder=0.1, duplicate=0.1, seed=3)
        packets, truth = simulate(cmu_motion, options)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k, (_, _, frame) in enumerate(packets):
            tx.sendto(frame, ("127.0.0.1", source.local_port))
            if k % 50 == 0:
                time.sleep(0.002)
        time.sleep(0.3)
        got = source.drain()
        status = source.status()
    sensors = len(truth["sensor_ids"])
    lost = set(truth["lost_counters"].tolist())
    assert len(lost) > 40
    for s in status["sensors"]:
        counters = got["counter"][got["sensor_id"] == s["sensor_id"]].astype(np.int64)
        assert (np.diff(counters) > 0).all(), "in order per sensor"
        assert not lost & set(counters.tolist()), "a lost frame is never delivered"
        span = counters[-1] - counters[0] + 1
        assert s["samples"] + s["missing"] == span, "every counter is delivered or counted missing"
        assert s["duplicates"] > 0 and s["late"] > 0
    assert len(status["sensors"]) == sensors


def test_bad_motion_files(tmp_path, cmu_motion):
    bad = tmp_path / "cut.bvh"
    bad.write_text(open(cmu_motion).read()[:-20000])
    with pytest.raises(BvhError, match="cut.bvh: 994 frames of 96 channels need"):
        read_bvh(str(bad))
    with pytest.raises(BvhError, match="not a BVH file"):
        (tmp_path / "x.bvh").write_text("hello")
        read_bvh(str(tmp_path / "x.bvh"))
    with pytest.raises(BvhError, match="no joint Tail"):
        simulate(cmu_motion, SimulationOptions(sensors={"Tail": "tail"}))


def test_motion_header_checks(tmp_path, cmu_motion):
    text = open(cmu_motion).read()
    zero = tmp_path / "zero.bvh"
    zero.write_text(text.replace("Frame Time: .0083333", "Frame Time: 0"))
    with pytest.raises(BvhError, match="positive frame time"):
        read_bvh(str(zero))
    tight = tmp_path / "tight.bvh"
    tight.write_text(text.replace("Frames: 994", "Frames:994"))
    assert read_bvh(str(tight)).motion.shape == (994, 96)


@pytest.fixture
def short_motion(cmu_motion, tmp_path):
    """The first second (120 frames) of the CMU walk, for tests that run in real time."""
    text = open(cmu_motion).read()
    head, _, body = text.partition("Frame Time: .0083333\n")
    path = tmp_path / "short.bvh"
    path.write_text(head.replace("Frames: 994", "Frames: 120") + "Frame Time: .0083333\n"
                    + "\n".join(body.splitlines()[:120]) + "\n")
    assert read_bvh(str(path)).motion.shape == (120, 96)
    return str(path)


def aligned(got, want):
    """got with each quaternion's sign flipped to want's hemisphere."""
    return got * np.sign(np.sum(got * want, axis=-1, keepdims=True))


def test_xbus_file_decodes_to_the_truth(cmu_motion, tmp_path):
    out = tmp_path / "knee.xbus"
    options = SimulationOptions(protocol="xbus", sensors={"LeftKnee": "l_calf"}, prelude="npose:1",
                                heading_deg=30, seed=4)
    summary = run(cmu_motion, f"file://{out}", options, realtime=False)
    truth = np.load(summary["truth"])
    assert str(truth["protocol"]) == "xbus" and truth["sensor_ids"].tolist() == [0]
    assert json.loads(str(truth["sensor_to_segment"])) == {"0": "l_calf"}
    data = out.read_bytes()
    assert data[:3] == b"\xfa\xff\x36"
    decoder = microcap.Decoder("xbus")
    parts = [decoder.feed(data[i:i + 1000]) for i in range(0, len(data), 1000)]
    s = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    n = len(truth["time_s"])
    assert n == summary["frames_sent"] == len(s["sensor_id"]) and not s["sensor_id"].any()
    assert decoder.stats["frames"] == n and sum(decoder.stats["dropped"].values()) == 0
    np.testing.assert_array_equal(s["counter"], truth["counter"][:, 0])
    np.testing.assert_array_equal(s["counter"], np.arange(n) % 65536)
    np.testing.assert_array_equal(s["device_time_s"], truth["device_time_s"])
    assert np.abs(s["device_time_s"] - truth["time_s"]).max() <= 0.5e-4 + 1e-9  # 10 kHz ticks
    want = truth["sensor_orientation"][:, 0]
    assert np.abs(aligned(s["orientation"], want) - want).max() < 3e-7  # float32 rounding
    # And back to the segment: q_HB = q_HW q_WS q_SB.
    q_hw = np.broadcast_to(truth["world_to_hanim"], want.shape).copy()
    mount = np.broadcast_to(truth["mounting_offset"][0], want.shape).copy()
    recomposed = quat.multiply(quat.multiply(q_hw, s["orientation"]), mount)
    assert angle_between(recomposed, truth["segment_orientation"][:, 0]).max() < 2e-5
    assert truth["prelude_samples"] == 100 and truth["prelude_orientation"].shape == (1, 4)


def test_xbus_through_the_command_line(cmu_motion, tmp_path, capsys):
    out, table = tmp_path / "hips.bin", tmp_path / "hips.csv"
    assert cli.main(["simulate", "--motion", cmu_motion, "--protocol", "xbus", "--sensor", "Hips",
                     "--precision", "float64", "--to", f"file://{out}", "--fast"]) == 0
    assert "ground truth in" in capsys.readouterr().err
    assert cli.main(["decode", "--protocol", "xbus", str(out), "--csv", str(table)]) == 0
    truth = np.load(str(out) + ".truth.npz")
    assert truth["segments"].tolist() == ["pelvis"]
    rows = list(csv.DictReader(open(table)))
    assert len(rows) == len(truth["time_s"])
    assert [int(r["frame"]) for r in rows] == truth["counter"][:, 0].tolist()
    np.testing.assert_allclose([float(r["time_s"]) for r in rows], truth["time_s"], atol=1e-6)
    got = np.array([[float(r[k]) for k in ("qx", "qy", "qz", "qw")] for r in rows])
    want = truth["sensor_orientation"][:, 0]
    assert np.abs(aligned(got, want) - want).max() < 2e-7  # 7 decimals in the CSV


def test_command_line_usage_errors(cmu_motion, tmp_path, capsys):
    sink = f"file://{tmp_path / 'x.bin'}"
    assert cli.main(["simulate", "--motion", cmu_motion, "--protocol", "xbus", "--to", sink]) == 2
    err = capsys.readouterr().err
    assert f"xbus carries one sensor, got {len(DEFAULT_SENSORS)}" in err and "--sensor JOINT" in err
    assert cli.main(["simulate", "--motion", cmu_motion, "--protocol", "slimevr", "--to", sink]) == 2
    assert "slimevr is a UDP datagram protocol" in capsys.readouterr().err
    assert cli.main(["simulate", "--motion", cmu_motion, "--protocol", "slimevr", "--to", "serial"]) == 2
    assert cli.main(["simulate", "--motion", cmu_motion, "--precision", "fp1220", "--to", sink]) == 2
    assert "for xbus only" in capsys.readouterr().err
    assert cli.main(["simulate", "--motion", cmu_motion, "--prelude", "npose:soon", "--to", sink]) == 2
    assert "'soon' is not a number" in capsys.readouterr().err
    assert cli.main(["simulate", "--motion", cmu_motion, "--sensor", "Tail", "--to", sink]) == 2
    assert "--sensor Tail=SEGMENT" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x.bin.truth.npz")
    with pytest.raises(SystemExit) as exit:
        cli.main(["simulate", "--motion", cmu_motion, "--protocol", "nonesuch", "--to", sink])
    assert exit.value.code == 2
    assert cli.main(["simulate", "--motion", cmu_motion, "--protocol", "vmc", "--to", "udp://127.0.0.1:39539"]) == 2
    assert "vmc plays the built-in performance" in capsys.readouterr().err


@pytest.mark.parametrize("bundle", [False, True], ids=["per-sensor", "bundles"])
def test_slimevr_tracker_streams_to_a_source(short_motion, tmp_path, bundle):
    truth_path = str(tmp_path / "truth.npz")
    options = SimulationOptions(protocol="slimevr", bundle=bundle, prelude="npose:0.3", seed=6)
    with microcap.Source("udp://127.0.0.1:0?protocol=slimevr") as source:
        summary = run(short_motion, f"udp://127.0.0.1:{source.local_port}", options,
                      realtime=True, truth_path=truth_path)
        time.sleep(0.3)
        got = source.drain()
        status = source.status()
    truth = np.load(truth_path)
    ids = truth["sensor_ids"]
    assert ids.tolist() == list(range(len(DEFAULT_SENSORS))) and truth["segments"].tolist() == list(DEFAULT_SENSORS.values())
    assert json.loads(str(truth["sensor_to_segment"])) == {str(i): s for i, s in zip(ids, truth["segments"])}
    n = len(truth["time_s"])
    assert summary["frames_sent"] == (n if bundle else n * len(DEFAULT_SENSORS))
    assert status["decode"]["other_messages"] >= 1  # our handshake
    assert sorted(s["sensor_id"] for s in status["sensors"]) == ids.tolist()
    assert len(got["sensor_id"]) == n * len(DEFAULT_SENSORS)
    for j, i in enumerate(ids):
        mine = got["sensor_id"] == i
        np.testing.assert_array_equal(got["counter"][mine], truth["counter"][:, j])
        want = truth["sensor_orientation"][:, j]
        assert np.abs(aligned(got["orientation"][mine], want) - want).max() < 3e-7
    if bundle:
        np.testing.assert_array_equal(truth["counter"][:, 0], np.arange(n) + 1)
    else:  # one packet number per datagram, in order
        np.testing.assert_array_equal(truth["counter"].ravel(), np.arange(n * len(DEFAULT_SENSORS)) + 1)
    arrival = got["arrival_ns"][got["sensor_id"] == 0] * 1e-9
    assert arrival[-1] - arrival[0] == pytest.approx(truth["time_s"][-1], abs=0.25)  # real time
    # The connection held, the server's features were asked for and its answer used, and every
    # sensor's info acknowledged.
    tracker = summary["tracker"]
    assert tracker["reconnects"] == 0 and tracker["timeouts"] == 0 and tracker["dropped_without_server"] == 0
    assert tracker["bundles"] and tracker["feature_flags_sent"] == 1
    assert tracker["bundles_split"] <= (2 if bundle else 0)
    assert tracker["sensor_info_sent"] == len(DEFAULT_SENSORS)
    [connection] = status["connections"]
    assert connection["features_answered"] and connection["sensors_acknowledged"] == len(DEFAULT_SENSORS)
    assert connection["reconnects"] == 0 and connection["firmware"] == encoders.SLIMEVR_FIRMWARE


def test_slimevr_tracker_drops_a_silent_server_and_finds_it_again(short_motion, tmp_path):
    """A server that answers for a while, then goes silent, then answers again: the simulated
    tracker keeps sending for 3 s, then only looks for it, once a second, and comes back."""
    import threading

    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(0.05)
    heard, state = [], {"answer": True, "silent_at": None, "stop": False, "last_sent": 0.0}

    def answer(data, tracker):
        server.sendto(data, tracker)
        state["last_sent"] = time.monotonic()

    def serve():
        last_beat = 0.0
        while not state["stop"]:
            try:
                data, tracker = server.recvfrom(2048)
                heard.append((time.monotonic(), struct.unpack(">I", data[:4])[0]))
            except socket.timeout:
                data = None
            if not state["answer"]:
                continue
            kind = heard[-1][1] if data else None
            if kind == encoders.SLIMEVR_HANDSHAKE:
                answer(b"\x03Hey OVR =D 5", tracker)
            elif kind == encoders.SLIMEVR_FEATURE_FLAGS:
                answer(struct.pack(">IQB", 22, 1, 1), tracker)
            elif kind == encoders.SLIMEVR_SENSOR_INFO:
                answer(struct.pack(">IBB", 15, data[12], data[13]), tracker)
            if heard and time.monotonic() - last_beat > 0.4:
                last_beat = time.monotonic()
                answer(struct.pack(">IQ", 1, 0), tracker)

    worker = threading.Thread(target=serve)
    worker.start()

    def go_silent_then_answer():
        time.sleep(1.5)
        state["answer"], state["silent_at"] = False, time.monotonic()
        time.sleep(0.1)  # the serving loop's last pass with answers is over
        state["last_sent_while_answering"] = state["last_sent"]
        time.sleep(4.6)
        state["answer"] = True

    switch = threading.Thread(target=go_silent_then_answer)
    switch.start()
    try:
        options = SimulationOptions(protocol="slimevr", bundle=True, loop=8, seed=3)
        summary = run(short_motion, f"udp://127.0.0.1:{server.getsockname()[1]}", options,
                      realtime=True, truth_path=str(tmp_path / "truth.npz"))
    finally:
        switch.join()
        state["stop"] = True
        worker.join()
        server.close()
    tracker = summary["tracker"]
    assert tracker["timeouts"] == 1 and tracker["connections"] == 2 and tracker["reconnects"] == 1
    assert tracker["dropped_without_server"] > 50
    silent_at = state["silent_at"]
    data = [t - silent_at for t, kind in heard if kind == encoders.SLIMEVR_BUNDLE]
    hellos = [t - silent_at for t, kind in heard if kind == encoders.SLIMEVR_HANDSHAKE and t > silent_at]
    stopped = max(t for t in data if t < 4.0)
    last_sent = state["last_sent_while_answering"] - silent_at
    assert 2.95 < stopped - last_sent < 3.2, "kept sending for the 3 s the firmware waits"
    assert not [t for t in data if stopped < t < 4.6], "nothing but handshakes while looking"
    assert len(hellos) >= 2 and all(0.9 < d < 1.2 for d in np.diff(hellos[:-1]))
    assert hellos[0] == pytest.approx(stopped, abs=0.15)
    assert [t for t in data if t > 4.6], "streams again once answered"


def test_slimevr_waits_for_the_server_and_names_it(short_motion, tmp_path):
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    port = silent.getsockname()[1]
    truth_path = tmp_path / "truth.npz"
    started = time.monotonic()
    with pytest.raises(TimeoutError, match=f"from udp://127.0.0.1:{port} within 1.2 s"):
        run(short_motion, f"udp://127.0.0.1:{port}", SimulationOptions(protocol="slimevr"),
            truth_path=str(truth_path), handshake_timeout_s=1.2)
    assert 1.1 < time.monotonic() - started < 2.0
    assert not truth_path.exists()  # nothing was sent
    silent.setblocking(False)
    hellos = []
    while True:
        try:
            hellos.append(silent.recv(2048))
        except BlockingIOError:
            break
    silent.close()
    assert len(hellos) == 2  # repeated once a second, as the firmware does
    assert all(h[:12] == b"\0\0\0\x03" + bytes(8) for h in hellos)  # handshake, packet number 0


def test_slimevr_connection_from_the_command_line(short_motion, tmp_path, capsys):
    with microcap.Source("udp://127.0.0.1:0?protocol=slimevr") as source:
        assert cli.main(["simulate", "--motion", short_motion, "--protocol", "slimevr", "--bundle",
                         "--to", f"udp://127.0.0.1:{source.local_port}",
                         "--truth", str(tmp_path / "truth.npz")]) == 0
    err = capsys.readouterr().err
    assert "tracker: 0 reconnects after 0 server time-outs, 0 datagrams dropped without a server, bundles" in err


def test_slimevr_refused_port_from_the_command_line(short_motion, capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    assert cli.main(["simulate", "--motion", short_motion, "--protocol", "slimevr",
                     "--to", f"udp://127.0.0.1:{port}", "--handshake-timeout", "0.6"]) == 1
    err = capsys.readouterr().err
    assert f"udp://127.0.0.1:{port}" in err and "refused" in err


def test_xbus_over_a_pseudo_terminal(short_motion, tmp_path):
    import threading

    names, result = [], {}
    options = SimulationOptions(protocol="xbus", sensors={"RightKnee": "r_calf"}, seed=8)

    def simulate_on_serial():
        result["summary"] = run(short_motion, "serial", options, realtime=True,
                                truth_path=str(tmp_path / "truth.npz"), progress=names.append)

    worker = threading.Thread(target=simulate_on_serial)
    worker.start()
    while not names and worker.is_alive():
        time.sleep(0.01)
    path = names[0].split()[3]
    assert names[0] == f"serial: streaming on {path} (open serial://{path}?protocol=xbus)"
    with microcap.Source(f"serial://{path}?protocol=xbus&baud=921600") as source:
        worker.join()
        time.sleep(0.2)
        got = source.drain()
    truth = np.load(tmp_path / "truth.npz")
    n = len(truth["time_s"])
    assert result["summary"]["frames_sent"] == n and len(got["counter"]) == n
    np.testing.assert_array_equal(got["counter"], truth["counter"][:, 0])
    want = truth["sensor_orientation"][:, 0]
    assert np.abs(aligned(got["orientation"], want) - want).max() < 3e-7
