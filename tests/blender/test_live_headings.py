# SPDX-License-Identifier: GPL-3.0-or-later
"""Live sensors without a shared world: a suit whose sensors each have their own heading (the
simulator's ±180° spread, flagged own-heading in its MicroCap records) makes a live session with
worlds "auto" solve per sensor; Reset Headings re-aligns them from a held pose, and the Sensors
panel shows each one's heading and drift. (The accuracy of a reset, frame by frame against the
truth, is tests/python/test_live_headings.py's.)"""
import bpy
import pytest

import microcap
from microcap_blender import armature, live, ui
from microcap_blender.errors import LiveError

from bake_support import need_walk
from live_support import (drive, live_scene, python_for_microcap, start_sender,  # noqa: F401 (a fixture)
                          trace_errors)
from test_live_slimevr import Layout

FPS = 30


def _held_pose(tmp_path, worlds, find_headings_s=20.0, **options):
    """A live session on a sender holding the T-pose (2 s prelude), calibrated on its first
    second. Returns the sender (the caller kills it)."""
    walk = need_walk()
    if python_for_microcap() is None:
        pytest.skip("no Python interpreter of Blender's version with numpy to run the simulator in")
    arm = armature.create_hanim_armature()
    status = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim", worlds=worlds,
                             trace=True, restrict=False)
    assert status["worlds"] == worlds
    sender = start_sender(walk, status["local_port"], tmp_path / "truth.npz", rate_hz=100,
                          prelude="tpose:2", prelude_rig="hanim/loa1", seed=5, **options)
    drive(live.tick, 5.0, FPS, until=lambda: live.live_status()["sensors"]
          and min(s["samples"] for s in live.live_status()["sensors"]) > 100)
    live.calibrate_now("tpose", 0.9, find_headings_s=find_headings_s)
    return sender


def test_live_finds_each_sensors_heading_from_the_walk_after_the_pose(scene, tmp_path):
    """A first calibration of a magnetometer-free suit, live over UDP: the T-pose, then 14 s of
    the walk (with accelerometers), then each sensor's heading is found and the pose follows the
    truth."""
    sender = _held_pose(tmp_path, "auto", find_headings_s=14.0, heading_spread_deg=180, imu=True,
                        loop=3)
    try:
        assert "now move" in live.live_status()["message"]
        drive(live.tick, 20.0, FPS, until=lambda: live.live_status()["finding_headings_s"] is None)
        st = live.live_status()
        assert st["message"].startswith("found each sensor's own heading"), st["message"]
        session = live._session
        session.trace.clear()
        session.work_ns.clear()
        drive(live.tick, 3.0, FPS)
        ticks = list(session.trace)
        work = live.live_status()["work_ms"]
    finally:
        sender.kill()
        sender.wait()
    s, compared = trace_errors(ticks, tmp_path / "truth.npz", microcap.load_skeleton())
    print(f"\nlive, ±180° own headings found from 14 s of walking: {compared} ticks, mean "
          f"{s['mean']:.2f}°, worst {s['worst']:.1f}°; work per tick while following the drift: "
          f"median {work['median']:.2f} ms, p99 {work['p99']:.2f} ms")
    assert s["mean"] < 2.5 and s["worst"] < 15.0


def test_auto_solves_own_headings_per_sensor_and_reset_headings_shows_them(scene, tmp_path):
    sender = _held_pose(tmp_path, "auto", heading_spread_deg=180)
    try:
        drive(live.tick, 0.3, FPS)
        st = live.reset_headings(seconds=0.25)   # still in the prelude's T-pose
        labels = []
        ui.MICROCAP_PT_sensors.draw(type("Panel", (), {"layout": Layout(labels)})(), bpy.context)
    finally:
        sender.kill()
        sender.wait()
    assert st["worlds"] == "per-sensor", "the records say each heading is the sensor's own"
    assert st["message"].startswith("headings reset (tpose): 16 of 16 sensors"), st["message"]
    sensors = [s for s in st["sensors"] if s["segment"]]
    assert len(sensors) == 16
    # The calibration's pose put every mounting right for the headings of then; the same pose
    # held a moment later changes them by no more than the noise, and drift is measured from it.
    assert all(abs(s["heading_deg"]) < 3.0 for s in sensors), [s["heading_deg"] for s in sensors]
    assert all(s["drift_deg_per_min"] is not None for s in sensors)
    for text in ("Heading", "Drift"):
        assert text in labels, f"'{text}' not drawn: {labels}"
    assert any(t.endswith("°/min") for t in labels)


def test_a_shared_world_keeps_heading_reset_and_refuses_reset_headings(scene, tmp_path):
    sender = _held_pose(tmp_path, "auto")
    try:
        st = live.live_status()
        with pytest.raises(LiveError, match="share one"):
            live.reset_headings()
    finally:
        sender.kill()
        sender.wait()
    assert st["worlds"] == "shared"
    assert all(s["heading_deg"] is None for s in st["sensors"])
    with pytest.raises(LiveError, match="worlds must be"):
        live.stop_live()
        live.start_live(armature.create_hanim_armature(), "udp://127.0.0.1:0?protocol=microcap",
                        "hanim", worlds="north")
