// SPDX-License-Identifier: GPL-3.0-or-later
// SolveJob on blocks of frames, one frame per SIMD lane: 4 frames with SSE2, 8 with AVX2+FMA.
// The joint loop stays the scalar one (parents before children); only the frames run side by
// side. Readings and outputs are frame-major AoS, so each joint's quaternions for the block's
// frames are loaded and transposed into x, y, z, w registers and transposed back on the way out,
// as the forward kinematics kernels do (kinematics_simd.cpp).
//
// Everything a lane decides (valid reading or not, clamped or not, which twist limit) is computed
// for all lanes and blended by mask, so the data do not steer branches. Two cases leave the
// lanes: they are finished afterwards, in frame order, by the scalar path's own arithmetic
// (solve_local() in solve.cpp), so they mean exactly what they mean there:
// - a missing reading: the joint holds the local rotation of the frame before, which for lane i
//   is lane i - 1's result of this very joint (or, for lane 0, the frame before the block). That
//   is the only dependency between frames, and it only exists where a reading is missing. The
//   valid lanes of the joint do not depend on it, so the joint's lanes are computed first and the
//   missing ones then resolved in lane order; each finds its predecessor final. Only after that
//   do the children (which read this joint's segment orientation) and the outputs see the lanes.
// - restrict_fast()'s exact fallback for a swing near a half turn (twist norm below 1e-4).
//
// Unlike the forward kinematics kernels, the block loop is one template for both widths: it is
// written with GCC's generic vector operations and __builtin_shufflevector only (no intrinsics,
// which each carry their own target attribute and so could not be inlined into a template without
// one). Always inlined into the two entry points, it compiles to each one's instruction set.
// The lane types and the math both kinds of kernel do (hamilton, child_position, the root's
// position) are in body/joint_lanes.h, the lanes' helpers (splat, load, by_halves) in
// simd/lanes.h.
#include "solve/solve_simd.h"

#if MICROCAP_SIMD

#include <cstdint>
#include <cstring>

#include "body/joint_lanes.h"

