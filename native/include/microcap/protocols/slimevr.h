// SPDX-License-Identifier: GPL-3.0-or-later
// SlimeVR tracker protocol: trackers send UDP datagrams to the server's port 6969, and the decoder
// plays the server's part towards each of them (../shared/reference/protocols.md has the facts
// this follows; where it is silent, the comments below say where a fact comes from).
//
// Each datagram is one packet, big-endian: u32 packet type | u64 packet number | body. A bundle
// (type 100) has that header, then repeated u16 length | inner packet, where an inner packet is
// u32 type | body with no packet number of its own, and the length counts its type and body.
//
// Unlike the serial decoders this one is not incremental: UDP keeps datagram boundaries and
// nothing else marks them, so the UDP transport calls feed() exactly once per datagram, with the
// whole datagram. Cutting a datagram into chunks, or joining two, changes what is decoded: the
// chunking invariance of the other decoders (decoder.h) does not apply here.
//
// The server's part, per tracker (one UDP sender, Transport::origin()):
// - a handshake (type 3) is answered with handshake_reply();
// - feature flags (type 22) are answered with the server's own flags, bundle support set
//   (server_feature_flags()): a tracker bundles only once told so;
// - sensor info (type 15) is acknowledged with sensor_info_ack() of that sensor and the state the
//   tracker reported: a tracker repeats its sensor info every second until the acknowledged state
//   matches its own;
// - a heartbeat (type 1) and a ping (type 10) go to every tracker heard within the last
//   kForgetAfterNs every kKeepAlivePeriodNs: a tracker drops a server it heard nothing from for
//   3 s (kTrackerTimeoutNs). 400 ms, with the source's reader waking at least every 100 ms,
//   keeps every gap under the 500 ms the SlimeVR server keeps. The tracker echoes the ping (its
//   round trip is PeerStatus::ping_ms) and answers the heartbeat with one of its own (type 0).
// Packets the server sends carry its own packet number per tracker, 1, 2, 3, ...; the handshake
// reply and the sensor info acknowledgement have none (the tracker reads the sensor id at byte 4).
#pragma once

#include <array>
#include <bitset>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "microcap/protocols/decoder.h"

namespace microcap::slimevr {

constexpr std::uint16_t kServerPort = 6969;

// Packet types, tracker -> server.
constexpr std::uint32_t kHeartbeat = 0;
constexpr std::uint32_t kHandshake = 3;
constexpr std::uint32_t kAccel = 4;
constexpr std::uint32_t kPingPong = 10;  // both ways: the tracker echoes the server's ping
constexpr std::uint32_t kBattery = 12;
constexpr std::uint32_t kSensorInfo = 15;  // both ways: the server's is the acknowledgement
constexpr std::uint32_t kRotationData = 17;
constexpr std::uint32_t kFeatureFlags = 22;  // both ways
constexpr std::uint32_t kBundle = 100;
// Server -> tracker.
constexpr std::uint32_t kServerHeartbeat = 1;

constexpr std::size_t kHeaderSize = 12;       // u32 type + u64 packet number
constexpr std::size_t kInnerHeaderSize = 4;   // u32 type: inner packets of a bundle
constexpr std::size_t kBundleLengthSize = 2;  // u16 length before each inner packet
// Rotation data body: u8 sensor id, u8 data type, f32 x, y, z, w, u8 accuracy.
constexpr std::size_t kRotationBodySize = 19;
// Accel body: f32 x, y, z (m/s^2, sensor frame), then u8 sensor id; without the id (12 bytes, as
// owoTrack sends it) the sensor is 0, as the SlimeVR server reads it.
constexpr std::size_t kAccelBodySize = 12;
// Battery body: f32 voltage, f32 level (0..1; the SlimeVR server shows level * 100 %). With one
// f32 only, that one is the level (the SlimeVR server's UDPPacket12BatteryLevel reads it so).
constexpr std::size_t kBatteryBodySize = 4;
// Sensor info body: u8 sensor id, u8 sensor state, then optional fields (sensor type, ...).
constexpr std::size_t kSensorInfoBodySize = 2;
constexpr std::size_t kPingBodySize = 4;         // i32 ping id
constexpr std::size_t kFeatureFlagsBodySize = 1;  // at least one flag byte

// Feature flags are a bit field, bit n in byte n / 8 at (1 << n % 8). The server's bit 0 means
// "the server parses bundles (type 100)": SlimeVR's ServerFeatureFlags enum (its first entry,
// PROTOCOL_BUNDLE_SUPPORT), packed that way by the server and read that way by the firmware.
constexpr std::uint8_t kServerFeatureBundles = 1u << 0;

constexpr std::int64_t kKeepAlivePeriodNs = 400'000'000;
constexpr std::int64_t kTrackerTimeoutNs = 3'000'000'000;  // the firmware's TIMEOUT (3000 ms)
constexpr std::int64_t kForgetAfterNs = 30'000'000'000;    // no more keep-alives after this silence
// A rotation is held back for its acceleration (which the tracker sends next, in a datagram of its
// own when it does not bundle) at most this long, and at most until that tracker's next datagram.
constexpr std::int64_t kHoldForAccelNs = 20'000'000;
// Senders followed per decoder (the rest are still decoded and their handshakes answered).
constexpr std::size_t kMaxTrackers = 256;

// The server's answer to a handshake: the byte 3 followed by the ASCII text "Hey OVR =D 5"
// (13 bytes, no terminating NUL). A tracker repeats its handshake until it receives this.
std::vector<std::uint8_t> handshake_reply();
// What the server sends a tracker: heartbeat (u32 1 | u64 number), ping (u32 10 | u64 number |
// i32 id), its feature flags (u32 22 | u64 number | flag bytes), and the sensor info
// acknowledgement (u32 15 | u8 sensor id | u8 state: no packet number, the tracker reads the id
// at byte 4 and the state at byte 5 and wants at least 6 bytes).
std::array<std::uint8_t, 12> heartbeat_message(std::uint64_t number);
std::array<std::uint8_t, 16> ping_message(std::uint64_t number, std::int32_t ping_id);
std::array<std::uint8_t, 13> server_feature_flags(std::uint64_t number);
std::array<std::uint8_t, 6> sensor_info_ack(std::uint8_t sensor_id, std::uint8_t state);

// Whether a datagram is a tracker's handshake (type 3, with at least the packet header).
bool is_handshake(std::span<const std::uint8_t> datagram);

// One datagram per feed() (see above). Rotation data, alone or inside a bundle, becomes a sample:
// sensor_id = the sensor id byte, counter = the datagram's packet number, status = the accuracy
// byte; no device time, world unknown. The data type byte is not interpreted.
//
// Accelerations become the acceleration of that sensor's rotation sample (kAcceleration): the
// rotation of the same sensor in the same bundle (either order), or, outside bundles, the rotation
// in the datagram just before it from the same tracker (the firmware sends a sensor's rotation,
// then its acceleration). A rotation is held back for its acceleration only for sensors that have
// sent accelerations in datagrams of their own before, and only until that tracker's next
// datagram or kHoldForAccelNs (tick()), whichever comes first; then it goes without. An
// acceleration that finds no rotation, or is not finite, is not kept.
//
// Every other valid packet (heartbeat, handshake, ping, accel, battery, sensor info, feature
// flags, and types this decoder does not know) counts as one of other_messages; a bundle counts as
// one frame, and its inner packets as samples or other messages. A datagram shorter than its
// header, a packet whose body is shorter than its type's (rotation, accel, battery, sensor info,
// ping, feature flags), or a bundle whose lengths overrun it, are short, or nest another bundle is
// dropped whole as malformed (nothing of a bad bundle is emitted, nothing of a bad packet
// answered or kept); a NaN, infinite or zero quaternion costs only its sample (bad_orientation).
// An empty feed() is not a datagram and is ignored. feed() takes the datagram as from sender 0,
// answering nothing.
class SlimeVrDecoder final : public Decoder {
 public:
  static constexpr const char* kName = "slimevr";
  SlimeVrDecoder();
  void feed(std::span<const std::uint8_t> datagram, SampleSink& sink) override;
  void feed_datagram(std::span<const std::uint8_t> datagram, std::uint32_t origin,
                     std::int64_t arrival_ns, SampleSink& sink, MessageSink& replies) override;
  void tick(std::int64_t now_ns, SampleSink& sink, MessageSink& messages) override;
  std::span<const PeerStatus> peers() const override { return peers_; }
  const char* protocol() const override { return kName; }

