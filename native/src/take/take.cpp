// SPDX-License-Identifier: GPL-3.0-or-later
// The take reader on the SQLite C API. A take may come from anywhere (a crash, a copy cut short, a
// program other than MicroCap), so the database is opened defensively and every value's type is
// checked against the schema before it is used: SQLite itself lets any column hold any type.
#include "microcap/take/take.h"

#include <sqlite3.h>
#include <sys/stat.h>

#include <cctype>
#include <charconv>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>
#include <new>
#include <string_view>
#include <unordered_map>

namespace microcap {
namespace {

constexpr double kUnitTolerance = 1e-3;  // as the bindings accept rotations

// Finalizes its statement however the reader leaves.
class Statement {
 public:
  Statement() = default;
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  sqlite3_stmt** out() { return &stmt_; }
  sqlite3_stmt* get() const { return stmt_; }

 private:
  sqlite3_stmt* stmt_ = nullptr;
};

class Database {
 public:
  ~Database() { sqlite3_close_v2(db_); }
  sqlite3** out() { return &db_; }
  sqlite3* get() const { return db_; }

 private:
  sqlite3* db_ = nullptr;
};

const char* type_name(int type) {
  switch (type) {
    case SQLITE_INTEGER: return "INTEGER";
    case SQLITE_FLOAT: return "REAL";
    case SQLITE_TEXT: return "TEXT";
    case SQLITE_BLOB: return "BLOB";
    case SQLITE_NULL: return "NULL";
  }
  return "unknown";
}

// A double as float without the undefined behaviour of converting values beyond float's range.
float to_float(double d) {
  constexpr double kMax = std::numeric_limits<float>::max();
  if (d > kMax) return std::numeric_limits<float>::infinity();
  if (d < -kMax) return -std::numeric_limits<float>::infinity();
  return float(d);
}

// Reads one open take database. Errors before the file is known to be a take say "not a
// readable take" or "not a MicroCap take"; after that, "damaged take", so a caller can tell a
// file of another kind from a take that went wrong.
class TakeReader {
 public:
  TakeReader(sqlite3* db, std::string_view name, const TakeReadOptions& options)
      : db_(db), name_(name), options_(options) {}

  bool Run(Take* take, std::string* error) {
    error_ = error;
    // One read transaction, so a take that is still being written is read as of one commit.
    if (!exec("BEGIN")) return false;
    const bool ok = check_tables() && read_meta(take) && read_sources() && read_sensors(take) &&
                    read_samples(take) && (!options_.packets || read_packets(take));
    sqlite3_exec(db_, "COMMIT", nullptr, nullptr, nullptr);  // only read: nothing to lose
    return ok;
  }

 private:
  bool fail(const std::string& why) {
    failed_ = true;
    if (error_) *error_ = name_ + ": " + (is_take_ ? "damaged take (" : "not a readable take (") + why + ")";
    return false;
  }
  // `what` says where, unless it is empty (the first read, where the file itself is the news).
  bool fail_sqlite(const char* what) {
    return fail((*what ? std::string(what) + ": " : std::string()) + sqlite3_errmsg(db_));
  }
  bool exec(const char* sql) {
    char* message = nullptr;
    if (sqlite3_exec(db_, sql, nullptr, nullptr, &message) == SQLITE_OK) return true;
    const std::string why = message ? message : sqlite3_errmsg(db_);
    sqlite3_free(message);
    return fail(why);
  }
  bool prepare(const char* sql, Statement& stmt, const char* what) {
    if (sqlite3_prepare_v2(db_, sql, -1, stmt.out(), nullptr) != SQLITE_OK) return fail_sqlite(what);
    return true;
  }
  // Steps `stmt`: true with *row for a row, true without it at the end, false on an error.
  bool step(Statement& stmt, bool* row, const char* what) {
    const int rc = sqlite3_step(stmt.get());
    *row = rc == SQLITE_ROW;
    if (rc == SQLITE_ROW || rc == SQLITE_DONE) return true;
    return fail_sqlite(what);
  }

