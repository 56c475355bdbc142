// SPDX-License-Identifier: GPL-3.0-or-later
// A Source keeping the raw packets (datagrams, file chunks) beside the samples, for takes.
#include <unistd.h>

#include <gtest/gtest.h>

#include <chrono>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "microcap/io/source.h"
#include "source_helpers.h"

namespace microcap {
namespace {

using namespace std::chrono_literals;
using namespace source_testing;

// Drains raw packets until `count` arrived or 5 s passed.
RawPackets drain_packets_until(Source& source, std::size_t count) {
  RawPackets all;
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  while (all.size() < count && std::chrono::steady_clock::now() < deadline) {
    if (source.drain_packets(all) == 0) std::this_thread::sleep_for(1ms);
  }
  return all;
}

TEST(Source, KeepsEachDatagramWithItsSenderAndArrival) {
  std::string error;
  SourceOptions options;
  options.keep_packets = true;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap", options, &error);
  ASSERT_TRUE(source) << error;
  ASSERT_TRUE(source->keeps_packets());
  UdpSender a(source->local_port()), b(source->local_port());
  std::vector<std::vector<std::uint8_t>> sent;
  for (std::uint16_t c = 0; c < 20; ++c) {
    sent.push_back(frame(c, 1 + c % 3));
    (c % 2 ? b : a).send(sent.back());
  }
  const RawPackets got = drain_packets_until(*source, sent.size());
  ASSERT_EQ(got.size(), sent.size());
  for (std::size_t i = 0; i < sent.size(); ++i) {
    const auto p = got.packet(i);
    EXPECT_EQ(std::vector<std::uint8_t>(p.begin(), p.end()), sent[i]) << "datagram " << i;
    EXPECT_EQ(got.origin[i], i % 2) << "datagram " << i;
  }
  std::size_t sensors = 0;
  for (std::uint16_t c = 0; c < 20; ++c) sensors += 1 + c % 3;
  const auto samples = drain_until(*source, sensors);
  ASSERT_EQ(samples.size(), sensors);
  EXPECT_EQ(samples.front().arrival_ns, got.arrival_ns.front()) << "the samples' clock";
  EXPECT_EQ(samples.back().arrival_ns, got.arrival_ns.back());
  EXPECT_EQ(source->status().packets_missed_by_consumer, 0u);
}

TEST(Source, AFileKeepsEveryChunkAndWaitsForThePacketConsumer) {
  const std::string path = ::testing::TempDir() + "/microcap-raw.bin";
  std::vector<std::uint8_t> bytes;
  for (std::uint16_t c = 0; c < 25000; ++c) {
    const auto f = frame(c, 4);
    bytes.insert(bytes.end(), f.begin(), f.end());
  }
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()),
                                              std::streamsize(bytes.size()));
  ASSERT_GT(bytes.size(), std::size_t(1) << 20);
  std::string error;
  // A ring of two reads' worth: the file reader must wait for drain_packets(), not drop.
  auto source = Source::open("file://" + path + "?protocol=microcap&packets=1&packet_buffer=131072", &error);
  ASSERT_TRUE(source) << error;
  RawPackets got;
  std::vector<SensorSample> chunk(4096);
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (got.bytes.size() < bytes.size() && std::chrono::steady_clock::now() < deadline) {
    source->drain(chunk);
    if (source->drain_packets(got) == 0) std::this_thread::sleep_for(1ms);
  }
  EXPECT_TRUE(got.bytes == bytes) << got.bytes.size() << " of " << bytes.size() << " bytes";
  EXPECT_GT(got.size(), 1u);
  EXPECT_EQ(source->status().packets_missed_by_consumer, 0u);

  // A ring smaller than one read: that read is counted, never waited for.
  auto tiny = Source::open("file://" + path + "?protocol=microcap&packets=1&packet_buffer=4096", &error);
  ASSERT_TRUE(tiny) << error;
  ASSERT_TRUE(eventually([&] {
    tiny->drain(chunk);
    return tiny->status().state == SourceState::finished;
  }));
  const SourceStatus st = tiny->status();
  EXPECT_GT(st.packets_missed_by_consumer, 0u);
  EXPECT_EQ(st.packet_bytes_missed_by_consumer, bytes.size()) << "every read was larger than the ring";
  RawPackets none;
  EXPECT_EQ(tiny->drain_packets(none), 0u);
  ::unlink(path.c_str());
}

TEST(Source, PacketOptionsAreChecked) {
  std::string error;
  EXPECT_FALSE(Source::open("udp://127.0.0.1:0?packets=on", &error));
  EXPECT_NE(error.find("packets must be 0 or 1, got 'on'"), std::string::npos) << error;
  EXPECT_FALSE(Source::open("udp://127.0.0.1:0?packets=1&packet_buffer=12", &error));
  EXPECT_NE(error.find("packet_buffer must be a number of bytes, 64 to 1073741824"), std::string::npos) << error;
  auto off = Source::open("udp://127.0.0.1:0?protocol=microcap", &error);
  ASSERT_TRUE(off) << error;
  EXPECT_FALSE(off->keeps_packets());
  RawPackets none;
  EXPECT_EQ(off->drain_packets(none), 0u);
}

}  // namespace
}  // namespace microcap
