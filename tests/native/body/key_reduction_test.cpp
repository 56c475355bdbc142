// SPDX-License-Identifier: GPL-3.0-or-later
// KeyReductionJob: the bound holds at every frame, corners of a piecewise-linear curve are the
// keys kept, bad input is refused by name, and Run() allocates nothing. The job against the
// Python reference on random motions is tests/python/test_keyframes.py.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include "allocation_counter.h"
#include "microcap/body/key_reduction.h"

namespace {

using microcap::KeyReductionJob;

// Unit quaternions (x, y, z, w) turning about a slowly wandering axis, hemisphere-continuous.
std::vector<double> smooth_rotations(std::size_t keys, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> phase(0.0, 6.28);
  const double a = phase(rng), b = phase(rng), c = phase(rng);
  std::vector<double> q(4 * keys);
  for (std::size_t k = 0; k < keys; ++k) {
    const double t = double(k) / 100.0;
    const double angle = 0.8 * std::sin(1.3 * t + a) + 0.3 * std::sin(4.1 * t + b);
    double axis[3] = {std::cos(0.7 * t + c), std::sin(0.5 * t), 0.6};
    const double n = std::sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]);
    for (int i = 0; i < 3; ++i) q[4 * k + i] = std::sin(angle / 2) * axis[i] / n;
    q[4 * k + 3] = std::cos(angle / 2);
  }
  return q;
}

// The angle between q_k and the normalised linear interpolation of the kept keys around it.
double worst_angle(const std::vector<double>& q, const std::vector<std::uint8_t>& keep) {
  const std::size_t keys = keep.size();
  double worst = 0.0;
  std::size_t i = 0;
  for (std::size_t j = 1; j < keys; ++j) {
    if (!keep[j]) continue;
    for (std::size_t k = i; k <= j; ++k) {
      const double u = double(k - i) / double(j - i);
      double l[4], ll = 0.0, d = 0.0, qq = 0.0;
      for (int c = 0; c < 4; ++c) {
        l[c] = q[4 * i + c] * (1 - u) + q[4 * j + c] * u;
        ll += l[c] * l[c];
        qq += q[4 * k + c] * q[4 * k + c];
        d += l[c] * q[4 * k + c];
      }
      worst = std::max(worst, 2.0 * std::acos(std::min(1.0, std::fabs(d) / std::sqrt(ll * qq))));
    }
    i = j;
  }
  return worst;
}

TEST(KeyReduction, EveryFrameWithinTheBoundWithFewKeys) {
  for (unsigned seed = 1; seed <= 5; ++seed) {
    const std::size_t keys = 3000;
    const auto q = smooth_rotations(keys, seed);
    std::vector<std::uint8_t> keep(keys);
    const double bound = 0.5 * M_PI / 180.0;
    KeyReductionJob job{q, {}, bound, 1e-3, keep};
    std::size_t kept = 0;
    std::string why;
    ASSERT_TRUE(job.Run(&why, &kept)) << why;
    EXPECT_EQ(keep.front(), 1);
    EXPECT_EQ(keep.back(), 1);
    EXPECT_LT(kept, keys / 5) << "seed " << seed;
    EXPECT_GT(kept, 2u);
    const double worst = worst_angle(q, keep);
    EXPECT_LE(worst, bound * (1 + 1e-9)) << "seed " << seed;
    EXPECT_GT(worst, bound / 4) << "the reduction should use the error it is allowed";
  }
}

TEST(KeyReduction, KeepsTheCornersOfAPiecewiseLinearCurve) {
  // Components linear between unit corners at frames 0, 40, 100 and 150 (so each sample,
  // normalised, is exactly the normalised interpolation of its corners): those four keys.
  double corners[4][4] = {{0, 0, 0, 1}, {0.4, 0, 0, 0.9}, {0.4, 0.5, 0, 0.8}, {0, 0.2, 0.3, 0.9}};
  for (auto& c : corners) {
    const double n = std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3]);
    for (double& v : c) v /= n;
  }
  const std::size_t at[4] = {0, 40, 100, 150};
  std::vector<double> q(4 * 151);
  for (int s = 0; s < 3; ++s) {
    for (std::size_t k = at[s]; k <= at[s + 1]; ++k) {
      const double u = double(k - at[s]) / double(at[s + 1] - at[s]);
      double n2 = 0.0;
      for (int c = 0; c < 4; ++c) {
        q[4 * k + c] = corners[s][c] * (1 - u) + corners[s + 1][c] * u;
        n2 += q[4 * k + c] * q[4 * k + c];
      }
      for (int c = 0; c < 4; ++c) q[4 * k + c] /= std::sqrt(n2);  // the job takes unit rotations
    }
  }
  std::vector<std::uint8_t> keep(151);
  std::size_t kept = 0;
  ASSERT_TRUE((KeyReductionJob{q, {}, 0.1 * M_PI / 180.0, 1e-3, keep}.Run(nullptr, &kept)));
  std::vector<std::size_t> kept_at;
  for (std::size_t k = 0; k < keep.size(); ++k) if (keep[k]) kept_at.push_back(k);
  EXPECT_EQ(kept_at, (std::vector<std::size_t>{0, 40, 100, 150}));
  EXPECT_EQ(kept, 4u);
}

