# SPDX-License-Identifier: GPL-3.0-or-later
"""The simulator on the real CMU capture: what it sends decodes back to the motion it was given,
its faults are what was asked, and a Source survives them."""
import math
import os
import socket
import time

import numpy as np
import pytest

import microcap
from microcap import quat
from microcap.simulate import BvhError, SimulationOptions, read_bvh, run, simulate


@pytest.fixture
def cmu_motion(shared_data):
    return os.path.join(shared_data, "cmu_bvh", "131_01.bvh")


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


def test_prelude_holds_the_rest_pose(cmu_motion):
    _, truth = simulate(cmu_motion, SimulationOptions(prelude="tpose:2"))
    t = truth["time_s"]
    held = truth["segment_orientation"][t < 1.9]
    np.testing.assert_allclose(np.abs(held[..., 3]), 1, atol=1e-6)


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
