# SPDX-License-Identifier: GPL-3.0-or-later
"""A live session through undo and loading another file, in a Blender of its own (loading a file
would reset this test session's scene): undo while live keeps the session and posing works on
after it (the armature is looked up by name every tick, never kept as a pointer that undo frees);
loading another file stops the session before the load (the add-on's load_pre handler), with the
source's reader thread gone and the timer unregistered; the add-on can start again in the new
file."""
import json
import os
import shutil
import subprocess

import pytest

import bpy
import microcap

import microcap_blender

CHILD = r"""
import json, os, sys
import addon_utils, bpy
sys.path[:0] = [os.environ["MICROCAP_ADDON_PARENT"], os.environ["MICROCAP_BUILD"]]
addon_utils.enable("microcap_blender", default_set=True)
from microcap_blender import armature, live

def ours():  # the native threads MicroCap starts are named microcap-*
    names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
    return sorted(n for n in names if n.startswith("microcap"))

def run():
    out = {"threads_before": ours()}
    arm = armature.create_hanim_armature(name="LiveRig")
    live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")
    live.tick()
    out["threads_live"] = ours()
    if os.environ["MICROCAP_MODE"] == "undo":
        # Memfile undo rebuilds the objects, so Python references to them die. A timer has no
        # window in its context: give it the window, as a click on Edit > Undo would have.
        window = bpy.context.window_manager.windows[0]
        with bpy.context.temp_override(window=window, screen=window.screen):
            bpy.ops.ed.undo_push(message="before the move")
            bpy.data.objects["LiveRig"].location.x = 1.0
            bpy.ops.ed.undo_push(message="moved")
            out["undo_poll"] = bpy.ops.ed.undo.poll()
            out["before_undo_x"] = bpy.data.objects["LiveRig"].location.x
            bpy.ops.ed.undo()
        out["after_undo_x"] = bpy.data.objects["LiveRig"].location.x
        out["ticks_after_undo"] = sum(live.tick() is not None for _ in range(3))
        out["running_after_undo"] = live.is_running()
        live.stop_live()
    else:
        other = os.path.join(os.environ["MICROCAP_TMP"], "other.blend")
        bpy.ops.wm.save_as_mainfile(filepath=other, copy=True)
        bpy.ops.wm.open_mainfile(filepath=other)
        out["running_after_load"] = live.is_running()
        out["timer_after_load"] = bpy.app.timers.is_registered(live.tick)
        out["message_after_load"] = live.live_status()["message"]
        out["threads_after_load"] = ours()
        arm = bpy.data.objects["LiveRig"]
        out["restart"] = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")["running"]
        live.stop_live()
    out["threads_end"] = ours()
    with open(os.path.join(os.environ["MICROCAP_TMP"], "result.json"), "w") as f:
        json.dump(out, f)

if bpy.app.background:
    run()
else:  # in a window: once it is up, then quit
    def in_window():
        try:
            run()
        finally:
            bpy.ops.wm.quit_blender()
    bpy.app.timers.register(in_window, first_interval=1.0)
"""


def run_child(tmp_path, mode, window=False):
    env = dict(os.environ, MICROCAP_MODE=mode, MICROCAP_TMP=str(tmp_path),
               MICROCAP_ADDON_PARENT=os.path.dirname(os.path.dirname(os.path.abspath(microcap_blender.__file__))),
               MICROCAP_BUILD=os.path.dirname(os.path.dirname(os.path.abspath(microcap.__file__))))
    blender = [bpy.app.binary_path, "--factory-startup", "--python-expr", CHILD]
    if window:
        env.pop("DISPLAY", None)
        command = ["xvfb-run", "-a", "-s", "-screen 0 1024x768x24"] + blender
    else:
        command = blender[:1] + ["-b", "--python-exit-code", "1"] + blender[1:]
    run = subprocess.run(command, env=env, capture_output=True, text=True, timeout=180)
    result = tmp_path / "result.json"
    assert run.returncode == 0 and result.exists(), (run.stdout + run.stderr)[-3000:]
    out = json.loads(result.read_text())
    print(f"\nlive, {mode}: {out}")
    assert out["threads_before"] == [] and out["threads_live"] == ["microcap-source"]
    assert out["threads_end"] == []
    return out


def test_loading_another_file_stops_live(tmp_path):
    out = run_child(tmp_path, "load")
    assert not out["running_after_load"] and not out["timer_after_load"]
    assert "another file is being loaded" in out["message_after_load"]
    assert out["threads_after_load"] == []
    assert out["restart"]


def test_undo_while_live(tmp_path):
    # Undo needs a window (in blender -b the undo operators do not run): Blender's window under Xvfb.
    if shutil.which("xvfb-run") is None:
        pytest.skip("undo needs Blender's window and xvfb-run is not installed (package xvfb; scripts/setup.sh installs it)")
    out = run_child(tmp_path, "undo", window=True)
    assert out["undo_poll"] and out["before_undo_x"] == 1.0 and out["after_undo_x"] == 0.0
    assert out["ticks_after_undo"] == 3 and out["running_after_undo"]
