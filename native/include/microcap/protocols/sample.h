// SPDX-License-Identifier: GPL-3.0-or-later
// What every sensor protocol decodes into (protocols/decoder.h has the decoders' interface).
#pragma once

#include <cstdint>

#include "microcap/body/quat.h"

namespace microcap {

// The frame a sensor's orientation is relative to, where the protocol says (docs/conventions.md:
// the calibration's q_HW turns it into the H-Anim world).
enum class SensorWorld : std::uint8_t { unknown = 0, enu = 1, ned = 2, nwu = 3 };

// One orientation sample of one sensor, or, from a pose source (a program that solves its own
// skeleton and streams it: VMC, later Rokoko and MVN), one bone of that skeleton (kPose). A pose
// source's bones ride the same Source path as sensors (rings, latest(), drain(), per-id rate and
// loss, the raw datagrams kept for takes): `sensor_id` is actor << 8 | bone, where bone indexes
// the sender's bone table (protocols/pose_skeletons.h) and actor numbers the sender's performers
// (0 for a single one), and the samples of one sender frame share `device_time_s` and `counter`.
// Docs: docs/architecture.md "Pose sources".
struct SensorSample {
  enum Field : std::uint32_t {
    kCounter = 1u << 0,       // `counter` holds the device's frame or packet counter
    kDeviceTime = 1u << 1,    // `device_time_s` holds the device's own clock
    kAcceleration = 1u << 2,  // `acceleration` is valid
    kAngularRate = 1u << 3,   // `angular_rate` is valid
    kStatus = 1u << 4,        // `status` is valid
    // The orientation's heading is the sensor's own (no magnetometer behind it), as the protocol
    // or the record says: its world shares only the vertical with other sensors' worlds.
    kOwnHeading = 1u << 5,
    // A pose source's bone: `orientation` is the bone's rotation relative to its parent bone
    // (local), in the sender's frame made right-handed at the decoder (docs/conventions.md,
    // "Pose sources"), and the sender's own rest pose is the identity; not a sensor reading.
    kPose = 1u << 6,
    // `position` is valid: with kPose the bone's position relative to its parent (local), metres.
    kPosition = 1u << 7,
    // With kPose: `orientation` is relative to the sender's world, not the parent (Rokoko).
    kWorldRotation = 1u << 8,
  };
  std::uint32_t sensor_id = 0;  // per source: which sensor of a device (0 for a single sensor)
  std::uint32_t fields = 0;     // Field bits
  std::uint64_t counter = 0;    // as the device counts (not unwrapped)
  double device_time_s = 0.0;
  std::int64_t arrival_ns = 0;  // steady clock, stamped where bytes arrive (0 from a decoder)
  Quat orientation{1, 0, 0, 0};  // x, y, z, w; unit; sensor frame -> sensor world
  Vec3 acceleration{0.0f};       // m/s^2, sensor frame
  Vec3 angular_rate{0.0f};       // rad/s, sensor frame
  Vec3 position{0.0f};           // kPosition: metres (a pose source's bone, local to its parent)
  std::uint32_t status = 0;      // protocol-specific status bits
  SensorWorld world = SensorWorld::unknown;
  // Set by the Source, not the decoder: the sensor's counter unwrapped and continued across
  // restarts (its delivery index where it has no counter), so a recorder can put a sample that
  // came after its successor back in its place. 0 from a decoder.
  std::int64_t sequence = 0;

  bool has(Field f) const { return (fields & f) != 0; }
  std::uint32_t actor() const { return sensor_id >> 8; }
  std::uint32_t bone() const { return sensor_id & 0xFFu; }
};

inline constexpr std::uint32_t pose_sensor_id(std::uint32_t actor, std::uint32_t bone) {
  return actor << 8 | (bone & 0xFFu);
}

}  // namespace microcap
