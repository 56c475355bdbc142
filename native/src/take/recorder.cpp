// SPDX-License-Identifier: GPL-3.0-or-later
// The recorder's loop: wait (blocking, so an idle recorder costs nothing), let a batch gather,
// drain samples and packets, write what the hold lets go. The buffers are kept between batches,
// so a batch allocates nothing once the stream is running.
#include "microcap/take/recorder.h"

#include <chrono>

namespace microcap {
namespace {

constexpr std::size_t kDrainChunk = std::size_t(1) << 14;
constexpr std::size_t kMaxPacketsPerDrain = std::size_t(1) << 16;

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace

Recorder::Recorder(Source& source, TakeWriter& writer, std::int64_t source_id, const RecorderOptions& options)
    : source_(source), writer_(writer), source_id_(source_id), options_(options), order_(options.hold_ns) {
  drained_.resize(kDrainChunk);
  thread_ = std::thread([this] { run(); });
}

Recorder::~Recorder() {
  std::string ignored;
  finish(&ignored);
}

void Recorder::run() {
  const int hold_ms = int((options_.hold_ns + 999'999) / 1'000'000);
  while (!stop_.load()) {
    // Held samples are written once their hold is over, even if nothing follows.
    if (source_.wait(order_.holding() ? hold_ms : options_.idle_wait_ms)) {
      std::this_thread::sleep_for(std::chrono::milliseconds(options_.batch_ms));
    }
    if (!save(false)) break;
    const SourceState state = source_.status().state;
    if (state == SourceState::finished || state == SourceState::failed) break;
  }
  const std::lock_guard lock(mutex_);
  ended_ = true;
  ended_cv_.notify_all();
}

bool Recorder::save(bool everything) {
  // Samples first: a sample's packet is kept before it is decoded, so it is among the packets
  // drained after it, in the same 100 ms transaction or an earlier one.
  for (;;) {
    const std::size_t n = source_.drain(drained_);
    order_.push(std::span(drained_).first(n));
    if (n < drained_.size()) break;
  }
  std::string error;
  bool ok = true;
  if (order_.ready(steady_ns(), everything, ready_)) ok = writer_.append(source_id_, ready_, &error);
  while (ok) {
    packets_.clear();
    const std::size_t n = source_.drain_packets(packets_, kMaxPacketsPerDrain);
    ok = writer_.append_packets(source_id_, {packets_.bytes, packets_.offsets, packets_.arrival_ns, packets_.origin},
                                &error);
    if (!everything || n == 0) break;
  }
  samples_written_.store(writer_.samples_written(), std::memory_order_relaxed);
  packets_written_.store(writer_.packets_written(), std::memory_order_relaxed);
  if (!ok) {
    const std::lock_guard lock(mutex_);
    error_ = error;
  }
  return ok;
}

bool Recorder::wait_ended(int timeout_ms) {
  std::unique_lock lock(mutex_);
  return ended_cv_.wait_for(lock, std::chrono::milliseconds(timeout_ms), [this] { return ended_; });
}

bool Recorder::finish(std::string* error) {
  stop_.store(true);
  if (thread_.joinable()) thread_.join();
  if (!finished_) {
    finished_ = true;
    source_.close();
    bool failed;
    {
      const std::lock_guard lock(mutex_);
      failed = !error_.empty();
    }
    if (!failed) save(true);
  }
  const std::lock_guard lock(mutex_);
  if (!error_.empty()) *error = error_;
  return error_.empty();
}

}  // namespace microcap
