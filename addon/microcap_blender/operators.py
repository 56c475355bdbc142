# SPDX-License-Identifier: GPL-3.0-or-later
"""Thin operators over the plain functions (live.py, bake.py, armature.py). Each takes its
inputs from its own properties, falling back to the panel's settings (Scene.microcap) where a
property is left empty, calls one function, and turns the add-on's errors into
self.report({'ERROR'}, message) + CANCELLED (the functions raise before changing anything, so
the scene is left as it was)."""
from __future__ import annotations

import os

import bpy
from bpy.props import EnumProperty, FloatProperty, FloatVectorProperty, StringProperty

from . import live
from .armature import require_armature
from .core import CoreUnavailable
from .errors import MicroCapBlenderError
from .properties import BAKE_CALIBRATION, POSES, WORLDS

_FAILURES = (MicroCapBlenderError, CoreUnavailable)


def _settings(context):
    return context.scene.microcap


def _armature(context, name: str):
    """The object named `name`, else the panel's armature, else the active object (checked by
    the functions: a mesh raises NotAnArmatureError there)."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            from .errors import NotAnArmatureError
            raise NotAnArmatureError(f"there is no object '{name}' in this file")
        return obj
    return _settings(context).armature or context.active_object


class _MicroCapOperator:
    def run(self, context):
        raise NotImplementedError

    def execute(self, context):
        try:
            message = self.run(context)
        except _FAILURES as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if message:
            self.report({"INFO"}, message)
        return {"FINISHED"}


class MICROCAP_OT_live_start(_MicroCapOperator, bpy.types.Operator):
    """Connect to the sensor source and drive the armature live"""
    bl_idname = "microcap.live_start"
    bl_label = "Start Live"
    bl_options = {"REGISTER"}

    url: StringProperty(name="Source", default="", description="Source URL (empty: the panel's)")
    armature: StringProperty(name="Armature", default="", description="Object name (empty: the panel's or the active object)")
    mapping: StringProperty(name="Mapping", default="", description="Preset, file or 'auto' (empty: the panel's)")
    assignment: StringProperty(name="Sensors", default="", description="ID=SEGMENT, ... (empty: the panel's)")

    def run(self, context):
        st = _settings(context)
        obj = _armature(context, self.armature)
        status = live.start_live(obj, self.url or st.url, self.mapping or st.mapping or "auto",
                                 self.assignment or st.assignment or None, scene=context.scene,
                                 worlds=st.worlds)
        return f"live: {status['url']} driving '{status['armature']}' ({status['mapping']} mapping)"


class MICROCAP_OT_live_stop(_MicroCapOperator, bpy.types.Operator):
    """Stop driving the armature and close the source"""
    bl_idname = "microcap.live_stop"
    bl_label = "Stop Live"
    bl_options = {"REGISTER"}

    def run(self, context):
        final = live.stop_live()
        return "live stopped" + (f"; take saved: {final['take_path']}" if final and final.get("recording") else "")


class MICROCAP_OT_calibrate(_MicroCapOperator, bpy.types.Operator):
    """Calibrate on the pose after a countdown"""
    bl_idname = "microcap.calibrate"
    bl_label = "Calibrate"
    bl_options = {"REGISTER"}

    pose: EnumProperty(name="Pose", items=POSES + (("PANEL", "Panel's", "The panel's pose"),), default="PANEL")
    countdown: FloatProperty(name="Countdown", default=-1.0, description="Seconds (negative: the panel's)")

    def run(self, context):
        st = _settings(context)
        pose = st.pose if self.pose == "PANEL" else self.pose
        countdown = st.countdown if self.countdown < 0 else self.countdown
        status = live.start_calibration(pose, countdown)
        return status["message"]


class MICROCAP_OT_calibrate_cancel(_MicroCapOperator, bpy.types.Operator):
    """Cancel the calibration countdown"""
    bl_idname = "microcap.calibrate_cancel"
    bl_label = "Cancel Calibration"
    bl_options = {"REGISTER"}

    def run(self, context):
        live.cancel_calibration()
        return "calibration cancelled"


class MICROCAP_OT_heading_reset(_MicroCapOperator, bpy.types.Operator):
    """Make the performer's current facing the character's forward"""
    bl_idname = "microcap.heading_reset"
    bl_label = "Heading Reset"
    bl_options = {"REGISTER"}

    def run(self, context):
        return f"heading turned {live.heading_reset():.1f} degrees"


class MICROCAP_OT_reset_headings(_MicroCapOperator, bpy.types.Operator):
    """Re-align every sensor's own heading from the pose held for the last second, keeping the mountings"""
    bl_idname = "microcap.reset_headings"
    bl_label = "Reset Headings"
    bl_options = {"REGISTER"}

    def run(self, context):
        return live.reset_headings()["message"]


