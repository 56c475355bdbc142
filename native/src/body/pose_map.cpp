// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/body/pose_map.h"

#include <cmath>
#include <numbers>

namespace microcap {
namespace {

// The smallest rotation taking unit `from` onto unit `to` (about their common perpendicular);
// half a turn about an axis perpendicular to both when they are opposite.
Quat rotation_between(Vec3 from, Vec3 to) {
  const float c = glm::dot(from, to);
  if (c < -0.999999f) {
    Vec3 axis = glm::cross(Vec3(1, 0, 0), from);
    if (glm::dot(axis, axis) < 1e-6f) axis = glm::cross(Vec3(0, 1, 0), from);
    return from_axis_angle(glm::normalize(axis), std::numbers::pi_v<float>);
  }
  const Vec3 v = glm::cross(from, to);
  Quat q(1.0f + c, v.x, v.y, v.z);
  Quat out;
  normalize(q, out);
  return out;
}

bool fail(std::string* why, std::string text) {
  if (why) *why = std::move(text);
  return false;
}

}  // namespace

bool build_pose_mapping(const Skeleton& skeleton, std::span<const std::int16_t> bone_parents,
                        std::span<const std::uint16_t> bone_order,
                        std::span<const std::int16_t> joint_bones,
                        std::span<const Vec3> rest_directions, std::int16_t root_bone,
                        PoseMapping& out, std::string* why) {
  const std::size_t bones = bone_parents.size(), joints = skeleton.joint_count();
  if (bones == 0 || bones > 0x7FFF) return fail(why, "pose mapping: expected 1 to 32767 sender bones, got " + std::to_string(bones));
  if (bone_order.size() != bones) {
    return fail(why, "pose mapping: bone order has " + std::to_string(bone_order.size()) +
                         " bones, expected " + std::to_string(bones));
  }
  if (joint_bones.size() != joints || rest_directions.size() != joints) {
    return fail(why, "pose mapping: expected a bone and a rest direction for each of the " +
                         std::to_string(joints) + " joints of " + skeleton.name() + ", got " +
                         std::to_string(joint_bones.size()) + " and " +
                         std::to_string(rest_directions.size()));
  }
  std::vector<int> placed(bones, -1);
  for (std::size_t k = 0; k < bones; ++k) {
    const std::uint16_t b = bone_order[k];
    if (b >= bones || placed[b] >= 0) {
      return fail(why, "pose mapping: bone order entry " + std::to_string(k) + " (" +
                           std::to_string(b) + ") is out of range or repeated");
    }
    const std::int16_t p = bone_parents[b];
    if (p >= std::int16_t(bones) || p < -1 || (p >= 0 && placed[std::size_t(p)] < 0)) {
      return fail(why, "pose mapping: bone " + std::to_string(b) + "'s parent " +
                           std::to_string(p) + " is out of range or not before it in the order");
    }
    placed[b] = int(k);
  }
  if (root_bone < -1 || root_bone >= std::int16_t(bones)) {
    return fail(why, "pose mapping: root bone " + std::to_string(root_bone) + " out of range");
  }
  out.bone_parents.assign(bone_parents.begin(), bone_parents.end());
  out.bone_order.assign(bone_order.begin(), bone_order.end());
  out.joint_bones.assign(joint_bones.begin(), joint_bones.end());
  out.joint_offsets.assign(joints, Quat(1, 0, 0, 0));
  out.root_bone = root_bone;
  for (std::size_t j = 0; j < joints; ++j) {
    const std::int16_t b = joint_bones[j];
    if (b < -1 || b >= std::int16_t(bones)) {
      return fail(why, "pose mapping: joint " + skeleton.names()[j] + " takes bone " +
                           std::to_string(b) + ", out of range");
    }
    const Vec3 d = rest_directions[j];
    if (!std::isfinite(d.x) || !std::isfinite(d.y) || !std::isfinite(d.z)) {
      return fail(why, "pose mapping: joint " + skeleton.names()[j] + "'s rest direction is not finite");
    }
    const float length = glm::length(d);
    if (b < 0 || length < 1e-6f) continue;  // the sender rests it as H-Anim does
    const Vec3 segment = rotate(skeleton.joint_frames()[j], Vec3(1, 0, 0));
    out.joint_offsets[j] = rotation_between(segment, d / length);
  }
  return true;
}

bool PoseMapJob::Validate(std::string* why) const {
  if (!skeleton || !mapping) return fail(why, "pose map: no skeleton or mapping");
  const std::size_t bones = mapping->bone_parents.size(), joints = skeleton->joint_count();
  if (mapping->joint_bones.size() != joints || mapping->joint_offsets.size() != joints ||
      mapping->bone_order.size() != bones) {
    return fail(why, "pose map: the mapping was built for another skeleton (" +
                         std::to_string(mapping->joint_bones.size()) + " joints, " +
                         skeleton->name() + " has " + std::to_string(joints) + ")");
  }
  const auto sized = [&](std::size_t got, std::size_t want, const char* what) {
    return got == want || fail(why, std::string("pose map: ") + what + " has " +
                                        std::to_string(got) + " elements, expected " +
                                        std::to_string(want));
  };
  if (!sized(bone_rotations.size(), frame_count * bones, "bone_rotations") ||
      (!bone_positions.empty() && !sized(bone_positions.size(), frame_count * bones, "bone_positions")) ||
      !sized(bone_worlds.size(), bones, "bone_worlds") ||
      !sized(bone_world_positions.size(), bones, "bone_world_positions") ||
      !sized(local_rotations.size(), frame_count * joints, "local_rotations") ||
      (!root_translations.empty() && !sized(root_translations.size(), frame_count, "root_translations"))) {
    return false;
  }
  for (std::size_t i = 0; i < bone_rotations.size(); ++i) {
    const Quat& q = bone_rotations[i];
    if (!is_finite(q) || std::abs(norm(q) - 1.0f) > 1e-3f) {
      return fail(why, "pose map: frame " + std::to_string(i / bones) + ", bone " +
                           std::to_string(i % bones) + ": rotation is not unit");
    }
  }
  return true;
}

bool PoseMapJob::Run(std::string* why) const {
  if (!Validate(why)) return false;
  const std::size_t bones = mapping->bone_parents.size(), joints = skeleton->joint_count();
  const auto parents = skeleton->parents();
  for (std::size_t f = 0; f < frame_count; ++f) {
    const Quat* local = bone_rotations.data() + f * bones;
    const Vec3* offset = bone_positions.empty() ? nullptr : bone_positions.data() + f * bones;
    for (std::uint16_t b : mapping->bone_order) {
      const std::int16_t p = mapping->bone_parents[b];
      const Vec3 t = offset ? offset[b] : Vec3(0.0f);
      if (p < 0) {
        bone_worlds[b] = local[b];
        bone_world_positions[b] = t;
      } else {
        bone_worlds[b] = bone_worlds[std::size_t(p)] * local[b];
        bone_world_positions[b] =
            bone_world_positions[std::size_t(p)] + rotate(bone_worlds[std::size_t(p)], t);
      }
    }
    // World rotations of the joints go into the output first, then become locals from the leaves
    // up (a joint's parent comes before it, so going backwards reads each parent's world).
    Quat* out = local_rotations.data() + f * joints;
    for (std::size_t j = 0; j < joints; ++j) {
      const std::int16_t b = mapping->joint_bones[j];
      out[j] = b >= 0 ? bone_worlds[std::size_t(b)] * mapping->joint_offsets[j]
               : j == 0 ? Quat(1, 0, 0, 0)
                        : out[std::size_t(parents[j])];
    }
    for (std::size_t j = joints; j-- > 1;) {
      Quat l;
      if (normalize(conjugate(out[std::size_t(parents[j])]) * out[j], l) != QuatStatus::ok) l = Quat(1, 0, 0, 0);
      out[j] = l;
    }
    Quat root;
    if (normalize(out[0], root) == QuatStatus::ok) out[0] = root;
    if (!root_translations.empty()) {
      root_translations[f] = mapping->root_bone >= 0
          ? bone_world_positions[std::size_t(mapping->root_bone)] - skeleton->rest_positions()[0]
          : Vec3(0.0f);
    }
  }
  return true;
}

}  // namespace microcap
