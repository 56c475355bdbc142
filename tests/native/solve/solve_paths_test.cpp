// SPDX-License-Identifier: GPL-3.0-or-later
// The solve's SIMD paths (blocks of 4 frames with SSE2, 8 with AVX2, scalar tails) against the
// scalar reference.
#include "microcap/solve/solve.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <utility>
#include <vector>

#include "microcap/body/dynamics.h"
#include "microcap/body/kinematics.h"
#include "microcap/simd/fp_env.h"
#include "solve/solve_simd.h"  // run_solve on a chosen path
#include "solve_support.h"
#include "test_support.h"

namespace microcap {
namespace {

using testing::kNaN;
using testing::load_loa1;
using testing::RandomRotations;
using testing::Suit;

constexpr detail::Isa kPaths[] = {detail::Isa::scalar, detail::Isa::sse2, detail::Isa::avx2};

std::string path_name(detail::Isa isa) {
  const detail::Isa ran = std::min(isa, detail::best_isa());
  const char* names[] = {"scalar", "sse2", "avx2"};
  return std::string(names[int(isa)]) + (ran != isa ? " (ran as " + std::string(names[int(ran)]) + ")" : "");
}

// A solve's outputs between guard elements, which the kernels' 16-byte stores must leave alone,
// and its own copy of the hold.
struct GuardedOutput {
  static constexpr float kGuard = 7.0f;
  std::size_t n;
  std::vector<Quat> local, world, hold;
  std::vector<Vec3> position;
  std::vector<float> removed;
  std::vector<std::uint32_t> flags;
  GuardedOutput(std::size_t frames, std::size_t joints, std::span<const Quat> initial_hold)
      : n(frames * joints),
        local(n + 2, Quat(kGuard, kGuard, kGuard, kGuard)),
        world(n + 2, Quat(kGuard, kGuard, kGuard, kGuard)),
        hold(initial_hold.begin(), initial_hold.end()),
        position(n + 2, Vec3(kGuard)),
        removed(n + 2, kGuard),
        flags(frames + 2, 7u) {}
  void attach(SolveJob& job) {
    job.local_rotations = std::span(local).subspan(1, n);
    job.world_rotations = std::span(world).subspan(1, n);
    job.world_positions = std::span(position).subspan(1, n);
    job.removed_angles = std::span(removed).subspan(1, n);
    job.frame_flags = std::span(flags).subspan(1, flags.size() - 2);
    job.hold = hold;
  }
  bool guards_intact() const {
    const Quat g(kGuard, kGuard, kGuard, kGuard);
    return local.front() == g && local.back() == g && world.front() == g && world.back() == g &&
           position.front() == Vec3(kGuard) && position.back() == Vec3(kGuard) &&
           removed.front() == kGuard && removed.back() == kGuard && flags.front() == 7u &&
           flags.back() == 7u;
  }
};

// What a comparison covered, so a test can insist that it met what it meant to test.
struct Coverage {
  std::size_t missing_frames = 0, no_root_frames = 0, limited_frames = 0, clamped_joints = 0;
};

// `got` against `want`: 1e-3 rad, 3e-4 m (a leg's length times the 1e-3 rad's share that the
// redistribution's damped steps carry from the reference's libm rounding into a twist, at most
// 1 / (2 lambda) = 5 times it), removed angle 1e-3, flags exactly.
void expect_same_solve(const Skeleton& sk, const GuardedOutput& got, const GuardedOutput& want,
                       const std::string& where, Coverage* coverage = nullptr) {
  const std::size_t joints = sk.joint_count();
  ASSERT_TRUE(got.guards_intact()) << where;
  for (std::size_t k = 1; k <= got.n; ++k) {
    const std::string at = where + ": frame " + std::to_string((k - 1) / joints) + " joint " +
                           sk.names()[(k - 1) % joints];
    ASSERT_LT(angle_between(got.local[k], want.local[k]), 1e-3f) << at;
    ASSERT_LT(angle_between(got.world[k], want.world[k]), 1e-3f) << at;
    ASSERT_LT(glm::length(got.position[k] - want.position[k]), 3e-4f) << at;
    ASSERT_NEAR(got.removed[k], want.removed[k], 1e-3f) << at;
    if (coverage) coverage->clamped_joints += want.removed[k] > 1e-3f;
  }
  for (std::size_t f = 1; f + 1 < got.flags.size(); ++f) {
    ASSERT_EQ(got.flags[f], want.flags[f]) << where << ": frame " << f - 1;
    if (coverage) {
      coverage->missing_frames += (want.flags[f] & kSolveSensorMissing) != 0;
      coverage->no_root_frames += (want.flags[f] & kSolveNoRoot) != 0;
      coverage->limited_frames += (want.flags[f] & kSolveLimited) != 0;
    }
  }
  ASSERT_EQ(got.hold.size(), want.hold.size()) << where;
  for (std::size_t j = 0; j < got.hold.size(); ++j) {
    ASSERT_LT(angle_between(got.hold[j], want.hold[j]), 1e-3f) << where << ": hold " << sk.names()[j];
  }
}

// Solves `job` (outputs unset) on every path and by the reference, from the same initial hold
// (empty: none), and compares them.
Coverage expect_every_path_matches_reference(const Skeleton& sk, SolveJob job,
                                             std::span<const Quat> initial_hold,
                                             const std::string& what) {
  const std::size_t joints = sk.joint_count();
  GuardedOutput want(job.frame_count, joints, initial_hold);
  want.attach(job);
  std::string why;
  EXPECT_TRUE(solve_reference(job, &why)) << why;
  Coverage coverage;
  for (detail::Isa isa : kPaths) {
    GuardedOutput got(job.frame_count, joints, initial_hold);
    got.attach(job);
    EXPECT_TRUE(detail::run_solve(job, isa, &why)) << why;
    expect_same_solve(sk, got, want, what + ", " + path_name(isa), &coverage);
  }
  return coverage;
}

// Readings of free random segment orientations (so most joints leave their limits) with gaps:
// single readings at random (NaN, not unit, infinite), and runs of missing readings longer than
// an AVX2 block on the root's sensor, the centre of gravity's and a knee's.
std::vector<Quat> gappy_readings(const Suit& suit, std::size_t frames, RandomRotations& rng) {
  const Skeleton& sk = suit.sk;
  std::vector<Quat> truth(frames * sk.joint_count());
  for (Quat& q : truth) q = rng.next_float();
  std::vector<Quat> readings = suit.readings_for(truth, frames);
  const Quat gaps[] = {kNaN, Quat(0.5f, 0, 0, 0), Quat(INFINITY, 0, 0, 0), Quat(1.01f, 0, 0, 0)};
  for (Quat& q : readings) {
    if (rng.uniform(0, 1) < 0.04) q = gaps[std::size_t(rng.uniform(0, 4)) % 4];
  }
  auto run = [&](JointIndex joint, std::size_t from, std::size_t length) {
    for (std::size_t s = 0; s < suit.sensors(); ++s) {
      if (suit.joints[s] != joint) continue;
      for (std::size_t f = from; f < std::min(frames, from + length); ++f) readings[f * suit.sensors() + s] = kNaN;
    }
  };
  run(0, 3, 11);
  run(sk.centre_of_gravity(), 17, 19);
  run(JointIndex(sk.find_joint("l_knee")), 0, 27);
  run(JointIndex(sk.find_joint("r_elbow")), frames / 2, 13);
  return readings;
}

std::vector<Quat> random_hold(std::size_t joints, RandomRotations& rng) {
  std::vector<Quat> hold(joints);
  for (Quat& q : hold) q = rng.next_float();
  return hold;
}

TEST(SolvePaths, EveryPathMatchesTheReferenceWithGapsAndLimits) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(41);
  const Suit suit(sk, rng);
  Coverage total;
  // Frame counts below, at and around the block sizes, and a long take whose tail is 3 frames.
  for (std::size_t frames : {1u, 3u, 4u, 7u, 8u, 9u, 12u, 15u, 16u, 29u, 203u}) {
    const std::vector<Quat> readings = gappy_readings(suit, frames, rng);
    for (bool with_hold : {false, true}) {
      SolveJob job = suit.job(readings, frames);
      // Both restrictions: redistributed (the default) and clipped joint by joint.
      job.redistribute = frames % 2 == 1 || !with_hold;
      const std::vector<Quat> hold = with_hold ? random_hold(sk.joint_count(), rng) : std::vector<Quat>{};
      const Coverage c = expect_every_path_matches_reference(
          sk, job, hold, std::to_string(frames) + " frames" + (with_hold ? ", hold" : "") +
                             (job.redistribute ? "" : ", clipped"));
      if (HasFatalFailure()) return;
      total.missing_frames += c.missing_frames;
      total.no_root_frames += c.no_root_frames;
      total.limited_frames += c.limited_frames;
      total.clamped_joints += c.clamped_joints;
    }
  }
  // The comparison did meet gaps, a root without its reading, and the restriction.
  EXPECT_GT(total.missing_frames, 500u);
  EXPECT_GT(total.no_root_frames, 50u);
  EXPECT_GT(total.limited_frames, 500u);
  EXPECT_GT(total.clamped_joints, 3000u);
}

TEST(SolvePaths, TheRootFollowsTheCentreOfGravityOnEveryPath) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(42);
  const Suit full(sk, rng);
  const std::size_t frames = 61;
  const std::vector<Quat> all = gappy_readings(full, frames, rng);
  // Every sensor but the root's: the root takes the centre of gravity's sensor, gaps included.
  // Then neither the root nor the centre of gravity has one: the root holds throughout.
  for (JointIndex also_without : {JointIndex(0), sk.centre_of_gravity()}) {
    std::vector<JointIndex> joints;
    std::vector<Quat> mountings, readings;
    for (std::size_t s = 0; s < full.sensors(); ++s) {
      if (full.joints[s] == 0 || full.joints[s] == also_without) continue;
      joints.push_back(full.joints[s]);
      mountings.push_back(full.mountings[s]);
    }
    for (std::size_t f = 0; f < frames; ++f) {
      for (std::size_t s = 0; s < full.sensors(); ++s) {
        if (full.joints[s] == 0 || full.joints[s] == also_without) continue;
        readings.push_back(all[f * full.sensors() + s]);
      }
    }
    const Suit suit(sk, std::move(joints), std::move(mountings), full.world_to_hanim);
    const SolveJob job = suit.job(readings, frames);
    const std::vector<Quat> hold = random_hold(sk.joint_count(), rng);
    const std::string what = also_without == 0 ? "root without sensor" : "root and pelvis without sensors";
    const Coverage c = expect_every_path_matches_reference(sk, job, hold, what);
    if (HasFatalFailure()) return;
    if (also_without == 0) {
      EXPECT_GE(c.no_root_frames, 3 * 19u) << what;  // the pelvis's gap run, on each path
      EXPECT_LT(c.no_root_frames, 3 * frames / 2) << what;
    } else {
      EXPECT_EQ(c.no_root_frames, 3 * frames) << what;
    }
  }
}

