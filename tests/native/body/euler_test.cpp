// SPDX-License-Identifier: GPL-3.0-or-later
// EulerZxyJob: the angles that made a rotation come back (R = Rz Rx Ry), continuous past +-180
// degrees, gimbal lock keeps y, bad input refused by name, no allocation. The job against the
// numpy reference (bvh.euler_zxy_reference) is tests/python/test_bvh_native.py.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "allocation_counter.h"
#include "microcap/body/euler.h"

namespace {

using namespace microcap;

Quat zxy(double z, double x, double y) {
  const Quat qz = glm::angleAxis(float(z), Vec3(0, 0, 1));
  const Quat qx = glm::angleAxis(float(x), Vec3(1, 0, 0));
  const Quat qy = glm::angleAxis(float(y), Vec3(0, 1, 0));
  return qz * qx * qy;
}

TEST(EulerZxy, GivesBackTheGeneratingAnglesContinuously) {
  // Two joints: z and y turn twice round (one way and the other), x swings within +-70 degrees.
  const std::size_t frames = 400, joints = 2;
  std::vector<Quat> q(frames * joints);
  std::vector<double> truth(frames * joints * 3);
  for (std::size_t f = 0; f < frames; ++f) {
    const double t = double(f) / double(frames - 1);
    const double a[2][3] = {{-3.0 + 12.0 * t, 1.2 * std::sin(5 * t), 2.8 - 11.0 * t},
                            {0.3, -0.5 + t, 0.1 * t}};
    for (std::size_t j = 0; j < joints; ++j) {
      q[f * joints + j] = zxy(a[j][0], a[j][1], a[j][2]) * (j ? -1.0f : 1.0f);  // sign: no matter
      for (int c = 0; c < 3; ++c) truth[(f * joints + j) * 3 + c] = a[j][c];
    }
  }
  std::vector<double> angles(frames * joints * 3);
  std::string why;
  ASSERT_TRUE((EulerZxyJob{frames, joints, q, angles}.Run(&why))) << why;
  for (std::size_t i = 0; i < angles.size(); ++i) EXPECT_NEAR(angles[i], truth[i], 2e-5) << i;
}

TEST(EulerZxy, GimbalLockKeepsThePreviousY) {
  // x at exactly +90 degrees ((0.5, 0.5, 0.5, 0.5) is Rz Rx(90) Ry with z + y = 90 degrees, exact
  // in float): there only z + y is defined, and y stays what it was the frame before.
  const std::vector<Quat> q = {zxy(0.4, 1.2, 0.3), Quat(0.5f, 0.5f, 0.5f, 0.5f)};
  std::vector<double> angles(6);
  ASSERT_TRUE((EulerZxyJob{2, 1, q, angles}.Run()));
  EXPECT_NEAR(angles[2], 0.3, 1e-6);
  EXPECT_DOUBLE_EQ(angles[4], M_PI / 2);
  EXPECT_DOUBLE_EQ(angles[5], angles[2]);                // y kept
  EXPECT_NEAR(angles[3] + angles[5], M_PI / 2, 1e-12);   // z + y as the rotation says
}

TEST(EulerZxy, RefusesBadInputByName) {
  std::vector<Quat> q(6, Quat(1, 0, 0, 0));
  std::vector<double> angles(18), short_angles(17);
  std::string why;
  EXPECT_FALSE((EulerZxyJob{2, 2, q, angles}.Validate(&why)));
  EXPECT_NE(why.find("rotations: expected 4 quaternions (2 frames x 2 joints), got 6"), std::string::npos) << why;
  EXPECT_FALSE((EulerZxyJob{3, 2, q, short_angles}.Validate(&why)));
  EXPECT_NE(why.find("angles: expected 18, got 17"), std::string::npos) << why;
  q[3] = Quat(0, 0, 0, 0);
  EXPECT_FALSE((EulerZxyJob{3, 2, q, angles}.Run(&why)));
  EXPECT_NE(why.find("frame 1, joint 1 is zero or not finite"), std::string::npos) << why;
}

TEST(EulerZxy, RunAllocatesNothing) {
  std::vector<Quat> q(1000 * 17);
  for (std::size_t i = 0; i < q.size(); ++i) q[i] = zxy(0.01 * double(i), 0.3, -0.002 * double(i));
  std::vector<double> angles(3 * q.size());
  const EulerZxyJob job{1000, 17, q, angles};
  ASSERT_TRUE(job.Validate());
  const long before = microcap::testing::allocations();
  ASSERT_TRUE(job.Run());
  EXPECT_EQ(microcap::testing::allocations(), before);
}

}  // namespace
