// SPDX-License-Identifier: GPL-3.0-or-later
// The solve, the calibration and the filter on the widest path (Run()); solve_paths_test.cpp holds
// each SIMD path against the reference.
#include "microcap/solve/solve.h"

#include <gtest/gtest.h>

#include <algorithm>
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

using testing::kDeg;
using testing::kNaN;
using testing::load_loa1;
using testing::RandomRotations;
using testing::Suit;

struct SolveOutput {
  std::vector<Quat> local, world;
  std::vector<Vec3> position;
  std::vector<float> removed;
  std::vector<std::uint32_t> flags;
  SolveOutput(std::size_t frames, std::size_t joints)
      : local(frames * joints), world(frames * joints), position(frames * joints),
        removed(frames * joints), flags(frames) {}
  void attach(SolveJob& job) {
    job.local_rotations = local;
    job.world_rotations = world;
    job.world_positions = position;
    job.removed_angles = removed;
    job.frame_flags = flags;
  }
};

// Segment orientations of a random pose within every joint's limits: FK of restricted locals.
std::vector<Quat> random_poses(const Skeleton& sk, std::size_t frames, RandomRotations& rng,
                               double spread) {
  const std::size_t joints = sk.joint_count();
  std::vector<Quat> local(frames * joints), restricted(frames * joints), world(frames * joints);
  std::vector<Vec3> position(frames * joints);
  for (std::size_t k = 0; k < local.size(); ++k) {
    local[k] = k % joints == 0 ? rng.next_float() : Quat(rng.small(spread));
  }
  RestrictJob restrict{&sk, frames, local, restricted, {}};
  EXPECT_TRUE(restrict.Run());
  ForwardKinematicsJob fk{&sk, frames, restricted, {}, world, position};
  EXPECT_TRUE(fk.Run());
  return world;
}

TEST(Solve, PerfectSensorsReproduceTheSegmentOrientationsExactly) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(11);
  const Suit suit(sk, rng);
  const std::size_t frames = 64, joints = sk.joint_count();
  const std::vector<Quat> truth = random_poses(sk, frames, rng, 0.6);
  const std::vector<Quat> readings = suit.readings_for(truth, frames);
  SolveOutput out(frames, joints);
  SolveJob job = suit.job(readings, frames);
  out.attach(job);
  std::string why;
  ASSERT_TRUE(job.Run(&why)) << why;
  for (std::size_t k = 0; k < truth.size(); ++k) {
    ASSERT_LT(angle_between(out.world[k], truth[k]), 2e-3f)
        << "frame " << k / joints << " joint " << sk.names()[k % joints];
    ASSERT_LT(out.removed[k], 1e-3f);  // poses within the limits lose nothing
  }
  for (std::uint32_t f : out.flags) EXPECT_EQ(f, 0u);
}

TEST(Solve, MatchesTheScalarReferenceWithRestrictionAndGaps) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(12);
  const Suit suit(sk, rng);
  const std::size_t frames = 200, joints = sk.joint_count();
  // Free random segment orientations: most joints leave their limits, so the slow path runs.
  std::vector<Quat> truth(frames * joints);
  for (Quat& q : truth) q = rng.next_float();
  std::vector<Quat> readings = suit.readings_for(truth, frames);
  for (std::size_t k = 0; k < readings.size(); k += 7) readings[k] = kNaN;  // gaps everywhere
  SolveOutput fast(frames, joints), slow(frames, joints);
  SolveJob job = suit.job(readings, frames);
  fast.attach(job);
  ASSERT_TRUE(job.Run());
  slow.attach(job);
  ASSERT_TRUE(solve_reference(job));
  std::size_t limited = 0;
  for (std::size_t k = 0; k < truth.size(); ++k) {
    ASSERT_LT(angle_between(fast.local[k], slow.local[k]), 1e-3f)
        << "frame " << k / joints << " joint " << sk.names()[k % joints] << " removed "
        << fast.removed[k] << " vs " << slow.removed[k] << " flags " << fast.flags[k / joints];
    ASSERT_LT(glm::length(fast.position[k] - slow.position[k]), 1e-4f) << "at " << k;
    ASSERT_NEAR(fast.removed[k], slow.removed[k], 1e-3f) << "at " << k;
    limited += fast.removed[k] > 0.0f;
  }
  EXPECT_GT(limited, truth.size() / 4);  // the comparison did cover the restriction
  EXPECT_EQ(fast.flags, slow.flags);
}

