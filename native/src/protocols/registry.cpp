// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/protocols/registry.h"

#include "microcap/protocols/bno08x_rvc.h"
#include "microcap/protocols/hid_orientation.h"
#include "microcap/protocols/microcap.h"
#include "microcap/protocols/slimevr.h"
#include "microcap/protocols/vmc.h"
#include "microcap/protocols/xbus.h"

namespace microcap {
namespace {

constexpr ProtocolInfo kProtocols[] = {
    {.name = mcframe::MicroCapDecoder::kName,
     .description = "MicroCap frame protocol v1 for home-made boards (docs/protocol.md)"},
    {.name = xbus::XbusDecoder::kName,
     .description = "Xsens Xbus MTData2 (MTi, MTw over serial or USB)",
     .usb_vendor_id = xbus::kUsbVendorXsens,
     .suggested_baud = 115200},
    {.name = bno08x_rvc::Bno08xRvcDecoder::kName,
     .description = "BNO08x UART-RVC Euler-angle frames (serial 115200 8N1)"},
    {.name = slimevr::SlimeVrDecoder::kName,
     .description = "SlimeVR tracker protocol (UDP; feed one datagram per call)",
     .default_udp_port = slimevr::kServerPort,
     .byte_stream = false},
    {.name = vmc::VmcDecoder::kName,
     .description = "VMC over OSC 1.0: a performer program's solved humanoid, a pose source (UDP; "
                    "one datagram per call)",
     .default_udp_port = vmc::kReceiverPort,
     .byte_stream = false},
};

}  // namespace

std::span<const ProtocolInfo> protocols() { return kProtocols; }

const ProtocolInfo* protocol_of_usb_vendor(std::uint16_t vid) {
  for (const ProtocolInfo& p : kProtocols) {
    if (p.usb_vendor_id != 0 && p.usb_vendor_id == vid) return &p;
  }
  return nullptr;
}

std::unique_ptr<Decoder> make_decoder(std::string_view protocol, std::string* error) {
  if (protocol == mcframe::MicroCapDecoder::kName) return std::make_unique<mcframe::MicroCapDecoder>();
  if (protocol == xbus::XbusDecoder::kName) return std::make_unique<xbus::XbusDecoder>();
  if (protocol == bno08x_rvc::Bno08xRvcDecoder::kName) {
    return std::make_unique<bno08x_rvc::Bno08xRvcDecoder>();
  }
  if (protocol == slimevr::SlimeVrDecoder::kName) return std::make_unique<slimevr::SlimeVrDecoder>();
  if (protocol == vmc::VmcDecoder::kName) return std::make_unique<vmc::VmcDecoder>();
  if (error) {
    *error = "unknown protocol '" + std::string(protocol) + "' (known:";
    for (const ProtocolInfo& p : kProtocols) *error += std::string(" ") + p.name;
    *error += ")";
  }
  return nullptr;
}

std::string default_protocol(std::string_view scheme, int port) {
  if (scheme == "udp") {
    for (const ProtocolInfo& p : kProtocols) {
      if (p.default_udp_port != 0 && p.default_udp_port == port) return p.name;
    }
  }
  if (scheme == "hid") return hid::HidOrientationDecoder::kName;
  return mcframe::MicroCapDecoder::kName;
}

bool needs_report_descriptor(std::string_view protocol) {
  return protocol == hid::HidOrientationDecoder::kName;
}

std::unique_ptr<Decoder> make_decoder(std::string_view protocol, const ReportDescriptor* descriptor,
                                      std::string* error) {
  if (needs_report_descriptor(protocol)) return hid::make_orientation_decoder(descriptor, error);
  return make_decoder(protocol, error);
}

}  // namespace microcap
