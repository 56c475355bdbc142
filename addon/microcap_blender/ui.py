# SPDX-License-Identifier: GPL-3.0-or-later
"""The 3D view sidebar (N panel), tab "MicroCap": Live (source, armature, start / stop),
Mapping (auto-detect or load a preset into a joint -> bone table, edit it, save it as a preset),
Calibrate (pose, countdown, heading reset, Reset Headings for sensors without a shared world,
nudge), Sensors (per sensor: its segment with its state's icon, and its state in a word, or for
per-sensor worlds its heading offset and drift; its rate, missing count, age, latency and every
warning about it in its tooltip; per SlimeVR tracker: link, battery, last reconnect, details), Record & Bake, and Deform (split polygon groups, export the
take's deformed mesh as a point cache). Drawing only reads live.live_status() and the
scene's settings; every button is an operator of operators.py. Text is made to fit the sidebar
(panel_messages, measured with blf): the session's warnings one line per kind under the Live box,
each line's and each sensor row's full text in its tooltip."""
from __future__ import annotations

import bpy

from . import core, live, panel_messages

# How much narrower than the sidebar a line's text must be for Blender not to clip it (pixels at
# UI scale 1), measured on Blender 3.4's default sidebar (229 px with its tabs: a label in a box
# clips past 141 px of text, a line with an icon past 129 px); the panel's lines are made to fit.
TEXT_INSET_PX = 88
ICON_TEXT_INSET_PX = 104


def text_fits(context, icon: bool):
    """panel_messages' `fits` for this sidebar: the text measured with Blender's UI font (blf) at
    the UI scale, against the region's width (the default sidebar's without a region: a panel
    drawn outside a window)."""
    import blf
    prefs = context.preferences
    scale = getattr(prefs.system, "ui_scale", None) or prefs.view.ui_scale * prefs.system.pixel_size
    styles = prefs.ui_styles
    points = styles[0].widget.points if len(styles) else 11.0
    region = getattr(context, "region", None)
    width = region.width if region is not None and region.type == "UI" else panel_messages.SIDEBAR_DEFAULT_PX * scale
    room = width - (ICON_TEXT_INSET_PX if icon else TEXT_INSET_PX) * scale

    def fits(text: str) -> bool:
        blf.size(0, points * scale)
        return blf.dimensions(0, text)[0] <= room
    return fits


def draw_text(layout, text: str, fits, icon: str = "NONE") -> None:
    """`text` wrapped into labels that fit (panel_messages.wrap), the icon on the first."""
    for n, line in enumerate(panel_messages.wrap(text, fits)):
        layout.label(text=line, icon=icon if n == 0 else "NONE")


def draw_warnings(layout, context, status: dict) -> None:
    """One line per kind of warning (panel_messages.warning_lines), each a flat button whose
    tooltip (and, clicked, Blender's report) gives the full text."""
    lines = panel_messages.warning_lines(status, text_fits(context, icon=True), live.STALE_S)
    column = layout.column(align=True)
    for line in lines:
        row = column.row()
        row.alignment = "LEFT"
        row.operator("microcap.warning_detail", text=line.text, icon=line.icon, emboss=False).key = line.key


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "MicroCap"


class MICROCAP_PT_live(_Panel, bpy.types.Panel):
    bl_label = "MicroCap Live"
    bl_idname = "MICROCAP_PT_live"

    def draw(self, context):
        layout = self.layout
        st = context.scene.microcap
        if core.microcap is None:
            layout.label(text="Native module not loaded: see the add-on's preferences", icon="ERROR")
        status = live.live_status()
        col = layout.column()
        col.enabled = not status["running"]
        col.prop(st, "url")
        row = col.row(align=True)
        row.prop(st, "armature")
        row.operator("microcap.add_hanim_armature", text="", icon="ARMATURE_DATA")
        col.prop(st, "mapping")
        col.prop(st, "assignment")
        col.prop(st, "worlds")
        if status["running"]:
            layout.operator("microcap.live_stop", icon="PAUSE")
            fits = text_fits(context, icon=False)
            box = layout.box().column(align=True)
            # The source and armature are in the fields above (their tooltips hold them whole).
            draw_text(box, f"{status['state']}, {status['fps']:g} fps, {status['mapping']} mapping", fits)
            work, lat = status["work_ms"], status["latency_ms"]
            # Short enough for one line each: a line count changing from one redraw to the next
            # leaves the sub-panels below a redraw behind (drawn over the last lines).
            if work["count"]:
                draw_text(box, f"tick {work['median']:.1f} ms, p99 {work['p99']:.0f}", fits)
            if lat["count"]:
                draw_text(box, f"latency {lat['median']:.1f} ms, p99 {lat['p99']:.0f}", fits)
            if status["message"]:
                draw_text(box, status["message"], fits)
            draw_warnings(layout, context, status)
        else:
            layout.operator("microcap.live_start", icon="PLAY")
            if status["message"]:
                draw_text(layout, status["message"], text_fits(context, icon=True), icon="INFO")


