// SPDX-License-Identifier: GPL-3.0-or-later
// The reader thread and the lock-free hand-over to consumers. The reader never waits for a
// consumer: "latest per sensor" is a seqlock per sensor, "drain" a single-producer single-consumer
// ring that counts what it cannot hold instead of blocking.
#include "microcap/io/source.h"

#include <algorithm>
#include <bitset>
#include <chrono>
#include <condition_variable>
#include <cmath>
#include <cstring>
#include <mutex>
#include <type_traits>
#include <unordered_map>

#if defined(__linux__)
#include <pthread.h>
#endif

#include "microcap/protocols/registry.h"

namespace microcap {
namespace {

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

struct SlotData {
  SensorSample sample;
  SensorStats stats;
};
static_assert(std::is_trivially_copyable_v<SlotData>);
constexpr std::size_t kSlotWords = (sizeof(SlotData) + 7) / 8;

}  // namespace

const char* to_string(SourceState state) {
  switch (state) {
    case SourceState::streaming: return "streaming";
    case SourceState::reconnecting: return "reconnecting";
    case SourceState::finished: return "finished";
    case SourceState::failed: return "failed";
    case SourceState::closed: return "closed";
  }
  return "unknown";
}

// One sensor's latest sample and statistics. Written by the reader thread only; read by anyone.
// The words are atomics so that a reader racing the writer reads a torn copy (and retries),
// never undefined behaviour.
struct Source::Slot {
  std::atomic<std::uint32_t> sequence{0};  // odd while being written
  std::array<std::atomic<std::uint64_t>, kSlotWords> words{};

  void write(const SlotData& data) {
    std::uint64_t raw[kSlotWords] = {};
    std::memcpy(raw, &data, sizeof data);
    const std::uint32_t s = sequence.load(std::memory_order_relaxed);
    sequence.store(s + 1, std::memory_order_relaxed);
    std::atomic_thread_fence(std::memory_order_release);
    for (std::size_t i = 0; i < kSlotWords; ++i) words[i].store(raw[i], std::memory_order_relaxed);
    sequence.store(s + 2, std::memory_order_release);
  }
  SlotData read() const {
    std::uint64_t raw[kSlotWords];
    for (;;) {
      const std::uint32_t before = sequence.load(std::memory_order_acquire);
      for (std::size_t i = 0; i < kSlotWords; ++i) raw[i] = words[i].load(std::memory_order_relaxed);
      std::atomic_thread_fence(std::memory_order_acquire);
      if ((before & 1) == 0 && sequence.load(std::memory_order_relaxed) == before) break;
    }
    SlotData data;
    std::memcpy(&data, raw, sizeof data);
    return data;
  }
};

// The raw tap's record header; the payload follows it in the byte ring.
struct PacketHeader {
  std::uint32_t size;
  std::uint32_t origin;
  std::int64_t arrival_ns;
};
static_assert(std::is_trivially_copyable_v<PacketHeader>);

struct Source::Shared {
  Shared(std::size_t capacity, std::size_t packet_capacity)
      : ring(capacity), mask(capacity - 1), packet_ring(packet_capacity) {}
  std::atomic<bool> running{true};
  std::vector<SensorSample> ring;
  std::size_t mask;
  std::atomic<std::uint64_t> head{0};  // next write, reader thread
  std::atomic<std::uint64_t> tail{0};  // next read, the draining consumer
  std::atomic<std::uint64_t> missed{0};
  // The raw tap: a single-producer single-consumer byte ring of PacketHeader + payload records,
  // positions counted in bytes since the start (so head - tail is what is in use); its size is
  // a power of two. Empty when packets are not kept.
  std::vector<std::uint8_t> packet_ring;
  std::atomic<std::uint64_t> packet_head{0};  // reader thread
  std::atomic<std::uint64_t> packet_tail{0};  // drain_packets()
  std::atomic<std::uint64_t> packets_missed{0}, packet_bytes_missed{0};
  std::array<Slot, kMaxSensors> slots;
  std::atomic<std::uint32_t> slot_count{0};
  // Source::wait(): the reader counts what it delivered and state changes in `activity`, and
  // takes the mutex to wake a consumer only when one is waiting.
  std::atomic<std::uint64_t> activity{0};
  std::atomic<int> waiters{0};
  std::mutex wait_mutex;
  std::condition_variable woken;
  std::uint64_t heads_seen = 0;  // reader thread: head + packet_head at the last notify_if_new()

