# SPDX-License-Identifier: GPL-3.0-or-later
"""Enable, disable and enable the add-on again in one session (addon_utils, as Blender's
preferences do): everything it registers is there while enabled, and nothing is left after
disabling (no Scene.microcap, no registered class, no timer, no handler, no thread, no live
session), even when disabled while a live session runs. Loading another file stops a session."""
import threading

import addon_utils
import bpy
import pytest

from bake_support import SceneGuard

MODULE = "microcap_blender"
CLASSES = ("MicroCapJointBone", "MicroCapSettings", "MicroCapPreferences", "MICROCAP_OT_live_start", "MICROCAP_OT_live_stop",
           "MICROCAP_OT_calibrate", "MICROCAP_OT_calibrate_cancel", "MICROCAP_OT_heading_reset",
           "MICROCAP_OT_reset_headings",
           "MICROCAP_OT_nudge", "MICROCAP_OT_record_start", "MICROCAP_OT_record_stop", "MICROCAP_OT_bake",
           "MICROCAP_OT_assign_sensors",
           "MICROCAP_OT_mapping_detect", "MICROCAP_OT_mapping_load", "MICROCAP_OT_mapping_save",
           "MICROCAP_OT_split_polygon_groups", "MICROCAP_OT_export_mesh_cache",
           "MICROCAP_OT_add_hanim_armature", "MICROCAP_OT_warning_detail", "MICROCAP_PT_live", "MICROCAP_PT_mapping", "MICROCAP_PT_calibrate",
           "MICROCAP_PT_sensors", "MICROCAP_PT_record", "MICROCAP_PT_deform")


def raise_error(exc):
    raise exc


def enable():
    mod = addon_utils.enable(MODULE, default_set=True, handle_error=raise_error)
    assert mod is not None
    return mod


def disable():
    addon_utils.disable(MODULE, default_set=True, handle_error=raise_error)


def our_handlers():
    out = []
    for name in dir(bpy.app.handlers):
        handlers = getattr(bpy.app.handlers, name)
        if isinstance(handlers, list):
            out += [(name, h) for h in handlers if getattr(h, "__module__", "").startswith(MODULE)]
    return out


def our_classes():
    from microcap_blender import operators, preferences, properties, ui
    return [c for m in (properties, preferences, operators, ui) for c in m.classes]


def leftovers():
    from microcap_blender import live
    found = [c for c in CLASSES if hasattr(bpy.types, c)]
    found += [c.__name__ for c in our_classes() if c.is_registered]
    if hasattr(bpy.types.Scene, "microcap"):
        found.append("Scene.microcap")
    if hasattr(bpy.context.scene, "microcap"):
        found.append("scene.microcap")
    if bpy.app.timers.is_registered(live.tick):
        found.append("timer live.tick")
    found += [f"handler {n}: {h.__name__}" for n, h in our_handlers()]
    if live.is_running():
        found.append("live session")
    if MODULE in bpy.context.preferences.addons:
        found.append("preferences entry")
    return found


@pytest.fixture
def clean():
    guard = SceneGuard()
    threads = set(threading.enumerate())
    yield threads
    if MODULE in bpy.context.preferences.addons:
        disable()
    guard.cleanup()


def check_enabled():
    classes = our_classes()
    assert sorted(c.__name__ for c in classes) == sorted(CLASSES)
    missing = [c.__name__ for c in classes if not c.is_registered]
    missing += [c for c in CLASSES if c.startswith("MICROCAP_") and not hasattr(bpy.types, c)]
    assert not missing, f"not registered: {missing}"
    assert bpy.context.scene.microcap.url.startswith("udp://")
    assert [n for n, _ in our_handlers()] == ["load_pre"]
    prefs = bpy.context.preferences.addons[MODULE].preferences
    assert type(prefs).__name__ == "MicroCapPreferences"


def test_enable_disable_enable_leaves_nothing(clean):
    from microcap_blender import armature, live
    assert leftovers() == [] or MODULE in bpy.context.preferences.addons
    for cycle in range(2):
        enable()
        check_enabled()
        # A live session running when the add-on is disabled: disabling stops it.
        arm = armature.create_hanim_armature()
        bpy.context.scene.microcap.armature = arm
        assert bpy.ops.microcap.live_start(url="udp://127.0.0.1:0?protocol=microcap", mapping="hanim") == {"FINISHED"}
        assert live.is_running() and bpy.app.timers.is_registered(live.tick)
        disable()
        assert leftovers() == [], f"cycle {cycle}: left behind: {leftovers()}"
        assert set(threading.enumerate()) <= clean
        assert not live.is_running() and "disabled" in live.live_status()["message"]
        bpy.data.objects.remove(arm)


def test_loading_a_file_stops_live(clean, tmp_path):
    from microcap_blender import armature, live
    enable()
    arm = armature.create_hanim_armature()
    path = str(tmp_path / "other.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")
    assert live.is_running()
    bpy.ops.wm.open_mainfile(filepath=path)
    assert not live.is_running()
    assert "another file" in live.live_status()["message"]
    assert not bpy.app.timers.is_registered(live.tick)
    # the handler is persistent: it is still there for the next load
    assert [n for n, _ in our_handlers()] == ["load_pre"]
    disable()
    assert leftovers() == []