class MICROCAP_OT_nudge(_MicroCapOperator, bpy.types.Operator):
    """Turn one sensor's mounting by a small angle in its segment's frame"""
    bl_idname = "microcap.nudge"
    bl_label = "Nudge Sensor"
    bl_options = {"REGISTER"}

    sensor: StringProperty(name="Segment", default="", description="Segment or sensor (empty: the panel's)")
    axis: FloatVectorProperty(name="Axis", size=3, default=(0.0, 0.0, 0.0), description="(0, 0, 0): the panel's")
    degrees: FloatProperty(name="Degrees", default=0.0, description="0: the panel's")

    def run(self, context):
        st = _settings(context)
        axis = tuple(self.axis) if any(self.axis) else tuple(st.nudge_axis)
        sensor = self.sensor or st.nudge_sensor
        degrees = self.degrees or st.nudge_degrees
        live.nudge(sensor, axis, degrees)
        return f"nudged {sensor} by {degrees:g} degrees"


class MICROCAP_OT_record_start(_MicroCapOperator, bpy.types.Operator):
    """Record a take (raw samples and packets) beside the .blend file"""
    bl_idname = "microcap.record_start"
    bl_label = "Record"
    bl_options = {"REGISTER"}

    filepath: StringProperty(name="Take", subtype="FILE_PATH", default="",
                             description="Where (empty: beside the .blend, named after it and the time)")

    def run(self, context):
        path = live.start_recording(bpy.path.abspath(self.filepath) if self.filepath else None)
        return f"recording to {path}"


class MICROCAP_OT_record_stop(_MicroCapOperator, bpy.types.Operator):
    """Stop recording; the take becomes the one to bake"""
    bl_idname = "microcap.record_stop"
    bl_label = "Stop Recording"
    bl_options = {"REGISTER"}

    def run(self, context):
        path = live.stop_recording()
        _settings(context).take_path = path
        return f"take saved: {path}"


class MICROCAP_OT_bake(_MicroCapOperator, bpy.types.Operator):
    """Calibrate and solve a take and bake it onto the armature as an action in an NLA strip"""
    bl_idname = "microcap.bake"
    bl_label = "Bake Take"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Take", subtype="FILE_PATH", default="", description="Empty: the panel's")
    armature: StringProperty(name="Armature", default="")
    mapping: StringProperty(name="Mapping", default="")
    calibrate: EnumProperty(name="Calibrate", items=BAKE_CALIBRATION + (("PANEL", "Panel's", ""),), default="PANEL")
    reduce_error_deg: FloatProperty(name="Key reduction", default=-1.0, description="Negative: the panel's")
    worlds: EnumProperty(name="Worlds", items=WORLDS + (("PANEL", "Panel's", ""),), default="PANEL")

    def run(self, context):
        from . import bake
        from .errors import TakeNotFoundError
        st = _settings(context)
        path = bpy.path.abspath(self.filepath or st.take_path)
        if not path:
            raise TakeNotFoundError("no take given: record one or choose a take file")
        reduce = st.reduce_error_deg if self.reduce_error_deg < 0 else self.reduce_error_deg
        result = bake.bake_take(_armature(context, self.armature), path, self.mapping or st.mapping or "auto",
                                calibrate=st.bake_calibration if self.calibrate == "PANEL" else self.calibrate,
                                reduce_error_deg=reduce or None, scene=context.scene,
                                worlds=st.worlds if self.worlds == "PANEL" else self.worlds)
        return (f"baked '{result.action.name}': {result.frame_count} frames at {result.fps:g} fps, "
                f"{result.keys} keys")


