// SPDX-License-Identifier: GPL-3.0-or-later
// Forward kinematics on blocks of frames, one frame per SIMD lane: 4 frames with SSE2, 8 with
// AVX2+FMA. The spans are frame-major AoS, so each joint's quaternions for the block's frames are
// loaded and transposed into x, y, z, w registers, combined with the parent's (kept transposed in
// stack scratch) and transposed back on the way out. The joint loop stays the scalar one; only
// the frames run side by side, so every parent is ready before its children as before.
#include "body/kinematics_simd.h"

#if MICROCAP_SIMD

#include <immintrin.h>

#include "body/joint_lanes.h"

namespace microcap::detail {
namespace {

// The lanes and their math (QuatLanes, hamilton, child_position...) are body/joint_lanes.h's,
// shared with the solve's kernels. The loads and stores below are this file's own, with intrinsics and
// each width's target attribute: they measure faster here than the solve's generic ones.

// --- SSE2: 4 frames -------------------------------------------------------------------------
// `stride` is the distance in floats from one frame's element to the next frame's same joint.

inline void load_quats(const float* src, std::size_t stride, QuatLanes<F4>& q) {
  __m128 r0 = _mm_loadu_ps(src), r1 = _mm_loadu_ps(src + stride);
  __m128 r2 = _mm_loadu_ps(src + 2 * stride), r3 = _mm_loadu_ps(src + 3 * stride);
  _MM_TRANSPOSE4_PS(r0, r1, r2, r3);
  q = {r0, r1, r2, r3};
}

inline void store_quats(float* dst, std::size_t stride, const QuatLanes<F4>& q) {
  __m128 r0 = q.x, r1 = q.y, r2 = q.z, r3 = q.w;
  _MM_TRANSPOSE4_PS(r0, r1, r2, r3);
  _mm_storeu_ps(dst, r0);
  _mm_storeu_ps(dst + stride, r1);
  _mm_storeu_ps(dst + 2 * stride, r2);
  _mm_storeu_ps(dst + 3 * stride, r3);
}

// A vec3 is 12 bytes. Storing one with a 16-byte store also writes the next vec3's x, which is
// fine when that one is stored afterwards (spill_ok): the next joint of the same frame, as joints
// are stored in order. A frame's last joint is stored as 8 + 4 bytes, since the next frame's
// first joint is already stored, and past the last frame lies the caller's memory.
inline void store_vec3(float* dst, __m128 v, bool spill_ok) {
  if (spill_ok) {
    _mm_storeu_ps(dst, v);
  } else {
    _mm_storel_pi(reinterpret_cast<__m64*>(dst), v);
    _mm_store_ss(dst + 2, _mm_movehl_ps(v, v));
  }
}

inline void store_positions(float* dst, std::size_t stride, const Vec3Lanes<F4>& p,
                            bool spill_ok) {
  __m128 r0 = p.x, r1 = p.y, r2 = p.z, r3 = _mm_setzero_ps();
  _MM_TRANSPOSE4_PS(r0, r1, r2, r3);
  store_vec3(dst, r0, spill_ok);
  store_vec3(dst + stride, r1, spill_ok);
  store_vec3(dst + 2 * stride, r2, spill_ok);
  store_vec3(dst + 3 * stride, r3, spill_ok);
}

// --- AVX2: 8 frames -------------------------------------------------------------------------
// Frame i of the block sits in lane i: register row k holds frame k in its low 128 bits and frame
// k + 4 in its high 128 bits, so the 4x4 transpose runs within each half (no lane crossing).

#define MICROCAP_AVX2 gnu::target("avx2,fma")

[[MICROCAP_AVX2]] inline void transpose_halves(__m256& r0, __m256& r1, __m256& r2, __m256& r3) {
  const __m256 t0 = _mm256_unpacklo_ps(r0, r1), t1 = _mm256_unpacklo_ps(r2, r3);
  const __m256 t2 = _mm256_unpackhi_ps(r0, r1), t3 = _mm256_unpackhi_ps(r2, r3);
  r0 = _mm256_shuffle_ps(t0, t1, _MM_SHUFFLE(1, 0, 1, 0));
  r1 = _mm256_shuffle_ps(t0, t1, _MM_SHUFFLE(3, 2, 3, 2));
  r2 = _mm256_shuffle_ps(t2, t3, _MM_SHUFFLE(1, 0, 1, 0));
  r3 = _mm256_shuffle_ps(t2, t3, _MM_SHUFFLE(3, 2, 3, 2));
}

[[MICROCAP_AVX2]] inline __m256 load_pair(const float* lo, const float* hi) {
  return _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(lo)), _mm_loadu_ps(hi), 1);
}

[[MICROCAP_AVX2]] inline void load_quats(const float* src, std::size_t stride, QuatLanes<F8>& q) {
  __m256 r0 = load_pair(src, src + 4 * stride), r1 = load_pair(src + stride, src + 5 * stride);
  __m256 r2 = load_pair(src + 2 * stride, src + 6 * stride);
  __m256 r3 = load_pair(src + 3 * stride, src + 7 * stride);
  transpose_halves(r0, r1, r2, r3);
  q = {r0, r1, r2, r3};
}

[[MICROCAP_AVX2]] inline void store_pair(float* lo, float* hi, __m256 v) {
  _mm_storeu_ps(lo, _mm256_castps256_ps128(v));
  _mm_storeu_ps(hi, _mm256_extractf128_ps(v, 1));
}

