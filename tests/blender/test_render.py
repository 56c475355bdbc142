# SPDX-License-Identifier: GPL-3.0-or-later
"""Workbench renders headless in this Blender: scripts/batch_convert.py's contact sheet
(--formats png) in a Blender process of its own, as a user runs it (a renderer that cannot start,
e.g. EGL or libOpenGL missing, aborts that process: this test fails, the suite goes on). The PNG
is then read here: its size is 4 x 2 tiles, every tile shows something, and the poses differ."""
import os
import subprocess

import bpy
import numpy as np
import pytest

import microcap

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUILD = os.path.dirname(os.path.dirname(microcap.__file__))
TILE_W, TILE_H, GAP, COLUMNS, ROWS = 420, 600, 6, 4, 2  # batch.render_contact_sheet's defaults


@pytest.fixture(scope="module")
def sheet(tmp_path_factory):
    from microcap import performance
    from microcap.simulate import SimulationOptions, simulate_to_take

    d = tmp_path_factory.mktemp("render")
    bvh = performance.performance_bvh(motion=performance.performance_motion(rate_hz=60, duration_s=3.0))
    take = str(d / "walk.mctake")
    simulate_to_take(bvh, SimulationOptions(rate_hz=50, prelude="tpose:1", prelude_rig="hanim/loa1", seed=1), take)
    cmd = [bpy.app.binary_path, "-b", "--factory-startup", "--python",
           os.path.join(ROOT, "scripts", "batch_convert.py"), "--", take, "--out", str(d / "out"),
           "--formats", "png", "--build", BUILD]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    path = d / "out" / "walk.png"
    assert run.returncode == 0 and path.is_file(), (
        f"batch_convert.py --formats png exited {run.returncode}:\n{run.stdout[-2500:]}\n{run.stderr[-2500:]}")
    return str(path)


def test_contact_sheet_renders_the_poses(sheet):
    img = bpy.data.images.load(sheet)
    try:
        w, h = img.size
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    assert (w, h) == (COLUMNS * TILE_W + (COLUMNS + 1) * GAP, ROWS * TILE_H + (ROWS + 1) * GAP)
    px = px.reshape(h, w, 4)[::-1, :, :3]  # Blender's rows start at the bottom: row 0 on top
    tiles = [px[GAP + r * (TILE_H + GAP):GAP + r * (TILE_H + GAP) + TILE_H,
                GAP + c * (TILE_W + GAP):GAP + c * (TILE_W + GAP) + TILE_W]
             for r in range(ROWS) for c in range(COLUMNS)]
    spread = [float(t.std()) for t in tiles]
    assert min(spread) > 0.03, f"a tile is (nearly) one colour: {spread}"
    # The figure in the middle columns of each tile changes with the pose; the sky and floor barely.
    mid = [t[:, TILE_W // 4:3 * TILE_W // 4] for t in tiles]
    diff = [float(np.abs(mid[0] - m).mean()) for m in mid[1:]]
    print(f"\ncontact sheet {w}x{h}; tile spread {min(spread):.3f}..{max(spread):.3f}, "
          f"difference from the first pose {min(diff):.4f}..{max(diff):.4f}")
    assert max(diff) > 0.01, f"every tile shows the same picture: {diff}"
