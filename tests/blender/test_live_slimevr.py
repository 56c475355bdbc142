# SPDX-License-Identifier: GPL-3.0-or-later
"""Live from a SlimeVR tracker: the simulator's tracker (which keeps its connection as the
firmware does) streams the CMU walk to a live session; the Sensors panel shows the tracker's
link, battery and last reconnect, and connections.describe() words them for the sidebar."""
import bpy
import pytest

from microcap_blender import armature, connections, live, ui

from bake_support import need_walk
from live_support import drive, live_scene, python_for_microcap, start_sender  # noqa: F401 (live_scene: a fixture)

FPS = 30


class Layout:
    """Stands in for a panel's UILayout, keeping every label drawn."""

    def __init__(self, labels):
        self.labels = labels

    def label(self, text="", icon="NONE"):
        self.labels.append(text)

    def grid_flow(self, **_kwargs):
        return Layout(self.labels)

    def box(self):
        return Layout(self.labels)

    def column(self, **_kwargs):
        return Layout(self.labels)

    def row(self, **_kwargs):
        return Layout(self.labels)

    def split(self, **_kwargs):
        return Layout(self.labels)

    def operator(self, _idname, text="", icon="NONE", **_kwargs):
        self.labels.append(text)  # a flat button standing for a label (with a tooltip)
        return type("OperatorProperties", (), {})()

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)  # scale_y and the like


def draw_sensors_panel():
    labels = []
    panel = type("Panel", (), {"layout": Layout(labels)})()
    ui.MICROCAP_PT_sensors.draw(panel, bpy.context)
    return labels


def test_tracker_connection_in_the_sensors_panel(scene, tmp_path):
    walk = need_walk()
    if python_for_microcap() is None:
        pytest.skip("no Python interpreter of Blender's version with numpy to run the simulator in")
    arm = armature.create_hanim_armature()
    status = live.start_live(arm, "udp://127.0.0.1:0?protocol=slimevr", "hanim")
    assert status["connections"] == []
    sender = start_sender(walk, status["local_port"], tmp_path / "truth.npz", rate_hz=100,
                          protocol="slimevr", bundle=True, seed=4)
    try:
        drive(live.tick, 3.0, FPS, until=lambda: live.live_status()["connections"]
              and live.live_status()["sensors"] and live.live_status()["sensors"][0]["samples"] > 100)
        st = live.live_status()
        labels = draw_sensors_panel()
    finally:
        sender.kill()
        sender.wait()
    [c] = st["connections"]
    assert c["connected"] and c["link"].startswith("ok") and c["reconnect"] == "never"
    assert c["battery"] == "-", "the simulator reports no battery"
    assert "microcap-simulator" in c["details"] and c["name"] == "T0"
    assert len(c["sensor_ids"]) == 16 and set(c["segments"]) == set(live.default_assignment().values())
    for text in ("Tracker", "Link", "Battery", "Reconnect", "T0", c["link"], "never"):
        assert text in labels, f"'{text}' not drawn: {labels}"
    assert any(t.startswith("T0: microcap-simulator") for t in labels)


def test_connections_in_words():
    base = {"origin": 2, "sensor_ids": [512, 513], "connected": True, "connects": 1, "reconnects": 0,
            "connected_age_s": 30.0, "last_heard_age_s": 0.01, "battery_voltage": 3.87,
            "battery_level": 0.42, "firmware": "0.5.3", "firmware_build": 17, "mac": "01:02:03:04:05:06",
            "board": 4, "mcu": 2, "imu": 10, "features_answered": True, "sensors_acknowledged": 2,
            "ping_ms": 4.4, "messages_sent": 10}
    row = connections.describe(base, {512: "l_thigh"})
    assert (row["name"], row["link"], row["battery"], row["reconnect"]) == ("T2", "ok 4 ms", "42%", "never")
    assert row["details"] == "0.5.3 (build 17); board 4; 3.87 V; 01:02:03:04:05:06; sensors l_thigh, 513"
    lost = connections.describe(dict(base, connected=False, last_heard_age_s=125.0, reconnects=3,
                                     connected_age_s=7300.0, battery_level=None, battery_voltage=None,
                                     ping_ms=None, firmware="", firmware_build=-1, board=-1, mac="",
                                     sensor_ids=[]))
    assert (lost["link"], lost["battery"], lost["reconnect"]) == ("lost 2 min", "-", "3x, 2.0 h ago")
    assert lost["details"] == "firmware unknown; no samples yet"
