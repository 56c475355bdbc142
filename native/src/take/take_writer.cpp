// SPDX-License-Identifier: GPL-3.0-or-later
// The native take writer on the SQLite C API: prepared statements bound per row, no allocation
// per sample. Its rows are the Python TakeWriter's (python/microcap/take.py), value for value.
#include "microcap/take/take_writer.h"

#include <sqlite3.h>
#include <sys/stat.h>

#include <algorithm>
#include <chrono>
#include <ctime>
#include <initializer_list>
#include <numeric>

namespace microcap {

const char* const kTakeSchema = R"(
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sources (id INTEGER PRIMARY KEY, url TEXT NOT NULL, protocol TEXT NOT NULL,
                      opened_utc TEXT NOT NULL);
CREATE TABLE sensors (id INTEGER PRIMARY KEY, source_id INTEGER NOT NULL REFERENCES sources(id),
                      sensor_key INTEGER NOT NULL, name TEXT, segment TEXT,
                      UNIQUE (source_id, sensor_key));
CREATE TABLE samples (sensor_id INTEGER NOT NULL REFERENCES sensors(id), arrival_ns INTEGER NOT NULL,
                      device_time_s REAL, counter INTEGER,
                      qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
                      ax REAL, ay REAL, az REAL, gx REAL, gy REAL, gz REAL, status INTEGER,
                      own_heading INTEGER);
CREATE INDEX samples_by_sensor ON samples (sensor_id, arrival_ns);
CREATE TABLE packets (source_id INTEGER NOT NULL REFERENCES sources(id), arrival_ns INTEGER NOT NULL,
                      bytes BLOB NOT NULL, origin INTEGER);
CREATE TABLE calibrations (id INTEGER PRIMARY KEY, created_utc TEXT NOT NULL, method TEXT NOT NULL,
                           data TEXT NOT NULL);
CREATE TABLE events (arrival_ns INTEGER NOT NULL, kind TEXT NOT NULL, data TEXT);
)";

namespace {

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch()).count();
}

std::string utc_now() {
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char text[32];
  std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return text;
}

void bind_text(sqlite3_stmt* s, int i, const std::string& text) {
  sqlite3_bind_text(s, i, text.data(), int(text.size()), SQLITE_TRANSIENT);
}

// Runs one statement with text parameters to its end.
bool run(sqlite3* db, const char* sql, std::initializer_list<const std::string*> params,
         std::int64_t* rowid = nullptr) {
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, sql, -1, &s, nullptr) != SQLITE_OK) return false;
  int i = 1;
  for (const std::string* p : params) {
    if (p) bind_text(s, i, *p);
    ++i;  // nullptr: NULL
  }
  const bool ok = sqlite3_step(s) == SQLITE_DONE;
  sqlite3_finalize(s);
  if (ok && rowid) *rowid = sqlite3_last_insert_rowid(db);
  return ok;
}

}  // namespace

std::unique_ptr<TakeWriter> TakeWriter::create(const std::string& path,
                                               const std::vector<std::pair<std::string, std::string>>& meta,
                                               std::string* error) {
  struct stat st;
  if (::stat(path.c_str(), &st) == 0) {
    *error = path + ": already exists; a take is never overwritten";
    return nullptr;
  }
  sqlite3* db = nullptr;
  // NOMUTEX: SQLite's own lock on every call cost a tenth of the writer's time; the writer takes
  // one lock per call instead (busy_), as it is used from one thread at a time.
  const int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX;
  if (sqlite3_open_v2(path.c_str(), &db, flags, nullptr) != SQLITE_OK) {
    *error = path + ": cannot create the take (" + (db ? sqlite3_errmsg(db) : "out of memory") + ")";
    sqlite3_close_v2(db);
    return nullptr;
  }
  std::unique_ptr<TakeWriter> w(new TakeWriter(path, db));
  // WAL + NORMAL: durable to the last commit, and readable while it grows.
  if (!w->exec("PRAGMA journal_mode=WAL", error) || !w->exec("PRAGMA synchronous=NORMAL", error) ||
      !w->exec(kTakeSchema, error)) {
    error->insert(0, path + ": cannot create the take (");
    *error += ")";
    return nullptr;
  }
  std::vector<std::pair<std::string, std::string>> rows = {
      {"format", "microcap-take"}, {"version", "1"}, {"created_utc", utc_now()}};
  for (const auto& entry : meta) {  // later entries replace earlier ones, as a dict's update
    // Not a structured binding: Debian 12's clang (the fuzzing build) cannot capture one.
    auto same = std::find_if(rows.begin(), rows.end(),
                             [&](const auto& r) { return r.first == entry.first; });
    if (same != rows.end()) same->second = entry.second;
    else rows.emplace_back(entry.first, entry.second);
  }
  for (const auto& [key, value] : rows) {
    if (!run(db, "INSERT INTO meta VALUES (?, ?)", {&key, &value})) {
      w->fail("cannot create the take", error);
      return nullptr;
    }
  }
  const char* samples = "INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)";
  const char* packets = "INSERT INTO packets (source_id, arrival_ns, bytes, origin) VALUES (?, ?, ?, ?)";
  if (sqlite3_prepare_v3(db, samples, -1, SQLITE_PREPARE_PERSISTENT, &w->insert_sample_, nullptr) != SQLITE_OK ||
      sqlite3_prepare_v3(db, packets, -1, SQLITE_PREPARE_PERSISTENT, &w->insert_packet_, nullptr) != SQLITE_OK ||
      !w->exec("BEGIN", error)) {
    w->fail("cannot create the take", error);
    return nullptr;
  }
  w->opened_ns_ = steady_ns();
  return w;
}