// Two things the kernels hand to the scalar code, and their neighbours in the same blocks:
// readings whose distance from unit length lies just inside and just outside the 1e-3 of
// is_valid_reading(), and local rotations a half-turn swing away from the joint's twist axis
// (restrict_fast()'s exact fallback).
TEST(SolvePaths, EveryPathAgreesAtTheUnitThresholdAndForHalfTurnSwings) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(43);
  const Suit suit(sk, rng);
  const std::size_t frames = 45, joints = sk.joint_count();
  const std::size_t elbow = std::size_t(sk.find_joint("l_elbow"));
  const std::size_t knee = std::size_t(sk.find_joint("r_knee"));
  // A half turn about the joint frame's Y axis, (w, x) = 0: no twist part to split off.
  auto half_turn = [&](std::size_t j) {
    const Quat frame = sk.joint_frames()[j];
    return frame * Quat(0.0f, 0.0f, 1.0f, 0.0f) * conjugate(frame);
  };
  std::vector<Quat> local(frames * joints);
  for (std::size_t k = 0; k < local.size(); ++k) local[k] = k % joints == 0 ? rng.next_float() : Quat(rng.small(1.0));
  for (std::size_t f = 0; f < frames; f += 3) local[f * joints + elbow] = half_turn(elbow);
  for (std::size_t f = 1; f < frames; f += 5) local[f * joints + knee] = half_turn(knee);
  std::vector<Quat> truth(local.size());
  std::vector<Vec3> position(local.size());
  ForwardKinematicsJob fk{&sk, frames, local, {}, truth, position};
  ASSERT_TRUE(fk.Run());
  std::vector<Quat> readings = suit.readings_for(truth, frames);
  // Scaled to the last float that is still valid, or the first that is not, above and below
  // unit length: these decide by the last bit of the norm, which FMA may round otherwise.
  auto at_threshold = [](const Quat& q, float side, bool valid) {
    auto scaled = [&](float s) { return Quat(q.w * s, q.x * s, q.y * s, q.z * s); };
    for (float s = 1.0f + side * 0.99e-3f;;) {
      const float next = std::nextafter(s, side > 0 ? 2.0f : 0.0f);
      if (!is_valid_reading(scaled(next))) return scaled(valid ? s : next);
      s = next;
    }
  };
  std::size_t inside = 0, outside = 0;
  for (std::size_t k = 0; k < readings.size(); k += 2) {
    readings[k] = at_threshold(readings[k], (k / 2) % 2 ? 1.0f : -1.0f, (k / 4) % 2);
    (is_valid_reading(readings[k]) ? inside : outside) += 1;
  }
  ASSERT_GT(inside, 50u);
  ASSERT_GT(outside, 50u);
  SolveJob job = suit.job(readings, frames);
  const Coverage c = expect_every_path_matches_reference(sk, job, {}, "threshold and half turns");
  if (HasFatalFailure()) return;
  EXPECT_GT(c.missing_frames, 0u);
  // The half turns are far outside an elbow's or a knee's limits and are clamped away (clipped,
  // where the removed angle is what each joint's box took).
  GuardedOutput out(frames, joints, {});
  job.redistribute = false;
  EXPECT_GT(expect_every_path_matches_reference(sk, job, {}, "half turns clipped").clamped_joints, 0u);
  out.attach(job);
  ASSERT_TRUE(detail::run_solve(job, detail::Isa::avx2));
  std::size_t turned = 0;
  for (std::size_t f = 0; f < frames; ++f) {
    for (std::size_t j : {elbow, knee}) {
      const std::size_t k = 1 + f * joints + j;
      if (local[f * joints + j] == half_turn(j) && is_valid_reading(readings[f * suit.sensors() + j])) {
        EXPECT_GT(out.removed[k], 1.0f) << "frame " << f << " " << sk.names()[j];
        ++turned;
      }
    }
  }
  EXPECT_GT(turned, 5u);
}

