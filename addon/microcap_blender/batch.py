# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch conversion inside Blender, as one Python call per input (no operator, no timer):

    result = convert_file("walk.mctake", "out/", armature_obj, formats=("blend", "bvh"))

For each input (a take, a raw capture file://PATH?protocol=NAME, MVNX, Xsens DOT CSV or an
OpenSense folder, as microcap.convert reads them): solve it with microcap.convert (no output
file), bake it onto the armature (bake.bake_motion: one Action in its own NLA strip), and
write the chosen formats into the output folder, named after the input:

    blend  the open file with the character and this take's Action, saved as a copy
           (bpy.ops.wm.save_as_mainfile(copy=True)): the session keeps its own file path
    bvh    the solved H-Anim motion (microcap.bvh.write_bvh, metres, Y up)
    fbx    the armature (and its mesh) with the baked animation (bpy.ops.export_scene.fbx)
    mdd    a point cache of the deformed mesh, one frame per scene frame of the baked take
    pc2    (deform.export_point_cache: the skin bound natively, every frame deformed by the
           core, no depsgraph per frame), in the mesh object's local space, frame 0 at the
           strip's first frame. The mesh is the one the armature deforms (a mesh object with
           an Armature modifier on it); with several, one file each, named STEM_MESH.mdd. A
           character without such a mesh gets the format reported as skipped, naming the
           armature; a mesh that cannot be bound (deform.bind_mesh) fails the input.
    png    a contact sheet: 8 frames of the character in the most different poses of the
           take, rendered with Workbench and tiled into one image (render_contact_sheet)

Every file written is checked before the input counts as converted (output_checks.check_output:
it exists, is not trivially small, and passes a cheap structural check of its format); a file
that fails its check fails the input. FileResult.checks says what each check found.

Outputs newer than their input are kept (the input is skipped) unless force. After the
outputs are written the Action and its NLA track are removed again, so the next input starts
from the same scene and each .blend holds only its own take.

Errors: ConvertFileError (a ValueError) naming the input and what went wrong; the scene is
left as it was.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
import urllib.parse
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

from . import action_compat, bake, blender_compat, blender_frames
from .armature import require_armature
from .core import require
from .errors import MicroCapBlenderError
from .output_checks import OutputCheckError, check_output

FORMATS = ("blend", "bvh", "fbx", "mdd", "pc2", "png")
POINT_CACHES = ("mdd", "pc2")
TAKE_SUFFIXES = (".mctake", ".mvnx")
ASSIGNS = ("take", "auto")  # where each sensor's segment comes from (convert_file)


class ConvertFileError(MicroCapBlenderError):
    """An input that could not be converted; the message names it."""


@dataclass
class FileResult:
    input: str
    status: str                       # "converted", "skipped" (up to date) or "failed"
    outputs: Dict[str, str] = field(default_factory=dict)   # format -> path written
    skipped_formats: Dict[str, str] = field(default_factory=dict)  # format -> why
    message: str = ""
    seconds: float = 0.0
    frames: int = 0
    warnings: List[str] = field(default_factory=list)
    checks: Dict[str, str] = field(default_factory=dict)  # format -> what its check found (output_checks)


def input_path(item: str) -> str:
    """The file behind an input: the path of a file:// URL, else the input itself."""
    if item.startswith("file://"):
        return urllib.parse.urlsplit(item).path or item[len("file://"):].split("?")[0]
    return item


def output_stem(item: str) -> str:
    path = input_path(item).rstrip("/")
    base = os.path.basename(path) or "take"
    stem, ext = os.path.splitext(base)
    return stem if ext else base


def expand_inputs(items: Sequence[str]) -> List[str]:
    """Inputs as given, with folders of takes expanded: a folder holding .mctake or .mvnx files
    (at any depth) stands for those files, sorted; any other folder (a DOT CSV export, an
    OpenSense folder) is one recording. Unknown paths are kept, to be reported when converted."""
    out: List[str] = []
    for item in items:
        if not item.startswith("file://") and os.path.isdir(item):
            found = sorted(os.path.join(d, f) for d, _, files in os.walk(item) for f in files
                           if f.lower().endswith(TAKE_SUFFIXES))
            out += found if found else [item]
        else:
            out.append(item)
    return out


