// SPDX-License-Identifier: GPL-3.0-or-later
// Private to the core: what SolveJob::Run() shares between its scalar frame loop (solve.cpp) and
// the SIMD kernels that solve blocks of frames side by side (solve_simd.cpp), and a hook that runs
// a job on a chosen instruction set so tests and benchmarks can compare the paths.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>

#include "body/kinematics_simd.h"  // kFkSimdMaxJoints
#include "microcap/solve/solve.h"
#include "simd/isa.h"  // Isa, best_isa(), MICROCAP_SIMD

namespace microcap::detail {

// Run() on at most `isa` (lowered to what the CPU has): same validation, same result to rounding,
// flags and holds exactly as the scalar path.
bool run_solve(const SolveJob& job, Isa isa, std::string* why = nullptr);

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

// The redistribution's damped least squares (docs/dynamics.md): the damping lambda of the
// parent's twist (radians against the unit direction error) and the Gauss-Newton steps per joint.
constexpr float kShareDamping = 0.1f;
constexpr int kShareSteps = 2;
// The weight (squared) of keeping the direction of a segment between the joint and the ancestor
// that takes its share: limb directions come before an end segment's orientation.
constexpr float kShareKeep = 100.0f;

// The skeleton's side of the redistribution, shared by SolvePlan and solve_reference():
// - share_parent: the ancestor that takes what joint j's box forbids as its own twist, or -1:
//   the parent, or where the parent may not twist (a hinge knee) the grandparent, other than
//   the root, each carrying no other child (so no sibling is solved already);
// - share_via: the parent in between when share_parent is the grandparent, else -1: it keeps
//   its local rotation and turns with the grandparent, its direction one more row of the
//   least squares;
// - bone_axis: the segment's X (toward its child joint or end site) in the segment's frame;
// - whole_orientation: the segment's error is its orientation's (an end segment, or one with
//   several children), not only its direction's.
struct ShareTables {
  std::array<std::int16_t, kMaxJoints> share_parent, share_via;
  std::array<Vec3, kMaxJoints> bone_axis;
  std::array<bool, kMaxJoints> whole_orientation;
  explicit ShareTables(const Skeleton& sk);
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
  bool redistribute;  // restrict_dofs && job.redistribute
  ShareTables share;
  // The sensors of the joints that share with their parent or take a child's share. A gap in
  // one of them makes its joint hold the previous frame's local rotation as the shares left it,
  // which a block of lanes has not finished yet: the kernels give such a block to
  // solve_frames().
  std::array<std::int16_t, kMaxJoints> sharing_sensors;
  std::size_t sharing_sensor_count = 0;

  explicit SolvePlan(const SolveJob& job);

  // What joint j held in the frame before `frame`: that frame's local rotation, before the first
  // frame the caller's hold, or the rest pose without one.
  const Quat& previous_local(std::size_t frame, std::size_t j) const;
};

// The polynomials behind the solve's atan2 and sincos, one piece of code for the scalar path
// (T = float, solve.cpp) and the kernels' lanes (T = a GCC vector of floats, whose operators
// broadcast the float constants; solve_simd.cpp). Always inlined, so each compiles to its
// caller's instruction set; the range reductions around them stay with the callers, which
// branch or blend by mask. (GCC notes that returning a 32-byte vector changes the ABI of a
// function compiled without AVX; these are always inlined, so no such call exists.)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"

constexpr float kSolveQuarterPi = 0.785398163f, kSolveHalfPi = 1.570796327f, kSolvePi = 3.141592654f;
constexpr float kSolveTanEighthPi = 0.414213562f;  // atan's range reduction: |u| <= tan(pi/8)

// atan(u) for |u| <= tan(pi/8): the Taylor series to u^15 (its first omitted term is below 3e-8).
template <class T>
[[gnu::always_inline]] inline T atan_series(const T& u) {
  const T u2 = u * u;
  T p = T{} + -1.0f / 15.0f;  // T{} + c: c, in every lane
  p = p * u2 + 1.0f / 13.0f;
  p = p * u2 - 1.0f / 11.0f;
  p = p * u2 + 1.0f / 9.0f;
  p = p * u2 - 1.0f / 7.0f;
  p = p * u2 + 1.0f / 5.0f;
  p = p * u2 - 1.0f / 3.0f;
  return u + u * u2 * p;
}

// sin r and cos r for r in [-pi/2, pi/2]: the Taylor series to r^13 and r^14.
template <class T>
[[gnu::always_inline]] inline void sincos_series(const T& r, T& s, T& c) {
  const T r2 = r * r;
  T ps = T{} + 1.0f / 6227020800.0f;
  ps = ps * r2 - 1.0f / 39916800.0f;
  ps = ps * r2 + 1.0f / 362880.0f;
  ps = ps * r2 - 1.0f / 5040.0f;
  ps = ps * r2 + 1.0f / 120.0f;
  ps = ps * r2 - 1.0f / 6.0f;
  s = r + r * r2 * ps;
  T pc = T{} + -1.0f / 87178291200.0f;
  pc = pc * r2 + 1.0f / 479001600.0f;
  pc = pc * r2 - 1.0f / 3628800.0f;
  pc = pc * r2 + 1.0f / 40320.0f;
  pc = pc * r2 - 1.0f / 720.0f;
  pc = pc * r2 + 1.0f / 24.0f;
  pc = pc * r2 - 0.5f;
  c = 1.0f + r2 * pc;
}
#pragma GCC diagnostic pop

// One joint of one frame, the scalar path's arithmetic: from the segment orientations of the
// parent and the joint to the (restricted) local rotation; for the root (j == 0), the normalised
// orientation. `removed` receives the angle the restriction took away (0 for the root).
// The SIMD kernels call it for the lanes they do not finish themselves.
// `raw_parent` is the parent's segment orientation before restriction (clip), or as solved
// (redistribute). `fell_back`, when given, is set when the exact fallback ran.
Quat solve_local(const SolvePlan& plan, std::size_t j, const Quat& raw_parent, const Quat& raw,
                 float* removed, bool* fell_back = nullptr);

// Frames [first, last) one by one, as the scalar path does; the frames before are solved.
void solve_frames(const SolvePlan& plan, std::size_t first, std::size_t last);

#if MICROCAP_SIMD
// Each solves the whole blocks (4 frames for SSE2, 8 for AVX2) that fit in frames [first, last),
// in frame order, and returns the first frame it left for the caller. Frames before `first` must
// be solved already (a missing reading holds the previous frame's local rotation).
// plan.joints <= kSolveSimdMaxJoints.
std::size_t solve_blocks_sse2(const SolvePlan& plan, std::size_t first, std::size_t last);
// AVX2+FMA only:
std::size_t solve_blocks_avx2(const SolvePlan& plan, std::size_t first, std::size_t last);
#endif

}  // namespace microcap::detail
