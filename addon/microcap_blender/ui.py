# SPDX-License-Identifier: GPL-3.0-or-later
"""The 3D view sidebar (N panel), tab "MicroCap": Live (source, armature, start / stop),
Mapping (auto-detect or load a preset into a joint -> bone table, edit it, save it as a preset),
Calibrate (pose, countdown, heading reset, Reset Headings for sensors without a shared world,
nudge), Sensors (per sensor: rate, missing, age, latency, calibration quality, and for per-sensor
worlds heading offset and drift; per SlimeVR tracker: link, battery, last reconnect, details), Record & Bake, and Deform (split polygon groups, export the
take's deformed mesh as a point cache). Drawing only reads live.live_status() and the
scene's settings; every button is an operator of operators.py."""
from __future__ import annotations

import bpy

from . import core, live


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
            box = layout.box()
            box.label(text=f"{status['state']}: {status['url']}")
            box.label(text=f"'{status['armature']}' ({status['mapping']}), {status['fps']:g} fps")
            work, lat = status["work_ms"], status["latency_ms"]
            if work["count"]:
                box.label(text=f"work/tick {work['median']:.2f} ms (p99 {work['p99']:.2f})")
            if lat["count"]:
                box.label(text=f"latency {lat['median']:.1f} ms (p99 {lat['p99']:.1f})")
            if status["message"]:
                box.label(text=status["message"])
        else:
            layout.operator("microcap.live_start", icon="PLAY")
            if status["message"]:
                layout.label(text=status["message"], icon="INFO")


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
        for w in status.get("warnings", [])[:4]:
            layout.label(text=w, icon="ERROR")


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
        heads = ("Sensor", "Rate", "Missing", "Age", "Latency", "Quality") + (("Heading", "Drift") if own else ())
        grid = self.layout.grid_flow(columns=len(heads), row_major=True, align=True)
        for head in heads:
            grid.label(text=head)
        for s in status["sensors"]:
            grid.label(text=f"{s['sensor_id']} {s['segment'] or '-'}")
            grid.label(text=f"{s['rate_hz']:.0f} Hz")
            grid.label(text=str(s["missing"]))
            grid.label(text=f"{s['age_s'] * 1000:.0f} ms" if s["age_s"] >= 0 else "-")
            grid.label(text=f"{s['latency_ms']:.1f} ms" if s["latency_ms"] is not None else "-")
            grid.label(text=s["quality"])
            if own:
                grid.label(text=f"{s['heading_deg']:+.1f}°" if s["heading_deg"] is not None else "-")
                grid.label(text=f"{s['drift_deg_per_min']:+.1f}°/min" if s["drift_deg_per_min"] is not None else "-")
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
