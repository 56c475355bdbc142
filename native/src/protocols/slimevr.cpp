// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/protocols/slimevr.h"

#include <algorithm>
#include <bit>
#include <cmath>

#include "bytes.h"

namespace microcap::slimevr {
namespace {

constexpr char kReplyText[] = "Hey OVR =D 5";

using wire::be16;
using wire::be32;
using wire::be64;
float bef32(const std::uint8_t* p) { return std::bit_cast<float>(be32(p)); }

void put32(std::uint8_t* p, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = std::uint8_t(v >> (24 - 8 * i));
}
void put64(std::uint8_t* p, std::uint64_t v) {
  put32(p, std::uint32_t(v >> 32));
  put32(p + 4, std::uint32_t(v));
}

// The shortest body a packet of this type may have (the types this decoder only counts may have
// any body).
std::size_t min_body(std::uint32_t type) {
  switch (type) {
    case kRotationData: return kRotationBodySize;
    case kAccel: return kAccelBodySize;
    case kBattery: return kBatteryBodySize;
    case kSensorInfo: return kSensorInfoBodySize;
    case kPingPong: return kPingBodySize;
    case kFeatureFlags: return kFeatureFlagsBodySize;
    default: return 0;
  }
}
bool body_fits(std::uint32_t type, std::size_t body_size) { return body_size >= min_body(type); }

// Whether the inner packets of a bundle's body are laid out within it, each with a type and a
// body that fits, and none a bundle itself.
bool bundle_is_valid(std::span<const std::uint8_t> inner) {
  for (std::size_t pos = 0; pos < inner.size();) {
    if (inner.size() - pos < kBundleLengthSize) return false;
    const std::size_t length = be16(&inner[pos]);
    pos += kBundleLengthSize;
    if (length < kInnerHeaderSize || inner.size() - pos < length) return false;
    const std::uint32_t type = be32(&inner[pos]);
    if (type == kBundle || !body_fits(type, length - kInnerHeaderSize)) return false;
    pos += length;
  }
  return true;
}

// An accel body's sensor id, and its acceleration; false when the values are not finite.
std::uint8_t accel_sensor(std::span<const std::uint8_t> body) {
  return body.size() > kAccelBodySize ? body[kAccelBodySize] : 0;
}
bool read_accel(std::span<const std::uint8_t> body, Vec3& a) {
  const std::uint8_t* p = body.data();  // body_fits() has checked its size
  a = Vec3(bef32(p), bef32(p + 4), bef32(p + 8));
  return std::isfinite(a.x) && std::isfinite(a.y) && std::isfinite(a.z);
}

// Text from the device as printable ASCII, so that it can go anywhere (logs, Python str).
std::string printable(std::span<const std::uint8_t> bytes) {
  std::string out;
  for (std::uint8_t c : bytes) {
    if (c == 0) break;
    out.push_back(c >= 0x20 && c < 0x7F ? char(c) : '?');
  }
  return out;
}

class NoMessages final : public MessageSink {
 public:
  bool send(std::uint32_t, std::span<const std::uint8_t>) override { return false; }
};

}  // namespace

std::vector<std::uint8_t> handshake_reply() {
  constexpr std::size_t kTextSize = sizeof(kReplyText) - 1;  // without the NUL
  std::vector<std::uint8_t> reply(1 + kTextSize);
  reply[0] = std::uint8_t(kHandshake);
  std::copy(kReplyText, kReplyText + kTextSize, reply.begin() + 1);
  return reply;
}

std::array<std::uint8_t, 12> heartbeat_message(std::uint64_t number) {
  std::array<std::uint8_t, 12> out{};
  put32(out.data(), kServerHeartbeat);
  put64(out.data() + 4, number);
  return out;
}

std::array<std::uint8_t, 16> ping_message(std::uint64_t number, std::int32_t ping_id) {
  std::array<std::uint8_t, 16> out{};
  put32(out.data(), kPingPong);
  put64(out.data() + 4, number);
  put32(out.data() + 12, std::uint32_t(ping_id));
  return out;
}

std::array<std::uint8_t, 13> server_feature_flags(std::uint64_t number) {
  std::array<std::uint8_t, 13> out{};
  put32(out.data(), kFeatureFlags);
  put64(out.data() + 4, number);
  out[12] = kServerFeatureBundles;
  return out;
}

std::array<std::uint8_t, 6> sensor_info_ack(std::uint8_t sensor_id, std::uint8_t state) {
  std::array<std::uint8_t, 6> out{};
  put32(out.data(), kSensorInfo);
  out[4] = sensor_id;
  out[5] = state;
  return out;
}

bool is_handshake(std::span<const std::uint8_t> datagram) {
  return datagram.size() >= kHeaderSize && be32(datagram.data()) == kHandshake;
}

SlimeVrDecoder::SlimeVrDecoder() { bundle_samples_.reserve(64); }

void SlimeVrDecoder::feed(std::span<const std::uint8_t> datagram, SampleSink& sink) {
  NoMessages none;
  feed_datagram(datagram, 0, 0, sink, none);
}

int SlimeVrDecoder::tracker_of(std::uint32_t origin, std::int64_t now_ns) {
  if (origin >= kMaxTrackers) return -1;
  if (tracker_index_.size() <= origin) tracker_index_.resize(origin + 1, -1);
  int& index = tracker_index_[origin];
  if (index < 0) {
    index = int(peers_.size());
    PeerStatus& peer = peers_.emplace_back();
    peer.origin = origin;
    peer.connects = 1;
    peer.connected = true;
    peer.connected_ns = now_ns;
    peer.last_heard_ns = now_ns;
    Tracker& t = trackers_.emplace_back();
    t.next_keep_alive_ns = now_ns + kKeepAlivePeriodNs;
    next_tick_ns_ = std::min(next_tick_ns_, t.next_keep_alive_ns);
  }
  return index;
}

void SlimeVrDecoder::send(std::size_t index, std::span<const std::uint8_t> bytes, MessageSink& out) {
  out.send(peers_[index].origin, bytes);
  ++peers_[index].messages_sent;
}

void SlimeVrDecoder::read_handshake(PeerStatus& peer, std::span<const std::uint8_t> body) {
  // i32 board, i32 imu, i32 mcu, 3 x i32 reserved, i32 firmware build, u8 length + firmware
  // name, 6-byte MAC; each read where the body holds it, as the SlimeVR server reads them.
  const auto int_at = [&](std::size_t at) {
    return body.size() >= at + 4 ? std::int32_t(be32(body.data() + at)) : -1;
  };
  peer.board = int_at(0);
  peer.imu = int_at(4);
  peer.mcu = int_at(8);
  peer.firmware_build = int_at(24);
  if (body.size() <= 28) return;
  const std::size_t length = std::min<std::size_t>(body[28], body.size() - 29);
  peer.firmware = printable(body.subspan(29, length));
  const std::span<const std::uint8_t> mac = body.subspan(29 + length);
  if (mac.size() < 6) return;
  static constexpr char kHex[] = "0123456789ABCDEF";
  peer.mac.clear();
  for (std::size_t i = 0; i < 6; ++i) {
    if (i) peer.mac.push_back(':');
    peer.mac.push_back(kHex[mac[i] >> 4]);
    peer.mac.push_back(kHex[mac[i] & 15]);
  }
}

// A valid top-level packet from tracker `index`: what it says of the tracker, and the answers it
// is owed.
void SlimeVrDecoder::note_contact(std::size_t index, std::uint32_t type,
                                  std::span<const std::uint8_t> body, std::int64_t now_ns,
                                  MessageSink& replies) {
  PeerStatus& peer = peers_[index];
  Tracker& t = trackers_[index];
  const bool silent = now_ns - peer.last_heard_ns > kTrackerTimeoutNs;
  peer.last_heard_ns = now_ns;
  peer.connected = true;
  next_tick_ns_ = std::min(next_tick_ns_, t.next_keep_alive_ns);  // it may have been forgotten
  switch (type) {
    case kHandshake:
      // A handshake after the tracker streamed, or after a silence, starts a new connection; one
      // repeated because the reply was lost (nothing between them) is the same attempt.
      if (t.streamed || silent) {
        ++peer.connects;
        peer.connected_ns = now_ns;
      }
      t.streamed = false;
      // The tracker forgets the server's features and its acknowledged sensors when it connects.
      peer.features_answered = false;
      t.acknowledged.reset();
      peer.sensors_acknowledged = 0;
      t.ping_outstanding = false;
      read_handshake(peer, body);
      send(index, reply_, replies);
      return;
    case kFeatureFlags: {
      const auto flags = server_feature_flags(t.next_number++);
      send(index, flags, replies);
      peer.features_answered = true;
      break;
    }
    case kSensorInfo: {
      const auto ack = sensor_info_ack(body[0], body[1]);
      send(index, ack, replies);
      t.acknowledged.set(body[0]);
      peer.sensors_acknowledged = std::uint32_t(t.acknowledged.count());
      break;
    }
    case kBattery: {
      const float first = bef32(body.data());
      const bool both = body.size() >= 2 * kBatteryBodySize;
      const float voltage = both ? first : std::numeric_limits<float>::quiet_NaN();
      const float level = both ? bef32(body.data() + 4) : first;
      peer.battery_voltage = std::isfinite(voltage) ? voltage : std::numeric_limits<float>::quiet_NaN();
      peer.battery_level = std::isfinite(level) ? std::clamp(level, 0.0f, 1.0f)
                                                : std::numeric_limits<float>::quiet_NaN();
      break;
    }
    case kPingPong:
      if (t.ping_outstanding && std::int32_t(be32(body.data())) == t.ping_id) {
        peer.ping_ms = double(now_ns - t.ping_sent_ns) * 1e-6;
        t.ping_outstanding = false;
      }
      break;
    default:
      break;
  }
  t.streamed = true;
}

void SlimeVrDecoder::feed_datagram(std::span<const std::uint8_t> datagram, std::uint32_t origin,
                                   std::int64_t arrival_ns, SampleSink& sink, MessageSink& replies) {
  if (datagram.empty()) return;
  stats_.bytes += datagram.size();
  if (datagram.size() < kHeaderSize) {
    drop(sink, DropReason::malformed, datagram.size());
    return;
  }
  const std::uint32_t type = be32(datagram.data());
  const std::uint64_t number = be64(datagram.data() + 4);
  const std::span<const std::uint8_t> body = datagram.subspan(kHeaderSize);
  // Check the whole datagram before emitting or answering any of it, so a bad bundle costs
  // itself, not half.
  if (type == kBundle ? !bundle_is_valid(body) : !body_fits(type, body.size())) {
    drop(sink, DropReason::malformed, datagram.size());
    return;
  }
  frame_found();
  const int index = tracker_of(origin, arrival_ns);
  Tracker* tracker = index >= 0 ? &trackers_[std::size_t(index)] : nullptr;
  if (tracker) {
    note_contact(std::size_t(index), type, body, arrival_ns, replies);
  } else if (type == kHandshake) {
    replies.send(origin, reply_);  // a tracker beyond the ones followed still gets its answer
  }
  // A rotation held for its acceleration goes now, unless this datagram is that acceleration.
  if (tracker && tracker->holding) {
    Vec3 a;
    if (type == kAccel && accel_sensor(body) == tracker->held.sensor_id && read_accel(body, a)) {
      tracker->held.acceleration = a;
      tracker->held.fields |= SensorSample::kAcceleration;
    }
    tracker->holding = false;
    emit(sink, tracker->held);
  }
  if (type == kBundle) {
    decode_bundle(number, body, sink);
  } else {
    decode_alone(tracker, arrival_ns, type, number, body, sink);
  }
}

bool SlimeVrDecoder::rotation_sample(std::uint64_t number, std::span<const std::uint8_t> body,
                                     SampleSink& sink, SensorSample& s) {
  const std::uint8_t* p = body.data();  // body_fits() has checked its size
  // x, y, z, w on the wire; glm's constructor takes w first.
  const DQuat q(bef32(p + 14), bef32(p + 2), bef32(p + 6), bef32(p + 10));
  DQuat unit;
  if (normalize(q, unit) != QuatStatus::ok) {
    drop(sink, DropReason::bad_orientation, 0);
    return false;
  }
  s = SensorSample{};
  s.sensor_id = p[0];
  s.fields = SensorSample::kCounter | SensorSample::kStatus;
  s.counter = number;
  s.orientation = Quat(unit);
  s.status = p[18];
  return true;
}

void SlimeVrDecoder::decode_alone(Tracker* tracker, std::int64_t arrival_ns, std::uint32_t type,
                                  std::uint64_t number, std::span<const std::uint8_t> body,
                                  SampleSink& sink) {
  if (type == kAccel) {
    ++stats_.other_messages;  // it completes a sample (above) but carries none of its own
    if (tracker) tracker->accel_apart.set(accel_sensor(body));
    return;
  }
  if (type != kRotationData) {
    ++stats_.other_messages;
    return;
  }
  SensorSample s;
  if (!rotation_sample(number, body, sink, s)) return;
  if (tracker && tracker->accel_apart.test(s.sensor_id)) {
    tracker->held = s;
    tracker->holding = true;
    tracker->held_ns = arrival_ns;
    next_tick_ns_ = std::min(next_tick_ns_, arrival_ns + kHoldForAccelNs);
    return;
  }
  emit(sink, s);
}

void SlimeVrDecoder::decode_bundle(std::uint64_t number, std::span<const std::uint8_t> body,
                                   SampleSink& sink) {
  if (body.empty()) {
    ++stats_.other_messages;  // an empty bundle carries nothing
    return;
  }
  ++bundle_serial_;
  if (bundle_serial_ == 0) {  // wrapped: no stale stamp may match
    accel_bundle_.fill(0);
    bundle_serial_ = 1;
  }
  bundle_samples_.clear();
  for (std::size_t pos = 0; pos < body.size();) {
    const std::size_t length = be16(&body[pos]);
    const std::span<const std::uint8_t> inner = body.subspan(pos + kBundleLengthSize, length);
    pos += kBundleLengthSize + length;
    const std::uint32_t type = be32(inner.data());
    const std::span<const std::uint8_t> inner_body = inner.subspan(kInnerHeaderSize);
    if (type == kAccel) {
      ++stats_.other_messages;
      const std::uint8_t sensor = accel_sensor(inner_body);
      Vec3 a;
      if (!read_accel(inner_body, a)) continue;
      // The latest rotation of that sensor in this bundle that has none yet, else a later one.
      auto it = std::find_if(bundle_samples_.rbegin(), bundle_samples_.rend(),
                             [&](const SensorSample& s) { return s.sensor_id == sensor; });
      if (it != bundle_samples_.rend() && !it->has(SensorSample::kAcceleration)) {
        it->acceleration = a;
        it->fields |= SensorSample::kAcceleration;
      } else {
        accel_[sensor] = a;
        accel_bundle_[sensor] = bundle_serial_;
      }
      continue;
    }
    if (type != kRotationData) {
      ++stats_.other_messages;
      continue;
    }
    SensorSample s;
    if (!rotation_sample(number, inner_body, sink, s)) continue;
    const auto sensor = std::size_t(s.sensor_id);
    if (accel_bundle_[sensor] == bundle_serial_) {
      s.acceleration = accel_[sensor];
      s.fields |= SensorSample::kAcceleration;
      accel_bundle_[sensor] = 0;
    }
    bundle_samples_.push_back(s);
  }
  for (const SensorSample& s : bundle_samples_) emit(sink, s);
  bundle_samples_.clear();
}

void SlimeVrDecoder::tick(std::int64_t now_ns, SampleSink& sink, MessageSink& messages) {
  if (now_ns < next_tick_ns_) return;
  std::int64_t next = INT64_MAX;
  for (std::size_t i = 0; i < trackers_.size(); ++i) {
    PeerStatus& peer = peers_[i];
    Tracker& t = trackers_[i];
    const std::int64_t silence = now_ns - peer.last_heard_ns;
    peer.connected = silence <= kTrackerTimeoutNs;
    if (peer.connected) next = std::min(next, peer.last_heard_ns + kTrackerTimeoutNs + 1);
    if (t.holding) {
      if (now_ns - t.held_ns >= kHoldForAccelNs) {
        t.holding = false;
        ++stats_.samples;
        sink.on_held_sample(peer.origin, t.held);
      } else {
        next = std::min(next, t.held_ns + kHoldForAccelNs);
      }
    }
    if (silence > kForgetAfterNs) continue;  // gone: no more keep-alives until it speaks again
    if (now_ns >= t.next_keep_alive_ns) {
      send(i, heartbeat_message(t.next_number++), messages);
      t.ping_id = std::int32_t(std::uint32_t(t.ping_id) + 1);
      t.ping_sent_ns = now_ns;
      t.ping_outstanding = true;
      send(i, ping_message(t.next_number++, t.ping_id), messages);
      t.next_keep_alive_ns = now_ns + kKeepAlivePeriodNs;
    }
    next = std::min(next, std::min(t.next_keep_alive_ns, peer.last_heard_ns + kForgetAfterNs + 1));
  }
  next_tick_ns_ = next;
}

}  // namespace microcap::slimevr
