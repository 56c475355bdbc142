// SPDX-License-Identifier: GPL-3.0-or-later
// libFuzzer harness for every sensor decoder (scripts/fuzz.sh). The first byte picks the protocol
// and how the rest is cut into chunks; besides crashes and sanitizer reports, it checks the
// decoders' promise that any chunking gives the same samples. Datagram protocols (one packet per
// feed(), e.g. slimevr) make no such promise: for them the chunks are datagrams, and the whole
// input is also fed as one, with only crashes and bad orientations checked; the chunks are also
// fed as datagrams from several senders (Decoder::feed_datagram) with the clock moving and the
// decoder ticking, checking that every answer and keep-alive goes to a sender that spoke.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <span>
#include <string_view>
#include <vector>

#include "microcap/protocols/registry.h"

namespace {

struct Collector : microcap::SampleSink {
  std::vector<microcap::SensorSample> samples;
  void on_sample(const microcap::SensorSample& s) override {
    if (!microcap::is_finite(s.orientation) ||
        std::abs(microcap::norm(s.orientation) - 1.0f) > 1e-4f) {
      std::abort();  // a decoder must never emit a bad orientation
    }
    if (s.has(microcap::SensorSample::kPosition) &&
        !(std::isfinite(s.position.x) && std::isfinite(s.position.y) && std::isfinite(s.position.z))) {
      std::abort();  // nor a pose source's bone at a position that is not finite
    }
    samples.push_back(s);
  }
};

// What a decoder sends: only to senders it heard from, never empty or larger than a datagram.
struct Messages : microcap::MessageSink {
  std::uint32_t senders = 0;
  bool send(std::uint32_t origin, std::span<const std::uint8_t> bytes) override {
    if (origin >= senders || bytes.empty() || bytes.size() > 65507) std::abort();
    return true;
  }
};

// The chunks as datagrams from up to 4 senders, the chunk's first byte choosing which, 1 to 256 ms
// apart, so that answers, keep-alives, time-outs and held samples all come round.
void decode_as_datagrams(std::string_view protocol, std::span<const std::uint8_t> data,
                         std::size_t chunk) {
  auto decoder = microcap::make_decoder(protocol, nullptr);
  Collector c;
  Messages m;
  std::int64_t now_ns = 0;
  for (std::size_t pos = 0; pos < data.size(); pos += chunk) {
    const auto datagram = data.subspan(pos, std::min(chunk, data.size() - pos));
    const std::uint32_t origin = datagram[0] & 3;
    m.senders = std::max(m.senders, origin + 1);
    now_ns += (1 + std::int64_t(datagram.back())) * 1'000'000;
    decoder->feed_datagram(datagram, origin, now_ns, c, m);
    decoder->tick(now_ns, c, m);
    decoder->tick(now_ns + 5'000'000'000, c, m);
  }
  for (const microcap::PeerStatus& p : decoder->peers()) {
    if (p.origin >= m.senders || p.connects == 0) std::abort();
  }
}

Collector decode(std::string_view protocol, std::span<const std::uint8_t> data, std::size_t chunk) {
  auto decoder = microcap::make_decoder(protocol, nullptr);
  Collector c;
  for (std::size_t pos = 0; pos < data.size(); pos += chunk) {
    decoder->feed(data.subspan(pos, std::min(chunk, data.size() - pos)), c);
  }
  return c;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const auto all = microcap::protocols();
  const microcap::ProtocolInfo& info = all[data[0] % all.size()];
  const std::string_view protocol = info.name;
  const std::size_t chunk = 1 + (data[0] >> 3);
  const std::span<const std::uint8_t> bytes(data + 1, size - 1);
  const Collector whole = decode(protocol, bytes, bytes.size() ? bytes.size() : 1);
  const Collector pieces = decode(protocol, bytes, chunk);
  // A datagram protocol's feed() takes exactly one datagram, so chunking changes what it decodes.
  if (!info.byte_stream) {
    decode_as_datagrams(protocol, bytes, chunk);
    return 0;
  }
  if (whole.samples.size() != pieces.samples.size()) std::abort();
  for (std::size_t i = 0; i < whole.samples.size(); ++i) {
    if (!(whole.samples[i].orientation == pieces.samples[i].orientation) ||
        whole.samples[i].counter != pieces.samples[i].counter) {
      std::abort();
    }
  }
  return 0;
}