def output_paths(item: str, out_dir: str, formats: Sequence[str], stem: Optional[str] = None) -> Dict[str, str]:
    stem = stem or output_stem(item)
    formats = [f for f in FORMATS if f in formats]  # the contact sheet last, after the .blend
    ext = {"blend": ".blend", "bvh": ".bvh", "fbx": ".fbx", "mdd": ".mdd", "pc2": ".pc2", "png": ".png"}
    return {f: os.path.join(out_dir, stem + ext[f]) for f in formats}


def up_to_date(item: str, paths: Dict[str, str]) -> bool:
    """True when every output exists and is newer than the input (a folder: its newest file)."""
    src = input_path(item)
    if not os.path.exists(src):
        return False
    if os.path.isdir(src):
        times = [os.path.getmtime(os.path.join(d, f)) for d, _, fs in os.walk(src) for f in fs] or [0]
        t_in = max(times)
    else:
        t_in = os.path.getmtime(src)
    return all(os.path.isfile(p) and os.path.getmtime(p) > t_in for p in paths.values())


def skinned_meshes(armature_obj) -> list:
    """The scene's mesh objects that `armature_obj` deforms (an Armature modifier with it as
    object), by name."""
    import bpy

    return sorted((o for o in bpy.context.scene.objects if o.type == "MESH" and
                   any(m.type == "ARMATURE" and m.object == armature_obj for m in o.modifiers)),
                  key=lambda o: o.name)


def _point_cache_paths(paths: Dict[str, str], meshes, result: "FileResult", armature_obj) -> Dict[str, object]:
    """Rewrites the point cache entries of `paths` for `meshes` (one mesh: the path as it is;
    several: STEM_MESH.EXT under the key "FMT:MESH"); returns {key: mesh object}. Without a
    mesh the formats are dropped and reported as skipped."""
    caches = [f for f in POINT_CACHES if f in paths]
    if not caches:
        return {}
    if not meshes:
        for fmt in caches:
            result.skipped_formats[fmt] = (f"armature '{armature_obj.name}' deforms no mesh (no mesh object "
                                           f"with an Armature modifier on it): no point cache to write")
            paths.pop(fmt)
        return {}
    rebuilt: Dict[str, str] = {}
    owner: Dict[str, object] = {}
    for fmt, path in paths.items():
        if fmt not in caches:
            rebuilt[fmt] = path
        elif len(meshes) == 1:
            rebuilt[fmt] = path
            owner[fmt] = meshes[0]
        else:
            base, ext = os.path.splitext(path)
            for mesh in meshes:
                safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in mesh.name)
                key = f"{fmt}:{mesh.name}"
                rebuilt[key] = f"{base}_{safe}{ext}"
                owner[key] = mesh
    paths.clear()
    paths.update(rebuilt)
    return owner


def write_point_cache(mesh_obj, armature_obj, motion, baked, path: str, fmt: str,
                      skins: Optional[dict] = None):
    """The deformed mesh of `mesh_obj` over the baked take as a PC2/MDD file (deform.
    export_point_cache at the bake's frame rate, frame 0 at its first frame). skins: a dict
    kept by the caller across inputs, so each mesh is bound once per session."""
    from . import deform

    key = (mesh_obj.name, mesh_obj.data.name, len(mesh_obj.data.vertices), armature_obj.name,
           tuple(sorted(baked.mapping.mapped.items())))
    skin = skins.get(key) if skins is not None else None
    if skin is None:
        skin = deform.bind_mesh(mesh_obj, armature_obj, None, baked.mapping, normals=False)
        if skins is not None:
            skins[key] = skin
    return deform.export_point_cache(mesh_obj, armature_obj, motion, path, fmt, skin=skin,
                                     fps=baked.fps, frame_start=baked.frame_start)


