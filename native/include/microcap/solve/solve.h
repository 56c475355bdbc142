// SPDX-License-Identifier: GPL-3.0-or-later
// From sensor orientations to a constrained skeleton pose (paper sections 2.2 and 3.2.1), as
// batch jobs in the style of the rest of the core: fill the spans, Validate(), Run(). Run()
// allocates nothing. The composition order is the one docs/conventions.md fixes:
//   q_HB = q_HW * q_WS * q_SB
// with q_WS the sensor's reading (sensor frame -> its own world), q_SB its mounting offset
// (segment frame seen from the sensor) and q_HW the world alignment and heading.
#pragma once

#include <cstdint>
#include <span>
#include <string>

#include "microcap/body/quat.h"
#include "microcap/body/skeleton.h"

namespace microcap {

// A reading that is not finite or not of unit length (within 1e-3) stands for "no sample": the
// sensor dropped out, or the frame came before its first sample. NaN quaternions mark gaps.
bool is_valid_reading(const Quat& q);

// Segment world orientations of a static pose, q_HB° for each joint's segment: forward
// kinematics of the pose's local rotations (Skeleton::poses()). `out` has joint_count entries.
void pose_world_rotations(const Skeleton& skeleton, const SkeletonPose& pose, std::span<Quat> out);

// Calibration from a short window of a static pose. For each sensor, the mean of its readings
// over the window q_WS° gives the mounting offset
//   q_SB = (q_HW * q_WS°)* * q_HB°(segment)
// so that the solve reproduces the pose exactly at calibration. The heading part of q_HW cannot be
// seen from a static pose (docs/calibration.md); the caller estimates it (microcap.solver).
struct CalibrateJob {
  const Skeleton* skeleton = nullptr;
  std::span<const Quat> pose_world;            // joint_count: q_HB° of each joint's segment
  Quat world_to_hanim{1.0f, 0.0f, 0.0f, 0.0f};  // q_HW
  std::span<const JointIndex> sensor_joints;   // sensor_count: the joint whose segment it is on
  std::size_t window_frames = 0;
  std::span<const Quat> readings;              // window_frames * sensor_count, frame-major
  std::span<Quat> mountings;                   // sensor_count out: q_SB (identity if no reading)
  std::span<float> stillness;                  // sensor_count out: RMS angle, radians, of the
                                               // readings about their mean; NaN if no reading
  std::span<std::uint32_t> samples_used;       // sensor_count out, or empty

  bool Validate(std::string* why = nullptr) const;
  bool Run(std::string* why = nullptr) const;
};

// What happened in a frame (SolveJob::frame_flags).
enum SolveFlags : std::uint32_t {
  kSolveSensorMissing = 1u << 0,  // a sensor had no valid reading: its segment held its last pose
  kSolveLimited = 1u << 1,        // some joint asked for more than limit_report_angle beyond its
                                  // degrees of freedom (a slipped strap, a swapped sensor)
  kSolveNoRoot = 1u << 2,         // nothing gave the root's orientation: it held its last one
};

// Per frame: readings -> segment world orientations -> local joint rotations -> restriction to
// each joint's degrees of freedom and limits -> forward kinematics.
// - A joint whose segment carries no sensor keeps its rest orientation relative to its parent
//   (it follows the parent), except a root without a sensor, which takes the orientation of the
//   centre of gravity's segment (H-Anim's humanoid_root follows the pelvis).
// - A sensor without a valid reading in a frame: its joint holds its last local rotation (from
//   `hold`, or the previous frame), and the frame is flagged.
// The restriction (restrict_dofs) works one of two ways:
// - redistribute (the default, docs/dynamics.md): each joint's local rotation is taken against
//   its parent as solved, so what a parent could not take is taken up by its children; the part
//   a joint's box forbids is handed to the twist of its parent (when the parent carries only this
//   child) by damped least squares on the segment's direction (and, for an end segment, its
//   orientation), so the limb below keeps the direction the sensors gave it. removed_angles are
//   then what the body could not place: the angle between the solved and the sensor's direction
//   of a segment with one child, or orientation of any other segment.
// - clip (redistribute = false, the projection before issue 14, the benchmark's baseline): local
//   rotations from the unrestricted (sensor) orientations of both segments, each clipped to its box
//   on its own, so a clamped joint moves the whole limb below it; removed_angles are what each
//   joint's box took away.
// Run() solves blocks of frames side by side (8 frames with AVX2+FMA, 4 with SSE2, picked at run
// time; the remaining frames, and other CPUs, one by one) with the same results to float rounding
// and exactly the same gaps, holds and flags as frame by frame.
struct SolveJob {
  const Skeleton* skeleton = nullptr;
  Quat world_to_hanim{1.0f, 0.0f, 0.0f, 0.0f};  // q_HW
  std::span<const JointIndex> sensor_joints;   // sensor_count; at most one sensor per joint
  std::span<const Quat> mountings;             // sensor_count: q_SB
  bool restrict_dofs = true;
  bool redistribute = true;                    // with restrict_dofs: see above (false: clip)
  float limit_report_angle = 0.1745329f;       // radians (10 degrees): flags kSolveLimited

