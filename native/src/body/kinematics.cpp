// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/body/kinematics.h"

#include <algorithm>

#include <glm/mat4x4.hpp>

#include "body/kinematics_simd.h"
#include "microcap/simd/fp_env.h"

namespace microcap {
namespace {

// One frame: the output arrays double as the parents' results, since parents come first.
inline void fk_frame(std::size_t joints, const JointIndex* parents, const Vec3* offsets,
                     const Quat* local, const Vec3& root_translation, Quat* world_rot,
                     Vec3* world_pos) {
  world_rot[0] = local[0];
  world_pos[0] = offsets[0] + root_translation;
  for (std::size_t j = 1; j < joints; ++j) {
    const std::size_t p = std::size_t(parents[j]);
    const Quat& parent_rot = world_rot[p];
    world_rot[j] = parent_rot * local[j];
    world_pos[j] = world_pos[p] + rotate(parent_rot, offsets[j]);
  }
}

}  // namespace

bool ForwardKinematicsJob::Validate(std::string* why) const {
  auto fail = [why](std::string message) {
    if (why) *why = std::move(message);
    return false;
  };
  if (!skeleton) return fail("ForwardKinematicsJob: no skeleton");
  const std::size_t expected = frame_count * skeleton->joint_count();
  if (local_rotations.size() != expected) {
    return fail("ForwardKinematicsJob: local_rotations: expected " + std::to_string(expected) +
                " quaternions (" + std::to_string(frame_count) + " frames x " +
                std::to_string(skeleton->joint_count()) + " joints), got " +
                std::to_string(local_rotations.size()));
  }
  if (!root_translations.empty() && root_translations.size() != frame_count) {
    return fail("ForwardKinematicsJob: root_translations: expected " +
                std::to_string(frame_count) + " or none, got " +
                std::to_string(root_translations.size()));
  }
  if (world_rotations.size() != expected) {
    return fail("ForwardKinematicsJob: world_rotations: expected " + std::to_string(expected) +
                ", got " + std::to_string(world_rotations.size()));
  }
  if (world_positions.size() != expected) {
    return fail("ForwardKinematicsJob: world_positions: expected " + std::to_string(expected) +
                ", got " + std::to_string(world_positions.size()));
  }
  return true;
}

namespace detail {
namespace {

// A validated job: whole SIMD blocks first, the tail frames (fewer than a block) one by one.
void run_validated(const ForwardKinematicsJob& job, Isa isa, int prefetching) {
  const FkArrays a{job.skeleton->joint_count(),
                   job.skeleton->parents().data(),
                   job.skeleton->rest_offsets().data(),
                   job.local_rotations.data(),
                   job.root_translations.empty() ? nullptr : job.root_translations.data(),
                   job.world_rotations.data(),
                   job.world_positions.data()};
  if (a.joints == 0) return;
  if (a.joints > kFkSimdMaxJoints) isa = Isa::scalar;
  const std::size_t bytes = job.local_rotations.size_bytes() + job.world_rotations.size_bytes() +
                            job.world_positions.size_bytes();
  const bool prefetch = prefetching < 0 ? bytes >= kFkPrefetchBytes : prefetching > 0;
  std::size_t f = 0;
#if MICROCAP_SIMD
  if (isa == Isa::avx2) f = fk_blocks_avx2(a, f, job.frame_count, prefetch);
  // Also takes a block of 4 from the AVX2 kernel's tail of up to 7 frames.
  if (isa != Isa::scalar) f = fk_blocks_sse2(a, f, job.frame_count, prefetch);
#endif
  const Vec3 no_translation(0.0f);
  for (; f < job.frame_count; ++f) {
    const std::size_t base = f * a.joints;
    fk_frame(a.joints, a.parents, a.offsets, a.local + base,
             a.root_translations ? a.root_translations[f] : no_translation,
             a.world_rotations + base, a.world_positions + base);
  }
}

}  // namespace

bool run_forward_kinematics(const ForwardKinematicsJob& job, Isa isa, std::string* why,
                            int prefetch) {
  if (!job.Validate(why)) return false;
  const ScopedFlushDenormals flush;
  run_validated(job, std::min(isa, best_isa()), prefetch);
  return true;
}

}  // namespace detail

bool ForwardKinematicsJob::Run(std::string* why) const {
  if (!Validate(why)) return false;
  const ScopedFlushDenormals flush;
  detail::run_validated(*this, detail::best_isa(), -1);
  return true;
}

template <typename T>
void forward_kinematics_reference(const Skeleton& skeleton, std::size_t frame_count,
                                  std::span<const glm::qua<T>> local_rotations,
                                  std::span<const glm::vec<3, T>> root_translations,
                                  std::span<glm::qua<T>> world_rotations,
                                  std::span<glm::vec<3, T>> world_positions) {
  using Mat4 = glm::mat<4, 4, T>;
  const std::size_t joints = skeleton.joint_count();
  const auto parents = skeleton.parents();
  const auto rest = skeleton.rest_positions();
  std::vector<Mat4> world(joints);
  for (std::size_t f = 0; f < frame_count; ++f) {
    for (std::size_t j = 0; j < joints; ++j) {
      const std::size_t k = f * joints + j;
      // Equation 19: M_i^{i-1} = [R_i^{i-1}  P_i^{i-1}; 0 1], P the rest offset from the parent.
      const int p = parents[j];
      glm::vec<3, T> offset = glm::vec<3, T>(rest[j]);
      if (p >= 0) offset -= glm::vec<3, T>(rest[std::size_t(p)]);
      if (p < 0 && !root_translations.empty()) offset += root_translations[f];
      Mat4 local = Mat4(glm::mat3_cast(local_rotations[k]));
      local[3] = glm::vec<4, T>(offset, T(1));
      // Equation 20: M(i) is the product of the matrices from the root down to joint i.
      world[j] = p < 0 ? local : world[std::size_t(p)] * local;
      world_rotations[k] = glm::quat_cast(glm::mat<3, 3, T>(world[j]));
      // Equation 22 with P_init the joint's own origin.
      world_positions[k] = glm::vec<3, T>(world[j] * glm::vec<4, T>(0, 0, 0, 1));
    }
  }
}

template void forward_kinematics_reference<float>(const Skeleton&, std::size_t,
                                                  std::span<const glm::quat>,
                                                  std::span<const glm::vec3>,
                                                  std::span<glm::quat>, std::span<glm::vec3>);
template void forward_kinematics_reference<double>(const Skeleton&, std::size_t,
                                                   std::span<const glm::dquat>,
                                                   std::span<const glm::dvec3>,
                                                   std::span<glm::dquat>, std::span<glm::dvec3>);

}  // namespace microcap
