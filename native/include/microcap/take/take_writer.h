// SPDX-License-Identifier: GPL-3.0-or-later
// Writing takes (docs/take-format.md) natively: the recorder's hot path (take/recorder.h), with no
// Python object per sample. Same schema, rows and transactions as python/microcap/take.py's
// TakeWriter, which stays the reference (tests/python/test_take_writer.py compares the two).
// Errors are returned as text naming the file, never thrown.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "microcap/protocols/sample.h"

struct sqlite3;
struct sqlite3_stmt;

namespace microcap {

// The take schema (version 1), shared with the Python writer (microcap._core.TAKE_SCHEMA).
extern const char* const kTakeSchema;

// Raw transport reads as Source::drain_packets() gives them (io/source.h RawPackets), as spans.
struct PacketColumns {
  std::span<const std::uint8_t> bytes;      // the payloads, back to back
  std::span<const std::uint64_t> offsets;   // size() + 1 entries
  std::span<const std::int64_t> arrival_ns;
  std::span<const std::uint32_t> origin;
  std::size_t size() const { return arrival_ns.size(); }
};

class TakeWriter {
 public:
  static constexpr double kCommitIntervalS = 0.1;

  // Creates a new take at `path` (never overwrites) with meta format, version, created_utc and
  // `meta`; nullptr and *error ("PATH: already exists ...", "PATH: cannot create the take (...)").
  static std::unique_ptr<TakeWriter> create(const std::string& path,
                                            const std::vector<std::pair<std::string, std::string>>& meta,
                                            std::string* error);
  ~TakeWriter();  // closes (errors then go unreported: call close() to see them)
  TakeWriter(const TakeWriter&) = delete;
  TakeWriter& operator=(const TakeWriter&) = delete;

  // A row of `sources`; its id, or -1 and *error.
  std::int64_t add_source(const std::string& url, const std::string& protocol, std::string* error);
  // Names a sensor and sets its segment (its row made if no sample came yet); nullopt keeps a
  // field, an empty segment clears it.
  bool label_sensor(std::int64_t source_id, std::int64_t key, const std::optional<std::string>& name,
                    const std::optional<std::string>& segment, std::string* error);
  // Rows of `samples`, in the order given; NULL where a sample's field bit says the protocol does
  // not carry the value. Commits when the open transaction is 100 ms old.
  bool append(std::int64_t source_id, std::span<const SensorSample> samples, std::string* error);
  bool append_packets(std::int64_t source_id, const PacketColumns& packets, std::string* error);
  bool flush(std::string* error);  // commits now
  // Commits and turns the take back into one self-contained file (no -wal). Safe to call twice.
  bool close(std::string* error);

  std::uint64_t samples_written() const { return samples_written_; }
  std::uint64_t packets_written() const { return packets_written_; }
  const std::string& path() const { return path_; }

 private:
  TakeWriter(std::string path, sqlite3* db) : path_(std::move(path)), db_(db) {}
  bool exec(const char* sql, std::string* error);
  bool fail(const char* what, std::string* error);
  bool commit_when_due(std::string* error);
  bool commit(std::string* error);
  std::int64_t sensor_row(std::int64_t source_id, std::int64_t key, std::string* error);

  std::string path_;
  std::mutex busy_;  // one call at a time (the database is opened without SQLite's own mutex)
  sqlite3* db_ = nullptr;
  sqlite3_stmt* insert_sample_ = nullptr;
  sqlite3_stmt* insert_packet_ = nullptr;
  std::map<std::pair<std::int64_t, std::int64_t>, std::int64_t> sensor_rows_;
  std::int64_t opened_ns_ = 0;  // when the open transaction began (steady clock)
  std::uint64_t samples_written_ = 0, packets_written_ = 0;
};

// Drained samples (Source with keep_late) put back in each sensor's counter order (their
// `sequence`) before they are written, as python/microcap/record.py's CounterOrder: ready() gives,
// grouped by sensor id, each sensor's samples in order up to the first that arrived less than
// hold_ns before now_ns (everything: all of them). Equal sequences keep their arrival order.
class CounterOrder {
 public:
  explicit CounterOrder(std::int64_t hold_ns) : hold_ns_(hold_ns) {}
  void push(std::span<const SensorSample> samples);
  // Replaces `out` with what can be written now; returns its size.
  std::size_t ready(std::int64_t now_ns, bool everything, std::vector<SensorSample>& out);
  bool holding() const { return !pending_.empty(); }

 private:
  std::int64_t hold_ns_;
  std::vector<SensorSample> pending_, held_;
  std::vector<std::uint32_t> order_;
};

}  // namespace microcap
