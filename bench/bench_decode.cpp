// SPDX-License-Identifier: GPL-3.0-or-later
// Decode throughput of each protocol in MB/s, beside a memcpy of the same bytes in the same run.
// SlimeVR, a datagram protocol, is fed one datagram per call as the UDP source does, beside a
// memcpy and a bare recv() of the same datagrams, and served as the source serves trackers
// (feed_datagram() and tick()).
#include <arpa/inet.h>
#include <benchmark/benchmark.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <bit>
#include <chrono>
#include <cmath>
#include <cstring>
#include <random>
#include <span>
#include <vector>

#include "microcap/protocols/microcap.h"
#include "microcap/protocols/registry.h"
#include "microcap/protocols/slimevr.h"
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

// SlimeVR datagrams as trackers send them (../shared/reference/protocols.md, slimevr.h): big-endian
// u32 type | u64 packet number | body, one packet per datagram. `offsets` has each datagram's
// start, and bytes.size() at the end.
struct Datagrams {
  std::vector<std::uint8_t> bytes;
  std::vector<std::size_t> offsets;
  std::size_t count() const { return offsets.size() - 1; }
  std::span<const std::uint8_t> operator[](std::size_t i) const {
    return std::span(bytes).subspan(offsets[i], offsets[i + 1] - offsets[i]);
  }
};

// The mix, sensor ids 0..3: each round one rotation-data datagram (31 bytes) for each of sensors
// 0..3, as a tracker without bundles sends them, then one bundle of rotation data for sensors
// 0..1, 0..2 or 0..3 (a tracker with several IMUs), and every 64 rounds a heartbeat (no body).
Datagrams slimevr_datagrams() {
  auto be = [](std::vector<std::uint8_t>& v, std::uint64_t x, int bytes) {
    for (int i = bytes - 1; i >= 0; --i) v.push_back(std::uint8_t(x >> (8 * i)));
  };
  // Rotation data body: u8 sensor id, u8 data type, f32 x y z w, u8 accuracy.
  auto rotation_body = [&](std::vector<std::uint8_t>& v, std::uint8_t sensor, std::uint64_t n) {
    const float a = 0.0005f * float(n) + 0.3f * sensor;
    const float x = 0.1f * std::sin(a), y = 0.2f * std::cos(a), z = 0.05f * sensor;
    const float w = std::sqrt(1.0f - x * x - y * y - z * z);
    v.push_back(sensor);
    v.push_back(1);  // data type (not interpreted by the decoder)
    for (float c : {x, y, z, w}) be(v, std::bit_cast<std::uint32_t>(c), 4);
    v.push_back(3);  // accuracy
  };
  Datagrams d;
  std::uint64_t number = 1;
  auto begin = [&](std::uint32_t type) {
    d.offsets.push_back(d.bytes.size());
    be(d.bytes, type, 4);
    be(d.bytes, number++, 8);
  };
  for (std::uint64_t round = 0; d.bytes.size() < kTargetBytes; ++round) {
    for (std::uint8_t sensor = 0; sensor < 4; ++sensor) {
      begin(slimevr::kRotationData);
      rotation_body(d.bytes, sensor, round);
    }
    begin(slimevr::kBundle);
    const std::uint8_t in_bundle = std::uint8_t(2 + round % 3);
    for (std::uint8_t sensor = 0; sensor < in_bundle; ++sensor) {
      be(d.bytes, slimevr::kInnerHeaderSize + slimevr::kRotationBodySize, 2);  // u16 length
      be(d.bytes, slimevr::kRotationData, 4);  // inner packet: type, no packet number
      rotation_body(d.bytes, sensor, round);
    }
    if (round % 64 == 0) begin(slimevr::kHeartbeat);
  }
  d.offsets.push_back(d.bytes.size());
  return d;
}

// One feed() per datagram, as the UDP source calls it after each recv.
void BM_DecodeDatagrams(benchmark::State& state) {
  const Datagrams d = slimevr_datagrams();
  std::size_t samples = 0;
  DecodeStats stats;
  for (auto _ : state) {
    auto decoder = make_decoder("slimevr", nullptr);
    CountingSink sink;
    for (std::size_t i = 0; i < d.count(); ++i) decoder->feed(d[i], sink);
    samples = sink.samples;
    stats = decoder->stats();
    benchmark::DoNotOptimize(sink.samples);
  }
  std::uint64_t dropped = 0;
  for (std::uint64_t n : stats.dropped) dropped += n;
  if (samples == 0 || dropped != 0 || stats.frames != d.count()) {
    state.SkipWithError("the benchmark datagrams do not all decode");
  }
  state.SetBytesProcessed(std::int64_t(state.iterations() * d.bytes.size()));
  state.counters["samples/s"] =
      benchmark::Counter(double(state.iterations()) * double(samples), benchmark::Counter::kIsRate);
  state.counters["datagrams/s"] = benchmark::Counter(double(state.iterations()) * double(d.count()),
                                                     benchmark::Counter::kIsRate);
}

