// SPDX-License-Identifier: GPL-3.0-or-later
// The native take reader against takes made here with the writers' schema (kTakeSchema, which the
// Python writer uses too, so the two cannot drift apart), and against takes that are
// damaged, truncated, half written or not takes at all.
#include "microcap/take/take.h"
#include "microcap/take/take_writer.h"

#include <sqlite3.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include "test_support.h"

namespace microcap {
namespace {

std::string writer_schema() { return kTakeSchema; }

// A fresh directory per test, removed afterwards.
class TempDir {
 public:
  TempDir() {
    std::string t = (std::filesystem::temp_directory_path() / "microcap-take-XXXXXX").string();
    if (!::mkdtemp(t.data())) throw std::runtime_error("mkdtemp failed");
    path_ = t;
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  std::string operator/(const std::string& name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

// Writes a take with plain SQL, as a writer (or a damaged one) would.
class TakeBuilder {
 public:
  explicit TakeBuilder(const std::string& path, const std::string& schema = writer_schema()) {
    if (sqlite3_open(path.c_str(), &db_) != SQLITE_OK) throw std::runtime_error(sqlite3_errmsg(db_));
    exec(schema);
  }
  ~TakeBuilder() { sqlite3_close(db_); }
  void exec(const std::string& sql) {
    char* message = nullptr;
    if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &message) != SQLITE_OK) {
      const std::string why = message ? message : "?";
      sqlite3_free(message);
      throw std::runtime_error(sql + ": " + why);
    }
  }
  // meta, one source and `sensors` sensors (ids 1.., keys 0..) with `samples` samples each.
  TakeBuilder& standard(int sensors = 2, int samples = 3) {
    exec("INSERT INTO meta VALUES ('format', 'microcap-take'), ('version', '1'), "
         "('created_utc', '2024-01-01T00:00:00Z'), ('performer', 'A. N. Other');"
         "INSERT INTO sources VALUES (1, 'udp://127.0.0.1:6970?protocol=microcap', 'microcap', 'now');");
    for (int s = 0; s < sensors; ++s) {
      exec("INSERT INTO sensors VALUES (" + std::to_string(s + 1) + ", 1, " + std::to_string(s) +
           ", 'sensor " + std::to_string(s) + "', " + (s == 0 ? "'l_thigh'" : "NULL") + ")");
    }
    for (int i = 0; i < samples; ++i) {
      for (int s = 0; s < sensors; ++s) add_sample(s + 1, i);
    }
    return *this;
  }
  // Sample i of a sensor: a rotation of 0.1 i about z; acceleration only on sensor 1.
  void add_sample(int sensor, int i) {
    const double h = 0.05 * i;
    std::ostringstream sql;
    sql.precision(17);
    sql << "INSERT INTO samples (sensor_id, arrival_ns, device_time_s, counter, qx, qy, qz, qw, "
           "ax, ay, az, gx, gy, gz, status) VALUES (" << sensor << ", " << 1000 + 10 * i << ", " << 0.01 * i << ", "
        << i << ", 0, 0, " << std::sin(h) << ", " << std::cos(h) << ", "
        << (sensor == 1 ? "0, 0, 9.81" : "NULL, NULL, NULL") << ", NULL, NULL, NULL, "
        << (sensor == 1 ? "7" : "NULL") << ")";
    exec(sql.str());
  }
  sqlite3* db() const { return db_; }

 private:
  sqlite3* db_ = nullptr;
};

std::vector<std::uint8_t> file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

Take read_ok(const std::string& path, bool packets = false) {
  TakeReadOptions options;
  options.packets = packets;
  std::string error;
  std::optional<Take> take = read_take_file(path, options, &error);
  if (!take) throw std::runtime_error("read_take_file failed: " + error);
  return std::move(*take);
}

std::string read_error(const std::string& path, bool packets = false) {
  TakeReadOptions options;
  options.packets = packets;
  std::string error;
  if (read_take_file(path, options, &error)) return "(read without an error)";
  return error;
}

TEST(TakeReader, ReadsWhatWasWritten) {
  TempDir dir;
  const std::string path = dir / "take.mctake";
  {
    TakeBuilder b(path);
    b.standard(2, 3);
    b.exec("INSERT INTO packets VALUES (1, 1000, x'4d4300ff', 0), (1, 1010, x'', NULL)");
  }
  const Take take = read_ok(path, true);
  ASSERT_NE(take.find_meta("performer"), nullptr);
  EXPECT_EQ(*take.find_meta("performer"), "A. N. Other");
  EXPECT_EQ(take.meta.size(), 4u);
  ASSERT_EQ(take.sensors.size(), 2u);
  const TakeSensor& a = take.sensors[0];
  const TakeSensor& b = take.sensors[1];
  EXPECT_EQ(a.id, 1);
  EXPECT_EQ(b.sensor_key, 1);
  EXPECT_EQ(a.name, "sensor 0");
  EXPECT_EQ(a.segment, "l_thigh");
  EXPECT_FALSE(b.segment.has_value()) << "NULL stays absent";
  EXPECT_EQ(a.source_url, "udp://127.0.0.1:6970?protocol=microcap");
  ASSERT_EQ(a.size(), 3u);
  EXPECT_EQ(a.arrival_ns, (std::vector<std::int64_t>{1000, 1010, 1020}));
  EXPECT_EQ(a.counter, (std::vector<std::int64_t>{0, 1, 2}));
  EXPECT_DOUBLE_EQ(a.device_time_s[2], 0.02);
  ASSERT_EQ(a.orientation.size(), 12u);
  EXPECT_FLOAT_EQ(a.orientation[2 * 4 + 2], float(std::sin(0.1)));
  EXPECT_FLOAT_EQ(a.orientation[2 * 4 + 3], float(std::cos(0.1)));
  EXPECT_FLOAT_EQ(a.acceleration[2], 9.81f);
  EXPECT_TRUE(std::isnan(a.angular_rate[0]));
  EXPECT_EQ(a.status, (std::vector<std::int64_t>{7, 7, 7}));
  EXPECT_EQ(b.status, (std::vector<std::int64_t>{-1, -1, -1})) << "missing integers read as -1";
  EXPECT_TRUE(std::isnan(b.acceleration[4]));
  EXPECT_EQ(a.bad_orientations, 0u);

  ASSERT_EQ(take.packets.size(), 2u);
  EXPECT_EQ(take.packets.bytes, (std::vector<std::uint8_t>{0x4d, 0x43, 0x00, 0xff}));
  EXPECT_EQ(take.packets.offsets, (std::vector<std::uint64_t>{0, 4, 4}));
  EXPECT_EQ(take.packets.origin, (std::vector<std::int64_t>{0, -1}));
  EXPECT_EQ(take.packets.arrival_ns[1], 1010);
  EXPECT_EQ(read_ok(path).packets.size(), 0u) << "packets only when asked";
}

TEST(TakeReader, AMemoryImageReadsLikeTheFile) {
  TempDir dir;
  const std::string path = dir / "take.mctake";
  TakeBuilder(path).standard(3, 5);
  const std::vector<std::uint8_t> image = file_bytes(path);
  std::string error;
  const std::optional<Take> from_image = read_take_image(image, "image of take.mctake", {}, &error);
  ASSERT_TRUE(from_image) << error;
  const Take from_file = read_ok(path);
  ASSERT_EQ(from_image->sensors.size(), 3u);
  for (std::size_t s = 0; s < 3; ++s) {
    EXPECT_EQ(from_image->sensors[s].orientation, from_file.sensors[s].orientation);
    EXPECT_EQ(from_image->sensors[s].counter, from_file.sensors[s].counter);
  }
  EXPECT_FALSE(read_take_image({}, "empty image", {}, &error));
  EXPECT_NE(error.find("empty image: not a readable take"), std::string::npos) << error;
}

TEST(TakeReader, NamesWithUriCharactersAreNames) {
  TempDir dir;
  for (const char* name : {"take#1.mctake", "take?mode=rw.mctake", "50%25 done.mctake"}) {
    TakeBuilder(dir / name).standard(1, 2);
    EXPECT_EQ(read_ok(dir / name).sensors.at(0).size(), 2u) << name;
  }
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir / ""), {}), 3)
      << "reading created no file (it opened read-only, the names as names)";
}