TEST(Solve, AMissingSensorHoldsItsJointAndFlagsTheFrame) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(13);
  const Suit suit(sk, rng);
  const std::size_t frames = 3, joints = sk.joint_count();
  const std::vector<Quat> truth = random_poses(sk, frames, rng, 0.5);
  std::vector<Quat> readings = suit.readings_for(truth, frames);
  const std::size_t knee = std::size_t(sk.find_joint("l_knee"));
  readings[1 * suit.sensors() + knee] = kNaN;                   // frame 1: the shank sensor drops out
  readings[2 * suit.sensors() + knee] = Quat(0.5f, 0, 0, 0);    // frame 2: not unit, also a gap
  SolveOutput out(frames, joints);
  SolveJob job = suit.job(readings, frames);
  out.attach(job);
  ASSERT_TRUE(job.Run());
  EXPECT_EQ(out.flags[0], 0u);
  EXPECT_EQ(out.flags[1], std::uint32_t(kSolveSensorMissing));
  EXPECT_EQ(out.flags[2], std::uint32_t(kSolveSensorMissing));
  for (std::size_t f = 1; f < frames; ++f) {
    // The knee keeps frame 0's bend while the thigh moves on.
    EXPECT_LT(angle_between(out.local[f * joints + knee], out.local[knee]), 1e-5f);
    const std::size_t hip = std::size_t(sk.find_joint("l_hip"));
    EXPECT_LT(angle_between(out.world[f * joints + hip], truth[f * joints + hip]), 2e-3f);
    for (std::size_t j = 0; j < joints; ++j) {
      ASSERT_TRUE(is_finite(out.world[f * joints + j]));
      ASSERT_TRUE(std::isfinite(out.position[f * joints + j].x));
    }
  }
}

TEST(Solve, HoldCarriesAcrossCallsForLiveUse) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(14);
  const Suit suit(sk, rng);
  const std::size_t joints = sk.joint_count();
  const std::vector<Quat> truth = random_poses(sk, 1, rng, 0.5);
  std::vector<Quat> readings = suit.readings_for(truth, 1);
  std::vector<Quat> hold(joints, Quat(1, 0, 0, 0));
  SolveOutput first(1, joints), second(1, joints);
  SolveJob job = suit.job(readings, 1);
  job.hold = hold;
  first.attach(job);
  ASSERT_TRUE(job.Run());
  for (Quat& q : readings) q = kNaN;  // next call: every sensor silent
  second.attach(job);
  ASSERT_TRUE(job.Run());
  EXPECT_EQ(second.flags[0], std::uint32_t(kSolveSensorMissing | kSolveNoRoot));
  for (std::size_t j = 0; j < joints; ++j) {
    EXPECT_LT(angle_between(second.world[j], first.world[j]), 1e-5f) << sk.names()[j];
  }
}

