// SPDX-License-Identifier: GPL-3.0-or-later
// Transports: bytes in from a socket, a tty, a file, a USB or a HID device, as a source URL names
// them. They know nothing of protocols: what a decoder wants sent (its wake command) comes in,
// what the device describes of itself (its report descriptor) goes out, through the
// protocol-neutral types of protocols/decoder.h, and what a decoder owes a sender goes back to it
// by its number (send_to).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>

#include "microcap/io/source_url.h"
#include "microcap/protocols/decoder.h"

namespace microcap {

// Bytes in, from a socket, a tty or a file.
class Transport {
 public:
  enum class Status { data, timeout, end, error };
  struct Read {
    Status status;
    std::size_t bytes = 0;
  };
  virtual ~Transport() = default;
  // Waits up to `timeout_ms` for bytes. `end` means no more will come (end of a file); `error`
  // means the device is gone (why says what happened) and reopen() may bring it back.
  virtual Read read(std::span<std::uint8_t> buffer, int timeout_ms, std::string* why) = 0;
  virtual bool can_reopen() const { return false; }
  virtual bool reopen(std::string* why) { (void)why; return false; }
  // True when each read returns exactly one packet (UDP), so decoders see whole datagrams.
  virtual bool datagrams() const { return false; }
  // Sends one datagram to sender `origin` (as origin() numbers them): the answers and keep-alives
  // a decoder owes the devices talking to it (Decoder::feed_datagram, Decoder::tick). False when
  // there is no such sender or the send failed; transports without senders send nothing.
  virtual bool send_to(std::uint32_t origin, std::span<const std::uint8_t> bytes) {
    (void)origin, (void)bytes;
    return false;
  }
  virtual int local_port() const { return 0; }
  // Which sender the last read came from: 0 for the first, 1 for the next new one... (UDP, where
  // several boards or trackers may send to one port with the same sensor ids); 0 elsewhere.
  virtual std::uint32_t origin() const { return 0; }
  // True when the source should wait for its consumer rather than drop (a file, which has no
  // real-time constraint); false for live devices, whose reader must never stall.
  virtual bool paced_by_consumer() const { return false; }
  // What the device said about its reports when it was opened (a HID device's report
  // descriptor), for a decoder that needs it; nullptr where devices describe none.
  virtual const ReportDescriptor* report_descriptor() const { return nullptr; }
};

// The transport the URL's scheme names, opened. `wake_command` is what the decoder asks the
// device to be sent after every open (Decoder::wake_command()); serial and USB devices are sent
// it unless ?measure=0, the other schemes have no device to send it to.
std::unique_ptr<Transport> open_transport(const SourceUrl& url,
                                          std::span<const std::uint8_t> wake_command,
                                          std::string* error);

}  // namespace microcap
