# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's messages fit the sidebar (panel_messages, ui): many sensors with the same warning
make one line, every line fits the default sidebar measured with Blender's UI font, sensors are
named by their segment (their name when unassigned), and each warning's full text is still
reachable: the line's tooltip, the Sensors table's row. The last test takes the warnings from a
live session on the simulator (sensors that send nothing, a calibration while walking)."""
import addon_utils
import blf
import bpy
import pytest

from microcap_blender import live, operators, panel_messages, ui

from bake_support import need_walk
from live_support import drive, live_scene, python_for_microcap, start_sender  # noqa: F401 (live_scene: a fixture)
from test_live_slimevr import Layout

SEGMENTS = ["pelvis", "l5", "c4", "skull", "l_upperarm", "l_forearm", "l_carpal", "r_upperarm",
            "r_forearm", "r_carpal", "l_thigh", "l_calf", "l_talus", "r_thigh", "r_calf", "r_talus"]


def moved(i, segment, deg):
    return (f"sensor 'sensor {i}' ({segment}): moved {deg:.1f} deg RMS during the calibration pose "
            f"(more than 2.0); calibrate again holding still")


def session_status(moving=range(1, 13), silent=(), lost=(), unassigned=(), extra=()):
    """A live_status() as a calibrated session gives it."""
    sensors = []
    for i, segment in enumerate(SEGMENTS + [None] * len(unassigned)):
        sensors.append({"sensor_id": i, "segment": segment, "rate_hz": 0.0 if i in silent else 100.0,
                        "missing": 0, "samples": 0 if i in silent else 500,
                        "age_s": -1.0 if i in silent else (2.5 if i in lost else 0.01), "latency_ms": 4.0,
                        "quality": "good" if segment else "not assigned"})
    warnings = [moved(i, SEGMENTS[i], 3.0 + i) for i in moving] + list(extra)
    return {"running": True, "sensors": sensors, "warnings": warnings, "message": "", "connections": []}


def default_room_px():
    return panel_messages.SIDEBAR_DEFAULT_PX - ui.ICON_TEXT_INSET_PX


def width_px(text):
    """The text's width in Blender's UI font at UI scale 1, measured here, not by the code tested."""
    blf.size(0, bpy.context.preferences.ui_styles[0].widget.points)
    return blf.dimensions(0, text)[0]


def test_the_same_warning_on_many_sensors_is_one_line():
    status = session_status(moving=range(0, 16))
    lines = panel_messages.warning_lines(status, ui.text_fits(bpy.context, icon=True))
    assert [line.key for line in lines] == ["kind:moved"], [line.text for line in lines]
    assert lines[0].text.startswith("16 "), lines[0].text
    assert lines[0].sensors == SEGMENTS
    # Three kinds on 16 sensors: three lines, in the order of KINDS.
    status = session_status(moving=range(4, 12), silent=(13, 14, 15), lost=(0, 1))
    lines = panel_messages.warning_lines(status, ui.text_fits(bpy.context, icon=True))
    assert [line.key for line in lines] == ["kind:silent", "kind:lost", "kind:moved"]


@pytest.mark.parametrize("chars", [18, 24, 40, 200])
def test_every_line_fits_its_budget(chars):
    long_note = ("heading: the take has too little knee or elbow motion to tell which way the performer "
                 "faced at calibration; assumed the sensors' north (pass a heading to set it)")
    swapped = ("sensors 'sensor 4' (l_upperarm) and 'sensor 7' (r_upperarm) look swapped: each matches "
               "the other side's expected mounting")
    status = session_status(silent=(15,), lost=(3,), extra=[long_note, swapped, "a" * 300])
    lines = panel_messages.warning_lines(status, panel_messages.char_budget(chars))
    assert len(lines) == 6, [line.text for line in lines]
    assert all(len(line.text) <= chars for line in lines), [line.text for line in lines]
    if 40 <= chars < len(long_note):  # too long whole: said in a few words
        assert any(line.text == "heading unknown: assumed north" for line in lines)


def test_lines_fit_the_default_sidebar_in_blenders_font():
    fits = ui.text_fits(bpy.context, icon=True)  # no region here: the default sidebar's width
    status = session_status(moving=range(0, 13), silent=(13, 14, 15),
                            extra=["calibration window: only 12 frames (0.120 s); hold the pose for a "
                                   "second or more for a reliable calibration"])
    lines = panel_messages.warning_lines(status, fits)
    assert len(lines) == 3
    room = default_room_px()
    for line in lines:
        assert width_px(line.text) <= room, (line.text, width_px(line.text), room)
    # The measure is real: the warning as MicroCap writes it is far too wide for that room.
    assert width_px(status["warnings"][0]) > 3 * room
    # Text in the Live box wraps into lines that fit (no icon: a little more room).
    message = "calibrated (tpose) on 101 frames of 13 sensors; now move (walk, swing the arms) for 20 s"
    wrapped = panel_messages.wrap(message, ui.text_fits(bpy.context, icon=False))
    assert len(wrapped) > 1 and " ".join(wrapped) == message
    assert all(width_px(t) <= panel_messages.SIDEBAR_DEFAULT_PX - ui.TEXT_INSET_PX for t in wrapped)


def test_sensors_are_named_by_their_segment_else_their_name():
    status = session_status(moving=(6, 9), unassigned=(16,),
                            extra=["sensor 'sensor 16': its device clock runs 1.020 times the arrival clock"])
    lines = panel_messages.warning_lines(status, panel_messages.char_budget(60))
    texts = [line.text for line in lines]
    assert "2 moved in the pose: l_carpal, r_carpal" in texts, texts
    assert "sensor 16: clock worked around" in texts, texts
    assert not any("sensor 6" in t or "sensor 9" in t for t in texts)
    rows = {r["sensor_id"]: r for r in panel_messages.sensor_rows(status)}
    assert rows[6]["label"] == "l_carpal" and rows[16]["label"] == "sensor 16"
    assert rows[6]["state"] == "moved" and rows[6]["icon"] == "ERROR"
    assert rows[0]["state"] == "ok" and rows[0]["icon"] == "CHECKMARK"


def test_the_full_text_stays_in_the_tooltip_and_the_table(monkeypatch):
    status = session_status(moving=range(1, 13), lost=(0,))
    monkeypatch.setattr(live, "live_status", lambda: status)
    lines = panel_messages.warning_lines(status, ui.text_fits(bpy.context, icon=True))
    line = next(line for line in lines if line.key == "kind:moved")
    tooltip = operators.MICROCAP_OT_warning_detail.description(bpy.context, type("P", (), {"key": line.key})())
    assert tooltip.splitlines() == [f"{SEGMENTS[i]} (sensor {i}): moved {3.0 + i:.1f} deg RMS during the "
                                    f"calibration pose (more than 2.0); calibrate again holding still"
                                    for i in range(1, 13)]
    row = next(r for r in panel_messages.sensor_rows(status) if r["sensor_id"] == 5)
    assert "l_forearm (sensor 5): moved 8.0 deg RMS" in row["detail"]
    assert "100 Hz, 0 missing, last sample 10 ms ago, latency 4.0 ms" in row["detail"]
    assert "no sample for 2.5 s" in panel_messages.detail(status, "sensor:0")
    addon_utils.enable("microcap_blender", default_set=True)
    try:
        assert bpy.ops.microcap.warning_detail(key=line.key) == {"FINISHED"}  # a click reports it
    finally:
        addon_utils.disable("microcap_blender", default_set=True)
    # The panels draw it: one line per kind under the Live box, a state per sensor in the table.
    labels = []
    ui.draw_warnings(Layout(labels), bpy.context, status)
    assert labels == [line.text for line in lines]
    labels = []
    ui.MICROCAP_PT_sensors.draw(type("Panel", (), {"layout": Layout(labels)})(), bpy.context)
    assert labels[:2] == ["Sensor", "State"] and labels.count("moved") == 12
    assert "lost" in labels and "l_forearm" in labels


def test_a_live_session_with_silent_and_moving_sensors(scene, tmp_path):
    walk = need_walk()
    if python_for_microcap() is None:
        pytest.skip("no Python interpreter of Blender's version with numpy to run the simulator in")
    from microcap_blender import armature
    status = live.start_live(armature.create_hanim_armature(), "udp://127.0.0.1:0?protocol=microcap", "hanim")
    sent = {"Hips": "pelvis", "Chest": "l5", "lowerneck": "c4", "Head": "skull", "LeftShoulder": "l_upperarm",
            "LeftElbow": "l_forearm", "LeftWrist": "l_carpal", "RightShoulder": "r_upperarm",
            "RightElbow": "r_forearm", "RightWrist": "r_carpal", "LeftHip": "l_thigh", "LeftKnee": "l_calf",
            "LeftAnkle": "l_talus"}  # the right leg's sensors (13-15) send nothing
    sender = start_sender(walk, status["local_port"], tmp_path / "truth.npz", rate_hz=100, seed=7, sensors=sent)
    try:
        drive(live.tick, 6.0, 30, until=lambda: sum(s["samples"] for s in live.live_status()["sensors"]) > 13 * 150)
        live.calibrate_now("tpose", 1.0)  # while walking: the sensors moved in the pose
        st = live.live_status()
    finally:
        sender.kill()
        sender.wait()
    lines = panel_messages.warning_lines(st, ui.text_fits(bpy.context, icon=True), live.STALE_S)
    keys = [line.key for line in lines]
    print(f"\nlive warnings: {len(st['warnings'])} from the calibration; panel lines: "
          f"{[line.text for line in lines]}")
    assert keys.count("kind:silent") == 1 and "kind:other" not in keys, [line.text for line in lines]
    moved_lines = [line for line in lines if line.key == "kind:moved"]
    assert len(moved_lines) == 1 and len(moved_lines[0].sensors) >= 6, [line.text for line in lines]
    assert len(lines) < len(st["warnings"])
    assert all(width_px(line.text) <= default_room_px() for line in lines)
    assert set(panel_messages.detail(st, "kind:silent").split("\n")[0].split()[:1]) <= {"r_thigh", "r_calf", "r_talus"}