TEST(Solve, AJointWithoutSensorFollowsItsParentAndTheRootFollowsThePelvis) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(15);
  const std::size_t joints = sk.joint_count();
  const JointIndex pelvis = sk.centre_of_gravity();
  const JointIndex thigh = JointIndex(sk.find_joint("l_hip"));
  const std::vector<JointIndex> sensor_joints{pelvis, thigh};
  const std::vector<Quat> mountings{rng.next_float(), rng.next_float()};
  const Quat q_hw = rng.next_float();
  const Quat pelvis_world = rng.next_float(), thigh_world = rng.next_float();
  const std::vector<Quat> readings{conjugate(q_hw) * pelvis_world * conjugate(mountings[0]),
                                   conjugate(q_hw) * thigh_world * conjugate(mountings[1])};
  SolveOutput out(1, joints);
  const Suit suit(sk, sensor_joints, mountings, q_hw);
  SolveJob job = suit.job(readings, 1);
  job.restrict_dofs = false;
  out.attach(job);
  ASSERT_TRUE(job.Run());
  EXPECT_EQ(out.flags[0], 0u);
  EXPECT_LT(angle_between(out.world[0], pelvis_world), 1e-5f);            // humanoid_root
  EXPECT_LT(angle_between(out.world[std::size_t(pelvis)], pelvis_world), 1e-5f);
  EXPECT_LT(angle_between(out.world[std::size_t(thigh)], thigh_world), 1e-5f);
  const std::size_t knee = std::size_t(sk.find_joint("l_knee"));
  EXPECT_LT(angle_between(out.world[knee], thigh_world), 1e-5f);          // no shank sensor
  const std::size_t head = std::size_t(sk.find_joint("skullbase"));
  EXPECT_LT(angle_between(out.world[head], pelvis_world), 1e-5f);         // follows the root
}

TEST(Solve, RestrictionClampsAKneeBentSideways) {
  const Skeleton sk = load_loa1();
  const std::size_t joints = sk.joint_count();
  const JointIndex thigh = JointIndex(sk.find_joint("l_hip"));
  const JointIndex shank = JointIndex(sk.find_joint("l_knee"));
  const Suit suit(sk, {thigh, shank}, std::vector<Quat>(2, Quat(1, 0, 0, 0)));
  // The shank turned 40 degrees about the knee frame's Y axis: a sideways bend no knee makes.
  const Vec3 knee_y = rotate(sk.joint_frames()[std::size_t(shank)], Vec3(0, 1, 0));
  const Quat sideways = from_axis_angle(knee_y, 40 * kDeg);
  const std::vector<Quat> readings{Quat(1, 0, 0, 0), sideways};
  SolveOutput out(1, joints);
  SolveJob job = suit.job(readings, 1);
  job.redistribute = false;  // clipped on its own (RedistributionKeepsTheShankWhereTheSensorsPutIt)
  out.attach(job);
  ASSERT_TRUE(job.Run());
  EXPECT_NEAR(out.removed[std::size_t(shank)], 40 * kDeg, 1e-3f);
  // No pelvis sensor either, so the root holds (the rest pose) and the frame says that too.
  EXPECT_EQ(out.flags[0], std::uint32_t(kSolveLimited | kSolveNoRoot));
  EXPECT_LT(angle_between(out.local[std::size_t(shank)], Quat(1, 0, 0, 0)), 1e-4f);
  job.restrict_dofs = false;
  ASSERT_TRUE(job.Run());
  EXPECT_LT(angle_between(out.world[std::size_t(shank)], sideways), 1e-5f);
  EXPECT_EQ(out.flags[0], std::uint32_t(kSolveNoRoot));
}

// Whether a local rotation lies within its joint's box (to float rounding): its swing-twist
// parameters in the joint frame against the ranges.
bool within_limits(const Skeleton& sk, std::size_t j, const Quat& local) {
  const Vec3 x(1, 0, 0);
  Quat q = conjugate(sk.joint_frames()[j]) * local * sk.joint_frames()[j];
  if (q.w < 0.0f) q = -q;
  const SwingTwistT<float> st = swing_twist(q, x);
  const float twist = twist_angle(st.twist, x);
  const Vec3 swing = to_rotation_vector(st.swing);
  const auto& a = sk.dofs()[j].axes;
  const float eps = 1e-5f;
  return twist >= a[0].min - eps && twist <= a[0].max + eps && swing.y >= a[1].min - eps &&
         swing.y <= a[1].max + eps && swing.z >= a[2].min - eps && swing.z <= a[2].max + eps;
}

