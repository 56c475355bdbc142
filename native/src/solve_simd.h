// SPDX-License-Identifier: GPL-3.0-or-later
// Private to the core: what SolveJob::Run() shares between its scalar frame loop (solve.cpp) and
// the SIMD kernels that solve blocks of frames side by side (solve_simd.cpp), and a hook that runs
// a job on a chosen instruction set so tests and benchmarks can compare the paths.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>

#include "kinematics_simd.h"  // FkIsa, fk_best_isa(), MICROCAP_FK_SIMD: the same CPU dispatch
#include "microcap/solve.h"

namespace microcap::detail {

// Run() on at most `isa` (lowered to what the CPU has): same validation, same result to rounding,
// flags and holds exactly as the scalar path.
bool run_solve(const SolveJob& job, FkIsa isa, std::string* why = nullptr);

// The kernels keep a block's segment orientations, world rotations and positions in fixed stack
// scratch of this many joints, so they allocate nothing; larger skeletons take the scalar path.
constexpr std::size_t kSolveSimdMaxJoints = kFkSimdMaxJoints;

// The per-joint constants of the restriction, precomputed once per Run.
struct JointLimits {
  Quat frame, frame_conj;  // joint frame -> H-Anim, and back
  bool free = true;        // all three axes unlimited (or no restriction): nothing to restrict
  // Twist limits as tan(angle / 2), comparable with x / w of the twist quaternion (w > 0), and
  // the twist quaternion's (w, x) at each limit.
  float twist_lo = 0.0f, twist_hi = 0.0f;
  float twist_lo_w = 1.0f, twist_lo_x = 0.0f, twist_hi_w = 1.0f, twist_hi_x = 0.0f;
  DofRange swing_y, swing_z;
};

// A validated job's tables, built once per Run (on the stack: Run allocates nothing).
struct SolvePlan {
  const SolveJob& job;
  std::size_t joints, sensors;
  const JointIndex* parents;
  const Vec3* offsets;
  const JointDof* dofs;
  Vec3 root_rest;
  // The sensor that gives each joint's segment orientation, -1 for none. The root's entry is its
  // own sensor, else the centre of gravity's (H-Anim's humanoid_root follows the pelvis).
  std::array<std::int16_t, kMaxJoints> sensor;
  std::array<JointLimits, kMaxJoints> limits;  // free for every joint when !restrict_dofs

  explicit SolvePlan(const SolveJob& job);

  // What joint j held in the frame before `frame`: that frame's local rotation, before the first
  // frame the caller's hold, or the rest pose without one.
  const Quat& previous_local(std::size_t frame, std::size_t j) const;
};

// One joint of one frame, the scalar path's arithmetic: from the segment orientations of the
// parent and the joint to the (restricted) local rotation; for the root (j == 0), the normalised
// orientation. `removed` receives the angle the restriction took away (0 for the root).
// The SIMD kernels call it for the lanes they do not finish themselves.
Quat solve_local(const SolvePlan& plan, std::size_t j, const Quat& raw_parent, const Quat& raw,
                 float* removed);

#if MICROCAP_FK_SIMD
// Each solves the whole blocks (4 frames for SSE2, 8 for AVX2) that fit in frames [first, last),
// in frame order, and returns the first frame it left for the caller. Frames before `first` must
// be solved already (a missing reading holds the previous frame's local rotation).
// plan.joints <= kSolveSimdMaxJoints.
std::size_t solve_blocks_sse2(const SolvePlan& plan, std::size_t first, std::size_t last);
// AVX2+FMA only:
std::size_t solve_blocks_avx2(const SolvePlan& plan, std::size_t first, std::size_t last);
#endif

}  // namespace microcap::detail
