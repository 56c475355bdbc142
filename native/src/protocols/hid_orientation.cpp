// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/protocols/hid_orientation.h"

#include <optional>
#include <utility>

namespace microcap::hid {

void HidOrientationDecoder::feed(std::span<const std::uint8_t> report, SampleSink& sink) {
  stats_.bytes += report.size();
  if (report.empty()) return;
  if (layout_.report_id != 0 && report[0] != layout_.report_id) {
    ++stats_.other_messages;  // another report of the device (battery, a second sensor, ...)
    return;
  }
  std::string why;
  const auto q = extract_quaternion(layout_, report, &why);
  if (!q) {
    drop(sink, DropReason::bad_length, report.size());
    return;
  }
  frame_found();
  SensorSample s;
  s.sensor_id = sensor_id_;
  if (layout_.own_heading) s.fields |= SensorSample::kOwnHeading;  // a game rotation vector
  // x, y, z, w on the wire (hid_descriptor.h); glm takes w first.
  const Quat raw{float((*q)[3]), float((*q)[0]), float((*q)[1]), float((*q)[2])};
  if (normalize(raw, s.orientation) != QuatStatus::ok) {
    drop(sink, DropReason::bad_orientation, 0);
    return;
  }
  emit(sink, s);
}

std::unique_ptr<Decoder> make_orientation_decoder(const ReportDescriptor* descriptor,
                                                  std::string* why) {
  auto fail = [why](std::string message) -> std::unique_ptr<Decoder> {
    if (why) *why = std::move(message);
    return nullptr;
  };
  if (!descriptor) {
    return fail(std::string("protocol ") + HidOrientationDecoder::kName + " needs a hid:// source");
  }
  std::string layout_why = descriptor->why;
  std::optional<QuaternionLayout> layout;
  if (!descriptor->bytes.empty()) layout = find_quaternion(descriptor->bytes, &layout_why);
  if (!layout) return fail("the device reports no orientation quaternion (" + layout_why + ")");
  return std::make_unique<HidOrientationDecoder>(*layout);
}

}  // namespace microcap::hid