TEST(KeyReduction, LocationsAddTheirOwnBound) {
  const std::size_t keys = 200;
  std::vector<double> q(4 * keys, 0.0), p(3 * keys, 0.0);
  for (std::size_t k = 0; k < keys; ++k) q[4 * k + 3] = 1.0;  // constant rotation
  p[3 * 120 + 1] = 0.01;                                        // one 1 cm bump at frame 120
  std::vector<std::uint8_t> keep(keys);
  std::size_t kept = 0;
  ASSERT_TRUE((KeyReductionJob{q, {}, 0.01, 1e-3, keep}.Run(nullptr, &kept)));
  EXPECT_EQ(kept, 2u);  // rotations alone: the ends
  ASSERT_TRUE((KeyReductionJob{q, p, 0.01, 1e-3, keep}.Run(nullptr, &kept)));
  EXPECT_EQ(keep[120], 1);
  EXPECT_EQ(kept, 5u);  // the ends, the bump and the frames either side of it
  EXPECT_EQ(keep[119] + keep[121], 2);
}

TEST(KeyReduction, ShortCurvesKeepEveryKey) {
  for (std::size_t keys : {0u, 1u, 2u}) {
    std::vector<double> q(4 * keys, 0.5);
    std::vector<std::uint8_t> keep(keys, 7);
    std::size_t kept = 99;
    ASSERT_TRUE((KeyReductionJob{q, {}, 0.01, 1e-3, keep}.Run(nullptr, &kept)));
    EXPECT_EQ(kept, keys);
    for (auto v : keep) EXPECT_EQ(v, 1);
  }
}

TEST(KeyReduction, RefusesBadInputByName) {
  std::vector<double> q(4 * 10, 0.5), p(3 * 9, 0.0);
  std::vector<std::uint8_t> keep(10), short_keep(9);
  std::string why;
  EXPECT_FALSE((KeyReductionJob{std::span<const double>(q).first(39), {}, 0.01, 1e-3, keep}.Validate(&why)));
  EXPECT_NE(why.find("rotations: expected 4 values per key"), std::string::npos) << why;
  EXPECT_FALSE((KeyReductionJob{q, p, 0.01, 1e-3, keep}.Validate(&why)));
  EXPECT_NE(why.find("locations: expected 30"), std::string::npos) << why;
  EXPECT_FALSE((KeyReductionJob{q, {}, 0.01, 1e-3, short_keep}.Validate(&why)));
  EXPECT_NE(why.find("keep: expected 10, got 9"), std::string::npos) << why;
  EXPECT_FALSE((KeyReductionJob{q, {}, 0.0, 1e-3, keep}.Validate(&why)));
  EXPECT_NE(why.find("max_error_rad"), std::string::npos) << why;
  EXPECT_FALSE((KeyReductionJob{q, {}, NAN, 1e-3, keep}.Validate(&why)));
  q[4 * 6 + 2] = NAN;
  EXPECT_FALSE((KeyReductionJob{q, {}, 0.01, 1e-3, keep}.Run(&why)));
  EXPECT_NE(why.find("key 6"), std::string::npos) << why;
  for (int c = 0; c < 4; ++c) q[4 * 6 + c] = 0.0;
  EXPECT_FALSE((KeyReductionJob{q, {}, 0.01, 1e-3, keep}.Run(&why)));
  EXPECT_NE(why.find("key 6 is not a unit quaternion"), std::string::npos) << why;
  q[4 * 6] = 1.1;  // not unit
  EXPECT_FALSE((KeyReductionJob{q, {}, 0.01, 1e-3, keep}.Run(&why)));
  EXPECT_NE(why.find("key 6 is not a unit quaternion (squared norm 1.21"), std::string::npos) << why;
}

TEST(KeyReduction, RunAllocatesNothing) {
  const auto q = smooth_rotations(5000, 3);
  std::vector<double> p(3 * 5000, 0.0);
  std::vector<std::uint8_t> keep(5000);
  const KeyReductionJob job{q, p, 0.005, 1e-3, keep};
  ASSERT_TRUE(job.Validate());
  const long before = microcap::testing::allocations();
  std::size_t kept = 0;
  ASSERT_TRUE(job.Run(nullptr, &kept));
  EXPECT_EQ(microcap::testing::allocations(), before);
  EXPECT_GT(kept, 2u);
}

}  // namespace