TEST(TakeReader, WrongValueTypesAreNamed) {
  TempDir dir;
  const std::string text_in_real = dir / "text.mctake";
  TakeBuilder(text_in_real).standard().exec("UPDATE samples SET qx = 'zero' WHERE rowid = 4");
  EXPECT_EQ(read_error(text_in_real),
            text_in_real + ": damaged take (samples row 4: qx is TEXT, expected REAL)");

  // A writer that lost its NOT NULL constraints (SQLite only checks what the schema declares).
  std::string loose = writer_schema();
  for (const std::string c : {"qw REAL NOT NULL", "arrival_ns INTEGER NOT NULL"}) {
    loose.replace(loose.find(c), c.size(), c.substr(0, c.find(" NOT NULL")));
  }
  const std::string null_q = dir / "null.mctake";
  TakeBuilder(null_q, loose).standard().exec("UPDATE samples SET qw = NULL WHERE rowid = 2");
  EXPECT_EQ(read_error(null_q), null_q + ": damaged take (samples row 2: qw is NULL, expected REAL)");
  const std::string null_t = dir / "null_time.mctake";
  TakeBuilder(null_t, loose).standard().exec("UPDATE samples SET arrival_ns = NULL WHERE rowid = 1");
  EXPECT_EQ(read_error(null_t),
            null_t + ": damaged take (samples row 1: arrival_ns is NULL, expected INTEGER)");

  const std::string real_counter = dir / "counter.mctake";
  TakeBuilder(real_counter).standard().exec("UPDATE samples SET counter = 1.5 WHERE rowid = 3");
  EXPECT_EQ(read_error(real_counter),
            real_counter + ": damaged take (samples row 3: counter is REAL, expected INTEGER or NULL)");

  const std::string blob_name = dir / "name.mctake";
  TakeBuilder(blob_name).standard().exec("UPDATE sensors SET name = x'00' WHERE id = 2");
  EXPECT_EQ(read_error(blob_name),
            blob_name + ": damaged take (sensor 2: name is BLOB, expected TEXT or NULL)");
}