TakeWriter::~TakeWriter() {
  std::string ignored;
  close(&ignored);
}

bool TakeWriter::fail(const char* what, std::string* error) {
  *error = path_ + ": " + what + " (" + (db_ ? sqlite3_errmsg(db_) : "closed") + ")";
  return false;
}

bool TakeWriter::exec(const char* sql, std::string* error) {
  if (!db_) return fail("the take is closed", error);
  char* message = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &message) == SQLITE_OK) return true;
  *error = message ? message : sqlite3_errmsg(db_);
  sqlite3_free(message);
  return false;
}

std::int64_t TakeWriter::add_source(const std::string& url, const std::string& protocol, std::string* error) {
  const std::lock_guard lock(busy_);
  std::int64_t id = -1;
  const std::string opened = utc_now();
  if (!db_ || !run(db_, "INSERT INTO sources (url, protocol, opened_utc) VALUES (?, ?, ?)",
                   {&url, &protocol, &opened}, &id)) {
    fail("cannot add the source", error);
    return -1;
  }
  return id;
}

std::int64_t TakeWriter::sensor_row(std::int64_t source_id, std::int64_t key, std::string* error) {
  const auto found = sensor_rows_.find({source_id, key});
  if (found != sensor_rows_.end()) return found->second;
  sqlite3_stmt* s = nullptr;
  std::int64_t id = -1;
  if (sqlite3_prepare_v2(db_, "INSERT INTO sensors (source_id, sensor_key, name) VALUES (?, ?, ?)", -1, &s,
                         nullptr) == SQLITE_OK) {
    sqlite3_bind_int64(s, 1, source_id);
    sqlite3_bind_int64(s, 2, key);
    bind_text(s, 3, "sensor " + std::to_string(key));
    if (sqlite3_step(s) == SQLITE_DONE) id = sqlite3_last_insert_rowid(db_);
  }
  sqlite3_finalize(s);
  if (id < 0) {
    fail("cannot add a sensor", error);
    return -1;
  }
  sensor_rows_[{source_id, key}] = id;
  return id;
}

bool TakeWriter::label_sensor(std::int64_t source_id, std::int64_t key, const std::optional<std::string>& name,
                              const std::optional<std::string>& segment, std::string* error) {
  const std::lock_guard lock(busy_);
  if (!db_) return fail("the take is closed", error);
  const std::int64_t id = sensor_row(source_id, key, error);
  if (id < 0) return false;
  const std::string row = std::to_string(id);
  if (name && !run(db_, "UPDATE sensors SET name = ? WHERE id = CAST(? AS INTEGER)", {&*name, &row})) {
    return fail("cannot label a sensor", error);
  }
  if (segment && !run(db_, "UPDATE sensors SET segment = ? WHERE id = CAST(? AS INTEGER)",
                      {segment->empty() ? nullptr : &*segment, &row})) {
    return fail("cannot label a sensor", error);
  }
  return true;
}

namespace {

// A sample's 16 values from parameter `base` + 1 on: NULL where its field bit is off.
void bind_sample(sqlite3_stmt* s, int base, std::int64_t row, const SensorSample& x) {
  const auto maybe = [&](int i, bool has, double value) {
    if (has) sqlite3_bind_double(s, base + i, value);
    else sqlite3_bind_null(s, base + i);
  };
  const auto maybe_int = [&](int i, bool has, std::int64_t value) {
    if (has) sqlite3_bind_int64(s, base + i, value);
    else sqlite3_bind_null(s, base + i);
  };
  sqlite3_bind_int64(s, base + 1, row);
  sqlite3_bind_int64(s, base + 2, x.arrival_ns);
  maybe(3, x.has(SensorSample::kDeviceTime), x.device_time_s);
  maybe_int(4, x.has(SensorSample::kCounter), std::int64_t(x.counter));
  const Quat& q = x.orientation;
  sqlite3_bind_double(s, base + 5, double(q.x));
  sqlite3_bind_double(s, base + 6, double(q.y));
  sqlite3_bind_double(s, base + 7, double(q.z));
  sqlite3_bind_double(s, base + 8, double(q.w));
  for (int k = 0; k < 3; ++k) {
    maybe(9 + k, x.has(SensorSample::kAcceleration), double(x.acceleration[k]));
    maybe(12 + k, x.has(SensorSample::kAngularRate), double(x.angular_rate[k]));
  }
  maybe_int(15, x.has(SensorSample::kStatus), std::int64_t(x.status));
  maybe_int(16, x.has(SensorSample::kOwnHeading), 1);
}

}  // namespace

