# SPDX-License-Identifier: GPL-3.0-or-later
import threading

import numpy as np
import pytest

import microcap


def quat_matrices(q):
    """(J, 3, 3) rotation matrices, float64, from (x, y, z, w)."""
    x, y, z, w = (q[:, i].astype(np.float64) for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def reference(sk, positions, normals, dense, rot, pos, threshold=0.999):
    """Equations 23-25 in numpy, float64: M(j) = M_world(j) M_ref(j)^-1, M_ref = [I | C_j]."""
    w = dense.astype(np.float64)
    w = w / w.sum(1, keepdims=True)
    rigid = w.max(1) >= threshold
    top = w.argmax(1)
    w[rigid] = 0
    w[rigid, top[rigid]] = 1
    r = quat_matrices(rot)
    c = np.asarray(sk.rest_positions, np.float64)
    t = pos.astype(np.float64) - np.einsum("jab,jb->ja", r, c)
    m_r = np.einsum("vj,jab->vab", w, r)
    m_t = w @ t
    p = np.einsum("vab,vb->va", m_r, positions.astype(np.float64)) + m_t
    n = np.einsum("vab,vb->va", m_r, normals.astype(np.float64))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p, n


def make_mesh(sk, v, seed, kinds=(1, 2, 3, 4, 6)):
    rng = np.random.default_rng(seed)
    j = len(sk)
    dense = np.zeros((v, j), np.float32)
    for i in range(v):
        k = kinds[rng.integers(len(kinds))]
        joints = rng.choice(j, size=k, replace=False)
        dense[i, joints] = rng.uniform(0.05, 1.0, size=k) if k > 1 else 1.0
    dense /= dense.sum(1, keepdims=True)
    centres = np.asarray(sk.rest_positions, np.float32)[dense.argmax(1)]
    positions = (centres + rng.uniform(-0.1, 0.1, (v, 3))).astype(np.float32)
    normals = rng.normal(size=(v, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return positions, normals, dense


def random_pose(sk, seed):
    rng = np.random.default_rng(seed)
    local = rng.normal(size=(len(sk), 4)).astype(np.float32)
    local[:, 3] += 3.0
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    return microcap.forward_kinematics(sk, local, np.float32([0.2, -0.1, 0.5]))


def test_random_poses_match_the_reference(loa1):
    positions, normals, dense = make_mesh(loa1, 2000, 1)
    skin = microcap.skin.build(loa1, positions, normals, dense)
    assert skin.stats["rigid_vertices"] > 0 and set(skin.stats["blended"]) == {2, 3, 4, 6}
    for seed in range(4):
        rot, pos = random_pose(loa1, seed)
        p, n = skin.deform(rot, pos)
        ref_p, ref_n = reference(loa1, positions, normals, dense, rot, pos)
        assert p.shape == (2000, 3) and p.dtype == np.float32
        assert np.abs(p - ref_p).max() < 1e-5
        assert np.abs(n - ref_n).max() < 1e-5


def test_rest_pose_reproduces_the_mesh(loa1):
    positions, normals, dense = make_mesh(loa1, 500, 2)
    skin = microcap.skin.build(loa1, positions, normals, dense)
    rot, pos = microcap.forward_kinematics(loa1, np.tile(np.float32([0, 0, 0, 1]), (len(loa1), 1)))
    p, n = skin.deform(rot, pos)
    assert np.abs(p - positions).max() < 1e-6
    assert np.abs(n - normals).max() < 1e-5


def test_rigid_vertices_ride_their_joint(loa1):
    positions, normals, dense = make_mesh(loa1, 400, 3, kinds=(1,))
    dense[::3] *= 0.9995  # still rigid: at least 0.999 on one joint once normalised ...
    dense[::3, 0] += 0.0005  # ... with a trace of another
    skin = microcap.skin.build(loa1, positions, normals, dense)
    assert skin.stats["rigid_vertices"] == 400
    rot, pos = random_pose(loa1, 5)
    p, n = skin.deform(rot, pos)
    j = dense.argmax(1)
    r = quat_matrices(rot)[j]
    local = np.einsum("vba,vb->va", r, p - pos[j])  # R^T (p - P)
    assert np.abs(local - (positions - np.asarray(loa1.rest_positions)[j])).max() < 2e-6
    assert np.abs(np.einsum("vba,vb->va", r, n) - normals).max() < 2e-6


def test_vertex_groups_flat_buffers_and_stats(loa1):
    positions, normals, dense = make_mesh(loa1, 300, 4)
    dense[:10] *= 2.0  # not summing to 1: normalised and counted
    groups = {}
    for j, name in enumerate(loa1.joint_names):
        idx = np.nonzero(dense[:, j])[0]
        if len(idx):
            groups[name] = (idx, dense[idx, j])
    a = microcap.skin.build(loa1, positions, normals, dense)
    b = microcap.Skin is type(a) and microcap.skin.build(loa1, positions, normals, groups)
    assert a.stats == b.stats and a.stats["normalized_rows"] == 10
    assert a.stats["rigid_vertices"] + sum(a.stats["blended"].values()) == 300
    assert sorted(a.vertex_order) == list(range(300))
    rot, pos = random_pose(loa1, 6)
    flat_p = np.full(900, np.nan, np.float32)
    flat_n = np.full(900, np.nan, np.float32)
    out_p, out_n = b.deform(rot, pos, out_positions=flat_p, out_normals=flat_n, threads=1)
    assert out_p is flat_p and out_n is flat_n
    p, n = a.deform(rot, pos)
    np.testing.assert_array_equal(flat_p.reshape(-1, 3), p)
    np.testing.assert_array_equal(flat_n.reshape(-1, 3), n)
    # Positions only.
    p_only, none = a.deform(rot, pos, normals=False)
    assert none is None
    np.testing.assert_array_equal(p_only, p)


def test_polygon_groups(loa1):
    j = len(loa1)
    positions = np.zeros((5, 3), np.float32)
    dense = np.zeros((5, j), np.float32)
    dense[:4, 7] = 1
    dense[4, 7] = dense[4, 8] = 0.5
    skin = microcap.skin.build(loa1, positions, None, dense, polygons=[[0, 1, 2, 3], [2, 3, 4]])
    assert list(skin.polygon_joints) == [7, -1]
    assert skin.stats["rigid_polygons"] == 1 and skin.stats["polygons"] == 2
    tri = microcap.skin.build(loa1, positions, None, dense, polygons=np.array([[0, 1, 2], [1, 2, 4]]))
    assert list(tri.polygon_joints) == [7, -1]
    assert not skin.has_normals
    with pytest.raises(ValueError, match="built without normals"):
        skin.deform(*random_pose(loa1, 0), normals=True)


def test_two_threads_match_one(loa1):
    positions, normals, dense = make_mesh(loa1, 50000, 7)
    skin = microcap.skin.build(loa1, positions, normals, dense)
    rot, pos = random_pose(loa1, 8)
    p1, n1 = skin.deform(rot, pos, threads=1)
    p2, n2 = skin.deform(rot, pos, threads=2)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(n1, n2)


def test_deform_releases_the_gil(loa1):
    positions, normals, dense = make_mesh(loa1, 20000, 9)
    skin = microcap.skin.build(loa1, positions, normals, dense)
    rot, pos = random_pose(loa1, 1)
    results = []
    threads = [threading.Thread(target=lambda: results.append(skin.deform(rot, pos, threads=1)[0]))
               for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])


def test_errors_say_what_is_wrong(loa1):
    j = len(loa1)
    positions = np.zeros((3, 3), np.float32)
    dense = np.eye(3, j, dtype=np.float32)
    skin = microcap.skin.build(loa1, positions, None, dense)
    with pytest.raises(ValueError, match="the mesh has no vertices"):
        microcap.skin.build(loa1, np.zeros((0, 3), np.float32), None, np.zeros((0, j), np.float32))
    with pytest.raises(ValueError, match=r"positions: expected shape \(V, 3\), got \(3, 2\)"):
        microcap.skin.build(loa1, np.zeros((3, 2), np.float32), None, dense)
    with pytest.raises(ValueError, match=r"normals: expected shape \(3, 3\), got \(2, 3\)"):
        microcap.skin.build(loa1, positions, np.zeros((2, 3), np.float32), dense)
    with pytest.raises(ValueError, match=rf"weights: expected shape \(3, {j}\) \(vertices x joints\), got \(3, 5\)"):
        microcap.skin.build(loa1, positions, None, dense[:, :5])
    bad = dense.copy()
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match=rf"vertex 1, group '{loa1.joint_names[4]}' \(dense column 4\): weight nan is not finite"):
        microcap.skin.build(loa1, positions, None, bad)
    bad = dense.copy()
    bad[2, 1] = -0.5
    with pytest.raises(ValueError, match="vertex 2, group .*: weight -0.5 is negative"):
        microcap.skin.build(loa1, positions, None, bad)
    with pytest.raises(ValueError, match="group 'l_tail': no joint 'l_tail' in skeleton"):
        microcap.skin.build(loa1, positions, None, {"l_tail": ([0, 1, 2], [1, 1, 1])})
    with pytest.raises(ValueError, match="vertex 1 has no weight on any joint"):
        microcap.skin.build(loa1, positions, None, {loa1.joint_names[0]: ([0, 2], [1, 1])})
    with pytest.raises(ValueError, match="vertex index 5 out of range"):
        microcap.skin.build(loa1, positions, None, {loa1.joint_names[0]: ([0, 1, 2, 5], [1, 1, 1, 1])})
    many = np.zeros((3, j), np.float32)
    many[:, :6] = 1
    with pytest.raises(ValueError, match="vertex 0 has 6 influences .* at most 4 are supported"):
        microcap.skin.build(loa1, positions, None, many, max_influences=4)
    with pytest.raises(ValueError, match="polygon 0 has 2 vertices; expected at least 3"):
        microcap.skin.build(loa1, positions, None, dense, polygons=[[0, 1], [0, 1, 2]])

    rot, pos = random_pose(loa1, 0)
    with pytest.raises(ValueError, match=rf"world_rotations: expected shape \({j}, 4\), got \({j - 1}, 4\)"):
        skin.deform(rot[:-1], pos)
    with pytest.raises(ValueError, match=rf"world_positions: expected shape \({j}, 3\), got \(1, {j}, 3\)"):
        skin.deform(rot, pos[None])
    with pytest.raises(ValueError, match=r"out_positions: expected shape \(3, 3\) or \(9,\), got \(4, 3\)"):
        skin.deform(rot, pos, out_positions=np.zeros((4, 3), np.float32))
    with pytest.raises(TypeError, match="out_positions: expected dtype float32, got float64"):
        skin.deform(rot, pos, out_positions=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="C-contiguous"):
        skin.deform(rot, pos, out_positions=np.zeros((3, 6), np.float32)[:, ::2])
    bad_rot = rot.copy()
    bad_rot[2] *= 2
    with pytest.raises(ValueError, match=rf"world_rotations\[2\] \(joint '{loa1.joint_names[2]}'\) has norm 2"):
        skin.deform(bad_rot, pos)
    bad_rot[2] = np.nan
    with pytest.raises(ValueError, match=r"world_rotations\[2\] .* is not finite"):
        skin.deform(bad_rot, pos)
    with pytest.raises(ValueError, match="threads: expected at least 1, got 0"):
        skin.deform(rot, pos, threads=0)
