# SPDX-License-Identifier: GPL-3.0-or-later
"""The Blender side of scripts/live.sh, run in Blender's window (not -b):

    blender build/character.blend --python scripts/live_session.py -- --url URL
        [--build build/python] [--countdown 1.0] [--screenshot FILE --after S [--status FILE]]

Enables the MicroCap add-on from addon/ (the native package from --build), points the panel at
the source URL and the reference character's armature, opens the 3D view's sidebar on the
MicroCap tab, starts live driving as the panel's Start button does, and once the first samples
arrive starts a T-pose calibration with a countdown (the simulator holds a T-pose first). All of
it from bpy.app.timers, so Blender's window stays responsive.

--screenshot: S seconds after live started, saves a screenshot of the window, writes the live
status with the mapped bones' rotations at two instants a second apart (--status, JSON) and
quits Blender: how tests and docs pictures use it.
"""
import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
parser = argparse.ArgumentParser(prog="live_session.py")
parser.add_argument("--url", required=True)
parser.add_argument("--build", default=os.path.join(ROOT, "build", "python"))
parser.add_argument("--countdown", type=float, default=1.0, help="seconds before calibrating")
parser.add_argument("--screenshot", metavar="FILE")
parser.add_argument("--after", type=float, default=10.0, metavar="S")
parser.add_argument("--status", metavar="FILE")
args = parser.parse_args(argv)
for path in (os.path.join(ROOT, "addon"), os.path.abspath(args.build)):
    if path not in sys.path:
        sys.path.insert(0, path)

import addon_utils  # noqa: E402
import bpy  # noqa: E402

MODULE = "microcap_blender"
state = {"started": None, "calibrating": False, "first_pose": None}


def say(message):
    print(f"live_session: {message}", flush=True)


def fail(message):
    say(message)
    if args.status:
        with open(args.status, "w") as f:
            json.dump({"error": message}, f)
    if args.screenshot:
        bpy.ops.wm.quit_blender()


def views():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                yield area


def show_sidebar():
    """The 3D views' sidebar open on the MicroCap tab (where Blender lets a script pick the tab:
    Region.active_panel_category, once the sidebar has been drawn)."""
    for area in views():
        area.spaces.active.show_region_ui = True
        for region in area.regions:
            if region.type == "UI" and hasattr(region, "active_panel_category"):
                try:
                    region.active_panel_category = "MicroCap"
                except (TypeError, AttributeError, ValueError):
                    pass


def follow(arm):
    """Keeps the walking character in view: the views look at its root bone from 4 m."""
    root = arm.pose.bones[0]
    target = arm.matrix_world @ root.head
    for area in views():
        r3d = area.spaces.active.region_3d
        r3d.view_location = (target.x, target.y, 0.9)
        r3d.view_distance = 4.5


def bone_rotations(live):
    s = live._session
    if s is None:
        return {}
    obj = bpy.data.objects.get(s.armature_name)
    return {n: list(obj.pose.bones[n].rotation_quaternion) for n in s.bones} if obj else {}


def start():
    from microcap_blender import character, live
    if addon_utils.enable(MODULE, default_set=True) is None:  # it printed why
        fail("the add-on did not enable (see above)")
        return None
    arm = character.find_character()
    if arm is None:
        fail(f"no character armature in {bpy.data.filepath or 'this file'}")
        return None
    # build/character.blend is written as a library (objects without a scene): link them in.
    for obj in [arm] + list(arm.children):
        if obj.name not in bpy.context.scene.objects:
            bpy.context.scene.collection.objects.link(obj)
    st = bpy.context.scene.microcap
    st.url = args.url
    st.armature = arm
    show_sidebar()
    try:
        # The panel's Start button.
        bpy.ops.microcap.live_start(url=args.url, armature=arm.name, mapping="auto")
    except RuntimeError as exc:
        fail(f"live did not start: {exc}")
        return None
    state["started"] = time.monotonic()
    say(f"live: {args.url} driving '{arm.name}'; waiting for the simulator's samples")
    bpy.app.timers.register(watch, first_interval=0.2)
    return None


def watch():
    from microcap_blender import live
    status = live.live_status()
    if not status["running"]:
        fail(f"live stopped: {status['message']}")
        return None
    show_sidebar()
    arm = bpy.data.objects.get(status["armature"])
    if arm is not None:
        follow(arm)
    if not state["calibrating"] and status["sensors"] and status["sensors"][0]["samples"] > 0:
        live.start_calibration("tpose", countdown_s=args.countdown)
        state["calibrating"] = True
        say(f"samples arriving from {len(status['sensors'])} sensors: hold the T-pose, "
            f"calibrating in {args.countdown:g} s")
    if args.screenshot:
        elapsed = time.monotonic() - state["started"]
        if state["first_pose"] is None and elapsed >= args.after - 1.0:
            state["first_pose"] = bone_rotations(live)
        if elapsed >= args.after:
            finish(status)
            return None
    return 0.1


def finish(status):
    from microcap_blender import live
    bpy.ops.screen.screenshot(filepath=os.path.abspath(args.screenshot))
    if args.status:
        keep = {k: status[k] for k in ("running", "state", "calibrated", "pose", "fps", "message",
                                       "work_ms", "latency_ms", "armature", "mapping") if k in status}
        keep["sensors"] = [{k: s[k] for k in ("sensor_id", "segment", "rate_hz", "missing", "quality")}
                           for s in status["sensors"]]
        keep["posed_ticks"] = live._session.posed_ticks if live._session else 0
        keep["pose_before"] = state["first_pose"]
        keep["pose_after"] = bone_rotations(live)
        with open(args.status, "w") as f:
            json.dump(keep, f, indent=1)
    say(f"screenshot: {args.screenshot}")
    live.stop_live()
    bpy.ops.wm.quit_blender()


bpy.app.timers.register(start, first_interval=0.5)