// A knee bent 60 degrees and turned 10 degrees sideways (ab/adduction, which LOA-1's hinge knee
// locks): redistributed, the hip twists so that the bent knee's plane holds the shank where its
// sensor put it, the thigh keeps its direction, the foot its orientation, and every joint stays
// within its limits; clipped on its own, the shank and with it the foot lose the 10 degrees.
TEST(Solve, RedistributionKeepsTheShankWhereTheSensorsPutIt) {
  const Skeleton sk = load_loa1();
  const std::size_t joints = sk.joint_count();
  const std::size_t pelvis = std::size_t(sk.centre_of_gravity());
  const std::size_t hip = std::size_t(sk.find_joint("l_hip"));
  const std::size_t knee = std::size_t(sk.find_joint("l_knee"));
  const std::size_t ankle = std::size_t(sk.find_joint("l_talocrural"));
  RandomRotations rng(7);
  const Suit suit(sk, {JointIndex(pelvis), JointIndex(hip), JointIndex(knee), JointIndex(ankle)},
                  {rng.next_float(), rng.next_float(), rng.next_float(), rng.next_float()},
                  rng.next_float());
  auto in_frame = [&](std::size_t j, Vec3 rotation_vector) {
    const Quat f = sk.joint_frames()[j];
    return f * from_rotation_vector(rotation_vector) * conjugate(f);
  };
  // Segment orientations: the thigh flexed 30 degrees, the knee 60 and 10 sideways, the foot
  // turned 5 degrees about the shank.
  std::vector<Quat> segments(joints, Quat(1, 0, 0, 0));
  segments[hip] = in_frame(hip, Vec3(0, 0, -30 * kDeg));
  segments[knee] = segments[hip] * in_frame(knee, Vec3(0, 10 * kDeg, 60 * kDeg));
  segments[ankle] = segments[knee] * in_frame(ankle, Vec3(5 * kDeg, 0, 0));
  const std::vector<Quat> readings = suit.readings_for(segments, 1);
  auto bone = [&](const std::vector<Quat>& world, std::size_t j) {
    return rotate(world[j], rotate(sk.joint_frames()[j], Vec3(1, 0, 0)));
  };
  auto direction_error = [&](const std::vector<Quat>& world, std::size_t j) {
    const Vec3 a = bone(world, j), b = bone(segments, j);
    return 2.0f * std::atan2(glm::length(a - b), glm::length(a + b));
  };
  SolveOutput out(1, joints);
  SolveJob job = suit.job(readings, 1);
  out.attach(job);
  ASSERT_TRUE(job.Run());
  EXPECT_LT(direction_error(out.world, hip), 0.01f * kDeg);
  EXPECT_LT(direction_error(out.world, knee), 0.5f * kDeg);
  EXPECT_LT(angle_between(out.world[ankle], segments[ankle]), 0.5f * kDeg);
  for (std::size_t j = 1; j < joints; ++j) EXPECT_TRUE(within_limits(sk, j, out.local[j])) << sk.names()[j];
  // The hip took the twist (the knee's plane turned), and nothing was left unplaced.
  const float hip_twist = angle_between(out.local[hip], conjugate(segments[pelvis]) * segments[hip]);
  EXPECT_GT(hip_twist, 5 * kDeg);
  EXPECT_LT(out.removed[knee], 0.5f * kDeg);
  EXPECT_EQ(out.flags[0], 0u);
  // The same pose clipped joint by joint: the shank and the foot are 10 degrees off.
  job.redistribute = false;
  ASSERT_TRUE(job.Run());
  EXPECT_GT(direction_error(out.world, knee), 8 * kDeg);
  EXPECT_GT(angle_between(out.world[ankle], segments[ankle]), 8 * kDeg);
  EXPECT_NEAR(out.removed[knee], 10 * kDeg, 0.5f * kDeg);
}

