# SPDX-License-Identifier: GPL-3.0-or-later
"""docs/conventions.md against Blender itself: the H-Anim -> Blender frame change is +90 degrees
about X, the same as Blender's own axis conversion for Y-up files (the BVH importer's default)."""
import math

import numpy as np
from bpy_extras.io_utils import axis_conversion
from mathutils import Quaternion

from microcap import quat

HANIM_TO_BLENDER = np.array([math.sin(math.pi / 4), 0, 0, math.cos(math.pi / 4)], np.float32)


def test_frame_change_matches_blender_axis_conversion():
    blender = np.array(axis_conversion(from_forward="-Z", from_up="Y"), np.float32)
    np.testing.assert_allclose(quat.to_matrix(HANIM_TO_BLENDER), blender, atol=1e-6)
    # H-Anim up (+Y) is Blender up (+Z); H-Anim forward (+Z) faces Blender's front view (-Y);
    # the figure's left (+X) stays +X.
    axes = np.eye(3, dtype=np.float32)
    np.testing.assert_allclose(quat.rotate(HANIM_TO_BLENDER, axes),
                               [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-6)


def test_component_order_at_the_blender_boundary():
    """Ours is (x, y, z, w); mathutils takes (w, x, y, z)."""
    q = np.array([0.1, 0.2, 0.3, 0.9], np.float32)
    q /= np.linalg.norm(q)
    theirs = Quaternion((q[3], q[0], q[1], q[2]))
    np.testing.assert_allclose(quat.to_matrix(q), np.array(theirs.to_matrix()), atol=1e-6)
    axis, angle, _ = quat.to_axis_angle(q)
    assert math.isclose(angle[()], theirs.angle, abs_tol=1e-6)
    np.testing.assert_allclose(axis, theirs.axis, atol=1e-6)
