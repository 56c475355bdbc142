// SPDX-License-Identifier: GPL-3.0-or-later
// The interface every sensor protocol's decoder implements, protocol-neutral: how decoders
// report what they drop, where their samples go, what a device must be sent to start streaming,
// what a device that keeps a connection is owed (answers to its datagrams, keep-alives) and what
// is known of it, and what a device describes of its reports for the decoders that need it. The
// sources (io/) know decoders through this and the registry alone.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <limits>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "microcap/protocols/sample.h"

namespace microcap {

// Why bytes or frames were dropped. Every decoder counts each reason.
enum class DropReason : std::uint8_t {
  garbage = 0,         // bytes outside any frame (before a sync, or left by a broken frame)
  bad_checksum = 1,    // a whole frame whose checksum or CRC is wrong
  bad_length = 2,      // a length field that no valid frame has
  malformed = 3,       // a frame whose checksum holds but whose payload does not parse
  bad_orientation = 4, // an orientation that is NaN, infinite or zero
  count_ = 5,
};
// The reason's name as the enum spells it ("bad_checksum"): the key of DecodeStats in Python and
// in logs.
const char* to_string(DropReason reason);

struct DecodeStats {
  std::uint64_t bytes = 0;     // bytes fed
  std::uint64_t frames = 0;    // frames whose checksum held
  std::uint64_t samples = 0;   // samples emitted
  std::uint64_t other_messages = 0;  // valid frames that carry no sample (acks, configuration)
  std::array<std::uint64_t, std::size_t(DropReason::count_)> dropped{};  // events per reason
  std::uint64_t garbage_bytes = 0;
  // The last drop in words, naming what was wrong ("/VMC/Ext/Bone/Pos: type tags ',sfff',
  // expected ',sfffffff'"), NUL-terminated and cut to fit; empty where a decoder says no more than
  // the reason. A fixed array, so that the source copies the statistics without allocating.
  std::array<char, 120> last_problem{};

  std::uint64_t drops(DropReason r) const { return dropped[std::size_t(r)]; }
  std::string_view problem() const { return last_problem.data(); }
};

// Receives a decoder's output. Called on the thread that feeds the decoder.
class SampleSink {
 public:
  virtual ~SampleSink() = default;
  virtual void on_sample(const SensorSample& sample) = 0;
  // `bytes` is how many input bytes the drop cost (0 where it cost none, e.g. a bad value).
  virtual void on_drop(DropReason reason, std::size_t bytes) { (void)reason, (void)bytes; }
  // A valid message that carries a sensor's counter but no sample (an Xsens message with only
  // GNSS data, say), so that counting gaps does not mistake it for a lost sample.
  virtual void on_counter_only(std::uint32_t sensor_id, std::uint64_t counter) {
    (void)sensor_id, (void)counter;
  }
  // A sample a decoder held back (waiting for a message that completes it) and emits outside the
  // feed of its sender's datagram, from Decoder::tick(): `origin` names the sender, as
  // Transport::origin() numbers them, where on_sample() means the sender being fed.
  virtual void on_held_sample(std::uint32_t origin, const SensorSample& sample) {
    (void)origin;
    on_sample(sample);
  }
};

// Where a decoder sends what it owes the devices that talk to it: the source implements it with
// its transport (Transport::send_to), so that a decoder needs no socket and io/ no protocol.
class MessageSink {
 public:
  virtual ~MessageSink() = default;
  // Sends one datagram to sender `origin` (Transport::origin()); false if it could not go.
  virtual bool send(std::uint32_t origin, std::span<const std::uint8_t> bytes) = 0;
};

// What a decoder knows of one device that keeps a connection with the source (a SlimeVR
// tracker), one per sender. Times are the steady clock the samples are stamped with.
struct PeerStatus {
  std::uint32_t origin = 0;        // Transport::origin() of the sender; its sensors are origin << 8 | id
  bool connected = false;          // heard from within the protocol's timeout
  std::uint64_t connects = 0;      // connections: 1 from the first contact, + 1 per reconnection
  std::int64_t connected_ns = 0;   // when it last (re)connected
  std::int64_t last_heard_ns = 0;  // its last valid datagram
  // Volts, and the charge 0..1; NaN until it says.
  float battery_voltage = std::numeric_limits<float>::quiet_NaN();
  float battery_level = std::numeric_limits<float>::quiet_NaN();
  std::string firmware;            // as the device names it ("" until it says)
  std::string mac;                 // "AA:BB:CC:DD:EE:FF" ("" until it says)
  std::int32_t board = -1, mcu = -1, imu = -1, firmware_build = -1;  // the protocol's numbers; -1 unknown
  bool features_answered = false;  // it asked which features the source has and was told
  std::uint32_t sensors_acknowledged = 0;  // its sensors whose description was acknowledged
  double ping_ms = -1.0;           // the last keep-alive's round trip; -1 until one came back
  std::uint64_t messages_sent = 0;  // answers and keep-alives sent to it
};

// What a device says about its own input reports, read by the transport when it opens the
// device (a HID report descriptor, HID 1.11 section 6.2.2), for the decoders that find their
// fields from it (Transport::report_descriptor(), make_decoder() in protocols/registry.h).
struct ReportDescriptor {
  std::vector<std::uint8_t> bytes;  // empty when it could not be read
  std::string why;                  // why it could not
};

// An incremental decoder: the same bytes cut into any chunks give the same samples. Never throws;
// a broken frame costs only itself, and the decoder finds the next one.
class Decoder {
 public:
  virtual ~Decoder() = default;
  virtual void feed(std::span<const std::uint8_t> bytes, SampleSink& sink) = 0;
  virtual const char* protocol() const = 0;
  // The counter's period (65536 for a u16 frame counter), so a source can count the samples
  // missing between two counters of one sensor; 0 where counters are not per sensor.
  virtual std::uint64_t counter_modulus() const { return 0; }
  // Bytes the source sends the device after every open before it streams what this decoder
  // reads (an Xsens device may wake in configuration mode); empty for devices that stream on
  // their own.
  virtual std::vector<std::uint8_t> wake_command() const { return {}; }
  // One datagram from sender `origin` (Transport::origin()) that arrived at `arrival_ns`: decoded
  // as feed() decodes it, and answered through `replies` where the protocol owes its sender an
  // answer (a SlimeVR tracker says hello, describes its sensors and asks for the server's
  // features until answered). The source calls this instead of feed() on datagram transports.
  // Decoders without connections decode it as feed() and answer nothing.
  virtual void feed_datagram(std::span<const std::uint8_t> datagram, std::uint32_t origin,
                             std::int64_t arrival_ns, SampleSink& sink, MessageSink& replies) {
    (void)origin, (void)arrival_ns, (void)replies;
    feed(datagram, sink);
  }
  // The source's reader calls this after every datagram and at least every 100 ms when none
  // comes (its read timeout): sends each known sender what is due by `now_ns` (keep-alives a
  // device needs to keep its connection) and emits samples held back too long. Costs a compare
  // when nothing is due, and nothing at all for protocols without connections.
  virtual void tick(std::int64_t now_ns, SampleSink& sink, MessageSink& messages) {
    (void)now_ns, (void)sink, (void)messages;
  }
  // The devices keeping a connection, by first contact (empty for protocols without
  // connections). Changes on the thread that feeds the decoder; valid until it next feeds.
  virtual std::span<const PeerStatus> peers() const { return {}; }
  const DecodeStats& stats() const { return stats_; }