bool TakeWriter::append(std::int64_t source_id, std::span<const SensorSample> samples, std::string* error) {
  const std::lock_guard lock(busy_);
  if (!db_) return fail("the take is closed", error);
  // One row a statement: a statement of 32 rows (a compound SELECT to SQLite 3.40) cost twice
  // the time.
  std::int64_t last_key = -1, row = -1;
  for (const SensorSample& x : samples) {
    if (std::int64_t(x.sensor_id) != last_key) {
      row = sensor_row(source_id, x.sensor_id, error);
      if (row < 0) return false;
      last_key = x.sensor_id;
    }
    bind_sample(insert_sample_, 0, row, x);
    const int rc = sqlite3_step(insert_sample_);
    sqlite3_reset(insert_sample_);
    if (rc != SQLITE_DONE) return fail("cannot write samples", error);
    ++samples_written_;
  }
  return commit_when_due(error);
}

bool TakeWriter::append_packets(std::int64_t source_id, const PacketColumns& p, std::string* error) {
  const std::lock_guard lock(busy_);
  if (!db_) return fail("the take is closed", error);
  if (p.offsets.size() != p.size() + 1 || p.origin.size() != p.size() ||
      (p.size() && p.offsets.back() > p.bytes.size())) {
    *error = path_ + ": cannot write packets (their columns do not match)";
    return false;
  }
  sqlite3_stmt* s = insert_packet_;
  for (std::size_t i = 0; i < p.size(); ++i) {
    sqlite3_bind_int64(s, 1, source_id);
    sqlite3_bind_int64(s, 2, p.arrival_ns[i]);
    const std::uint64_t size = p.offsets[i + 1] - p.offsets[i];
    // A zero-length blob, not NULL: an empty datagram is a read too.
    if (size == 0) sqlite3_bind_zeroblob(s, 3, 0);
    else sqlite3_bind_blob(s, 3, p.bytes.data() + p.offsets[i], int(size), SQLITE_STATIC);
    sqlite3_bind_int64(s, 4, p.origin[i]);
    const int rc = sqlite3_step(s);
    sqlite3_reset(s);
    if (rc != SQLITE_DONE) return fail("cannot write packets", error);
    ++packets_written_;
  }
  return commit_when_due(error);
}

bool TakeWriter::commit_when_due(std::string* error) {
  if (steady_ns() - opened_ns_ < std::int64_t(kCommitIntervalS * 1e9)) return true;
  return commit(error);
}

bool TakeWriter::flush(std::string* error) {
  const std::lock_guard lock(busy_);
  return commit(error);
}

bool TakeWriter::commit(std::string* error) {
  if (!exec("COMMIT", error) || !exec("BEGIN", error)) {
    error->insert(0, path_ + ": cannot commit (");
    *error += ")";
    return false;
  }
  opened_ns_ = steady_ns();
  return true;
}

bool TakeWriter::close(std::string* error) {
  const std::lock_guard lock(busy_);
  if (!db_) return true;
  sqlite3_finalize(insert_sample_);
  sqlite3_finalize(insert_packet_);
  insert_sample_ = insert_packet_ = nullptr;
  bool ok = exec("COMMIT", error) && exec("PRAGMA journal_mode=DELETE", error);
  if (!ok) {
    error->insert(0, path_ + ": cannot close the take (");
    *error += ")";
  }
  sqlite3_close_v2(db_);
  db_ = nullptr;
  return ok;
}

void CounterOrder::push(std::span<const SensorSample> samples) {
  pending_.insert(pending_.end(), samples.begin(), samples.end());
}

std::size_t CounterOrder::ready(std::int64_t now_ns, bool everything, std::vector<SensorSample>& out) {
  out.clear();
  order_.resize(pending_.size());
  std::iota(order_.begin(), order_.end(), 0u);
  // std::sort with the arrival index as the last key: stable_sort's order without its temporary
  // buffer (an allocation on every batch).
  std::sort(order_.begin(), order_.end(), [&](std::uint32_t a, std::uint32_t b) {
    const SensorSample &x = pending_[a], &y = pending_[b];
    if (x.sensor_id != y.sensor_id) return x.sensor_id < y.sensor_id;
    return x.sequence != y.sequence ? x.sequence < y.sequence : a < b;
  });
  // Held: a recent sample and every one after it in its sensor's order. order_ is reused to
  // collect the held indices, in place (they are never ahead of where they are read).
  std::size_t kept = 0;
  bool holding = false;
  std::uint32_t sensor = 0;
  for (std::size_t i = 0; i < order_.size(); ++i) {
    const SensorSample& x = pending_[order_[i]];
    if (i == 0 || x.sensor_id != sensor) holding = false;
    sensor = x.sensor_id;
    holding = holding || (!everything && x.arrival_ns > now_ns - hold_ns_);
    if (holding) order_[kept++] = order_[i];
    else out.push_back(x);
  }
  order_.resize(kept);
  std::sort(order_.begin(), order_.end());  // what is held keeps its arrival order
  held_.clear();
  for (std::uint32_t i : order_) held_.push_back(pending_[i]);
  pending_.swap(held_);
  return out.size();
}

}  // namespace microcap
