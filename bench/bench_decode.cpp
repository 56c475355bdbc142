// SPDX-License-Identifier: GPL-3.0-or-later
// Decode throughput of each protocol in MB/s, beside a memcpy of the same bytes in the same run.
#include <benchmark/benchmark.h>

#include <bit>
#include <cstring>
#include <random>

#include "microcap/protocols/microcap_frame.h"
#include "microcap/protocols/registry.h"
#include "microcap/protocols/xbus.h"

namespace {

using namespace microcap;

constexpr std::size_t kTargetBytes = 1 << 20;

struct CountingSink : SampleSink {
  std::size_t samples = 0;
  void on_sample(const SensorSample&) override { ++samples; }
};

std::vector<std::uint8_t> repeat(const std::vector<std::uint8_t>& unit) {
  std::vector<std::uint8_t> out;
  while (out.size() < kTargetBytes) out.insert(out.end(), unit.begin(), unit.end());
  return out;
}

// One MicroCap frame per sampling instant of a 16-sensor suit.
std::vector<std::uint8_t> microcap_stream() {
  std::vector<std::uint8_t> out;
  for (std::uint16_t c = 0; out.size() < kTargetBytes; ++c) {
    std::vector<mcframe::Record> records(16);
    for (std::uint8_t i = 0; i < 16; ++i) {
      records[i].sensor_id = i;
      records[i].orientation = glm::normalize(Quat(1.0f, 0.001f * c, 0.01f * i, 0.0f));
    }
    const auto f = mcframe::encode_frame(c, c * 1000u, records);
    out.insert(out.end(), f.begin(), f.end());
  }
  return out;
}

// An MTData2 message as an MTi sends it: counter, fine time, float32 quaternion, acceleration,
// rate of turn, status word.
std::vector<std::uint8_t> xbus_stream() {
  std::vector<std::uint8_t> out;
  auto be32 = [](std::vector<std::uint8_t>& v, std::uint32_t x) {
    for (int s = 24; s >= 0; s -= 8) v.push_back(std::uint8_t(x >> s));
  };
  for (std::uint32_t c = 0; out.size() < kTargetBytes; ++c) {
    std::vector<std::uint8_t> p = {0x10, 0x20, 2, std::uint8_t(c >> 8), std::uint8_t(c)};
    p.insert(p.end(), {0x10, 0x60, 4});
    be32(p, c * 100);
    p.insert(p.end(), {0x20, 0x10, 16});
    for (float v : {0.9f, 0.1f, -0.3f, 0.3f}) be32(p, std::bit_cast<std::uint32_t>(v));
    for (std::uint16_t id : {std::uint16_t(0x4020), std::uint16_t(0x8020)}) {
      p.insert(p.end(), {std::uint8_t(id >> 8), std::uint8_t(id), 12});
      for (float v : {0.1f, 9.8f, -0.2f}) be32(p, std::bit_cast<std::uint32_t>(v));
    }
    p.insert(p.end(), {0xE0, 0x20, 4});
    be32(p, 3);
    const auto f = xbus::make_frame(xbus::kMidMtData2, p);
    out.insert(out.end(), f.begin(), f.end());
  }
  return out;
}

// BNO08x UART-RVC: 19-byte frames, AA AA, index, yaw pitch roll, accel, reserved, checksum.
std::vector<std::uint8_t> bno_stream() {
  std::vector<std::uint8_t> out;
  for (std::uint32_t c = 0; out.size() < kTargetBytes; ++c) {
    std::vector<std::uint8_t> f = {0xAA, 0xAA, std::uint8_t(c)};
    for (std::int16_t v : {std::int16_t(c % 18000), std::int16_t(120), std::int16_t(-450),
                           std::int16_t(10), std::int16_t(-20), std::int16_t(1000)}) {
      f.push_back(std::uint8_t(v));
      f.push_back(std::uint8_t(std::uint16_t(v) >> 8));
    }
    f.insert(f.end(), {0, 0, 0});
    std::uint8_t sum = 0;
    for (std::size_t i = 2; i < 18; ++i) sum = std::uint8_t(sum + f[i]);
    f.push_back(sum);
    out.insert(out.end(), f.begin(), f.end());
  }
  return out;
}

void BM_Decode(benchmark::State& state, const char* protocol, std::vector<std::uint8_t> (*make)()) {
  const std::vector<std::uint8_t> bytes = make();
  std::size_t samples = 0;
  for (auto _ : state) {
    auto decoder = make_decoder(protocol, nullptr);
    CountingSink sink;
    decoder->feed(bytes, sink);  // one 1 MiB read, as from a fast serial line or a file
    samples = sink.samples;
    benchmark::DoNotOptimize(sink.samples);
  }
  if (samples == 0) state.SkipWithError("the benchmark stream decoded to nothing");
  state.SetBytesProcessed(std::int64_t(state.iterations() * bytes.size()));
  state.counters["samples/s"] =
      benchmark::Counter(double(state.iterations()) * double(samples), benchmark::Counter::kIsRate);
}

void BM_Memcpy(benchmark::State& state) {
  const std::vector<std::uint8_t> bytes(kTargetBytes, 0x5A);
  std::vector<std::uint8_t> copy(kTargetBytes);
  for (auto _ : state) {
    std::memcpy(copy.data(), bytes.data(), bytes.size());
    benchmark::DoNotOptimize(copy.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(std::int64_t(state.iterations() * bytes.size()));
}

BENCHMARK_CAPTURE(BM_Decode, microcap, "microcap", microcap_stream);
BENCHMARK_CAPTURE(BM_Decode, xbus, "xbus", xbus_stream);
BENCHMARK_CAPTURE(BM_Decode, bno08x_rvc, "bno08x-rvc", bno_stream);
BENCHMARK(BM_Memcpy);

}  // namespace

BENCHMARK_MAIN();
