// SPDX-License-Identifier: GPL-3.0-or-later
// The SlimeVR tracker protocol decoder against the layout in ../shared/reference/protocols.md.
#include "microcap/protocols/slimevr.h"

#include <gtest/gtest.h>

#include "decoder_support.h"
#include "slimevr_bytes.h"

#include <bit>
#include <cmath>
#include <limits>
#include <optional>
#include <string>

#include "microcap/protocols/registry.h"

namespace microcap::slimevr {
namespace {

using testing::Collector;

struct Fed {
  Collector c;
  DecodeStats stats;
};
// Feeds each datagram with its own feed() call, as the UDP transport does.
Fed feed_datagrams(std::initializer_list<Bytes> datagrams) {
  SlimeVrDecoder decoder;
  Fed f;
  for (const Bytes& d : datagrams) decoder.feed(d, f.c);
  f.stats = decoder.stats();
  return f;
}

Quat about(const Vec3& axis, double degrees) {
  return from_axis_angle(axis, float(degrees * M_PI / 180.0));
}

TEST(SlimeVr, DecodesAHandWrittenRotationPacket) {
  // Type 17, packet number 42, sensor 1, data type 1, q = 90 degrees about +Z
  // (x 0, y 0, z = w = 0.70710677 = 0x3F3504F3), accuracy 3.
  const Bytes datagram = {0x00, 0x00, 0x00, 0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
                          0x2A, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
                          0x3F, 0x35, 0x04, 0xF3, 0x3F, 0x35, 0x04, 0xF3, 0x03};
  ASSERT_EQ(datagram.size(), 31u) << "31 bytes with the header, as protocols.md says";
  EXPECT_EQ(packet(kRotationData, 42, rotation_body(1, 0, 0, 0.70710677f, 0.70710677f)), datagram);
  const Fed f = feed_datagrams({datagram});
  ASSERT_EQ(f.c.samples.size(), 1u);
  const SensorSample& s = f.c.samples[0];
  EXPECT_EQ(s.sensor_id, 1u);
  EXPECT_EQ(s.counter, 42u);
  EXPECT_EQ(s.status, 3u);
  EXPECT_EQ(s.fields, SensorSample::kCounter | SensorSample::kStatus) << "no device time";
  EXPECT_EQ(s.world, SensorWorld::unknown);
  EXPECT_LT(angle_between(s.orientation, about(Vec3(0, 0, 1), 90)), 1e-6f);
  EXPECT_EQ(f.stats.frames, 1u);
  EXPECT_EQ(f.stats.samples, 1u);
  EXPECT_EQ(f.stats.bytes, 31u);
  EXPECT_EQ(f.stats.other_messages, 0u);
  EXPECT_TRUE(f.c.drops.empty());
}

TEST(SlimeVr, QuaternionComponentOrderAndLargeNumbers) {
  // x, y, z, w on the wire, each distinct, so any swap shows; a packet number above 2^32.
  const Quat q = glm::normalize(Quat(0.9f, 0.1f, -0.2f, 0.3f));  // w first in glm's constructor
  const std::uint64_t number = 0x0123456789ABCDEFull;
  const Fed f = feed_datagrams({packet(kRotationData, number, rotation_body(200, q, 255))});
  ASSERT_EQ(f.c.samples.size(), 1u);
  const SensorSample& s = f.c.samples[0];
  EXPECT_NEAR(s.orientation.x, q.x, 1e-6f);
  EXPECT_NEAR(s.orientation.y, q.y, 1e-6f);
  EXPECT_NEAR(s.orientation.z, q.z, 1e-6f);
  EXPECT_NEAR(s.orientation.w, q.w, 1e-6f);
  EXPECT_EQ(s.counter, number);
  EXPECT_EQ(s.sensor_id, 200u);
  EXPECT_EQ(s.status, 255u);
  // A non-unit quaternion is normalised; a longer body (fields this decoder does not read) is fine.
  Bytes body = rotation_body(0, 0, 0, 0, 2);
  body.push_back(0x77);
  const Fed g = feed_datagrams({packet(kRotationData, 1, body)});
  ASSERT_EQ(g.c.samples.size(), 1u);
  EXPECT_EQ(g.c.samples[0].orientation, Quat(1, 0, 0, 0));
}

TEST(SlimeVr, BundleWithTwoRotationsAndAHeartbeat) {
  Bytes bundle = header(kBundle, 7);
  put_inner(bundle, kRotationData, rotation_body(0, about(Vec3(1, 0, 0), 30), 1));
  put_inner(bundle, kHeartbeat);
  put_inner(bundle, kRotationData, rotation_body(1, about(Vec3(0, 1, 0), -60), 2));
  ASSERT_EQ(bundle.size(), 12u + 2 * (2 + 4 + 19) + (2 + 4));
  const Fed f = feed_datagrams({bundle});
  ASSERT_EQ(f.c.samples.size(), 2u);
  EXPECT_EQ(f.c.samples[0].sensor_id, 0u);
  EXPECT_EQ(f.c.samples[1].sensor_id, 1u);
  for (const SensorSample& s : f.c.samples) EXPECT_EQ(s.counter, 7u) << "the bundle's number";
  EXPECT_EQ(f.c.samples[0].status, 1u);
  EXPECT_EQ(f.c.samples[1].status, 2u);
  EXPECT_LT(angle_between(f.c.samples[0].orientation, about(Vec3(1, 0, 0), 30)), 1e-6f);
  EXPECT_LT(angle_between(f.c.samples[1].orientation, about(Vec3(0, 1, 0), -60)), 1e-6f);
  EXPECT_EQ(f.stats.frames, 1u);
  EXPECT_EQ(f.stats.other_messages, 1u);
  EXPECT_TRUE(f.c.drops.empty());
  // An empty bundle is valid and carries nothing.
  const Fed e = feed_datagrams({header(kBundle, 8)});
  EXPECT_EQ(e.stats.frames, 1u);
  EXPECT_EQ(e.stats.other_messages, 1u);
  EXPECT_TRUE(e.c.drops.empty());
}

TEST(SlimeVr, OtherPacketsAreCounted) {
  Bytes handshake_body;
  for (int i = 0; i < 7; ++i) put32(handshake_body, std::uint32_t(i));
  handshake_body.push_back(3);
  handshake_body.insert(handshake_body.end(), {'1', '.', '0', 1, 2, 3, 4, 5, 6});
  Bytes accel;
  for (float v : {0.0f, 0.0f, 9.8f}) putf(accel, v);
  const Fed f = feed_datagrams({packet(kHeartbeat, 1), packet(kHandshake, 0, handshake_body),
                                packet(kAccel, 2, accel), packet(kBattery, 3, Bytes(8, 0)),
                                packet(kSensorInfo, 4, {0, 1, 2}), packet(99, 5, {1, 2})});
  EXPECT_TRUE(f.c.samples.empty());
  EXPECT_EQ(f.stats.other_messages, 6u);
  EXPECT_EQ(f.stats.frames, 6u);
  EXPECT_TRUE(f.c.drops.empty());
}

TEST(SlimeVr, TruncatedDatagramsAreMalformed) {
  const Bytes full = packet(kRotationData, 9, rotation_body(0, about(Vec3(0, 0, 1), 10)));
  SlimeVrDecoder decoder;
  Collector c;
  for (std::size_t size = 1; size < full.size(); ++size) {
    decoder.feed(std::span(full).first(size), c);
  }
  EXPECT_TRUE(c.samples.empty());
  EXPECT_EQ(decoder.stats().drops(DropReason::malformed), 30u);
  ASSERT_EQ(c.drops.size(), 30u);
  for (std::size_t i = 0; i < c.drops.size(); ++i) {
    EXPECT_EQ(c.drops[i].first, DropReason::malformed);
    EXPECT_EQ(c.drops[i].second, i + 1) << "the whole datagram is lost";
  }
  EXPECT_EQ(decoder.stats().frames, 0u);
  // The whole datagram after the broken ones decodes: each datagram stands alone.
  decoder.feed(full, c);
  EXPECT_EQ(c.samples.size(), 1u);
  // An empty feed is no datagram: nothing is counted.
  decoder.feed({}, c);
  EXPECT_EQ(decoder.stats().drops(DropReason::malformed), 30u);
  EXPECT_EQ(decoder.stats().frames, 1u);
  EXPECT_EQ(decoder.stats().bytes, 30u * 31u / 2u + 31u);
}

TEST(SlimeVr, BadBundleLengthsDropTheWholeBundle) {
  const Bytes good_body = rotation_body(0, about(Vec3(0, 0, 1), 10));
  Bytes start = header(kBundle, 3);
  put_inner(start, kRotationData, good_body);  // a good rotation first: it must not be emitted
  std::vector<std::pair<const char*, Bytes>> bad;
  {
    Bytes b = start;
    put_inner(b, kRotationData, good_body, 24);  // one byte more than is there
    bad.emplace_back("length overruns the datagram", b);
  }
  {
    Bytes b = start;
    b.push_back(0x00);  // half a length
    bad.emplace_back("a dangling length byte", b);
  }
  {
    Bytes b = start;
    put16(b, 3);  // shorter than the inner type
    b.insert(b.end(), {0, 0, 0});
    bad.emplace_back("a length shorter than the type", b);
  }
  {
    Bytes b = start;
    put_inner(b, kRotationData, Bytes(good_body.begin(), good_body.end() - 1));
    bad.emplace_back("a rotation body one byte short", b);
  }
  {
    Bytes b = start;
    put_inner(b, kBundle, Bytes(8, 0));
    bad.emplace_back("a bundle inside a bundle", b);
  }
  {
    Bytes b = header(kBundle, 3);
    put16(b, 0xFFFF);
    bad.emplace_back("a huge length", b);
  }
  // The datagram ends inside a length; the bytes after it in memory (not part of the datagram)
  // would make a valid rotation packet if the decoder read past the end.
  Bytes memory = start;
  memory.push_back(0x00);
  const std::size_t dangling_size = memory.size();
  memory.push_back(0x17);  // with the 0x00 before it, the length 23 of a rotation packet
  put32(memory, kRotationData);
  memory.insert(memory.end(), good_body.begin(), good_body.end());
  {
    SlimeVrDecoder decoder;
    Collector c;
    decoder.feed(std::span(memory).first(dangling_size), c);
    EXPECT_EQ(c.samples.size(), 0u) << "read past the datagram's end";
    EXPECT_EQ(decoder.stats().drops(DropReason::malformed), 1u) << "read past the datagram's end";
  }
  for (const auto& [what, datagram] : bad) {
    const Fed f = feed_datagrams({datagram});
    EXPECT_TRUE(f.c.samples.empty()) << what;
    EXPECT_EQ(f.stats.drops(DropReason::malformed), 1u) << what;
    ASSERT_EQ(f.c.drops.size(), 1u) << what;
    EXPECT_EQ(f.c.drops[0].second, datagram.size()) << what;
    EXPECT_EQ(f.stats.frames, 0u) << what;
    EXPECT_EQ(f.stats.other_messages, 0u) << what;
  }
  // The same bundle without the bad part is fine.
  const Fed ok = feed_datagrams({start});
  EXPECT_EQ(ok.c.samples.size(), 1u);
}

TEST(SlimeVr, BadQuaternionsCostOnlyTheirSample) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  const Fed f = feed_datagrams({packet(kRotationData, 1, rotation_body(0, 0, 0, 0, 0)),
                                packet(kRotationData, 2, rotation_body(0, nan, 0, 0, 1)),
                                packet(kRotationData, 3, rotation_body(0, 0, 0, inf, 1))});
  EXPECT_TRUE(f.c.samples.empty());
  EXPECT_EQ(f.stats.drops(DropReason::bad_orientation), 3u);
  EXPECT_EQ(f.stats.drops(DropReason::malformed), 0u);
  ASSERT_EQ(f.c.drops.size(), 3u);
  EXPECT_EQ(f.c.drops[0].second, 0u);
  // In a bundle, the good rotation next to a NaN one still arrives.
  Bytes bundle = header(kBundle, 4);
  put_inner(bundle, kRotationData, rotation_body(5, nan, nan, nan, nan));
  put_inner(bundle, kRotationData, rotation_body(6, about(Vec3(1, 0, 0), 45)));
  const Fed g = feed_datagrams({bundle});
  ASSERT_EQ(g.c.samples.size(), 1u);
  EXPECT_EQ(g.c.samples[0].sensor_id, 6u);
  EXPECT_EQ(g.stats.drops(DropReason::bad_orientation), 1u);
}

TEST(SlimeVr, HandshakeReplyBytes) {
  const Bytes expected = {0x03, 'H', 'e', 'y', ' ', 'O', 'V', 'R', ' ', '=', 'D', ' ', '5'};
  EXPECT_EQ(handshake_reply(), expected);
  EXPECT_EQ(handshake_reply().size(), 13u) << "no terminating NUL";
  EXPECT_TRUE(SlimeVrDecoder().wake_command().empty());
}

TEST(SlimeVr, RecognisesHandshakes) {
  EXPECT_TRUE(is_handshake(packet(kHandshake, 0)));
  EXPECT_TRUE(is_handshake(packet(kHandshake, 5, Bytes(40, 1))));
  EXPECT_FALSE(is_handshake(packet(kRotationData, 0, rotation_body(0, 0, 0, 0, 1))));
  EXPECT_FALSE(is_handshake(packet(kHeartbeat, 3)));
  EXPECT_FALSE(is_handshake(Bytes{0x03, 0x00, 0x00, 0x00} ));  // little-endian 3: type 0x03000000
  EXPECT_FALSE(is_handshake(Bytes{0x00, 0x00, 0x00, 0x03}));  // type 3 but no packet number
  EXPECT_FALSE(is_handshake({}));
  // The decoder counts a handshake as another message.
  const Fed f = feed_datagrams({packet(kHandshake, 0)});
  EXPECT_EQ(f.stats.other_messages, 1u);
}

TEST(SlimeVr, InTheRegistry) {
  std::string error;
  auto decoder = make_decoder("slimevr", &error);
  ASSERT_TRUE(decoder) << error;
  EXPECT_STREQ(decoder->protocol(), "slimevr");
  EXPECT_EQ(decoder->counter_modulus(), 0u) << "packet numbers are per tracker, not per sensor";
  const auto all = protocols();
  ASSERT_GE(all.size(), 4u);
  EXPECT_STREQ(all[0].name, "microcap");
  EXPECT_STREQ(all[1].name, "xbus");
  EXPECT_STREQ(all[2].name, "bno08x-rvc");
  EXPECT_STREQ(all[3].name, "slimevr");
  // A udp:// source on the trackers' server port speaks it unless told otherwise.
  EXPECT_EQ(all[3].default_udp_port, 6969);
  EXPECT_FALSE(all[3].byte_stream) << "trackers send datagrams: never suggested for a serial port";
  EXPECT_EQ(default_protocol("udp", 6969), "slimevr");
  EXPECT_EQ(default_protocol("udp", 7000), "microcap");
  EXPECT_EQ(default_protocol("serial", 6969), "microcap");
  EXPECT_EQ(default_protocol("hid", 0), "hid-orientation");
  EXPECT_FALSE(needs_report_descriptor("slimevr"));
}

}  // namespace
}  // namespace microcap::slimevr
