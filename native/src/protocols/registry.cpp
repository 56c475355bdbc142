// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/protocols/registry.h"

#include "microcap/protocols/microcap_frame.h"
#include "microcap/protocols/xbus.h"

namespace microcap {
namespace {

constexpr ProtocolInfo kProtocols[] = {
    {"microcap", "MicroCap frame protocol v1 for home-made boards (docs/protocol.md)"},
    {"xbus", "Xsens Xbus MTData2 (MTi, MTw over serial or USB)"},
};

}  // namespace

std::span<const ProtocolInfo> protocols() { return kProtocols; }

std::unique_ptr<Decoder> make_decoder(std::string_view protocol, std::string* error) {
  if (protocol == "microcap") return std::make_unique<mcframe::FrameDecoder>();
  if (protocol == "xbus") return std::make_unique<xbus::XbusDecoder>();
  if (error) {
    *error = "unknown protocol '" + std::string(protocol) + "' (known:";
    for (const ProtocolInfo& p : kProtocols) *error += std::string(" ") + p.name;
    *error += ")";
  }
  return nullptr;
}

}  // namespace microcap
