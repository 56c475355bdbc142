// SPDX-License-Identifier: GPL-3.0-or-later
// Sources: a transport named by a URL, read on its own thread, decoded, stamped with arrival time,
// and handed to consumers without locks: the latest sample of each sensor for live use, and
// everything since the last call for recording.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "microcap/io/source_url.h"
#include "microcap/io/transport.h"
#include "microcap/protocols/decoder.h"
#include "microcap/protocols/sample.h"

namespace microcap {

enum class SourceState : std::uint8_t { streaming, reconnecting, finished, failed, closed };
const char* to_string(SourceState state);

struct SensorStats {
  std::uint32_t sensor_id = 0;
  std::uint64_t samples = 0;      // delivered
  std::uint64_t missing = 0;      // counter gaps: samples never delivered (lost, or came too late)
  std::uint64_t duplicates = 0;   // a counter already delivered, again: dropped
  // Came after a later counter (reordered): dropped, and counted in `missing` too, unless the
  // source keeps late samples (SourceOptions::keep_late), which delivers them through drain().
  std::uint64_t late = 0;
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
  // Raw reads (and their payload bytes) drain_packets() lost because its buffer was full, or
  // because one read was larger than the whole buffer. 0 when packets are not kept.
  std::uint64_t packets_missed_by_consumer = 0;
  std::uint64_t packet_bytes_missed_by_consumer = 0;
  std::vector<SensorStats> sensors;  // by order of first appearance
  // The devices keeping a connection with the source (Decoder::peers(): SlimeVR trackers), by
  // first contact; empty for protocols without connections.
  std::vector<PeerStatus> peers;
};

// Transport reads as the reader thread got them: one UDP datagram, or one chunk of a serial,
// USB, HID or file read, so the decoders can be run again on exactly what arrived.
struct RawPackets {
  std::vector<std::uint8_t> bytes;        // the payloads, back to back
  std::vector<std::uint64_t> offsets{0};  // packet i is bytes[offsets[i], offsets[i + 1])
  std::vector<std::int64_t> arrival_ns;   // the steady clock the samples are stamped with
  std::vector<std::uint32_t> origin;      // Transport::origin() of each (the UDP sender)

  std::size_t size() const { return arrival_ns.size(); }
  std::span<const std::uint8_t> packet(std::size_t i) const {
    return std::span(bytes).subspan(offsets[i], offsets[i + 1] - offsets[i]);
  }
  void clear() {
    bytes.clear();
    offsets.assign(1, 0);
    arrival_ns.clear();
    origin.clear();
  }
};

struct SourceOptions {
  bool keep_packets = false;  // as ?packets=1: the URL or this turns the raw tap on
  // For recording: a sample that comes after its successor (but not a duplicate) still goes to
  // drain(), with its place in SensorSample::sequence, instead of being dropped; latest() never
  // goes back. Each sensor remembers its last kLateWindow counters to tell late from duplicate.
  bool keep_late = false;
};

class Source {
 public:
  static constexpr std::size_t kMaxSensors = 256;
  static constexpr std::size_t kLateWindow = 256;  // counters behind the newest a late one may be

  // Opens the transport and starts its reader thread; nullptr and *error on failure.
  static std::unique_ptr<Source> open(std::string_view url, std::string* error);
  static std::unique_ptr<Source> open(std::string_view url, const SourceOptions& options,
                                      std::string* error);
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
  // Appends the raw reads since the previous call to `out`, oldest first, at most
  // `max_packets`; returns how many. Callers are serialised, like drain()'s (but not with them).
  // Always 0 when packets are not kept.
  std::size_t drain_packets(RawPackets& out, std::size_t max_packets = SIZE_MAX);
  bool keeps_packets() const;
  // Blocks until the reader has delivered something (samples or packets) or changed state since
  // the previous call, or until timeout_ms has passed; true if something came. A consumer that
  // polls drain() wakes here instead of spinning while nothing arrives. Meant for one waiter.
  bool wait(int timeout_ms);
  SourceStatus status() const;
  int local_port() const;
  const SourceUrl& url() const { return url_; }
  const char* protocol() const { return decoder_->protocol(); }

 private:
  Source(SourceUrl url, std::unique_ptr<Transport> transport, std::unique_ptr<Decoder> decoder,
         std::size_t buffer, std::size_t packet_buffer, bool keep_late);
  void run();
  void keep_packet(std::span<const std::uint8_t> bytes, std::int64_t arrival_ns,
                   std::uint32_t origin, bool wait_for_consumer);
  class Sink;
  struct Slot;
  struct Shared;

  SourceUrl url_;
  std::unique_ptr<Transport> transport_;
  std::unique_ptr<Decoder> decoder_;
  std::unique_ptr<Shared> shared_;
  std::thread thread_;
  bool keep_late_ = false;
  std::atomic<std::uint64_t> waited_activity_{0};  // the activity count the last wait() saw
  std::mutex consumer_mutex_, packet_consumer_mutex_, close_mutex_;
};

}  // namespace microcap