  // Names the table and row in a message ("samples row 17"): a text, or a table and row number
  // made into one only when there is a message to write (not once for every sample read).
  class Where {
   public:
    Where(const std::string& text) : text_(text) {}  // NOLINT: a text is a place
    Where(const char* text) : text_(text) {}         // NOLINT
    Where(const char* table, std::int64_t row) : table_(table), row_(row) {}
    std::string str() const {
      return table_ ? std::string(table_) + " row " + std::to_string(row_) : std::string(text_);
    }

   private:
    std::string_view text_;
    const char* table_ = nullptr;
    std::int64_t row_ = 0;
  };

  // Column checks; `where` names the table and row in the message.
  bool type_error(const Where& where, const char* column, int type, const char* expected) {
    return fail(where.str() + ": " + (column ? column : "a column") + " is " + type_name(type) + ", expected " + expected);
  }
  bool integer(sqlite3_stmt* s, int i, const Where& where, std::int64_t* out,
               bool nullable = false, bool* is_null = nullptr) {
    const int type = sqlite3_column_type(s, i);
    if (is_null) *is_null = type == SQLITE_NULL;
    if (type == SQLITE_NULL && nullable) return true;
    if (type != SQLITE_INTEGER) {
      return type_error(where, sqlite3_column_name(s, i), type, nullable ? "INTEGER or NULL" : "INTEGER");
    }
    *out = sqlite3_column_int64(s, i);
    return true;
  }
  bool real(sqlite3_stmt* s, int i, const Where& where, double* out, bool nullable = false) {
    const int type = sqlite3_column_type(s, i);
    if (type == SQLITE_NULL && nullable) {
      *out = std::numeric_limits<double>::quiet_NaN();
      return true;
    }
    // An INTEGER is a number too (a column declared without a type keeps 1 as 1).
    if (type != SQLITE_FLOAT && type != SQLITE_INTEGER) {
      return type_error(where, sqlite3_column_name(s, i), type, nullable ? "REAL or NULL" : "REAL");
    }
    *out = sqlite3_column_double(s, i);
    return true;
  }
  bool text(sqlite3_stmt* s, int i, const std::string& where, std::optional<std::string>* out,
            bool nullable = false) {
    const int type = sqlite3_column_type(s, i);
    if (type == SQLITE_NULL && nullable) {
      out->reset();
      return true;
    }
    if (type != SQLITE_TEXT) {
      return type_error(where, sqlite3_column_name(s, i), type, nullable ? "TEXT or NULL" : "TEXT");
    }
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s, i));
    out->emplace(p ? p : "", std::size_t(sqlite3_column_bytes(s, i)));
    return true;
  }
  bool text(sqlite3_stmt* s, int i, const std::string& where, std::string* out) {
    std::optional<std::string> t;
    if (!text(s, i, where, &t)) return false;
    *out = std::move(*t);
    return true;
  }

  // The tables read must be tables: a view of the same name would run whatever it says.
  bool check_tables() {
    Statement stmt;
    if (!prepare("SELECT name, type FROM sqlite_schema WHERE name IN "
                 "('meta', 'sources', 'sensors', 'samples', 'packets')", stmt, "")) {
      return false;
    }
    for (bool row; step(stmt, &row, "") && row;) {
      const auto* name = reinterpret_cast<const char*>(sqlite3_column_text(stmt.get(), 0));
      const auto* type = reinterpret_cast<const char*>(sqlite3_column_text(stmt.get(), 1));
      if (!name || !type) return fail("the schema has a nameless entry");
      if (std::strcmp(type, "table") != 0) {
        // meta decides whether this is a take at all; the others are damage once it is one.
        if (std::strcmp(name, "meta") == 0) return fail("'meta' is a " + std::string(type) + ", not a table");
        not_a_table_ = std::string("'") + name + "' is a " + type + ", not a table";
        continue;
      }
      if (std::strcmp(name, "packets") == 0) has_packets_table_ = true;
      if (std::strcmp(name, "meta") == 0) has_meta_table_ = true;
    }
    if (failed_) return false;
    if (!has_meta_table_) return fail("no meta table");
    return true;
  }

