// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/body/euler.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace microcap {

bool EulerZxyJob::Validate(std::string* why) const {
  auto fail = [why](std::string message) {
    if (why) *why = std::move(message);
    return false;
  };
  const std::size_t n = frame_count * joint_count;
  if (rotations.size() != n) {
    return fail("EulerZxyJob: rotations: expected " + std::to_string(n) + " quaternions (" +
                std::to_string(frame_count) + " frames x " + std::to_string(joint_count) +
                " joints), got " + std::to_string(rotations.size()));
  }
  if (angles.size() != 3 * n) {
    return fail("EulerZxyJob: angles: expected " + std::to_string(3 * n) + ", got " +
                std::to_string(angles.size()));
  }
  return true;
}

bool EulerZxyJob::Run(std::string* why) const {
  if (!Validate(why)) return false;
  constexpr double pi = std::numbers::pi, two_pi = 2.0 * std::numbers::pi;
  const std::size_t joints = joint_count;
  for (std::size_t f = 0; f < frame_count; ++f) {
    for (std::size_t j = 0; j < joints; ++j) {
      const std::size_t k = f * joints + j;
      const Quat& r = rotations[k];
      double x = r.x, y = r.y, z = r.z, w = r.w;
      const double n = std::sqrt(x * x + y * y + z * z + w * w);
      if (!(n > 0.0 && std::isfinite(n))) {
        if (why) {
          *why = "EulerZxyJob: rotation at frame " + std::to_string(f) + ", joint " +
                 std::to_string(j) + " is zero or not finite";
        }
        return false;
      }
      x /= n, y /= n, z /= n, w /= n;
      // The entries of the rotation matrix m[row][col] that R = Rz Rx Ry determines.
      const double m00 = 1 - 2 * (y * y + z * z), m01 = 2 * (x * y - w * z);
      const double m02 = 2 * (x * z + w * y), m11 = 1 - 2 * (x * x + z * z);
      const double m20 = 2 * (x * z - w * y), m21 = 2 * (y * z + w * x);
      const double m22 = 1 - 2 * (x * x + y * y);
      const double sx = std::clamp(m21, -1.0, 1.0);
      double ax = std::asin(sx);
      const double cx = std::sqrt(std::max(0.0, 1.0 - sx * sx));
      double az = std::atan2(-m01, m11);
      double ay = std::atan2(-m20, m22);
      const double* prev = f > 0 ? &angles[3 * (k - joints)] : nullptr;
      if (cx < 1e-6) {
        // At x = +90: row 0 is [cos(z + y), 0, sin(z + y)]; at x = -90: [cos(z - y), 0, -sin(z - y)].
        ay = prev ? prev[2] : 0.0;
        az = sx > 0 ? std::atan2(m02, m00) - ay : std::atan2(-m02, m00) + ay;
      }
      double* out = &angles[3 * k];
      if (!prev) {
        out[0] = az, out[1] = ax, out[2] = ay;
        continue;
      }
      double a[3] = {az, ax, ay}, b[3] = {az + pi, pi - ax, ay + pi};
      double da = 0.0, db = 0.0;
      for (int c = 0; c < 3; ++c) {
        a[c] += two_pi * std::nearbyint((prev[c] - a[c]) / two_pi);
        b[c] += two_pi * std::nearbyint((prev[c] - b[c]) / two_pi);
        da += std::fabs(a[c] - prev[c]);
        db += std::fabs(b[c] - prev[c]);
      }
      const double* chosen = db < da ? b : a;
      out[0] = chosen[0], out[1] = chosen[1], out[2] = chosen[2];
    }
  }
  return true;
}

}  // namespace microcap