TEST(TakeReader, ReferencesMustResolve) {
  TempDir dir;
  const std::string orphan_sensor = dir / "sensor.mctake";
  TakeBuilder(orphan_sensor).standard().exec("UPDATE sensors SET source_id = 9 WHERE id = 2");
  EXPECT_EQ(read_error(orphan_sensor),
            orphan_sensor + ": damaged take (sensor 2 refers to source 9, which the take does not have)");
  const std::string orphan_sample = dir / "sample.mctake";
  TakeBuilder(orphan_sample).standard().exec("UPDATE samples SET sensor_id = 5 WHERE rowid = 6");
  EXPECT_EQ(read_error(orphan_sample),
            orphan_sample + ": damaged take (samples row 6 refers to sensor 5, which the take does not have)");
  const std::string orphan_packet = dir / "packet.mctake";
  TakeBuilder(orphan_packet).standard().exec("INSERT INTO packets VALUES (3, 1, x'00', 0)");
  EXPECT_EQ(read_error(orphan_packet, true),
            orphan_packet + ": damaged take (packets row 1 refers to source 3, which the take does not have)");
  EXPECT_EQ(read_ok(orphan_packet).sensors.size(), 2u) << "packets are only checked when read";
}

TEST(TakeReader, BadOrientationsReadAsNaNAndAreCounted) {
  TempDir dir;
  const std::string path = dir / "q.mctake";
  TakeBuilder(path).standard(1, 4).exec(
      "UPDATE samples SET qw = 2.0 WHERE rowid = 2;"          // not unit
      "UPDATE samples SET qx = 9e999 WHERE rowid = 3;"        // infinity
      "UPDATE samples SET qw = qw * 1.0005 WHERE rowid = 4;"  // within the tolerance
      "UPDATE samples SET ax = 1e300 WHERE rowid = 1;");      // beyond float: infinity, no UB
  const TakeSensor s = read_ok(path).sensors.at(0);
  EXPECT_EQ(s.bad_orientations, 2u);
  EXPECT_FALSE(std::isnan(s.orientation[0]));
  for (int i = 4; i < 12; ++i) EXPECT_TRUE(std::isnan(s.orientation[std::size_t(i)])) << i;
  EXPECT_NEAR(s.orientation[15], std::cos(0.15) * 1.0005, 1e-6);
  EXPECT_EQ(s.acceleration[0], std::numeric_limits<float>::infinity());
}

