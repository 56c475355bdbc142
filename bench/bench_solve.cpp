// SPDX-License-Identifier: GPL-3.0-or-later
// The whole solve on LOA-1 (17 sensors -> calibrated segment orientations -> local rotations ->
// restricted -> forward kinematics), frames per second on one core, beside forward kinematics
// alone and the scalar reference solve, all measured in the same run.
#include <benchmark/benchmark.h>

#include <random>
#include <string>
#include <vector>

#include "microcap/dynamics.h"
#include "microcap/kinematics.h"
#include "microcap/skeleton.h"
#include "microcap/solve.h"

namespace {

using namespace microcap;

const Skeleton& loa1() {
  static const Skeleton skeleton = [] {
    std::string error;
    auto rig = load_rig_file(std::string(MICROCAP_SOURCE_DIR) + "/rigs/hanim/loa1.json", &error);
    if (!rig) throw std::runtime_error(error);
    auto sk = build_skeleton(*rig, {}, &error);
    if (!sk) throw std::runtime_error(error);
    return *sk;
  }();
  return skeleton;
}

// A suit of 17 sensors (one per segment) reading a moving body: random poses near the rest pose
// (about 30 degrees per joint, so most joints are inside their limits as in real motion and some
// are not), random mountings and world alignment.
struct Take {
  std::vector<JointIndex> sensor_joints;
  std::vector<Quat> mountings, readings, local, world;
  std::vector<Vec3> position;
  std::vector<float> removed;
  std::vector<std::uint32_t> flags;
  Quat world_to_hanim;
  std::size_t limited = 0;
  explicit Take(std::size_t frames) {
    const Skeleton& sk = loa1();
    const std::size_t joints = sk.joint_count();
    std::mt19937 rng(5);
    std::normal_distribution<float> normal;
    auto random_rotation = [&](float scale) {
      return glm::normalize(Quat(1.0f / scale, normal(rng), normal(rng), normal(rng)));
    };
    for (std::size_t j = 0; j < joints; ++j) {
      sensor_joints.push_back(JointIndex(j));
      mountings.push_back(random_rotation(1.0f));
    }
    world_to_hanim = random_rotation(1.0f);
    std::vector<Quat> pose_local(frames * joints), pose_world(frames * joints);
    std::vector<Vec3> pose_position(frames * joints);
    for (Quat& q : pose_local) q = random_rotation(0.25f);  // ~30 degrees
    ForwardKinematicsJob fk{&sk, frames, pose_local, {}, pose_world, pose_position};
    fk.Run();
    readings.resize(frames * joints);
    for (std::size_t k = 0; k < readings.size(); ++k) {
      readings[k] = glm::normalize(conjugate(world_to_hanim) * pose_world[k] * conjugate(mountings[k % joints]));
    }
    local.resize(frames * joints);
    world.resize(frames * joints);
    position.resize(frames * joints);
    removed.resize(frames * joints);
    flags.resize(frames);
  }
  SolveJob job(std::size_t frames, bool restrict_dofs) {
    SolveJob j;
    j.skeleton = &loa1();
    j.world_to_hanim = world_to_hanim;
    j.sensor_joints = sensor_joints;
    j.mountings = mountings;
    j.restrict_dofs = restrict_dofs;
    j.frame_count = frames;
    j.readings = readings;
    j.local_rotations = local;
    j.world_rotations = world;
    j.world_positions = position;
    j.removed_angles = removed;
    j.frame_flags = flags;
    return j;
  }
};

void report(benchmark::State& state, std::size_t frames) {
  state.counters["frames/s"] =
      benchmark::Counter(double(state.iterations()) * double(frames), benchmark::Counter::kIsRate);
}

constexpr std::size_t kFrames = 4096;

void BM_Solve(benchmark::State& state, bool restrict_dofs) {
  Take take(kFrames);
  const SolveJob job = take.job(kFrames, restrict_dofs);
  for (auto _ : state) {
    job.Run();
    benchmark::DoNotOptimize(take.position.data());
    benchmark::ClobberMemory();
  }
  std::size_t limited = 0;
  for (float r : take.removed) limited += r > 0.0f;
  state.counters["limited_joints_%"] = 100.0 * double(limited) / double(take.removed.size());
  report(state, kFrames);
}

void BM_SolveReference(benchmark::State& state) {
  Take take(kFrames);
  const SolveJob job = take.job(kFrames, true);
  for (auto _ : state) {
    solve_reference(job);
    benchmark::DoNotOptimize(take.position.data());
    benchmark::ClobberMemory();
  }
  report(state, kFrames);
}

// The baseline: forward kinematics alone on the same frames.
void BM_ForwardKinematicsOnly(benchmark::State& state) {
  Take take(kFrames);
  ForwardKinematicsJob fk{&loa1(), kFrames, take.readings, {}, take.world, take.position};
  for (auto _ : state) {
    fk.Run();
    benchmark::DoNotOptimize(take.position.data());
    benchmark::ClobberMemory();
  }
  report(state, kFrames);
}

BENCHMARK_CAPTURE(BM_Solve, restricted, true);
BENCHMARK_CAPTURE(BM_Solve, unrestricted, false);
BENCHMARK(BM_SolveReference);
BENCHMARK(BM_ForwardKinematicsOnly);

}  // namespace

BENCHMARK_MAIN();
