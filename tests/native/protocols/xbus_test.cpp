// SPDX-License-Identifier: GPL-3.0-or-later
// The Xbus decoder on real captures from an Xsens MTi-G-710 (../shared/data/xsens_xbus), against
// the values decoded independently in their output.golden and the frames in messages.golden.
#include "microcap/protocols/registry.h"
#include "microcap/protocols/xbus.h"

#include <gtest/gtest.h>

#include "decoder_support.h"

#include <bit>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <sstream>

#include "test_support.h"

namespace microcap::xbus {
namespace {

std::string shared_capture(const std::string& name) {
  return std::string(MICROCAP_SOURCE_DIR) + "/../shared/data/xsens_xbus/" + name;
}

#define REQUIRE_CAPTURE(dir)                                                               \
  if (!std::filesystem::is_directory(shared_capture(dir))) {                                \
    GTEST_SKIP() << "real Xsens captures not present: " << shared_capture(dir)              \
                 << " is missing (../shared beside the project)";                           \
  }

std::vector<std::uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// output.golden: blank-line separated messages; each field a line "Name:" and values indented,
// "Key:value" or a bare value.
using GoldenMessage = std::map<std::string, std::vector<std::string>>;
std::vector<GoldenMessage> read_golden(const std::string& path) {
  std::ifstream in(path);
  std::vector<GoldenMessage> out;
  GoldenMessage current;
  std::string field, line;
  while (std::getline(in, line)) {
    if (line.empty()) {
      if (!current.empty()) out.push_back(std::move(current));
      current.clear();
      continue;
    }
    if (line[0] != ' ') {
      field = line.substr(0, line.rfind(':'));
      current[field];
    } else {
      std::string v = line.substr(line.find_first_not_of(' '));
      if (auto colon = v.find(':'); colon != std::string::npos && colon < 3) v = v.substr(colon + 1);
      current[field].push_back(v);
    }
  }
  if (!current.empty()) out.push_back(std::move(current));
  return out;
}

std::vector<double> numbers(const GoldenMessage& m, const std::string& prefix) {
  for (const auto& [k, v] : m) {
    if (k.rfind(prefix, 0) == 0) {
      std::vector<double> out;
      for (const std::string& s : v) out.push_back(std::stod(s));
      return out;
    }
  }
  return {};
}

using testing::Collector;

Collector decode_all(const std::vector<std::uint8_t>& bytes, std::size_t chunk = 0,
                     unsigned seed = 0, DecodeStats* stats = nullptr) {
  return testing::decode_in_chunks<XbusDecoder>(bytes, chunk, seed, stats, 64);
}

double quat_mismatch(const Quat& ours, const std::vector<double>& wxyz) {
  // q and -q are the same rotation; compare componentwise against the closer sign.
  const double s = (ours.w * wxyz[0] + ours.x * wxyz[1] + ours.y * wxyz[2] + ours.z * wxyz[3]) < 0 ? -1 : 1;
  return std::max({std::abs(s * ours.w - wxyz[0]), std::abs(s * ours.x - wxyz[1]),
                   std::abs(s * ours.y - wxyz[2]), std::abs(s * ours.z - wxyz[3])});
}

TEST(Xbus, MakesTheReferenceFrames) {
  EXPECT_EQ(make_frame(kMidGoToConfig), (std::vector<std::uint8_t>{0xFA, 0xFF, 0x30, 0x00, 0xD1}));
  EXPECT_EQ(make_frame(kMidGoToMeasurement),
            (std::vector<std::uint8_t>{0xFA, 0xFF, 0x10, 0x00, 0xF1}));
  // What the source sends a device after every open, so that MTData2 flows.
  EXPECT_EQ(XbusDecoder().wake_command(), make_frame(kMidGoToMeasurement));
  // A datagram of Xbus is decoded as bytes and owes its sender nothing.
  struct Messages : MessageSink {
    int sent = 0;
    bool send(std::uint32_t, std::span<const std::uint8_t>) override { return ++sent, true; }
  } messages;
  XbusDecoder decoder;
  Collector c;
  decoder.feed_datagram(make_frame(kMidGoToMeasurement), 3, 1000, c, messages);
  decoder.tick(5'000'000'000, c, messages);
  EXPECT_EQ(messages.sent, 0);
  EXPECT_TRUE(decoder.peers().empty());
  EXPECT_EQ(decoder.stats().frames, 1u);
}

TEST(Xbus, DecodesTheReferenceMti300Frame) {
  const std::vector<std::uint8_t> frame = {
      0xFA, 0xFF, 0x36, 0x26, 0x10, 0x20, 0x02, 0x46, 0x82, 0x10, 0x60, 0x04, 0x01, 0xC4, 0xFC,
      0x3E, 0x20, 0x10, 0x10, 0x3F, 0x71, 0xCE, 0x6C, 0xBE, 0xA5, 0x6B, 0xCF, 0x3C, 0x61, 0x3B,
      0xD8, 0xBD, 0x69, 0x1D, 0x25, 0xE0, 0x20, 0x04, 0x00, 0x40, 0x00, 0x03, 0x12};
  const Collector c = decode_all(frame, frame.size());
  ASSERT_EQ(c.samples.size(), 1u);
  const SensorSample& s = c.samples[0];
  EXPECT_EQ(s.counter, 18050u);
  EXPECT_DOUBLE_EQ(s.device_time_s, 29686846 / 10000.0);
  EXPECT_LT(quat_mismatch(s.orientation, {0.944556, -0.323088, 0.013747, -0.056913}), 1e-6);
  EXPECT_EQ(s.world, SensorWorld::enu);
  EXPECT_TRUE(s.has(SensorSample::kStatus));
}

class XbusCapture : public ::testing::TestWithParam<const char*> {};

TEST_P(XbusCapture, FramesMatchMessagesGolden) {
  REQUIRE_CAPTURE(GetParam());
  const std::string dir = GetParam();
  std::vector<std::string> expected;
  {
    std::ifstream in(shared_capture(dir + "/messages.golden"));
    for (std::string line; std::getline(in, line);) {
      if (!line.empty()) expected.push_back(line);
    }
  }
  std::vector<std::string> got;
  XbusDecoder decoder;
  decoder.set_frame_observer(
      [](void* user, std::uint8_t mid, std::span<const std::uint8_t> data) {
        std::ostringstream hex;
        for (std::uint8_t b : make_frame(mid, data)) {
          hex << "0123456789abcdef"[b >> 4] << "0123456789abcdef"[b & 15];
        }
        static_cast<std::vector<std::string>*>(user)->push_back(hex.str());
      },
      &got);
  Collector c;
  decoder.feed(read_bytes(shared_capture(dir + "/output.bin")), c);
  EXPECT_EQ(got, expected);
  EXPECT_EQ(decoder.stats().frames, expected.size());
  EXPECT_EQ(decoder.stats().garbage_bytes, 0u);
}

TEST_P(XbusCapture, SamplesMatchOutputGolden) {
  REQUIRE_CAPTURE(GetParam());
  const std::string dir = GetParam();
  const auto golden = read_golden(shared_capture(dir + "/output.golden"));
  ASSERT_EQ(golden.size(), 100u);
  DecodeStats stats;
  const Collector c = decode_all(read_bytes(shared_capture(dir + "/output.bin")), 0, 1, &stats);
  std::size_t k = 0, with_orientation = 0;
  double worst = 0;
  for (const GoldenMessage& m : golden) {
    const auto q = numbers(m, "Quaternion(");
    const auto r = numbers(m, "RotationMatrix(");
    const auto e = numbers(m, "EulerAngles(");
    if (q.empty() && r.empty() && e.empty()) continue;
    ++with_orientation;
    ASSERT_LT(k, c.samples.size());
    const SensorSample& s = c.samples[k++];
    EXPECT_EQ(s.counter, std::stoul(m.at("PacketCounter")[0]));
    EXPECT_DOUBLE_EQ(s.device_time_s, std::stod(m.at("SampleTimeFine")[0]) / 10000.0);
    EXPECT_EQ(s.world, SensorWorld::enu);
    if (!q.empty()) worst = std::max(worst, quat_mismatch(s.orientation, q));
  }
  EXPECT_EQ(c.samples.size(), with_orientation) << "one sample per message with an orientation";
  EXPECT_LT(worst, 1e-6);
  EXPECT_EQ(stats.other_messages + stats.samples, 100u);
  EXPECT_EQ(stats.drops(DropReason::bad_checksum), 0u);
}

INSTANTIATE_TEST_SUITE_P(RealCaptures, XbusCapture, ::testing::Values("testdata1", "testdata5"));

// Every MTData2 payload of a capture, in order.
std::vector<std::vector<std::uint8_t>> mtdata2_payloads(const std::string& dir) {
  std::vector<std::vector<std::uint8_t>> out;
  XbusDecoder decoder;
  decoder.set_frame_observer(
      [](void* user, std::uint8_t mid, std::span<const std::uint8_t> data) {
        if (mid == kMidMtData2) {
          static_cast<std::vector<std::vector<std::uint8_t>>*>(user)->emplace_back(data.begin(),
                                                                                   data.end());
        }
      },
      &out);
  Collector c;
  decoder.feed(read_bytes(shared_capture(dir + "/output.bin")), c);
  return out;
}

TEST(Xbus, RotationMatrixGivesTheSameOrientationAsTheQuaternion) {
  REQUIRE_CAPTURE("testdata5");
  const auto golden = read_golden(shared_capture("testdata5/output.golden"));
  const auto payloads = mtdata2_payloads("testdata5");
  ASSERT_EQ(payloads.size(), golden.size());
  int compared = 0;
  for (std::size_t i = 0; i < golden.size(); ++i) {
    const auto q = numbers(golden[i], "Quaternion(");
    const auto r = numbers(golden[i], "RotationMatrix(");
    if (q.empty() || r.empty()) continue;
    MtData2 m;
    ASSERT_TRUE(parse_mtdata2(payloads[i], m));
    ASSERT_TRUE(m.rotation_matrix);
    for (int k = 0; k < 9; ++k) EXPECT_NEAR((*m.rotation_matrix)[std::size_t(k)], r[std::size_t(k)], 1e-6);
    m.quaternion.reset();  // orientation from the matrix alone
    const auto from_matrix = orientation_of(m);
    ASSERT_TRUE(from_matrix);
    EXPECT_LT(quat_mismatch(*from_matrix, q), 1e-6) << "message " << i;
    ++compared;
  }
  EXPECT_EQ(compared, 92);
}

TEST(Xbus, EulerAnglesRoundTripThroughTheQuaternion) {
  REQUIRE_CAPTURE("testdata1");
  const auto golden = read_golden(shared_capture("testdata1/output.golden"));
  const auto payloads = mtdata2_payloads("testdata1");
  ASSERT_EQ(payloads.size(), golden.size());
  int compared = 0;
  for (std::size_t i = 0; i < golden.size(); ++i) {
    const auto e = numbers(golden[i], "EulerAngles(");
    if (e.empty()) continue;
    MtData2 m;
    ASSERT_TRUE(parse_mtdata2(payloads[i], m));
    for (int k = 0; k < 3; ++k) EXPECT_NEAR((*m.euler_deg)[std::size_t(k)], e[std::size_t(k)], 1e-6);
    const auto q = orientation_of(m);
    ASSERT_TRUE(q);
    // Back to roll, pitch, yaw from R = Rz(yaw) Ry(pitch) Rx(roll).
    const glm::dmat3 R = glm::mat3_cast(DQuat(*q));
    const double deg = 180.0 / M_PI;
    EXPECT_NEAR(std::atan2(R[1][2], R[2][2]) * deg, e[0], 1e-4);
    EXPECT_NEAR(-std::asin(R[0][2]) * deg, e[1], 1e-4);
    EXPECT_NEAR(std::atan2(R[0][1], R[0][0]) * deg, e[2], 1e-4);
    ++compared;
  }
  EXPECT_EQ(compared, 95);
}

TEST(Xbus, AnyChunkingGivesTheSameSamplesAndStatistics) {
  REQUIRE_CAPTURE("testdata5");
  const auto bytes = read_bytes(shared_capture("testdata5/output.bin"));
  DecodeStats whole_stats, stats;
  const Collector whole = decode_all(bytes, bytes.size(), 0, &whole_stats);
  for (std::size_t chunk : {std::size_t(1), std::size_t(2), std::size_t(7), std::size_t(0)}) {
    for (unsigned seed = 0; seed < (chunk ? 1u : 5u); ++seed) {
      const Collector c = decode_all(bytes, chunk, seed, &stats);
      ASSERT_EQ(c.samples.size(), whole.samples.size()) << "chunk " << chunk;
      for (std::size_t i = 0; i < c.samples.size(); ++i) {
        const SensorSample &a = c.samples[i], &b = whole.samples[i];
        ASSERT_TRUE(a.orientation == b.orientation && a.counter == b.counter &&
                    a.device_time_s == b.device_time_s && a.fields == b.fields &&
                    a.acceleration == b.acceleration && a.angular_rate == b.angular_rate &&
                    a.status == b.status)
            << "sample " << i << ", chunk " << chunk;
      }
      EXPECT_EQ(stats.frames, whole_stats.frames);
      EXPECT_EQ(stats.dropped, whole_stats.dropped);
    }
  }
}

TEST(Xbus, ACorruptedFrameCostsOnlyItself) {
  REQUIRE_CAPTURE("testdata5");
  auto bytes = read_bytes(shared_capture("testdata5/output.bin"));
  const Collector clean = decode_all(bytes, bytes.size());
  // Corrupt one byte in the middle of the 11th frame (frames are laid end to end).
  std::size_t pos = 0;
  for (int frame = 0; frame < 10; ++frame) {
    const std::size_t len = bytes[pos + 3];
    pos += 4 + len + 1;
  }
  bytes[pos + 20] ^= 0x5A;
  DecodeStats stats;
  const Collector c = decode_all(bytes, 0, 3, &stats);
  EXPECT_EQ(c.samples.size(), clean.samples.size() - 1);
  EXPECT_GE(stats.drops(DropReason::bad_checksum), 1u);
  EXPECT_EQ(stats.frames, 99u);
  // Garbage between frames and a torn frame at the end lose nothing else.
  auto noisy = read_bytes(shared_capture("testdata5/output.bin"));
  const std::vector<std::uint8_t> junk = {0x00, 0xFA, 0x13, 0xFA, 0xFF, 0x36, 0x99, 0x42};
  noisy.insert(noisy.begin() + std::ptrdiff_t(pos), junk.begin(), junk.end());
  noisy.insert(noisy.begin(), junk.begin(), junk.end());
  noisy.resize(noisy.size() - 5);  // the last frame is cut short
  const Collector n = decode_all(noisy, 0, 4, &stats);
  EXPECT_EQ(n.samples.size(), clean.samples.size() - 1) << "only the torn last frame is missing";
  EXPECT_GT(stats.garbage_bytes, 0u);
}

// MTData2 items of each precision, built here from the layout in docs/protocols.md.
std::vector<std::uint8_t> quaternion_item(unsigned precision, const std::array<double, 4>& wxyz) {
  std::vector<std::uint8_t> item = {0x20, std::uint8_t(0x10 | precision), 0};
  for (double v : wxyz) {
    auto put32 = [&](std::uint32_t u) {
      for (int s = 24; s >= 0; s -= 8) item.push_back(std::uint8_t(u >> s));
    };
    switch (precision) {
      case 0: put32(std::bit_cast<std::uint32_t>(float(v))); break;
      case 1: put32(std::uint32_t(std::int32_t(std::lround(v * (1 << 20))))); break;
      case 2: {
        const double whole = std::floor(v);
        put32(std::uint32_t(std::llround((v - whole) * 4294967296.0)));
        const auto i16 = std::uint16_t(std::int16_t(whole));
        item.push_back(std::uint8_t(i16 >> 8));
        item.push_back(std::uint8_t(i16));
        break;
      }
      default: {
        const auto u = std::bit_cast<std::uint64_t>(v);
        put32(std::uint32_t(u >> 32));
        put32(std::uint32_t(u));
      }
    }
  }
  item[2] = std::uint8_t(item.size() - 3);
  return item;
}

TEST(Xbus, AllFourPrecisions) {
  const std::array<double, 4> wxyz = {0.5, -0.5, 0.5, -0.5};
  const std::array<double, 4> tiny = {0.9999, 0.0123456, -0.0101, 0.000123};
  const double resolution[4] = {1e-7, 1.0 / (1 << 20), 1.0 / 4294967296.0, 1e-15};
  for (unsigned p = 0; p < 4; ++p) {
    for (const auto& v : {wxyz, tiny}) {
      MtData2 m;
      ASSERT_TRUE(parse_mtdata2(quaternion_item(p, v), m)) << "precision " << p;
      for (int k = 0; k < 4; ++k) {
        EXPECT_NEAR((*m.quaternion)[std::size_t(k)], v[std::size_t(k)], resolution[p]) << p;
      }
    }
  }
  // A quaternion item whose size does not fit its precision is a malformed frame.
  auto bad = quaternion_item(2, wxyz);
  bad[2] = 16;
  bad.resize(3 + 16);
  MtData2 m;
  EXPECT_FALSE(parse_mtdata2(bad, m));
}

TEST(Xbus, ExtendedLengthFramesAndBadPayloads) {
  // A 300-byte payload needs the extended length; unknown items are skipped by their size.
  std::vector<std::uint8_t> payload = {0x70, 0x10, 0xFF};  // an unknown item of 255 bytes
  payload.resize(3 + 255, 0xAB);
  const auto q = quaternion_item(3, {1, 0, 0, 0});
  payload.insert(payload.end(), q.begin(), q.end());
  ASSERT_GT(payload.size(), 255u);
  const auto frame = make_frame(kMidMtData2, payload);
  ASSERT_EQ(frame[3], 0xFF);
  Collector c = decode_all(frame, 3);
  ASSERT_EQ(c.samples.size(), 1u);
  EXPECT_EQ(c.samples[0].orientation, Quat(1, 0, 0, 0));
  EXPECT_FALSE(c.samples[0].has(SensorSample::kCounter));

  // An item that runs past the payload: the frame is dropped as malformed, the next one decodes.
  std::vector<std::uint8_t> stream = make_frame(kMidMtData2, std::vector<std::uint8_t>{0x20, 0x10, 0x10, 1, 2});
  stream.insert(stream.end(), frame.begin(), frame.end());
  DecodeStats stats;
  c = decode_all(stream, 0, 5, &stats);
  EXPECT_EQ(c.samples.size(), 1u);
  EXPECT_EQ(stats.drops(DropReason::malformed), 1u);
  // A zero quaternion is refused, not emitted.
  c = decode_all(make_frame(kMidMtData2, quaternion_item(0, {0, 0, 0, 0})), 0, 6, &stats);
  EXPECT_TRUE(c.samples.empty());
  EXPECT_EQ(stats.drops(DropReason::bad_orientation), 1u);
}

// Device discovery (io/devices.cpp) suggests a protocol for a USB vendor only through the
// registry: Xsens devices get Xbus at the MTi's default 115200 baud, other vendors nothing.
TEST(Xbus, TheRegistrySuggestsItForXsensDevices) {
  const ProtocolInfo* xsens = protocol_of_usb_vendor(kUsbVendorXsens);
  ASSERT_NE(xsens, nullptr);
  EXPECT_STREQ(xsens->name, "xbus");
  EXPECT_EQ(xsens->suggested_baud, 115200);
  EXPECT_TRUE(xsens->byte_stream);
  EXPECT_EQ(protocol_of_usb_vendor(0x0403), nullptr) << "an FTDI bridge can carry any protocol";
  EXPECT_EQ(protocol_of_usb_vendor(0), nullptr);
}

}  // namespace
}  // namespace microcap::xbus
