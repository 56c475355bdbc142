# SPDX-License-Identifier: GPL-3.0-or-later
"""microcap_blender.deform: binding a Blender mesh to the native skin, splitting its rigid polygon
groups onto their bones, and the native point cache (PC2 / MDD) read back by Blender.

The test character (build_character, also used by bench/bench_deform.py) is made here in code: a
tube along each chain of the H-Anim LOA-1 skeleton (spine to the head top, each leg to the toe,
each arm to the finger tip), weighted to the joints with smooth two-joint blends around every
joint; the head, the hands and the feet are rigid (weight exactly 1 on skullbase, the
radiocarpal and talocrural joints) and every other vertex has two influences. It sits on the
H-Anim reference armature, both with transforms that are not the identity, parented to the
armature (OBJECT) and deformed by one Armature modifier (vertex groups, no preserve volume)."""
import math
import os
import struct

import addon_utils
import bpy
import numpy as np
import pytest
from mathutils import Matrix

import microcap
from microcap import quat
from microcap.motion import Motion

from microcap_blender import armature, bake, deform
from microcap_blender.deform import PointCacheError, SkinBindError

from bake_support import SceneGuard, to_blender

FPS = 30
RIGID_JOINTS = ("skullbase", "l_talocrural", "r_talocrural", "l_radiocarpal", "r_radiocarpal")


# ----------------------------------------------------------------------------------------------
# The test character


def _chains(sk):
    names = list(sk.joint_names)
    rest = np.asarray(sk.rest_positions, np.float64)
    sites = np.asarray(sk.site_positions, np.float64).reshape(-1, 3)
    site_joints = list(sk.site_joints)

    def joint(n):
        return rest[names.index(n)]

    def site(n, key):
        cands = [sites[s] for s in range(len(sites)) if site_joints[s] == names.index(n)]
        return max(cands, key=key)

    chains = [([joint("humanoid_root") - (0, 0.08, 0), joint("vl5"), joint("vc4"), joint("skullbase"),
                site("skullbase", lambda p: p[1])],
               ["sacroiliac", "vl5", "vc4", "skullbase"], [0.13, 0.14, 0.06, 0.09, 0.03])]
    for s in ("l", "r"):
        chains.append(([joint(f"{s}_hip"), joint(f"{s}_knee"), joint(f"{s}_talocrural"),
                        site(f"{s}_talocrural", lambda p: p[2])],
                       [f"{s}_hip", f"{s}_knee", f"{s}_talocrural"], [0.075, 0.05, 0.04, 0.03]))
        chains.append(([joint(f"{s}_shoulder"), joint(f"{s}_elbow"), joint(f"{s}_radiocarpal"),
                        site(f"{s}_radiocarpal", lambda p: -p[1])],
                       [f"{s}_shoulder", f"{s}_elbow", f"{s}_radiocarpal"], [0.045, 0.035, 0.028, 0.015]))
    return chains


def _chain_weights(s, knots, owners):
    """{joint: weight} at arc length s: smooth two-joint blends around the interior knots; the
    last segment past its blend is rigid (weight 1); elsewhere at least 0.03 on a neighbour."""
    n = len(owners)
    i = int(np.clip(np.searchsorted(knots, s, side="right") - 1, 0, n - 1))
    w = {owners[i]: 1.0}
    for k in range(1, n):
        b = min(0.05, 0.35 * (knots[k] - knots[k - 1]), 0.35 * (knots[k + 1] - knots[k]))
        if abs(s - knots[k]) < b:
            u = (s - knots[k] + b) / (2 * b)
            t = u * u * (3 - 2 * u)
            w = {owners[k - 1]: 1 - t, owners[k]: t}
    w = {j: v for j, v in w.items() if v >= 1e-3}
    total = sum(w.values())
    w = {j: v / total for j, v in w.items()}
    if max(w.values()) > 1 - 1e-3:
        owner = max(w, key=w.get)
        w = {owner: 1.0}
        if i != n - 1:
            other = owners[i - 1] if i > 0 else owners[i + 1]
            w = {owner: 0.97, other: 0.03}
    return w