  void notify() {
    activity.fetch_add(1);
    if (waiters.load() > 0) {
      const std::lock_guard lock(wait_mutex);
      woken.notify_all();
    }
  }
  // Reader thread: wakes a waiting consumer when samples or packets were delivered since last time.
  void notify_if_new() {
    const std::uint64_t heads = head.load(std::memory_order_relaxed) + packet_head.load(std::memory_order_relaxed);
    if (heads == heads_seen) return;
    heads_seen = heads;
    notify();
  }
  // State and decoder statistics change rarely; the reader only ever try_locks, so a consumer
  // holding the lock delays a status update, never a sample.
  mutable std::mutex status_mutex;
  SourceState state = SourceState::streaming;
  std::string message;
  DecodeStats decode;
  std::vector<PeerStatus> peers;
};

// Runs on the reader thread: orders each sensor's samples by counter, keeps the statistics, and
// publishes to the slots and the ring.
class Source::Sink final : public SampleSink {
 public:
  Sink(Shared& shared, std::uint64_t counter_modulus)
      : shared_(shared), modulus_(counter_modulus) {}
  std::int64_t arrival_ns = 0;

  std::uint32_t origin = 0;  // the sender of the bytes being decoded (see Transport::origin)
  bool wait_for_consumer = false;
  bool keep_late = false;  // SourceOptions::keep_late
  bool paced = false;  // replay at the pace the device's clock recorded

  // Holds a replayed sample back until its device time, measured from the first one, has come.
  void wait_for_device_time(const SensorSample& s) {
    if (!paced || !s.has(SensorSample::kDeviceTime)) return;
    const std::int64_t now = steady_ns();
    if (!pace_started_) {
      pace_started_ = true;
      pace_origin_ns_ = now;
      pace_origin_s_ = s.device_time_s;
    }
    const double ahead = s.device_time_s - pace_origin_s_;
    if (ahead < 0 || ahead > 3600) {  // the device clock wrapped or jumped: start over from here
      pace_origin_ns_ = now;
      pace_origin_s_ = s.device_time_s;
      return;
    }
    const std::int64_t due = pace_origin_ns_ + std::int64_t(ahead * 1e9);
    while (shared_.running.load(std::memory_order_relaxed) && steady_ns() < due) {
      std::this_thread::sleep_for(std::chrono::nanoseconds(std::min<std::int64_t>(due - steady_ns(), 50'000'000)));
    }
    arrival_ns = std::max(arrival_ns, steady_ns());
  }

  void on_sample(const SensorSample& in) override {
    const int slot = slot_of(sensor_key(in.sensor_id));
    if (slot < 0) return;  // more sensors than kMaxSensors: ignored
    Track& t = tracks_[std::size_t(slot)];
    wait_for_device_time(in);
    SensorSample s = in;
    s.sensor_id = sensor_key(in.sensor_id);
    s.arrival_ns = arrival_ns;
    const std::int64_t back = s.has(SensorSample::kCounter) ? accept_counter(t, s.counter) : 0;
    if (!s.has(SensorSample::kCounter)) ++t.sequence;
    SensorStats& st = t.data.stats;
    if (back != 0) {
      if (back > 0) {  // late, kept for the recorder in its place; latest() never goes back
        s.sequence = t.sequence - back;
        ++st.samples;
        push(s);
      }
      publish(slot, t);
      return;
    }
    s.sequence = t.sequence;
    if (st.samples > 0) {
      const double interval = double(arrival_ns - st.last_arrival_ns) * 1e-9;
      if (t.mean_interval <= 0.0) {
        t.mean_interval = interval;
      } else {
        constexpr double kAlpha = 1.0 / 32.0;  // about the last 32 intervals
        t.jitter = (1 - kAlpha) * t.jitter + kAlpha * std::abs(interval - t.mean_interval);
        t.mean_interval = (1 - kAlpha) * t.mean_interval + kAlpha * interval;
      }
      st.rate_hz = t.mean_interval > 0.0 ? 1.0 / t.mean_interval : 0.0;
      st.jitter_ms = t.jitter * 1e3;
    }
    ++st.samples;
    st.last_arrival_ns = arrival_ns;
    t.data.sample = s;
    publish(slot, t);
    push(s);
  }

