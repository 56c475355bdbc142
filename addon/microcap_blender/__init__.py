# SPDX-License-Identifier: GPL-3.0-or-later
"""MicroCap for Blender: the add-on's core as plain functions (no UI context needed, so batch
mode uses the same ones):

  core          the one import of MicroCap's native package (bundled or on sys.path)
  blender_frames the one place converting MicroCap's (x, y, z, w) H-Anim frame to Blender's
  armature      create_hanim_armature(): the H-Anim LOA-1 reference armature
  mapping       presets (rigs/mappings/*.json), auto_detect(), validation, user presets
  retarget      rest-frame retargeting of solved world rotations onto any armature
  action_compat the Action API across Blender 3.4 .. 5.x (legacy vs slotted actions)
  bake          bake_motion(), bake_take(): a Motion or a take as an Action in an NLA strip

The UI, live driving and packaging come on top of these.
"""

bl_info = {
    "name": "MicroCap",
    "author": "MicroCap contributors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "(UI to come)",
    "description": "Inertial motion capture: bake solved MicroCap takes onto any armature",
    "category": "Animation",
}

from . import errors  # noqa: E402,F401  (bpy-free)
from .errors import (BakeError, LinkedDataError, MappingError, MicroCapBlenderError,  # noqa: E402,F401
                     MissingBonesError, NotAnArmatureError, TakeNotFoundError)


def register():
    """Nothing to register yet: the UI (operators, panels, preferences) is added later."""


def unregister():
    pass