def solve(item: str, calibrate: str = "tpose", root_motion: str = "foot-contact", progress=None,
          worlds: str = "auto", assign: str = "take"):
    """microcap.convert on one input without an output file (worlds: convert --worlds; assign:
    "take" keeps the input's sensor assignment, "auto" finds it as convert --assign auto): the
    ConvertResult."""
    convert_mod = require().convert
    if not item.startswith("file://") and not os.path.exists(item):
        raise ConvertFileError(f"{item}: no such file or folder")
    if assign not in ASSIGNS:
        raise ConvertFileError(f"assign '{assign}': expected {' or '.join(ASSIGNS)}")
    options = convert_mod.ConvertOptions(calibrate=calibrate, root_motion=root_motion, worlds=worlds,
                                         auto_assign=assign == "auto")
    try:
        return convert_mod.convert(item, None, options, progress=progress)
    except (convert_mod.ConvertError, ValueError, OSError) as exc:
        text = str(exc)
        raise ConvertFileError(text if item in text else f"{item}: {text}") from None


def convert_file(item: str, out_dir: str, armature_obj, mapping="auto", calibrate: str = "tpose",
                 formats: Sequence[str] = ("blend", "bvh"), force: bool = False,
                 root_motion: str = "foot-contact", stem: Optional[str] = None,
                 progress: Optional[Callable[[str], None]] = None,
                 skins: Optional[dict] = None, worlds: str = "auto", assign: str = "take") -> FileResult:
    """Converts one input onto `armature_obj` and writes `formats` into `out_dir` (module
    docstring). Returns a FileResult; raises ConvertFileError when the input cannot be solved,
    baked or written (nothing is left in the scene). skins: a dict to keep the meshes bound
    for the point caches across calls (write_point_cache). worlds: convert --worlds (auto,
    shared, per-sensor). assign: "take" (the input's own assignment) or "auto" (every sensor's
    segment found from the pose and the motion, convert --assign auto; the input is not changed)."""
    import bpy

    say = progress or (lambda message: None)
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ConvertFileError(f"unknown format(s) {', '.join(bad)}: expected {', '.join(FORMATS)}")
    try:
        require_armature(armature_obj, animated=True)
    except MicroCapBlenderError as exc:  # not an armature, or linked
        raise ConvertFileError(f"{item}: no armature to convert onto ({exc})") from None
    start = time.monotonic()
    os.makedirs(out_dir, exist_ok=True)
    paths = output_paths(item, out_dir, formats, stem)
    result = FileResult(input=item, status="converted")
    cache_meshes = _point_cache_paths(paths, skinned_meshes(armature_obj), result, armature_obj)
    if not force and paths and up_to_date(item, paths):
        result.status = "skipped"
        result.outputs = paths
        result.message = "outputs are newer than the input (use --force to convert again)"
        return result
    say("solving")
    solved = solve(item, calibrate, root_motion, progress=None, worlds=worlds, assign=assign)
    motion = solved.motion
    result.frames = motion.frame_count
    result.warnings = list(solved.warnings)
    say(f"solved {motion.frame_count} frames ({motion.times[-1] - motion.times[0]:.1f} s); baking onto "
        f"'{armature_obj.name}'")
    name = stem or output_stem(item)
    try:
        baked = bake.bake_motion(armature_obj, motion, mapping, action_name=name)
    except MicroCapBlenderError as exc:
        raise ConvertFileError(f"{item}: {exc}") from None
    result.warnings += baked.warnings
    scene = bpy.context.scene
    old_range = (scene.frame_start, scene.frame_end, scene.frame_current)
    try:
        scene.frame_start = baked.frame_start
        scene.frame_end = baked.frame_start + baked.frame_count - 1
        for fmt, path in paths.items():
            say(f"writing {path}")
            if fmt == "bvh":
                require().bvh.write_bvh(motion, path)
            elif fmt == "blend":
                scene.frame_set(baked.frame_start)
                bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(path), copy=True, check_existing=False)
            elif fmt == "fbx":
                exported = _export_fbx(path, armature_obj)
            elif fmt in cache_meshes:
                mesh = cache_meshes[fmt]
                try:
                    write_point_cache(mesh, armature_obj, motion, baked, path, fmt.split(":")[0], skins)
                except MicroCapBlenderError as exc:
                    raise ConvertFileError(f"{item}: writing {fmt} of mesh '{mesh.name}' failed: {exc}") from None
            elif fmt == "png":
                render_contact_sheet(armature_obj, baked, motion, path)
            result.checks[fmt] = check_output(
                fmt, path, frames=motion.frame_count if fmt == "bvh" else
                baked.frame_count if fmt in cache_meshes else None,
                mesh=fmt == "fbx" and bool(exported),
                points=len(cache_meshes[fmt].data.vertices) if fmt in cache_meshes else None)
            result.outputs[fmt] = path
    except ConvertFileError:
        raise
    except OutputCheckError as exc:
        raise ConvertFileError(f"{item}: writing {fmt} failed: {exc}") from None
    except Exception as exc:
        raise ConvertFileError(f"{item}: writing {fmt} failed: {type(exc).__name__}: {exc}") from exc
    finally:
        action_compat.remove_nla_track(armature_obj, baked.track)
        action_compat.remove_action(baked.action)
        scene.frame_start, scene.frame_end = old_range[0], old_range[1]
        scene.frame_set(old_range[2])
    result.seconds = time.monotonic() - start
    return result