  // A sample of sender `held_origin` that the decoder held back: delivered as if it had come now.
  void on_held_sample(std::uint32_t held_origin, const SensorSample& in) override {
    const std::uint32_t fed = origin;
    origin = held_origin;
    on_sample(in);
    origin = fed;
  }

  void on_counter_only(std::uint32_t sensor_id, std::uint64_t counter) override {
    const int slot = slot_of(sensor_key(sensor_id));
    if (slot < 0 || tracks_[std::size_t(slot)].data.stats.samples == 0) return;
    if (accept_counter(tracks_[std::size_t(slot)], counter) >= 0) publish(slot, tracks_[std::size_t(slot)]);
  }

  // After the transport reopened: each sensor's next counter is taken as after a long silence
  // (accept_counter), so a counter that starts again counts as a restart and one that went on
  // counts what it skipped as missing, as SensorStats says, and nothing is dropped as late.
  void forget_counters() {
    for (Track& t : tracks_) t.reopened = t.has_counter;
  }

 private:
  struct Track {
    SlotData data;
    bool has_counter = false;
    bool reopened = false;  // the transport reopened since this sensor's last counter
    bool counter_is_stuck = false;
    int late_run = 0, duplicate_run = 0;
    std::uint64_t last_counter = 0;
    std::bitset<kLateWindow> seen;  // bit i: counter last_counter - i was delivered
    std::int64_t sequence = 0;      // SensorSample::sequence of the newest delivered
    double mean_interval = 0.0, jitter = 0.0;
  };

  // Orders one sensor's samples by counter: 0 to deliver as the newest (counting the gap before
  // it), -1 to drop a duplicate or a late sample, or how many counters behind the newest a late
  // sample is that keep_late delivers (it fills its gap: no longer missing). A counter that
  // keeps reading as behind, or goes backwards after a silence of a second, has started again
  // (the device reset or reconnected): it is followed from there, and the restart counted. A
  // counter that never moves is not a counter: that sensor's samples are delivered as they come.
  std::int64_t accept_counter(Track& t, std::uint64_t counter) {
    constexpr int kRunMeansRestart = 8;
    constexpr std::int64_t kSilenceMeansRestartNs = 1'000'000'000;
    SensorStats& st = t.data.stats;
    if (t.counter_is_stuck) {  // a board that sends one constant counter: no ordering
      ++t.sequence;
      return 0;
    }
    if (t.has_counter) {
      // Distance from the last counter, in the counter's own period where it has one.
      const std::uint64_t d = modulus_ ? (counter - t.last_counter) % modulus_ : counter - t.last_counter;
      const std::uint64_t half = modulus_ ? modulus_ / 2 : (std::uint64_t(1) << 63);
      const bool silent = t.reopened || arrival_ns - st.last_arrival_ns > kSilenceMeansRestartNs;
      if (d != 0 && d < half) {
        if (modulus_) st.missing += d - 1;  // forward: what lies between was lost (or is late)
        t.seen = d >= kLateWindow ? std::bitset<kLateWindow>() : t.seen << d;
        t.sequence += std::int64_t(d);
      } else if (d == 0 && !silent) {
        ++st.duplicates;
        if (++t.duplicate_run >= kRunMeansRestart) t.counter_is_stuck = true;
        return -1;
      } else if (!silent && ++t.late_run < kRunMeansRestart) {
        const std::uint64_t back =
            modulus_ ? (t.last_counter - counter) % modulus_ : t.last_counter - counter;
        if (back < kLateWindow && t.seen[back]) {
          ++st.duplicates;  // a late copy of one already delivered
          return -1;
        }
        ++st.late;
        if (!keep_late || back >= kLateWindow) return -1;
        t.seen[back] = true;
        if (modulus_ && st.missing > 0) --st.missing;
        return std::int64_t(back);
      } else {
        ++st.restarts;  // backwards for good: not a gap, nothing between was lost
        t.seen.reset();
        ++t.sequence;
      }
    }
    t.late_run = 0;
    t.duplicate_run = 0;
    t.has_counter = true;
    t.reopened = false;
    t.last_counter = counter;
    t.seen[0] = true;
    return 0;
  }

  // A second board or tracker sending to the same UDP port numbers its sensors from 0 too: its
  // sensors become 256 + id, the next one's 512 + id, and so on.
  std::uint32_t sensor_key(std::uint32_t sensor_id) const { return (origin << 8) | sensor_id; }