namespace microcap::detail {
namespace {

// GCC notes that 32-byte vectors change the ABI of functions compiled without AVX. Every
// function taking or returning them here is always inlined into a kernel of the right width, so
// no such call exists. GCC reports it at the end of the translation unit, after any pop, so the
// note stays off for the rest of this file.
#pragma GCC diagnostic ignored "-Wpsabi"

typedef std::int32_t I4 __attribute__((vector_size(16)));
typedef std::int32_t I8 __attribute__((vector_size(32)));

template <class V>
struct Width;
template <>
struct Width<F4> {
  using Mask = I4;
  static constexpr std::size_t lanes = 4;
};
template <>
struct Width<F8> {
  using Mask = I8;
  static constexpr std::size_t lanes = 8;
};
template <class V>
using MaskOf = typename Width<V>::Mask;

// splat(float), load and by_halves are simd/lanes.h's.
template <class M>
[[MICROCAP_LANES]] inline M splat_mask(std::int32_t c) {
  return M{} + c;
}

// Square roots: SSE's sqrtps (part of x86-64); the 8-lane one as two halves, which the AVX2
// kernel compiles to two VEX sqrtps (the same work per lane as one 256-bit sqrt on the cores
// this targets) without a target-specific builtin.
[[MICROCAP_LANES]] inline F4 vsqrt(F4 v) { return __builtin_ia32_sqrtps(v); }
[[MICROCAP_LANES]] inline F8 vsqrt(const F8& v) { return by_halves<vsqrt>(v); }

// One bit per lane, lane 0 lowest.
[[MICROCAP_LANES]] inline int bits(I4 m) { return __builtin_ia32_movmskps(F4(m)); }
[[MICROCAP_LANES]] inline int bits(const I8& m) {
  const I4 lo = __builtin_shufflevector(m, m, 0, 1, 2, 3);
  const I4 hi = __builtin_shufflevector(m, m, 4, 5, 6, 7);
  return __builtin_ia32_movmskps(F4(lo)) | __builtin_ia32_movmskps(F4(hi)) << 4;
}

template <class V>
[[MICROCAP_LANES]] inline V vabs(const V& v) {
  using M = MaskOf<V>;
  return V(M(v) & 0x7fffffff);
}

template <class V>
[[MICROCAP_LANES]] inline V vmax(const V& a, const V& b) {  // std::max(a, b)
  return a < b ? b : a;
}

template <class V>
[[MICROCAP_LANES]] inline V vclamp(const V& v, float lo, float hi) {  // std::clamp(v, lo, hi)
  const V l = splat<V>(lo), h = splat<V>(hi);
  return v < l ? l : (h < v ? h : v);
}

using detail::splat;  // the float one, which this quaternion one would hide
template <class V>
[[MICROCAP_LANES]] inline QuatLanes<V> splat(const Quat& q) {
  return {splat<V>(q.x), splat<V>(q.y), splat<V>(q.z), splat<V>(q.w)};
}

template <class V, class M>
[[MICROCAP_LANES]] inline QuatLanes<V> select(const M& m, const QuatLanes<V>& a,
                                             const QuatLanes<V>& b) {
  return {m ? a.x : b.x, m ? a.y : b.y, m ? a.z : b.z, m ? a.w : b.w};
}

// conjugate(a) * b, per lane.
template <class V>
[[MICROCAP_LANES]] inline QuatLanes<V> conj_hamilton(const QuatLanes<V>& a, const QuatLanes<V>& b) {
  return hamilton(QuatLanes<V>{-a.x, -a.y, -a.z, a.w}, b);
}

// glm::normalize for the unit-ish quaternions of the solve (never zero: products of unit ones).
template <class V>
[[MICROCAP_LANES]] inline QuatLanes<V> normalized(const QuatLanes<V>& q) {
  const V inv = 1.0f / vsqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
  return {q.x * inv, q.y * inv, q.z * inv, q.w * inv};
}

// atan2_positive() of solve.cpp per lane: y, x >= 0, not both 0.
template <class V>
[[MICROCAP_LANES]] inline V atan2_positive(const V& y, const V& x) {
  using M = MaskOf<V>;
  const M swap = y > x;
  const V num = swap ? x : y, den = swap ? y : x;
  const V t = num / (den > 0.0f ? den : splat<V>(1.0f));  // [0, 1]
  const M shift = t > kSolveTanEighthPi;
  const V u = shift ? (t - 1.0f) / (t + 1.0f) : t;
  V a = atan_series(u);
  a = shift ? a + kSolveQuarterPi : a;
  return swap ? kSolveHalfPi - a : a;
}

// sincos_0_pi() of solve.cpp per lane: x in [0, pi].
template <class V>
[[MICROCAP_LANES]] inline void sincos_0_pi(const V& x, V& s, V& c) {
  using M = MaskOf<V>;
  const M shift = x > kSolveHalfPi;
  const V r = shift ? x - kSolveHalfPi : x;
  V sr, cr;
  sincos_series(r, sr, cr);
  s = shift ? cr : sr;
  c = shift ? -sr : cr;
}

// restrict_fast() of solve.cpp per lane, for a joint that has limits: `local` is replaced by its
// allowed part and `removed` receives the angle taken away. The clamped result is computed for
// every lane and blended with the unchanged input by mask. Returns the lanes that need the exact
// fallback (a swing within 1e-4 of a half turn); their results are meaningless here.
template <class V>
[[MICROCAP_LANES]] inline MaskOf<V> restrict_lanes(QuatLanes<V>& local, const JointLimits& l,
                                                   V& removed) {
  using M = MaskOf<V>;
  const V one = splat<V>(1.0f), zero{};
  QuatLanes<V> q = hamilton(hamilton(splat<V>(l.frame_conj), local), splat<V>(l.frame));
  const M flip = q.w < 0.0f;
  q = {flip ? -q.x : q.x, flip ? -q.y : q.y, flip ? -q.z : q.z, flip ? -q.w : q.w};
  // q = swing * twist, twist = (w, x, 0, 0) / tn about X, swing = q * twist* = (tn, 0, sy, sz).
  const V tn_raw = vsqrt(q.w * q.w + q.x * q.x);
  const M fallback = tn_raw < 1e-4f;
  const V tn = fallback ? one : tn_raw;  // keeps the fallback lanes finite
  const V inv = 1.0f / tn;
  V tw = q.w * inv, tx = q.x * inv;
  const V sy = (q.y * q.w - q.z * q.x) * inv;
  const V sz = (q.z * q.w + q.y * q.x) * inv;
  const V s = vsqrt(sy * sy + sz * sz);
  // The swing's rotation vector: axis (0, sy, sz) / s times its angle 2 atan2(s, tn).
  const M wide = s > 1e-7f;
  const V scale = wide ? 2.0f * atan2_positive(s, tn) / (wide ? s : one) : 2.0f / tn;
  const V ry = sy * scale, rz = sz * scale;
  const V ratio = tx / tw;  // tan(twist / 2)
  const M below = ratio < l.twist_lo;
  const M above = ~below & (ratio > l.twist_hi);
  tw = below ? splat<V>(l.twist_lo_w) : (above ? splat<V>(l.twist_hi_w) : tw);
  tx = below ? splat<V>(l.twist_lo_x) : (above ? splat<V>(l.twist_hi_x) : tx);
  const V cy = vclamp(ry, l.swing_y.min, l.swing_y.max);
  const V cz = vclamp(rz, l.swing_z.min, l.swing_z.max);
  const M unchanged = ~(below | above) & (cy == ry) & (cz == rz);
  if (bits(unchanged) == (1 << Width<V>::lanes) - 1) {  // all within the limits: nothing to blend
    removed = zero;
    return fallback;
  }
  // Back from the clamped rotation vector to a swing quaternion.
  const V angle = vsqrt(cy * cy + cz * cz);
  const M turned = angle > 1e-7f;
  V sh, ch;
  sincos_0_pi(0.5f * angle, sh, ch);
  const V k = turned ? sh / (turned ? angle : one) : zero;
  const V sw = turned ? ch : one, swy = cy * k, swz = cz * k;
  // allowed = swing' * twist'
  const QuatLanes<V> allowed{sw * tx, swy * tw + swz * tx, swz * tw - swy * tx, sw * tw};
  // The angle taken away: 2 atan2(|v|, |w|) of q* allowed.
  const QuatLanes<V> diff = conj_hamilton(q, allowed);
  const V v = vsqrt(diff.x * diff.x + diff.y * diff.y + diff.z * diff.z);
  const V w = vabs(diff.w);
  const V angle_removed = v + w > 0.0f ? 2.0f * atan2_positive(v, w) : zero;
  const QuatLanes<V> out = hamilton(hamilton(splat<V>(l.frame), allowed), splat<V>(l.frame_conj));
  local = select(unchanged, local, out);
  removed = unchanged ? zero : angle_removed;
  return fallback;
}

// --- The redistribution (share_with_parent() and residual_of() of solve.cpp, per lane) ---------

template <class V>
[[MICROCAP_LANES]] inline Vec3Lanes<V> rotate_lanes(const QuatLanes<V>& q, const Vec3& v) {
  // microcap::rotate: v + w t + u x t, t = 2 u x v.
  const V tx = 2.0f * (q.y * v.z - q.z * v.y);
  const V ty = 2.0f * (q.z * v.x - q.x * v.z);
  const V tz = 2.0f * (q.x * v.y - q.y * v.x);
  return {v.x + q.w * tx + (q.y * tz - q.z * ty), v.y + q.w * ty + (q.z * tx - q.x * tz),
          v.z + q.w * tz + (q.x * ty - q.y * tx)};
}

template <class V>
[[MICROCAP_LANES]] inline V length_lanes(const V& x, const V& y, const V& z) {
  return vsqrt(x * x + y * y + z * z);
}

// The angle between the segment the sensor gave (`target`) and the one solved.
template <class V>
[[MICROCAP_LANES]] inline V residual_lanes(const SolvePlan& plan, std::size_t j,
                                          const QuatLanes<V>& target, const QuatLanes<V>& world_j) {
  const V zero{};
  if (plan.limits[j].free) return zero;
  V a, c;
  if (plan.share.whole_orientation[j]) {
    const QuatLanes<V> diff = conj_hamilton(target, world_j);
    a = length_lanes(diff.x, diff.y, diff.z), c = vabs(diff.w);
  } else {
    const Vec3Lanes<V> d = rotate_lanes(world_j, plan.share.bone_axis[j]);
    const Vec3Lanes<V> t = rotate_lanes(target, plan.share.bone_axis[j]);
    a = length_lanes(d.x - t.x, d.y - t.y, d.z - t.z);
    c = length_lanes(d.x + t.x, d.y + t.y, d.z + t.z);
  }
  return a + c > 0.0f ? 2.0f * atan2_positive(a, c) : zero;
}

// What joint j's box forbids, handed to the twist of g = share_parent[j] in the `active` lanes;
// the lanes whose restriction needs the exact fallback on the way keep what they had, as in the
// scalar path. `locals`, `world` and `raw` are the block's joints.
template <class V>
[[MICROCAP_LANES]] inline void share_lanes(const SolvePlan& plan, std::size_t j, MaskOf<V> active,
                                          QuatLanes<V>* locals, JointLanes<V>* world,
                                          const QuatLanes<V>* raw, QuatLanes<V>& local_j) {
  using M = MaskOf<V>;
  constexpr float damping2 = kShareDamping * kShareDamping;
  const std::size_t g = std::size_t(plan.share.share_parent[j]);
  const std::int16_t via = plan.share.share_via[j];
  const JointLimits& lg = plan.limits[g];
  const QuatLanes<V> q = hamilton(hamilton(splat<V>(lg.frame_conj), locals[g]), splat<V>(lg.frame));
  const M flip = q.w < 0.0f;
  const V qx = flip ? -q.x : q.x, qw = flip ? -q.w : q.w;
  active &= ~(qw * qw + qx * qx < 1e-8f);
  const V magnitude = 2.0f * atan2_positive(vabs(qx), qw);
  const V twist = qx < 0.0f ? -magnitude : magnitude;
  const DofRange& range = plan.dofs[g].axes[0];
  const V lo = vmax(range.min - twist, splat<V>(-kSolvePi));
  const V hi_raw = range.max - twist, pi = splat<V>(kSolvePi);
  const V hi = pi < hi_raw ? pi : hi_raw;
  const Vec3 bg = plan.share.bone_axis[g], bj = plan.share.bone_axis[j];
  const QuatLanes<V> world_g = world[g].rotation;
  const Vec3Lanes<V> dg = rotate_lanes(world_g, bg), want = rotate_lanes(raw[j], bj);
  const Vec3 bm = via >= 0 ? plan.share.bone_axis[via] : Vec3(0.0f);
  const Vec3Lanes<V> want_m = via >= 0 ? rotate_lanes(world[via].rotation, bm) : Vec3Lanes<V>{};
  const bool whole = plan.share.whole_orientation[j];
  V alpha{};
  QuatLanes<V> wg = world_g, wp = via >= 0 ? world[via].rotation : world_g, lj = local_j;
  QuatLanes<V> turn = splat<V>(Quat(1.0f, 0.0f, 0.0f, 0.0f));
  QuatLanes<V> wj = hamilton(wp, lj);
  M bad{};
  for (int step = 0; step < kShareSteps; ++step) {
    const Vec3Lanes<V> d = rotate_lanes(wj, bj);
    const V jx = dg.y * d.z - dg.z * d.y, jy = dg.z * d.x - dg.x * d.z, jz = dg.x * d.y - dg.y * d.x;
    V num = jx * (want.x - d.x) + jy * (want.y - d.y) + jz * (want.z - d.z) - damping2 * alpha;
    V den = jx * jx + jy * jy + jz * jz + damping2;
    if (whole) {
      const QuatLanes<V> r = hamilton(raw[j], QuatLanes<V>{-wj.x, -wj.y, -wj.z, wj.w});
      const V dot = dg.x * r.x + dg.y * r.y + dg.z * r.z;
      num += 2.0f * (r.w < 0.0f ? -dot : dot);
      den += 1.0f;
    }
    if (via >= 0) {
      const Vec3Lanes<V> dm = rotate_lanes(wp, bm);
      const V mx = dg.y * dm.z - dg.z * dm.y, my = dg.z * dm.x - dg.x * dm.z;
      const V mz = dg.x * dm.y - dg.y * dm.x;
      num += kShareKeep * (mx * (want_m.x - dm.x) + my * (want_m.y - dm.y) + mz * (want_m.z - dm.z));
      den += kShareKeep * (mx * mx + my * my + mz * mz);
    }
    const V next = alpha + num / den;
    alpha = next < lo ? lo : (hi < next ? hi : next);
    V sh, ch;
    sincos_series(0.5f * alpha, sh, ch);
    turn = {bg.x * sh, bg.y * sh, bg.z * sh, ch};
    wg = hamilton(world_g, turn);
    wp = via >= 0 ? hamilton(wg, locals[via]) : wg;
    lj = normalized(conj_hamilton(wp, raw[j]));
    V removed;
    bad |= restrict_lanes(lj, plan.limits[j], removed);
    wj = hamilton(wp, lj);
  }
  const M use = active & ~bad;
  locals[g] = select(use, hamilton(locals[g], turn), locals[g]);
  world[g].rotation = select(use, wg, world_g);
  if (via >= 0) world[via].rotation = select(use, wp, world[via].rotation);
  local_j = select(use, lj, local_j);
}

// --- Loads and stores -----------------------------------------------------------------------
// `stride` is the distance in floats from one frame's element to the next frame's same element.
// Frame i of the block sits in lane i. For 8 lanes, register row k holds frame k in its low half
// and frame k + 4 in its high half, so the 4x4 transposes run within each half.

[[MICROCAP_LANES]] inline void transpose(F4& r0, F4& r1, F4& r2, F4& r3) {
  const F4 t0 = __builtin_shufflevector(r0, r1, 0, 4, 1, 5);
  const F4 t1 = __builtin_shufflevector(r2, r3, 0, 4, 1, 5);
  const F4 t2 = __builtin_shufflevector(r0, r1, 2, 6, 3, 7);
  const F4 t3 = __builtin_shufflevector(r2, r3, 2, 6, 3, 7);
  r0 = __builtin_shufflevector(t0, t1, 0, 1, 4, 5);
  r1 = __builtin_shufflevector(t0, t1, 2, 3, 6, 7);
  r2 = __builtin_shufflevector(t2, t3, 0, 1, 4, 5);
  r3 = __builtin_shufflevector(t2, t3, 2, 3, 6, 7);
}

[[MICROCAP_LANES]] inline void transpose(F8& r0, F8& r1, F8& r2, F8& r3) {
  const F8 t0 = __builtin_shufflevector(r0, r1, 0, 8, 1, 9, 4, 12, 5, 13);
  const F8 t1 = __builtin_shufflevector(r2, r3, 0, 8, 1, 9, 4, 12, 5, 13);
  const F8 t2 = __builtin_shufflevector(r0, r1, 2, 10, 3, 11, 6, 14, 7, 15);
  const F8 t3 = __builtin_shufflevector(r2, r3, 2, 10, 3, 11, 6, 14, 7, 15);
  r0 = __builtin_shufflevector(t0, t1, 0, 1, 8, 9, 4, 5, 12, 13);
  r1 = __builtin_shufflevector(t0, t1, 2, 3, 10, 11, 6, 7, 14, 15);
  r2 = __builtin_shufflevector(t2, t3, 0, 1, 8, 9, 4, 5, 12, 13);
  r3 = __builtin_shufflevector(t2, t3, 2, 3, 10, 11, 6, 7, 14, 15);
}

[[MICROCAP_LANES]] inline void load_row(const float* src, std::size_t stride, std::size_t k,
                                        F4& r) {
  r = load<F4>(src + k * stride);
}
[[MICROCAP_LANES]] inline void load_row(const float* src, std::size_t stride, std::size_t k,
                                        F8& r) {
  r = __builtin_shufflevector(load<F4>(src + k * stride), load<F4>(src + (k + 4) * stride), 0, 1,
                              2, 3, 4, 5, 6, 7);
}

template <class V>
[[MICROCAP_LANES]] inline QuatLanes<V> load_quats(const float* src, std::size_t stride) {
  V r0, r1, r2, r3;
  load_row(src, stride, 0, r0);
  load_row(src, stride, 1, r1);
  load_row(src, stride, 2, r2);
  load_row(src, stride, 3, r3);
  transpose(r0, r1, r2, r3);
  return {r0, r1, r2, r3};
}

// A row's 4 floats, or only the first 3 (a vec3 whose next float belongs to someone else).
[[MICROCAP_LANES]] inline void store4(float* dst, F4 v, bool all4) {
  std::memcpy(dst, &v, all4 ? 16 : 12);
}

[[MICROCAP_LANES]] inline void store_row(float* dst, std::size_t stride, std::size_t k, F4 r,
                                         bool all4) {
  store4(dst + k * stride, r, all4);
}
[[MICROCAP_LANES]] inline void store_row(float* dst, std::size_t stride, std::size_t k,
                                         const F8& r, bool all4) {
  store4(dst + k * stride, __builtin_shufflevector(r, r, 0, 1, 2, 3), all4);
  store4(dst + (k + 4) * stride, __builtin_shufflevector(r, r, 4, 5, 6, 7), all4);
}

template <class V>
[[MICROCAP_LANES]] inline void store_quats(float* dst, std::size_t stride, const QuatLanes<V>& q) {
  V r0 = q.x, r1 = q.y, r2 = q.z, r3 = q.w;
  transpose(r0, r1, r2, r3);
  store_row(dst, stride, 0, r0, true);
  store_row(dst, stride, 1, r1, true);
  store_row(dst, stride, 2, r2, true);
  store_row(dst, stride, 3, r3, true);
}

// A vec3 is 12 bytes. Storing one with 16 bytes also writes the next vec3's x, which is fine when
// that one is stored afterwards (spill_ok): the next joint of the same frame, as joints are stored
// in order. A frame's last joint is stored as 12 bytes: the next frame's first joint is already
// stored, and past the last frame lies the caller's memory.
template <class V>
[[MICROCAP_LANES]] inline void store_positions(float* dst, std::size_t stride,
                                               const Vec3Lanes<V>& p, bool spill_ok) {
  V r0 = p.x, r1 = p.y, r2 = p.z, r3{};
  transpose(r0, r1, r2, r3);
  store_row(dst, stride, 0, r0, spill_ok);
  store_row(dst, stride, 1, r1, spill_ok);
  store_row(dst, stride, 2, r2, spill_ok);
  store_row(dst, stride, 3, r3, spill_ok);
}

// --- The lanes finished by the scalar path --------------------------------------------------

// A joint's quaternions for one block, one array per component, so the scalar code can read and
// write single lanes.
struct LaneQuats {
  alignas(32) float x[8], y[8], z[8], w[8];
  Quat get(std::size_t i) const { return Quat(w[i], x[i], y[i], z[i]); }
  void set(std::size_t i, const Quat& q) { x[i] = q.x, y[i] = q.y, z[i] = q.z, w[i] = q.w; }
};

template <class V>
[[MICROCAP_LANES]] inline void spill(const QuatLanes<V>& q, LaneQuats& out) {
  std::memcpy(out.x, &q.x, sizeof(V));
  std::memcpy(out.y, &q.y, sizeof(V));
  std::memcpy(out.z, &q.z, sizeof(V));
  std::memcpy(out.w, &q.w, sizeof(V));
}
template <class V>
[[MICROCAP_LANES]] inline void unspill(const LaneQuats& in, QuatLanes<V>& q) {
  std::memcpy(&q.x, in.x, sizeof(V));
  std::memcpy(&q.y, in.y, sizeof(V));
  std::memcpy(&q.z, in.z, sizeof(V));
  std::memcpy(&q.w, in.w, sizeof(V));
}

// Joint j of the block at `first`: the lanes in `redo` are solved again by solve_local(), in
// frame order; those in `missing` first take their segment orientation as the scalar path does
// for a missing reading: the parent's times the previous frame's local rotation of the joint
// (for the root, that local rotation itself). The previous frame is lane i - 1, already final
// when lane i comes, or for lane 0 the frame before the block. Rare (gaps, near-half-turn swings),
// so kept out of the kernels' code and compiled once.
[[gnu::noinline, gnu::cold]] void finish_lanes(const SolvePlan& plan, std::size_t first,
                                               std::size_t j, std::size_t lanes, int missing,
                                               int redo, const LaneQuats& parent, LaneQuats& raw,
                                               LaneQuats& local, float* removed) {
  for (std::size_t i = 0; i < lanes; ++i) {
    if (!((redo >> i) & 1)) continue;
    const Quat raw_parent = parent.get(i);
    Quat r = raw.get(i);
    if ((missing >> i) & 1) {
      const Quat previous = i > 0 ? local.get(i - 1) : plan.previous_local(first, j);
      r = j == 0 ? previous : raw_parent * previous;
      raw.set(i, r);
    }
    local.set(i, solve_local(plan, j, raw_parent, r, &removed[i]));
  }
}

// Which lanes hold a valid reading (is_valid_reading). A lane whose distance from unit length is
// within 1e-5 of the 1e-3 threshold may round the other way here (FMA) than in the scalar test,
// so the scalar test decides it: the same readings count as gaps on every path.
template <class V>
[[MICROCAP_LANES]] inline MaskOf<V> valid_readings(const QuatLanes<V>& q, const Quat* first,
                                                   std::size_t sensors) {
  using M = MaskOf<V>;
  const V d = vabs(vsqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z) - 1.0f);  // NaN: invalid
  M valid = d < 1e-3f;
  const int near = bits(M(vabs(d - 1e-3f) < 1e-5f));
  if (near) {
    for (std::size_t i = 0; i < Width<V>::lanes; ++i) {
      if ((near >> i) & 1) valid[i] = is_valid_reading(first[i * sensors]) ? -1 : 0;
    }
  }
  return valid;
}

// Whether a sensor of a joint that takes a child's share misses a reading in the block's
// `lanes` frames (SolvePlan::sharing_sensors).
[[gnu::always_inline]] inline bool has_sharing_gap(const SolvePlan& plan, const Quat* readings,
                                                   std::size_t lanes) {
  for (std::size_t k = 0; k < plan.sharing_sensor_count; ++k) {
    const std::size_t s = std::size_t(plan.sharing_sensors[k]);
    for (std::size_t i = 0; i < lanes; ++i) {
      if (!is_valid_reading(readings[i * plan.sensors + s])) return true;
    }
  }
  return false;
}

// The block loop, for both widths. See the top of the file.
template <class V>
[[MICROCAP_LANES]] inline std::size_t solve_blocks(const SolvePlan& plan, std::size_t first,
                                                  std::size_t last) {
  using M = MaskOf<V>;
  constexpr std::size_t N = Width<V>::lanes;
  const SolveJob& job = plan.job;
  const std::size_t joints = plan.joints, sensors = plan.sensors;
  const std::size_t r_stride = 4 * sensors, q_stride = 4 * joints, p_stride = 3 * joints;
  const QuatLanes<V> hw = splat<V>(job.world_to_hanim), identity = splat<V>(Quat(1, 0, 0, 0));
  const V limit = splat<V>(job.limit_report_angle);
  const M all = splat_mask<M>(-1);
  // The block's segment orientations (before restriction) and world poses so far.
  QuatLanes<V> raw[kSolveSimdMaxJoints], locals[kSolveSimdMaxJoints];
  JointLanes<V> world[kSolveSimdMaxJoints];
  std::size_t f = first;
  for (; f + N <= last; f += N) {
    const Quat* readings = job.readings.data() + f * sensors;
    float* local_out = reinterpret_cast<float*>(job.local_rotations.data() + f * joints);
    float* rot_out = reinterpret_cast<float*>(job.world_rotations.data() + f * joints);
    float* pos_out = reinterpret_cast<float*>(job.world_positions.data() + f * joints);
    if (has_sharing_gap(plan, readings, N)) {
      solve_frames(plan, f, f + N);
      continue;
    }
    M flags{};
    V worst{};
    for (std::size_t j = 0; j < joints; ++j) {
      const std::int16_t s = plan.sensor[j];
      const std::size_t p = j == 0 ? 0 : std::size_t(plan.parents[j]);
      // What joint j turns against: its parent's sensor orientation (clip), or its parent as
      // solved (redistribute). The root has none (raw[0] is not set yet).
      const QuatLanes<V> base =
          j == 0 ? identity : (plan.redistribute ? world[p].rotation : raw[p]);
      QuatLanes<V> r;
      M missing;
      if (s >= 0) {
        const QuatLanes<V> q =
            load_quats<V>(reinterpret_cast<const float*>(readings + s), r_stride);
        missing = ~valid_readings(q, readings + s, sensors);
        r = hamilton(hamilton(hw, q), splat<V>(job.mountings[std::size_t(s)]));
        // Lanes without a reading are finished below; until then they stay finite.
        r = select(missing, base, r);
      } else if (j == 0) {
        missing = all;  // nothing gives the root's orientation: it holds, in every lane
        r = identity;
      } else {
        missing = M{};
        r = base;  // no sensor on this segment: it follows its parent
      }
      QuatLanes<V> local;
      V removed{};
      M redo = missing;
      if (j == 0) {
        local = normalized(r);
      } else {
        local = normalized(conj_hamilton(base, r));
        const JointLimits& l = plan.limits[j];
        if (!l.free) redo |= restrict_lanes(local, l, removed);
      }
      if (const int redo_bits = bits(redo)) {
        LaneQuats lp, lr, ll;
        alignas(32) float lrem[N];
        spill(base, lp);
        spill(r, lr);
        spill(local, ll);
        std::memcpy(lrem, &removed, sizeof(V));
        finish_lanes(plan, f, j, N, bits(missing), redo_bits, lp, lr, ll, lrem);
        unspill(lr, r);
        unspill(ll, local);
        std::memcpy(&removed, lrem, sizeof(V));
      }
      if (plan.redistribute && j > 0) {
        const std::int16_t sp = plan.share.share_parent[j];
        if (sp >= 0 && s >= 0) {
          const M active = ~redo & (removed > 0.0f);
          if (bits(active)) {
            raw[j] = r;  // the target, which share_lanes reads with the one of the joint between
            share_lanes(plan, j, active, locals, world, raw, local);
            store_quats(local_out + 4 * sp, q_stride, locals[sp]);
            store_quats(rot_out + 4 * sp, q_stride, world[sp].rotation);
            if (const std::int16_t via = plan.share.share_via[j]; via >= 0) {
              store_quats(rot_out + 4 * via, q_stride, world[via].rotation);
            }
          }
        }
        removed = residual_lanes(plan, j, r, hamilton(world[p].rotation, local));
      }
      raw[j] = r;
      locals[j] = local;
      const std::uint32_t missing_flags =
          j == 0 ? kSolveNoRoot | (s >= 0 ? kSolveSensorMissing : 0u) : kSolveSensorMissing;
      flags |= missing & splat_mask<M>(std::int32_t(missing_flags));
      worst = vmax(worst, removed);

      JointLanes<V>& w = world[j];
      if (j == 0) {
        const RootTranslations<V> t(
            job.root_translations.empty() ? nullptr : job.root_translations.data(), f);
        w = {local, t.root_position(plan.root_rest)};
      } else {
        const JointLanes<V>& parent = world[p];
        w = {hamilton(parent.rotation, local), child_position(parent, plan.offsets[j])};
      }
      store_quats(local_out + 4 * j, q_stride, local);
      store_quats(rot_out + 4 * j, q_stride, w.rotation);
      store_positions(pos_out + 3 * j, p_stride, w.position, j + 1 < joints);
      if (!job.removed_angles.empty()) {
        alignas(32) float lrem[N];
        std::memcpy(lrem, &removed, sizeof(V));
        for (std::size_t i = 0; i < N; ++i) job.removed_angles[(f + i) * joints + j] = lrem[i];
      }
    }
    flags |= (worst > limit) & splat_mask<M>(std::int32_t(kSolveLimited));
    if (!job.frame_flags.empty()) {
      alignas(32) std::int32_t lflags[N];
      std::memcpy(lflags, &flags, sizeof(M));
      for (std::size_t i = 0; i < N; ++i) job.frame_flags[f + i] = std::uint32_t(lflags[i]);
    }
  }
  return f;
}

#undef MICROCAP_LANES

}  // namespace

std::size_t solve_blocks_sse2(const SolvePlan& plan, std::size_t first, std::size_t last) {
  return solve_blocks<F4>(plan, first, last);
}

[[gnu::target("avx2,fma")]] std::size_t solve_blocks_avx2(const SolvePlan& plan,
                                                         std::size_t first, std::size_t last) {
  return solve_blocks<F8>(plan, first, last);
}

}  // namespace microcap::detail

#endif  // MICROCAP_SIMD