  bool read_meta(Take* take) {
    Statement stmt;
    if (!prepare("SELECT key, value FROM meta ORDER BY rowid", stmt, "meta")) return false;
    bool row;
    for (int i = 1; step(stmt, &row, "meta") && row; ++i) {
      std::string key, value;
      const std::string where = "meta row " + std::to_string(i);
      if (!text(stmt.get(), 0, where, &key) || !text(stmt.get(), 1, where, &value)) return false;
      if (take->find_meta(key)) return fail("meta key '" + key + "' appears twice");
      take->meta.emplace_back(std::move(key), std::move(value));
    }
    if (failed_) return false;
    const std::string* format = take->find_meta("format");
    if (!format || *format != kTakeFormat) {
      failed_ = true;
      if (error_) *error_ = name_ + ": not a MicroCap take (format " + (format ? "'" + *format + "'" : "None") + ")";
      return false;
    }
    is_take_ = true;  // from here on, problems are damage, not a file of another kind
    const std::string* version = take->find_meta("version");
    if (!version) return fail("no version in meta");
    long long v = 0;
    const auto [end, ec] = std::from_chars(version->data(), version->data() + version->size(), v);
    if (ec != std::errc() || end != version->data() + version->size() || v < 1) {
      return fail("version '" + *version + "' is not a version number");
    }
    if (v > kTakeVersion) {
      failed_ = true;
      if (error_) {
        *error_ = name_ + ": take version " + *version + " is newer than this MicroCap reads (" +
                  std::to_string(kTakeVersion) + ")";
      }
      return false;
    }
    if (!not_a_table_.empty()) return fail(not_a_table_);
    return true;
  }

  bool read_sources() {
    Statement stmt;
    if (!prepare("SELECT id, url, protocol FROM sources ORDER BY id", stmt, "sources")) return false;
    for (bool row; step(stmt, &row, "sources") && row;) {
      std::int64_t id = 0;
      std::string url, protocol;
      if (!integer(stmt.get(), 0, "sources", &id)) return false;
      const std::string where = "source " + std::to_string(id);
      if (!text(stmt.get(), 1, where, &url) || !text(stmt.get(), 2, where, &protocol)) return false;
      if (!source_urls_.emplace(id, std::move(url)).second) return fail(where + " appears twice");
      source_protocols_.emplace(id, std::move(protocol));
    }
    return !failed_;
  }

  bool read_sensors(Take* take) {
    Statement stmt;
    if (!prepare("SELECT id, source_id, sensor_key, name, segment FROM sensors ORDER BY id", stmt,
                 "sensors")) {
      return false;
    }
    for (bool row; step(stmt, &row, "sensors") && row;) {
      TakeSensor s;
      if (!integer(stmt.get(), 0, "sensors", &s.id)) return false;
      const std::string where = "sensor " + std::to_string(s.id);
      if (!integer(stmt.get(), 1, where, &s.source_id) || !integer(stmt.get(), 2, where, &s.sensor_key) ||
          !text(stmt.get(), 3, where, &s.name, true) || !text(stmt.get(), 4, where, &s.segment, true)) {
        return false;
      }
      const auto source = source_urls_.find(s.source_id);
      if (source == source_urls_.end()) {
        return fail(where + " refers to source " + std::to_string(s.source_id) + ", which the take does not have");
      }
      s.source_url = source->second;
      s.source_protocol = source_protocols_.at(s.source_id);
      if (!sensor_index_.emplace(s.id, take->sensors.size()).second) return fail(where + " appears twice");
      take->sensors.push_back(std::move(s));
    }
    return !failed_;
  }

