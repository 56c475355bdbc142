// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/solve/solve.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>
#include <vector>

#include "microcap/body/dynamics.h"
#include "microcap/simd/fp_env.h"
#include "solve/solve_simd.h"

namespace microcap {
namespace {

constexpr Quat kIdentity(1.0f, 0.0f, 0.0f, 0.0f);

bool fail(std::string* why, std::string message) {
  if (why) *why = std::move(message);
  return false;
}

// The message for a field of the wrong size, where `what` names its elements ("quaternions"...).
[[gnu::cold]] bool wrong_size(const char* job, const char* field, std::size_t expected,
                              std::size_t got, const char* what, std::string* why) {
  return fail(why, std::string(job) + ": " + field + ": expected " + std::to_string(expected) +
                       " " + what + ", got " + std::to_string(got));
}

// That `field` holds `expected` elements.
template <class T>
bool check_size(const char* job, const char* field, std::span<T> values, std::size_t expected,
                const char* what, std::string* why) {
  return values.size() == expected || wrong_size(job, field, expected, values.size(), what, why);
}

// The same for an optional field: empty, or `expected` elements.
template <class T>
bool check_size_or_none(const char* job, const char* field, std::span<T> values,
                        std::size_t expected, const char* what, std::string* why) {
  return values.empty() || check_size(job, field, values, expected, what, why);
}

bool is_unit(const Quat& q) { return is_finite(q) && std::abs(norm(q) - 1.0f) < 1e-3f; }

// That `field` holds a unit quaternion for each joint of the skeleton.
bool check_joint_rotations(const char* job, const char* field, const Skeleton& sk,
                           std::span<const Quat> rotations, const char* what, std::string* why) {
  if (!check_size(job, field, rotations, sk.joint_count(), what, why)) return false;
  for (std::size_t j = 0; j < rotations.size(); ++j) {
    if (!is_unit(rotations[j])) {
      return fail(why, std::string(job) + ": " + field + "['" + sk.names()[j] +
                           "'] is not a unit quaternion");
    }
  }
  return true;
}

// Checks the sensor-to-joint table shared by calibration and solve.
bool check_sensor_joints(const char* job, const Skeleton& sk, std::span<const JointIndex> joints,
                         std::string* why) {
  std::array<bool, kMaxJoints> taken{};
  for (std::size_t s = 0; s < joints.size(); ++s) {
    const JointIndex j = joints[s];
    if (j < 0 || std::size_t(j) >= sk.joint_count()) {
      return fail(why, std::string(job) + ": sensor " + std::to_string(s) + " is assigned to joint " +
                           std::to_string(j) + ", but the skeleton has " +
                           std::to_string(sk.joint_count()) + " joints");
    }
    if (taken[std::size_t(j)]) {
      return fail(why, std::string(job) + ": sensor " + std::to_string(s) + " is the second on '" +
                           sk.segments()[std::size_t(j)] + "' (joint '" +
                           sk.names()[std::size_t(j)] + "'); one sensor per segment");
    }
    taken[std::size_t(j)] = true;
  }
  return true;
}

// Joint -> sensor index (-1 for none), in a fixed-size table so Run() needs no heap.
struct SensorTable {
  std::array<std::int16_t, kMaxJoints> of_joint;
  SensorTable(std::size_t joints, std::span<const JointIndex> sensor_joints) {
    for (std::size_t j = 0; j < joints; ++j) of_joint[j] = -1;
    for (std::size_t s = 0; s < sensor_joints.size(); ++s) {
      of_joint[std::size_t(sensor_joints[s])] = std::int16_t(s);
    }
  }
};

}  // namespace

bool is_valid_reading(const Quat& q) { return is_unit(q); }

void pose_world_rotations(const Skeleton& skeleton, const SkeletonPose& pose, std::span<Quat> out) {
  const auto parents = skeleton.parents();
  for (std::size_t j = 0; j < skeleton.joint_count() && j < out.size(); ++j) {
    out[j] = parents[j] == kNoParent ? pose.local_rotations[j]
                                     : out[std::size_t(parents[j])] * pose.local_rotations[j];
  }
}

// ---------------------------------------------------------------------------------------------
// Calibration

bool CalibrateJob::Validate(std::string* why) const {
  constexpr const char* kJob = "CalibrateJob";
  if (!skeleton) return fail(why, "CalibrateJob: no skeleton");
  const std::size_t sensors = sensor_joints.size();
  if (!check_joint_rotations(kJob, "pose_world", *skeleton, pose_world, "quaternions", why)) {
    return false;
  }
  if (!is_unit(world_to_hanim)) return fail(why, "CalibrateJob: world_to_hanim is not a unit quaternion");
  if (!check_sensor_joints(kJob, *skeleton, sensor_joints, why)) return false;
  if (window_frames == 0) return fail(why, "CalibrateJob: the window has no frames");
  return check_size(kJob, "readings", readings, window_frames * sensors,
                    "quaternions (window frames x sensors)", why) &&
         check_size(kJob, "mountings", mountings, sensors, "quaternions", why) &&
         check_size(kJob, "stillness", stillness, sensors, "values", why) &&
         check_size_or_none(kJob, "samples_used", samples_used, sensors, "values or none", why);
}

bool CalibrateJob::Run(std::string* why) const {
  if (!Validate(why)) return false;
  const ScopedFlushDenormals flush;
  const std::size_t sensors = sensor_joints.size();
  for (std::size_t s = 0; s < sensors; ++s) {
    // Mean orientation: the normalised sum of the readings, each taken in the hemisphere of the
    // first, which is the exact mean to second order for the small spread of a held pose.
    Quat first(0, 0, 0, 0), sum(0, 0, 0, 0);
    std::uint32_t used = 0;
    for (std::size_t f = 0; f < window_frames; ++f) {
      const Quat& q = readings[f * sensors + s];
      if (!is_unit(q)) continue;
      if (used == 0) first = q;
      const Quat aligned = glm::dot(q, first) < 0.0f ? -q : q;
      sum = Quat(sum.w + aligned.w, sum.x + aligned.x, sum.y + aligned.y, sum.z + aligned.z);
      ++used;
    }
    if (!samples_used.empty()) samples_used[s] = used;
    if (used == 0) {
      mountings[s] = kIdentity;
      stillness[s] = std::numeric_limits<float>::quiet_NaN();
      continue;
    }
    const Quat mean = glm::normalize(sum);
    double spread = 0.0;
    for (std::size_t f = 0; f < window_frames; ++f) {
      const Quat& q = readings[f * sensors + s];
      if (!is_unit(q)) continue;
      const double a = angle_between(mean, glm::normalize(q));
      spread += a * a;
    }
    stillness[s] = float(std::sqrt(spread / used));
    const Quat segment = pose_world[std::size_t(sensor_joints[s])];
    mountings[s] = glm::normalize(conjugate(world_to_hanim * mean) * segment);
  }
  return true;
}

// ---------------------------------------------------------------------------------------------
// Solve

bool SolveJob::Validate(std::string* why) const {
  constexpr const char* kJob = "SolveJob";
  if (!skeleton) return fail(why, "SolveJob: no skeleton");
  const std::size_t joints = skeleton->joint_count(), sensors = sensor_joints.size();
  if (!is_unit(world_to_hanim)) return fail(why, "SolveJob: world_to_hanim is not a unit quaternion");
  if (!check_sensor_joints(kJob, *skeleton, sensor_joints, why)) return false;
  if (!check_size(kJob, "mountings", mountings, sensors, "quaternions", why)) return false;
  for (std::size_t s = 0; s < sensors; ++s) {
    if (!is_unit(mountings[s])) {
      return fail(why, std::string(kJob) + ": mountings[" + std::to_string(s) +
                           "] is not a unit quaternion");
    }
  }
  if (!(limit_report_angle >= 0.0f)) return fail(why, "SolveJob: limit_report_angle must be >= 0");
  const std::size_t n = frame_count * joints;
  if (!check_size(kJob, "readings", readings, frame_count * sensors,
                  "quaternions (frames x sensors)", why) ||
      !check_size_or_none(kJob, "root_translations", root_translations, frame_count,
                          "vectors or none", why)) {
    return false;
  }
  for (std::size_t f = 0; f < root_translations.size(); ++f) {
    const Vec3& t = root_translations[f];
    if (!std::isfinite(t.x) || !std::isfinite(t.y) || !std::isfinite(t.z)) {
      return fail(why, "SolveJob: root_translations[frame " + std::to_string(f) + "] is not finite");
    }
  }
  return check_size(kJob, "local_rotations", local_rotations, n, "quaternions", why) &&
         check_size(kJob, "world_rotations", world_rotations, n, "quaternions", why) &&
         check_size(kJob, "world_positions", world_positions, n, "vectors", why) &&
         check_size_or_none(kJob, "removed_angles", removed_angles, n, "values or none", why) &&
         check_size_or_none(kJob, "frame_flags", frame_flags, frame_count, "values or none", why) &&
         (hold.empty() ||
          check_joint_rotations(kJob, "hold", *skeleton, hold, "quaternions or none", why));
}

namespace {

using detail::JointLimits;

JointLimits limits_of(const Quat& frame, const JointDof& dof) {
  constexpr float kPi = 3.14159265358979f;
  JointLimits l;
  l.frame = frame;
  l.frame_conj = conjugate(frame);
  auto unlimited = [&](const DofRange& r) { return r.min <= -kPi + 1e-6f && r.max >= kPi - 1e-6f; };
  l.free = unlimited(dof.axes[0]) && unlimited(dof.axes[1]) && unlimited(dof.axes[2]);
  // A twist limit of +-180 degrees maps to +-infinity, which compares correctly.
  const DofRange& t = dof.axes[0];
  l.twist_lo = t.min <= -kPi + 1e-6f ? -INFINITY : std::tan(0.5f * t.min);
  l.twist_hi = t.max >= kPi - 1e-6f ? INFINITY : std::tan(0.5f * t.max);
  l.twist_lo_w = std::cos(0.5f * t.min);
  l.twist_lo_x = std::sin(0.5f * t.min);
  l.twist_hi_w = std::cos(0.5f * t.max);
  l.twist_hi_x = std::sin(0.5f * t.max);
  l.swing_y = dof.axes[1];
  l.swing_z = dof.axes[2];
  return l;
}

// atan2(y, x) for y, x >= 0, not both 0: [0, pi/2], within 1e-7 rad. Range reduction to
// |u| <= tan(pi/8) and atan_series().
inline float atan2_positive(float y, float x) {
  const bool swap = y > x;
  const float t = swap ? x / y : y / x;  // [0, 1]
  const bool shift = t > detail::kSolveTanEighthPi;
  const float u = shift ? (t - 1.0f) / (t + 1.0f) : t;
  float a = detail::atan_series(u);
  if (shift) a += detail::kSolveQuarterPi;
  return swap ? detail::kSolveHalfPi - a : a;
}

// sin and cos of x in [0, pi], within 1e-7: sincos_series() on [-pi/2, pi/2] after a shift.
inline void sincos_0_pi(float x, float& s, float& c) {
  const bool shift = x > detail::kSolveHalfPi;
  const float r = shift ? x - detail::kSolveHalfPi : x;
  float sr, cr;
  detail::sincos_series(r, sr, cr);
  s = shift ? cr : sr;   // sin(r + pi/2) = cos r
  c = shift ? -sr : cr;  // cos(r + pi/2) = -sin r
}

// restrict_rotation() written out for the solve's inner loop: the same swing-twist box in the
// joint frame (docs/dynamics.md), with the twist clamped as a half-angle tangent and the few
// transcendental functions as polynomials, so a joint at its limits (locked axes are, in every
// frame, by noise) costs no libm call. Tests compare it with restrict_rotation().
inline Quat restrict_fast(const Quat& local, const JointLimits& l, const JointDof& dof,
                          float* removed, bool* fell_back = nullptr) {
  if (l.free) {
    *removed = 0.0f;
    return local;
  }
  Quat q = l.frame_conj * local * l.frame;
  if (q.w < 0.0f) q = -q;
  // q = swing * twist, twist = (w, x, 0, 0) / tn about X, swing = q * twist* = (tn, 0, sy, sz).
  const float tn = std::sqrt(q.w * q.w + q.x * q.x);
  if (tn < 1e-4f) {  // a half-turn swing
    if (fell_back) *fell_back = true;
    return restrict_rotation(local, l.frame, dof, removed);
  }
  const float inv = 1.0f / tn;
  float tw = q.w * inv, tx = q.x * inv;
  const float sy = (q.y * q.w - q.z * q.x) * inv;
  const float sz = (q.z * q.w + q.y * q.x) * inv;
  const float s = std::sqrt(sy * sy + sz * sz);
  // The swing's rotation vector: axis (0, sy, sz) / s times its angle 2 atan2(s, tn).
  const float scale = s > 1e-7f ? 2.0f * atan2_positive(s, tn) / s : 2.0f / tn;
  float ry = sy * scale, rz = sz * scale;
  bool changed = false;
  const float ratio = tx / tw;  // tan(twist / 2)
  if (ratio < l.twist_lo) {
    tw = l.twist_lo_w, tx = l.twist_lo_x, changed = true;
  } else if (ratio > l.twist_hi) {
    tw = l.twist_hi_w, tx = l.twist_hi_x, changed = true;
  }
  const float cy = std::clamp(ry, l.swing_y.min, l.swing_y.max);
  const float cz = std::clamp(rz, l.swing_z.min, l.swing_z.max);
  if (!changed && cy == ry && cz == rz) {
    *removed = 0.0f;
    return local;
  }
  // Back from the clamped rotation vector to a swing quaternion.
  ry = cy, rz = cz;
  const float angle = std::sqrt(ry * ry + rz * rz);
  float sw = 1.0f, swy = 0.0f, swz = 0.0f;
  if (angle > 1e-7f) {
    float sh, ch;
    sincos_0_pi(0.5f * angle, sh, ch);
    sw = ch, swy = ry * (sh / angle), swz = rz * (sh / angle);
  }
  // allowed = swing' * twist'
  const Quat allowed(sw * tw, sw * tx, swy * tw + swz * tx, swz * tw - swy * tx);
  // The angle taken away: between q and allowed, 2 atan2(|v|, |w|) of q* allowed.
  // (From the vector part, not acos of the dot product, which float rounding ruins near 0.)
  const Quat diff = conjugate(q) * allowed;
  const float v = std::sqrt(diff.x * diff.x + diff.y * diff.y + diff.z * diff.z);
  const float w = std::abs(diff.w);
  *removed = v + w > 0.0f ? 2.0f * atan2_positive(v, w) : 0.0f;
  return l.frame * allowed * l.frame_conj;
}

// detail::solve_local(), inlined into the scalar frame loop: the kernels' fallback and the scalar
// path are this one piece of code.
[[gnu::always_inline]] inline Quat local_of(const detail::SolvePlan& plan, std::size_t j,
                                            const Quat& raw_parent, const Quat& raw, float* removed,
                                            bool* fell_back = nullptr) {
  *removed = 0.0f;
  if (j == 0) return glm::normalize(raw);
  const Quat free_local = glm::normalize(conjugate(raw_parent) * raw);
  return restrict_fast(free_local, plan.limits[j], plan.dofs[j], removed, fell_back);
}

// 2 atan2(|x|, w) with the sign of x, for w >= 0 and (x, w) not both 0: a twist's angle.
inline float signed_twist(float x, float w) {
  const float a = 2.0f * atan2_positive(std::abs(x), w);
  return x < 0.0f ? -a : a;
}

// The redistribution's residual (docs/dynamics.md): the angle between the segment the sensor gave
// (`target`) and the one solved, by direction or, for whole_orientation segments, orientation.
inline float residual_of(const detail::SolvePlan& plan, std::size_t j, const Quat& target,
                         const Quat& world_j) {
  if (plan.limits[j].free) return 0.0f;
  float a, c;
  if (plan.share.whole_orientation[j]) {
    const Quat diff = conjugate(target) * world_j;
    a = std::sqrt(diff.x * diff.x + diff.y * diff.y + diff.z * diff.z), c = std::abs(diff.w);
  } else {
    const Vec3 d = rotate(world_j, plan.share.bone_axis[j]), t = rotate(target, plan.share.bone_axis[j]);
    a = glm::length(d - t), c = glm::length(d + t);  // 2 sin, 2 cos of half the angle
  }
  return a + c > 0.0f ? 2.0f * atan2_positive(a, c) : 0.0f;
}

// What joint j's box forbids, handed to the twist of its ancestor g = share_parent[j]
// (docs/dynamics.md): kShareSteps Gauss-Newton steps on g's twist alpha, each followed by j's
// restriction against its parent as twisted; a parent in between (share_via) keeps its local
// rotation, and keeping its segment's direction is one more row. Leaves everything as it was when a
// restriction on the way needs the exact fallback (a half-turn swing, where swing and twist are
// ill-defined). `local`, `world` and `raw` are the frame's joints. The kernels do the same per
// lane (solve_simd.cpp).
void share_with_parent(const detail::SolvePlan& plan, std::size_t j, Quat* local, Quat* world,
                       const Quat* raw) {
  using detail::kShareDamping;
  const std::size_t g = std::size_t(plan.share.share_parent[j]);
  const std::int16_t via = plan.share.share_via[j];
  const JointLimits& lg = plan.limits[g];
  Quat q = lg.frame_conj * local[g] * lg.frame;
  if (q.w < 0.0f) q = -q;
  if (q.w * q.w + q.x * q.x < 1e-8f) return;
  const float twist = signed_twist(q.x, q.w);
  const DofRange& range = plan.dofs[g].axes[0];
  const float lo = std::max(range.min - twist, -detail::kSolvePi);
  const float hi = std::min(range.max - twist, detail::kSolvePi);
  const Vec3 bg = plan.share.bone_axis[g], bj = plan.share.bone_axis[j];
  const Vec3 dg = rotate(world[g], bg), want = rotate(raw[j], bj);
  const Vec3 bm = via >= 0 ? plan.share.bone_axis[via] : Vec3(0.0f);
  const Vec3 want_m = via >= 0 ? rotate(world[via], bm) : Vec3(0.0f);  // kept where it is
  const bool whole = plan.share.whole_orientation[j];
  float alpha = 0.0f;
  Quat wg = world[g], wp = world[g], lj = local[j], turn(1.0f, 0.0f, 0.0f, 0.0f);
  if (via >= 0) wp = world[via];
  Quat wj = wp * lj;
  for (int step = 0; step < detail::kShareSteps; ++step) {
    const Vec3 d = rotate(wj, bj);
    const Vec3 jd = glm::cross(dg, d);
    float num = glm::dot(jd, want - d) - kShareDamping * kShareDamping * alpha;
    float den = glm::dot(jd, jd) + kShareDamping * kShareDamping;
    if (whole) {  // the orientation's rows: the rotation from solved to sensor, about dg
      Quat r = raw[j] * conjugate(wj);
      if (r.w < 0.0f) r = -r;
      num += 2.0f * (dg.x * r.x + dg.y * r.y + dg.z * r.z);
      den += 1.0f;
    }
    if (via >= 0) {  // the segment in between keeps its direction
      const Vec3 dm = rotate(wp, bm), jm = glm::cross(dg, dm);
      num += detail::kShareKeep * glm::dot(jm, want_m - dm);
      den += detail::kShareKeep * glm::dot(jm, jm);
    }
    alpha = std::clamp(alpha + num / den, lo, hi);
    float sh, ch;
    detail::sincos_series(0.5f * alpha, sh, ch);
    turn = Quat(ch, bg.x * sh, bg.y * sh, bg.z * sh);
    wg = world[g] * turn;
    wp = via >= 0 ? wg * local[via] : wg;
    float removed;
    bool fell_back = false;
    lj = restrict_fast(glm::normalize(conjugate(wp) * raw[j]), plan.limits[j], plan.dofs[j],
                       &removed, &fell_back);
    if (fell_back) return;
    wj = wp * lj;
  }
  local[g] = local[g] * turn;
  world[g] = wg;
  if (via >= 0) world[via] = wp;
  local[j] = lj;
}

// Each reading's segment orientation composes as q_HW * q_WS * q_SB. Frames [first, last) one
// by one; the frames before `first` are solved already.
void solve_frames_scalar(const detail::SolvePlan& plan, std::size_t first, std::size_t last) {
  const SolveJob& job = plan.job;
  const std::size_t joints = plan.joints, sensors = plan.sensors;
  // The sensor orientation of each joint's segment (before restriction), for one frame.
  std::array<Quat, kMaxJoints> raw;
  for (std::size_t f = first; f < last; ++f) {
    const Quat* reading = job.readings.data() + f * sensors;
    Quat* local = job.local_rotations.data() + f * joints;
    Quat* world = job.world_rotations.data() + f * joints;
    Vec3* position = job.world_positions.data() + f * joints;
    std::uint32_t flags = 0;
    float worst = 0.0f;

    for (std::size_t j = 0; j < joints; ++j) {
      const std::int16_t s = plan.sensor[j];
      const std::size_t p = j == 0 ? 0 : std::size_t(plan.parents[j]);
      // What joint j turns against: its parent's sensor orientation (clip), or its parent as
      // solved (redistribute).
      const Quat& base = plan.redistribute && j > 0 ? world[p] : raw[p];
      bool held = false;
      if (s >= 0 && is_unit(reading[s])) {
        raw[j] = job.world_to_hanim * reading[s] * job.mountings[std::size_t(s)];
      } else if (j == 0) {
        // Nothing gives the root's orientation this frame: it holds its last one.
        raw[0] = plan.previous_local(f, 0);
        flags |= kSolveNoRoot | (s >= 0 ? kSolveSensorMissing : 0u);
      } else if (s >= 0) {
        // A sensor without a reading: its joint holds its last local rotation.
        raw[j] = base * plan.previous_local(f, j);
        flags |= kSolveSensorMissing;
        held = true;
      } else {
        raw[j] = base;  // no sensor on this segment: it follows its parent
      }
      float removed = 0.0f;
      bool fell_back = false;
      local[j] = local_of(plan, j, base, raw[j], &removed, &fell_back);
      if (plan.redistribute && j > 0) {
        const std::int16_t sp = plan.share.share_parent[j];
        if (sp >= 0 && s >= 0 && !held && !fell_back && removed > 0.0f) {
          share_with_parent(plan, j, local, world, raw.data());
        }
        removed = residual_of(plan, j, raw[j], world[p] * local[j]);
      }
      if (j == 0) {
        world[0] = local[0];
        position[0] = plan.root_rest +
                      (job.root_translations.empty() ? Vec3(0.0f) : job.root_translations[f]);
      } else {
        world[j] = world[p] * local[j];
        position[j] = position[p] + rotate(world[p], plan.offsets[j]);
      }
      if (!job.removed_angles.empty()) job.removed_angles[f * joints + j] = removed;
      worst = std::max(worst, removed);
    }
    if (worst > job.limit_report_angle) flags |= kSolveLimited;
    if (!job.frame_flags.empty()) job.frame_flags[f] = flags;
  }
}

// A validated job: whole SIMD blocks first (AVX2's 8 frames, then SSE2's 4 for AVX2's tail),
// the remaining frames one by one. Blocks and frames run in frame order, so a hold always finds
// the previous frame solved.
void run_validated(const SolveJob& job, detail::Isa isa) {
  const detail::SolvePlan plan(job);
  if (plan.joints == 0) return;
  if (plan.joints > detail::kSolveSimdMaxJoints) isa = detail::Isa::scalar;
  std::size_t f = 0;
#if MICROCAP_SIMD
  if (isa == detail::Isa::avx2) f = detail::solve_blocks_avx2(plan, f, job.frame_count);
  if (isa != detail::Isa::scalar) f = detail::solve_blocks_sse2(plan, f, job.frame_count);
#endif
  solve_frames_scalar(plan, f, job.frame_count);
  if (!job.hold.empty() && job.frame_count > 0) {
    const Quat* last = job.local_rotations.data() + (job.frame_count - 1) * plan.joints;
    for (std::size_t j = 0; j < plan.joints; ++j) job.hold[j] = last[j];
  }
}

}  // namespace

namespace detail {

SolvePlan::SolvePlan(const SolveJob& j)
    : job(j),
      joints(j.skeleton->joint_count()),
      sensors(j.sensor_joints.size()),
      parents(j.skeleton->parents().data()),
      offsets(j.skeleton->rest_offsets().data()),
      dofs(j.skeleton->dofs().data()),
      root_rest(j.skeleton->rest_positions()[0]),
      redistribute(j.restrict_dofs && j.redistribute),
      share(*j.skeleton) {
  const SensorTable table(joints, j.sensor_joints);
  for (std::size_t k = 0; k < joints; ++k) sensor[k] = table.of_joint[k];
  // The root's orientation: its own sensor, else the centre of gravity's.
  if (joints > 0 && sensor[0] < 0) sensor[0] = table.of_joint[std::size_t(j.skeleton->centre_of_gravity())];
  for (std::size_t k = 0; k < joints; ++k) {
    limits[k] = j.restrict_dofs ? limits_of(j.skeleton->joint_frames()[k], dofs[k]) : JointLimits{};
  }
  std::array<bool, kMaxJoints> sharing{};
  for (std::size_t k = 0; k < joints; ++k) {
    if (share.share_parent[k] < 0) continue;
    sharing[k] = true;
    sharing[std::size_t(share.share_parent[k])] = true;
    if (share.share_via[k] >= 0) sharing[std::size_t(share.share_via[k])] = true;
  }
  for (std::size_t k = 0; k < joints && redistribute; ++k) {
    if (sharing[k] && table.of_joint[k] >= 0) sharing_sensors[sharing_sensor_count++] = table.of_joint[k];
  }
}

void solve_frames(const SolvePlan& plan, std::size_t first, std::size_t last) {
  solve_frames_scalar(plan, first, last);
}

ShareTables::ShareTables(const Skeleton& sk) {
  const std::size_t joints = sk.joint_count();
  std::array<int, kMaxJoints> children{};
  for (std::size_t k = 1; k < joints; ++k) ++children[std::size_t(sk.parents()[k])];
  for (std::size_t k = 0; k < joints; ++k) {
    bone_axis[k] = rotate(sk.joint_frames()[k], Vec3(1.0f, 0.0f, 0.0f));
    whole_orientation[k] = children[k] != 1;
    share_parent[k] = share_via[k] = -1;
    if (k == 0) continue;
    auto may_take = [&](std::size_t a) { return a != 0 && children[a] == 1; };
    auto twists = [&](std::size_t a) { return sk.dofs()[a].axes[0].min < sk.dofs()[a].axes[0].max; };
    const std::size_t p = std::size_t(sk.parents()[k]);
    if (!may_take(p)) continue;
    if (twists(p)) {
      share_parent[k] = std::int16_t(p);
    } else if (const std::size_t g = std::size_t(sk.parents()[p]); may_take(g) && twists(g)) {
      share_parent[k] = std::int16_t(g);
      share_via[k] = std::int16_t(p);
    }
  }
}

const Quat& SolvePlan::previous_local(std::size_t frame, std::size_t j) const {
  if (frame > 0) return job.local_rotations[(frame - 1) * joints + j];
  return job.hold.empty() ? kIdentity : job.hold[j];
}

Quat solve_local(const SolvePlan& plan, std::size_t j, const Quat& raw_parent, const Quat& raw,
                 float* removed, bool* fell_back) {
  return local_of(plan, j, raw_parent, raw, removed, fell_back);
}

bool run_solve(const SolveJob& job, Isa isa, std::string* why) {
  if (!job.Validate(why)) return false;
  const ScopedFlushDenormals flush;
  run_validated(job, std::min(isa, best_isa()));
  return true;
}

}  // namespace detail

bool SolveJob::Run(std::string* why) const {
  if (!Validate(why)) return false;
  const ScopedFlushDenormals flush;
  run_validated(*this, detail::best_isa());
  return true;
}

// ---------------------------------------------------------------------------------------------
// Filtering

const char* to_string(FilterMode mode) {
  switch (mode) {
    case FilterMode::off: return "off";
    case FilterMode::smooth: return "smooth";
    case FilterMode::predict: return "predict";
  }
  return "?";
}

bool FilterJob::Validate(std::string* why) const {
  constexpr const char* kJob = "FilterJob";
  if (!(amount >= 0.0f && amount <= 1.0f)) {
    return fail(why, "FilterJob: amount must lie in [0, 1], got " + std::to_string(amount));
  }
  if (!(frame_time > 0.0f) || !std::isfinite(frame_time)) {
    return fail(why, "FilterJob: frame_time must be a positive number of seconds");
  }
  const std::size_t n = frame_count * stream_count;
  return check_size(kJob, "input", input, n, "quaternions", why) &&
         check_size(kJob, "output", output, n, "quaternions", why) &&
         check_size_or_none(kJob, "state", state, 2 * stream_count, "quaternions or none", why);
}

bool FilterJob::Run(std::string* why) const {
  if (!Validate(why)) return false;
  const ScopedFlushDenormals flush;
  if (mode == FilterMode::off || amount == 0.0f) {
    if (output.data() != input.data()) std::copy(input.begin(), input.end(), output.begin());
    return true;
  }
  // Time constant tau = amount * 100 ms; per-frame blend alpha = 1 - exp(-dt / tau).
  const float tau = amount * 0.1f;
  const float alpha = 1.0f - std::exp(-frame_time / tau);
  const bool trend = mode == FilterMode::predict;
  for (std::size_t s = 0; s < stream_count; ++s) {
    Quat level = state.empty() ? Quat(0, 0, 0, 0) : state[2 * s];
    Quat rate = state.empty() ? kIdentity : state[2 * s + 1];  // rotation per frame, world side
    bool started = is_unit(level);
    if (!is_unit(rate)) rate = kIdentity;
    std::size_t missed = 0;  // frames of the current gap
    for (std::size_t f = 0; f < frame_count; ++f) {
      const std::size_t k = f * stream_count + s;
      const Quat q = input[k];
      if (!is_unit(q)) {
        output[k] = q;  // a gap stays a gap
        ++missed;
        continue;
      }
      // After a gap longer than the filter's memory (tau, at least two frames) the old level and
      // trend say nothing about where the sensor is now: start again from the new reading rather
      // than sweeping (smooth) or overshooting (predict) across the gap.
      if (missed > 0 && float(missed) * frame_time > std::max(tau, 2.0f * frame_time)) started = false;
      missed = 0;
      if (!started) {
        level = q;
        rate = kIdentity;
        started = true;
        output[k] = q;
        continue;
      }
      const Quat forecast = trend ? glm::normalize(rate * level) : level;
      const Quat target = glm::dot(q, forecast) < 0.0f ? -q : q;
      // nlerp toward the new reading: for the small steps between frames it is slerp to 1e-7.
      const Quat next = glm::normalize(Quat(forecast.w + alpha * (target.w - forecast.w),
                                            forecast.x + alpha * (target.x - forecast.x),
                                            forecast.y + alpha * (target.y - forecast.y),
                                            forecast.z + alpha * (target.z - forecast.z)));
      if (trend) {
        // Trend: the step the level just took, blended into the running rate (same alpha).
        Quat step = next * conjugate(level);
        if (step.w < 0.0f) step = -step;
        const Quat blended = glm::normalize(Quat(rate.w + alpha * (step.w - rate.w),
                                                 rate.x + alpha * (step.x - rate.x),
                                                 rate.y + alpha * (step.y - rate.y),
                                                 rate.z + alpha * (step.z - rate.z)));
        rate = blended;
      }
      level = next;
      output[k] = level;
    }
    if (!state.empty()) {
      state[2 * s] = started ? level : Quat(0, 0, 0, 0);
      state[2 * s + 1] = rate;
    }
  }
  return true;
}

}  // namespace microcap