class MICROCAP_OT_assign_sensors(_MicroCapOperator, bpy.types.Operator):
    """Find which segment each sensor of the take is on from the calibration pose and the motion
    after it, and write it into the take (microcap assign --auto)"""
    bl_idname = "microcap.assign_sensors"
    bl_label = "Assign Sensors"

    filepath: StringProperty(name="Take", subtype="FILE_PATH", default="", description="Empty: the panel's")
    pose: EnumProperty(name="Pose", items=POSES + (("PANEL", "Panel's", ""),), default="PANEL")

    def run(self, context):
        from .sensor_assignment import assign_take_sensors
        st = _settings(context)
        path = bpy.path.abspath(self.filepath or st.take_path)
        pose = st.bake_calibration if self.pose == "PANEL" else self.pose
        lines = assign_take_sensors(path, pose="tpose" if pose == "none" else pose)
        st.assign_report = "\n".join(lines)
        return f"{len(lines)} sensors assigned; least sure: {lines[0]}" if lines else "no sensors"


def _fill_table(st, resolved_bones) -> None:
    st.joint_bones.clear()
    for joint, bone in resolved_bones.items():
        row = st.joint_bones.add()
        row.joint, row.bone = joint, bone or ""


def _detect_into_table(context, armature_name: str) -> str:
    """Auto-detect's work: the best preset for the armature into the table and the Mapping
    field; returns (and keeps) its report."""
    from . import mapping
    st = _settings(context)
    found = mapping.auto_detect(require_armature(_armature(context, armature_name)))
    _fill_table(st, found.mapping.bones)
    st.mapping = found.preset
    st.mapping_report = found.report()
    return st.mapping_report


class MICROCAP_OT_mapping_detect(_MicroCapOperator, bpy.types.Operator):
    """Find the mapping preset that matches the most bones of the armature, fill the mapping
    table with it and report the joints it could not map"""
    bl_idname = "microcap.mapping_detect"
    bl_label = "Auto-detect"
    bl_options = {"REGISTER"}

    armature: StringProperty(name="Armature", default="")

    def run(self, context):
        return _detect_into_table(context, self.armature)


class MICROCAP_OT_mapping_load(_MicroCapOperator, bpy.types.Operator):
    """Fill the mapping table from the Mapping field's preset (or file), resolved to the armature"""
    bl_idname = "microcap.mapping_load"
    bl_label = "Load"
    bl_options = {"REGISTER"}

    armature: StringProperty(name="Armature", default="")

    def run(self, context):
        from . import mapping
        st = _settings(context)
        if not st.mapping or st.mapping == "auto":
            return _detect_into_table(context, self.armature)
        arm = require_armature(_armature(context, self.armature))
        resolved, missing = mapping.resolve(st.mapping, arm)
        _fill_table(st, resolved.bones)
        st.mapping_report = f"'{resolved.name}': {len(resolved.mapped)} of {len(resolved.bones)} joints mapped" + (
            "; missing bones: " + ", ".join(f"{b} (joint {j})" for j, b in missing.items()) if missing else "")
        return st.mapping_report


class MICROCAP_OT_mapping_save(_MicroCapOperator, bpy.types.Operator):
    """Save the mapping table as a user preset and use it"""
    bl_idname = "microcap.mapping_save"
    bl_label = "Save Preset"
    bl_options = {"REGISTER"}

    name: StringProperty(name="Name", default="", description="Empty: the panel's preset name")
    armature: StringProperty(name="Armature", default="")

    def run(self, context):
        from . import mapping
        from .errors import MappingError
        st = _settings(context)
        if not len(st.joint_bones):
            raise MappingError("the mapping table is empty: Auto-detect or Load a preset first")
        name = (self.name or st.preset_name).strip()
        if not name:
            raise MappingError("give the preset a name")
        table = mapping.Mapping(name=name, bones={r.joint: (r.bone or None) for r in st.joint_bones})
        arm = require_armature(_armature(context, self.armature))
        mapping.check(table, arm)  # every bone named is in the armature, something is mapped
        path = mapping.save_preset(table)
        st.mapping = os.path.splitext(os.path.basename(path))[0]
        return f"saved mapping preset '{st.mapping}': {path}"