  // Whether `table` has `column`: nullable columns added to version 1 later (origin, own_heading)
  // are missing from takes written before them.
  bool has_column(const char* table, const char* column, bool* out) {
    Statement info;
    const std::string sql = std::string("SELECT 1 FROM pragma_table_info('") + table +
                            "') WHERE name = '" + column + "'";
    return prepare(sql.c_str(), info, table) && step(info, out, table);
  }

  // Each sensor's columns sized for its samples before they are read (the count comes from the
  // samples_by_sensor index): growing a million samples by doubling copied each column several
  // times and took fresh pages each time. Only a hint: a count that cannot be had reserves nothing.
  void reserve_samples(Take* take) {
    Statement stmt;
    if (sqlite3_prepare_v2(db_, "SELECT sensor_id, count(*) FROM samples GROUP BY sensor_id", -1,
                           stmt.out(), nullptr) != SQLITE_OK) {
      return;
    }
    while (sqlite3_step(stmt.get()) == SQLITE_ROW) {
      const auto sensor = sensor_index_.find(sqlite3_column_int64(stmt.get(), 0));
      const sqlite3_int64 n = sqlite3_column_int64(stmt.get(), 1);
      if (sensor == sensor_index_.end() || n <= 0) continue;
      TakeSensor& t = take->sensors[sensor->second];
      const auto count = std::size_t(n);
      t.arrival_ns.reserve(count);
      t.device_time_s.reserve(count);
      t.counter.reserve(count);
      t.status.reserve(count);
      t.own_heading.reserve(count);
      t.orientation.reserve(4 * count);
      t.acceleration.reserve(3 * count);
      t.angular_rate.reserve(3 * count);
    }
  }

  bool read_samples(Take* take) {
    bool has_own_heading = false;
    if (!has_column("samples", "own_heading", &has_own_heading)) return false;
    Statement stmt;
    if (!prepare(has_own_heading ? "SELECT rowid, sensor_id, arrival_ns, device_time_s, counter, qx, qy, qz, "
                                   "qw, ax, ay, az, gx, gy, gz, status, own_heading FROM samples ORDER BY rowid"
                                 : "SELECT rowid, sensor_id, arrival_ns, device_time_s, counter, qx, qy, qz, "
                                   "qw, ax, ay, az, gx, gy, gz, status FROM samples ORDER BY rowid",
                 stmt, "samples")) {
      return false;
    }
    reserve_samples(take);
    sqlite3_stmt* s = stmt.get();
    for (bool row; step(stmt, &row, "samples") && row;) {
      const Where where("samples", sqlite3_column_int64(s, 0));
      std::int64_t sensor_id = 0, arrival = 0, counter = -1, status = -1, own_heading = 0;
      double time = 0, q[4], a[3], g[3];
      bool null = false;
      if (!integer(s, 1, where, &sensor_id) || !integer(s, 2, where, &arrival) ||
          !real(s, 3, where, &time, true) || !integer(s, 4, where, &counter, true, &null)) {
        return false;
      }
      if (null) {
        counter = -1;
      } else if (counter < 0) {
        return fail(where.str() + ": counter " + std::to_string(counter) + " is negative");
      }
      for (int i = 0; i < 4; ++i) {
        if (!real(s, 5 + i, where, &q[i])) return false;
      }
      for (int i = 0; i < 3; ++i) {
        if (!real(s, 9 + i, where, &a[i], true) || !real(s, 12 + i, where, &g[i], true)) return false;
      }
      if (!integer(s, 15, where, &status, true, &null)) return false;
      if (null) {
        status = -1;
      } else if (status < 0) {
        return fail(where.str() + ": status " + std::to_string(status) + " is negative");
      }
      if (has_own_heading) {
        if (!integer(s, 16, where, &own_heading, true, &null)) return false;
        if (null) {
          own_heading = 0;
        } else if (own_heading != 0 && own_heading != 1) {
          return fail(where.str() + ": own_heading " + std::to_string(own_heading) + " is not 0 or 1");
        }
      }
      const auto sensor = sensor_index_.find(sensor_id);
      if (sensor == sensor_index_.end()) {
        return fail(where.str() + " refers to sensor " + std::to_string(sensor_id) + ", which the take does not have");
      }
      TakeSensor& t = take->sensors[sensor->second];
      t.arrival_ns.push_back(arrival);
      t.device_time_s.push_back(time);
      t.counter.push_back(counter);
      t.status.push_back(status);
      t.own_heading.push_back(std::uint8_t(own_heading));
      const double norm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
      if (std::isfinite(norm) && std::abs(norm - 1.0) <= kUnitTolerance) {
        for (double c : q) t.orientation.push_back(float(c));
      } else {
        ++t.bad_orientations;
        t.orientation.insert(t.orientation.end(), 4, std::numeric_limits<float>::quiet_NaN());
      }
      for (double c : a) t.acceleration.push_back(to_float(c));
      for (double c : g) t.angular_rate.push_back(to_float(c));
    }
    return !failed_;
  }

