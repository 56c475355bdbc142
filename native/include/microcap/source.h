// SPDX-License-Identifier: GPL-3.0-or-later
// Sources: a transport named by a URL, read on its own thread, decoded, stamped with arrival time,
// and handed to consumers without locks: the latest sample of each sensor for live use, and
// everything since the last call for recording.
#pragma once

#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "microcap/sample.h"

namespace microcap {

// udp://HOST:PORT, serial:///dev/ttyUSB0, file://PATH (or file:///abs/path), usb://VID:PID,
// hid://VID:PID, each with ?key=value&... options: protocol=NAME, buffer=N (samples kept for
// drain()), baud=N (serial), pace=fast|recorded (file: as fast as the consumer takes it, the
// default, or at the pace of the device's own clock), interface=N and measure=0|1 (usb).
struct SourceUrl {
  std::string text;    // as given
  std::string scheme;  // udp, serial, file
  std::string host;    // udp
  int port = 0;        // udp; 0 lets the system pick (see Source::local_port)
  std::string path;    // serial, file
  std::map<std::string, std::string> options;
};
std::optional<SourceUrl> parse_source_url(std::string_view url, std::string* error);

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
  // Sends to the peer the last read came from (UDP replies, e.g. a handshake); false if none.
  virtual bool reply(std::span<const std::uint8_t> bytes) { (void)bytes; return false; }
  virtual int local_port() const { return 0; }
  // Which sender the last read came from: 0 for the first, 1 for the next new one... (UDP, where
  // several boards or trackers may send to one port with the same sensor ids); 0 elsewhere.
  virtual std::uint32_t origin() const { return 0; }
  // True when the source should wait for its consumer rather than drop (a file, which has no
  // real-time constraint); false for live devices, whose reader must never stall.
  virtual bool paced_by_consumer() const { return false; }
};

std::unique_ptr<Transport> open_transport(const SourceUrl& url, std::string* error);

enum class SourceState : std::uint8_t { streaming, reconnecting, finished, failed, closed };
const char* to_string(SourceState state);

struct SensorStats {
  std::uint32_t sensor_id = 0;
  std::uint64_t samples = 0;      // delivered
  std::uint64_t missing = 0;      // counter gaps: samples never delivered (lost, or came too late)
  std::uint64_t duplicates = 0;   // same counter again: dropped
  std::uint64_t late = 0;         // older than one already delivered (reordered): dropped
  std::uint64_t restarts = 0;     // the counter started again (device reset, reconnect, long pause)
  double rate_hz = 0.0;           // from the mean arrival interval
  double jitter_ms = 0.0;         // mean deviation of arrival intervals from their mean
  std::int64_t last_arrival_ns = 0;
};

struct SourceStatus {
  SourceState state = SourceState::streaming;
  std::string message;  // the last state change, in words ("device gone: ...", "end of file")
  DecodeStats decode;
  std::uint64_t missed_by_consumer = 0;  // samples drain() lost because its buffer was full
  std::vector<SensorStats> sensors;      // by order of first appearance
};

class Source {
 public:
  static constexpr std::size_t kMaxSensors = 256;

  // Opens the transport and starts its reader thread; nullptr and *error on failure.
  static std::unique_ptr<Source> open(std::string_view url, std::string* error);
  ~Source();
  Source(const Source&) = delete;
  Source& operator=(const Source&) = delete;

  // Stops the reader thread and closes the transport. Safe to call twice.
  void close();

  // The latest sample of each sensor seen so far (at most out.size()); never blocks the reader.
  std::size_t latest(std::span<SensorSample> out) const;
  // Samples since the previous call, oldest first, at most out.size() (the rest wait for the
  // next call). Callers are serialised, so concurrent calls split the samples between them.
  std::size_t drain(std::span<SensorSample> out);
  SourceStatus status() const;
  int local_port() const;
  const SourceUrl& url() const { return url_; }
  const char* protocol() const { return decoder_->protocol(); }

 private:
  Source(SourceUrl url, std::unique_ptr<Transport> transport, std::unique_ptr<Decoder> decoder,
         std::size_t buffer);
  void run();
  class Sink;
  struct Slot;
  struct Shared;

  SourceUrl url_;
  std::unique_ptr<Transport> transport_;
  std::unique_ptr<Decoder> decoder_;
  std::unique_ptr<Shared> shared_;
  std::thread thread_;
  std::mutex consumer_mutex_, close_mutex_;
};

}  // namespace microcap