TEST(TakeReader, FormatAndVersionAreChecked) {
  TempDir dir;
  const std::string newer = dir / "newer.mctake";
  TakeBuilder(newer).standard().exec("UPDATE meta SET value = '2' WHERE key = 'version'");
  EXPECT_EQ(read_error(newer), newer + ": take version 2 is newer than this MicroCap reads (1)");
  const std::string other = dir / "other.mctake";
  TakeBuilder(other).standard().exec("UPDATE meta SET value = 'someone-else' WHERE key = 'format'");
  EXPECT_EQ(read_error(other), other + ": not a MicroCap take (format 'someone-else')");
  const std::string no_version = dir / "no_version.mctake";
  TakeBuilder(no_version).standard().exec("DELETE FROM meta WHERE key = 'version'");
  EXPECT_EQ(read_error(no_version), no_version + ": damaged take (no version in meta)");
  const std::string word = dir / "word.mctake";
  TakeBuilder(word).standard().exec("UPDATE meta SET value = 'one' WHERE key = 'version'");
  EXPECT_EQ(read_error(word), word + ": damaged take (version 'one' is not a version number)");
  const std::string no_meta = dir / "no_meta.mctake";
  TakeBuilder(no_meta, "CREATE TABLE t (x);");
  EXPECT_EQ(read_error(no_meta), no_meta + ": not a readable take (no meta table)");
  const std::string view = dir / "view.mctake";
  TakeBuilder(view).standard().exec("DROP TABLE samples; CREATE VIEW samples AS SELECT * FROM sensors");
  EXPECT_EQ(read_error(view), view + ": damaged take ('samples' is a view, not a table)");
  EXPECT_EQ(read_error(dir / "missing.mctake"), dir / "missing.mctake" + ": no such take file");
}

TEST(TakeReader, HugeBlobsAreRefused) {
  TempDir dir;
  const std::string path = dir / "blob.mctake";
  TakeBuilder(path).standard().exec("INSERT INTO packets VALUES (1, 5, zeroblob(2000000), 0)");
  EXPECT_EQ(read_error(path, true),
            path + ": damaged take (packets row 1: a packet of 2000000 bytes (at most 1048576 expected))");
}

TEST(TakeReader, OldTakesWithoutAnOriginColumn) {
  TempDir dir;
  std::string schema = writer_schema();
  const std::string with = "bytes BLOB NOT NULL, origin INTEGER";
  ASSERT_NE(schema.find(with), std::string::npos);
  schema.replace(schema.find(with), with.size(), "bytes BLOB NOT NULL");
  const std::string path = dir / "old.mctake";
  TakeBuilder(path, schema).standard().exec("INSERT INTO packets VALUES (1, 5, x'0102')");
  const Take take = read_ok(path, true);
  EXPECT_EQ(take.packets.origin, (std::vector<std::int64_t>{-1}));
  EXPECT_EQ(take.packets.bytes, (std::vector<std::uint8_t>{1, 2}));
}

