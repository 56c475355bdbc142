// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/protocols/vmc.h"

#include <bit>
#include <cmath>
#include <cstring>
#include <string_view>

#include "bytes.h"

namespace microcap::vmc {
namespace {

using wire::be32;
float bef32(const std::uint8_t* p) { return std::bit_cast<float>(be32(p)); }

constexpr std::string_view kBundleTag{"#bundle\0", 8};
constexpr std::size_t kBundleHeader = 16;  // "#bundle\0" + the 8-byte time tag
constexpr std::string_view kBonePos = "/VMC/Ext/Bone/Pos";
constexpr std::string_view kRootPos = "/VMC/Ext/Root/Pos";
constexpr std::string_view kTime = "/VMC/Ext/T";
constexpr std::string_view kOk = "/VMC/Ext/OK";
constexpr std::string_view kTransformTags = ",sfffffff";
constexpr std::string_view kRootV21Tags = ",sfffffffffffff";  // + scale x y z, offset x y z

// An OSC-string at `pos`: NUL-terminated, padded with NULs to a multiple of 4 bytes. Moves `pos`
// past the padding; false when there is no NUL or the padding runs past the end.
bool read_string(std::span<const std::uint8_t> bytes, std::size_t& pos, std::string_view& out) {
  if (pos >= bytes.size()) return false;
  const void* nul = std::memchr(bytes.data() + pos, 0, bytes.size() - pos);
  if (!nul) return false;
  const std::size_t length = std::size_t(static_cast<const std::uint8_t*>(nul) - bytes.data()) - pos;
  const std::size_t next = pos + (length / 4 + 1) * 4;
  if (next > bytes.size()) return false;
  out = std::string_view(reinterpret_cast<const char*>(bytes.data() + pos), length);
  pos = next;
  return true;
}

// Text from the wire, printable and short, for a message naming what it got.
std::string shown(std::string_view text) {
  std::string out;
  for (char c : text.substr(0, 48)) out.push_back(c >= 0x20 && c < 0x7F ? c : '?');
  if (text.size() > 48) out += "...";
  return out;
}

}  // namespace

VmcDecoder::VmcDecoder() { pending_.reserve(kUnityRootBone + 1); }

void VmcDecoder::problem(SampleSink& sink, DropReason reason, std::size_t bytes, std::string what) {
  if (reason == DropReason::garbage) stats_.garbage_bytes += bytes;
  drop(sink, reason, bytes, what);
}

void VmcDecoder::feed(std::span<const std::uint8_t> datagram, SampleSink& sink) {
  stats_.bytes += datagram.size();
  pending_.clear();
  packet(datagram, 0, sink);
  if (pending_.empty()) return;
  ++packets_with_bones_;
  for (SensorSample& s : pending_) {
    s.counter = packets_with_bones_;
    if (has_time_) {
      s.device_time_s = time_s_;
      s.fields |= SensorSample::kDeviceTime;
    }
    emit(sink, s);
  }
  pending_.clear();
}

void VmcDecoder::packet(std::span<const std::uint8_t> bytes, int depth, SampleSink& sink) {
  if (bytes.size() >= kBundleTag.size() &&
      std::memcmp(bytes.data(), kBundleTag.data(), kBundleTag.size()) == 0) {
    if (depth >= kMaxBundleDepth) {
      problem(sink, DropReason::malformed, bytes.size(),
              "OSC bundle nested deeper than " + std::to_string(kMaxBundleDepth));
      return;
    }
    if (bytes.size() < kBundleHeader) {
      problem(sink, DropReason::bad_length, bytes.size(),
              "OSC bundle of " + std::to_string(bytes.size()) + " bytes: shorter than its 16-byte header");
      return;
    }
    if (depth == 0) frame_found();
    for (std::size_t pos = kBundleHeader; pos < bytes.size();) {
      const std::size_t left = bytes.size() - pos;
      const std::int64_t size = left >= 4 ? std::int32_t(be32(&bytes[pos])) : -1;
      if (left < 4 || size < 0 || size % 4 != 0 || std::uint64_t(size) > left - 4) {
        problem(sink, DropReason::bad_length, left,
                left < 4 ? "OSC bundle ends inside an element's size"
                         : "OSC bundle element of " + std::to_string(size) + " bytes where " +
                               std::to_string(left - 4) + " are left (sizes are multiples of 4)");
        return;  // the elements before it are kept
      }
      packet(bytes.subspan(pos + 4, std::size_t(size)), depth + 1, sink);
      pos += 4 + std::size_t(size);
    }
    return;
  }
  if (bytes.empty() || bytes[0] != '/') {
    problem(sink, DropReason::garbage, bytes.size(),
            bytes.empty() ? "empty OSC packet" : "not an OSC message or bundle (starts with byte " +
                                                     std::to_string(bytes[0]) + ")");
    return;
  }
  if (depth == 0) frame_found();
  message(bytes, sink);
}

void VmcDecoder::message(std::span<const std::uint8_t> bytes, SampleSink& sink) {
  std::size_t pos = 0;
  std::string_view address, tags;
  if (!read_string(bytes, pos, address)) {
    problem(sink, DropReason::malformed, bytes.size(), "OSC address without its NUL and padding");
    return;
  }
  const bool transform = address == kBonePos || address == kRootPos;
  if (!transform && address != kTime && address != kOk) {
    ++stats_.other_messages;  // VMC's blend shapes, trackers, cameras...: counted, not read
    return;
  }
  if (!read_string(bytes, pos, tags) || tags.empty() || tags[0] != ',') {
    problem(sink, DropReason::malformed, bytes.size(),
            std::string(address) + ": no OSC type tag string");
    return;
  }
  const auto wrong_tags = [&](std::string_view expected) {
    problem(sink, DropReason::malformed, bytes.size(),
            std::string(address) + ": type tags '" + shown(tags) + "', expected '" +
                std::string(expected) + "'");
  };
  const auto truncated = [&] {
    problem(sink, DropReason::malformed, bytes.size(),
            std::string(address) + ": arguments truncated (" + std::to_string(bytes.size()) +
                " bytes for type tags '" + shown(tags) + "')");
  };
  if (address == kTime || address == kOk) {
    const char want = address == kTime ? 'f' : 'i';
    if (tags.size() < 2 || tags[1] != want) return wrong_tags(address == kTime ? ",f" : ",i...");
    if (bytes.size() - pos < 4) return truncated();
    if (address == kTime) {
      const float t = bef32(&bytes[pos]);
      if (!std::isfinite(t)) {
        return problem(sink, DropReason::malformed, bytes.size(), "/VMC/Ext/T: time is not finite");
      }
      time_s_ = t;
      has_time_ = true;
    } else {
      loaded_ = int(std::int32_t(be32(&bytes[pos])));
    }
    ++stats_.other_messages;
    return;
  }
  if (tags != kTransformTags && !(address == kRootPos && tags == kRootV21Tags)) {
    return wrong_tags(address == kRootPos ? ",sfffffff (or 6 more f)" : kTransformTags);
  }
  std::string_view name;
  if (!read_string(bytes, pos, name) || bytes.size() - pos < 7 * 4) return truncated();
  float v[7];
  for (int i = 0; i < 7; ++i) v[i] = bef32(&bytes[pos + 4 * std::size_t(i)]);
  int bone = kUnityRootBone;
  if (address == kBonePos) {
    bone = find_pose_bone(unity_humanoid_skeleton(), name);
    if (bone < 0 || bone == kUnityRootBone) {
      ++unknown_bones_;
      return;
    }
  }
  // Unity's frame is left-handed (+X right, +Y up, +Z forward); mirroring X makes it H-Anim's
  // (+X the figure's left): positions (-x, y, z), rotations (x, -y, -z, w) (docs/conventions.md).
  const Vec3 position(-v[0], v[1], v[2]);
  const Quat wire(v[6], v[3], -v[4], -v[5]);  // GLM's constructor is w first
  SensorSample s;
  if (normalize(wire, s.orientation) != QuatStatus::ok || !std::isfinite(position.x) ||
      !std::isfinite(position.y) || !std::isfinite(position.z)) {
    return problem(sink, DropReason::bad_orientation, 0,
                   std::string(address) + " '" + shown(name) + "': rotation zero or not finite, "
                   "or position not finite");
  }
  s.sensor_id = pose_sensor_id(0, std::uint32_t(bone));
  s.fields = SensorSample::kPose | SensorSample::kPosition;
  s.position = position;
  for (SensorSample& p : pending_) {
    if (p.sensor_id == s.sensor_id) {  // a bone twice in one packet: the later one holds
      p = s;
      return;
    }
  }
  pending_.push_back(s);
}

}  // namespace microcap::vmc
