# SPDX-License-Identifier: GPL-3.0-or-later
"""The reference character: the H-Anim armature (armature.create_hanim_armature) and a skinned
mannequin made by code, as the paper's layered model has it (skeleton, then a polygon-mesh skin
deformed by skeleton subspace deformation, with rigid polygon groups).

    arm, body = build_character()                  # in the current scene
    path = ensure_character_file("build/character.blend")   # cached, rebuilt when stale

The mesh: one object, every part a smooth tapered capsule or an ellipsoid around its segment
(pelvis, abdomen, chest, neck, head, upper arms, forearms, hands, thighs, shanks, feet), all in
one mesh, smooth shaded, in the armature's rest pose (H-Anim's: arms hanging, palms in).
Vertex groups are named after the H-Anim joints (the bone names), one per joint, and
  - the head (skullbase), hands (l/r_radiocarpal) and feet (l/r_talocrural) are rigid polygon
    groups: each of their vertices has weight 1.0 on that one joint and nothing else;
  - limbs and torso blend: across each joint between two blending segments the weights fall off
    smoothly (a quintic smoothstep over a quarter of each segment's length), 50/50 at the joint
    centre, so the skin bends instead of creasing.
Every vertex's weights sum to 1. An Armature modifier deforms it by the armature; the mesh is
parented to the armature.
"""
from __future__ import annotations

import math
import os
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import blender_frames
from .armature import create_hanim_armature
from .core import require

RIGID = ("skullbase", "l_radiocarpal", "r_radiocarpal", "l_talocrural", "r_talocrural")
CHARACTER_NAME = "MicroCap Mannequin"
BODY_COLOUR = (0.80, 0.74, 0.66, 1.0)     # warm light clay
ACCENT_COLOUR = (0.22, 0.30, 0.42, 1.0)   # slate blue: the rigid head, hands and feet


def _smooth(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6 * u - 15) + 10)


def _frame(axis):
    """Two unit vectors perpendicular to `axis` (and to each other), with the first as close to
    the figure's left (+X) as possible."""
    y = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = ref - np.dot(ref, y) * y
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    return x, y, z