// A live caller solving a take in pieces, the hold carrying each piece's last local rotations
// into the next, gets on every path what one call over the whole take gives, even when a sensor's
// gap runs across the pieces' borders.
TEST(SolvePaths, TheHoldCarriesAcrossCallsOnEveryPath) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(44);
  const Suit suit(sk, rng);
  const std::size_t frames = 64, joints = sk.joint_count(), sensors = suit.sensors();
  std::vector<Quat> readings = gappy_readings(suit, frames, rng);
  const std::size_t wrist = std::size_t(sk.find_joint("l_radiocarpal"));
  for (std::size_t f = 10; f < 40; ++f) readings[f * sensors + wrist] = kNaN;  // across 3 pieces
  for (std::size_t f = 20; f < 23; ++f) readings[f * sensors + 0] = kNaN;      // the root, across 2
  const std::vector<Quat> initial = random_hold(joints, rng);
  SolveJob job = suit.job(readings, frames);
  GuardedOutput want(frames, joints, initial);
  want.attach(job);
  ASSERT_TRUE(solve_reference(job));
  for (detail::Isa isa : kPaths) {
    GuardedOutput got(frames, joints, initial);
    std::size_t first = 0;
    for (std::size_t piece : {13u, 1u, 8u, 9u, 17u, 16u}) {
      SolveJob part = job;
      part.frame_count = piece;
      part.readings = std::span<const Quat>(readings).subspan(first * sensors, piece * sensors);
      part.local_rotations = std::span(got.local).subspan(1 + first * joints, piece * joints);
      part.world_rotations = std::span(got.world).subspan(1 + first * joints, piece * joints);
      part.world_positions = std::span(got.position).subspan(1 + first * joints, piece * joints);
      part.removed_angles = std::span(got.removed).subspan(1 + first * joints, piece * joints);
      part.frame_flags = std::span(got.flags).subspan(1 + first, piece);
      part.hold = got.hold;
      ASSERT_TRUE(detail::run_solve(part, isa));
      first += piece;
    }
    ASSERT_EQ(first, frames);
    expect_same_solve(sk, got, want, "in pieces, " + path_name(isa));
    if (HasFatalFailure()) return;
  }
}

TEST(SolvePaths, RunTakesTheWidestPathAndRestoresTheFloatingPointMode) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(45);
  const Suit suit(sk, rng);
  const std::size_t frames = 21;
  const std::vector<Quat> readings = gappy_readings(suit, frames, rng);
  SolveJob job = suit.job(readings, frames);
  GuardedOutput run(frames, sk.joint_count(), {}), best(frames, sk.joint_count(), {});
  run.attach(job);
  const unsigned before = _mm_getcsr();
  ASSERT_TRUE(job.Run());
  EXPECT_EQ(_mm_getcsr(), before);
  best.attach(job);
  ASSERT_TRUE(detail::run_solve(job, detail::best_isa()));
  EXPECT_EQ(_mm_getcsr(), before);
  EXPECT_EQ(run.local, best.local);  // bit for bit: the same code
  EXPECT_EQ(run.flags, best.flags);
  std::string why;
  job.frame_count = frames + 1;
  EXPECT_FALSE(detail::run_solve(job, detail::Isa::avx2, &why));  // validates as Run does
  EXPECT_NE(why.find("readings: expected"), std::string::npos) << why;
}

}  // namespace
}  // namespace microcap
