// SPDX-License-Identifier: GPL-3.0-or-later
// The HID report-descriptor parser and report extraction on descriptors written here by hand
// from the HID 1.11 item encoding, and the HID orientation decoder they feed.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "microcap/protocols/hid_descriptor.h"
#include "microcap/protocols/hid_orientation.h"
#include "microcap/protocols/registry.h"

namespace microcap {
namespace {

using Bytes = std::vector<std::uint8_t>;

bool contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

// ---- HID report descriptors ---------------------------------------------------------------

// An orientation sensor as HID 1.11 encodes it. Short item prefix = tag << 4 | type << 2 | size
// code (type 0 main, 1 global, 2 local; size code 1, 2, 3 = 1, 2, 4 data bytes, little-endian).
const Bytes kOrientation16 = {
    0x05, 0x20,        // Usage Page (Sensors)              tag 0, global, 1 byte
    0x09, 0x8A,        // Usage (Device Orientation)        tag 0, local, 1 byte
    0xA1, 0x00,        // Collection (Physical)             tag A, main, 1 byte
    0x85, 0x01,        //   Report ID (1)                   tag 8, global
    0x0A, 0x01, 0x02,  //   Usage (0x0201, sensor state)    tag 0, local, 2 bytes
    0x15, 0x00,        //   Logical Minimum (0)             tag 1, global
    0x25, 0x06,        //   Logical Maximum (6)             tag 2, global
    0x75, 0x08,        //   Report Size (8)                 tag 7, global
    0x95, 0x01,        //   Report Count (1)                tag 9, global
    0x81, 0x02,        //   Input (Data, Variable, Absolute) tag 8, main
    0x0A, 0x83, 0x04,  //   Usage (0x0483, Quaternion)      within page 0x20
    0x16, 0x01, 0x80,  //   Logical Minimum (-32767)        2 bytes, 0x8001
    0x26, 0xFF, 0x7F,  //   Logical Maximum (32767)
    0x75, 0x10,        //   Report Size (16)
    0x95, 0x04,        //   Report Count (4)
    0x55, 0x0C,        //   Unit Exponent (-4, as the spec's 4-bit nibble)  tag 5, global
    0x81, 0x02,        //   Input (Data, Variable, Absolute)
    0xC0,              // End Collection                    tag C, main, no data
};

// The same field as 32-bit values, named by an extended usage (page in the upper 16 bits) while
// the usage page is Generic Desktop, after 4 bits of constant padding (so nothing is byte-
// aligned), with no report IDs and a unit exponent written as a whole signed byte.
const Bytes kOrientation32 = {
    0x05, 0x01,                    // Usage Page (Generic Desktop)
    0x09, 0x00,                    // Usage (Undefined)
    0xA1, 0x01,                    // Collection (Application)
    0x75, 0x04,                    //   Report Size (4)
    0x95, 0x01,                    //   Report Count (1)
    0x81, 0x03,                    //   Input (Constant, Variable): padding
    0x0B, 0x83, 0x04, 0x20, 0x00,  //   Usage (Sensors 0x0483, Quaternion) tag 0, local, 4 bytes
    0x17, 0x01, 0x00, 0x00, 0x80,  //   Logical Minimum (-2147483647)     tag 1, global, 4 bytes
    0x27, 0xFF, 0xFF, 0xFF, 0x7F,  //   Logical Maximum (2147483647)
    0x75, 0x20,                    //   Report Size (32)
    0x95, 0x04,                    //   Report Count (4)
    0x55, 0xF7,                    //   Unit Exponent (-9, as a signed byte)
    0x81, 0x02,                    //   Input (Data, Variable, Absolute)
    0x75, 0x04,                    //   Report Size (4)
    0x95, 0x01,                    //   Report Count (1)
    0x81, 0x03,                    //   Input (Constant): padding to a whole byte
    0xC0,                          // End Collection
};

// A three-button mouse: no sensor anywhere.
const Bytes kMouse = {
    0x05, 0x01, 0x09, 0x02, 0xA1, 0x01,  // Generic Desktop, Mouse, Collection (Application)
    0x05, 0x09, 0x19, 0x01, 0x29, 0x03,  //   Buttons, Usage Minimum (1), Usage Maximum (3)
    0x15, 0x00, 0x25, 0x01, 0x75, 0x01, 0x95, 0x03, 0x81, 0x02,  // 3 x 1 bit
    0x75, 0x05, 0x95, 0x01, 0x81, 0x03,  //   padding
    0x05, 0x01, 0x09, 0x30, 0x09, 0x31,  //   Generic Desktop, X, Y
    0x15, 0x81, 0x25, 0x7F, 0x75, 0x08, 0x95, 0x02, 0x81, 0x06,  // 2 x 8 bits, relative
    0xC0,
};

void put16(Bytes& r, int v) {
  r.push_back(std::uint8_t(v & 0xFF));
  r.push_back(std::uint8_t((v >> 8) & 0xFF));
}

// Writes `value` (bit_size bits) at `bit`, LSB first.
void put_bits(Bytes& r, std::size_t bit, std::size_t bit_size, std::uint64_t value) {
  for (std::size_t i = 0; i < bit_size; ++i) {
    if ((value >> i) & 1) r[(bit + i) / 8] |= std::uint8_t(1u << ((bit + i) % 8));
  }
}

TEST(HidDescriptor, FindsThe16BitQuaternion) {
  std::string why;
  const auto layout = hid::find_quaternion(kOrientation16, &why);
  ASSERT_TRUE(layout) << why;
  EXPECT_EQ(layout->report_id, 1);
  EXPECT_EQ(layout->bit_offset, 8u);  // after the sensor state byte
  EXPECT_EQ(layout->bit_size, 16u);
  EXPECT_EQ(layout->count, 4u);
  EXPECT_EQ(layout->logical_min, -32767);
  EXPECT_EQ(layout->logical_max, 32767);
  EXPECT_EQ(layout->unit_exponent, -4);
  EXPECT_TRUE(layout->in_orientation_collection);
  EXPECT_EQ(layout->report_bits, 72u);
  EXPECT_EQ(layout->report_bytes(), 10u);
}

TEST(HidDescriptor, ExtractsAKnownQuaternion16) {
  std::string why;
  const auto layout = hid::find_quaternion(kOrientation16, &why);
  ASSERT_TRUE(layout) << why;
  // (1, 2, 3, 4) / sqrt(30) in units of 1e-4: x 0.1826, y -0.3651, z 0.5477, w 0.7303.
  Bytes report = {0x01, 0x02};  // report ID 1, sensor state 2
  put16(report, 1826);
  put16(report, -3651);
  put16(report, 5477);
  put16(report, 7303);
  const auto q = hid::extract_quaternion(*layout, report, &why);
  ASSERT_TRUE(q) << why;
  EXPECT_NEAR((*q)[0], 0.1826, 1e-12);
  EXPECT_NEAR((*q)[1], -0.3651, 1e-12);
  EXPECT_NEAR((*q)[2], 0.5477, 1e-12);
  EXPECT_NEAR((*q)[3], 0.7303, 1e-12);
}

TEST(HidDescriptor, FindsAndExtractsTheExtendedUsage32BitQuaternion) {
  std::string why;
  const auto layout = hid::find_quaternion(kOrientation32, &why);
  ASSERT_TRUE(layout) << why;
  EXPECT_EQ(layout->report_id, 0);
  EXPECT_EQ(layout->bit_offset, 4u);
  EXPECT_EQ(layout->bit_size, 32u);
  EXPECT_EQ(layout->logical_min, -2147483647);
  EXPECT_EQ(layout->logical_max, 2147483647);
  EXPECT_EQ(layout->unit_exponent, -9);
  EXPECT_FALSE(layout->in_orientation_collection);
  EXPECT_EQ(layout->report_bits, 136u);
  EXPECT_EQ(layout->report_bytes(), 17u);  // no ID byte

  // A rotation of 120 degrees about (1, 1, 1) / sqrt(3): (0.5, 0.5, 0.5, 0.5); x negated to
  // check the sign: (-0.5, 0.5, 0.5, 0.5), in units of 1e-9.
  Bytes report(17, 0);
  report[0] = 0x0F;  // padding bits set: must not leak into x
  const std::int64_t values[4] = {-500000000, 500000000, 500000000, 500000000};
  for (int k = 0; k < 4; ++k) put_bits(report, 4 + 32 * k, 32, std::uint32_t(values[k]));
  const auto q = hid::extract_quaternion(*layout, report, &why);
  ASSERT_TRUE(q) << why;
  EXPECT_NEAR((*q)[0], -0.5, 1e-12);
  EXPECT_NEAR((*q)[1], 0.5, 1e-12);
  EXPECT_NEAR((*q)[2], 0.5, 1e-12);
  EXPECT_NEAR((*q)[3], 0.5, 1e-12);
}

TEST(HidDescriptor, UnsignedRangeReadsUnsigned) {
  Bytes d = kOrientation16;
  // Logical Minimum (0), Logical Maximum (65535): values are unsigned.
  const Bytes from = {0x16, 0x01, 0x80, 0x26, 0xFF, 0x7F};
  const Bytes to = {0x15, 0x00, 0x27, 0xFF, 0xFF, 0x00, 0x00};
  auto at = std::search(d.begin(), d.end(), from.begin(), from.end());
  ASSERT_NE(at, d.end());
  at = d.erase(at, at + std::ptrdiff_t(from.size()));
  d.insert(at, to.begin(), to.end());
  std::string why;
  const auto layout = hid::find_quaternion(d, &why);
  ASSERT_TRUE(layout) << why;
  EXPECT_EQ(layout->logical_min, 0);
  EXPECT_EQ(layout->logical_max, 65535);
  Bytes report = {0x01, 0x00, 0xFF, 0xFF, 0, 0, 0, 0, 0, 0};
  const auto q = hid::extract_quaternion(*layout, report, &why);
  ASSERT_TRUE(q) << why;
  EXPECT_NEAR((*q)[0], 6.5535, 1e-12);
}

TEST(HidDescriptor, NoQuaternionIsNotFoundWithAReason) {
  std::string why;
  EXPECT_FALSE(hid::find_quaternion(kMouse, &why));
  EXPECT_TRUE(contains(why, "no Quaternion input field")) << why;
  why.clear();
  EXPECT_FALSE(hid::find_quaternion({}, &why));
  EXPECT_TRUE(contains(why, "no Quaternion input field")) << why;
  EXPECT_FALSE(hid::find_quaternion(kMouse, nullptr));
}

TEST(HidDescriptor, QuaternionOnlyInFeatureOrOutputOrConstantIsNotAnInput) {
  for (const std::uint8_t main : {0xB1, 0x91}) {  // Feature (tag B), Output (tag 9)
    Bytes d = kOrientation16;
    d[d.size() - 3] = main;  // the quaternion's Input item
    std::string why;
    EXPECT_FALSE(hid::find_quaternion(d, &why)) << int(main);
    EXPECT_TRUE(contains(why, "no Quaternion input field")) << why;
  }
  Bytes d = kOrientation16;
  d[d.size() - 2] = 0x03;  // Input (Constant, Variable)
  std::string why;
  EXPECT_FALSE(hid::find_quaternion(d, &why));
  d[d.size() - 2] = 0x00;  // Input (Data, Array): the usage is a selector, not four values
  EXPECT_FALSE(hid::find_quaternion(d, &why));
}

TEST(HidDescriptor, WrongValueCountOrSizeIsRejectedWithAReason) {
  Bytes d = kOrientation16;
  auto count = std::find(d.begin() + 30, d.end(), 0x95);  // the quaternion's Report Count
  ASSERT_NE(count, d.end());
  count[1] = 3;
  std::string why;
  EXPECT_FALSE(hid::find_quaternion(d, &why));
  EXPECT_TRUE(contains(why, "has 3 values, not 4")) << why;
  Bytes e = kOrientation16;
  auto size = std::find(e.begin() + 30, e.end(), 0x75);  // its Report Size
  ASSERT_NE(size, e.end());
  size[1] = 40;
  EXPECT_FALSE(hid::find_quaternion(e, &why));
  EXPECT_TRUE(contains(why, "40-bit values")) << why;
}

TEST(HidDescriptor, TruncatedItemsAreReportedAtEveryCut) {
  std::string full_why;
  const auto full = hid::find_quaternion(kOrientation16, &full_why);
  ASSERT_TRUE(full);
  for (std::size_t n = 0; n < kOrientation16.size(); ++n) {
    const Bytes cut(kOrientation16.begin(), kOrientation16.begin() + std::ptrdiff_t(n));
    std::string why;
    const auto layout = hid::find_quaternion(cut, &why);
    if (layout) {  // only once the quaternion's Input item is whole (End Collection missing)
      EXPECT_EQ(n, kOrientation16.size() - 1);
      EXPECT_EQ(layout->bit_offset, full->bit_offset);
    } else {
      EXPECT_FALSE(why.empty()) << n;
    }
  }
  // Cut inside "0A 83 04": a 2-byte Usage with 1 byte left.
  const Bytes cut(kOrientation16.begin(), kOrientation16.begin() + 23);
  std::string why;
  EXPECT_FALSE(hid::find_quaternion(cut, &why));
  EXPECT_TRUE(contains(why, "truncated item at byte 21")) << why;
  EXPECT_TRUE(contains(why, "prefix 0x0A")) << why;
  // A 4-byte item with none of its data.
  EXPECT_FALSE(hid::find_quaternion(Bytes{0x0B}, &why));
  EXPECT_TRUE(contains(why, "needs 4 data bytes")) << why;
}

TEST(HidDescriptor, LongItemsAreSkipped) {
  Bytes d = kOrientation16;
  // Long item: FE, bDataSize 3, bLongItemTag 0xF0, 3 data bytes; placed before the Collection.
  const Bytes long_item = {0xFE, 0x03, 0xF0, 0xAA, 0xBB, 0xCC};
  d.insert(d.begin() + 4, long_item.begin(), long_item.end());
  std::string why;
  const auto layout = hid::find_quaternion(d, &why);
  ASSERT_TRUE(layout) << why;
  EXPECT_EQ(layout->bit_offset, 8u);
  // One whose data runs past the end, and one cut inside its header.
  for (const Bytes& bad : {Bytes{0x05, 0x20, 0xFE, 0x05, 0xF0, 0xAA}, Bytes{0xFE, 0x05}, Bytes{0xFE}}) {
    EXPECT_FALSE(hid::find_quaternion(bad, &why));
    EXPECT_TRUE(contains(why, "truncated long item")) << why;
  }
}

TEST(HidDescriptor, MalformedStructureIsReported) {
  std::string why;
  EXPECT_FALSE(hid::find_quaternion(Bytes{0x85, 0x00}, &why));  // Report ID (0)
  EXPECT_TRUE(contains(why, "Report ID 0")) << why;
  EXPECT_FALSE(hid::find_quaternion(Bytes{0xB4}, &why));  // Pop (tag B, global, no data)
  EXPECT_TRUE(contains(why, "Pop without Push")) << why;
  EXPECT_FALSE(hid::find_quaternion(Bytes{0xC0}, &why));  // End Collection
  EXPECT_TRUE(contains(why, "End Collection without Collection")) << why;
  // An Input before the first Report ID in a descriptor that uses IDs.
  EXPECT_FALSE(hid::find_quaternion(Bytes{0x75, 0x08, 0x95, 0x01, 0x81, 0x02, 0x85, 0x01}, &why));
  EXPECT_TRUE(contains(why, "before any Report ID")) << why;
  // ... or after a Pop took the Report ID back to none.
  EXPECT_FALSE(hid::find_quaternion(Bytes{0xA4, 0x85, 0x01, 0xB4, 0x81, 0x02}, &why));
  EXPECT_TRUE(contains(why, "before any Report ID")) << why;
  // A report that grows without end.
  Bytes huge = {0x75, 0x20, 0x97, 0xFF, 0xFF, 0xFF, 0xFF, 0x81, 0x02};  // 32 bits x 2^32-1
  EXPECT_FALSE(hid::find_quaternion(huge, &why));
  EXPECT_TRUE(contains(why, "grows past")) << why;
  // Deep nesting is bounded.
  Bytes deep;
  for (int i = 0; i < 100; ++i) deep.insert(deep.end(), {0xA1, 0x00});
  EXPECT_FALSE(hid::find_quaternion(deep, &why));
  EXPECT_TRUE(contains(why, "nested too deep")) << why;
  Bytes pushes(100, 0xA4);  // Push
  EXPECT_FALSE(hid::find_quaternion(pushes, &why));
  EXPECT_TRUE(contains(why, "nested too deep")) << why;
}

TEST(HidDescriptor, PushAndPopRestoreTheGlobals) {
  Bytes d = kOrientation16;
  // Before the quaternion's Input: Push, Report Size (8), Pop: the 16 bits come back.
  const Bytes inserted = {0xA4, 0x75, 0x08, 0xB4};
  d.insert(d.end() - 3, inserted.begin(), inserted.end());
  std::string why;
  const auto layout = hid::find_quaternion(d, &why);
  ASSERT_TRUE(layout) << why;
  EXPECT_EQ(layout->bit_size, 16u);
}

TEST(HidDescriptor, RandomBytesNeverCrash) {
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> byte(0, 255), length(0, 64);
  for (int i = 0; i < 20000; ++i) {
    Bytes d(std::size_t(length(rng)));
    for (auto& b : d) b = std::uint8_t(byte(rng));
    std::string why;
    const auto layout = hid::find_quaternion(d, &why);
    if (!layout) {
      EXPECT_FALSE(why.empty());
      continue;
    }
    Bytes report(layout->report_bytes());
    for (auto& b : report) b = std::uint8_t(byte(rng));
    if (layout->report_id) report[0] = layout->report_id;
    EXPECT_TRUE(hid::extract_quaternion(*layout, report, &why)) << why;
  }
  // Mutations of a valid descriptor reach deeper.
  for (int i = 0; i < 20000; ++i) {
    Bytes d = kOrientation16;
    d[std::size_t(byte(rng)) % d.size()] = std::uint8_t(byte(rng));
    std::string why;
    if (hid::find_quaternion(d, &why)) continue;
    EXPECT_FALSE(why.empty());
  }
}

TEST(HidReport, ExtractionErrors) {
  std::string why;
  const auto layout = hid::find_quaternion(kOrientation16, &why);
  ASSERT_TRUE(layout) << why;
  EXPECT_FALSE(hid::extract_quaternion(*layout, Bytes{}, &why));
  EXPECT_TRUE(contains(why, "empty report")) << why;
  EXPECT_FALSE(hid::extract_quaternion(*layout, Bytes{0x02, 0, 0, 0, 0, 0, 0, 0, 0, 0}, &why));
  EXPECT_TRUE(contains(why, "report 2 is not the orientation report 1")) << why;
  EXPECT_FALSE(hid::extract_quaternion(*layout, Bytes{0x01, 0, 0, 0, 0, 0, 0, 0, 0}, &why));
  EXPECT_TRUE(contains(why, "9 bytes is too short")) << why;
  EXPECT_TRUE(contains(why, "needs 10")) << why;
  hid::QuaternionLayout bad = *layout;
  bad.count = 3;
  EXPECT_FALSE(hid::extract_quaternion(bad, Bytes(10, 1), &why));
  EXPECT_TRUE(contains(why, "not a quaternion layout")) << why;
  bad = *layout;
  bad.bit_size = 33;
  EXPECT_FALSE(hid::extract_quaternion(bad, Bytes(20, 1), &why));
  EXPECT_FALSE(hid::extract_quaternion(*layout, Bytes{0x02}, nullptr));
}

class Collect final : public SampleSink {
 public:
  void on_sample(const SensorSample& s) override { samples.push_back(s); }
  void on_drop(DropReason reason, std::size_t) override { drops.push_back(reason); }
  std::vector<SensorSample> samples;
  std::vector<DropReason> drops;
};

TEST(HidOrientationDecoder, ARelativeOrientationSaysItsHeadingIsItsOwn) {
  // The same sensor as a Relative Orientation (0x8E): accelerometer and gyroscope only, no
  // magnetometer, so every sample's heading is the sensor's own.
  Bytes relative = kOrientation16;
  ASSERT_EQ(relative[3], 0x8A);
  relative[3] = 0x8E;
  std::string why;
  const auto layout = hid::find_quaternion(relative, &why);
  ASSERT_TRUE(layout) << why;
  EXPECT_TRUE(layout->own_heading);
  EXPECT_FALSE(layout->in_orientation_collection);
  EXPECT_FALSE(hid::find_quaternion(kOrientation16, &why)->own_heading);
  Bytes report = {0x01, 0x00};
  for (const int v : {0, 0, 0, 10000}) put16(report, v);
  for (const bool own : {false, true}) {
    hid::HidOrientationDecoder decoder(*hid::find_quaternion(own ? relative : kOrientation16, &why), 0);
    Collect sink;
    decoder.feed(report, sink);
    ASSERT_EQ(sink.samples.size(), 1u);
    EXPECT_EQ((sink.samples[0].fields & SensorSample::kOwnHeading) != 0, own);
  }
}

TEST(HidOrientationDecoder, ReportsBecomeNormalisedSamples) {
  std::string why;
  const auto layout = hid::find_quaternion(kOrientation16, &why);
  ASSERT_TRUE(layout) << why;
  hid::HidOrientationDecoder decoder(*layout, 3);
  EXPECT_STREQ(decoder.protocol(), "hid-orientation");
  Collect sink;
  Bytes report = {0x01, 0x00};
  for (const int v : {1000, 2000, 3000, 4000}) put16(report, v);  // (1, 2, 3, 4) / 10: not unit
  decoder.feed(report, sink);
  ASSERT_EQ(sink.samples.size(), 1u);
  const SensorSample& s = sink.samples[0];
  EXPECT_EQ(s.sensor_id, 3u);
  const float n = std::sqrt(30.0f);
  EXPECT_NEAR(s.orientation.x, 1 / n, 1e-6);
  EXPECT_NEAR(s.orientation.y, 2 / n, 1e-6);
  EXPECT_NEAR(s.orientation.z, 3 / n, 1e-6);
  EXPECT_NEAR(s.orientation.w, 4 / n, 1e-6);

  decoder.feed(Bytes{0x05, 0x11}, sink);  // another report of the device
  EXPECT_EQ(decoder.stats().other_messages, 1u);
  decoder.feed(Bytes{0x01, 0x00, 0x01}, sink);  // too short
  decoder.feed(Bytes{0x01, 0x00, 0, 0, 0, 0, 0, 0, 0, 0}, sink);  // all zero: no rotation
  decoder.feed(Bytes{}, sink);
  ASSERT_EQ(sink.drops.size(), 2u);
  EXPECT_EQ(sink.drops[0], DropReason::bad_length);
  EXPECT_EQ(sink.drops[1], DropReason::bad_orientation);
  EXPECT_EQ(decoder.stats().samples, 1u);
  EXPECT_EQ(sink.samples.size(), 1u);

  // The registry makes one from the report descriptor the HID transport read at open.
  EXPECT_TRUE(needs_report_descriptor("hid-orientation"));
  EXPECT_FALSE(make_decoder("hid-orientation", nullptr, &why));
  EXPECT_EQ(why, "protocol hid-orientation needs a hid:// source");
  const ReportDescriptor unread{{}, "cannot read it"};
  EXPECT_FALSE(make_decoder("hid-orientation", &unread, &why));
  EXPECT_EQ(why, "the device reports no orientation quaternion (cannot read it)");
  const ReportDescriptor mouse{kMouse, ""};
  EXPECT_FALSE(make_decoder("hid-orientation", &mouse, &why));
  EXPECT_TRUE(contains(why, "the device reports no orientation quaternion (")) << why;
  const ReportDescriptor sensor{kOrientation16, ""};
  const auto made = make_decoder("hid-orientation", &sensor, &why);
  ASSERT_TRUE(made) << why;
  EXPECT_STREQ(made->protocol(), "hid-orientation");
  made->feed(report, sink);
  EXPECT_EQ(sink.samples.size(), 2u);
  // By name alone it is not a protocol (it has no descriptor); any other is made by name.
  EXPECT_FALSE(make_decoder("hid-orientation", &why));
  EXPECT_TRUE(contains(why, "unknown protocol 'hid-orientation'")) << why;
  const auto xbus = make_decoder("xbus", &sensor, &why);
  ASSERT_TRUE(xbus) << why;
  EXPECT_STREQ(xbus->protocol(), "xbus");
}

}  // namespace
}  // namespace microcap
