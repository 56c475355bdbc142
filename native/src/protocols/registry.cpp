// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/protocols/registry.h"

#include "microcap/protocols/bno08x_rvc.h"
#include "microcap/protocols/microcap_frame.h"
#include "microcap/protocols/slimevr.h"
#include "microcap/protocols/xbus.h"

namespace microcap {
namespace {

constexpr ProtocolInfo kProtocols[] = {
    {"microcap", "MicroCap frame protocol v1 for home-made boards (docs/protocol.md)"},
    {"xbus", "Xsens Xbus MTData2 (MTi, MTw over serial or USB)"},
    {"bno08x-rvc", "BNO08x UART-RVC Euler-angle frames (serial 115200 8N1)"},
    {"slimevr", "SlimeVR tracker protocol (UDP; feed one datagram per call)"},
};

}  // namespace

std::span<const ProtocolInfo> protocols() { return kProtocols; }

std::unique_ptr<Decoder> make_decoder(std::string_view protocol, std::string* error) {
  if (protocol == "microcap") return std::make_unique<mcframe::FrameDecoder>();
  if (protocol == "xbus") return std::make_unique<xbus::XbusDecoder>();
  if (protocol == "bno08x-rvc") return std::make_unique<bno08x_rvc::RvcDecoder>();
  if (protocol == "slimevr") return std::make_unique<slimevr::SlimeVrDecoder>();
  if (error) {
    *error = "unknown protocol '" + std::string(protocol) + "' (known:";
    for (const ProtocolInfo& p : kProtocols) *error += std::string(" ") + p.name;
    *error += ")";
  }
  return nullptr;
}

}  // namespace microcap
