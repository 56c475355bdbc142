// SPDX-License-Identifier: GPL-3.0-or-later
// HID report descriptors, as far as MicroCap needs them: where a HID sensor (usage page 0x20)
// puts its orientation quaternion (data field usage 0x0483) in its input reports, and reading
// that quaternion out of a report, for the HID orientation decoder (hid_orientation.h). Pure
// functions over bytes: no hidapi, no device.
//
// Wire facts (/work/shared/reference/protocols.md, HID 1.11 section 6.2.2): a descriptor is a
// list of items; a short item is a prefix byte `tag << 4 | type << 2 | size-code` (size-code 0,
// 1, 2, 3 = 0, 1, 2, 4 data bytes, little-endian) and a long item is `FE size tag data...`. Report
// fields are packed LSB first, little-endian, one after another in descriptor order within each
// report ID; a report with an ID starts with that ID byte.
//
// Component order: x, y, z, w, as Windows and Linux IIO expose the HID Quaternion field. This
// still has to be confirmed against a real device's descriptor (protocols.md says so too).
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>


namespace microcap::hid {

constexpr std::uint16_t kUsagePageSensors = 0x20;
constexpr std::uint16_t kUsageDeviceOrientation = 0x8A;  // a collection
// A collection: accelerometer and gyroscope only, no magnetometer, so its heading is the sensor's
// own (Android's and Windows' "game rotation vector").
constexpr std::uint16_t kUsageRelativeOrientation = 0x8E;
constexpr std::uint16_t kUsageQuaternion = 0x0483;       // data field, 4 values

// Where the quaternion sits in its input report.
struct QuaternionLayout {
  std::uint8_t report_id = 0;     // 0 when the device numbers no reports (no ID byte)
  std::uint32_t bit_offset = 0;   // of the first value, counted after the report ID byte if any
  std::uint32_t bit_size = 0;     // of each value: 16 or 32 in practice (1..32 accepted)
  std::uint32_t count = 0;        // always 4 (x, y, z, w)
  std::int32_t logical_min = 0;   // values are signed when this is negative
  std::int32_t logical_max = 0;
  int unit_exponent = 0;          // value = raw * 10^unit_exponent
  bool in_orientation_collection = false;  // inside a Device Orientation (0x8A) collection
  bool own_heading = false;  // inside a Relative Orientation (0x8E) collection: no magnetometer
  std::uint32_t report_bits = 0;  // all input bits of this report ID (without the ID byte)

  // Bytes of the whole input report as hidapi returns it, ID byte included.
  std::size_t report_bytes() const { return (report_id ? 1 : 0) + (report_bits + 7) / 8; }
};

// Finds the first Quaternion (page 0x20, usage 0x0483) variable field among the input items.
// Empty with *why on a descriptor without one, or one that is malformed (a truncated item, an
// unbalanced Pop, report ID 0, ...). Long items are skipped, as the HID spec asks of parsers.
std::optional<QuaternionLayout> find_quaternion(std::span<const std::uint8_t> descriptor,
                                                std::string* why);

// The quaternion of one input report (as hidapi reads it: ID byte first when the layout has an
// ID), scaled by 10^unit_exponent, in x, y, z, w order and not normalised. Empty with *why when
// the report has another ID or is too short for the field.
std::optional<std::array<double, 4>> extract_quaternion(const QuaternionLayout& layout,
                                                        std::span<const std::uint8_t> report,
                                                        std::string* why);

}  // namespace microcap::hid
