// SPDX-License-Identifier: GPL-3.0-or-later
// solve_reference(): SolveJob spelt out step by step with the convention's products,
// restrict_rotation() and libm, for the tests to compare every path of the job against.
#include <algorithm>
#include <cmath>
#include <numbers>
#include <vector>

#include "microcap/body/dynamics.h"
#include "microcap/solve/solve.h"
#include "solve/solve_simd.h"  // ShareTables, the redistribution's constants

namespace microcap {
namespace {

constexpr Quat kIdentity(1.0f, 0.0f, 0.0f, 0.0f);

}  // namespace

namespace {

// The twist norm below which restrict_fast() takes its exact fallback: where it does, no
// redistribution happens (swing and twist are ill-defined near a half-turn swing).
bool near_half_turn(const Quat& local, const Quat& frame) {
  Quat q = hamilton(hamilton(conjugate(frame), local), frame);
  return std::sqrt(q.w * q.w + q.x * q.x) < 1e-4f;
}

// share_with_parent() spelt out with restrict_rotation() and libm.
void share_reference(const Skeleton& sk, const detail::ShareTables& t, std::size_t j,
                     Quat* local, Quat* world, const Quat* segment) {
  const float damping2 = detail::kShareDamping * detail::kShareDamping;
  const std::size_t g = std::size_t(t.share_parent[j]);
  const int via = t.share_via[j];
  const Quat frame = sk.joint_frames()[g];
  Quat q = hamilton(hamilton(conjugate(frame), local[g]), frame);
  if (q.w < 0.0f) q = -q;
  if (q.w * q.w + q.x * q.x < 1e-8f) return;
  const float twist = 2.0f * std::atan2(q.x, q.w);
  const DofRange& range = sk.dofs()[g].axes[0];
  const float pi = std::numbers::pi_v<float>;
  const float lo = std::max(range.min - twist, -pi), hi = std::min(range.max - twist, pi);
  const Vec3 bg = t.bone_axis[g], bj = t.bone_axis[j];
  const Vec3 dg = rotate(world[g], bg), want = rotate(segment[j], bj);
  float alpha = 0.0f;
  Quat wg = world[g], wp = via >= 0 ? world[via] : world[g], lj = local[j];
  Quat turn(1.0f, 0.0f, 0.0f, 0.0f);
  for (int step = 0; step < detail::kShareSteps; ++step) {
    const Quat wj = hamilton(wp, lj);
    const Vec3 d = rotate(wj, bj), jd = glm::cross(dg, d);
    float num = glm::dot(jd, want - d) - damping2 * alpha, den = glm::dot(jd, jd) + damping2;
    if (t.whole_orientation[j]) {
      Quat r = hamilton(segment[j], conjugate(wj));
      if (r.w < 0.0f) r = -r;
      num += 2.0f * glm::dot(dg, Vec3(r.x, r.y, r.z));
      den += 1.0f;
    }
    if (via >= 0) {
      const Vec3 bm = t.bone_axis[via];
      const Vec3 dm = rotate(wp, bm), jm = glm::cross(dg, dm);
      num += detail::kShareKeep * glm::dot(jm, rotate(world[via], bm) - dm);
      den += detail::kShareKeep * glm::dot(jm, jm);
    }
    alpha = std::clamp(alpha + num / den, lo, hi);
    turn = from_axis_angle(bg, alpha);
    wg = hamilton(world[g], turn);
    wp = via >= 0 ? hamilton(wg, local[via]) : wg;
    const Quat asked = glm::normalize(hamilton(conjugate(wp), segment[j]));
    if (near_half_turn(asked, sk.joint_frames()[j])) return;
    lj = restrict_rotation(asked, sk.joint_frames()[j], sk.dofs()[j]);
  }
  local[g] = hamilton(local[g], turn);
  world[g] = wg;
  if (via >= 0) world[via] = wp;
  local[j] = lj;
}

// residual_of() with libm.
float residual_reference(const Skeleton& sk, const detail::ShareTables& t, std::size_t j,
                         const Quat& target, const Quat& world_j) {
  const JointDof& dof = sk.dofs()[j];
  const float pi = std::numbers::pi_v<float>;
  bool free = true;
  for (const DofRange& r : dof.axes) free = free && r.min <= -pi + 1e-6f && r.max >= pi - 1e-6f;
  if (free) return 0.0f;
  if (t.whole_orientation[j]) {
    const Quat diff = hamilton(conjugate(target), world_j);
    return 2.0f * std::atan2(glm::length(Vec3(diff.x, diff.y, diff.z)), std::abs(diff.w));
  }
  const Vec3 d = rotate(world_j, t.bone_axis[j]), w = rotate(target, t.bone_axis[j]);
  return 2.0f * std::atan2(glm::length(d - w), glm::length(d + w));
}

}  // namespace

bool solve_reference(const SolveJob& job, std::string* why) {
  if (!job.Validate(why)) return false;
  const Skeleton& sk = *job.skeleton;
  const std::size_t joints = sk.joint_count(), sensors = job.sensor_joints.size();
  const bool redistribute = job.restrict_dofs && job.redistribute;
  const detail::ShareTables share(sk);
  std::vector<int> sensor_of(joints, -1);
  for (std::size_t s = 0; s < sensors; ++s) sensor_of[std::size_t(job.sensor_joints[s])] = int(s);
  const int cog = sensor_of[std::size_t(sk.centre_of_gravity())];
  std::vector<Quat> previous(job.hold.begin(), job.hold.end());
  if (previous.empty()) previous.assign(joints, kIdentity);
  std::vector<Quat> segment(joints);
  for (std::size_t f = 0; f < job.frame_count; ++f) {
    std::uint32_t flags = 0;
    float worst = 0.0f;
    Quat* local = job.local_rotations.data() + f * joints;
    Quat* world = job.world_rotations.data() + f * joints;
    for (std::size_t j = 0; j < joints; ++j) {
      const std::size_t p = j == 0 ? 0 : std::size_t(sk.parents()[j]);
      // 1. The segment's orientation: q_HB = q_HW q_WS q_SB where a sensor reads; else it holds
      // or follows its parent (as solved when redistributing, as its sensor gave it when clipping).
      int s = sensor_of[j];
      if (j == 0 && s < 0) s = cog;
      const Quat* q = s >= 0 ? &job.readings[f * sensors + std::size_t(s)] : nullptr;
      const Quat parent = j == 0 ? kIdentity : (redistribute ? world[p] : segment[p]);
      bool held = false;
      if (q && is_valid_reading(*q)) {
        segment[j] = hamilton(hamilton(job.world_to_hanim, *q), job.mountings[std::size_t(s)]);
      } else if (j == 0) {
        segment[j] = previous[0];
        flags |= kSolveNoRoot | (s >= 0 ? kSolveSensorMissing : 0u);
      } else {
        segment[j] = s >= 0 ? hamilton(parent, previous[j]) : parent;
        if (s >= 0) flags |= kSolveSensorMissing;
        held = s >= 0;
      }
      // 2. The local rotation q_local = q_HB(parent)* q_HB(joint), 3. restricted (and what the
      // box forbids handed to the parent), 4. FK.
      float removed = 0.0f;
      if (j == 0) {
        local[j] = glm::normalize(segment[0]);
      } else {
        local[j] = glm::normalize(hamilton(conjugate(parent), segment[j]));
        if (job.restrict_dofs) {
          const bool half_turn = near_half_turn(local[j], sk.joint_frames()[j]);
          local[j] = restrict_rotation(local[j], sk.joint_frames()[j], sk.dofs()[j], &removed);
          if (redistribute) {
            const int sp = share.share_parent[j];
            if (sp >= 0 && sensor_of[j] >= 0 && !held && !half_turn && removed > 0.0f) {
              share_reference(sk, share, j, local, world, segment.data());
            }
            removed = residual_reference(sk, share, j, segment[j], hamilton(world[p], local[j]));
          }
        }
      }
      if (!job.removed_angles.empty()) job.removed_angles[f * joints + j] = removed;
      worst = std::max(worst, removed);
      if (j == 0) {
        world[0] = local[0];
        job.world_positions[f * joints] = sk.rest_positions()[0] +
            (job.root_translations.empty() ? Vec3(0.0f) : job.root_translations[f]);
      } else {
        world[j] = hamilton(world[p], local[j]);
        job.world_positions[f * joints + j] =
            job.world_positions[f * joints + p] + rotate(world[p], sk.rest_offsets()[j]);
      }
    }
    for (std::size_t j = 0; j < joints; ++j) previous[j] = local[j];
    if (worst > job.limit_report_angle) flags |= kSolveLimited;
    if (!job.frame_flags.empty()) job.frame_flags[f] = flags;
  }
  if (!job.hold.empty()) std::copy(previous.begin(), previous.end(), job.hold.begin());
  return true;
}

}  // namespace microcap