  int slot_of(std::uint32_t sensor_id) {
    if (const auto it = index_.find(sensor_id); it != index_.end()) return it->second;
    const std::size_t n = tracks_.size();
    if (n >= kMaxSensors) return -1;
    index_.emplace(sensor_id, int(n));
    tracks_.emplace_back();
    tracks_.back().data.stats.sensor_id = sensor_id;
    return int(n);
  }
  void publish(int slot, const Track& t) {
    shared_.slots[std::size_t(slot)].write(t.data);
    if (std::uint32_t(slot) + 1 > shared_.slot_count.load(std::memory_order_relaxed)) {
      shared_.slot_count.store(std::uint32_t(slot) + 1, std::memory_order_release);
    }
  }
  void push(const SensorSample& s) {
    const std::uint64_t head = shared_.head.load(std::memory_order_relaxed);
    while (wait_for_consumer && shared_.running.load(std::memory_order_relaxed) &&
           head - shared_.tail.load(std::memory_order_acquire) > shared_.mask) {
      std::this_thread::sleep_for(std::chrono::milliseconds(1));  // a file can wait for its reader
    }
    if (head - shared_.tail.load(std::memory_order_acquire) > shared_.mask) {
      shared_.missed.fetch_add(1, std::memory_order_relaxed);  // the consumer is behind
      return;
    }
    shared_.ring[head & shared_.mask] = s;
    shared_.head.store(head + 1, std::memory_order_release);
  }

  Shared& shared_;
  std::uint64_t modulus_;
  std::unordered_map<std::uint32_t, int> index_;
  std::vector<Track> tracks_;
  bool pace_started_ = false;
  std::int64_t pace_origin_ns_ = 0;
  double pace_origin_s_ = 0.0;
};

namespace {

// What a decoder owes a sender goes back through the transport, by the sender's number.
class TransportMessages final : public MessageSink {
 public:
  explicit TransportMessages(Transport& transport) : transport_(transport) {}
  bool send(std::uint32_t origin, std::span<const std::uint8_t> bytes) override {
    return transport_.send_to(origin, bytes);
  }

