# SPDX-License-Identifier: GPL-3.0-or-later
"""Work-arounds for differences between the Blender versions MicroCap supports (3.4 to 5.x).
Import this only inside Blender (it imports bpy when used, not when imported).

  bvh_importer_fixed()   context manager: Blender's own BVH importer, made to run on Python 3.11+
  import_bvh(path, ...)  Blender's BVH importer (bpy.ops.import_anim.bvh) through that fix;
                         returns the armature object it created
  export_fbx(path, objects, ...)  Blender's FBX exporter on exactly these objects, never on an
                         empty selection (Blender 3.4 fails on one, 4.x writes an empty file)
"""
from __future__ import annotations

import builtins
import contextlib
import os
import sys

__all__ = ["bvh_importer_fixed", "import_bvh", "export_fbx"]


@contextlib.contextmanager
def bvh_importer_fixed():
    """While active, Blender's BVH importer (io_anim_bvh.import_bvh) can open its file.

    THE ONE PLACE for this work-around: Blender 3.4's importer (Debian 12's Blender 3.4.1) opens
    the file with open(path, 'rU'); mode 'U' was removed in Python 3.11, which Debian's Blender
    runs on, so the importer fails with "ValueError: invalid mode: 'rU'". Blender 3.5+ opens with
    'r'. The fix shadows `open` in that importer module's own namespace only (not builtins), and
    only for the duration of the block, with an open that drops the 'U' (universal newlines are
    what text mode does anyway). Where the importer does not need it, nothing is changed.
    """
    try:
        from io_anim_bvh import import_bvh as module
    except ImportError:  # add-on missing: the operator call will say so itself
        yield
        return
    needed = sys.version_info >= (3, 11) and "open" not in vars(module) and _opens_with_u(module)
    if needed:
        def open_without_u(file, mode="r", *args, **kwargs):
            if isinstance(mode, str) and "U" in mode:
                mode = mode.replace("U", "") or "r"
            return builtins.open(file, mode, *args, **kwargs)

        module.open = open_without_u
    try:
        yield
    finally:
        if needed:
            del module.open


def _opens_with_u(module) -> bool:
    """Whether the importer's source opens a file with mode 'rU' (Blender 3.4 and older)."""
    try:
        with builtins.open(module.__file__, encoding="utf-8") as f:
            source = f.read()
    except (OSError, TypeError, UnicodeDecodeError):
        return True  # cannot tell: the shadowing open is harmless where 'rU' is not used
    return "'rU'" in source or '"rU"' in source


def import_bvh(path, **options):
    """Imports a BVH file with Blender's own importer (bpy.ops.import_anim.bvh, options as that
    operator's: global_scale, axis_forward, axis_up, rotate_mode, frame_start, use_fps_scale,
    update_scene_fps, ...), through bvh_importer_fixed(). Returns the armature object created.
    Raises RuntimeError when the importer reports failure."""
    import addon_utils
    import bpy

    if not addon_utils.check("io_anim_bvh")[1]:  # (enabled by default, loaded now)
        addon_utils.enable("io_anim_bvh", default_set=True)
    before = set(bpy.data.objects)
    with bvh_importer_fixed():
        result = bpy.ops.import_anim.bvh(filepath=os.fspath(path), **options)
    if "FINISHED" not in result:
        raise RuntimeError(f"Blender's BVH importer did not finish on {path}: {result}")
    created = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
    if len(created) != 1:
        raise RuntimeError(f"Blender's BVH importer created {len(created)} armatures from {path}, expected 1")
    return created[0]


def export_fbx(path, objects, **options):
    """Exports `objects` (an armature and its meshes) with Blender's own FBX exporter
    (bpy.ops.export_scene.fbx, use_selection=True, options as that operator's). Returns the
    objects exported. Raises RuntimeError when the exporter is missing or reports failure, and
    when an object cannot be selected (it is in no collection of the scene's view layer).

    THE ONE PLACE for this work-around. Objects linked to a scene from a script (a character
    appended from a library .blend, build/character.blend) are not in the view layer's object
    list until the view layer is synced again: Blender syncs it lazily, so selecting what
    `view_layer.objects` lists selects nothing, and the exporter gets an empty selection.
    Blender 4.3 and 5.x then write a 4 KB FBX without objects or animation; Blender 3.4's
    exporter fails inside fbx_animations_do with "UnboundLocalError: ... 'ob_obj'" (it reads the
    variable of a loop over the exported objects, which never ran). So the view layer is synced
    first, each object is selected by itself and checked, and the exporter is never called
    with nothing to export.
    """
    import addon_utils
    import bpy

    if "io_scene_fbx" not in {m.__name__ for m in addon_utils.modules()}:
        raise RuntimeError("the FBX exporter (io_scene_fbx) is not available in this Blender")
    addon_utils.enable("io_scene_fbx", default_set=False)
    view_layer = bpy.context.view_layer
    view_layer.update()  # the lazy sync: objects linked since are listed from here on
    for o in view_layer.objects:
        o.select_set(False)
    objects = list(objects)
    for o in objects:
        o.select_set(True, view_layer=view_layer)
    unselected = [o.name for o in objects if not o.select_get(view_layer=view_layer)]
    if unselected or not objects:
        raise RuntimeError(f"cannot export {', '.join(unselected) or 'nothing'} to FBX: not in the view layer "
                           f"'{view_layer.name}' of scene '{bpy.context.scene.name}' (link it to the scene)")
    view_layer.objects.active = objects[0]
    result = bpy.ops.export_scene.fbx(filepath=os.path.abspath(os.fspath(path)), use_selection=True, **options)
    if "FINISHED" not in result:
        raise RuntimeError(f"Blender's FBX exporter did not finish on {path}: {result}")
    return objects
