// SPDX-License-Identifier: GPL-3.0-or-later
// Private to the core: the SIMD kernels behind ForwardKinematicsJob::Run(), and a hook that runs
// a job on a chosen instruction set so tests and benchmarks can compare the paths.
#pragma once

#include <cstddef>
#include <string>

#include "microcap/body/kinematics.h"
#include "simd/isa.h"  // Isa, best_isa(), MICROCAP_SIMD

namespace microcap::detail {

// Run() on at most `isa` (lowered to what the CPU has): same validation, same result to rounding.
// prefetch: the blocks' software prefetch (kinematics_simd.cpp) on (1), off (0), or as Run()
// chooses (-1: from kFkPrefetchBytes on), so the benchmark can show what it is for.
bool run_forward_kinematics(const ForwardKinematicsJob& job, Isa isa, std::string* why,
                            int prefetch = -1);

// Batches that move at least this many bytes (local rotations in, world rotations and positions
// out) prefetch: they stream from memory. Below it they sit in the caches, where the prefetch
// instructions only cost (6-8 % in bench_fk at 256 and 16 k frames).
constexpr std::size_t kFkPrefetchBytes = std::size_t(16) << 20;

// The SIMD kernels keep a block's world rotations and positions in fixed stack scratch of this
// many joints, so they allocate nothing; larger skeletons take the scalar path.
constexpr std::size_t kFkSimdMaxJoints = 128;

// A validated job's arrays, frame-major: element [f * joints + j].
struct FkArrays {
  std::size_t joints;
  const JointIndex* parents;
  const Vec3* offsets;
  const Quat* local;
  const Vec3* root_translations;  // nullptr: no root displacement
  Quat* world_rotations;
  Vec3* world_positions;
};

#if MICROCAP_SIMD
// Each computes the whole blocks (4 frames for SSE2, 8 for AVX2) that fit in frames
// [first, last) and returns the first frame it left for the caller. joints <= kFkSimdMaxJoints.
std::size_t fk_blocks_sse2(const FkArrays& a, std::size_t first, std::size_t last, bool prefetch);
std::size_t fk_blocks_avx2(const FkArrays& a, std::size_t first, std::size_t last,
                           bool prefetch);  // AVX2+FMA only
#endif

}  // namespace microcap::detail