def _skin_armature(context, name: str):
    """The armature for the Deform buttons: as _armature, except that an active mesh (the one
    to deform) leaves the panel's armature, or none, rather than standing for it."""
    arm = _armature(context, name)
    return _settings(context).armature if arm is not None and arm.type != "ARMATURE" else arm


def _skinned_mesh(context, name: str, armature_obj):
    """The mesh named `name`, else the active object if it is a mesh, else the one mesh whose
    Armature modifier follows `armature_obj` (the deform functions check the object's type)."""
    from .errors import SkinBindError
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise SkinBindError(f"there is no object '{name}' in this file")
        return obj
    active = context.active_object
    if active is not None and active.type == "MESH":
        return active
    skinned = [o for o in bpy.data.objects if o.type == "MESH" and armature_obj is not None and any(
        m.type == "ARMATURE" and m.object == armature_obj for m in o.modifiers)]
    if len(skinned) == 1:
        return skinned[0]
    where = f"armature '{armature_obj.name}'" if armature_obj is not None else "no armature"
    raise SkinBindError(f"select the mesh to use: {len(skinned)} meshes are deformed by {where}")


class _Progress:
    """progress(done, total) onto the window manager's progress bar (cursor), where there is one."""

    def __init__(self, context):
        self.wm = context.window_manager if context.window is not None else None
        self.started = False

    def __call__(self, done, total):
        if self.wm is None:
            return
        if not self.started:
            self.wm.progress_begin(0, max(1, total))
            self.started = True
        self.wm.progress_update(done)

    def end(self):
        if self.started:
            self.wm.progress_end()


class MICROCAP_OT_split_polygon_groups(_MicroCapOperator, bpy.types.Operator):
    """Move the mesh's rigid polygon groups (head, hands, feet...) into pieces parented to their
    bones, so the Armature modifier deforms only the blended part"""
    bl_idname = "microcap.split_polygon_groups"
    bl_label = "Split Polygon Groups"
    bl_options = {"REGISTER", "UNDO"}

    mesh: StringProperty(name="Mesh", default="", description="Object name (empty: the active mesh, or the "
                         "one mesh the armature deforms)")
    armature: StringProperty(name="Armature", default="")
    mapping: StringProperty(name="Mapping", default="", description="Preset, file or 'auto' (empty: the panel's)")
    threshold: FloatProperty(name="Rigid threshold", default=0.999, min=0.5, max=1.0,
                             description="A vertex with at least this weight on one bone rides it rigidly")

    def run(self, context):
        from . import deform
        st = _settings(context)
        arm = _skin_armature(context, self.armature)
        obj = _skinned_mesh(context, self.mesh, arm)
        pieces = deform.split_polygon_groups(obj, arm, mapping=self.mapping or st.mapping or "auto",
                                             threshold=self.threshold)
        if not pieces:
            return f"'{obj.name}' has no rigid polygon groups: nothing split"
        return f"split {len(pieces)} polygon groups off '{obj.name}': " + ", ".join(p.name for p in pieces)


