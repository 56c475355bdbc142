# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's settings: one PropertyGroup on each scene, bpy.types.Scene.microcap. Registered
and removed by register() / unregister() (the property first removed, then the class)."""
from __future__ import annotations

import bpy
from bpy.props import (CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty, PointerProperty,
                       StringProperty)

POSES = (("tpose", "T-pose", "Arms straight out to the sides, palms down"),
         ("npose", "N-pose", "Arms hanging at the sides, palms facing the thighs"))
WORLDS = (("auto", "Auto", "Each sensor its own heading where the protocol or the sensor says it has no "
                              "magnetometer (SlimeVR, BNO08x-RVC, flagged MicroCap records), else one shared world"),
          ("shared", "Shared", "Every sensor reports in one world (magnetometers, e.g. Xsens)"),
          ("per-sensor", "Per sensor", "Every sensor has its own heading (no magnetometer)"))
BAKE_CALIBRATION = POSES + (("none", "None", "Use the calibration stored in the take"),)


def mapping_suggestions(_self, _context, edit_text):
    """The Mapping field's list (a search-enabled text field, so a preset is picked from the
    list while a mapping file's path or a name typed by hand still works): "auto", then the
    bundled and user presets (mapping.list_presets), each with its display name; filtered by
    what is typed."""
    from . import mapping
    items = [("auto", "Auto-detect: the preset matching the most bones")]
    try:
        presets = mapping.list_presets()
    except OSError:
        presets = {}
    for name, path in presets.items():
        try:
            label = mapping.load_preset(path).name
        except Exception:  # a broken user preset: still listed, its error shows when used
            label = "mapping preset"
        items.append((name, label))
    typed = (edit_text or "").strip().lower()
    return [item for item in items if not typed or typed in item[0].lower() or typed in item[1].lower()]


class MicroCapJointBone(bpy.types.PropertyGroup):
    """One row of the mapping table the panel edits: an H-Anim joint and the bone it drives."""
    joint: StringProperty(name="Joint")
    bone: StringProperty(name="Bone", description="The armature's bone this joint drives (empty: none)")


def _is_armature(_self, obj):
    return obj is not None and obj.type == "ARMATURE"


class MicroCapSettings(bpy.types.PropertyGroup):
    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                              description="The armature the sensors drive (default: the active object)")
    url: StringProperty(name="Source", default="udp://127.0.0.1:6970?protocol=microcap",
                        description="udp://HOST:PORT, serial:///dev/ttyUSB0?baud=921600, file://PATH, "
                                    "usb://VID:PID or hid://VID:PID, with ?protocol=microcap|xbus|"
                                    "bno08x-rvc|slimevr")
    mapping: StringProperty(name="Mapping", default="auto", search=mapping_suggestions,
                            search_options={"SUGGESTION", "SORT"},
                            description="A mapping preset (pick one from the list: hanim, mixamo, "
                                        "rigify_deform, ..., your saved presets), a mapping file, "
                                        "or 'auto' to detect it from the bone names")
    assignment: StringProperty(name="Sensors", default="",
                               description="Which segment each sensor id is on: ID=SEGMENT, ... "
                                           "(empty: MicroCap's default suit order, ids 0-15)")
    pose: EnumProperty(name="Pose", items=POSES, default="tpose")
    worlds: EnumProperty(name="Worlds", items=WORLDS, default="auto",
                         description="Whether the sensors share one world or each has its own heading")
    countdown: FloatProperty(name="Countdown", default=3.0, min=0.0, max=30.0, unit="TIME_ABSOLUTE",
                             description="Seconds to get into the pose before calibrating")
    nudge_sensor: StringProperty(name="Segment", default="l_forearm",
                                 description="The segment (or sensor name) whose mounting to turn")
    nudge_axis: FloatVectorProperty(name="Axis", size=3, default=(1.0, 0.0, 0.0),
                                    description="Axis in the segment's frame")
    nudge_degrees: FloatProperty(name="Degrees", default=2.0, min=-45.0, max=45.0)
    take_path: StringProperty(name="Take", subtype="FILE_PATH", default="",
                              description="The take to bake (set when a recording stops)")
    bake_calibration: EnumProperty(name="Calibrate", items=BAKE_CALIBRATION, default="tpose")
    assign_report: StringProperty(name="Assignment report", default="",
                                  description="Assign Sensors' last result: segment and confidence per sensor")
    reduce_error_deg: FloatProperty(name="Key reduction", default=0.0, min=0.0, max=10.0,
                                    description="Keep the fewest keys within this many degrees (0: every frame)")
    # The mapping table (Detect / Load fill it, the user edits it, Save Preset writes it).
    joint_bones: CollectionProperty(type=MicroCapJointBone)
    mapping_report: StringProperty(name="Mapping report", default="")
    preset_name: StringProperty(name="Preset name", default="my_rig",
                                description="The name to save the mapping table under (a user preset)")


classes = (MicroCapJointBone, MicroCapSettings)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.microcap = PointerProperty(type=MicroCapSettings)


def unregister():
    if hasattr(bpy.types.Scene, "microcap"):
        del bpy.types.Scene.microcap
    _unregister_classes()