 protected:
  void drop(SampleSink& sink, DropReason reason, std::size_t bytes) {
    ++stats_.dropped[std::size_t(reason)];
    sink.on_drop(reason, bytes);
  }
  // A drop with the words for DecodeStats::last_problem.
  void drop(SampleSink& sink, DropReason reason, std::size_t bytes, std::string_view what) {
    const std::size_t n = std::min(what.size(), stats_.last_problem.size() - 1);
    std::copy_n(what.data(), n, stats_.last_problem.data());
    stats_.last_problem[n] = '\0';
    drop(sink, reason, bytes);
  }
  // Bytes skipped while looking for a frame. A run of them counts as one garbage event however
  // the input was cut into chunks, so the statistics, like the samples, do not depend on it.
  void skip_garbage(SampleSink& sink, std::size_t bytes) {
    if (bytes == 0) return;
    stats_.garbage_bytes += bytes;
    if (!in_garbage_) ++stats_.dropped[std::size_t(DropReason::garbage)];
    in_garbage_ = true;
    sink.on_drop(DropReason::garbage, bytes);
  }
  // The position of the next `sync` byte at or after `pos` (view.size() if none), counting the
  // bytes passed over as garbage.
  std::size_t skip_to(std::span<const std::uint8_t> view, std::size_t pos, std::uint8_t sync,
                      SampleSink& sink) {
    const std::size_t start = pos;
    while (pos < view.size() && view[pos] != sync) ++pos;
    skip_garbage(sink, pos - start);
    return pos;
  }
  void frame_found() {
    ++stats_.frames;
    in_garbage_ = false;
  }
  // Byte-stream decoders keep the part of a frame a chunk left unfinished: append() the new
  // bytes and scan the whole view it returns, then consume() the bytes that were used.
  std::span<const std::uint8_t> append(std::span<const std::uint8_t> bytes) {
    stats_.bytes += bytes.size();
    if (pending_.capacity() == 0) pending_.reserve(8192);
    pending_.insert(pending_.end(), bytes.begin(), bytes.end());
    return pending_;
  }
  void consume(std::size_t n) { pending_.erase(pending_.begin(), pending_.begin() + std::ptrdiff_t(n)); }
  void emit(SampleSink& sink, const SensorSample& sample) {
    ++stats_.samples;
    sink.on_sample(sample);
  }
  DecodeStats stats_;

 private:
  bool in_garbage_ = false;
  std::vector<std::uint8_t> pending_;
};

}  // namespace microcap
