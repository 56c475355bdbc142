// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core.Skeleton and the body jobs on it: forward kinematics, restriction to the
// joints' degrees of freedom, the Jacobian.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "bind_support.h"
#include "microcap/body/dynamics.h"
#include "microcap/body/euler.h"
#include "microcap/body/jacobian.h"
#include "microcap/body/key_reduction.h"
#include "microcap/body/kinematics.h"
#include "microcap/body/rig.h"
#include "microcap/body/skeleton.h"
#include "microcap/solve/solve.h"

namespace py = pybind11;
using namespace microcap;
using namespace microcap::bind;

namespace {

// The first local rotation that is not finite or not of unit length (within 1e-3), as a message
// naming frame and joint; empty when all are good. `*off` is set when some are further from
// unit length than float rounding explains, so the caller normalises a copy.
std::string find_bad_rotation(std::span<const Quat> q, const Skeleton& sk, bool* off) {
  const std::size_t joints = sk.joint_count();
  for (std::size_t k = 0; k < q.size(); ++k) {
    const Quat& r = q[k];
    const float error = std::abs(norm(r) - 1.0f);
    if (is_finite(r) && error < 1e-3f) {
      *off = *off || error > 1e-6f;
      continue;
    }
    std::ostringstream s;
    s << "local_rotations[frame " << k / joints << ", joint '" << sk.names()[k % joints] << "']";
    if (!is_finite(r)) {
      s << " is not finite (" << r.x << ", " << r.y << ", " << r.z << ", " << r.w << ")";
    } else {
      s << " has norm " << norm(r) << "; expected unit quaternions (x, y, z, w): see "
        << "microcap.quat.normalize";
    }
    return s.str();
  }
  return {};
}

std::string find_bad_translation(std::span<const Vec3> t) {
  for (std::size_t f = 0; f < t.size(); ++f) {
    if (!std::isfinite(t[f].x) || !std::isfinite(t[f].y) || !std::isfinite(t[f].z)) {
      return "root_translations[frame " + std::to_string(f) + "] is not finite";
    }
  }
  return {};
}

// Checks a batch job's local rotations (and root translations, where it has them), normalises a
// copy of rotations that are slightly off, and runs the job without the GIL; ValueError on failure.
template <typename Job>
void run_checked(Job& job, const Skeleton& sk) {
  std::string why;
  bool ok;
  std::vector<Quat> normalized;
  {
    py::gil_scoped_release release;
    bool off = false;
    why = find_bad_rotation(job.local_rotations, sk, &off);
    if constexpr (requires { job.root_translations; }) {
      if (why.empty()) why = find_bad_translation(job.root_translations);
    }
    if (why.empty() && off) {
      normalized.assign(job.local_rotations.begin(), job.local_rotations.end());
      for (Quat& r : normalized) r = glm::normalize(r);
      job.local_rotations = normalized;
    }
    ok = why.empty() && job.Run(&why);
  }
  if (!ok) throw py::value_error(why);
}

std::size_t frames_of(const py::array& a, const char* name, py::ssize_t joints, int inner) {
  // Accepts (F, J, inner) or one frame (J, inner).
  if (a.ndim() == 2) {
    check_shape(a, name, {joints, inner});
    return 1;
  }
  check_shape(a, name, {-1, joints, inner}, "F");
  return std::size_t(a.shape(0));
}

std::shared_ptr<Skeleton> build_or_raise(std::optional<RigDescription> rig, const std::string& error,
                                         float height,
                                         const std::map<std::string, float>& segment_lengths) {
  if (!rig) throw py::value_error(error);
  BuildOptions options;
  options.height = height;
  options.segment_lengths.assign(segment_lengths.begin(), segment_lengths.end());
  std::string why;
  std::optional<Skeleton> sk = build_skeleton(*rig, options, &why);
  if (!sk) throw py::value_error(why);
  return std::make_shared<Skeleton>(std::move(*sk));
}

int joint_or_raise(const Skeleton& sk, const std::string& name) {
  const int j = sk.find_joint(name);
  if (j < 0) {
    throw py::key_error("no joint '" + name + "' in skeleton '" + sk.name() + "'");
  }
  return j;
}

FloatArray vec3_rows(std::span<const Vec3> v) {
  FloatArray out({py::ssize_t(v.size()), py::ssize_t(3)});
  std::copy_n(reinterpret_cast<const float*>(v.data()), v.size() * 3, out.mutable_data());
  return out;
}

void bind_skeleton(py::module_& m) {
  py::class_<Skeleton, std::shared_ptr<Skeleton>>(m, "Skeleton",
      "An immutable runtime skeleton, joints in an order where parents come before children.")
      .def_static("load", [](const std::string& path, float height,
                             const std::map<std::string, float>& segment_lengths) {
        std::string error;
        auto rig = load_rig_file(path, &error);
        return build_or_raise(std::move(rig), error, height, segment_lengths);
      }, py::arg("path"), py::arg("height") = 0.0f,
         py::arg("segment_lengths") = std::map<std::string, float>{},
         "Reads a rig file; height (metres, 0 keeps the file's) and segment_lengths "
         "({segment or joint: metres}) fit it to a subject.")
      .def_static("from_json", [](const std::string& text, const std::string& source, float height,
                                  const std::map<std::string, float>& segment_lengths) {
        std::string error;
        auto rig = parse_rig_json(text, source, &error);
        return build_or_raise(std::move(rig), error, height, segment_lengths);
      }, py::arg("text"), py::arg("source") = "<string>", py::arg("height") = 0.0f,
         py::arg("segment_lengths") = std::map<std::string, float>{})
      .def_property_readonly("name", &Skeleton::name)
      .def_property_readonly("height", &Skeleton::height)
      .def_property_readonly("joint_count", &Skeleton::joint_count)
      .def("__len__", &Skeleton::joint_count)
      .def_property_readonly("joint_names", [](const Skeleton& s) {
        return std::vector<std::string>(s.names().begin(), s.names().end());
      })
      .def_property_readonly("segment_names", [](const Skeleton& s) {
        return std::vector<std::string>(s.segments().begin(), s.segments().end());
      })
      .def_property_readonly("parents", [](const Skeleton& s) {
        py::array_t<std::int16_t> out(py::ssize_t(s.joint_count()));
        std::copy(s.parents().begin(), s.parents().end(), out.mutable_data());
        return out;
      }, "Parent index per joint, -1 for the root.")
      .def_property_readonly("rest_positions", [](const Skeleton& s) {
        return vec3_rows(s.rest_positions());
      }, "(J, 3) rest joint centres, H-Anim frame, metres.")
      .def_property_readonly("rest_offsets", [](const Skeleton& s) {
        return vec3_rows(s.rest_offsets());
      })
      .def_property_readonly("joint_frames", [](const Skeleton& s) {
        FloatArray out({py::ssize_t(s.joint_count()), py::ssize_t(4)});
        std::copy_n(reinterpret_cast<const float*>(s.joint_frames().data()), 4 * s.joint_count(),
                    out.mutable_data());
        return out;
      }, "(J, 4) rotation from each joint frame (X along the segment) to the H-Anim frame.")
      .def_property_readonly("dof_limits", [](const Skeleton& s) {
        FloatArray out({py::ssize_t(s.joint_count()), py::ssize_t(3), py::ssize_t(2)});
        float* o = out.mutable_data();
        for (std::size_t j = 0; j < s.joint_count(); ++j) {
          for (std::size_t a = 0; a < 3; ++a) {
            o[6 * j + 2 * a] = s.dofs()[j].axes[a].min;
            o[6 * j + 2 * a + 1] = s.dofs()[j].axes[a].max;
          }
        }
        return out;
      }, "(J, 3, 2) [min, max] radians about joint-frame X, Y, Z; [0, 0] is locked.")
      .def_property_readonly("dof_counts", [](const Skeleton& s) {
        std::vector<int> counts;
        for (const JointDof& d : s.dofs()) counts.push_back(d.count());
        return counts;
      })
      .def_property_readonly("centre_of_gravity", [](const Skeleton& s) {
        return s.names()[std::size_t(s.centre_of_gravity())];
      })
      .def_property_readonly("site_names", [](const Skeleton& s) {
        return std::vector<std::string>(s.site_names().begin(), s.site_names().end());
      })
      .def_property_readonly("site_positions", [](const Skeleton& s) {
        return vec3_rows(s.site_positions());
      })
      .def_property_readonly("pose_names", [](const Skeleton& s) {
        std::vector<std::string> names;
        for (const SkeletonPose& p : s.poses()) names.push_back(p.name);
        return names;
      }, "The named static poses of the rig file (calibration poses: tpose, npose, ...).")
      .def("pose_world_rotations", [](const Skeleton& s, const std::string& name) {
        const SkeletonPose* pose = s.find_pose(name);
        if (!pose) {
          std::string known;
          for (const SkeletonPose& p : s.poses()) known += (known.empty() ? "" : ", ") + p.name;
          throw py::key_error("rig '" + s.name() + "' has no pose '" + name + "' (poses: " +
                              (known.empty() ? "none" : known) + ")");
        }
        FloatArray out({py::ssize_t(s.joint_count()), py::ssize_t(4)});
        pose_world_rotations(s, *pose, {quats(out), s.joint_count()});
        return out;
      }, py::arg("name"), "Each segment's world orientation (J, 4) in the named pose.")
      .def_property_readonly("site_joints", [](const Skeleton& s) {
        return std::vector<int>(s.site_joints().begin(), s.site_joints().end());
      })
      .def("index", [](const Skeleton& s, const std::string& name) { return joint_or_raise(s, name); },
           py::arg("name"), "Index of a joint by name; KeyError if there is none.")
      .def("__repr__", [](const Skeleton& s) {
        return "<microcap.Skeleton '" + s.name() + "': " + std::to_string(s.joint_count()) +
               " joints, " + std::to_string(s.site_count()) + " sites, height " +
               std::to_string(s.height()) + " m>";
      });
}

void bind_jobs(py::module_& m) {
  m.def("forward_kinematics", [](const Skeleton& sk, const FloatArray& local,
                                 const std::optional<FloatArray>& root_translations,
                                 const std::optional<py::array>& out_rotations,
                                 const std::optional<py::array>& out_positions) {
    const auto joints = py::ssize_t(sk.joint_count());
    const std::size_t frames = frames_of(local, "local_rotations", joints, 4);
    const bool single = local.ndim() == 2;
    if (root_translations) {
      if (single) {
        check_shape(*root_translations, "root_translations", {3});
      } else {
        check_shape(*root_translations, "root_translations", {py::ssize_t(frames), 3});
      }
    }
    const auto rot_shape = single ? std::vector<py::ssize_t>{joints, 4}
                                  : std::vector<py::ssize_t>{py::ssize_t(frames), joints, 4};
    const auto pos_shape = single ? std::vector<py::ssize_t>{joints, 3}
                                  : std::vector<py::ssize_t>{py::ssize_t(frames), joints, 3};
    FloatArray rot = output_array(out_rotations, "out_rotations", rot_shape);
    FloatArray pos = output_array(out_positions, "out_positions", pos_shape);
    ForwardKinematicsJob job;
    job.skeleton = &sk;
    job.frame_count = frames;
    job.local_rotations = {quats(local, "local_rotations"), frames * sk.joint_count()};
    if (root_translations) {
      job.root_translations = {vecs(*root_translations, "root_translations"), frames};
    }
    job.world_rotations = {quats(rot), frames * sk.joint_count()};
    job.world_positions = {vecs(pos), frames * sk.joint_count()};
    run_checked(job, sk);
    return py::make_tuple(rot, pos);
  }, py::arg("skeleton"), py::arg("local_rotations"), py::arg("root_translations") = py::none(),
     py::arg("out_rotations") = py::none(), py::arg("out_positions") = py::none(),
     "Equations 19-22 over frames. local_rotations (F, J, 4) or (J, 4), unit (x, y, z, w), "
     "relative to the parent in the rest frame; root_translations (F, 3) displaces the root from "
     "its rest position. Returns (world_rotations (F, J, 4), world_positions (F, J, 3)), written "
     "into out_rotations/out_positions when given.");

  m.def("euler_zxy", [](const FloatArray& rotations) {
    check_shape(rotations, "rotations", {-1, -1, 4}, "N");
    EulerZxyJob job;
    job.frame_count = std::size_t(rotations.shape(0));
    job.joint_count = std::size_t(rotations.shape(1));
    py::array_t<double> angles({rotations.shape(0), rotations.shape(1), py::ssize_t(3)});
    job.rotations = {quats(rotations, "rotations"), job.frame_count * job.joint_count};
    job.angles = {angles.mutable_data(), 3 * job.frame_count * job.joint_count};
    run_job(job);
    return angles;
  }, py::arg("rotations"),
     "Continuous Euler angles (EulerZxyJob): rotations (F, J, 4) x y z w -> (F, J, 3) float64 "
     "radians (z, x, y) with R = Rz(z) Rx(x) Ry(y), continuous along the frames.");

  using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;
  m.def("reduce_keys", [](const DoubleArray& rotations, const std::optional<DoubleArray>& locations,
                          double max_error_rad, double max_error_location) {
    check_shape(rotations, "rotations", {-1, 4}, "K");
    const auto keys = rotations.shape(0);
    if (locations) check_shape(*locations, "locations", {keys, 3});
    py::array_t<bool> keep(keys);
    KeyReductionJob job;
    job.rotations = {rotations.data(), std::size_t(4 * keys)};
    if (locations) job.locations = {locations->data(), std::size_t(3 * keys)};
    job.max_error_rad = max_error_rad;
    job.max_error_location = max_error_location;
    job.keep = {reinterpret_cast<std::uint8_t*>(keep.mutable_data()), std::size_t(keys)};
    run_job(job);
    return keep;
  }, py::arg("rotations"), py::arg("locations") = py::none(), py::arg("max_error_rad"),
     py::arg("max_error_location") = 1e-3,
     "Keyframe reduction of one curve (KeyReductionJob): rotations (K, 4) float64 in any fixed "
     "component order, hemisphere-continuous; locations (K, 3) or None. Returns keep (K,) bool: "
     "the fewest keys whose linear interpolation (rotations normalised) stays within "
     "max_error_rad of every rotation and max_error_location of every location.");

  m.def("restrict_rotations", [](const Skeleton& sk, const FloatArray& local,
                                 const std::optional<py::array>& out) {
    const auto joints = py::ssize_t(sk.joint_count());
    const std::size_t frames = frames_of(local, "local_rotations", joints, 4);
    const auto lead = leading_shape(local, 1);
    FloatArray restricted = output_array(out, "out", leading_shape(local, 0));
    py::array_t<float> removed(lead);
    RestrictJob job;
    job.skeleton = &sk;
    job.frame_count = frames;
    job.local_rotations = {quats(local, "local_rotations"), frames * sk.joint_count()};
    job.restricted = {quats(restricted), frames * sk.joint_count()};
    job.removed_angles = {removed.mutable_data(), frames * sk.joint_count()};
    run_checked(job, sk);
    return py::make_tuple(restricted, removed);
  }, py::arg("skeleton"), py::arg("local_rotations"), py::arg("out") = py::none(),
     "Restricts each joint's rotation to its degrees of freedom and limits (swing-twist). "
     "Returns (restricted (F, J, 4), removed angle (F, J) in radians).");

  m.def("jacobian", [](const Skeleton& sk, const FloatArray& world_rotations,
                       const FloatArray& world_positions, const std::string& end) {
    const auto joints = py::ssize_t(sk.joint_count());
    check_shape(world_rotations, "world_rotations", {joints, 4});
    check_shape(world_positions, "world_positions", {joints, 3});
    require_finite(world_rotations, "world_rotations", 4);
    require_finite(world_positions, "world_positions", 3);
    JacobianJob job;
    job.skeleton = &sk;
    if (const int site = sk.find_site(end); site >= 0) {
      job.end_joint = sk.site_joints()[std::size_t(site)];
      job.end_offset = sk.site_positions()[std::size_t(site)] -
                       sk.rest_positions()[std::size_t(job.end_joint)];
    } else if (const int j = sk.find_joint(end); j >= 0) {
      job.end_joint = j;
    } else {
      throw py::key_error("no joint or site '" + end + "' in skeleton '" + sk.name() + "'");
    }
    const std::size_t n = job.chain_length();
    FloatArray jac({py::ssize_t(6), py::ssize_t(3 * n)});
    std::vector<JointIndex> chain(n);
    job.world_rotations = {quats(world_rotations, "world_rotations"), sk.joint_count()};
    job.world_positions = {vecs(world_positions, "world_positions"), sk.joint_count()};
    job.jacobian = {jac.mutable_data(), 6 * 3 * n};
    job.chain = chain;
    std::string why;
    if (!job.Run(&why)) throw py::value_error(why);
    std::vector<std::string> names;
    for (JointIndex j : chain) names.push_back(sk.names()[std::size_t(j)]);
    return py::make_tuple(jac, names);
  }, py::arg("skeleton"), py::arg("world_rotations"), py::arg("world_positions"), py::arg("end"),
     "Equations 7-9 for the chain from the root to `end` (a joint or site name), one frame of "
     "forward_kinematics output. Returns (J (6, 3n), chain joint names root first); columns 3i..3i+2 "
     "are rates about joint i's frame axes X, Y, Z.");
}

}  // namespace

// Skeleton first: the jobs' signatures name it.
void microcap::bind::bind_body(py::module_& m) {
  bind_skeleton(m);
  bind_jobs(m);
}
