// SPDX-License-Identifier: GPL-3.0-or-later
// The native take writer read back by the native reader, and CounterOrder's hold. (Row for row
// against the Python writer: tests/python/test_take_writer.py.)
#include "microcap/take/take_writer.h"

#include <unistd.h>

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <vector>

#include "allocation_counter.h"
#include "microcap/take/take.h"

namespace microcap {
namespace {

std::string temp_take(const char* name) {
  std::string dir = (std::filesystem::temp_directory_path() / "microcap-writer-XXXXXX").string();
  if (!::mkdtemp(dir.data())) throw std::runtime_error("mkdtemp failed");
  return dir + "/" + name;
}

SensorSample sample(std::uint32_t sensor, std::int64_t sequence, std::int64_t arrival_ns) {
  SensorSample s;
  s.sensor_id = sensor;
  s.sequence = sequence;
  s.counter = std::uint64_t(sequence);
  s.arrival_ns = arrival_ns;
  s.fields = SensorSample::kCounter;
  return s;
}

TEST(TakeWriter, WritesWhatTheReaderReads) {
  const std::string path = temp_take("w.mctake");
  std::string error;
  auto w = TakeWriter::create(path, {{"performer", "P"}}, &error);
  ASSERT_TRUE(w) << error;
  EXPECT_FALSE(TakeWriter::create(path, {}, &error));
  EXPECT_NE(error.find("already exists"), std::string::npos) << error;
  const std::int64_t src = w->add_source("udp://x", "microcap", &error);
  ASSERT_GT(src, 0) << error;
  ASSERT_TRUE(w->label_sensor(src, 3, std::nullopt, std::string("l_hip"), &error)) << error;
  std::vector<SensorSample> rows;
  for (int i = 0; i < 100; ++i) {
    SensorSample s = sample(std::uint32_t(i % 2 ? 3 : 5), i / 2, 1000 + i);
    if (i % 2) s.fields |= SensorSample::kAcceleration;
    s.acceleration = Vec3(0.0f, 0.0f, 9.81f);
    rows.push_back(s);
  }
  ASSERT_TRUE(w->append(src, std::span(rows).first(10), &error)) << error;
  // Once the statements and the sensors' rows are made, a batch allocates nothing of its own.
  const long before = testing::allocations();
  ASSERT_TRUE(w->append(src, std::span(rows).subspan(10), &error)) << error;
  EXPECT_EQ(testing::allocations(), before);
  const std::vector<std::uint8_t> bytes = {1, 2, 3};
  const std::vector<std::uint64_t> offsets = {0, 3, 3};  // the second read is empty
  const std::vector<std::int64_t> arrival = {5, 6};
  const std::vector<std::uint32_t> origin = {0, 1};
  ASSERT_TRUE(w->append_packets(src, {bytes, offsets, arrival, origin}, &error)) << error;
  ASSERT_TRUE(w->close(&error)) << error;
  EXPECT_FALSE(std::filesystem::exists(path + "-wal"));

  TakeReadOptions options;
  options.packets = true;
  const auto take = read_take_file(path, options, &error);
  ASSERT_TRUE(take) << error;
  ASSERT_EQ(take->sensors.size(), 2u);
  const TakeSensor& hip = take->sensors[0];  // labelled first, so its row came first
  EXPECT_EQ(hip.sensor_key, 3);
  EXPECT_EQ(hip.segment.value_or(""), "l_hip");
  ASSERT_EQ(hip.size(), 50u);
  EXPECT_FLOAT_EQ(hip.acceleration[2], 9.81f);
  EXPECT_TRUE(std::isnan(take->sensors[1].acceleration[0])) << "NULL where the field is off";
  EXPECT_EQ(take->packets.size(), 2u);
  EXPECT_EQ(take->packets.offsets.back(), 3u);
  EXPECT_EQ(*take->find_meta("performer"), "P");
  std::filesystem::remove_all(std::filesystem::path(path).parent_path());
}

TEST(CounterOrder, HoldsRecentSamplesAndPutsLateOnesInPlace) {
  CounterOrder order(50);
  std::vector<SensorSample> in = {sample(1, 0, 0), sample(1, 2, 10), sample(0, 5, 20), sample(1, 1, 95),
                                  sample(1, 3, 30)};
  order.push(in);
  std::vector<SensorSample> out;
  // At 100: sensor 0's one is ready; sensor 1's in order up to counter 1 (arrived 95: held).
  ASSERT_EQ(order.ready(100, false, out), 2u);
  EXPECT_EQ(out[0].sensor_id, 0u);
  EXPECT_EQ(out[1].sequence, 0);
  EXPECT_TRUE(order.holding());
  ASSERT_EQ(order.ready(200, false, out), 3u);
  EXPECT_EQ(out[0].sequence, 1);
  EXPECT_EQ(out[1].sequence, 2);
  EXPECT_EQ(out[2].sequence, 3);
  EXPECT_FALSE(order.holding());
  order.push(in);
  EXPECT_EQ(order.ready(0, true, out), in.size()) << "everything, at the end";
}

}  // namespace
}  // namespace microcap
