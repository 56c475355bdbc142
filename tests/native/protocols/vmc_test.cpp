// SPDX-License-Identifier: GPL-3.0-or-later
// The VMC decoder on OSC 1.0 packets built here byte for byte from the layout (OSC 1.0
// specification; ../shared/reference/protocols.md for VMC's addresses), and the Unity humanoid's
// mapping onto LOA-1.
#include "microcap/protocols/vmc.h"

#include <gtest/gtest.h>

#include <bit>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "decoder_support.h"
#include "microcap/body/pose_map.h"
#include "microcap/protocols/registry.h"
#include "test_support.h"

namespace microcap::vmc {
namespace {

using Bytes = std::vector<std::uint8_t>;
using microcap::testing::Collector;

// OSC 1.0 pieces: strings NUL-terminated and padded with NULs to 4 bytes; big-endian numbers.
void put_string(Bytes& b, const std::string& s) {
  b.insert(b.end(), s.begin(), s.end());
  do b.push_back(0); while (b.size() % 4 != 0);
}
void put_i32(Bytes& b, std::int32_t v) {
  for (int shift = 24; shift >= 0; shift -= 8) b.push_back(std::uint8_t(std::uint32_t(v) >> shift));
}
void put_f32(Bytes& b, float v) { put_i32(b, std::bit_cast<std::int32_t>(v)); }

Bytes transform(const std::string& address, const std::string& name, Vec3 p, float qx, float qy,
                float qz, float qw) {
  Bytes b;
  put_string(b, address);
  put_string(b, ",sfffffff");
  put_string(b, name);
  for (float v : {p.x, p.y, p.z, qx, qy, qz, qw}) put_f32(b, v);
  return b;
}
Bytes bone(const std::string& name, Vec3 p, float qx, float qy, float qz, float qw) {
  return transform("/VMC/Ext/Bone/Pos", name, p, qx, qy, qz, qw);
}
Bytes time_message(float t) {
  Bytes b;
  put_string(b, "/VMC/Ext/T");
  put_string(b, ",f");
  put_f32(b, t);
  return b;
}
Bytes bundle(std::initializer_list<Bytes> elements) {
  Bytes b;
  put_string(b, "#bundle");
  for (int i = 0; i < 8; ++i) b.push_back(i == 7 ? 1 : 0);  // time tag "immediately"
  for (const Bytes& e : elements) {
    put_i32(b, std::int32_t(e.size()));
    b.insert(b.end(), e.begin(), e.end());
  }
  return b;
}

struct Fed {
  Collector c;
  DecodeStats stats;
  std::string problem;
  std::uint64_t unknown = 0;
};
Fed feed(std::initializer_list<Bytes> datagrams) {
  VmcDecoder decoder;
  Fed f;
  for (const Bytes& d : datagrams) decoder.feed(d, f.c);
  f.stats = decoder.stats();
  f.problem = std::string(decoder.stats().problem());
  f.unknown = decoder.unknown_bones();
  return f;
}

const int kHead = find_pose_bone(unity_humanoid_skeleton(), "Head");
const int kLeftUpperArm = find_pose_bone(unity_humanoid_skeleton(), "LeftUpperArm");

TEST(Vmc, TheFirstBytesOfABoneMessageAreTheLayoutsOwn) {
  const Bytes m = bone("Head", Vec3(0), 0, 0, 0, 1);
  // "/VMC/Ext/Bone/Pos" is 17 characters: NUL-padded to 20; ",sfffffff" to 12; "Head" to 8.
  ASSERT_EQ(m.size(), 20u + 12u + 8u + 28u);
  EXPECT_EQ(m[17], 0);
  EXPECT_EQ(m[20], ',');
  EXPECT_EQ(std::string(m.begin() + 32, m.begin() + 36), "Head");
  EXPECT_EQ(m[36], 0);
  // qw = 1.0f is 3F 80 00 00, the last four bytes.
  EXPECT_EQ((Bytes(m.end() - 4, m.end())), (Bytes{0x3F, 0x80, 0x00, 0x00}));
}

TEST(Vmc, ABundleOfBonesGivesPoseSamplesInHAnimAxes) {
  // Unity: a left-handed turn of 30 degrees about its Y axis, position +X (the avatar's right).
  const float s = std::sin(0.2618f), c = std::cos(0.2618f);
  const Fed f = feed({bundle({time_message(12.5f), bone("Head", Vec3(0.25f, 1.5f, -0.1f), 0, s, 0, c),
                              bone("LeftUpperArm", Vec3(0), 0, 0, 0, 1),
                              transform("/VMC/Ext/Root/Pos", "root", Vec3(1, 0, 2), 0, 0, 0, 1)})});
  ASSERT_EQ(f.c.samples.size(), 3u);
  EXPECT_EQ(f.stats.samples, 3u);
  EXPECT_EQ(f.stats.frames, 1u);
  EXPECT_EQ(f.stats.other_messages, 1u);  // /VMC/Ext/T
  const SensorSample& head = f.c.samples[0];
  EXPECT_EQ(head.sensor_id, pose_sensor_id(0, std::uint32_t(kHead)));
  EXPECT_EQ(head.actor(), 0u);
  EXPECT_TRUE(head.has(SensorSample::kPose) && head.has(SensorSample::kPosition) &&
              head.has(SensorSample::kDeviceTime));
  EXPECT_FALSE(head.has(SensorSample::kCounter));
  EXPECT_DOUBLE_EQ(head.device_time_s, 12.5);
  EXPECT_EQ(head.counter, 1u);
  // Mirroring X: the position's x changes sign, the rotation's y and z do.
  EXPECT_EQ(head.position, Vec3(-0.25f, 1.5f, -0.1f));
  EXPECT_NEAR(head.orientation.x, 0.0f, 1e-7f);
  EXPECT_NEAR(head.orientation.y, -s, 1e-6f);
  EXPECT_NEAR(head.orientation.w, c, 1e-6f);
  EXPECT_EQ(f.c.samples[1].bone(), std::uint32_t(kLeftUpperArm));
  EXPECT_EQ(f.c.samples[2].bone(), kUnityRootBone);
  EXPECT_EQ(f.c.samples[2].position, Vec3(-1, 0, 2));
}

TEST(Vmc, TheMirrorIsARightHandedRotationOfTheMirroredVectors) {
  // A rotation and its mirrored form must agree on every mirrored vector: M (q v) == q' (M v).
  const Quat unity = glm::normalize(Quat(0.8f, 0.3f, -0.4f, 0.2f));
  const Fed f = feed({bone("Head", Vec3(0), unity.x, unity.y, unity.z, unity.w)});
  ASSERT_EQ(f.c.samples.size(), 1u);
  const Vec3 mirror(-1, 1, 1);
  for (Vec3 v : {Vec3(1, 0, 0), Vec3(0, 1, 0), Vec3(0, 0, 1), Vec3(0.3f, -0.5f, 0.8f)}) {
    EXPECT_LT(glm::length(mirror * rotate(unity, v) - rotate(f.c.samples[0].orientation, mirror * v)), 1e-5f);
  }
}

TEST(Vmc, NestedBundlesAndOtherAddressesAndTheLastTimeHeard) {
  Bytes blend;
  put_string(blend, "/VMC/Ext/Blend/Val");
  put_string(blend, ",sf");
  put_string(blend, "Joy");
  put_f32(blend, 0.5f);
  Bytes ok;
  put_string(ok, "/VMC/Ext/OK");
  put_string(ok, ",iiii");
  for (int v : {1, 3, 0, 1}) put_i32(ok, v);
  VmcDecoder decoder;
  Collector c;
  decoder.feed(bundle({time_message(3.0f), bundle({bundle({bone("Head", Vec3(0), 0, 0, 0, 1)})}), blend, ok}), c);
  decoder.feed(bone("Head", Vec3(0), 0, 0, 0, 1), c);  // a message on its own, no time in it
  ASSERT_EQ(c.samples.size(), 2u);
  EXPECT_EQ(decoder.loaded(), 1);
  EXPECT_EQ(decoder.stats().other_messages, 3u);  // T, Blend/Val, OK
  EXPECT_DOUBLE_EQ(c.samples[1].device_time_s, 3.0);
  EXPECT_EQ(c.samples[1].counter, 2u);
  EXPECT_TRUE(c.drops.empty());
}

TEST(Vmc, BadInputIsCountedAndNamedAndCostsOnlyItself) {
  Bytes wrong_tags;
  put_string(wrong_tags, "/VMC/Ext/Bone/Pos");
  put_string(wrong_tags, ",sfff");
  put_string(wrong_tags, "Head");
  for (int i = 0; i < 3; ++i) put_f32(wrong_tags, 0.0f);
  Fed f = feed({bundle({bone("Head", Vec3(0), 0, 0, 0, 1), wrong_tags})});
  EXPECT_EQ(f.c.samples.size(), 1u);  // the good bone before it is kept
  EXPECT_EQ(f.stats.drops(DropReason::malformed), 1u);
  EXPECT_NE(f.problem.find("type tags ',sfff', expected ',sfffffff'"), std::string::npos) << f.problem;

  Bytes truncated = bone("Head", Vec3(0), 0, 0, 0, 1);
  truncated.resize(truncated.size() - 8);
  f = feed({truncated});
  EXPECT_EQ(f.stats.drops(DropReason::malformed), 1u);
  EXPECT_NE(f.problem.find("truncated"), std::string::npos) << f.problem;

  // An element size that overruns the bundle, and one that is not a multiple of 4.
  for (std::int32_t size : {400, 6, -4}) {
    Bytes b = bundle({bone("Head", Vec3(0), 0, 0, 0, 1), bone("Neck", Vec3(0), 0, 0, 0, 1)});
    const std::size_t second = 16 + 4 + bone("Head", Vec3(0), 0, 0, 0, 1).size();
    for (int i = 0; i < 4; ++i) b[second + std::size_t(i)] = std::uint8_t(std::uint32_t(size) >> (24 - 8 * i));
    f = feed({b});
    EXPECT_EQ(f.c.samples.size(), 1u) << size;
    EXPECT_EQ(f.stats.drops(DropReason::bad_length), 1u) << size;
    EXPECT_NE(f.problem.find("bundle element of"), std::string::npos) << f.problem;
  }

  Bytes bad_q = bone("Head", Vec3(0), 0, 0, 0, 0);
  Bytes nan_p = bone("Head", Vec3(std::numeric_limits<float>::quiet_NaN()), 0, 0, 0, 1);
  f = feed({bad_q, nan_p, Bytes{'x', 'y', 'z', 0}, Bytes{}, bundle({}), Bytes{'#', 'b', 'u', 'n'}});
  EXPECT_EQ(f.stats.drops(DropReason::bad_orientation), 2u);
  EXPECT_EQ(f.stats.drops(DropReason::garbage), 3u);  // "xyz", empty, and a bundle tag cut short
  EXPECT_TRUE(f.c.samples.empty());

  f = feed({bone("LeftWing", Vec3(0), 0, 0, 0, 1)});
  EXPECT_EQ(f.unknown, 1u);
  EXPECT_TRUE(f.c.samples.empty());
  EXPECT_TRUE(f.c.drops.empty());

  Bytes deep = bone("Head", Vec3(0), 0, 0, 0, 1);
  for (int i = 0; i <= kMaxBundleDepth; ++i) deep = bundle({deep});
  f = feed({deep});
  EXPECT_TRUE(f.c.samples.empty());
  EXPECT_EQ(f.stats.drops(DropReason::malformed), 1u);
}

TEST(Vmc, IsInTheRegistryWithItsPort) {
  EXPECT_EQ(default_protocol("udp", kReceiverPort), "vmc");
  std::string error;
  EXPECT_NE(make_decoder("vmc", &error), nullptr) << error;
  EXPECT_EQ(pose_skeleton_of("vmc"), &unity_humanoid_skeleton());
  EXPECT_EQ(pose_skeleton_of("slimevr"), nullptr);
}

// The Unity humanoid at rest (every rotation the identity, T-pose) is LOA-1 at rest with the arms
// level: the mapping's rest frames.
TEST(Vmc, TheUnityTPoseMapsOntoLoa1WithTheArmsLevel) {
  const Skeleton sk = microcap::testing::load_loa1();
  const PoseSkeleton& unity = unity_humanoid_skeleton();
  std::vector<std::int16_t> parents, joint_bones(sk.joint_count(), -1);
  std::vector<Vec3> directions(sk.joint_count(), Vec3(0.0f));
  for (const PoseBone& b : unity.bones) parents.push_back(b.parent);
  for (const PoseJointSource& j : unity.joints) {
    const int index = sk.find_joint(j.joint);
    ASSERT_GE(index, 0) << j.joint;
    joint_bones[std::size_t(index)] = j.bone;
    directions[std::size_t(index)] = j.rest_direction;
  }
  PoseMapping mapping;
  std::string why;
  ASSERT_TRUE(build_pose_mapping(sk, parents, std::vector<std::uint16_t>(unity.order.begin(), unity.order.end()),
                                 joint_bones, directions, unity.root_bone, mapping, &why)) << why;
  const std::size_t bones = unity.bones.size(), n = sk.joint_count();
  std::vector<Quat> rotations(bones, Quat(1, 0, 0, 0)), worlds(bones), out(n);
  std::vector<Vec3> positions(bones, Vec3(0.0f)), world_positions(bones), root(1);
  positions[0] = Vec3(0, 0.9f, 0);  // the hips, over the root
  PoseMapJob job{.skeleton = &sk, .mapping = &mapping, .frame_count = 1, .bone_rotations = rotations,
                 .bone_positions = positions, .bone_worlds = worlds,
                 .bone_world_positions = world_positions, .local_rotations = out,
                 .root_translations = root};
  ASSERT_TRUE(job.Run(&why)) << why;
  // Every arm segment level: its world rotation (the torso at rest) turns its LOA-1 direction
  // onto the side (LOA-1's slightly bent elbow is straightened, so the elbow's local is not the
  // identity).
  for (const char* side : {"l", "r"}) {
    Quat world(1, 0, 0, 0);
    for (const char* part : {"_shoulder", "_elbow", "_radiocarpal"}) {
      const int j = sk.find_joint(std::string(side) + part);
      world = world * out[std::size_t(j)];
      const Vec3 d = rotate(world, rotate(sk.joint_frames()[std::size_t(j)], Vec3(1, 0, 0)));
      EXPECT_LT(glm::length(d - Vec3(side[0] == 'l' ? 1.0f : -1.0f, 0, 0)), 1e-5f) << side << part;
    }
  }
  for (const char* rest : {"humanoid_root", "sacroiliac", "l_hip", "l_knee", "vl5", "skullbase"}) {
    EXPECT_LT(angle_between(out[std::size_t(sk.find_joint(rest))], Quat(1, 0, 0, 0)), 1e-5f) << rest;
  }
  EXPECT_LT(glm::length(root[0] - (Vec3(0, 0.9f, 0) - sk.rest_positions()[0])), 1e-6f);
}

}  // namespace
}  // namespace microcap::vmc