  std::size_t frame_count = 0;
  std::span<const Quat> readings;              // frame_count * sensor_count, q_WS, frame-major
  std::span<const Vec3> root_translations;     // frame_count, or empty for none

  std::span<Quat> local_rotations;             // frame_count * joint_count out
  std::span<Quat> world_rotations;             // frame_count * joint_count out
  std::span<Vec3> world_positions;             // frame_count * joint_count out
  std::span<float> removed_angles;             // frame_count * joint_count out, or empty
  std::span<std::uint32_t> frame_flags;        // frame_count out, or empty
  // joint_count: the last good local rotations (the root's: its world rotation), read before the
  // first frame and written after the last, so a live caller solving one frame per call holds
  // across calls. Empty: start from the rest pose.
  std::span<Quat> hold;

  bool Validate(std::string* why = nullptr) const;
  bool Run(std::string* why = nullptr) const;
};

// Plain scalar reference of SolveJob: each step spelt out with the convention's products,
// restrict_rotation() and libm; tests compare the job against it.
bool solve_reference(const SolveJob& job, std::string* why = nullptr);

// Filtering of orientation streams before the solve, one "amount" in [0, 1]:
// - off: readings pass unchanged (no added latency).
// - smooth: exponential smoothing with time constant tau = amount * 100 ms. Noise falls, and the
//   output lags a steady motion by tau (the latency it costs).
// - predict: the same smoothing with a trend (angular velocity) term, Holt's method on the
//   rotation: steady motion comes out without lag, at the cost of overshoot when a motion stops
//   (about tau times the angular velocity) and less noise reduction than smooth.
// Invalid readings pass through as gaps and leave the filter's state as it was; after a gap longer
// than tau (and two frames) the filter starts again from the first reading that follows.
enum class FilterMode : std::uint8_t { off, smooth, predict };
const char* to_string(FilterMode mode);

struct FilterJob {
  FilterMode mode = FilterMode::off;
  float amount = 0.5f;             // [0, 1]
  float frame_time = 0.01f;        // seconds between frames, > 0
  std::size_t frame_count = 0;
  std::size_t stream_count = 0;
  std::span<const Quat> input;     // frame_count * stream_count, frame-major
  std::span<Quat> output;          // frame_count * stream_count (may alias input)
  // 2 * stream_count (level, then trend as a per-frame rotation), carried across calls for live
  // use; level (0,0,0,0) means "no state yet". Empty: start fresh.
  std::span<Quat> state;

  bool Validate(std::string* why = nullptr) const;
  bool Run(std::string* why = nullptr) const;
};

}  // namespace microcap
