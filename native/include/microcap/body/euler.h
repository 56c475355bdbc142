// SPDX-License-Identifier: GPL-3.0-or-later
// Joint rotations as continuous Euler angles R = Rz(z) Rx(x) Ry(y), for BVH's "Zrotation
// Xrotation Yrotation" channels (python/microcap/bvh.py writes them; its euler_zxy_reference is
// the numpy reference the tests compare this against).
#pragma once

#include <cstddef>
#include <span>
#include <string>

#include "microcap/body/quat.h"

namespace microcap {

// angles[(f * joints + j) * 3 + (0, 1, 2)] = (z, x, y) radians of rotations[f * joints + j].
// Frame 0 takes the triple with x in [-pi/2, pi/2] and z, y in (-pi, pi]; every later frame the
// one of (z, x, y) and (z + pi, pi - x, y + pi), shifted by whole turns, nearest to the previous
// frame's (sum of absolute differences), so angles run on past +-pi instead of jumping. At gimbal
// lock (cos x < 1e-6) only z + y or z - y is defined: y keeps its previous value (0 at frame 0).
// Rotations are normalised here (in double). Frames run in order; the previous frame's angles are
// read back from the output, so Run() allocates nothing.
struct EulerZxyJob {
  std::size_t frame_count = 0;
  std::size_t joint_count = 0;
  std::span<const Quat> rotations;  // frame_count * joint_count, finite and non-zero
  std::span<double> angles;         // frame_count * joint_count * 3

  bool Validate(std::string* why = nullptr) const;
  bool Run(std::string* why = nullptr) const;
};

}  // namespace microcap
