# SPDX-License-Identifier: GPL-3.0-or-later
"""MicroCap for Blender: the add-on's core as plain functions (no UI context needed, so batch
mode uses the same ones):

  core          the one import of MicroCap's native package (bundled or on sys.path)
  blender_frames the one place converting MicroCap's (x, y, z, w) H-Anim frame to Blender's
  armature      create_hanim_armature(): the H-Anim LOA-1 reference armature
  mapping       presets (rigs/mappings/*.json), auto_detect(), validation, user presets
  retarget      rest-frame retargeting of solved world rotations onto any armature
  action_compat the Action API across Blender 3.4 .. 5.x (legacy vs slotted actions)
  blender_compat Blender's own BVH importer, made to run on every supported Blender (import_bvh)
  bake          bake_motion(), bake_take(): a Motion or a take as an Action in an NLA strip
  deform        the native skin on a mesh: binding, polygon groups split off, point caches
  batch         many recordings converted in one Blender run (scripts/batch_convert.py)
  qmath         microcap.qmath, looked up on first use (these modules import without it)
  connections   a live source's connected devices (SlimeVR trackers) as short rows for the panel

On top of them (need bpy, imported by register()):

  live          start_live() / stop_live() / live_status(): a source driving an armature from a
                bpy.app.timers callback; calibration (countdown, heading reset, nudge); recording
  properties    Scene.microcap, the panel's settings
  preferences   the add-on's preferences: whether the native module loaded, and if not why
  operators     thin operators calling the functions above
  ui            the 3D view sidebar's "MicroCap" tab

register() registers each of properties, preferences, operators, ui and live in turn (each its
own classes, properties, handlers); unregister() undoes them in reverse order, stopping a live
session first.
"""

bl_info = {
    "name": "MicroCap",
    "author": "MicroCap contributors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > MicroCap",
    "description": "Inertial motion capture: drive any armature live from body-worn sensors, record takes, bake them",
    "category": "Animation",
}

from . import errors  # noqa: E402,F401  (bpy-free)
from .errors import (BakeError, LinkedDataError, MappingError, MicroCapBlenderError,  # noqa: E402,F401
                     LiveError, MissingBonesError, NotAnArmatureError, SourceError, TakeNotFoundError)


def _modules():
    from . import live, operators, preferences, properties, ui  # need bpy: imported here, not above
    return [properties, preferences, operators, ui, live]


def register():
    done = []
    try:
        for module in _modules():
            module.register()
            done.append(module)
    except Exception:
        for module in reversed(done):  # leave nothing half-registered
            module.unregister()
        raise


def unregister():
    for module in reversed(_modules()):
        module.unregister()
