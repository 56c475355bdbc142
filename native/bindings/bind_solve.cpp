// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core.calibrate, solve and filter_orientations: sensor readings to the skeleton's pose.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "bind_support.h"
#include "microcap/body/skeleton.h"
#include "microcap/solve/solve.h"

namespace py = pybind11;
using namespace microcap;
using namespace microcap::bind;

namespace {

// Sensor -> joint indices, by joint index or by segment / joint name.
std::vector<JointIndex> sensor_joints_of(const Skeleton& sk, const py::sequence& assignment) {
  std::vector<JointIndex> out;
  const auto count = py::ssize_t(py::len(assignment));
  for (py::ssize_t s = 0; s < count; ++s) {
    py::object a = assignment[s];
    int j = -1;
    if (py::isinstance<py::str>(a)) {
      const std::string name = a.cast<std::string>();
      j = sk.find_joint(name);
      for (std::size_t k = 0; j < 0 && k < sk.joint_count(); ++k) {
        if (sk.segments()[k] == name) j = int(k);
      }
      if (j < 0) {
        throw py::key_error("sensor " + std::to_string(s) + ": no segment or joint '" + name +
                            "' in skeleton '" + sk.name() + "'");
      }
    } else {
      j = a.cast<int>();
      if (j < 0 || std::size_t(j) >= sk.joint_count()) {
        throw py::value_error("sensor " + std::to_string(s) + ": joint index " + std::to_string(j) +
                              " out of range (the skeleton has " + std::to_string(sk.joint_count()) +
                              " joints)");
      }
    }
    out.push_back(JointIndex(j));
  }
  return out;
}

Quat single_quat(const FloatArray& a, const char* name) {
  check_shape(a, name, {4});
  return quats(a, name)[0];
}

}  // namespace

