// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/body/kinematics.h"

#include <gtest/gtest.h>

#include "allocation_counter.h"
#include "body/kinematics_simd.h"  // the ISA hook and the SIMD joint cap
#include "microcap/simd/fp_env.h"
#include "test_support.h"

namespace microcap {
namespace {

using testing::load_loa1;
using testing::RandomRotations;

// The paper's arm (figure 2, equations 4-6): shoulder at the origin, upper arm and forearm
// along the shoulder's X axis.
Skeleton paper_arm(float upper, float lower) {
  RigDescription rig;
  rig.name = "paper arm";
  rig.height = 1.0f;
  rig.joints = {{"shoulder", "", "upperarm", {0, 0, 0}, "", {0, 0, 1}, {}},
                {"elbow", "shoulder", "forearm", {upper, 0, 0}, "", {0, 0, 1}, {}},
                {"wrist", "elbow", "hand", {upper + lower, 0, 0}, "", {0, 0, 1}, {}}};
  std::string error;
  auto sk = build_skeleton(rig, {}, &error);
  if (!sk) throw std::runtime_error(error);
  return *sk;
}

struct Pose {
  std::vector<Quat> rotations;
  std::vector<Vec3> positions;
};
Pose run_fk(const Skeleton& sk, const std::vector<Quat>& local, Vec3 translation) {
  Pose out{std::vector<Quat>(local.size()), std::vector<Vec3>(local.size())};
  const std::vector<Vec3> t{translation};
  ForwardKinematicsJob job{&sk, 1, local, t, out.rotations, out.positions};
  std::string why;
  EXPECT_TRUE(job.Run(&why)) << why;
  return out;
}

void expect_near(Vec3 actual, Vec3 expected, float tolerance, const char* what) {
  EXPECT_NEAR(glm::length(actual - expected), 0.0f, tolerance)
      << what << ": got (" << actual.x << ", " << actual.y << ", " << actual.z << "), expected ("
      << expected.x << ", " << expected.y << ", " << expected.z << ")";
}

TEST(ForwardKinematics, PaperArmWorkedByHand) {
  const float upper = 0.30f, lower = 0.25f;
  const Skeleton arm = paper_arm(upper, lower);
  const Vec3 t(1, 2, 3);
  const Quat z90 = from_axis_angle(Vec3(0, 0, 1), float(M_PI / 2));
  const Quat y90 = from_axis_angle(Vec3(0, 1, 0), float(M_PI / 2));
  const Quat id(1, 0, 0, 0);

  // q_shoulder = q_elbow = 90 deg about Z. Equation 5: the upper arm (0.3, 0, 0) turns to
  // (0, 0.3, 0). Equation 6: the forearm turns by q_s q_e = 180 deg about Z, (0.25, 0, 0) ->
  // (-0.25, 0, 0). Elbow (1, 2.3, 3), wrist (0.75, 2.3, 3).
  Pose p = run_fk(arm, {z90, z90, id}, t);
  expect_near(p.positions[0], {1, 2, 3}, 1e-6f, "shoulder (4)");
  expect_near(p.positions[1], {1, 2.3f, 3}, 1e-6f, "elbow (5)");
  expect_near(p.positions[2], {0.75f, 2.3f, 3}, 1e-6f, "wrist (6)");

  // q_shoulder = 90 deg about Y sends X to -Z: elbow (1, 2, 2.7). q_elbow = 90 deg about Z sends
  // the forearm to +Y, which q_shoulder leaves alone: wrist (1, 2.25, 2.7).
  p = run_fk(arm, {y90, z90, id}, t);
  expect_near(p.positions[1], {1, 2, 2.7f}, 1e-6f, "elbow (5)");
  expect_near(p.positions[2], {1, 2.25f, 2.7f}, 1e-6f, "wrist (6)");
  EXPECT_NEAR(angle_between(p.rotations[2], y90 * z90), 0.0f, 1e-6f);
}

TEST(ForwardKinematics, RestPoseGivesTheJointCentres) {
  const Skeleton sk = load_loa1();
  const Pose p = run_fk(sk, std::vector<Quat>(sk.joint_count(), Quat(1, 0, 0, 0)), Vec3(0));
  for (std::size_t j = 0; j < sk.joint_count(); ++j) {
    expect_near(p.positions[j], sk.rest_positions()[j], 1e-6f, sk.names()[j].c_str());
    EXPECT_EQ(p.rotations[j], Quat(1, 0, 0, 0));
  }
}

TEST(ForwardKinematics, MatchesTheDoubleMatrixReference) {
  const Skeleton sk = load_loa1();
  const std::size_t frames = 300, joints = sk.joint_count();
  RandomRotations random(21);
  std::vector<Quat> local(frames * joints);
  std::vector<DQuat> local_d(frames * joints);
  std::vector<Vec3> t(frames);
  std::vector<DVec3> t_d(frames);
  for (std::size_t i = 0; i < local.size(); ++i) {
    local[i] = random.next_float();
    local_d[i] = DQuat(local[i]);
  }
  for (std::size_t f = 0; f < frames; ++f) {
    t[f] = Vec3(random.uniform(-3, 3), random.uniform(-1, 1), random.uniform(-3, 3));
    t_d[f] = DVec3(t[f]);
  }
  std::vector<Quat> rot(local.size());
  std::vector<Vec3> pos(local.size());
  ForwardKinematicsJob job{&sk, frames, local, t, rot, pos};
  std::string why;
  ASSERT_TRUE(job.Run(&why)) << why;
  std::vector<DQuat> rot_d(local.size());
  std::vector<DVec3> pos_d(local.size());
  forward_kinematics_reference<double>(sk, frames, local_d, t_d, rot_d, pos_d);
  double worst_pos = 0, worst_rot = 0;
  for (std::size_t i = 0; i < local.size(); ++i) {
    worst_pos = std::max(worst_pos, glm::length(DVec3(pos[i]) - pos_d[i]));
    worst_rot = std::max(worst_rot, testing::quat_distance(DQuat(rot[i]), rot_d[i]));
  }
  EXPECT_LT(worst_pos, 1e-5) << "metres";
  EXPECT_LT(worst_rot, 1e-5) << "radians";
}

// A binary tree of `joints` joints (shallow, so float error stays small at any size).
Skeleton tree_skeleton(std::size_t joints) {
  RigDescription rig;
  rig.name = "tree";
  rig.height = 1.0f;
  for (std::size_t j = 0; j < joints; ++j) {
    const std::string parent = j == 0 ? "" : "j" + std::to_string((j - 1) / 2);
    const float s = float(j);
    rig.joints.push_back({"j" + std::to_string(j), parent, "s" + std::to_string(j),
                          {0.1f * std::sin(s), 1.0f + 0.05f * std::cos(2 * s), 0.02f * s},
                          "", {0, 0, 1}, {}});
  }
  std::string error;
  auto sk = build_skeleton(rig, {}, &error);
  if (!sk) throw std::runtime_error(error);
  return *sk;
}

// Every path (scalar, SSE2 blocks of 4, AVX2 blocks of 8, each with its tails) against the double
// reference, for every frame count up to 20, with and without root translations. The outputs sit
// between guard elements, which the 16-byte position stores must leave alone.
void expect_all_paths_match(const Skeleton& sk, std::size_t max_frames) {
  const std::size_t joints = sk.joint_count();
  RandomRotations random(23);
  const Quat guard_rot(7, 7, 7, 7);
  const Vec3 guard_pos(7, 7, 7);
  for (detail::Isa isa : {detail::Isa::scalar, detail::Isa::sse2, detail::Isa::avx2}) {
    for (std::size_t frames = 1; frames <= max_frames; ++frames) {
      for (bool translate : {false, true}) {
        const std::size_t n = frames * joints;
        std::vector<Quat> local(n);
        std::vector<DQuat> local_d(n);
        for (std::size_t i = 0; i < n; ++i) local_d[i] = DQuat(local[i] = random.next_float());
        std::vector<Vec3> t;
        std::vector<DVec3> t_d;
        for (std::size_t f = 0; translate && f < frames; ++f) {
          t.emplace_back(random.uniform(-3, 3), random.uniform(-1, 1), random.uniform(-3, 3));
          t_d.emplace_back(t.back());
        }
        std::vector<Quat> rot(n + 2, guard_rot);
        std::vector<Vec3> pos(n + 2, guard_pos);
        ForwardKinematicsJob job{&sk, frames, local, t, std::span(rot).subspan(1, n),
                                 std::span(pos).subspan(1, n)};
        std::string why;
        // Prefetching always (1): small batches would not, and its code must run here too.
        ASSERT_TRUE(detail::run_forward_kinematics(job, isa, &why, 1)) << why;
        std::vector<DQuat> rot_d(n);
        std::vector<DVec3> pos_d(n);
        forward_kinematics_reference<double>(sk, frames, local_d, t_d, rot_d, pos_d);
        double worst_pos = 0, worst_rot = 0;
        for (std::size_t i = 0; i < n; ++i) {
          worst_pos = std::max(worst_pos, glm::length(DVec3(pos[i + 1]) - pos_d[i]));
          worst_rot = std::max(worst_rot, testing::quat_distance(DQuat(rot[i + 1]), rot_d[i]));
        }
        const std::string where = "isa " + std::to_string(int(isa)) + ", " +
                                  std::to_string(frames) + " frames" +
                                  (translate ? ", translated" : "");
        EXPECT_LT(worst_pos, 1e-5) << where;
        EXPECT_LT(worst_rot, 1e-5) << where;
        EXPECT_EQ(rot.front(), guard_rot) << where;
        EXPECT_EQ(rot.back(), guard_rot) << where;
        EXPECT_EQ(pos.front(), guard_pos) << where;
        EXPECT_EQ(pos.back(), guard_pos) << where;
      }
    }
  }
}

TEST(ForwardKinematics, EveryPathAndFrameCountMatchesTheReference) {
  expect_all_paths_match(load_loa1(), 64);  // from 40 frames on, the AVX2 blocks prefetch ahead
  expect_all_paths_match(tree_skeleton(1), 20);
  expect_all_paths_match(tree_skeleton(2), 20);
}

TEST(ForwardKinematics, SkeletonsAtAndPastTheSimdJointCapMatchTheReference) {
  expect_all_paths_match(tree_skeleton(detail::kFkSimdMaxJoints), 10);
  expect_all_paths_match(tree_skeleton(detail::kFkSimdMaxJoints + 1), 10);
}

TEST(ForwardKinematics, InverseRotationsCarryEverySegmentHome) {
  const Skeleton sk = load_loa1();
  RandomRotations random(22);
  std::vector<Quat> local(sk.joint_count());
  for (Quat& q : local) q = random.next_float();
  const Pose p = run_fk(sk, local, Vec3(0.5f, 0.1f, -2.0f));
  for (std::size_t j = 1; j < sk.joint_count(); ++j) {
    const std::size_t parent = std::size_t(sk.parents()[j]);
    // Undoing the parent's world rotation brings the segment back to its rest offset...
    const Vec3 home = rotate(conjugate(p.rotations[parent]), p.positions[j] - p.positions[parent]);
    expect_near(home, sk.rest_offsets()[j], 1e-5f, sk.names()[j].c_str());
    // ...and the local rotation is recovered from the world ones.
    const Quat recovered = conjugate(p.rotations[parent]) * p.rotations[j];
    EXPECT_NEAR(angle_between(recovered, local[j]), 0.0f, 1e-5f) << sk.names()[j];
  }
}

TEST(ForwardKinematics, RunAllocatesNothingAndRestoresTheFloatingPointMode) {
  const Skeleton sk = load_loa1();
  const std::size_t frames = 64;
  std::vector<Quat> local(frames * sk.joint_count(), Quat(1, 0, 0, 0));
  std::vector<Quat> rot(local.size());
  std::vector<Vec3> pos(local.size());
  ForwardKinematicsJob job{&sk, frames, local, {}, rot, pos};
  const unsigned before = _mm_getcsr();
  const long allocations = testing::allocations();
  ASSERT_TRUE(job.Run());
  EXPECT_EQ(testing::allocations(), allocations);
  EXPECT_EQ(_mm_getcsr(), before);
}

TEST(ForwardKinematics, ValidateNamesTheWrongBuffer) {
  const Skeleton sk = load_loa1();
  std::vector<Quat> local(2 * sk.joint_count()), rot(2 * sk.joint_count());
  std::vector<Vec3> pos(2 * sk.joint_count() - 1), t(3);
  std::string why;
  ForwardKinematicsJob job{&sk, 2, local, {}, rot, pos};
  EXPECT_FALSE(job.Validate(&why));
  EXPECT_EQ(why, "ForwardKinematicsJob: world_positions: expected 34, got 33");
  pos.resize(34);
  job.world_positions = pos;
  job.root_translations = t;
  EXPECT_FALSE(job.Run(&why));
  EXPECT_EQ(why, "ForwardKinematicsJob: root_translations: expected 2 or none, got 3");
  job.skeleton = nullptr;
  EXPECT_FALSE(job.Validate(&why));
}

}  // namespace
}  // namespace microcap
