// SPDX-License-Identifier: GPL-3.0-or-later
// SlimeVR packets for the decoder tests, built here from the published layout
// (../shared/reference/protocols.md) rather than shared with the decoder.
#pragma once

#include <bit>
#include <cstdint>
#include <optional>
#include <vector>

#include "microcap/body/quat.h"

namespace microcap::slimevr {

using Bytes = std::vector<std::uint8_t>;

// Big-endian writers.
inline void put16(Bytes& out, std::uint16_t v) {
  out.push_back(std::uint8_t(v >> 8));
  out.push_back(std::uint8_t(v));
}
inline void put32(Bytes& out, std::uint32_t v) {
  put16(out, std::uint16_t(v >> 16));
  put16(out, std::uint16_t(v));
}
inline void put64(Bytes& out, std::uint64_t v) {
  put32(out, std::uint32_t(v >> 32));
  put32(out, std::uint32_t(v));
}
inline void putf(Bytes& out, float v) { put32(out, std::bit_cast<std::uint32_t>(v)); }

inline Bytes header(std::uint32_t type, std::uint64_t number) {
  Bytes out;
  put32(out, type);
  put64(out, number);
  return out;
}

// Rotation data body: sensor id, data type, x, y, z, w, accuracy.
inline Bytes rotation_body(std::uint8_t sensor, float x, float y, float z, float w, std::uint8_t accuracy = 3) {
  Bytes out = {sensor, 1};
  for (float c : {x, y, z, w}) putf(out, c);
  out.push_back(accuracy);
  return out;
}
inline Bytes rotation_body(std::uint8_t sensor, const Quat& q, std::uint8_t accuracy = 3) {
  return rotation_body(sensor, q.x, q.y, q.z, q.w, accuracy);
}

inline Bytes packet(std::uint32_t type, std::uint64_t number, const Bytes& body = {}) {
  Bytes out = header(type, number);
  out.insert(out.end(), body.begin(), body.end());
  return out;
}

// An inner packet of a bundle: u16 length (of type + body), u32 type, body.
inline void put_inner(Bytes& bundle, std::uint32_t type, const Bytes& body = {},
               std::optional<std::uint16_t> length = std::nullopt) {
  put16(bundle, length ? *length : std::uint16_t(4 + body.size()));
  put32(bundle, type);
  bundle.insert(bundle.end(), body.begin(), body.end());
}

}  // namespace microcap::slimevr
