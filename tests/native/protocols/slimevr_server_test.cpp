// SPDX-License-Identifier: GPL-3.0-or-later
// The SlimeVR decoder's server part: what it answers each tracker, the keep-alives it owes them,
// what it keeps of them, and accelerations paired with their rotations. Expected bytes are
// written out by hand from the layouts in ../shared/reference/protocols.md and slimevr.h.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <limits>
#include <string>
#include <utility>

#include "decoder_support.h"
#include "microcap/protocols/slimevr.h"
#include "slimevr_bytes.h"

namespace microcap::slimevr {
namespace {

using testing::Collector;

constexpr std::int64_t kMs = 1'000'000;

// Every datagram the decoder sends, with its destination.
struct Outbox : MessageSink {
  std::vector<std::pair<std::uint32_t, Bytes>> sent;
  bool send(std::uint32_t origin, std::span<const std::uint8_t> bytes) override {
    sent.emplace_back(origin, Bytes(bytes.begin(), bytes.end()));
    return true;
  }
  // The sent datagrams of one packet type (the first four bytes, big-endian).
  std::vector<Bytes> of_type(std::uint32_t type, std::uint32_t origin = 0) const {
    std::vector<Bytes> out;
    for (const auto& [to, b] : sent) {
      if (to == origin && b.size() >= 4 && ((b[0] << 24) | (b[1] << 16) | (b[2] << 8) | b[3]) == int(type)) {
        out.push_back(b);
      }
    }
    return out;
  }
};

// A collector that also records held samples with their sender.
struct HeldCollector : Collector {
  std::vector<std::uint32_t> held_origins;
  void on_held_sample(std::uint32_t origin, const SensorSample& s) override {
    held_origins.push_back(origin);
    samples.push_back(s);
  }
};

struct Server {
  SlimeVrDecoder decoder;
  HeldCollector c;
  Outbox out;
  void feed(const Bytes& datagram, std::int64_t at_ns, std::uint32_t origin = 0) {
    decoder.feed_datagram(datagram, origin, at_ns, c, out);
    decoder.tick(at_ns, c, out);
  }
  void tick(std::int64_t at_ns) { decoder.tick(at_ns, c, out); }
  const PeerStatus& peer(std::size_t i = 0) const { return decoder.peers()[i]; }
};

// A handshake body as the firmware sends it: board, imu, mcu, 3 reserved, build, firmware, MAC.
Bytes handshake_body(std::int32_t board, std::int32_t imu, std::int32_t mcu, std::int32_t build,
                     const std::string& firmware, const Bytes& mac) {
  Bytes out;
  for (std::int32_t v : {board, imu, mcu, 0, 0, 0, build}) put32(out, std::uint32_t(v));
  out.push_back(std::uint8_t(firmware.size()));
  out.insert(out.end(), firmware.begin(), firmware.end());
  out.insert(out.end(), mac.begin(), mac.end());
  return out;
}
Bytes hello() { return packet(kHandshake, 0, handshake_body(4, 10, 2, 17, "0.5.3", {1, 2, 3, 4, 5, 6})); }

template <std::size_t N>
Bytes bytes_of(const std::array<std::uint8_t, N>& a) {
  return Bytes(a.begin(), a.end());
}

Bytes accel_body(float x, float y, float z, std::uint8_t sensor) {
  Bytes out;
  for (float v : {x, y, z}) putf(out, v);
  out.push_back(sensor);
  return out;
}

TEST(SlimeVrServer, ServerMessagesByteForByte) {
  EXPECT_EQ(bytes_of(heartbeat_message(5)), (Bytes{0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 5}));
  EXPECT_EQ(bytes_of(ping_message(0x0102030405060708ull, -2)),
            (Bytes{0, 0, 0, 10, 1, 2, 3, 4, 5, 6, 7, 8, 0xFF, 0xFF, 0xFF, 0xFE}));
  EXPECT_EQ(bytes_of(server_feature_flags(2)), (Bytes{0, 0, 0, 22, 0, 0, 0, 0, 0, 0, 0, 2, 0x01}))
      << "bit 0 of byte 0: bundles";
  EXPECT_EQ(bytes_of(sensor_info_ack(7, 1)), (Bytes{0, 0, 0, 15, 7, 1}))
      << "no packet number: the firmware reads the id at byte 4, the state at 5";
}

TEST(SlimeVrServer, AnswersTheHandshakeAndKeepsWhatItSays) {
  Server s;
  s.feed(hello(), 1000 * kMs);
  ASSERT_EQ(s.out.sent.size(), 1u);
  EXPECT_EQ(s.out.sent[0].first, 0u);
  EXPECT_EQ(s.out.sent[0].second, handshake_reply());
  ASSERT_EQ(s.decoder.peers().size(), 1u);
  const PeerStatus& p = s.peer();
  EXPECT_EQ(p.board, 4);
  EXPECT_EQ(p.imu, 10);
  EXPECT_EQ(p.mcu, 2);
  EXPECT_EQ(p.firmware_build, 17);
  EXPECT_EQ(p.firmware, "0.5.3");
  EXPECT_EQ(p.mac, "01:02:03:04:05:06");
  EXPECT_TRUE(p.connected);
  EXPECT_EQ(p.connects, 1u);
  EXPECT_EQ(p.connected_ns, 1000 * kMs);
  EXPECT_TRUE(std::isnan(p.battery_level));
  EXPECT_EQ(s.decoder.stats().other_messages, 1u);
  // A short handshake (an old tracker) is answered too; what it lacks stays unknown, and text
  // that is not printable comes out as '?'.
  Server old;
  Bytes body = handshake_body(1, 2, 3, 4, "a\x01z", {});
  old.feed(packet(kHandshake, 0, Bytes(body.begin(), body.begin() + 8)), 0);
  ASSERT_EQ(old.out.sent.size(), 1u);
  EXPECT_EQ(old.peer().board, 1);
  EXPECT_EQ(old.peer().mcu, -1);
  EXPECT_EQ(old.peer().firmware, "");
  Server odd;
  odd.feed(packet(kHandshake, 0, body), 0);
  EXPECT_EQ(odd.peer().firmware, "a?z");
  EXPECT_EQ(odd.peer().mac, "") << "no MAC after the name";
}

TEST(SlimeVrServer, AnswersFeatureFlagsWithBundleSupportPerTracker) {
  Server s;
  s.feed(hello(), 0, 0);
  s.feed(hello(), 0, 1);
  s.feed(packet(kFeatureFlags, 1, {0x07}), 1 * kMs, 0);
  s.feed(packet(kFeatureFlags, 2, {0x07}), 2 * kMs, 0);  // repeated until answered: each answered
  s.feed(packet(kFeatureFlags, 1, {0x00, 0x00}), 3 * kMs, 1);
  const auto to0 = s.out.of_type(kFeatureFlags, 0), to1 = s.out.of_type(kFeatureFlags, 1);
  ASSERT_EQ(to0.size(), 2u);
  ASSERT_EQ(to1.size(), 1u);
  EXPECT_EQ(to0[0], (Bytes{0, 0, 0, 22, 0, 0, 0, 0, 0, 0, 0, 1, 0x01}));
  EXPECT_EQ(to0[1], (Bytes{0, 0, 0, 22, 0, 0, 0, 0, 0, 0, 0, 2, 0x01})) << "numbers increase per tracker";
  EXPECT_EQ(to1[0], (Bytes{0, 0, 0, 22, 0, 0, 0, 0, 0, 0, 0, 1, 0x01})) << "each tracker counts its own";
  EXPECT_TRUE(s.peer(0).features_answered);
  EXPECT_EQ(s.decoder.stats().other_messages, 5u);
  EXPECT_TRUE(s.c.drops.empty());
}

TEST(SlimeVrServer, AcknowledgesSensorInfoWithTheTrackersState) {
  Server s;
  s.feed(hello(), 0);
  s.feed(packet(kSensorInfo, 1, {0, 1, 10}), 1 * kMs);     // sensor 0, state ok, IMU type 10
  s.feed(packet(kSensorInfo, 2, {3, 2, 10, 0, 0}), 2 * kMs);  // sensor 3, state error, config
  const auto acks = s.out.of_type(kSensorInfo);
  ASSERT_EQ(acks.size(), 2u);
  EXPECT_EQ(acks[0], (Bytes{0, 0, 0, 15, 0, 1}));
  EXPECT_EQ(acks[1], (Bytes{0, 0, 0, 15, 3, 2}));
  EXPECT_EQ(s.peer().sensors_acknowledged, 2u);
  // A new connection starts over: the tracker forgets what was acknowledged.
  s.feed(hello(), 10 * kMs);
  EXPECT_EQ(s.peer().sensors_acknowledged, 0u);
  EXPECT_FALSE(s.peer().features_answered);
}

TEST(SlimeVrServer, KeepsTheBattery) {
  Server s;
  Bytes both;
  putf(both, 3.9f);
  putf(both, 0.75f);
  s.feed(packet(kBattery, 1, both), 0);
  EXPECT_FLOAT_EQ(s.peer().battery_voltage, 3.9f);
  EXPECT_FLOAT_EQ(s.peer().battery_level, 0.75f);
  Bytes level_only;
  putf(level_only, 0.5f);
  s.feed(packet(kBattery, 2, level_only), 1 * kMs);
  EXPECT_TRUE(std::isnan(s.peer().battery_voltage)) << "one float is the level";
  EXPECT_FLOAT_EQ(s.peer().battery_level, 0.5f);
  Bytes odd;
  putf(odd, std::numeric_limits<float>::quiet_NaN());
  putf(odd, 1.5f);
  s.feed(packet(kBattery, 3, odd), 2 * kMs);
  EXPECT_TRUE(std::isnan(s.peer().battery_voltage));
  EXPECT_FLOAT_EQ(s.peer().battery_level, 1.0f) << "clamped to 0..1";
  EXPECT_TRUE(s.c.drops.empty());
  EXPECT_TRUE(s.out.sent.empty()) << "a battery report is not answered";
}

TEST(SlimeVrServer, MalformedControlPacketsAreDroppedUnanswered) {
  Server s;
  s.feed(hello(), 0);
  s.out.sent.clear();
  const std::vector<Bytes> bad = {
      packet(kFeatureFlags, 1),            // no flag byte
      packet(kSensorInfo, 2, {0}),         // no state
      packet(kBattery, 3, {0x40, 0x7A}),   // half a float
      packet(kPingPong, 4, {0, 0, 1}),     // three bytes of a ping id
      packet(kAccel, 5, Bytes(11, 0)),     // eleven bytes of three floats
  };
  for (const Bytes& b : bad) s.feed(b, 1 * kMs);
  EXPECT_TRUE(s.out.sent.empty());
  EXPECT_EQ(s.decoder.stats().drops(DropReason::malformed), bad.size());
  ASSERT_EQ(s.c.drops.size(), bad.size());
  for (std::size_t i = 0; i < bad.size(); ++i) EXPECT_EQ(s.c.drops[i].second, bad[i].size());
  EXPECT_EQ(s.peer().sensors_acknowledged, 0u);
  EXPECT_TRUE(std::isnan(s.peer().battery_level));
  // In a bundle, a short control packet costs the bundle.
  Bytes bundle = header(kBundle, 9);
  put_inner(bundle, kRotationData, rotation_body(0, 0, 0, 0, 1));
  put_inner(bundle, kBattery, {1});
  s.feed(bundle, 2 * kMs);
  EXPECT_TRUE(s.c.samples.empty());
  EXPECT_EQ(s.decoder.stats().drops(DropReason::malformed), bad.size() + 1);
}

TEST(SlimeVrServer, KeepAliveToEveryTrackerUnder500Ms) {
  Server s;
  s.tick(0);
  EXPECT_TRUE(s.out.sent.empty()) << "nothing to send without trackers";
  s.feed(hello(), 0, 0);
  s.feed(hello(), 50 * kMs, 1);
  // The trackers answer every keep-alive (a heartbeat of their own), as the firmware does; the
  // reader ticks every 100 ms or more often.
  for (std::int64_t t = 0; t <= 10'000 * kMs; t += 37 * kMs) {
    const std::size_t before = s.out.sent.size();
    s.tick(t);
    for (std::size_t i = before; i < s.out.sent.size(); ++i) {
      s.feed(packet(kHeartbeat, 0), t, s.out.sent[i].first);
    }
  }
  for (std::uint32_t origin : {0u, 1u}) {
    const auto beats = s.out.of_type(kServerHeartbeat, origin);
    const auto pings = s.out.of_type(kPingPong, origin);
    ASSERT_GE(beats.size(), 20u) << origin;
    EXPECT_EQ(beats.size(), pings.size()) << origin;
    // Numbers run 1, 2, 3... over everything sent to that tracker (heartbeat, then ping).
    for (std::size_t k = 0; k < beats.size(); ++k) {
      EXPECT_EQ(beats[k], bytes_of(heartbeat_message(2 * k + 1)));
      EXPECT_EQ(pings[k].size(), 16u);
      EXPECT_EQ(pings[k][11], std::uint8_t(2 * k + 2));
    }
  }
  EXPECT_TRUE(s.peer(0).connected);
  EXPECT_EQ(s.peer(0).connects, 1u);
}

TEST(SlimeVrServer, KeepAliveTimingFromTheSourcesClock) {
  // Ticks as the source's reader makes them when nothing arrives: every 100 ms.
  Server s;
  s.feed(hello(), 0);
  std::vector<std::int64_t> sent_at;
  for (std::int64_t t = 0; t <= 40'000 * kMs; t += 100 * kMs) {
    const std::size_t before = s.out.of_type(kServerHeartbeat).size();
    s.tick(t);
    if (s.out.of_type(kServerHeartbeat).size() > before) sent_at.push_back(t);
    if (t == 2'000 * kMs) EXPECT_TRUE(s.peer().connected);
    if (t == 3'100 * kMs) EXPECT_FALSE(s.peer().connected) << "silent for more than 3 s";
  }
  ASSERT_GE(sent_at.size(), 2u);
  EXPECT_LE(sent_at.front(), 500 * kMs);
  for (std::size_t k = 1; k < sent_at.size(); ++k) EXPECT_LE(sent_at[k] - sent_at[k - 1], 500 * kMs);
  // A tracker silent for 30 s is no longer sent keep-alives; when it speaks again, it is.
  EXPECT_LE(sent_at.back(), kForgetAfterNs + 500 * kMs);
  const std::size_t gone = s.out.sent.size();
  s.feed(packet(kHeartbeat, 9), 41'000 * kMs);
  EXPECT_TRUE(s.peer().connected);
  s.tick(41'600 * kMs);
  EXPECT_GT(s.out.sent.size(), gone);
}

TEST(SlimeVrServer, MeasuresThePingsRoundTrip) {
  Server s;
  s.feed(hello(), 0);
  s.tick(400 * kMs);
  const auto pings = s.out.of_type(kPingPong);
  ASSERT_EQ(pings.size(), 1u);
  s.feed(packet(kPingPong, 5, Bytes(pings[0].begin() + 12, pings[0].end())), 412 * kMs);  // the echo
  EXPECT_NEAR(s.peer().ping_ms, 12.0, 1e-9);
  s.feed(packet(kPingPong, 6, {0, 0, 0, 99}), 500 * kMs);  // not the outstanding one
  EXPECT_NEAR(s.peer().ping_ms, 12.0, 1e-9);
}

TEST(SlimeVrServer, CountsReconnections) {
  Server s;
  s.feed(hello(), 0);
  s.feed(hello(), 1000 * kMs);  // the reply was lost: the same attempt
  EXPECT_EQ(s.peer().connects, 1u);
  EXPECT_EQ(s.peer().connected_ns, 0);
  s.feed(packet(kRotationData, 1, rotation_body(0, 0, 0, 0, 1)), 1010 * kMs);
  s.feed(hello(), 1500 * kMs);  // after streaming: the tracker dropped us and came back
  EXPECT_EQ(s.peer().connects, 2u);
  EXPECT_EQ(s.peer().connected_ns, 1500 * kMs);
  s.feed(hello(), 5000 * kMs);  // after a silence
  EXPECT_EQ(s.peer().connects, 3u);
  // A tracker first heard streaming (it shook hands with an earlier server on this port) is
  // connected from then on, and its next handshake is a reconnection.
  Server later;
  later.feed(packet(kRotationData, 7, rotation_body(0, 0, 0, 0, 1)), 0);
  EXPECT_TRUE(later.peer().connected);
  EXPECT_EQ(later.peer().connects, 1u);
  later.tick(400 * kMs);
  EXPECT_EQ(later.out.of_type(kServerHeartbeat).size(), 1u) << "kept alive without a handshake";
  later.feed(hello(), 500 * kMs);
  EXPECT_EQ(later.peer().connects, 2u);
}

TEST(SlimeVrServer, TrackersBeyondTheFollowedOnesAreStillAnswered) {
  Server s;
  s.feed(hello(), 0, std::uint32_t(kMaxTrackers));
  ASSERT_EQ(s.out.sent.size(), 1u);
  EXPECT_EQ(s.out.sent[0].first, kMaxTrackers);
  EXPECT_TRUE(s.decoder.peers().empty());
  s.feed(packet(kRotationData, 1, rotation_body(2, 0, 0, 0, 1)), 0, std::uint32_t(kMaxTrackers));
  EXPECT_EQ(s.c.samples.size(), 1u);
}

TEST(SlimeVrServer, AccelerationJoinsItsRotationInABundle) {
  Server s;
  Bytes bundle = header(kBundle, 11);
  put_inner(bundle, kRotationData, rotation_body(0, 0, 0, 0, 1));
  put_inner(bundle, kAccel, accel_body(0.5f, -1.0f, 9.75f, 0));
  put_inner(bundle, kAccel, accel_body(1.0f, 2.0f, 3.0f, 1));  // before its rotation
  put_inner(bundle, kRotationData, rotation_body(1, 0, 0, 0, 1));
  put_inner(bundle, kRotationData, rotation_body(2, 0, 0, 0, 1));  // no acceleration
  put_inner(bundle, kAccel, accel_body(std::numeric_limits<float>::infinity(), 0, 0, 2));
  put_inner(bundle, kAccel, accel_body(4.0f, 4.0f, 4.0f, 9));  // no rotation of sensor 9
  s.feed(bundle, 0);
  ASSERT_EQ(s.c.samples.size(), 3u);
  const SensorSample &a = s.c.samples[0], &b = s.c.samples[1], &c = s.c.samples[2];
  EXPECT_EQ(a.sensor_id, 0u);
  EXPECT_TRUE(a.has(SensorSample::kAcceleration));
  EXPECT_EQ(a.acceleration, Vec3(0.5f, -1.0f, 9.75f));
  EXPECT_EQ(b.sensor_id, 1u);
  EXPECT_EQ(b.acceleration, Vec3(1.0f, 2.0f, 3.0f));
  EXPECT_EQ(c.sensor_id, 2u);
  EXPECT_FALSE(c.has(SensorSample::kAcceleration)) << "an infinite acceleration is not kept";
  for (const SensorSample& x : s.c.samples) EXPECT_EQ(x.counter, 11u);
  EXPECT_EQ(s.decoder.stats().samples, 3u);
  EXPECT_EQ(s.decoder.stats().other_messages, 4u) << "each accel packet";
  // Sensor 9's acceleration does not carry over to the next bundle.
  Bytes next = header(kBundle, 12);
  put_inner(next, kRotationData, rotation_body(9, 0, 0, 0, 1));
  s.feed(next, 10 * kMs);
  ASSERT_EQ(s.c.samples.size(), 4u);
  EXPECT_FALSE(s.c.samples[3].has(SensorSample::kAcceleration));
}

TEST(SlimeVrServer, AccelerationInItsOwnDatagramJoinsTheRotationBefore) {
  Server s;
  const Bytes rotation = rotation_body(1, 0, 0, 0, 1);
  // Until sensor 1 is seen sending accelerations apart, its rotations go at once.
  s.feed(packet(kRotationData, 1, rotation), 0);
  s.feed(packet(kAccel, 2, accel_body(1, 1, 1, 1)), 1 * kMs);
  ASSERT_EQ(s.c.samples.size(), 1u);
  EXPECT_FALSE(s.c.samples[0].has(SensorSample::kAcceleration));
  // From then on each rotation waits for the acceleration that follows it.
  s.feed(packet(kRotationData, 3, rotation), 10 * kMs);
  EXPECT_EQ(s.c.samples.size(), 1u) << "held for its acceleration";
  s.feed(packet(kAccel, 4, accel_body(0, 0, 9.8f, 1)), 10 * kMs + 50'000);
  ASSERT_EQ(s.c.samples.size(), 2u);
  EXPECT_EQ(s.c.samples[1].counter, 3u);
  EXPECT_EQ(s.c.samples[1].acceleration, Vec3(0, 0, 9.8f));
  // Another datagram of the tracker comes first: the rotation goes without.
  s.feed(packet(kRotationData, 5, rotation), 20 * kMs);
  s.feed(packet(kHeartbeat, 6), 20 * kMs + 10'000);
  ASSERT_EQ(s.c.samples.size(), 3u);
  EXPECT_FALSE(s.c.samples[2].has(SensorSample::kAcceleration));
  // Another tracker's datagram does not release it; the hold limit does, naming its sender.
  s.feed(packet(kRotationData, 7, rotation), 30 * kMs, 0);
  s.feed(packet(kHeartbeat, 1), 31 * kMs, 1);
  EXPECT_EQ(s.c.samples.size(), 3u);
  s.tick(30 * kMs + kHoldForAccelNs);
  ASSERT_EQ(s.c.samples.size(), 4u);
  EXPECT_EQ(s.c.samples[3].counter, 7u);
  EXPECT_EQ(s.c.held_origins, std::vector<std::uint32_t>{0});
  EXPECT_EQ(s.decoder.stats().samples, 4u);
  // The acceleration of another sensor does not complete it; an owoTrack-style one without a
  // sensor id is sensor 0's.
  s.feed(packet(kAccel, 8, accel_body(0, 0, 1, 0)), 40 * kMs);
  s.feed(packet(kRotationData, 9, rotation_body(0, 0, 0, 0, 1)), 50 * kMs);
  Bytes owo;
  for (float v : {0.0f, 2.0f, 0.0f}) putf(owo, v);
  s.feed(packet(kAccel, 10, owo), 50 * kMs + 10'000);
  ASSERT_EQ(s.c.samples.size(), 5u);
  EXPECT_EQ(s.c.samples[4].sensor_id, 0u);
  EXPECT_EQ(s.c.samples[4].acceleration, Vec3(0, 2, 0));
  EXPECT_TRUE(s.c.drops.empty());
}

}  // namespace
}  // namespace microcap::slimevr