class MICROCAP_PT_mapping(_Panel, bpy.types.Panel):
    bl_label = "Mapping"
    bl_parent_id = "MICROCAP_PT_live"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        st = context.scene.microcap
        arm = st.armature or context.active_object
        row = layout.row(align=True)
        row.operator("microcap.mapping_detect", icon="VIEWZOOM")
        row.operator("microcap.mapping_load", icon="IMPORT")
        if st.mapping_report:
            layout.label(text=st.mapping_report, icon="INFO")
        if not len(st.joint_bones):
            layout.label(text="Auto-detect or Load to edit the joints' bones")
            return
        col = layout.column(align=True)
        bones = arm.data if arm is not None and arm.type == "ARMATURE" else None
        for item in st.joint_bones:
            if bones is not None:
                col.prop_search(item, "bone", bones, "bones", text=item.joint)
            else:
                col.prop(item, "bone", text=item.joint)
        row = layout.row(align=True)
        row.prop(st, "preset_name", text="")
        row.operator("microcap.mapping_save", icon="FILE_TICK")


class MICROCAP_PT_calibrate(_Panel, bpy.types.Panel):
    bl_label = "Calibrate"
    bl_parent_id = "MICROCAP_PT_live"

    def draw(self, context):
        layout = self.layout
        st = context.scene.microcap
        status = live.live_status()
        layout.enabled = status["running"]
        row = layout.row(align=True)
        row.prop(st, "pose", expand=True)
        layout.prop(st, "countdown")
        if status.get("calibrated"):
            layout.label(text=f"Worlds: {status['worlds']}")
        if status.get("countdown_s") is not None:
            layout.label(text=f"Hold the {status['countdown_pose']}: {status['countdown_s']:.1f} s", icon="TIME")
            layout.operator("microcap.calibrate_cancel", icon="CANCEL")
        else:
            layout.operator("microcap.calibrate", icon="POSE_HLT")
        sub = layout.column()
        sub.enabled = bool(status.get("calibrated"))
        sub.operator("microcap.heading_reset", icon="ORIENTATION_GIMBAL")
        if status.get("worlds") == "per-sensor":
            sub.operator("microcap.reset_headings", icon="DRIVER_ROTATIONAL_DIFFERENCE")
        box = sub.box()
        box.prop(st, "nudge_sensor")
        box.prop(st, "nudge_axis")
        box.prop(st, "nudge_degrees")
        box.operator("microcap.nudge")