 private:
  Transport& transport_;
};

// A size option: a power of two (rounded up) between lo and hi; 0 and *error if it is not
// a number in that range.
std::size_t parse_buffer_option(const SourceUrl& url, const char* key, const char* unit,
                                 std::size_t fallback, std::size_t lo, std::size_t hi,
                                 std::string* error) {
  const auto it = url.options.find(key);
  if (it == url.options.end()) return fallback;
  char* end = nullptr;
  const unsigned long long n = std::strtoull(it->second.c_str(), &end, 10);
  if (it->second.empty() || *end != '\0' || n < lo || n > hi) {
    if (error) {
      *error = url.text + ": " + key + " must be a number of " + unit + ", " + std::to_string(lo) +
               " to " + std::to_string(hi);
    }
    return 0;
  }
  std::size_t size = lo;
  while (size < n) size *= 2;
  return size;
}

}  // namespace

std::unique_ptr<Source> Source::open(std::string_view text, std::string* error) {
  return open(text, SourceOptions{}, error);
}

std::unique_ptr<Source> Source::open(std::string_view text, const SourceOptions& options,
                                     std::string* error) {
  std::optional<SourceUrl> url = parse_source_url(text, error);
  if (!url) return nullptr;
  // A misspelt option ("bufer=64") would otherwise be ignored without a word.
  std::vector<std::string> known = {"protocol", "buffer"};
  const std::vector<std::string> raw_tap = {"packets", "packet_buffer"};  // every scheme
  if (url->scheme == "serial") known.insert(known.end(), {"baud", "measure"});
  if (url->scheme == "file") {
    known.push_back("pace");
    if (const auto it = url->options.find("pace");
        it != url->options.end() && it->second != "recorded" && it->second != "fast") {
      if (error) *error = url->text + ": pace must be 'recorded' or 'fast', got '" + it->second + "'";
      return nullptr;
    }
  }
  if (url->scheme == "usb") known.insert(known.end(), {"interface", "measure"});
  for (const auto& [key, value] : url->options) {
    if (std::find(known.begin(), known.end(), key) == known.end() &&
        std::find(raw_tap.begin(), raw_tap.end(), key) == raw_tap.end()) {
      if (error) {
        *error = url->text + ": unknown option '" + key + "' (" + url->scheme + " sources take:";
        for (const std::string& k : known) *error += " " + k;
        *error += "); any source also takes packets=0|1 and packet_buffer=BYTES";
      }
      return nullptr;
    }
  }
  const auto option = [&](const char* key, std::string fallback) {
    const auto it = url->options.find(key);
    return it == url->options.end() ? fallback : it->second;
  };
  std::string why;
  const std::string protocol = option("protocol", default_protocol(url->scheme, url->port));
  // A decoder made by name comes first, so that a misspelt protocol is reported before the
  // device is opened; one made from the device's report descriptor waits for the transport.
  std::unique_ptr<Decoder> decoder;
  if (!needs_report_descriptor(protocol)) {
    decoder = make_decoder(protocol, &why);
    if (!decoder) {
      if (error) *error = url->text + ": " + why;
      return nullptr;
    }
  }
  const std::size_t buffer = parse_buffer_option(*url, "buffer", "samples", 1 << 16, 2, 1 << 24, error);
  if (buffer == 0) return nullptr;
  bool keep_packets = options.keep_packets;
  if (const auto it = url->options.find("packets"); it != url->options.end()) {
    if (it->second != "0" && it->second != "1") {
      if (error) *error = url->text + ": packets must be 0 or 1, got '" + it->second + "'";
      return nullptr;
    }
    keep_packets = keep_packets || it->second == "1";
  }
  // 4 MiB holds seconds of the fastest serial line (921600 baud) and far more UDP traffic than a
  // suit sends between two 100 ms take commits.
  const std::size_t packet_buffer =
      parse_buffer_option(*url, "packet_buffer", "bytes", 1 << 22, 64, std::size_t(1) << 30, error);
  if (packet_buffer == 0) return nullptr;
  const std::vector<std::uint8_t> wake =
      decoder ? decoder->wake_command() : std::vector<std::uint8_t>{};
  std::unique_ptr<Transport> transport = open_transport(*url, wake, &why);
  if (!transport) {
    if (error) *error = why;
    return nullptr;
  }
  if (!decoder) {
    // HID sensors describe where their fields sit in their report descriptor.
    decoder = make_decoder(protocol, transport->report_descriptor(), &why);
    if (!decoder) {
      if (error) *error = url->text + ": " + why;
      return nullptr;
    }
  }
  std::unique_ptr<Source> source(
      new Source(std::move(*url), std::move(transport), std::move(decoder), buffer,
                 keep_packets ? packet_buffer : 0, options.keep_late));
  source->thread_ = std::thread([s = source.get()] { s->run(); });
  return source;
}

Source::Source(SourceUrl url, std::unique_ptr<Transport> transport,
               std::unique_ptr<Decoder> decoder, std::size_t buffer, std::size_t packet_buffer,
               bool keep_late)
    : url_(std::move(url)),
      transport_(std::move(transport)),
      decoder_(std::move(decoder)),
      shared_(std::make_unique<Shared>(buffer, packet_buffer)),
      keep_late_(keep_late) {}

Source::~Source() { close(); }

void Source::close() {
  const std::lock_guard closing(close_mutex_);
  shared_->running.store(false);
  if (thread_.joinable()) thread_.join();
  {
    std::lock_guard lock(shared_->status_mutex);
    if (shared_->state == SourceState::streaming || shared_->state == SourceState::reconnecting) {
      shared_->state = SourceState::closed;
      shared_->message = "closed";
    }
  }
  shared_->notify();
}

bool Source::wait(int timeout_ms) {
  Shared& sh = *shared_;
  sh.waiters.fetch_add(1);
  bool came;
  {
    std::unique_lock lock(sh.wait_mutex);
    came = sh.woken.wait_for(lock, std::chrono::milliseconds(std::max(timeout_ms, 0)),
                             [&] { return sh.activity.load() != waited_activity_; });
  }
  sh.waiters.fetch_sub(1);
  waited_activity_ = sh.activity.load();
  return came;
}

void Source::run() {
#if defined(__linux__)
  pthread_setname_np(pthread_self(), "microcap-source");  // so top, gdb and tests can tell it
#endif
  Sink sink(*shared_, decoder_->counter_modulus());
  sink.wait_for_consumer = transport_->paced_by_consumer();
  sink.keep_late = keep_late_;
  if (const auto it = url_.options.find("pace"); it != url_.options.end()) sink.paced = it->second == "recorded";
  std::vector<std::uint8_t> buffer(1 << 16);
  auto set_state = [&](SourceState state, std::string message) {
    std::lock_guard lock(shared_->status_mutex);
    shared_->state = state;
    shared_->message = std::move(message);
    shared_->decode = decoder_->stats();
    shared_->notify();
  };
  // Only datagrams have a sender to answer; the decoder's keep-alives go out on this thread's
  // clock, which the read timeout wakes at least every 100 ms.
  const bool datagrams = transport_->datagrams();
  TransportMessages messages(*transport_);
  std::int64_t peers_copied_ns = 0;
  // The decoder's statistics and connections, when no consumer holds the lock. The connections
  // change with every datagram (last heard), so they are copied at most every 10 ms.
  const auto publish_stats = [&](std::int64_t now_ns) {
    std::unique_lock lock(shared_->status_mutex, std::try_to_lock);
    if (!lock) return;
    shared_->decode = decoder_->stats();
    const std::span<const PeerStatus> peers = decoder_->peers();
    if (!peers.empty() && now_ns - peers_copied_ns >= 10'000'000) {
      shared_->peers.assign(peers.begin(), peers.end());
      peers_copied_ns = now_ns;
    }
  };
  std::string why;
  while (shared_->running.load(std::memory_order_relaxed)) {
    const Transport::Read r = transport_->read(buffer, 100, &why);
    if (r.status == Transport::Status::timeout) {
      if (datagrams) {
        sink.arrival_ns = steady_ns();
        decoder_->tick(sink.arrival_ns, sink, messages);
        if (!decoder_->peers().empty()) publish_stats(sink.arrival_ns);
        shared_->notify_if_new();  // samples held back by the decoder
      }
      continue;
    }
    if (r.status == Transport::Status::end) {
      set_state(SourceState::finished, "end of " + url_.path);
      return;
    }
    if (r.status == Transport::Status::error) {
      if (!transport_->can_reopen()) {
        set_state(SourceState::failed, why);
        return;
      }
      set_state(SourceState::reconnecting, "device gone (" + why + "); waiting for it to return");
      while (shared_->running.load(std::memory_order_relaxed)) {
        std::this_thread::sleep_for(std::chrono::milliseconds(250));
        if (transport_->reopen(&why)) {
          sink.forget_counters();
          set_state(SourceState::streaming, "device back");
          break;
        }
      }
      continue;
    }
    sink.arrival_ns = steady_ns();
    sink.origin = transport_->origin();
    const std::span<const std::uint8_t> bytes = std::span(buffer).first(r.bytes);
    // Before decoding, so a consumer that drains samples and then packets has the packet of
    // every sample it got.
    if (keeps_packets()) keep_packet(bytes, sink.arrival_ns, sink.origin, sink.wait_for_consumer);
    if (datagrams) {
      // Some devices say hello, and more, until a server answers (Decoder::feed_datagram()).
      decoder_->feed_datagram(bytes, sink.origin, sink.arrival_ns, sink, messages);
      decoder_->tick(sink.arrival_ns, sink, messages);
    } else {
      decoder_->feed(bytes, sink);
    }
    publish_stats(sink.arrival_ns);
    shared_->notify_if_new();
  }
}

std::size_t Source::latest(std::span<SensorSample> out) const {
  const std::size_t n =
      std::min<std::size_t>(shared_->slot_count.load(std::memory_order_acquire), out.size());
  for (std::size_t i = 0; i < n; ++i) out[i] = shared_->slots[i].read().sample;
  return n;
}

std::size_t Source::drain(std::span<SensorSample> out) {
  const std::lock_guard consumer(consumer_mutex_);  // the ring has one consumer at a time
  const std::uint64_t tail = shared_->tail.load(std::memory_order_relaxed);
  const std::uint64_t head = shared_->head.load(std::memory_order_acquire);
  const std::size_t n = std::min<std::size_t>(std::size_t(head - tail), out.size());
  for (std::size_t i = 0; i < n; ++i) out[i] = shared_->ring[(tail + i) & shared_->mask];
  shared_->tail.store(tail + n, std::memory_order_release);
  return n;
}

namespace {

// Copies into and out of a power-of-two byte ring at a position counted from its start. An empty
// UDP datagram is a packet too; its (possibly null) pointer is never handed to memcpy.
void ring_write(std::vector<std::uint8_t>& ring, std::uint64_t pos, const void* data, std::size_t n) {
  if (n == 0) return;
  const std::size_t at = std::size_t(pos & (ring.size() - 1)), first = std::min(n, ring.size() - at);
  std::memcpy(ring.data() + at, data, first);
  std::memcpy(ring.data(), static_cast<const std::uint8_t*>(data) + first, n - first);
}
void ring_read(const std::vector<std::uint8_t>& ring, std::uint64_t pos, void* data, std::size_t n) {
  if (n == 0) return;
  const std::size_t at = std::size_t(pos & (ring.size() - 1)), first = std::min(n, ring.size() - at);
  std::memcpy(data, ring.data() + at, first);
  std::memcpy(static_cast<std::uint8_t*>(data) + first, ring.data(), n - first);
}

}  // namespace

bool Source::keeps_packets() const { return !shared_->packet_ring.empty(); }

// Runs on the reader thread. A live source never waits here: what does not fit is counted.
void Source::keep_packet(std::span<const std::uint8_t> bytes, std::int64_t arrival_ns,
                         std::uint32_t origin, bool wait_for_consumer) {
  Shared& sh = *shared_;
  const std::size_t need = sizeof(PacketHeader) + bytes.size();
  const std::uint64_t head = sh.packet_head.load(std::memory_order_relaxed);
  const auto room = [&] { return sh.packet_ring.size() - (head - sh.packet_tail.load(std::memory_order_acquire)); };
  if (need <= sh.packet_ring.size()) {
    while (wait_for_consumer && sh.running.load(std::memory_order_relaxed) && room() < need) {
      std::this_thread::sleep_for(std::chrono::milliseconds(1));  // a file can wait for its reader
    }
  }
  if (room() < need) {
    sh.packets_missed.fetch_add(1, std::memory_order_relaxed);
    sh.packet_bytes_missed.fetch_add(bytes.size(), std::memory_order_relaxed);
    return;
  }
  const PacketHeader header{std::uint32_t(bytes.size()), origin, arrival_ns};
  ring_write(sh.packet_ring, head, &header, sizeof header);
  ring_write(sh.packet_ring, head + sizeof header, bytes.data(), bytes.size());
  sh.packet_head.store(head + need, std::memory_order_release);
}

std::size_t Source::drain_packets(RawPackets& out, std::size_t max_packets) {
  if (!keeps_packets()) return 0;
  const std::lock_guard consumer(packet_consumer_mutex_);  // the ring has one consumer at a time
  Shared& sh = *shared_;
  std::uint64_t tail = sh.packet_tail.load(std::memory_order_relaxed);
  const std::uint64_t head = sh.packet_head.load(std::memory_order_acquire);
  if (out.offsets.empty()) out.offsets.push_back(out.bytes.size());
  std::size_t n = 0;
  for (; n < max_packets && tail != head; ++n) {
    PacketHeader header;
    ring_read(sh.packet_ring, tail, &header, sizeof header);
    const std::size_t at = out.bytes.size();
    out.bytes.resize(at + header.size);
    ring_read(sh.packet_ring, tail + sizeof header, out.bytes.data() + at, header.size);
    out.offsets.push_back(out.bytes.size());
    out.arrival_ns.push_back(header.arrival_ns);
    out.origin.push_back(header.origin);
    tail += sizeof header + header.size;
  }
  sh.packet_tail.store(tail, std::memory_order_release);
  return n;
}

SourceStatus Source::status() const {
  SourceStatus s;
  {
    std::lock_guard lock(shared_->status_mutex);
    s.state = shared_->state;
    s.message = shared_->message;
    s.decode = shared_->decode;
    s.peers = shared_->peers;
  }
  s.missed_by_consumer = shared_->missed.load(std::memory_order_relaxed);
  s.packets_missed_by_consumer = shared_->packets_missed.load(std::memory_order_relaxed);
  s.packet_bytes_missed_by_consumer = shared_->packet_bytes_missed.load(std::memory_order_relaxed);
  const std::uint32_t n = shared_->slot_count.load(std::memory_order_acquire);
  for (std::uint32_t i = 0; i < n; ++i) s.sensors.push_back(shared_->slots[i].read().stats);
  return s;
}

int Source::local_port() const { return transport_->local_port(); }

}  // namespace microcap