[[MICROCAP_AVX2]] inline void store_quats(float* dst, std::size_t stride,
                                          const QuatLanes<F8>& q) {
  __m256 r0 = q.x, r1 = q.y, r2 = q.z, r3 = q.w;
  transpose_halves(r0, r1, r2, r3);
  store_pair(dst, dst + 4 * stride, r0);
  store_pair(dst + stride, dst + 5 * stride, r1);
  store_pair(dst + 2 * stride, dst + 6 * stride, r2);
  store_pair(dst + 3 * stride, dst + 7 * stride, r3);
}

[[MICROCAP_AVX2]] inline void store_positions(float* dst, std::size_t stride,
                                              const Vec3Lanes<F8>& p, bool spill_ok) {
  __m256 r0 = p.x, r1 = p.y, r2 = p.z, r3 = _mm256_setzero_ps();
  transpose_halves(r0, r1, r2, r3);
  const __m256 rows[4] = {r0, r1, r2, r3};
  for (std::size_t k = 0; k < 4; ++k) {
    store_vec3(dst + k * stride, _mm256_castps256_ps128(rows[k]), spill_ok);
    store_vec3(dst + (k + 4) * stride, _mm256_extractf128_ps(rows[k], 1), spill_ok);
  }
}

#undef MICROCAP_AVX2

// The two kernels are one loop over different widths. Its loads and stores carry each width's
// target attribute, which a template without one could not inline had they to be always inlined;
// so they are plain inline functions, and each entry point flattens the whole loop into itself
// (`flatten` inlines every call in it, transitively), compiling it to its own instruction set.
//
// Prefetch: a block reads and writes N frames side by side, joint by joint, so each array is
// touched in N interleaved runs of 16 (or 12) bytes at a frame's stride. The hardware prefetchers
// do not follow that far enough ahead: once the batch is larger than the last-level cache every
// block waited on memory (65 536 LOA-1 frames ran at 55-65 % of the in-cache rate, while moving
// under half of what a copy moves; non-temporal stores, which spare the outputs' line reads, did
// not help). So each block of a large batch (kFkPrefetchBytes) prefetches the block
// kPrefetchBlocks ahead, its local rotations for reading and its output lines for writing,
// spread over its own joints.
constexpr std::size_t kPrefetchBlocks = 4;

template <class V, bool Prefetch>
inline std::size_t fk_blocks(const FkArrays& a, std::size_t first, std::size_t last) {
  constexpr std::size_t N = sizeof(V) / sizeof(float);
  const std::size_t joints = a.joints, q_stride = 4 * joints, p_stride = 3 * joints;
  JointLanes<V> world[kFkSimdMaxJoints];  // the block's results so far, parents before children
  std::size_t f = first;
  for (; f + N <= last; f += N) {
    const float* local = reinterpret_cast<const float*>(a.local + f * joints);
    float* rot = reinterpret_cast<float*>(a.world_rotations + f * joints);
    float* pos = reinterpret_cast<float*>(a.world_positions + f * joints);
    const RootTranslations<V> t(a.root_translations, f);
    // Joint j of this block prefetches the j-th N * 16 (rotations) and N * 12 (positions) bytes
    // of the block ahead, which has as many joints; within the arrays only.
    const bool ahead = Prefetch && f + (kPrefetchBlocks + 1) * N <= last;
    const char* local_ahead = reinterpret_cast<const char*>(local + kPrefetchBlocks * N * q_stride);
    const char* rot_ahead = reinterpret_cast<const char*>(rot + kPrefetchBlocks * N * q_stride);
    const char* pos_ahead = reinterpret_cast<const char*>(pos + kPrefetchBlocks * N * p_stride);
    for (std::size_t j = 0; j < joints; ++j) {
      if (ahead) {
        for (std::size_t b = 0; b < N * 16; b += 64) {
          __builtin_prefetch(local_ahead + j * N * 16 + b, 0, 3);
          __builtin_prefetch(rot_ahead + j * N * 16 + b, 1, 3);
        }
        for (std::size_t b = 0; b < N * 12; b += 64) __builtin_prefetch(pos_ahead + j * N * 12 + b, 1, 3);
      }
      QuatLanes<V> l;
      load_quats(local + 4 * j, q_stride, l);
      JointLanes<V>& w = world[j];
      if (j == 0) {
        w = {l, t.root_position(a.offsets[0])};
      } else {
        const JointLanes<V>& parent = world[std::size_t(a.parents[j])];
        w = {hamilton(parent.rotation, l), child_position(parent, a.offsets[j])};
      }
      store_quats(rot + 4 * j, q_stride, w.rotation);
      store_positions(pos + 3 * j, p_stride, w.position, j + 1 < joints);
    }
  }
  return f;
}

}  // namespace

[[gnu::flatten]] std::size_t fk_blocks_sse2(const FkArrays& a, std::size_t first,
                                            std::size_t last, bool prefetch) {
  return prefetch ? fk_blocks<F4, true>(a, first, last) : fk_blocks<F4, false>(a, first, last);
}

[[gnu::target("avx2,fma"), gnu::flatten]] std::size_t fk_blocks_avx2(const FkArrays& a,
                                                                     std::size_t first,
                                                                     std::size_t last,
                                                                     bool prefetch) {
  return prefetch ? fk_blocks<F8, true>(a, first, last) : fk_blocks<F8, false>(a, first, last);
}

}  // namespace microcap::detail

#endif  // MICROCAP_SIMD