 private:
  // What the server keeps of one tracker beside its PeerStatus (same index).
  struct Tracker {
    std::uint64_t next_number = 1;   // of the packets the server sends it
    std::int64_t next_keep_alive_ns = 0;
    std::int32_t ping_id = 0;
    std::int64_t ping_sent_ns = 0;
    bool ping_outstanding = false;
    bool streamed = false;  // sent a packet other than a handshake since its last handshake
    bool holding = false;   // `held` waits for its acceleration
    std::int64_t held_ns = 0;
    SensorSample held;
    std::bitset<256> accel_apart;   // sensors that send accelerations in datagrams of their own
    std::bitset<256> acknowledged;  // sensors whose info was acknowledged
  };
  int tracker_of(std::uint32_t origin, std::int64_t now_ns);
  void note_contact(std::size_t index, std::uint32_t type, std::span<const std::uint8_t> body,
                    std::int64_t now_ns, MessageSink& replies);
  void read_handshake(PeerStatus& peer, std::span<const std::uint8_t> body);
  void send(std::size_t index, std::span<const std::uint8_t> bytes, MessageSink& out);
  void decode_bundle(std::uint64_t number, std::span<const std::uint8_t> body, SampleSink& sink);
  void decode_alone(Tracker* tracker, std::int64_t arrival_ns, std::uint32_t type,
                    std::uint64_t number, std::span<const std::uint8_t> body, SampleSink& sink);
  bool rotation_sample(std::uint64_t number, std::span<const std::uint8_t> body, SampleSink& sink,
                       SensorSample& out);

  std::vector<int> tracker_index_;  // origin -> index in peers_ and trackers_, -1 if none yet
  std::vector<PeerStatus> peers_;
  std::vector<Tracker> trackers_;
  std::int64_t next_tick_ns_ = INT64_MAX;  // when tick() next has something to do
  // A bundle's rotations, completed with their accelerations before they are emitted; accelerations
  // that came before their rotation wait in accel_ (valid where accel_bundle_ is this bundle's).
  std::vector<SensorSample> bundle_samples_;
  std::array<Vec3, 256> accel_{};
  std::array<std::uint32_t, 256> accel_bundle_{};
  std::uint32_t bundle_serial_ = 0;
  const std::vector<std::uint8_t> reply_ = slimevr::handshake_reply();
};

}  // namespace microcap::slimevr