TEST(Solve, ValidateNamesWhatIsWrong) {
  const Skeleton sk = load_loa1();
  const std::vector<JointIndex> twice{1, 1};
  const std::vector<Quat> two(2, Quat(1, 0, 0, 0));
  std::vector<Quat> readings(2), local(sk.joint_count()), world(sk.joint_count());
  std::vector<Vec3> position(sk.joint_count());
  const Suit suit(sk, twice, two);
  SolveJob job = suit.job(readings, 1);
  job.local_rotations = local;
  job.world_rotations = world;
  job.world_positions = position;
  std::string why;
  EXPECT_FALSE(job.Validate(&why));
  EXPECT_NE(why.find("second on 'pelvis'"), std::string::npos) << why;
  const std::vector<JointIndex> ok{1, 2};
  job.sensor_joints = ok;
  job.frame_count = 2;
  EXPECT_FALSE(job.Validate(&why));
  EXPECT_NE(why.find("readings: expected 4 quaternions"), std::string::npos) << why;
  job.frame_count = 1;
  const std::vector<Quat> bad_mount{Quat(1, 0, 0, 0), Quat(2, 0, 0, 0)};
  job.mountings = bad_mount;
  EXPECT_FALSE(job.Validate(&why));
  EXPECT_NE(why.find("mountings[1]"), std::string::npos) << why;
  job.mountings = two;
  EXPECT_TRUE(job.Validate(&why)) << why;
}

TEST(Solve, RestoresTheCallersFloatingPointMode) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(16);
  const Suit suit(sk, rng);
  const std::vector<Quat> truth = random_poses(sk, 4, rng, 0.4);
  const std::vector<Quat> readings = suit.readings_for(truth, 4);
  SolveOutput out(4, sk.joint_count());
  SolveJob job = suit.job(readings, 4);
  out.attach(job);
  const unsigned before = _mm_getcsr();
  ASSERT_TRUE(job.Run());
  EXPECT_EQ(_mm_getcsr(), before);
}

TEST(Calibrate, MountingsMakeTheSolveReproduceThePose) {
  const Skeleton sk = load_loa1();
  RandomRotations rng(21);
  const Suit suit(sk, rng);
  const std::size_t joints = sk.joint_count(), window = 20;
  const SkeletonPose* tpose = sk.find_pose("tpose");
  ASSERT_NE(tpose, nullptr);
  std::vector<Quat> pose(joints);
  pose_world_rotations(sk, *tpose, pose);
  // The left upper arm points sideways in the T-pose: +X is the figure's left.
  const std::size_t shoulder = std::size_t(sk.find_joint("l_shoulder"));
  const std::size_t elbow = std::size_t(sk.find_joint("l_elbow"));
  const Vec3 arm = rotate(pose[shoulder], sk.rest_positions()[elbow] - sk.rest_positions()[shoulder]);
  EXPECT_GT(glm::normalize(arm).x, 0.99f);
  // A slightly shaky hold of the pose: 0.5 degree random wobble per sample.
  std::vector<Quat> held(window * joints);
  for (std::size_t f = 0; f < window; ++f) {
    for (std::size_t j = 0; j < joints; ++j) held[f * joints + j] = Quat(rng.small(0.5 * kDeg)) * pose[j];
  }
  const std::vector<Quat> readings = suit.readings_for(held, window);
  std::vector<Quat> mountings(joints);
  std::vector<float> stillness(joints);
  std::vector<std::uint32_t> used(joints);
  CalibrateJob cal;
  cal.skeleton = &sk;
  cal.pose_world = pose;
  cal.world_to_hanim = suit.world_to_hanim;
  cal.sensor_joints = suit.joints;
  cal.window_frames = window;
  cal.readings = readings;
  cal.mountings = mountings;
  cal.stillness = stillness;
  cal.samples_used = used;
  std::string why;
  ASSERT_TRUE(cal.Run(&why)) << why;
  for (std::size_t s = 0; s < joints; ++s) {
    EXPECT_LT(angle_between(mountings[s], suit.mountings[s]), 0.4f * kDeg) << sk.names()[s];
    EXPECT_GT(stillness[s], 0.1f * kDeg);
    EXPECT_LT(stillness[s], 0.6f * kDeg);
    EXPECT_EQ(used[s], window);
  }
}