def _export_fbx(path, armature_obj):
    """The armature, the meshes it deforms (skinned_meshes) and the baked animation (sampled
    from the scene's frame range, every frame keyed: the exporter's default simplification
    moved bones by up to 5 mm) through blender_compat.export_fbx; returns the meshes."""
    meshes = skinned_meshes(armature_obj)
    blender_compat.export_fbx(path, [armature_obj] + meshes, bake_anim=True, add_leaf_bones=False,
                              bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
                              bake_anim_simplify_factor=0.0,
                              object_types={"ARMATURE", "MESH"})
    return meshes


# ----------------------------------------------------------------------------------------------
# Contact sheet

def pick_frames(motion, count: int = 8) -> np.ndarray:
    """Indices (sorted) of `count` frames whose poses differ most (greedy farthest point on the
    segments' world directions), so a contact sheet shows the take's variety."""
    w = np.asarray(motion.world_rotations, np.float64)
    F = w.shape[0]
    if F <= count:
        return np.arange(F)
    # Describe each frame by each joint's world rotation of three axes (heading removed: the root
    # turning alone is not a new pose).
    x, y, z, s = np.moveaxis(w, -1, 0)
    m = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + s * z), 2 * (x * z - s * y),
                  2 * (x * y - s * z), 1 - 2 * (x * x + z * z), 2 * (y * z + s * x)], -1)
    desc = m.reshape(F, -1)
    t = np.asarray(motion.times, np.float64) - float(motion.times[0])
    chosen = [int(np.searchsorted(t, min(1.0, t[-1] / 2)))]  # the calibration pose, first
    dist = np.linalg.norm(desc - desc[chosen[0]], axis=1)
    while len(chosen) < count:
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(desc - desc[k], axis=1))
    return np.array(sorted(chosen))


