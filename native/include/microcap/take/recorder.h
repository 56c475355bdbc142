// SPDX-License-Identifier: GPL-3.0-or-later
// `microcap record`'s loop in native code: a Source (with packets and keep_late) drained into a
// TakeWriter on a thread of its own, late samples held back hold_ns and put in counter order, so
// Python only waits for the stop and prints the summary. The order and the transactions are
// python/microcap/record.py's (docs/take-format.md, Order).
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "microcap/io/source.h"
#include "microcap/take/take_writer.h"

namespace microcap {

struct RecorderOptions {
  std::int64_t hold_ns = 50'000'000;  // how long a sample waits for late ones before it
  int idle_wait_ms = 250;             // the longest a wait blocks while nothing is held
  int batch_ms = 10;                  // while data flows, one write per batch_ms
};

// Borrows `source` and `writer` (both must outlive it); starts its thread at once.
class Recorder {
 public:
  Recorder(Source& source, TakeWriter& writer, std::int64_t source_id, const RecorderOptions& options);
  ~Recorder();  // finish()es
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  // Blocks until the loop ended by itself (the source finished or failed, or a write failed) or
  // timeout_ms passed; true if it ended.
  bool wait_ended(int timeout_ms);
  // Stops the loop, closes the source and writes everything still held and drained. Idempotent.
  // False and *error if a write failed (then, or earlier in the loop).
  bool finish(std::string* error);

  std::uint64_t samples_written() const { return samples_written_.load(std::memory_order_relaxed); }
  std::uint64_t packets_written() const { return packets_written_.load(std::memory_order_relaxed); }

 private:
  void run();
  bool save(bool everything);

  Source& source_;
  TakeWriter& writer_;
  std::int64_t source_id_;
  RecorderOptions options_;
  CounterOrder order_;
  std::vector<SensorSample> drained_, ready_;
  RawPackets packets_;
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> samples_written_{0}, packets_written_{0};
  std::mutex mutex_;
  std::condition_variable ended_cv_;
  bool ended_ = false, finished_ = false;
  std::string error_;
  std::thread thread_;
};

}  // namespace microcap
