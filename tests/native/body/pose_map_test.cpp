// SPDX-License-Identifier: GPL-3.0-or-later
// Mapping a sender's own skeleton onto LOA-1 through rest frames (body/pose_map.h).
#include "microcap/body/pose_map.h"

#include <gtest/gtest.h>

#include <vector>

#include "allocation_counter.h"
#include "test_support.h"

namespace microcap {
namespace {

using testing::load_loa1;

// A sender whose bones are LOA-1's joints in reverse order (so the bone order must be given),
// each bone resting as H-Anim does except the ones given a direction.
struct Sender {
  std::vector<std::int16_t> parents, joint_bones;
  std::vector<std::uint16_t> order;
  std::vector<Vec3> directions;
};
Sender reversed_loa1(const Skeleton& sk) {
  const std::size_t n = sk.joint_count();
  Sender s;
  s.parents.resize(n);
  s.joint_bones.resize(n);
  s.directions.assign(n, Vec3(0.0f));
  for (std::size_t j = 0; j < n; ++j) {
    const std::size_t b = n - 1 - j;
    s.joint_bones[j] = std::int16_t(b);
    s.parents[b] = sk.parents()[j] < 0 ? -1 : std::int16_t(n - 1 - std::size_t(sk.parents()[j]));
    s.order.push_back(std::uint16_t(b));
  }
  return s;
}

TEST(PoseMap, ASenderShapedLikeTheRigGivesItsOwnLocalsBack) {
  const Skeleton sk = load_loa1();
  const std::size_t n = sk.joint_count();
  Sender s = reversed_loa1(sk);
  PoseMapping mapping;
  std::string why;
  ASSERT_TRUE(build_pose_mapping(sk, s.parents, s.order, s.joint_bones, s.directions, 0, mapping, &why)) << why;
  testing::RandomRotations random(7);
  const std::size_t frames = 3;
  std::vector<Quat> truth(frames * n), bones(frames * n), out(frames * n), worlds(n);
  std::vector<Vec3> positions(frames * n, Vec3(0.0f)), world_positions(n), root(frames);
  for (std::size_t f = 0; f < frames; ++f) {
    for (std::size_t j = 0; j < n; ++j) {
      truth[f * n + j] = random.next_float();
      bones[f * n + std::size_t(s.joint_bones[j])] = truth[f * n + j];
    }
    positions[f * n + std::size_t(s.joint_bones[0])] = Vec3(0.1f * float(f), 1.0f, -0.2f);
  }
  PoseMapJob job{.skeleton = &sk, .mapping = &mapping, .frame_count = frames,
                 .bone_rotations = bones, .bone_positions = positions, .bone_worlds = worlds,
                 .bone_world_positions = world_positions, .local_rotations = out,
                 .root_translations = root};
  const long allocations = testing::allocations();
  ASSERT_TRUE(job.Run(&why)) << why;
  EXPECT_EQ(testing::allocations(), allocations);
  for (std::size_t i = 0; i < frames * n; ++i) {
    EXPECT_LT(angle_between(out[i], truth[i]), 1e-5f) << sk.names()[i % n] << " frame " << i / n;
  }
  for (std::size_t f = 0; f < frames; ++f) {
    const Vec3 want = Vec3(0.1f * float(f), 1.0f, -0.2f) - sk.rest_positions()[0];
    EXPECT_LT(glm::length(root[f] - want), 1e-6f);
  }
}

TEST(PoseMap, ARestDirectionTurnsTheSegmentOntoTheSendersRest) {
  // The sender rests its left arm level (+X): at its rest the LOA-1 upper arm points along +X.
  const Skeleton sk = load_loa1();
  const std::size_t n = sk.joint_count();
  Sender s = reversed_loa1(sk);
  const int shoulder = sk.find_joint("l_shoulder"), elbow = sk.find_joint("l_elbow");
  s.directions[std::size_t(shoulder)] = Vec3(2, 0, 0);  // any length
  PoseMapping mapping;
  std::string why;
  ASSERT_TRUE(build_pose_mapping(sk, s.parents, s.order, s.joint_bones, s.directions, -1, mapping, &why)) << why;
  std::vector<Quat> bones(n, Quat(1, 0, 0, 0)), out(n), worlds(n);
  std::vector<Vec3> world_positions(n);
  PoseMapJob job{.skeleton = &sk, .mapping = &mapping, .frame_count = 1, .bone_rotations = bones,
                 .bone_worlds = worlds, .bone_world_positions = world_positions,
                 .local_rotations = out};
  ASSERT_TRUE(job.Run(&why)) << why;
  const Vec3 segment = rotate(sk.joint_frames()[std::size_t(shoulder)], Vec3(1, 0, 0));
  const Vec3 posed = rotate(out[std::size_t(shoulder)], segment);  // parents at rest: world
  EXPECT_LT(glm::length(posed - Vec3(1, 0, 0)), 1e-5f);
  // The smallest such rotation: about the axis perpendicular to both (no twist about the arm).
  const Vec3 axis = glm::normalize(glm::cross(segment, Vec3(1, 0, 0)));
  EXPECT_GT(std::abs(glm::dot(to_rotation_vector(out[std::size_t(shoulder)]), axis)),
            glm::length(to_rotation_vector(out[std::size_t(shoulder)])) * 0.9999f);
  // The elbow, resting as H-Anim does, takes the shoulder's correction back.
  const Quat elbow_world = out[std::size_t(shoulder)] * out[std::size_t(elbow)];
  EXPECT_LT(angle_between(elbow_world, Quat(1, 0, 0, 0)), 1e-5f);
}

TEST(PoseMap, AJointWithoutABoneKeepsItsRestAndBadInputIsNamed) {
  const Skeleton sk = load_loa1();
  const std::size_t n = sk.joint_count();
  Sender s = reversed_loa1(sk);
  const int sacroiliac = sk.find_joint("sacroiliac"), hip = sk.find_joint("l_hip");
  s.joint_bones[std::size_t(sacroiliac)] = -1;
  PoseMapping mapping;
  std::string why;
  ASSERT_TRUE(build_pose_mapping(sk, s.parents, s.order, s.joint_bones, s.directions, -1, mapping, &why));
  std::vector<Quat> bones(n, Quat(1, 0, 0, 0)), out(n), worlds(n);
  std::vector<Vec3> world_positions(n);
  const Quat turn = from_axis_angle(Vec3(0, 1, 0), 0.3f);
  bones[n - 1 - std::size_t(sacroiliac)] = turn;  // the pelvis bone, mapped to no joint
  PoseMapJob job{.skeleton = &sk, .mapping = &mapping, .frame_count = 1, .bone_rotations = bones,
                 .bone_worlds = worlds, .bone_world_positions = world_positions,
                 .local_rotations = out};
  ASSERT_TRUE(job.Run(&why)) << why;
  EXPECT_LT(angle_between(out[std::size_t(sacroiliac)], Quat(1, 0, 0, 0)), 1e-6f);
  EXPECT_LT(angle_between(out[std::size_t(hip)], turn), 1e-5f);  // the hip carries the pelvis's turn

  bones[3] = Quat(2, 0, 0, 0);
  EXPECT_FALSE(job.Run(&why));
  EXPECT_NE(why.find("bone 3"), std::string::npos) << why;
  std::vector<std::uint16_t> bad_order = s.order;
  std::swap(bad_order.front(), bad_order.back());
  EXPECT_FALSE(build_pose_mapping(sk, s.parents, bad_order, s.joint_bones, s.directions, -1, mapping, &why));
  EXPECT_NE(why.find("not before it"), std::string::npos) << why;
  std::vector<std::int16_t> bad_bones = s.joint_bones;
  bad_bones[2] = 99;
  EXPECT_FALSE(build_pose_mapping(sk, s.parents, s.order, bad_bones, s.directions, -1, mapping, &why));
  EXPECT_NE(why.find(sk.names()[2]), std::string::npos) << why;
}

}  // namespace
}  // namespace microcap
