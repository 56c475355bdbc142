// SPDX-License-Identifier: GPL-3.0-or-later
// Forward kinematics on the LOA-1 skeleton, frames per second on one core: the job beside the
// plain scalar matrix reference (equations 19-22 with 4x4 matrices) and a copy probe of the same
// bytes, measured in the same run. BM_FK_Job_FreshOutputs writes into outputs fresh from the
// allocator each time (as a caller making new arrays per call) and counts their page faults.
#include <benchmark/benchmark.h>
#include <sys/resource.h>

#include <cstdlib>
#include <cstring>
#include <random>
#include <string>

#include "body/kinematics_simd.h"  // run_forward_kinematics on a chosen path
#include "bench_support.h"
#include "microcap/body/kinematics.h"
#include "microcap/body/skeleton.h"

namespace {

using namespace microcap;
using bench::loa1;  // bench_support.h

struct Batch {
  std::vector<Quat> local, rot;
  std::vector<Vec3> translation, pos;
  explicit Batch(std::size_t frames) {
    const std::size_t n = frames * loa1().joint_count();
    std::mt19937 rng(7);
    std::normal_distribution<float> normal;
    local.resize(n);
    for (Quat& q : local) q = glm::normalize(Quat(normal(rng), normal(rng), normal(rng), normal(rng)));
    translation.resize(frames);
    for (Vec3& t : translation) t = Vec3(normal(rng), normal(rng), normal(rng));
    rot.resize(n);
    pos.resize(n);
  }
};

// What the job moves per joint and frame: a local rotation in, a world rotation and position out.
constexpr double kBytesPerJoint = sizeof(Quat) + sizeof(Quat) + sizeof(Vec3);

void report(benchmark::State& state, std::size_t frames) {
  const double done = double(state.iterations()) * double(frames);
  state.counters["frames/s"] = benchmark::Counter(done, benchmark::Counter::kIsRate);
  state.counters["joints/s"] =
      benchmark::Counter(done * double(loa1().joint_count()), benchmark::Counter::kIsRate);
  state.counters["bytes/s"] = benchmark::Counter(done * double(loa1().joint_count()) * kBytesPerJoint,
                                                 benchmark::Counter::kIsRate, benchmark::Counter::kIs1024);
}

long minor_page_faults() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_minflt;
}

void BM_FK_Job(benchmark::State& state) {
  const std::size_t frames = std::size_t(state.range(0));
  Batch b(frames);
  ForwardKinematicsJob job{&loa1(), frames, b.local, b.translation, b.rot, b.pos};
  for (auto _ : state) {
    job.Run();
    benchmark::DoNotOptimize(b.pos.data());
    benchmark::ClobberMemory();
  }
  report(state, frames);
}

// Outputs the allocator has just handed out (malloc: big blocks are fresh pages from the kernel,
// returned on free), so the run pays their first-touch page faults. Faults are counted per frame.
void BM_FK_Job_FreshOutputs(benchmark::State& state) {
  const std::size_t frames = std::size_t(state.range(0));
  const std::size_t n = frames * loa1().joint_count();
  Batch b(frames);
  long faults = 0;
  for (auto _ : state) {
    state.PauseTiming();
    auto* rot = static_cast<Quat*>(std::malloc(n * sizeof(Quat)));
    auto* pos = static_cast<Vec3*>(std::malloc(n * sizeof(Vec3)));
    ForwardKinematicsJob job{&loa1(), frames, b.local, b.translation, {rot, n}, {pos, n}};
    const long before = minor_page_faults();
    state.ResumeTiming();
    job.Run();
    benchmark::DoNotOptimize(pos);
    benchmark::ClobberMemory();
    state.PauseTiming();
    faults += minor_page_faults() - before;
    std::free(rot);
    std::free(pos);
    state.ResumeTiming();
  }
  report(state, frames);
  state.counters["faults/frame"] =
      double(faults) / (double(state.iterations()) * double(frames));
}

// The copy probe: the same bytes as the job (local rotations read, world rotations and positions
// written; here the rotations copied into both outputs), into the same pre-touched outputs.
void BM_FK_CopyProbe(benchmark::State& state) {
  const std::size_t frames = std::size_t(state.range(0));
  Batch b(frames);
  const std::size_t n = b.local.size();
  for (auto _ : state) {
    std::memcpy(b.rot.data(), b.local.data(), n * sizeof(Quat));
    std::memcpy(static_cast<void*>(b.pos.data()), b.local.data(), n * sizeof(Vec3));
    benchmark::DoNotOptimize(b.pos.data());
    benchmark::ClobberMemory();
  }
  report(state, frames);
}

// The job held to one path (SSE2 blocks, or the scalar per-frame loop), to compare with the
// widest one BM_FK_Job picks; or the widest without its blocks' software prefetch (prefetch 0),
// which Run() does from detail::kFkPrefetchBytes of batch on: what the prefetch is for.
void BM_FK_Job_Path(benchmark::State& state, detail::Isa isa, int prefetch) {
  const std::size_t frames = std::size_t(state.range(0));
  Batch b(frames);
  ForwardKinematicsJob job{&loa1(), frames, b.local, b.translation, b.rot, b.pos};
  for (auto _ : state) {
    detail::run_forward_kinematics(job, isa, nullptr, prefetch);
    benchmark::DoNotOptimize(b.pos.data());
    benchmark::ClobberMemory();
  }
  report(state, frames);
}

void BM_FK_ScalarReference(benchmark::State& state) {
  const std::size_t frames = std::size_t(state.range(0));
  Batch b(frames);
  for (auto _ : state) {
    forward_kinematics_reference<float>(loa1(), frames, b.local, b.translation, b.rot, b.pos);
    benchmark::DoNotOptimize(b.pos.data());
    benchmark::ClobberMemory();
  }
  report(state, frames);
}

// 256 frames stay in L2, 16 k frames (12 MB in and out) in the last-level cache; 64 k frames
// (48 MB) stream from memory.
BENCHMARK(BM_FK_Job)->Arg(256)->Arg(16384)->Arg(65536);
BENCHMARK_CAPTURE(BM_FK_Job_Path, no_prefetch, detail::Isa::avx2, 0)->Arg(256)->Arg(16384)->Arg(65536);
BENCHMARK(BM_FK_Job_FreshOutputs)->Arg(256)->Arg(65536);
BENCHMARK(BM_FK_CopyProbe)->Arg(256)->Arg(65536);
BENCHMARK_CAPTURE(BM_FK_Job_Path, sse2, detail::Isa::sse2, -1)->Arg(256)->Arg(65536);
BENCHMARK_CAPTURE(BM_FK_Job_Path, scalar, detail::Isa::scalar, -1)->Arg(256)->Arg(65536);
BENCHMARK(BM_FK_ScalarReference)->Arg(256)->Arg(65536);

}  // namespace

BENCHMARK_MAIN();