// What the UDP source does per datagram for SlimeVR: feed_datagram() (decoding, answering, the
// tracker's status) and tick() (keep-alives due), from 4 trackers, the clock moving 1 ms a
// datagram; the messages go to a sink that drops them.
void BM_ServeDatagrams(benchmark::State& state) {
  struct Drop : MessageSink {
    std::uint64_t sent = 0;
    bool send(std::uint32_t, std::span<const std::uint8_t>) override { return ++sent, true; }
  };
  const Datagrams d = slimevr_datagrams();
  std::size_t samples = 0;
  for (auto _ : state) {
    auto decoder = make_decoder("slimevr", nullptr);
    CountingSink sink;
    Drop messages;
    for (std::size_t i = 0; i < d.count(); ++i) {
      const std::int64_t now_ns = std::int64_t(i) * 1'000'000;
      decoder->feed_datagram(d[i], std::uint32_t(i & 3), now_ns, sink, messages);
      decoder->tick(now_ns, sink, messages);
    }
    samples = sink.samples;
    benchmark::DoNotOptimize(messages.sent);
  }
  if (samples == 0) state.SkipWithError("the benchmark datagrams do not all decode");
  state.SetBytesProcessed(std::int64_t(state.iterations() * d.bytes.size()));
  state.counters["datagrams/s"] = benchmark::Counter(double(state.iterations()) * double(d.count()),
                                                     benchmark::Counter::kIsRate);
}

// The least a recv does per datagram: copy it into the reader's buffer.
void BM_MemcpyDatagrams(benchmark::State& state) {
  const Datagrams d = slimevr_datagrams();
  std::vector<std::uint8_t> buffer(1 << 16);  // the source's read buffer
  for (auto _ : state) {
    for (std::size_t i = 0; i < d.count(); ++i) {
      const auto g = d[i];
      std::memcpy(buffer.data(), g.data(), g.size());
      benchmark::DoNotOptimize(buffer.data());
      benchmark::ClobberMemory();
    }
  }
  state.SetBytesProcessed(std::int64_t(state.iterations() * d.bytes.size()));
  state.counters["datagrams/s"] = benchmark::Counter(double(state.iterations()) * double(d.count()),
                                                     benchmark::Counter::kIsRate);
}

// A bare recvfrom() of the same datagrams from a loopback UDP socket, as UdpTransport reads them
// (without its poll()). Each iteration queues a batch untimed, then times receiving it.
void BM_RecvDatagrams(benchmark::State& state) {
  const Datagrams d = slimevr_datagrams();
  const int rx = ::socket(AF_INET, SOCK_DGRAM, 0), tx = ::socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = 0;
  ::inet_pton(AF_INET, "127.0.0.1", &addr.sin_addr);
  socklen_t len = sizeof addr;
  const int size = 4 << 20;
  ::setsockopt(rx, SOL_SOCKET, SO_RCVBUF, &size, sizeof size);
  if (rx < 0 || tx < 0 || ::bind(rx, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0 ||
      ::getsockname(rx, reinterpret_cast<sockaddr*>(&addr), &len) != 0 ||
      ::connect(tx, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    state.SkipWithError("no loopback UDP socket");
    return;
  }
  constexpr std::size_t kBatch = 256;
  std::vector<std::uint8_t> buffer(1 << 16);
  std::size_t next = 0, received = 0, bytes = 0;
  for (auto _ : state) {
    for (std::size_t k = 0; k < kBatch; ++k, next = (next + 1) % d.count()) {
      const auto g = d[next];
      ::send(tx, g.data(), g.size(), 0);
    }
    const auto start = std::chrono::steady_clock::now();
    for (std::size_t k = 0; k < kBatch; ++k) {
      sockaddr_in peer{};
      socklen_t peer_len = sizeof peer;
      const ssize_t n = ::recvfrom(rx, buffer.data(), buffer.size(), MSG_DONTWAIT,
                                   reinterpret_cast<sockaddr*>(&peer), &peer_len);
      if (n < 0) break;  // the kernel dropped some: counted by what arrived
      ++received;
      bytes += std::size_t(n);
    }
    state.SetIterationTime(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  ::close(rx);
  ::close(tx);
  if (received < state.iterations() * kBatch) state.SkipWithError("loopback dropped datagrams");
  state.SetBytesProcessed(std::int64_t(bytes));
  state.counters["datagrams/s"] = benchmark::Counter(double(received), benchmark::Counter::kIsRate);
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
BENCHMARK(BM_DecodeDatagrams)->Name("BM_Decode/slimevr_datagrams");
BENCHMARK(BM_ServeDatagrams)->Name("BM_Serve/slimevr_datagrams");
BENCHMARK(BM_MemcpyDatagrams)->Name("BM_Memcpy/slimevr_datagrams");
BENCHMARK(BM_RecvDatagrams)->Name("BM_Recv/slimevr_datagrams")->UseManualTime();

}  // namespace

BENCHMARK_MAIN();
