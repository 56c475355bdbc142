// SPDX-License-Identifier: GPL-3.0-or-later
// HID report descriptor walking (HID 1.11 section 6.2.2), only as far as locating the sensor
// Quaternion input field; see hid_descriptor.h.
#include "microcap/protocols/hid_descriptor.h"

#include <cmath>
#include <cstdio>
#include <map>
#include <vector>

namespace microcap::hid {
namespace {

// Item types and tags (HID 1.11 6.2.2.4-6.2.2.8).
enum : std::uint8_t { kMain = 0, kGlobal = 1, kLocal = 2, kReserved = 3 };
enum : std::uint8_t { kInput = 0x8, kOutput = 0x9, kCollection = 0xA, kFeature = 0xB,
                      kEndCollection = 0xC };
enum : std::uint8_t { kUsagePage = 0x0, kLogicalMin = 0x1, kLogicalMax = 0x2, kUnitExponent = 0x5,
                      kReportSize = 0x7, kReportId = 0x8, kReportCount = 0x9, kPush = 0xA,
                      kPop = 0xB };
enum : std::uint8_t { kUsage = 0x0, kUsageMin = 0x1, kUsageMax = 0x2 };
constexpr std::uint8_t kLongItemPrefix = 0xFE;

constexpr std::uint32_t kQuaternion = std::uint32_t(kUsagePageSensors) << 16 | kUsageQuaternion;
constexpr std::uint32_t kOrientation =
    std::uint32_t(kUsagePageSensors) << 16 | kUsageDeviceOrientation;
constexpr std::uint32_t kRelativeOrientation =
    std::uint32_t(kUsagePageSensors) << 16 | kUsageRelativeOrientation;
constexpr std::size_t kMaxUsages = 1024;     // per main item; more are ignored (never a quaternion)
constexpr std::size_t kMaxDepth = 64;        // collections and Push levels
constexpr std::uint64_t kMaxReportBits = 8u * 65536u;

struct Globals {
  std::uint16_t usage_page = 0;
  std::uint32_t logical_min_u = 0, logical_max_u = 0;
  std::int32_t logical_min = 0, logical_max_s = 0;
  int unit_exponent = 0;
  std::uint32_t report_size = 0;
  std::uint32_t report_count = 0;
  std::uint8_t report_id = 0;
};

// A local Usage: 4-byte data carries its own page (an "extended usage"); shorter data takes the
// Usage Page in force at the main item it belongs to.
struct LocalUsage {
  std::uint32_t value;
  bool extended;
};

std::int32_t sign_extend(std::uint32_t value, std::size_t bytes) {
  if (bytes == 0) return 0;
  if (bytes >= 4) return std::int32_t(value);
  const unsigned bits = unsigned(bytes) * 8;
  const std::uint32_t sign = 1u << (bits - 1);
  return std::int32_t((value ^ sign) - sign);
}

std::string hex(unsigned value, int digits = 2) {
  char text[16];
  std::snprintf(text, sizeof text, "0x%0*X", digits, value);
  return text;
}

}  // namespace

std::optional<QuaternionLayout> find_quaternion(std::span<const std::uint8_t> d, std::string* why) {
  auto fail = [&](std::string message) -> std::optional<QuaternionLayout> {
    if (why) *why = std::move(message);
    return std::nullopt;
  };
  Globals g;
  std::vector<Globals> pushed;
  std::vector<LocalUsage> usages;
  std::int64_t usage_min = -1, usage_max = -1;  // -1: not given
  std::vector<std::uint32_t> collections;  // usage (page << 16 | id) of each open collection
  std::map<std::uint8_t, std::uint64_t> input_bits;  // per report ID
  bool numbered = false;  // any Report ID item: then every report carries one
  std::optional<QuaternionLayout> found;
  std::string rejected;  // why a Quaternion usage seen on the way did not qualify

  const auto resolve = [&](const LocalUsage& u) {
    return u.extended ? u.value : (std::uint32_t(g.usage_page) << 16 | (u.value & 0xFFFF));
  };
  const auto push_range = [&] {
    for (std::int64_t v = usage_min; v <= usage_max && usages.size() < kMaxUsages; ++v) {
      usages.push_back({std::uint32_t(v), false});
    }
    usage_min = usage_max = -1;
  };

  std::size_t pos = 0;
  while (pos < d.size()) {
    const std::uint8_t prefix = d[pos];
    if (prefix == kLongItemPrefix) {
      // Long item: FE, bDataSize, bLongItemTag, data. None is defined; skip it whole.
      if (pos + 3 > d.size() || pos + 3 + d[pos + 1] > d.size()) {
        return fail("truncated long item at byte " + std::to_string(pos) + " of " +
                    std::to_string(d.size()));
      }
      pos += 3 + std::size_t(d[pos + 1]);
      continue;
    }
    const std::size_t size = (prefix & 3) == 3 ? 4 : (prefix & 3);
    const std::uint8_t type = (prefix >> 2) & 3, tag = prefix >> 4;
    if (pos + 1 + size > d.size()) {
      return fail("truncated item at byte " + std::to_string(pos) + " (prefix " + hex(prefix) +
                  " needs " + std::to_string(size) + " data bytes; the descriptor has " +
                  std::to_string(d.size() - pos - 1) + " left)");
    }
    std::uint32_t data = 0;
    for (std::size_t i = 0; i < size; ++i) data |= std::uint32_t(d[pos + 1 + i]) << (8 * i);
    const std::size_t at = pos;
    pos += 1 + size;

    if (type == kGlobal) {
      switch (tag) {
        case kUsagePage: g.usage_page = std::uint16_t(data); break;
        case kLogicalMin:
          g.logical_min_u = data;
          g.logical_min = sign_extend(data, size);
          break;
        case kLogicalMax:
          g.logical_max_u = data;
          g.logical_max_s = sign_extend(data, size);
          break;
        case kUnitExponent:
          // The spec's 4-bit two's-complement nibble (0x0E = -2); many devices write a whole
          // signed byte instead (0xFE = -2), so wider values are sign-extended by their size.
          g.unit_exponent = data <= 0xF ? int(data ^ 8u) - 8 : sign_extend(data, size);
          break;
        case kReportSize: g.report_size = data; break;
        case kReportCount: g.report_count = data; break;
        case kReportId:
          if (data == 0 || data > 0xFF) {
            return fail("Report ID " + std::to_string(data) + " at byte " + std::to_string(at) +
                        " (must be 1..255)");
          }
          g.report_id = std::uint8_t(data);
          numbered = true;
          break;
        case kPush:
          if (pushed.size() >= kMaxDepth) return fail("Push nested too deep at byte " + std::to_string(at));
          pushed.push_back(g);
          break;
        case kPop:
          if (pushed.empty()) return fail("Pop without Push at byte " + std::to_string(at));
          g = pushed.back();
          pushed.pop_back();
          break;
        default: break;  // physical range, unit: not needed here
      }
      continue;
    }
    if (type == kLocal) {
      if (tag == kUsage && usages.size() < kMaxUsages) usages.push_back({data, size == 4});
      if (tag == kUsageMin) {
        usage_min = data & 0xFFFF;
        if (usage_max >= 0) push_range();
      }
      if (tag == kUsageMax) {
        usage_max = data & 0xFFFF;
        if (usage_min >= 0) push_range();
      }
      continue;  // designators, strings, delimiters: not needed
    }
    if (type == kReserved) continue;  // reserved short items: skipped like long ones

    // Main items. Each one consumes the local items before it.
    if (tag == kCollection) {
      if (collections.size() >= kMaxDepth) return fail("collections nested too deep at byte " + std::to_string(at));
      collections.push_back(usages.empty() ? 0 : resolve(usages.front()));
    } else if (tag == kEndCollection) {
      if (collections.empty()) return fail("End Collection without Collection at byte " + std::to_string(at));
      collections.pop_back();
    } else if (tag == kInput) {
      if (numbered && g.report_id == 0) {
        return fail("the Input item at byte " + std::to_string(at) +
                    " comes before any Report ID, in a descriptor that uses them");
      }
      const std::uint64_t bits = std::uint64_t(g.report_size) * g.report_count;
      std::uint64_t& offset = input_bits[g.report_id];
      const bool constant = data & 1, variable = data & 2;
      if (!found && !constant && variable && !usages.empty()) {
        for (std::uint32_t i = 0; i < g.report_count && i < kMaxUsages; ++i) {
          const auto usage_of = [&](std::uint32_t k) {
            return resolve(usages[std::min<std::size_t>(k, usages.size() - 1)]);
          };
          if (usage_of(i) != kQuaternion) continue;
          // Values carrying the usage (the last usage repeats to the end); 5 is enough to know.
          std::uint32_t n = 1;
          while (n < 5 && i + n < g.report_count && usage_of(i + n) == kQuaternion) ++n;
          if (n != 4) {
            rejected = "a Quaternion field at byte " + std::to_string(at) + " has " +
                       std::to_string(n) + " values, not 4";
          } else if (g.report_size < 2 || g.report_size > 32) {
            rejected = "a Quaternion field at byte " + std::to_string(at) + " has " +
                       std::to_string(g.report_size) + "-bit values (2..32 supported)";
          } else {
            QuaternionLayout q;
            q.report_id = g.report_id;
            q.bit_offset = std::uint32_t(offset + std::uint64_t(i) * g.report_size);
            q.bit_size = g.report_size;
            q.count = 4;
            q.logical_min = g.logical_min;
            q.logical_max = g.logical_min < 0 ? g.logical_max_s : std::int32_t(g.logical_max_u);
            q.unit_exponent = g.unit_exponent;
            for (const std::uint32_t c : collections) {
              q.in_orientation_collection |= c == kOrientation;
              q.own_heading |= c == kRelativeOrientation;
            }
            found = q;
          }
          break;
        }
      }
      offset += bits;
      if (offset > kMaxReportBits) {
        return fail("input report " + std::to_string(g.report_id) + " grows past " +
                    std::to_string(kMaxReportBits / 8) + " bytes at byte " + std::to_string(at));
      }
    }
    // Output and Feature items do not move input offsets.
    usages.clear();
    usage_min = usage_max = -1;
  }
  if (numbered && input_bits.count(0)) {
    return fail("an Input item comes before any Report ID, in a descriptor that uses them");
  }
  if (!found) {
    return fail(rejected.empty()
                    ? "no Quaternion input field (usage page 0x20, usage 0x0483) in the descriptor"
                    : rejected);
  }
  found->report_bits = std::uint32_t(input_bits[found->report_id]);
  return found;
}

std::optional<std::array<double, 4>> extract_quaternion(const QuaternionLayout& layout,
                                                        std::span<const std::uint8_t> report,
                                                        std::string* why) {
  auto fail = [&](std::string message) -> std::optional<std::array<double, 4>> {
    if (why) *why = std::move(message);
    return std::nullopt;
  };
  if (layout.count != 4 || layout.bit_size < 2 || layout.bit_size > 32) {
    return fail("not a quaternion layout (" + std::to_string(layout.count) + " values of " +
                std::to_string(layout.bit_size) + " bits)");
  }
  std::span<const std::uint8_t> data = report;
  if (layout.report_id != 0) {
    if (report.empty()) return fail("empty report");
    if (report[0] != layout.report_id) {
      return fail("report " + std::to_string(report[0]) + " is not the orientation report " +
                  std::to_string(layout.report_id));
    }
    data = report.subspan(1);
  }
  const std::uint64_t end = std::uint64_t(layout.bit_offset) + 4ull * layout.bit_size;
  if (end > std::uint64_t(data.size()) * 8) {
    return fail("report of " + std::to_string(report.size()) + " bytes is too short for the quaternion (needs " +
                std::to_string((end + 7) / 8 + (layout.report_id ? 1 : 0)) + ")");
  }
  const double scale = std::pow(10.0, layout.unit_exponent);
  std::array<double, 4> out{};
  for (std::uint32_t k = 0; k < 4; ++k) {
    const std::uint64_t first = layout.bit_offset + std::uint64_t(k) * layout.bit_size;
    // Gather the (at most 5) bytes the value touches, LSB first, then cut it out.
    std::uint64_t window = 0;
    const std::size_t byte0 = std::size_t(first / 8), shift = std::size_t(first % 8);
    const std::size_t nbytes = (shift + layout.bit_size + 7) / 8;
    for (std::size_t b = 0; b < nbytes; ++b) window |= std::uint64_t(data[byte0 + b]) << (8 * b);
    std::uint64_t raw = (window >> shift) & ((std::uint64_t(1) << layout.bit_size) - 1);
    std::int64_t value = std::int64_t(raw);
    if (layout.logical_min < 0 && (raw >> (layout.bit_size - 1)) & 1) {
      value -= std::int64_t(1) << layout.bit_size;  // two's complement
    }
    out[k] = double(value) * scale;
  }
  return out;
}

}  // namespace microcap::hid
