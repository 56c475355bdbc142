// SPDX-License-Identifier: GPL-3.0-or-later
// A pose source's skeleton (a sender's own solved bones: VMC's Unity humanoid, later Rokoko's
// and MVN's) mapped onto a MicroCap skeleton (H-Anim LOA-1) through rest frames, once, so that the
// result flows on as a solved pose does (local rotations and a root translation, the forward
// kinematics' input). The rest alignment is the retarget's (addon retarget.py), the other way:
// for each joint j taking sender bone b,
//   W_H(j) = W_S(b) o_j,   o_j = the smallest rotation taking j's H-Anim segment direction
//                                (joint frame X) onto b's rest direction in the sender's rest pose
// (identity where the sender rests that segment as H-Anim does), W_S the sender's world rotations
// composed from its local ones (its rest rotations all identity, VRM-normalised). A joint without
// a bone keeps its rest relative to its parent. Locals are then L(j) = W_H(parent)* W_H(j), and
// the root moves by T = P_S(root bone) - C_root, the sender's world position of its root bone less
// the rig's rest root centre. Docs: docs/architecture.md "Pose sources".
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "microcap/body/quat.h"
#include "microcap/body/skeleton.h"

namespace microcap {

// What the job needs of the sender's skeleton and the mapping, built once (build_pose_mapping).
struct PoseMapping {
  std::vector<std::int16_t> bone_parents;  // per sender bone, -1 for a root
  std::vector<std::uint16_t> bone_order;   // every sender bone, parents before children
  std::vector<std::int16_t> joint_bones;   // per skeleton joint: the sender bone, or -1
  std::vector<Quat> joint_offsets;         // per skeleton joint: o_j
  std::int16_t root_bone = -1;             // -1: no root translation
};

// `joint_bones[j]` and `rest_directions[j]` per joint of `skeleton` (zero: no rest correction).
// False and *why (naming the bone or joint) when a parent, order or index is out of range, the
// order is not parents first, or a direction is not finite.
bool build_pose_mapping(const Skeleton& skeleton, std::span<const std::int16_t> bone_parents,
                        std::span<const std::uint16_t> bone_order,
                        std::span<const std::int16_t> joint_bones,
                        std::span<const Vec3> rest_directions, std::int16_t root_bone,
                        PoseMapping& out, std::string* why);

// One sender frame or many (frame-major spans: element [f * count + i]) into the skeleton's local
// rotations and root translations. Bones the sender did not send are identity with a zero
// position. Run() allocates nothing; the sender's world rotations and positions go to the
// scratch spans.
struct PoseMapJob {
  const Skeleton* skeleton = nullptr;
  const PoseMapping* mapping = nullptr;
  std::size_t frame_count = 0;
  std::span<const Quat> bone_rotations;  // frame_count * bone count, local, unit
  std::span<const Vec3> bone_positions;  // frame_count * bone count, local, metres; or empty
  std::span<Quat> bone_worlds;           // bone count (scratch)
  std::span<Vec3> bone_world_positions;  // bone count (scratch)
  std::span<Quat> local_rotations;       // frame_count * joint count
  std::span<Vec3> root_translations;     // frame_count, or empty

  bool Validate(std::string* why = nullptr) const;
  bool Run(std::string* why = nullptr) const;
};

}  // namespace microcap