  bool read_packets(Take* take) {
    if (!has_packets_table_) return fail("no packets table");
    // Takes written before packets were kept may lack the origin column (it is nullable).
    bool has_origin = false;
    if (!has_column("packets", "origin", &has_origin)) return false;
    Statement stmt;
    if (!prepare(has_origin ? "SELECT rowid, source_id, arrival_ns, bytes, origin FROM packets ORDER BY rowid"
                            : "SELECT rowid, source_id, arrival_ns, bytes FROM packets ORDER BY rowid",
                 stmt, "packets")) {
      return false;
    }
    sqlite3_stmt* s = stmt.get();
    TakePackets& p = take->packets;
    for (bool row; step(stmt, &row, "packets") && row;) {
      const std::string where = "packets row " + std::to_string(sqlite3_column_int64(s, 0));
      std::int64_t source_id = 0, arrival = 0, origin = -1;
      bool null = true;
      if (!integer(s, 1, where, &source_id) || !integer(s, 2, where, &arrival)) return false;
      if (has_origin && !integer(s, 4, where, &origin, true, &null)) return false;
      if (null) {
        origin = -1;
      } else if (origin < 0) {
        return fail(where + ": origin " + std::to_string(origin) + " is negative");
      }
      if (!source_urls_.count(source_id)) {
        return fail(where + " refers to source " + std::to_string(source_id) + ", which the take does not have");
      }
      const int type = sqlite3_column_type(s, 3);
      if (type != SQLITE_BLOB) return type_error(where, "bytes", type, "BLOB");
      const auto size = std::size_t(sqlite3_column_bytes(s, 3));
      if (size > options_.max_packet_bytes) {
        return fail(where + ": a packet of " + std::to_string(size) + " bytes (at most " +
                    std::to_string(options_.max_packet_bytes) + " expected)");
      }
      const auto* data = static_cast<const std::uint8_t*>(sqlite3_column_blob(s, 3));
      if (size) p.bytes.insert(p.bytes.end(), data, data + size);
      p.offsets.push_back(p.bytes.size());
      p.source_id.push_back(source_id);
      p.arrival_ns.push_back(arrival);
      p.origin.push_back(origin);
    }
    return !failed_;
  }

  sqlite3* db_;
  std::string name_;
  const TakeReadOptions& options_;
  std::string* error_ = nullptr;
  bool is_take_ = false;
  bool has_meta_table_ = false, has_packets_table_ = false;
  std::string not_a_table_;  // a view or index where a table belongs
  bool failed_ = false;
  std::unordered_map<std::int64_t, std::string> source_urls_, source_protocols_;
  std::unordered_map<std::int64_t, std::size_t> sensor_index_;
};