class MICROCAP_OT_export_mesh_cache(_MicroCapOperator, bpy.types.Operator):
    """Solve the take and write the mesh deformed natively, frame by frame, into a point cache
    (PC2 or MDD) without evaluating the scene; optionally play it back with a Mesh Cache modifier"""
    bl_idname = "microcap.export_mesh_cache"
    bl_label = "Export Mesh Cache"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Cache", subtype="FILE_PATH", default="",
                             description="Where (empty: beside the take, named after it)")
    take: StringProperty(name="Take", subtype="FILE_PATH", default="", description="Empty: the panel's")
    mesh: StringProperty(name="Mesh", default="")
    armature: StringProperty(name="Armature", default="")
    mapping: StringProperty(name="Mapping", default="")
    format: EnumProperty(name="Format", items=(("pc2", "PC2", "Blender's point cache"),
                                               ("mdd", "MDD", "LightWave's point cache")), default="pc2")
    calibrate: EnumProperty(name="Calibrate", items=BAKE_CALIBRATION + (("PANEL", "Panel's", ""),), default="PANEL")
    add_modifier: bpy.props.BoolProperty(name="Play it back", default=True,
                                         description="Add a Mesh Cache modifier reading it (and turn the "
                                                     "Armature modifier off)")

    def run(self, context):
        from . import bake, deform
        from .errors import TakeNotFoundError
        st = _settings(context)
        take = bpy.path.abspath(self.take or st.take_path)
        if not take:
            raise TakeNotFoundError("no take given: record one or choose a take file")
        if not os.path.exists(take):
            raise TakeNotFoundError(f"take '{take}' does not exist")
        arm = _skin_armature(context, self.armature)
        obj = _skinned_mesh(context, self.mesh, arm)
        path = bpy.path.abspath(self.filepath) if self.filepath else (
            os.path.splitext(take)[0] + f".{obj.name}.{self.format}")
        skin = deform.bind_mesh(obj, arm, mapping=self.mapping or st.mapping or "auto", normals=False)
        solved = bake.solve_take(take, st.bake_calibration if self.calibrate == "PANEL" else self.calibrate,
                                 worlds=st.worlds)
        progress = _Progress(context)
        try:
            result = deform.export_point_cache(obj, arm, solved.motion, path, self.format, skin=skin,
                                               progress=progress, scene=context.scene)
        finally:
            progress.end()
        if self.add_modifier:
            deform.add_mesh_cache(obj, result.path, frame_start=result.frame_start)
        return (f"wrote {result.path}: {result.frame_count} frames of {result.vertex_count} vertices "
                f"at {result.fps:g} fps in {result.seconds:.1f} s")


class MICROCAP_OT_add_hanim_armature(_MicroCapOperator, bpy.types.Operator):
    """Add MicroCap's H-Anim LOA-1 reference armature"""
    bl_idname = "microcap.add_hanim_armature"
    bl_label = "H-Anim Reference Armature"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        from .armature import create_hanim_armature
        obj = create_hanim_armature()
        _settings(context).armature = obj
        return f"added '{obj.name}'"


class MICROCAP_OT_warning_detail(bpy.types.Operator):
    """The full text behind one of the panel's short lines (a kind of warning, a sensor's row):
    its tooltip, and on a click the same text in Blender's report (the Info editor keeps it)"""
    bl_idname = "microcap.warning_detail"
    bl_label = "Warning Detail"
    bl_options = {"INTERNAL"}

    key: StringProperty(name="Key", default="", options={"HIDDEN", "SKIP_SAVE"},
                        description="panel_messages.detail's key: kind:KIND, note:N or sensor:ID")

    @classmethod
    def description(cls, _context, properties):
        return _warning_detail(properties.key) or "No warning"

    def execute(self, _context):
        text = _warning_detail(self.key)
        for line in text.splitlines():
            self.report({"WARNING"}, line)
        return {"FINISHED"}


def _warning_detail(key: str) -> str:
    from . import panel_messages
    return panel_messages.detail(live.live_status(), key, live.STALE_S)


classes = (MICROCAP_OT_live_start, MICROCAP_OT_live_stop, MICROCAP_OT_calibrate,
           MICROCAP_OT_calibrate_cancel, MICROCAP_OT_heading_reset, MICROCAP_OT_reset_headings, MICROCAP_OT_nudge,
           MICROCAP_OT_record_start, MICROCAP_OT_record_stop, MICROCAP_OT_bake,
           MICROCAP_OT_assign_sensors,
           MICROCAP_OT_mapping_detect, MICROCAP_OT_mapping_load, MICROCAP_OT_mapping_save,
           MICROCAP_OT_split_polygon_groups, MICROCAP_OT_export_mesh_cache, MICROCAP_OT_add_hanim_armature,
           MICROCAP_OT_warning_detail)


# Blender's own helper: registers in order, unregisters in reverse.
register, unregister = bpy.utils.register_classes_factory(classes)
