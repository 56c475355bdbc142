# SPDX-License-Identifier: GPL-3.0-or-later
"""The Blender side of scripts/panel_screenshot.sh, run in Blender's window (not -b):

    blender --enable-event-simulate FILE.blend --python scripts/panel_screenshot.py -- --url URL
        --out docs/images/panel-warnings.png [--status FILE] [--build build/python]

Enables the add-on, adds the H-Anim reference armature and starts live driving it from URL with
every default suit sensor assigned (the simulator sends only some of them), calibrates on a second
of walking (so the sensors moved in the pose), and saves the 3D view's sidebar, open on the
MicroCap tab with the Sensors panel open, cropped to the sidebar. --status writes the warning
lines as panel_messages made them, each one's width (blf) beside the room it had (room_px).

Blender 3.4 has no Region.active_panel_category: the tab is clicked (Window.event_simulate, hence
--enable-event-simulate) until the Live panel draws."""
import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
parser = argparse.ArgumentParser(prog="panel_screenshot.py")
parser.add_argument("--url", required=True)
parser.add_argument("--out", required=True)
parser.add_argument("--status")
parser.add_argument("--build", default=os.path.join(ROOT, "build", "python"))
parser.add_argument("--walk", type=float, default=float(os.environ.get("PANEL_WALK_S", 7.0)), help="seconds of samples before calibrating")
args = parser.parse_args(argv)
for path in (os.path.join(ROOT, "addon"), os.path.abspath(args.build)):
    if path not in sys.path:
        sys.path.insert(0, path)

import addon_utils  # noqa: E402
import bpy  # noqa: E402
import numpy as np  # noqa: E402

state = {"first_sample": None, "calibrated": None, "clicks": 0, "clicked": -1.0, "drawn": -2.0, "deadline": time.monotonic() + float(os.environ.get("PANEL_GIVE_UP_S", 180))}


def arrange_panels():
    """The picture's panels: Live (with the warnings) and the Sensors table open, the rest closed
    (registered again with those defaults); the Live panel notes when it draws (its tab shows)."""
    from microcap_blender import ui
    ui.unregister()
    for panel in (ui.MICROCAP_PT_calibrate, ui.MICROCAP_PT_record):
        panel.bl_options = {"DEFAULT_CLOSED"}
    ui.MICROCAP_PT_sensors.bl_options = set()
    draw = ui.draw_warnings  # looked up by the Live panel's draw on every call

    def draw_noting(*args):
        state["drawn"] = time.monotonic()
        draw(*args)
    ui.draw_warnings = draw_noting
    ui.register()


def say(message):
    print(f"panel_screenshot: {message}", flush=True)


def write_status(status: dict) -> None:
    if args.status:
        with open(args.status, "w") as f:
            json.dump(status, f, indent=1)


def fail(message):
    say(message)
    write_status({"error": message})
    bpy.ops.wm.quit_blender()


def sidebar():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        return window, area, region
    return None, None, None


def start():
    from microcap_blender import armature
    if addon_utils.enable("microcap_blender", default_set=True) is None:
        fail("the add-on did not enable (see above)")
        return None
    arrange_panels()
    arm = armature.create_hanim_armature()
    window, area, region = sidebar()
    area.spaces.active.show_region_ui = True
    bpy.context.scene.microcap.url = args.url
    bpy.context.scene.microcap.armature = arm
    try:
        bpy.ops.microcap.live_start(url=args.url, armature=arm.name, mapping="hanim")
    except RuntimeError as exc:
        fail(f"live did not start: {exc}")
        return None
    say(f"live: {args.url} driving '{arm.name}'")
    bpy.app.timers.register(watch, first_interval=0.3)
    return None


def show_tab():
    """The sidebar on the MicroCap tab: set where Blender lets a script, else its tab clicked
    (the tabs run down the region's right edge: Item, Tool, View, then the add-ons')."""
    window, area, region = sidebar()
    if state["drawn"] > state["clicked"]:
        return True  # drawn since the last click: on the tab
    if time.monotonic() - state["clicked"] < 0.5:
        return False  # let the click's redraw happen
    state["clicked"] = time.monotonic()
    if hasattr(region, "active_panel_category"):
        region.active_panel_category = "MicroCap"
    else:
        x = region.x + region.width - 11
        y = region.y + region.height - 100 - 10 * (state["clicks"] % 30)
        window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        window.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
        window.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=y)
        # Park the pointer over the viewport: no tooltip or highlight in the picture.
        window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=region.x - 200, y=y)
        state["clicks"] += 1
    area.tag_redraw()
    return False


def watch():
    from microcap_blender import live
    status = live.live_status()
    if not status["running"]:
        fail(f"live stopped: {status['message']}")
        return None
    if time.monotonic() > state["deadline"]:
        bpy.ops.screen.screenshot(filepath=os.path.abspath(args.out) + ".failed.png")
        fail("gave up after 180 s (no samples, or the MicroCap tab never drew)")
        return None
    on_tab = show_tab()
    if state["first_sample"] is None and any(s["samples"] for s in status["sensors"]):
        state["first_sample"] = time.monotonic()
        say(f"samples arriving; calibrating after {args.walk:g} s of them")
    if state["first_sample"] and state["calibrated"] is None and \
            time.monotonic() - state["first_sample"] >= args.walk:
        live.calibrate_now("tpose", 1.0)
        state["calibrated"] = time.monotonic()
        say(live.live_status()["message"])
    if state["calibrated"] and on_tab and time.monotonic() - state["calibrated"] > 4.0:
        finish(live.live_status())
        return None
    return 0.1


def crop_to_sidebar(path, region):
    """The screenshot cut down to the sidebar (the window's full picture is large)."""
    image = bpy.data.images.load(path)
    w, h = image.size
    pixels = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(h, w, 4)
    x0, y0 = region.x, region.y  # from the window's bottom left, as the image's rows
    cut = np.ascontiguousarray(pixels[y0:y0 + region.height, x0:x0 + region.width])
    out = bpy.data.images.new("panel", region.width, region.height)
    out.pixels.foreach_set(cut.ravel())
    out.filepath_raw = path
    out.file_format = "PNG"
    out.save()


def finish(status):
    from microcap_blender import live, panel_messages, ui
    window, area, region = sidebar()
    out = os.path.abspath(args.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    bpy.ops.screen.screenshot(filepath=out)
    crop_to_sidebar(out, region)
    if args.status:
        import blf
        context = type("Context", (), {"preferences": bpy.context.preferences, "region": region})()
        lines = panel_messages.warning_lines(status, ui.text_fits(context, icon=True), live.STALE_S)
        scale = bpy.context.preferences.system.ui_scale
        blf.size(0, bpy.context.preferences.ui_styles[0].widget.points * scale)
        write_status({"blender": bpy.app.version_string, "region_width": region.width,
                      "room_px": region.width - ui.ICON_TEXT_INSET_PX * scale,
                      "lines": [{"text": line.text, "width_px": blf.dimensions(0, line.text)[0],
                                 "key": line.key,
                                 "detail": panel_messages.detail(status, line.key, live.STALE_S)}
                                for line in lines],
                      "warnings": status["warnings"], "message": status["message"]})
    say(f"screenshot: {out} ({os.path.getsize(out)} bytes)")
    live.stop_live()
    bpy.ops.wm.quit_blender()


bpy.app.timers.register(start, first_interval=0.5)