def character_geometry(sk, around=16, rings_per_metre=40.0, rigid_density=2.0):
    """(positions (V, 3) H-Anim frame, quads (P, 4), dense weights (V, J)) of the test character."""
    names = list(sk.joint_names)
    J = len(names)
    positions, quads, weight_rows = [], [], []
    theta = 2 * np.pi * np.arange(around) / around
    for points, owners, radii in _chains(sk):
        points = np.asarray(points, np.float64)
        seg = np.diff(points, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        dirs = seg / lengths[:, None]
        knots = np.concatenate([[0.0], np.cumsum(lengths)])
        rings = []  # (s, segment)
        for i, L in enumerate(lengths):
            density = rings_per_metre * (rigid_density if i == len(lengths) - 1 else 1.0)
            m = max(2, int(math.ceil(L * density)))
            rings += [(knots[i] + L * r / m, i) for r in range(m)]
        rings.append((knots[-1], len(lengths) - 1))
        first = len(positions)
        for r, (s, i) in enumerate(rings):
            centre = points[i] + dirs[i] * (s - knots[i])
            d = dirs[i] + (dirs[i - 1] if (i > 0 and abs(s - knots[i]) < 1e-12) else 0)
            d = d / np.linalg.norm(d)
            ref = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            e1 = ref - np.dot(ref, d) * d
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(d, e1)
            radius = np.interp(s, knots, radii)
            ring = centre + radius * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2)
            positions.extend(ring)
            row = np.zeros(J)
            for j, v in _chain_weights(s, knots, owners).items():
                row[names.index(j)] = v
            weight_rows.extend([row] * around)
            if r:
                a, b = first + (r - 1) * around, first + r * around
                for k in range(around):
                    k2 = (k + 1) % around
                    quads.append((a + k, a + k2, b + k2, b + k))
    return np.asarray(positions), np.asarray(quads, np.int64), np.asarray(weight_rows)


