// SPDX-License-Identifier: GPL-3.0-or-later
// The skeletons pose sources send (sample.h, SensorSample::kPose): each sender's bone table (the
// bone index a pose sample carries, its name on the wire, its parent) and how it maps onto the
// H-Anim LOA-1 joints through rest frames (body/pose_map.h does the mapping). Docs:
// docs/architecture.md "Pose sources", docs/conventions.md "Pose sources".
#pragma once

#include <cstdint>
#include <span>
#include <string_view>

#include "microcap/body/quat.h"

namespace microcap {

struct PoseBone {
  const char* name;     // as the wire names it (VMC: Unity HumanBodyBones)
  std::int16_t parent;  // bone index, -1 for the skeleton's root
};

// Where one H-Anim LOA-1 joint's world rotation comes from: the sender bone whose world rotation
// it takes (-1: none, the joint keeps its rest relative to its parent), and that bone's rest
// direction in the sender's rest pose (H-Anim axes; zero: the same as the H-Anim segment's, so no
// rest correction), as the retarget's rest alignment (addon retarget.py) defines it.
struct PoseJointSource {
  const char* joint;
  std::int16_t bone;
  Vec3 rest_direction;
};

struct PoseSkeleton {
  const char* name;                         // "unity-humanoid"
  std::span<const PoseBone> bones;          // index = the pose sample's bone
  std::span<const std::uint16_t> order;     // every bone, parents before children
  std::span<const PoseJointSource> joints;  // LOA-1 joints (any order; absent ones keep rest)
  std::int16_t root_bone;  // whose world position, less the rig's rest root centre, moves the root
};

// Unity HumanBodyBones (indices as Unity's enum: Hips 0 ... UpperChest 54), then 55 "Root" for
// VMC's /VMC/Ext/Root/Pos. The rest pose is Unity's humanoid T-pose with every rest rotation the
// identity (VRM-normalised); it differs from H-Anim LOA-1's rest only in the arms, level to the
// sides (±X) instead of hanging.
const PoseSkeleton& unity_humanoid_skeleton();
constexpr std::uint16_t kUnityRootBone = 55;

// The skeleton `protocol`'s pose samples index, or nullptr for a sensor protocol.
const PoseSkeleton* pose_skeleton_of(std::string_view protocol);
// A bone's index by its wire name, or -1.
int find_pose_bone(const PoseSkeleton& skeleton, std::string_view name);

}  // namespace microcap