TEST(Calibrate, GapsAreSkippedAndASilentSensorSaysSo) {
  const Skeleton sk = load_loa1();
  const std::size_t joints = sk.joint_count();
  std::vector<Quat> pose(joints, Quat(1, 0, 0, 0));
  const std::vector<JointIndex> sensor_joints{1, 2};
  const Quat reading = from_axis_angle(Vec3(0, 1, 0), 0.3f);
  const std::vector<Quat> readings{reading, kNaN, kNaN, kNaN, -reading, kNaN};  // 3 frames x 2
  std::vector<Quat> mountings(2);
  std::vector<float> stillness(2);
  std::vector<std::uint32_t> used(2);
  CalibrateJob cal{&sk, pose, Quat(1, 0, 0, 0), sensor_joints, 3, readings, mountings, stillness, used};
  ASSERT_TRUE(cal.Run());
  EXPECT_EQ(used[0], 2u);  // the negated reading is the same rotation, averaged correctly
  EXPECT_LT(angle_between(mountings[0], conjugate(reading)), 1e-5f);
  EXPECT_LT(stillness[0], 1e-3f);
  EXPECT_EQ(used[1], 0u);
  EXPECT_TRUE(std::isnan(stillness[1]));
}

TEST(Filter, SmoothingLagsARampByItsTimeConstantAndPredictionDoesNot) {
  const std::size_t frames = 400;
  const float dt = 0.005f, rate = 1.0f;  // 1 rad/s about Y
  std::vector<Quat> in(frames), smooth(frames), predict(frames);
  for (std::size_t f = 0; f < frames; ++f) in[f] = from_axis_angle(Vec3(0, 1, 0), rate * dt * float(f));
  const float amount = 0.2f;  // tau = 20 ms
  FilterJob job{FilterMode::smooth, amount, dt, frames, 1, in, smooth, {}};
  ASSERT_TRUE(job.Run());
  job.mode = FilterMode::predict;
  job.output = predict;
  ASSERT_TRUE(job.Run());
  const float lag_smooth = angle_between(smooth.back(), in.back()) / rate;
  const float lag_predict = angle_between(predict.back(), in.back()) / rate;
  // Discrete EMA lag: dt (1 - alpha) / alpha, which is tau to within dt.
  EXPECT_NEAR(lag_smooth, 0.02f, 0.004f);
  EXPECT_LT(lag_predict, 0.001f);
}

TEST(Filter, SmoothingReducesNoiseAndGapsStayGaps) {
  RandomRotations rng(31);
  const std::size_t frames = 2000;
  std::vector<Quat> in(frames), out(frames);
  for (std::size_t f = 0; f < frames; ++f) in[f] = Quat(rng.small(2 * kDeg));
  in[100] = kNaN;
  FilterJob job{FilterMode::smooth, 0.5f, 0.01f, frames, 1, in, out, {}};
  ASSERT_TRUE(job.Run());
  EXPECT_TRUE(std::isnan(out[100].w));
  double noise_in = 0, noise_out = 0;
  for (std::size_t f = 200; f < frames; ++f) {
    noise_in += angle_between(in[f], Quat(1, 0, 0, 0));
    noise_out += angle_between(out[f], Quat(1, 0, 0, 0));
  }
  EXPECT_LT(noise_out, 0.5 * noise_in);
  job.amount = 1.5f;
  std::string why;
  EXPECT_FALSE(job.Validate(&why));
  EXPECT_NE(why.find("amount must lie in [0, 1]"), std::string::npos);
}

TEST(Filter, AfterALongGapTheFilterStartsAgain) {
  // 2 s without readings while the limb turned 90 degrees: the first reading after the gap comes
  // out as it is, in both modes, instead of sweeping or overshooting from before the gap.
  const float dt = 0.01f;
  const std::size_t frames = 400;
  std::vector<Quat> in(frames), out(frames);
  for (std::size_t f = 0; f < frames; ++f) {
    in[f] = f < 100 ? Quat(1, 0, 0, 0) : from_axis_angle(Vec3(0, 1, 0), 90 * kDeg);
    if (f >= 100 && f < 300) in[f] = kNaN;
  }
  for (FilterMode mode : {FilterMode::smooth, FilterMode::predict}) {
    FilterJob job{mode, 0.5f, dt, frames, 1, in, out, {}};
    ASSERT_TRUE(job.Run());
    EXPECT_LT(angle_between(out[300], in[300]), 1e-5f) << to_string(mode);
    EXPECT_LT(angle_between(out[320], in[320]), 1e-4f) << to_string(mode);
  }
  // A short gap (one frame) keeps the filter going.
  in.assign(frames, Quat(1, 0, 0, 0));
  in[200] = kNaN;
  in[201] = from_axis_angle(Vec3(0, 1, 0), 10 * kDeg);
  FilterJob job{FilterMode::smooth, 0.5f, dt, frames, 1, in, out, {}};
  ASSERT_TRUE(job.Run());
  EXPECT_GT(angle_between(out[201], in[201]), 5 * kDeg);
}

