// SPDX-License-Identifier: GPL-3.0-or-later
// Private to the decoders: reading fixed-width integers of either byte order from a wire buffer.
#pragma once

#include <cstdint>

namespace microcap::wire {

inline std::uint16_t be16(const std::uint8_t* p) { return std::uint16_t((p[0] << 8) | p[1]); }
inline std::uint32_t be32(const std::uint8_t* p) {
  return (std::uint32_t(p[0]) << 24) | (std::uint32_t(p[1]) << 16) | (std::uint32_t(p[2]) << 8) |
         std::uint32_t(p[3]);
}
inline std::uint64_t be64(const std::uint8_t* p) {
  return (std::uint64_t(be32(p)) << 32) | std::uint64_t(be32(p + 4));
}
inline std::uint16_t le16(const std::uint8_t* p) { return std::uint16_t(p[0] | (p[1] << 8)); }
inline std::uint32_t le32(const std::uint8_t* p) {
  return std::uint32_t(p[0]) | (std::uint32_t(p[1]) << 8) | (std::uint32_t(p[2]) << 16) |
         (std::uint32_t(p[3]) << 24);
}

}  // namespace microcap::wire
