// SPDX-License-Identifier: GPL-3.0-or-later
// Decoders by protocol name, as sources, the command line and Python name them, and what a
// source guesses when its URL names none. Each protocol's decoder is <Name>Decoder in
// protocols/<name>.h, and its registry name is that decoder's kName (the names users type in
// URLs: "microcap", "xbus", "bno08x-rvc", "slimevr", "vmc", "hid-orientation").
#pragma once

#include <memory>
#include <span>
#include <string>
#include <string_view>

#include "microcap/protocols/decoder.h"

namespace microcap {

struct ProtocolInfo {
  const char* name;
  const char* description;
  // A udp:// source listening on this port speaks this protocol unless its URL says otherwise
  // (SlimeVR trackers send to the server's port 6969); 0 for none.
  int default_udp_port = 0;
  // USB devices of this vendor speak this protocol (Xsens devices: Xbus), so device discovery
  // suggests it for their serial ports and bulk endpoints; 0 for none.
  std::uint16_t usb_vendor_id = 0;
  // The serial speed discovery suggests with it; 0 for none.
  int suggested_baud = 0;
  // False for a protocol that only comes in datagrams (SlimeVR over UDP), never from a serial port.
  bool byte_stream = true;
};

// Every protocol whose decoder is made by name alone.
std::span<const ProtocolInfo> protocols();

// The protocol USB devices of vendor `vid` speak, or nullptr (device discovery's suggestion).
const ProtocolInfo* protocol_of_usb_vendor(std::uint16_t vid);

// A new decoder, or nullptr with *error saying which names exist.
std::unique_ptr<Decoder> make_decoder(std::string_view protocol, std::string* error);

// The protocol a source speaks when its URL names none: the one whose default UDP port a udp://
// source listens on, the HID orientation decoder for hid:// devices (which describe their
// reports), else the MicroCap frame protocol.
std::string default_protocol(std::string_view scheme, int port);

// Whether the decoder of `protocol` is made from the device's report descriptor (the HID
// orientation decoder), which only the opened transport has; the others are made by name.
bool needs_report_descriptor(std::string_view protocol);

// A decoder made from the report descriptor the transport read at open (nullptr when it has
// none), for a protocol that needs_report_descriptor(); else as make_decoder() by name.
std::unique_ptr<Decoder> make_decoder(std::string_view protocol, const ReportDescriptor* descriptor,
                                      std::string* error);

}  // namespace microcap