def build_character(sk, arm, name="MicroCap test character", basis=None, bone_names=None, **geometry):
    """A mesh object for `arm` (the H-Anim reference armature of `sk`): parented to it (OBJECT)
    with `basis` (a Matrix; default a small offset and turn) as its own transform, vertices such
    that the character lies on the armature's rest bones, one vertex group per weighted joint
    (named bone_names[joint], default the joint), one Armature modifier. Returns (object,
    positions H-Anim (V, 3), dense weights (V, J))."""
    pos_h, quads, weights = character_geometry(sk, **geometry)
    basis = basis if basis is not None else (Matrix.Translation((0.02, -0.01, 0.03)) @
                                             Matrix.Rotation(0.1, 4, "Z"))
    b = np.array(basis)
    arm_space = to_blender(pos_h)
    local = (arm_space - b[:3, 3]) @ np.linalg.inv(b[:3, :3]).T
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(local.tolist(), [], quads.tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = arm
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = basis
    names = list(sk.joint_names)
    for j in np.flatnonzero(weights.sum(axis=0) > 0):
        vg = obj.vertex_groups.new(name=(bone_names or {}).get(names[j], names[j]))
        col = weights[:, j]
        for value in np.unique(col[col > 0]):
            vg.add(np.flatnonzero(col == value).tolist(), float(value), "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mod.use_deform_preserve_volume = False
    bpy.context.view_layer.update()
    return obj, pos_h, weights


def synthetic_motion(sk, frames=61, rate=60.0, seed=5, amplitude=0.6):
    """A smooth motion on every joint (rotation vectors of up to `amplitude` rad per axis) and a
    moving root, at `rate` Hz."""
    rng = np.random.default_rng(seed)
    J = sk.joint_count
    t = np.arange(frames) / rate
    amp = rng.uniform(0.2, 1.0, (J, 3)) * amplitude
    freq = rng.uniform(0.3, 1.2, (J, 3))
    phase = rng.uniform(0, 2 * np.pi, (J, 3))
    v = amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    q = np.concatenate([np.sin(a / 2) * v / np.maximum(a, 1e-12), np.cos(a / 2)], -1).astype(np.float32)
    root = np.stack([0.1 * np.sin(2 * np.pi * 0.5 * t), 0.03 * np.sin(2 * np.pi * t), 0.4 * t], -1)
    return Motion.from_local(sk, t, q, root.astype(np.float32))


# ----------------------------------------------------------------------------------------------
# Helpers


def world_vertices(obj):
    """World positions (V, 3) of the evaluated object (modifiers and parents applied)."""
    m = np.array(obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).matrix_world)
    return local_vertices(obj) @ m[:3, :3].T + m[:3, 3]


def local_vertices(obj):
    """Object-space positions (V, 3) of the evaluated mesh (modifiers applied)."""
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    try:
        co = np.empty(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3).astype(np.float64)


def reference_lbs(pos_h, weights, rest, world_rot, world_pos):
    """sum_j w_j (R_j (p - C_j) + P_j) with microcap.quat (not the add-on's arithmetic), float64."""
    out = np.zeros_like(pos_h)
    for j in np.flatnonzero(weights.sum(axis=0) > 0):
        sel = weights[:, j] > 0
        d = (pos_h[sel] - rest[j]).astype(np.float32)
        r = quat.rotate(np.broadcast_to(world_rot[j], (len(d), 4)).copy(), d)
        out[sel] += weights[sel, j][:, None] * (r + world_pos[j])
    return out


def native_local(skin, obj, arm, world_rot, world_pos):
    """The native deformation of one pose in the mesh object's local space, the root placed as
    the bake places it (its feet on the armature's floor: retarget.feet_lift; H-Anim armatures
    here, leg-length scale 1)."""
    from microcap_blender import mapping, retarget

    sk = microcap.load_skeleton()
    plan = retarget.plan(arm, mapping.auto_detect(arm).mapping, sk, sk.joint_names, sk.rest_positions)
    lift = retarget.feet_lift(plan, retarget.bone_world(retarget.frame_plan(plan), np.asarray(world_rot)[None]))
    world_pos = np.array(world_pos, np.float64)
    world_pos[:, 1] += lift[0] - (world_pos[0, 1] - sk.rest_positions[0][1])
    p, _ = skin.deform(np.ascontiguousarray(world_rot, np.float32),
                       np.ascontiguousarray(world_pos, np.float32), normals=False)
    m = np.linalg.inv(deform.hanim_from_local(obj, arm))
    return p.astype(np.float64) @ m[:3, :3].T + m[:3, 3]


@pytest.fixture
def scene():
    guard = SceneGuard()
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = FPS, 1.0
    sc.frame_start = 1
    yield guard
    guard.cleanup()


@pytest.fixture(scope="module")
def sk():
    return microcap.load_skeleton()


def hanim_rig(sk):
    arm = armature.create_hanim_armature(sk, name="Rig")
    arm.location = (0.4, -0.3, 0.05)
    arm.rotation_euler = (0.0, 0.0, 0.5)
    bpy.context.view_layer.update()
    return arm


# ----------------------------------------------------------------------------------------------
# bind_mesh


def test_bind_reads_groups_and_frames(scene, sk):
    arm = hanim_rig(sk)
    obj, pos_h, weights = build_character(sk, arm)
    skin = deform.bind_mesh(obj, arm, sk)
    V = len(obj.data.vertices)
    names = list(sk.joint_names)
    stats = skin.stats
    assert stats["vertices"] == V == len(pos_h)
    assert stats["polygons"] == len(obj.data.polygons)
    assert stats["rigid_groups"] == len(RIGID_JOINTS)
    rigid_rows = weights.max(axis=1) == 1.0
    assert stats["rigid_vertices"] == int(rigid_rows.sum()) > 0.2 * V
    assert stats["blended"] == {2: V - int(rigid_rows.sum())}
    pj = np.asarray(skin.polygon_joints)
    assert sorted(names[j] for j in np.unique(pj[pj >= 0])) == sorted(RIGID_JOINTS)
    assert stats["rigid_polygons"] == int((pj >= 0).sum()) > 0
    # The rest pose gives the mesh back in the H-Anim frame: the frame change and both object
    # transforms are undone exactly.
    rest = np.asarray(sk.rest_positions, np.float32)
    identity = np.tile(np.float32([0, 0, 0, 1]), (sk.joint_count, 1))
    p, n = skin.deform(identity, rest)
    assert np.abs(p - pos_h).max() < 2e-6
    assert np.abs(np.linalg.norm(n, axis=1) - 1).max() < 1e-5
    # A pose: the native skin against plain LBS of the weights made above.
    motion = synthetic_motion(sk)
    for f in (10, 40):
        got, _ = skin.deform(motion.world_rotations[f], motion.world_positions[f])
        want = reference_lbs(pos_h, weights, rest, motion.world_rotations[f], motion.world_positions[f])
        assert np.abs(got - want).max() < 2e-5


def test_bind_with_a_mapping(scene, sk):
    arm = hanim_rig(sk)
    obj, pos_h, _ = build_character(sk, arm)
    plain = deform.bind_mesh(obj, arm, sk)
    for b in arm.data.bones:  # Blender renames the deformed meshes' vertex groups too
        b.name = "MC_" + b.name
    assert obj.vertex_groups.get("MC_skullbase") is not None and obj.vertex_groups.get("skullbase") is None
    with pytest.raises(SkinBindError, match="vertex group 'MC_"):
        deform.bind_mesh(obj, arm, sk)
    mapped = deform.bind_mesh(obj, arm, sk, mapping={j: "MC_" + j for j in sk.joint_names})
    motion = synthetic_motion(sk)
    a, _ = plain.deform(motion.world_rotations[20], motion.world_positions[20])
    b, _ = mapped.deform(motion.world_rotations[20], motion.world_positions[20])
    assert np.array_equal(a, b)
    assert mapped.stats["rigid_groups"] == 5


def test_bind_errors(scene, sk):
    arm = hanim_rig(sk)
    mesh = bpy.data.meshes.new("quad")
    mesh.from_pydata([(0, 0, 1), (0.1, 0, 1), (0.1, 0, 1.1), (0, 0, 1.1)], [], [(0, 1, 2, 3)])
    bare = bpy.data.objects.new("Bare", mesh)
    bpy.context.scene.collection.objects.link(bare)
    with pytest.raises(SkinBindError, match="'Bare' has no vertex groups"):
        deform.bind_mesh(bare, arm, sk)
    with pytest.raises(deform.NotAnArmatureError):
        deform.bind_mesh(bare, bare, sk)
    with pytest.raises(SkinBindError, match="is a armature, not a mesh|not a mesh"):
        deform.bind_mesh(arm, arm, sk)

    obj, _, _ = build_character(sk, arm)
    pin = obj.vertex_groups.new(name="cloth_pin")
    pin.add([3, 4], 0.5, "REPLACE")
    with pytest.raises(SkinBindError, match="vertex group 'cloth_pin' names no H-Anim joint"):
        deform.bind_mesh(obj, arm, sk)
    assert deform.bind_mesh(obj, arm, sk, ignore_groups=["cloth_pin"]).vertex_count == len(obj.data.vertices)
    obj.vertex_groups.remove(pin)

    # A vertex without weight: named.
    for vg in obj.vertex_groups:
        vg.remove([7])
    with pytest.raises(SkinBindError, match="vertex 7 has no weight"):
        deform.bind_mesh(obj, arm, sk)
    obj.vertex_groups["sacroiliac"].add([7], 1.0, "REPLACE")

    # NaN weights: Blender stores what Python gives; the vertex and the group are named.
    obj.vertex_groups["vl5"].add([11], float("nan"), "REPLACE")
    stored = [g.weight for g in obj.data.vertices[11].groups if g.group == obj.vertex_groups["vl5"].index]
    if stored and math.isnan(stored[0]):
        with pytest.raises(SkinBindError, match="vertex 11 has weight nan in vertex group 'vl5'"):
            deform.bind_mesh(obj, arm, sk)
    else:  # clamped by this Blender: the value it kept is a weight like any other
        assert 0.0 <= stored[0] <= 1.0
        deform.bind_mesh(obj, arm, sk)
    obj.vertex_groups["vl5"].remove([11])

    # Bones away from the skeleton's joints (a taller skeleton than the armature's).
    tall = microcap.load_skeleton("hanim/loa1", 1.95)
    with pytest.raises(SkinBindError, match=r"bone '.*' \(joint .*\) has its rest head 0\.\d+ m"):
        deform.bind_mesh(obj, arm, tall)
    with pytest.raises(SkinBindError, match="threshold"):
        deform.bind_mesh(obj, arm, sk, threshold=1.5)


# ----------------------------------------------------------------------------------------------
# split_polygon_groups


def used_vertices(polygons_vertices, select):
    return np.unique(np.concatenate([polygons_vertices[i] for i in np.flatnonzero(select)]))


def test_split_polygon_groups_looks_the_same(scene, sk):
    arm = hanim_rig(sk)
    whole, _, _ = build_character(sk, arm, name="Whole")
    split, _, _ = build_character(sk, arm, name="Split")
    motion = synthetic_motion(sk)
    baked = bake.bake_motion(arm, motion, "hanim", frame_start=1)
    frames = [1, 8, 17, 31]
    bpy.context.scene.frame_set(12)  # split in a pose: the pieces' placement comes from the rest
    skin = deform.bind_mesh(split, arm, sk)
    pj = np.asarray(skin.polygon_joints)
    polys = [tuple(p.vertices) for p in split.data.polygons]
    V = len(split.data.vertices)
    pieces = deform.split_polygon_groups(split, arm, sk, skin=skin)
    assert baked.frame_count == 31
    names = list(sk.joint_names)
    assert [p["microcap_joint"] for p in pieces] == sorted(RIGID_JOINTS, key=names.index)
    rest_map = {"rest": used_vertices(polys, pj < 0)}
    for p in pieces:
        j = names.index(p["microcap_joint"])
        assert p.parent == arm and p.parent_type == "BONE" and p.parent_bone == p["microcap_joint"]
        assert not [m for m in p.modifiers if m.type == "ARMATURE"]
        assert len(p.data.polygons) == int((pj == j).sum())
        rest_map[p.name] = used_vertices(polys, pj == j)
        assert len(p.data.vertices) == len(rest_map[p.name])
    assert len(split.data.polygons) == int((pj < 0).sum())
    assert len(split.data.vertices) == len(rest_map["rest"]) < V
    assert [m.type for m in split.modifiers] == ["ARMATURE"]
    # Nothing rigid is left in the rest.
    assert deform.bind_mesh(split, arm, sk).stats["rigid_polygons"] == 0
    worst = 0.0
    for f in frames + [12]:
        bpy.context.scene.frame_set(f)
        want = world_vertices(whole)
        got = world_vertices(split)
        worst = max(worst, np.abs(got - want[rest_map["rest"]]).max())
        for p in pieces:
            worst = max(worst, np.abs(world_vertices(p) - want[rest_map[p.name]]).max())
    print(f"split vs unsplit: worst world vertex difference {worst:.3g} m over frames {frames + [12]}")
    assert worst < 1e-4
    # The scene's other objects were not touched; the whole character still moves.
    bpy.context.scene.frame_set(1)
    a = world_vertices(whole)
    bpy.context.scene.frame_set(31)
    assert np.abs(world_vertices(whole) - a).max() > 0.1


def test_split_with_nothing_rigid_and_errors(scene, sk):
    arm = hanim_rig(sk)
    obj, _, _ = build_character(sk, arm)
    # Threshold 1: still rigid (weights are exactly 1). Rigid vertices off: nothing to split.
    skin = deform.bind_mesh(obj, arm, sk, threshold=1.0)
    assert skin.stats["rigid_groups"] == 5
    before = len(obj.data.vertices)
    bad = deform.bind_mesh(obj, arm, sk)
    obj.data.vertices.add(1)  # the mesh changed since the bind
    with pytest.raises(deform.SplitError, match="bind it again"):
        deform.split_polygon_groups(obj, arm, sk, skin=bad)
    assert len(obj.data.vertices) == before + 1
    assert len(bpy.data.objects) == len(scene.before["objects"]) + 2  # rig and character only


# ----------------------------------------------------------------------------------------------
# export_point_cache


BASES = {
    "rigid": Matrix.Translation((0.02, -0.01, 0.03)) @ Matrix.Rotation(0.1, 4, "Z"),
    "uniform scale": Matrix.Translation((0.0, 0.05, 0.0)) @ Matrix.Rotation(-0.3, 4, "X") @
                     Matrix.Scale(1.25, 4),
    "uneven scale": Matrix.Rotation(0.2, 4, "Y") @ Matrix.Diagonal((1.0, 0.8, 1.3, 1.0)),
}


@pytest.mark.parametrize("basis", list(BASES))
def test_point_cache_read_back_by_blender(scene, sk, tmp_path, basis):
    """The mesh object's own transform (under the armature) is rigid, uniformly scaled or
    unevenly scaled: the cache is in its local space in every case."""
    arm = hanim_rig(sk)
    obj, _, _ = build_character(sk, arm, basis=BASES[basis])
    motion = synthetic_motion(sk)  # 60 Hz, the scene at 30 fps: every other sample
    baked = bake.bake_motion(arm, motion, "hanim", frame_start=1)
    skin = deform.bind_mesh(obj, arm, sk)
    K = baked.frame_count
    V = len(obj.data.vertices)
    calls = []
    results = {}
    for fmt in ("pc2", "mdd"):
        path = str(tmp_path / f"take.{fmt}")
        results[fmt] = deform.export_point_cache(obj, arm, motion, path, fmt, skin=skin,
                                                 progress=lambda d, t: calls.append((d, t)))
        assert results[fmt].frame_count == K == 31 and results[fmt].vertex_count == V
        assert results[fmt].frame_start == 1 and results[fmt].fps == FPS
        assert not os.path.exists(path + ".partial")
    assert calls[0] == (0, K) and calls[-1] == (K, K)

    # File layouts, by hand.
    with open(results["pc2"].path, "rb") as f:
        head = f.read(32)
        assert struct.unpack("<12siiffi", head) == (b"POINTCACHE2\0", 1, V, 1.0, 1.0, K)
        assert os.path.getsize(results["pc2"].path) == 32 + K * V * 12
    with open(results["mdd"].path, "rb") as f:
        assert struct.unpack(">2i", f.read(8)) == (K, V)
        times = np.frombuffer(f.read(4 * K), ">f4")
        assert np.allclose(times, np.arange(K) / FPS, atol=1e-7)
        assert os.path.getsize(results["mdd"].path) == 8 + 4 * K + K * V * 12
    pc2, _ = microcap.pointcache.read_point_cache(results["pc2"].path)
    mdd, _ = microcap.pointcache.read_point_cache(results["mdd"].path)
    assert np.array_equal(pc2, mdd)

    # The native deformation at scene frame 1 + k is the motion's sample 2k.
    check = [0, 7, 16, 30]
    native = {k: native_local(skin, obj, arm, motion.world_rotations[2 * k], motion.world_positions[2 * k])
              for k in check}
    for k in check:
        assert np.abs(pc2[k] - native[k]).max() < 1e-5

    # Blender's MeshCache modifier reads both files on copies without the armature.
    readers = {}
    for fmt in ("pc2", "mdd"):
        copy = obj.copy()
        copy.data = obj.data.copy()
        copy.name = f"Cache {fmt}"
        bpy.context.scene.collection.objects.link(copy)
        mod = deform.add_mesh_cache(copy, results[fmt].path, frame_start=1)
        assert copy.modifiers[0] == mod and mod.cache_format == fmt.upper()
        assert not any(m.show_viewport for m in copy.modifiers if m.type == "ARMATURE")
        readers[fmt] = copy
    worst_cache = worst_blender = 0.0
    for k in check:
        bpy.context.scene.frame_set(1 + k)
        blender_lbs = local_vertices(obj)  # the Armature modifier on the baked action
        for fmt, copy in readers.items():
            got = local_vertices(copy)
            worst_cache = max(worst_cache, np.abs(got - native[k]).max())
        worst_blender = max(worst_blender, np.abs(blender_lbs - native[k]).max())
    print(f"point cache: MeshCache vs native {worst_cache:.3g}, Armature modifier vs native "
          f"{worst_blender:.3g} (object-space metres, frames {[1 + k for k in check]})")
    assert worst_cache < 1e-4
    assert worst_blender < 1e-4


def test_mdd_read_by_io_shape_mdd(scene, sk, tmp_path):
    """Blender's own MDD importer (io_shape_mdd: one shape key per frame) reads the export.
    Bundled with Blender 3.x; an extension (not installed) from 4.2."""
    if addon_utils.enable("io_shape_mdd", default_set=False) is None:
        pytest.skip(f"io_shape_mdd is not bundled with Blender {bpy.app.version_string}")
    arm = hanim_rig(sk)
    obj, _, _ = build_character(sk, arm)
    motion = synthetic_motion(sk, frames=21)
    skin = deform.bind_mesh(obj, arm, sk)
    result = deform.export_point_cache(obj, arm, motion, str(tmp_path / "take.mdd"), "mdd", skin=skin)
    V = len(obj.data.vertices)
    target = obj.copy()
    target.data = obj.data.copy()
    bpy.context.scene.collection.objects.link(target)
    with bpy.context.temp_override(object=target, active_object=target, selected_objects=[target]):
        assert bpy.ops.import_shape.mdd(filepath=result.path, frame_start=1) == {"FINISHED"}
    keys = target.data.shape_keys.key_blocks
    assert len(keys) == result.frame_count + 1 == 11 + 1
    for k in (0, 4, 10):
        co = np.empty(V * 3, np.float32)
        keys[f"frame_{k:04d}"].data.foreach_get("co", co)
        want = native_local(skin, obj, arm, motion.world_rotations[2 * k], motion.world_positions[2 * k])
        assert np.abs(co.reshape(V, 3) - want).max() < 1e-5


def test_point_cache_errors(scene, sk, tmp_path):
    arm = hanim_rig(sk)
    obj, _, _ = build_character(sk, arm)
    motion = synthetic_motion(sk, frames=5)
    with pytest.raises(PointCacheError, match="format must be one of pc2, mdd"):
        deform.export_point_cache(obj, arm, motion, str(tmp_path / "x.abc"), "abc")
    with pytest.raises(PointCacheError, match="does not exist"):
        deform.export_point_cache(obj, arm, motion, str(tmp_path / "no" / "x.pc2"))
    tall = microcap.load_skeleton("hanim/loa1", 1.95)
    other = synthetic_motion(tall, frames=5)
    with pytest.raises(PointCacheError, match="bind the mesh on the motion's skeleton"):
        deform.export_point_cache(obj, arm, other, str(tmp_path / "x.pc2"))
    assert not os.listdir(tmp_path)
    with pytest.raises(PointCacheError, match="expected a .pc2 or .mdd"):
        deform.add_mesh_cache(obj, str(tmp_path / "x.abc"))