def render_contact_sheet(armature_obj, baked, motion, path: str, count: int = 8, columns: int = 4,
                         tile=(420, 600)) -> str:
    """Renders `count` frames of the baked take (pick_frames) with Workbench, the camera
    following the character, and tiles them into one PNG at `path` (Blender's image API)."""
    import bpy

    scene = bpy.context.scene
    keep = _RenderState(scene)
    made = []
    try:
        picks = pick_frames(motion, count)
        times = np.asarray(motion.times) - float(motion.times[0])
        frames = [baked.frame_start + int(round(times[k] * baked.fps)) for k in picks]
        frames = [min(f, baked.frame_start + baked.frame_count - 1) for f in frames]
        cam_data = bpy.data.cameras.new("MicroCap sheet camera")
        cam_data.lens = 62
        cam = bpy.data.objects.new("MicroCap sheet camera", cam_data)
        scene.collection.objects.link(cam)
        made += [(bpy.data.objects, cam), (bpy.data.cameras, cam_data)]
        floor_mesh = bpy.data.meshes.new("MicroCap sheet floor")
        h = 60.0
        floor_mesh.from_pydata([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [], [(0, 1, 2, 3)])
        floor_mat = bpy.data.materials.new("MicroCap sheet floor")
        floor_mat.diffuse_color = (0.52, 0.54, 0.56, 1.0)
        floor_mesh.materials.append(floor_mat)
        floor = bpy.data.objects.new("MicroCap sheet floor", floor_mesh)
        scene.collection.objects.link(floor)
        made[:0] = [(bpy.data.objects, floor)]
        made += [(bpy.data.meshes, floor_mesh), (bpy.data.materials, floor_mat)]
        scene.camera = cam
        _setup_workbench(scene, tile)
        tiles = []
        with tempfile.TemporaryDirectory(prefix="microcap-sheet-") as tmp:
            for n, f in enumerate(frames):
                scene.frame_set(f)
                target = _character_centre(armature_obj)
                offset = np.array([2.3, -3.6, 0.35])
                cam.location = tuple(target + offset)
                direction = -offset
                cam.rotation_mode = "QUATERNION"
                from mathutils import Vector
                cam.rotation_quaternion = Vector(tuple(direction)).to_track_quat("-Z", "Y")
                scene.render.filepath = os.path.join(tmp, f"tile{n}.png")
                bpy.ops.render.render(write_still=True)
                img = bpy.data.images.load(scene.render.filepath)
                px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
                img.pixels.foreach_get(px)
                tiles.append(px.reshape(img.size[1], img.size[0], 4))
                bpy.data.images.remove(img)
        rows = int(math.ceil(len(tiles) / columns))
        th, tw = tiles[0].shape[:2]
        gap = 6
        H, W = rows * th + (rows + 1) * gap, columns * tw + (columns + 1) * gap
        sheet = np.ones((H, W, 4), np.float32)
        sheet[..., :3] = 0.16
        for n, t in enumerate(tiles):
            r, c = divmod(n, columns)
            # Blender's pixels start at the bottom row: row 0 of the sheet is the top of the image.
            y0 = H - (r + 1) * (th + gap)
            x0 = gap + c * (tw + gap)
            sheet[y0:y0 + th, x0:x0 + tw] = t
        out = bpy.data.images.new("MicroCap contact sheet", W, H, alpha=False)
        out.pixels.foreach_set(sheet.ravel())
        out.filepath_raw = os.path.abspath(path)
        out.file_format = "PNG"
        out.save()
        bpy.data.images.remove(out)
    finally:
        for coll, item in made:
            try:
                coll.remove(item)
            except ReferenceError:
                pass
        keep.restore()
    return path


def _character_centre(armature_obj):
    import bpy

    ev = armature_obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mw = np.array(ev.matrix_world)
    heads = np.array([list(pb.head) for pb in ev.pose.bones])
    heads = heads @ mw[:3, :3].T + mw[:3, 3]
    centre = heads.mean(axis=0)
    centre[2] = 0.5 * (heads[:, 2].max() + max(heads[:, 2].min(), 0.0)) + 0.05
    return centre


def _setup_workbench(scene, tile):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = tile
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.film_transparent = False
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "MATERIAL"
    shading.show_shadows = True
    shading.shadow_intensity = 0.35
    shading.show_cavity = True
    shading.cavity_type = "WORLD"
    shading.show_specular_highlight = True
    scene.display.shadow_focus = 0.15
    scene.display.light_direction = (0.45, -0.35, 0.82)
    scene.render.dither_intensity = 1.0
    if hasattr(scene.display, "render_aa"):
        scene.display.render_aa = "16"
    if scene.world is None:
        import bpy
        scene.world = bpy.data.worlds.new("MicroCap sheet world")
    scene.world.color = (0.30, 0.34, 0.40)
    scene.view_settings.view_transform = "Standard"


class _RenderState:
    """The render settings a contact sheet changes, put back afterwards."""

    def __init__(self, scene):
        self.scene = scene
        r, d = scene.render, scene.display.shading
        self.values = {"engine": r.engine, "rx": r.resolution_x, "ry": r.resolution_y,
                       "pct": r.resolution_percentage, "filepath": r.filepath, "camera": scene.camera,
                       "frame": scene.frame_current, "light": d.light, "color_type": d.color_type,
                       "world": scene.world, "view": scene.view_settings.view_transform}

    def restore(self):
        s, v = self.scene, self.values
        s.render.engine = v["engine"]
        s.render.resolution_x, s.render.resolution_y = v["rx"], v["ry"]
        s.render.resolution_percentage = v["pct"]
        s.render.filepath = v["filepath"]
        try:
            s.camera = v["camera"]
        except ReferenceError:
            s.camera = None
        s.display.shading.light = v["light"]
        s.display.shading.color_type = v["color_type"]
        s.view_settings.view_transform = v["view"]
        s.frame_set(v["frame"])
