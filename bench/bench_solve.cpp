// SPDX-License-Identifier: GPL-3.0-or-later
// The whole solve on LOA-1 (17 sensors -> calibrated segment orientations -> local rotations ->
// restricted -> forward kinematics), frames per second on one core, beside forward kinematics
// alone and the scalar reference solve, all measured in the same run. The restriction runs both
// ways: redistributed (the default: what a joint may not take goes to its parent's twist) and
// clipped joint by joint ("_clip", the projection before issue 14, the baseline). Each path of the job
// (scalar, SSE2 blocks of 4 frames, AVX2 blocks of 8) is measured too, on two takes: random
// 30-degree local rotations, and a "realistic" one (see Take).
#include <benchmark/benchmark.h>

#include <random>
#include <string>
#include <vector>

#include "solve/solve_simd.h"  // run_solve on a chosen path
#include "bench_support.h"
#include "microcap/body/dynamics.h"
#include "microcap/body/kinematics.h"
#include "microcap/body/skeleton.h"
#include "microcap/solve/solve.h"

namespace {

using namespace microcap;
using bench::loa1;  // bench_support.h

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
  // realistic: each joint within its range on its free axes, and its locked axes off by sensor
  // noise (0.5 degrees RMS), as in real motion: every hinge and every locked axis is slightly
  // violated in every frame, so the clamping runs for all of those joints each frame (the random
  // take leaves 36 % of the joints unclamped).
  explicit Take(std::size_t frames, bool realistic = false) {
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
    if (!realistic) {
      for (Quat& q : pose_local) q = random_rotation(0.25f);  // ~30 degrees
    } else {
      std::uniform_real_distribution<float> unit(0.0f, 1.0f);
      const float noise = 0.5f * 3.14159265f / 180.0f;
      for (std::size_t k = 0; k < pose_local.size(); ++k) {
        const std::size_t j = k % joints;
        if (j == 0) {
          pose_local[k] = random_rotation(1.0f);
          continue;
        }
        float angle[3];
        for (int a = 0; a < 3; ++a) {
          const DofRange& r = sk.dofs()[j].axes[std::size_t(a)];
          // Free axes: anywhere in the inner 90 % of the range (at most +-90 degrees).
          const float lo = std::max(r.min, -1.5708f), hi = std::min(r.max, 1.5708f);
          angle[a] = r.locked() ? noise * normal(rng)
                                : lo + (hi - lo) * (0.05f + 0.9f * unit(rng));
        }
        // The joint-frame rotation swing(y, z) * twist(x), seen in the H-Anim frame.
        const Quat twist = from_axis_angle(Vec3(1, 0, 0), angle[0]);
        const Vec3 swing(0.0f, angle[1], angle[2]);
        const float swing_angle = glm::length(swing);
        const Quat swing_q = swing_angle > 0.0f ? from_axis_angle(swing / swing_angle, swing_angle)
                                                : Quat(1, 0, 0, 0);
        const Quat frame = sk.joint_frames()[j];
        pose_local[k] = glm::normalize(frame * swing_q * twist * conjugate(frame));
      }
    }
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
  SolveJob job(std::size_t frames, bool restrict_dofs, bool redistribute = true) {
    SolveJob j;
    j.redistribute = redistribute;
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

void BM_Solve(benchmark::State& state, bool restrict_dofs, bool redistribute) {
  Take take(kFrames);
  const SolveJob job = take.job(kFrames, restrict_dofs, redistribute);
  for (auto _ : state) {
    job.Run();
    benchmark::DoNotOptimize(take.position.data());
    benchmark::ClobberMemory();
  }
  std::size_t limited = 0;
  for (float r : take.removed) limited += r > 1e-4f;  // clipped, or left off (redistributed)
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

// One path of the job (lowered to what the CPU has), on the random or the realistic take.
void BM_SolvePath(benchmark::State& state, detail::Isa isa, bool restrict_dofs, bool realistic,
                  bool redistribute = true) {
  Take take(kFrames, realistic);
  const SolveJob job = take.job(kFrames, restrict_dofs, redistribute);
  for (auto _ : state) {
    detail::run_solve(job, isa);
    benchmark::DoNotOptimize(take.position.data());
    benchmark::ClobberMemory();
  }
  std::size_t limited = 0;
  for (float r : take.removed) limited += r > 1e-4f;  // clipped, or left off (redistributed)
  state.counters["limited_joints_%"] = 100.0 * double(limited) / double(take.removed.size());
  if (std::min(isa, detail::best_isa()) != isa) state.SetLabel("CPU lacks this path: ran a narrower one");
  report(state, kFrames);
}

BENCHMARK_CAPTURE(BM_Solve, restricted, true, true);
BENCHMARK_CAPTURE(BM_Solve, restricted_clip, true, false);
BENCHMARK_CAPTURE(BM_Solve, unrestricted, false, true);
BENCHMARK_CAPTURE(BM_SolvePath, avx2_restricted, detail::Isa::avx2, true, false);
BENCHMARK_CAPTURE(BM_SolvePath, avx2_restricted_clip, detail::Isa::avx2, true, false, false);
BENCHMARK_CAPTURE(BM_SolvePath, avx2_unrestricted, detail::Isa::avx2, false, false);
BENCHMARK_CAPTURE(BM_SolvePath, sse2_restricted, detail::Isa::sse2, true, false);
BENCHMARK_CAPTURE(BM_SolvePath, sse2_unrestricted, detail::Isa::sse2, false, false);
BENCHMARK_CAPTURE(BM_SolvePath, scalar_restricted, detail::Isa::scalar, true, false);
BENCHMARK_CAPTURE(BM_SolvePath, scalar_unrestricted, detail::Isa::scalar, false, false);
BENCHMARK_CAPTURE(BM_SolvePath, avx2_restricted_realistic, detail::Isa::avx2, true, true);
BENCHMARK_CAPTURE(BM_SolvePath, avx2_restricted_realistic_clip, detail::Isa::avx2, true, true, false);
BENCHMARK_CAPTURE(BM_SolvePath, sse2_restricted_realistic, detail::Isa::sse2, true, true);
BENCHMARK_CAPTURE(BM_SolvePath, sse2_restricted_realistic_clip, detail::Isa::sse2, true, true, false);
BENCHMARK_CAPTURE(BM_SolvePath, scalar_restricted_realistic, detail::Isa::scalar, true, true);
BENCHMARK_CAPTURE(BM_SolvePath, scalar_restricted_realistic_clip, detail::Isa::scalar, true, true, false);
BENCHMARK(BM_SolveReference);
BENCHMARK(BM_ForwardKinematicsOnly);

}  // namespace

BENCHMARK_MAIN();