TEST(TakeReader, OwnHeadingFlags) {
  TempDir dir;
  const std::string path = dir / "own.mctake";
  TakeBuilder(path).standard(1, 3).exec("UPDATE samples SET own_heading = 1 WHERE rowid = 1;"
                                       "UPDATE samples SET own_heading = 0 WHERE rowid = 2");
  EXPECT_EQ(read_ok(path).sensors.at(0).own_heading, (std::vector<std::uint8_t>{1, 0, 0}))
      << "1 is the flag; 0 and NULL are not";
  const std::string bad = dir / "bad.mctake";
  TakeBuilder(bad).standard(1, 3).exec("UPDATE samples SET own_heading = 2 WHERE rowid = 3");
  EXPECT_EQ(read_error(bad), bad + ": damaged take (samples row 3: own_heading 2 is not 0 or 1)");
  // A take written before the column: nothing is flagged.
  std::string schema = writer_schema();
  const std::string with = "status INTEGER,\n                      own_heading INTEGER";
  ASSERT_NE(schema.find(with), std::string::npos);
  schema.replace(schema.find(with), with.size(), "status INTEGER");
  const std::string old = dir / "old.mctake";
  TakeBuilder(old, schema).standard(2, 2);
  for (const TakeSensor& s : read_ok(old).sensors) EXPECT_EQ(s.own_heading, (std::vector<std::uint8_t>{0, 0}));
}

// A take being recorded: WAL mode, another connection, commits every so often.
TEST(TakeReader, ReadsATakeWhileItGrows) {
  TempDir dir;
  const std::string path = dir / "growing.mctake";
  TakeBuilder writer(path);
  writer.exec("PRAGMA journal_mode=WAL");
  writer.standard(1, 10);
  EXPECT_EQ(read_ok(path).sensors.at(0).size(), 10u);
  writer.exec("BEGIN");
  for (int i = 10; i < 20; ++i) writer.add_sample(1, i);
  EXPECT_EQ(read_ok(path).sensors.at(0).size(), 10u) << "as of the last commit";
  writer.exec("COMMIT");
  const Take grown = read_ok(path);
  EXPECT_EQ(grown.sensors.at(0).size(), 20u);
  EXPECT_EQ(grown.sensors.at(0).counter.back(), 19);
  EXPECT_TRUE(std::filesystem::exists(path + "-wal")) << "read while the WAL is in use";
}

// Cut short or with bytes changed, a take gives its good part or an error naming it: never a
// crash (the sanitizer build runs this too).
TEST(TakeReader, TruncatedAndCorruptedTakesGiveErrors) {
  TempDir dir;
  const std::string path = dir / "good.mctake";
  {
    TakeBuilder b(path);
    b.exec("BEGIN");
    b.standard(4, 300);
    b.exec("INSERT INTO packets VALUES (1, 1, randomblob(3000), 0); COMMIT");
  }
  const std::vector<std::uint8_t> good = file_bytes(path);
  ASSERT_GT(good.size(), 8192u);
  TakeReadOptions options;
  options.packets = true;
  int errors = 0;
  for (std::size_t cut = 0; cut < good.size(); cut += 997) {
    std::string error;
    const auto take = read_take_image(std::span(good).first(cut), "cut.mctake", options, &error);
    if (!take) {
      ++errors;
      EXPECT_EQ(error.rfind("cut.mctake: ", 0), 0u) << error;
    }
  }
  EXPECT_GT(errors, 0);
  // The same through a file, half of it.
  const std::string half = dir / "half.mctake";
  std::ofstream(half, std::ios::binary).write(reinterpret_cast<const char*>(good.data()),
                                              std::streamsize(good.size() / 2));
  EXPECT_EQ(read_error(half, true).rfind(half + ": ", 0), 0u);

  std::mt19937 rng(7);
  errors = 0;
  for (int trial = 0; trial < 300; ++trial) {
    std::vector<std::uint8_t> bad = good;
    const int flips = 1 + trial % 8;
    for (int f = 0; f < flips; ++f) bad[rng() % bad.size()] ^= std::uint8_t(1 + rng() % 255);
    std::string error;
    if (!read_take_image(bad, "corrupt.mctake", options, &error)) {
      ++errors;
      EXPECT_EQ(error.rfind("corrupt.mctake: ", 0), 0u) << error;
    }
  }
  EXPECT_GT(errors, 0) << "some of the damage is noticed";
  std::vector<std::uint8_t> junk(4096, 0x5a);
  std::string error;
  EXPECT_FALSE(read_take_image(junk, "junk.mctake", options, &error));
  EXPECT_EQ(error, "junk.mctake: not a readable take (file is not a database)");
}

}  // namespace
}  // namespace microcap