def _capsule(a, b, r0, r1, squash=1.0, rings=18, sides=24, cap_rings=6):
    """A tapered capsule from a to b (H-Anim frame), radius r0 at a and r1 at b, its cross
    section squashed front-to-back by `squash`. Returns (vertices (N, 3), faces, u (N,)), u the
    position along a -> b (0 at a, 1 at b; beyond in the caps)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    L = np.linalg.norm(b - a)
    x, y, z = _frame(b - a)
    # Profile: (s along the axis, radius), hemispherical caps at both ends.
    prof = []
    for k in range(cap_rings, 0, -1):
        t = (k / cap_rings) * (math.pi / 2)
        prof.append((-r0 * math.sin(t), r0 * math.cos(t)))
    for k in range(rings + 1):
        s = L * k / rings
        prof.append((s, r0 + (r1 - r0) * k / rings))
    for k in range(1, cap_rings + 1):
        t = (k / cap_rings) * (math.pi / 2)
        prof.append((L + r1 * math.sin(t), r1 * math.cos(t)))
    verts, us = [], []
    ang = np.linspace(0, 2 * math.pi, sides, endpoint=False)
    ring_idx = []
    for s, r in prof:
        if r < 1e-9:
            ring_idx.append([len(verts)])
            verts.append(a + s * y)
            us.append(s / L)
            continue
        idx = []
        for t in ang:
            idx.append(len(verts))
            verts.append(a + s * y + r * math.cos(t) * x + r * squash * math.sin(t) * z)
            us.append(s / L)
        ring_idx.append(idx)
    faces = _ring_faces(ring_idx)
    return np.array(verts), faces, np.array(us)


def _ellipsoid(centre, radii, axes=None, rings=20, sides=28):
    """An ellipsoid (H-Anim frame): vertices, faces and each vertex's local coordinates
    (N, 3) in units of its radii (so -1..1 along each axis)."""
    c = np.asarray(centre, np.float64)
    R = np.eye(3) if axes is None else np.asarray(axes, np.float64)  # columns: local x, y, z
    verts, local, ring_idx = [], [], []
    for k in range(rings + 1):
        th = math.pi * k / rings
        if k in (0, rings):
            p = np.array([0.0, math.cos(th), 0.0])
            ring_idx.append([len(verts)])
            verts.append(c + R @ (p * radii))
            local.append(p)
            continue
        idx = []
        for m in range(sides):
            ph = 2 * math.pi * m / sides
            p = np.array([math.sin(th) * math.cos(ph), math.cos(th), math.sin(th) * math.sin(ph)])
            idx.append(len(verts))
            verts.append(c + R @ (p * radii))
            local.append(p)
        ring_idx.append(idx)
    return np.array(verts), _ring_faces(ring_idx[::-1]), np.array(local)


def _ring_faces(rings: List[List[int]]):
    """Faces joining consecutive rings (a ring of one vertex is a pole: a fan of triangles).
    Winding is made consistent and outward afterwards (bmesh recalc_face_normals)."""
    faces = []
    for r0, r1 in zip(rings[:-1], rings[1:]):
        if len(r0) == 1:
            faces += [(r0[0], r1[m], r1[(m + 1) % len(r1)]) for m in range(len(r1))]
        elif len(r1) == 1:
            faces += [(r0[m], r0[(m + 1) % len(r0)], r1[0]) for m in range(len(r0))]
        else:
            n = len(r0)
            faces += [(r0[m], r0[(m + 1) % n], r1[(m + 1) % n], r1[m]) for m in range(n)]
    return faces


def mannequin_parts(skeleton=None):
    """The mannequin in the H-Anim frame, without Blender: a list of parts, each a dict with
    name, vertices (N, 3), faces, weights {joint: (N,)} (summing to 1) and rigid (bool)."""
    sk = skeleton if skeleton is not None and not isinstance(skeleton, str) else \
        require().load_skeleton(skeleton or "hanim/loa1")
    names = list(sk.joint_names)
    rest = np.asarray(sk.rest_positions, np.float64)
    sites = {n: np.asarray(p, np.float64) for n, p in zip(sk.site_names, sk.site_positions)}
    P = {n: rest[i] for i, n in enumerate(names)}
    parts = []

    def add(name, verts, faces, weights, rigid=False):
        total = sum(weights.values())
        weights = {j: w / total for j, w in weights.items()}
        parts.append({"name": name, "vertices": verts, "faces": faces, "weights": weights, "rigid": rigid})

    def limb(name, joint, parent, child, a, b, r0, r1, squash=0.9, blend_parent=True, blend_child=True):
        v, f, u = _capsule(a, b, r0, r1, squash)
        w_parent = (1 - _smooth((u + 0.0) / 0.25 * 0.5 + 0.5)) if blend_parent else np.zeros_like(u)
        w_child = _smooth((u - 0.75) / 0.25 * 0.5) if blend_child and child else np.zeros_like(u)
        w_self = 1.0 - w_parent - w_child
        weights = {joint: w_self}
        if blend_parent:
            weights[parent] = w_parent
        if blend_child and child:
            weights[child] = w_child
        add(name, v, f, weights)

    for side in ("l", "r"):
        sign = 1.0 if side == "l" else -1.0
        hip, knee, ankle = P[f"{side}_hip"], P[f"{side}_knee"], P[f"{side}_talocrural"]
        limb(f"{side}_thigh", f"{side}_hip", "sacroiliac", f"{side}_knee", hip + [0, 0.02, 0.0],
             knee, 0.082, 0.056)
        limb(f"{side}_calf", f"{side}_knee", f"{side}_hip", None, knee, ankle + [0, 0.01, 0.0],
             0.056, 0.038, blend_child=False)
        # Foot (rigid): an ellipsoid from the heel to the toe tip, flat underneath.
        toe, heel = sites[f"{side}_forefoot_tip"], sites[f"{side}_calcaneus_posterior_pt"]
        along = toe - heel
        along[1] = 0.0
        length = np.linalg.norm(along)
        fy = along / length
        fx = np.cross(np.array([0.0, 1.0, 0.0]), fy)
        axes = np.stack([fx, np.array([0.0, 1.0, 0.0]), fy], axis=1)
        centre = heel + along * 0.5
        centre[1] = 0.045
        v, f, local = _ellipsoid(centre, np.array([0.048, 0.045, length * 0.56]), axes)
        v[:, 1] = np.maximum(v[:, 1], 0.004 + 0.3 * (v[:, 1] - 0.004))  # a flatter sole
        add(f"{side}_foot", v, f, {f"{side}_talocrural": np.ones(len(v))}, rigid=True)
        # Arms.
        sh, el, wr = P[f"{side}_shoulder"], P[f"{side}_elbow"], P[f"{side}_radiocarpal"]
        limb(f"{side}_upperarm", f"{side}_shoulder", "vl5", f"{side}_elbow", sh + [-sign * 0.01, -0.01, 0],
             el, 0.06, 0.043)
        limb(f"{side}_forearm", f"{side}_elbow", f"{side}_shoulder", None, el, wr, 0.042, 0.031,
             blend_child=False)
        # Hand (rigid): a flattened ellipsoid from the wrist to the fingertip, palm facing in.
        tip = sites[f"{side}_carpal_distal_phalanx_3_tip"]
        hy = (tip - wr) / np.linalg.norm(tip - wr)
        hx = np.cross(hy, np.array([0.0, 0.0, 1.0]))
        hx /= np.linalg.norm(hx)
        hz = np.cross(hx, hy)
        hl = np.linalg.norm(tip - wr)
        v, f, local = _ellipsoid(wr + hy * hl * 0.5, np.array([0.026, hl * 0.55, 0.05]),
                                 np.stack([hx, hy, hz], axis=1))
        add(f"{side}_hand", v, f, {f"{side}_radiocarpal": np.ones(len(v))}, rigid=True)

    # Torso: pelvis, abdomen and chest ellipsoids, blended by height between sacroiliac and
    # vl5 (and toward the neck at the top of the chest).
    sac, l5, c4, skull = P["sacroiliac"], P["vl5"], P["vc4"], P["skullbase"]

    def torso(name, centre, radii, tilt_z=0.0):
        v, f, local = _ellipsoid(centre, radii, rings=22, sides=32)
        y = v[:, 1]
        w_l5 = _smooth((y - (l5[1] - 0.07)) / 0.16)
        w_c4 = _smooth((y - (c4[1] - 0.04)) / 0.08) * 0.5
        w_sac = 1.0 - w_l5
        # The lower sides of the pelvis follow the thighs a little.
        weights = {"sacroiliac": w_sac * 1.0, "vl5": w_l5 * (1 - w_c4), "vc4": w_l5 * w_c4}
        for side, sign in (("l", 1.0), ("r", -1.0)):
            hip = P[f"{side}_hip"]
            near = _smooth((hip[1] + 0.02 - y) / 0.1) * _smooth((sign * v[:, 0] - 0.02) / 0.08) * 0.45
            weights[f"{side}_hip"] = w_sac * near
            weights["sacroiliac"] = weights["sacroiliac"] - w_sac * near
        add(name, v, f, weights)

    torso("pelvis", [0.0, sac[1] - 0.005, 0.0], np.array([0.165, 0.115, 0.115]))
    torso("abdomen", [0.0, l5[1] + 0.035, 0.0], np.array([0.148, 0.14, 0.105]))
    torso("chest", [0.0, (l5[1] + c4[1]) / 2 + 0.05, -0.01], np.array([0.185, 0.2, 0.118]))
    # Neck and head (rigid).
    limb("neck", "vc4", "vl5", None, c4 + [0, -0.02, 0], skull, 0.05, 0.045, squash=1.0, blend_child=False)
    top = sites.get("skull_vertex_tip", skull + [0, 0.13, 0])
    # The skull base sits at ear height: the head reaches from the chin below it to the vertex.
    hc = skull + np.array([0.0, 0.0, 0.018]) + (top - skull) * 0.18
    v, f, _ = _ellipsoid(hc, np.array([0.082, np.linalg.norm(top - skull) * 0.84, 0.1]))
    add("head", v, f, {"skullbase": np.ones(len(v))}, rigid=True)
    # A nose, so the figure's facing reads in a picture (part of the rigid head).
    v, f, _ = _ellipsoid(hc + np.array([0.0, -0.01, 0.097]), np.array([0.016, 0.024, 0.02]),
                         rings=8, sides=10)
    add("nose", v, f, {"skullbase": np.ones(len(v))}, rigid=True)
    return parts


def _material(name, colour):
    import bpy

    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = colour
    mat.roughness = 0.55
    if bpy.app.version < (5, 0, 0):  # 5.0+: a material always has its node tree (use_nodes deprecated)
        mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = colour
        bsdf.inputs["Roughness"].default_value = 0.55
    return mat


def build_character(skeleton=None, name: str = CHARACTER_NAME, collection=None):
    """(armature object, mesh object): the H-Anim armature named `name` and its skinned
    mannequin "<name> Body" (module docstring), linked to `collection` (default: the scene's)."""
    import bpy

    sk = skeleton if skeleton is not None and not isinstance(skeleton, str) else \
        require().load_skeleton(skeleton or "hanim/loa1")
    arm = create_hanim_armature(sk, name=name, collection=collection)
    parts = mannequin_parts(sk)
    verts, faces, mat_index = [], [], []
    offset = 0
    for p in parts:
        verts.append(p["vertices"])
        faces += [tuple(i + offset for i in face) for face in p["faces"]]
        mat_index += [1 if p["rigid"] else 0] * len(p["faces"])
        offset += len(p["vertices"])
    v_h = np.concatenate(verts)
    v_b = blender_frames.vectors_to_blender(v_h)
    mesh = bpy.data.meshes.new(name + " Body")
    mesh.from_pydata([tuple(map(float, v)) for v in v_b], [], faces)
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(mesh)
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
    bm.to_mesh(mesh)
    bm.free()
    mesh.update()
    mesh.polygons.foreach_set("use_smooth", [True] * len(mesh.polygons))
    mesh.polygons.foreach_set("material_index", mat_index)
    mesh.materials.append(_material("MicroCap Mannequin Clay", BODY_COLOUR))
    mesh.materials.append(_material("MicroCap Mannequin Accent", ACCENT_COLOUR))
    body = bpy.data.objects.new(name + " Body", mesh)
    (collection if collection is not None else bpy.context.scene.collection).objects.link(body)
    groups = {n: body.vertex_groups.new(name=n) for n in sk.joint_names}
    # Weights: one add() per (joint, distinct weight) run would be faster; per vertex is fine at
    # this size (about 20 000 vertices, two or three groups each).
    offset = 0
    for p in parts:
        n = len(p["vertices"])
        for joint, w in p["weights"].items():
            w = np.asarray(w, np.float64)
            for value in np.unique(np.round(w, 6)):
                if value <= 0:
                    continue
                idx = (offset + np.flatnonzero(np.round(w, 6) == value)).tolist()
                groups[joint].add(idx, float(value), "REPLACE")
        offset += n
    body.parent = arm
    mod = body.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    mod.use_vertex_groups = True
    body["microcap_rigid_groups"] = ",".join(RIGID)
    arm["microcap_character"] = name
    return arm, body


def _stamp(sources: List[str]) -> str:
    return ";".join(f"{os.path.basename(s)}:{os.path.getmtime(s):.0f}:{os.path.getsize(s)}"
                    for s in sources if os.path.exists(s))


def character_sources() -> List[str]:
    """The files the reference character is made from: this module, the armature module and the
    LOA-1 rig (a change to any of them rebuilds the cached .blend)."""
    from . import armature

    return [os.path.abspath(__file__), os.path.abspath(armature.__file__),
            require().rig_path("hanim/loa1")]


def blend_file_version(path: str) -> Optional[Tuple[int, int]]:
    """(major, minor) of the Blender that wrote an uncompressed .blend, from its header: the
    12-byte "BLENDER_v304" of files before Blender 5, or the "BLENDER17-01v0500" of Blender 5's
    format. None when the header is neither (a compressed or foreign file)."""
    try:
        with open(path, "rb") as f:
            head = f.read(17)
    except OSError:
        return None
    if not head.startswith(b"BLENDER"):
        return None
    digits = head[13:17] if head[7:9].isdigit() else head[9:12]  # "BLENDER17-01v" is 13 bytes
    if not digits.isdigit():
        return None
    number = int(digits)
    return number // 100, number % 100


def is_fresh(path: str, extra_sources: Optional[List[str]] = None) -> bool:
    """True when `path` exists, is newer than every source file, and was written by this
    Blender's version or an older one (build/ is shared by the Blender versions the tests run:
    a file from a newer Blender cannot be read by an older one)."""
    import bpy

    if not os.path.isfile(path):
        return False
    written = blend_file_version(path)
    if written is None or written > tuple(bpy.app.version[:2]):
        return False
    t = os.path.getmtime(path)
    return all(os.path.getmtime(s) <= t for s in character_sources() + list(extra_sources or [])
               if os.path.exists(s))


def write_character(path: str, skeleton=None, name: str = CHARACTER_NAME) -> Tuple[object, object]:
    """Builds the character in the current session and writes it (the two objects, their data
    and materials) to `path` as a .blend of its own; the session keeps the objects."""
    import bpy

    arm, body = build_character(skeleton, name)
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    tmp = path + ".tmp.blend"
    # The file's own scene holds the two objects, so whoever opens it sees the character (written
    # alone, the objects would be in no scene: an empty-looking file, and bakes no one sees).
    # A copy of the session's scene, emptied: Blender 5.2 crashes writing a scene made with
    # bpy.data.scenes.new (libraries.write, segfault), and writes a copied one.
    scene = bpy.context.scene.copy()
    scene.name = name
    scene.camera = None  # (the session's camera is no part of the character)
    for child in list(scene.collection.children):
        scene.collection.children.unlink(child)
    for obj in list(scene.collection.objects):
        scene.collection.objects.unlink(obj)
    try:
        scene.collection.objects.link(arm)
        scene.collection.objects.link(body)
        bpy.data.libraries.write(tmp, {scene, arm, body}, path_remap="NONE", fake_user=False, compress=False)
    finally:
        bpy.data.scenes.remove(scene)
    os.replace(tmp, path)
    return arm, body


def ensure_character_file(path: str, extra_sources: Optional[List[str]] = None, force: bool = False) -> bool:
    """Makes sure `path` holds the reference character, fresh (is_fresh: newer than its sources,
    not written by a newer Blender); builds and writes it otherwise (the session is left without
    it). Returns True if it was built."""
    import bpy

    if not force and is_fresh(path, extra_sources):
        return False
    arm, body = write_character(path)
    mesh, data = body.data, arm.data
    bpy.data.objects.remove(body)
    bpy.data.objects.remove(arm)
    bpy.data.meshes.remove(mesh)
    bpy.data.armatures.remove(data)
    return True


def find_character(name: Optional[str] = None):
    """The armature to convert onto in the open file: the one named `name`, else the reference
    character, else the only armature. None when there is none (or several and no name)."""
    import bpy

    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if name:
        return next((o for o in arms if o.name == name), None)
    tagged = [o for o in arms if o.get("microcap_character")]
    if tagged:
        return tagged[0]
    return arms[0] if len(arms) == 1 else None