void microcap::bind::bind_solve(py::module_& m) {
  m.def("calibrate", [](const Skeleton& sk, const FloatArray& pose_world, const FloatArray& world_to_hanim,
                        const py::sequence& assignment, const FloatArray& readings) {
    const auto joints = py::ssize_t(sk.joint_count());
    check_shape(pose_world, "pose_world", {joints, 4});
    const std::vector<JointIndex> sensor_joints = sensor_joints_of(sk, assignment);
    const auto sensors = py::ssize_t(sensor_joints.size());
    check_shape(readings, "readings", {-1, sensors, 4}, "W");
    CalibrateJob job;
    job.skeleton = &sk;
    job.pose_world = {quats(pose_world, "pose_world"), sk.joint_count()};
    job.world_to_hanim = single_quat(world_to_hanim, "world_to_hanim");
    job.sensor_joints = sensor_joints;
    job.window_frames = std::size_t(readings.shape(0));
    job.readings = {quats(readings, "readings"), std::size_t(readings.size() / 4)};
    FloatArray mountings({sensors, py::ssize_t(4)});
    py::array_t<float> stillness(sensors);
    py::array_t<std::uint32_t> used(sensors);
    job.mountings = {quats(mountings), std::size_t(sensors)};
    job.stillness = {stillness.mutable_data(), std::size_t(sensors)};
    job.samples_used = {used.mutable_data(), std::size_t(sensors)};
    run_job(job);
    return py::make_tuple(mountings, stillness, used);
  }, py::arg("skeleton"), py::arg("pose_world"), py::arg("world_to_hanim"), py::arg("assignment"),
     py::arg("readings"),
     "Mounting offsets q_SB (S, 4) from a window of a static pose: readings (W, S, 4) q_WS with "
     "NaN for no sample; assignment names each sensor's segment (or joint, or joint index); "
     "pose_world from Skeleton.pose_world_rotations. Returns (mountings, stillness (S,) RMS "
     "radians, samples used (S,)).");

  m.def("solve", [](const Skeleton& sk, const FloatArray& world_to_hanim, const py::sequence& assignment,
                    const FloatArray& mountings, const FloatArray& readings,
                    const std::optional<FloatArray>& root_translations, bool restrict_dofs,
                    float limit_report_angle, const std::optional<py::array>& hold,
                    bool redistribute) {
    const std::vector<JointIndex> sensor_joints = sensor_joints_of(sk, assignment);
    const auto sensors = py::ssize_t(sensor_joints.size());
    const auto joints = py::ssize_t(sk.joint_count());
    check_shape(mountings, "mountings", {sensors, 4});
    check_shape(readings, "readings", {-1, sensors, 4}, "F");
    const auto frames = readings.shape(0);
    if (root_translations) check_shape(*root_translations, "root_translations", {frames, 3});
    FloatArray hold_array = output_array(hold, "hold", {joints, 4});
    if (!hold) {
      for (py::ssize_t j = 0; j < joints; ++j) quats(hold_array)[j] = Quat(1, 0, 0, 0);
    }
    FloatArray local({frames, joints, py::ssize_t(4)}), world({frames, joints, py::ssize_t(4)});
    FloatArray position({frames, joints, py::ssize_t(3)});
    py::array_t<float> removed({frames, joints});
    py::array_t<std::uint32_t> flags(frames);
    const std::size_t n = std::size_t(frames * joints);
    SolveJob job;
    job.skeleton = &sk;
    job.world_to_hanim = single_quat(world_to_hanim, "world_to_hanim");
    job.sensor_joints = sensor_joints;
    job.mountings = {quats(mountings, "mountings"), std::size_t(sensors)};
    job.restrict_dofs = restrict_dofs;
    job.redistribute = redistribute;
    job.limit_report_angle = limit_report_angle;
    job.frame_count = std::size_t(frames);
    job.readings = {quats(readings, "readings"), std::size_t(frames * sensors)};
    if (root_translations) job.root_translations = {vecs(*root_translations, "root_translations"), std::size_t(frames)};
    job.local_rotations = {quats(local), n};
    job.world_rotations = {quats(world), n};
    job.world_positions = {vecs(position), n};
    job.removed_angles = {removed.mutable_data(), n};
    job.frame_flags = {flags.mutable_data(), std::size_t(frames)};
    job.hold = {quats(hold_array), std::size_t(joints)};
    run_job(job);
    py::dict out;
    out["local_rotations"] = local;
    out["world_rotations"] = world;
    out["world_positions"] = position;
    out["removed_angles"] = removed;
    out["flags"] = flags;
    out["hold"] = hold_array;
    return out;
  }, py::arg("skeleton"), py::arg("world_to_hanim"), py::arg("assignment"), py::arg("mountings"),
     py::arg("readings"), py::arg("root_translations") = py::none(), py::arg("restrict") = true,
     py::arg("limit_report_angle") = 0.1745329f, py::arg("hold") = py::none(),
     py::arg("redistribute") = true,
     "Solves frames of readings (F, S, 4) q_WS (NaN: no sample) into the skeleton's pose: "
     "segment orientation q_HW q_WS q_SB, local joint rotations, restriction to each joint's "
     "degrees of freedom (restrict=True; redistribute=True hands what a joint may not take to "
     "its parent's twist, False clips each joint on its own), forward kinematics. Returns a "
     "dict of local_rotations, "
     "world_rotations (F, J, 4), world_positions (F, J, 3), removed_angles (F, J) radians, flags "
     "(F,) (1 sensor missing, 2 limited, 4 root held) and hold (J, 4): pass it back to carry "
     "held poses across calls.");
  m.attr("SOLVE_SENSOR_MISSING") = std::uint32_t(kSolveSensorMissing);
  m.attr("SOLVE_LIMITED") = std::uint32_t(kSolveLimited);
  m.attr("SOLVE_NO_ROOT") = std::uint32_t(kSolveNoRoot);

  m.def("filter_orientations", [](const FloatArray& readings, const std::string& mode, float amount,
                                  float frame_time, const std::optional<py::array>& state) {
    check_width(readings, "readings", 4, "(x, y, z, w) quaternions");
    if (readings.ndim() != 2 && readings.ndim() != 3) {
      throw py::value_error("readings: expected shape (F, S, 4) or (F, 4), got " + shape_string(readings));
    }
    FilterJob job;
    if (mode == "off") job.mode = FilterMode::off;
    else if (mode == "smooth") job.mode = FilterMode::smooth;
    else if (mode == "predict") job.mode = FilterMode::predict;
    else throw py::value_error("filter mode '" + mode + "': expected off, smooth or predict");
    const std::size_t frames = std::size_t(readings.shape(0));
    const std::size_t streams = readings.ndim() == 3 ? std::size_t(readings.shape(1)) : 1;
    FloatArray out(leading_shape(readings, 0));
    std::optional<FloatArray> state_array;
    if (state) state_array = output_array(state, "state", {py::ssize_t(2 * streams), 4});
    job.amount = amount;
    job.frame_time = frame_time;
    job.frame_count = frames;
    job.stream_count = streams;
    job.input = {quats(readings, "readings"), frames * streams};
    job.output = {quats(out), frames * streams};
    if (state_array) job.state = {quats(*state_array), 2 * streams};
    run_job(job);
    return out;
  }, py::arg("readings"), py::arg("mode"), py::arg("amount") = 0.5f, py::arg("frame_time") = 0.01f,
     py::arg("state") = py::none(),
     "Filters orientation streams (F, S, 4) sampled every frame_time seconds: mode off, smooth "
     "(time constant amount * 100 ms, which is also its lag) or predict (smoothing with a trend "
     "term: no lag on steady motion, overshoot when it stops). NaN gaps pass through. state "
     "(2S, 4), zeros to start, carries the filter across calls for live use.");
}