TEST(RigPoses, PosesAreReadCheckedAndBuilt) {
  const Skeleton sk = load_loa1();
  ASSERT_NE(sk.find_pose("npose"), nullptr);
  // The N-pose straightens LOA-1's knees and elbows (bent at rest by its joint centres) and
  // leaves every other joint at rest.
  const SkeletonPose& npose = *sk.find_pose("npose");
  std::vector<Quat> world(sk.joint_count());
  pose_world_rotations(sk, npose, world);
  for (const char* side : {"l_", "r_"}) {
    const std::string s(side);
    const auto at = [&](const std::string& name) { return std::size_t(sk.find_joint(name)); };
    const std::size_t hip = at(s + "hip"), knee = at(s + "knee"), ankle = at(s + "talocrural");
    const Vec3 thigh = rotate(world[hip], sk.rest_positions()[knee] - sk.rest_positions()[hip]);
    const Vec3 shank = rotate(world[knee], sk.rest_positions()[ankle] - sk.rest_positions()[knee]);
    EXPECT_LT(std::acos(std::min(1.0f, glm::dot(glm::normalize(thigh), glm::normalize(shank)))), 1.5f * kDeg) << side;
    const std::size_t shoulder = at(s + "shoulder"), elbow = at(s + "elbow"), wrist = at(s + "radiocarpal");
    const Vec3 upper = rotate(world[shoulder], sk.rest_positions()[elbow] - sk.rest_positions()[shoulder]);
    const Vec3 fore = rotate(world[elbow], sk.rest_positions()[wrist] - sk.rest_positions()[elbow]);
    EXPECT_LT(std::acos(std::min(1.0f, glm::dot(glm::normalize(upper), glm::normalize(fore)))), 1.5f * kDeg) << side;
  }
  for (std::size_t j = 0; j < sk.joint_count(); ++j) {
    const std::string& name = sk.names()[j];
    if (name.find("knee") == std::string::npos && name.find("elbow") == std::string::npos) {
      EXPECT_EQ(npose.local_rotations[j], Quat(1, 0, 0, 0)) << name;
    }
  }
  std::string error;
  const std::string bad = R"({"format": "microcap-rig", "version": 1, "name": "t", "height": 1,
    "joints": [{"name": "root", "parent": null, "segment": "s", "center": [0, 1, 0], "dof": {}}],
    "poses": {"p": {"rotations": {"elbow": {"axis": [0, 0, 1], "degrees": 90}}}}})";
  auto rig = parse_rig_json(bad, "bad.json", &error);
  ASSERT_TRUE(rig) << error;
  EXPECT_FALSE(build_skeleton(*rig, {}, &error));
  EXPECT_NE(error.find("pose 'p' rotates an unknown joint 'elbow'"), std::string::npos) << error;
  const std::string zero_axis = R"({"format": "microcap-rig", "version": 1, "name": "t", "height": 1,
    "joints": [{"name": "root", "parent": null, "segment": "s", "center": [0, 1, 0], "dof": {}}],
    "poses": {"p": {"rotations": {"root": {"axis": [0, 0, 0], "degrees": 90}}}}})";
  EXPECT_FALSE(parse_rig_json(zero_axis, "zero.json", &error));
  EXPECT_NE(error.find("zero.json: pose 'p': joint 'root': field 'axis' is zero"), std::string::npos) << error;
}

}  // namespace
}  // namespace microcap
