// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/protocols/pose_skeletons.h"

#include <array>

#include "microcap/protocols/vmc.h"

namespace microcap {
namespace {

// Unity's HumanBodyBones enum, in its order, each with its parent in the humanoid hierarchy
// (optional bones a sender leaves out, such as UpperChest or the shoulders, compose as identity).
constexpr std::int16_t kHips = 0, kLeftFoot = 5, kRightFoot = 6, kSpine = 7, kChest = 8, kNeck = 9,
                       kHead = 10, kLeftShoulder = 11, kRightShoulder = 12, kLeftHand = 17,
                       kRightHand = 18, kUpperChest = 54, kRoot = 55;
constexpr PoseBone kUnityBones[] = {
    {"Hips", kRoot},
    {"LeftUpperLeg", kHips}, {"RightUpperLeg", kHips},
    {"LeftLowerLeg", 1}, {"RightLowerLeg", 2},
    {"LeftFoot", 3}, {"RightFoot", 4},
    {"Spine", kHips}, {"Chest", kSpine}, {"Neck", kUpperChest}, {"Head", kNeck},
    {"LeftShoulder", kUpperChest}, {"RightShoulder", kUpperChest},
    {"LeftUpperArm", kLeftShoulder}, {"RightUpperArm", kRightShoulder},
    {"LeftLowerArm", 13}, {"RightLowerArm", 14},
    {"LeftHand", 15}, {"RightHand", 16},
    {"LeftToes", kLeftFoot}, {"RightToes", kRightFoot},
    {"LeftEye", kHead}, {"RightEye", kHead}, {"Jaw", kHead},
    {"LeftThumbProximal", kLeftHand}, {"LeftThumbIntermediate", 24}, {"LeftThumbDistal", 25},
    {"LeftIndexProximal", kLeftHand}, {"LeftIndexIntermediate", 27}, {"LeftIndexDistal", 28},
    {"LeftMiddleProximal", kLeftHand}, {"LeftMiddleIntermediate", 30}, {"LeftMiddleDistal", 31},
    {"LeftRingProximal", kLeftHand}, {"LeftRingIntermediate", 33}, {"LeftRingDistal", 34},
    {"LeftLittleProximal", kLeftHand}, {"LeftLittleIntermediate", 36}, {"LeftLittleDistal", 37},
    {"RightThumbProximal", kRightHand}, {"RightThumbIntermediate", 39}, {"RightThumbDistal", 40},
    {"RightIndexProximal", kRightHand}, {"RightIndexIntermediate", 42}, {"RightIndexDistal", 43},
    {"RightMiddleProximal", kRightHand}, {"RightMiddleIntermediate", 45}, {"RightMiddleDistal", 46},
    {"RightRingProximal", kRightHand}, {"RightRingIntermediate", 48}, {"RightRingDistal", 49},
    {"RightLittleProximal", kRightHand}, {"RightLittleIntermediate", 51}, {"RightLittleDistal", 52},
    {"UpperChest", kChest},
    {"Root", -1},
};
static_assert(std::size(kUnityBones) == kUnityRootBone + 1);

// Parents before children: the root, the hips, the spine up to UpperChest, then the rest by
// index (each of whose parents is one of those or comes earlier).
constexpr std::array<std::uint16_t, std::size(kUnityBones)> unity_order() {
  std::array<std::uint16_t, std::size(kUnityBones)> order{};
  std::size_t n = 0;
  for (std::uint16_t b : {std::uint16_t(kRoot), std::uint16_t(kHips), std::uint16_t(kSpine),
                          std::uint16_t(kChest), std::uint16_t(kUpperChest)}) {
    order[n++] = b;
  }
  for (std::uint16_t b = 0; b < kUpperChest; ++b) {
    if (b != kHips && b != kSpine && b != kChest) order[n++] = b;
  }
  return order;
}
constexpr auto kUnityOrder = unity_order();

// LOA-1's humanoid_root takes the hips (Unity's humanoid has no bone of its own for H-Anim's
// pelvis, sacroiliac, which therefore keeps its rest: the hips' legs carry its turn, as the
// mapping presets map it); vl5 the top of the spine, so that a sender's bend anywhere in Spine,
// Chest or UpperChest turns the shoulders and neck. Arms are level in Unity's T-pose.
const Vec3 kSame{0.0f};
const PoseJointSource kUnityJoints[] = {
    {"humanoid_root", kHips, kSame},
    {"l_hip", 1, kSame}, {"l_knee", 3, kSame}, {"l_talocrural", kLeftFoot, kSame},
    {"r_hip", 2, kSame}, {"r_knee", 4, kSame}, {"r_talocrural", kRightFoot, kSame},
    {"vl5", kUpperChest, kSame}, {"vc4", kNeck, kSame}, {"skullbase", kHead, kSame},
    {"l_shoulder", 13, Vec3(1, 0, 0)}, {"l_elbow", 15, Vec3(1, 0, 0)},
    {"l_radiocarpal", kLeftHand, Vec3(1, 0, 0)},
    {"r_shoulder", 14, Vec3(-1, 0, 0)}, {"r_elbow", 16, Vec3(-1, 0, 0)},
    {"r_radiocarpal", kRightHand, Vec3(-1, 0, 0)},
};

const PoseSkeleton kUnityHumanoid{
    .name = "unity-humanoid",
    .bones = kUnityBones,
    .order = kUnityOrder,
    .joints = kUnityJoints,
    .root_bone = kHips,
};

}  // namespace

const PoseSkeleton& unity_humanoid_skeleton() { return kUnityHumanoid; }

const PoseSkeleton* pose_skeleton_of(std::string_view protocol) {
  if (protocol == vmc::VmcDecoder::kName) return &kUnityHumanoid;
  return nullptr;
}

int find_pose_bone(const PoseSkeleton& skeleton, std::string_view name) {
  for (std::size_t i = 0; i < skeleton.bones.size(); ++i) {
    if (name == skeleton.bones[i].name) return int(i);
  }
  return -1;
}

}  // namespace microcap