// Settings for a database that may have been made by anyone: no schema-defined code, checked
// cells, and a bound on any one value.
void harden(sqlite3* db) {
  sqlite3_db_config(db, SQLITE_DBCONFIG_DEFENSIVE, 1, nullptr);
  sqlite3_db_config(db, SQLITE_DBCONFIG_TRUSTED_SCHEMA, 0, nullptr);
  sqlite3_limit(db, SQLITE_LIMIT_LENGTH, 64 << 20);
  sqlite3_exec(db, "PRAGMA cell_size_check = ON", nullptr, nullptr, nullptr);
}

std::optional<Take> run_reader(sqlite3* db, std::string_view name, const TakeReadOptions& options,
                               std::string* error) {
  std::string why;
  try {
    harden(db);
    Take take;
    if (!TakeReader(db, name, options).Run(&take, &why)) {
      if (error) *error = why;
      return std::nullopt;
    }
    return take;
  } catch (const std::bad_alloc&) {
    why = std::string(name) + ": take too large for the memory available";
  } catch (const std::exception& e) {
    why = std::string(name) + ": cannot read the take (" + e.what() + ")";
  }
  if (error) *error = why;
  return std::nullopt;
}

// "file:" + the absolute path with everything but unreserved characters and '/' percent-encoded,
// so '#', '?' and '%' in a name stay part of the name.
std::string file_uri(const std::string& path) {
  std::error_code ec;
  const std::string absolute = std::filesystem::absolute(path, ec).string();
  std::string uri = "file:";
  static const char* hex = "0123456789ABCDEF";
  for (const unsigned char c : ec ? path : absolute) {
    if (std::isalnum(c) || c == '-' || c == '.' || c == '_' || c == '~' || c == '/') {
      uri += char(c);
    } else {
      uri += '%';
      uri += hex[c >> 4];
      uri += hex[c & 15];
    }
  }
  return uri + "?mode=ro";
}

}  // namespace

const std::string* Take::find_meta(std::string_view key) const {
  for (const auto& [k, v] : meta) {
    if (k == key) return &v;
  }
  return nullptr;
}

std::optional<Take> read_take_file(const std::string& path, const TakeReadOptions& options,
                                   std::string* error) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) {
    if (error) *error = path + ": no such take file";
    return std::nullopt;
  }
  Database db;
  if (sqlite3_open_v2(file_uri(path).c_str(), db.out(), SQLITE_OPEN_READONLY | SQLITE_OPEN_URI | SQLITE_OPEN_NOMUTEX,
                      nullptr) != SQLITE_OK) {
    if (error) {
      *error = path + ": not a readable take (" + (db.get() ? sqlite3_errmsg(db.get()) : "out of memory") + ")";
    }
    return std::nullopt;
  }
  // A writer checkpointing holds the take for moments; wait for it as Python's sqlite3 does.
  sqlite3_busy_timeout(db.get(), 5000);
  return run_reader(db.get(), path, options, error);
}

std::optional<Take> read_take_image(std::span<const std::uint8_t> image, std::string_view name,
                                    const TakeReadOptions& options, std::string* error) {
  Database db;
  if (sqlite3_open_v2(":memory:", db.out(), SQLITE_OPEN_READWRITE, nullptr) != SQLITE_OK) {
    if (error) *error = std::string(name) + ": cannot open an in-memory database";
    return std::nullopt;
  }
  // READONLY: SQLite reads the caller's bytes in place and never writes or frees them.
  static unsigned char empty = 0;
  auto* data = image.empty() ? &empty : const_cast<unsigned char*>(image.data());
  if (sqlite3_deserialize(db.get(), "main", data, sqlite3_int64(image.size()),
                          sqlite3_int64(image.size()), SQLITE_DESERIALIZE_READONLY) != SQLITE_OK) {
    if (error) *error = std::string(name) + ": not a readable take (" + sqlite3_errmsg(db.get()) + ")";
    return std::nullopt;
  }
  return run_reader(db.get(), name, options, error);
}

}  // namespace microcap
