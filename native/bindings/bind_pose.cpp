// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core's pose sources: the skeleton a pose protocol's samples index (pose_skeleton) and
// its mapping onto a MicroCap skeleton through rest frames (PoseMapper, body/pose_map.h).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "bind_support.h"
#include "microcap/body/pose_map.h"
#include "microcap/protocols/pose_skeletons.h"
#include "microcap/protocols/sample.h"

namespace py = pybind11;
using namespace microcap;
using namespace microcap::bind;

namespace {

const PoseSkeleton& require_pose_skeleton(const std::string& protocol) {
  const PoseSkeleton* s = pose_skeleton_of(protocol);
  if (!s) throw py::value_error("protocol '" + protocol + "' is not a pose source (it sends sensors)");
  return *s;
}

// A sender's skeleton mapped onto one of ours, built once; map() runs the job per call.
struct PoseMapper {
  std::shared_ptr<const Skeleton> skeleton;
  PoseMapping mapping;
  std::vector<std::string> unmapped;  // joints of `skeleton` no sender bone drives
};

PoseMapper make_mapper(std::shared_ptr<const Skeleton> skeleton, const std::string& protocol) {
  const PoseSkeleton& sender = require_pose_skeleton(protocol);
  const std::size_t joints = skeleton->joint_count();
  std::vector<std::int16_t> parents, joint_bones(joints, -1);
  std::vector<Vec3> directions(joints, Vec3(0.0f));
  for (const PoseBone& b : sender.bones) parents.push_back(b.parent);
  for (const PoseJointSource& j : sender.joints) {
    const int index = skeleton->find_joint(j.joint);
    if (index < 0) continue;  // a rig without that joint: nothing of the sender's goes there
    joint_bones[std::size_t(index)] = j.bone;
    directions[std::size_t(index)] = j.rest_direction;
  }
  PoseMapper m{std::move(skeleton), {}, {}};
  for (std::size_t j = 0; j < joints; ++j) {
    if (joint_bones[j] < 0) m.unmapped.push_back(m.skeleton->names()[j]);
  }
  std::string why;
  const std::vector<std::uint16_t> order(sender.order.begin(), sender.order.end());
  if (!build_pose_mapping(*m.skeleton, parents, order, joint_bones, directions, sender.root_bone,
                          m.mapping, &why)) {
    throw py::value_error(why);
  }
  return m;
}

}  // namespace

namespace microcap::bind {

void bind_pose(py::module_& m) {
  m.attr("SAMPLE_POSE") = std::uint32_t(SensorSample::kPose);
  m.attr("SAMPLE_POSITION") = std::uint32_t(SensorSample::kPosition);
  m.attr("SAMPLE_WORLD_ROTATION") = std::uint32_t(SensorSample::kWorldRotation);
  m.def("pose_skeleton", [](const std::string& protocol) -> py::object {
    const PoseSkeleton* s = pose_skeleton_of(protocol);
    if (!s) return py::none();
    py::list names;
    py::array_t<std::int16_t> parents(py::ssize_t(s->bones.size()));
    for (std::size_t i = 0; i < s->bones.size(); ++i) {
      names.append(s->bones[i].name);
      parents.mutable_at(py::ssize_t(i)) = s->bones[i].parent;
    }
    py::dict joints;
    for (const PoseJointSource& j : s->joints) joints[j.joint] = s->bones[std::size_t(j.bone)].name;
    py::dict d;
    d["name"] = s->name;
    d["bones"] = names;
    d["parents"] = parents;
    d["joints"] = joints;
    d["root_bone"] = s->root_bone;
    return d;
  }, py::arg("protocol"),
     "The skeleton a pose protocol's samples index (sensor_id = actor << 8 | bone), or None for "
     "a sensor protocol: {name, bones (names; index = bone), parents (int16, -1 root), joints "
     "(H-Anim joint -> the bone whose world rotation it takes), root_bone}.");

  py::class_<PoseMapper>(m, "PoseMapper",
      "A pose protocol's skeleton mapped onto `skeleton` through rest frames (body/pose_map.h), "
      "built once.")
      .def(py::init([](std::shared_ptr<Skeleton> skeleton, const std::string& protocol) {
        return make_mapper(std::move(skeleton), protocol);
      }), py::arg("skeleton"), py::arg("protocol"))
      .def_property_readonly("bone_count", [](const PoseMapper& p) { return p.mapping.bone_parents.size(); })
      .def_property_readonly("unmapped_joints", [](const PoseMapper& p) { return p.unmapped; },
                             "Joints no sender bone drives: they keep their rest.")
      .def("map", [](const PoseMapper& p, const FloatArray& rotations,
                     const std::optional<FloatArray>& positions) {
        const auto bones = py::ssize_t(p.mapping.bone_parents.size());
        const auto joints = py::ssize_t(p.skeleton->joint_count());
        check_shape(rotations, "rotations", {-1, bones, 4}, "F");
        const auto frames = rotations.shape(0);
        require_finite(rotations, "rotations", 4);
        if (positions) {
          check_shape(*positions, "positions", {frames, bones, 3});
          require_finite(*positions, "positions", 3);
        }
        FloatArray locals({frames, joints, py::ssize_t(4)}), root({frames, py::ssize_t(3)});
        std::vector<Quat> worlds(static_cast<std::size_t>(bones));
        std::vector<Vec3> world_positions(static_cast<std::size_t>(bones));
        PoseMapJob job;
        job.skeleton = p.skeleton.get();
        job.mapping = &p.mapping;
        job.frame_count = std::size_t(frames);
        job.bone_rotations = {quats(rotations, "rotations"), std::size_t(frames * bones)};
        if (positions) job.bone_positions = {vecs(*positions, "positions"), std::size_t(frames * bones)};
        job.bone_worlds = worlds;
        job.bone_world_positions = world_positions;
        job.local_rotations = {quats(locals), std::size_t(frames * joints)};
        job.root_translations = {vecs(root), std::size_t(frames)};
        run_job(job);
        return py::make_tuple(locals, root);
      }, py::arg("rotations"), py::arg("positions") = py::none(),
         "rotations (F, B, 4) the sender's local bone rotations x y z w (identity for bones it "
         "did not send), positions (F, B, 3) its local positions (metres) or None. Returns "
         "(local_rotations (F, J, 4), root_translations (F, 3)) of the skeleton.");
}

}  // namespace microcap::bind