class MICROCAP_PT_sensors(_Panel, bpy.types.Panel):
    bl_label = "Sensors"
    bl_parent_id = "MICROCAP_PT_live"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        status = live.live_status()
        if not status["running"]:
            self._draw_take(context)
            return
        own = status.get("worlds") == "per-sensor"
        # Few columns, so they fit the default sidebar: the sensor (its state's icon and its
        # segment) and its state in a word, or with per-sensor worlds its heading offset and
        # drift; its rate, missing, age, latency and every warning about it in full are its
        # name's tooltip.
        heads = ("Sensor",) + (("Heading", "Drift") if own else ("State",))
        column = self.layout.column(align=True)
        for cell, head in zip(_table_row(column, len(heads)), heads):
            cell.label(text=head)
        rows = {r["sensor_id"]: r for r in panel_messages.sensor_rows(status, live.STALE_S)}
        for s in status["sensors"]:
            row = rows[s["sensor_id"]]
            if own:
                texts = [f"{s['heading_deg']:+.1f}°" if s["heading_deg"] is not None else "-",
                         f"{s['drift_deg_per_min']:+.1f}°/min" if s["drift_deg_per_min"] is not None else "-"]
            else:
                texts = [row["state"]]
            first, *cells = _table_row(column, len(heads))
            first.alignment = "LEFT"
            first.operator("microcap.warning_detail", text=row["label"], icon=row["icon"],
                           emboss=False).key = f"sensor:{s['sensor_id']}"
            for cell, text in zip(cells, texts):
                cell.label(text=text)
        if status["connections"]:  # devices that keep a connection: SlimeVR trackers
            box = self.layout.box()
            table = box.grid_flow(columns=4, row_major=True, align=True)
            for head in ("Tracker", "Link", "Battery", "Reconnect"):
                table.label(text=head)
            for c in status["connections"]:
                table.label(text=c["name"], icon="LINKED" if c["connected"] else "UNLINKED")
                table.label(text=c["link"])
                table.label(text=c["battery"])
                table.label(text=c["reconnect"])
            details = box.column(align=True)
            details.scale_y = 0.8
            for c in status["connections"]:
                details.label(text=f"{c['name']}: {c['details']}")


    def _draw_take(self, context):
        """Not live: the take's sensors assigned from its pose and motion (Assign Sensors)."""
        st = context.scene.microcap
        layout = self.layout
        layout.label(text="Not live")
        layout.prop(st, "take_path")
        layout.operator("microcap.assign_sensors")
        column = layout.column(align=True)
        column.scale_y = 0.8
        for line in st.assign_report.splitlines()[:16]:
            column.label(text=line)


def _table_row(layout, count: int) -> list:
    """The `count` cells of one Sensors table row: the first 0.6 of the width (an icon and a
    segment's name), the others sharing the rest alike (nested splits: each takes its share of
    what is left)."""
    split = layout.split(factor=0.6 if count == 2 else 0.44, align=True)
    cells, rest = [split.row(align=True)], split
    for n in range(1, count - 1):
        rest = rest.split(factor=1.0 / (count - n), align=True)
        cells.append(rest.row(align=True))
    cells.append(rest.row(align=True))
    return cells


class MICROCAP_PT_record(_Panel, bpy.types.Panel):
    bl_label = "Record & Bake"
    bl_parent_id = "MICROCAP_PT_live"

    def draw(self, context):
        layout = self.layout
        st = context.scene.microcap
        status = live.live_status()
        row = layout.row()
        row.enabled = status["running"]
        if status.get("recording"):
            row.operator("microcap.record_stop", icon="SNAP_FACE")
            layout.label(text=status["take_path"])
        else:
            row.operator("microcap.record_start", icon="REC")
        layout.prop(st, "take_path")
        layout.prop(st, "bake_calibration")
        layout.prop(st, "worlds")
        layout.prop(st, "reduce_error_deg")
        layout.operator("microcap.bake", icon="ACTION")


class MICROCAP_PT_deform(_Panel, bpy.types.Panel):
    bl_label = "Deform"
    bl_parent_id = "MICROCAP_PT_live"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        layout.label(text=f"Mesh: {obj.name}" if obj is not None and obj.type == "MESH"
                     else "Mesh: the one the armature deforms", icon="MESH_DATA")
        layout.operator("microcap.split_polygon_groups", icon="MOD_EXPLODE")
        row = layout.row(align=True)
        row.operator("microcap.export_mesh_cache", text="Export PC2", icon="EXPORT").format = "pc2"
        row.operator("microcap.export_mesh_cache", text="Export MDD").format = "mdd"


classes = (MICROCAP_PT_live, MICROCAP_PT_mapping, MICROCAP_PT_calibrate, MICROCAP_PT_sensors, MICROCAP_PT_record, MICROCAP_PT_deform)


# Blender's own helper: registers in order, unregisters in reverse.
register, unregister = bpy.utils.register_classes_factory(classes)
