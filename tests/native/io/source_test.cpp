// SPDX-License-Identifier: GPL-3.0-or-later
// Sources over real transports: UDP on 127.0.0.1, a serial line on a pseudo-terminal, a file.
#include "microcap/io/source.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <bit>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <thread>

#include "microcap/protocols/microcap.h"
#include "source_helpers.h"
#include "test_support.h"

namespace microcap {
namespace {

using namespace std::chrono_literals;
using namespace source_testing;

// The master side of a new pseudo-terminal (-1 on failure); ptsname() names the serial side.
int open_pseudo_terminal() {
  const int master = ::posix_openpt(O_RDWR | O_NOCTTY);
  if (master < 0 || ::grantpt(master) != 0 || ::unlockpt(master) != 0) return -1;
  return master;
}


TEST(SourceUrl, ParsesAndExplains) {
  std::string error;
  auto url = parse_source_url("udp://127.0.0.1:6969?protocol=slimevr&buffer=64", &error);
  ASSERT_TRUE(url) << error;
  EXPECT_EQ(url->host, "127.0.0.1");
  EXPECT_EQ(url->port, 6969);
  EXPECT_EQ(url->options.at("protocol"), "slimevr");
  url = parse_source_url("udp://:7000", &error);
  ASSERT_TRUE(url);
  EXPECT_EQ(url->host, "127.0.0.1") << "listeners bind loopback unless told otherwise";
  url = parse_source_url("serial:///dev/ttyUSB0?baud=921600", &error);
  ASSERT_TRUE(url);
  EXPECT_EQ(url->path, "/dev/ttyUSB0");
  EXPECT_FALSE(parse_source_url("udp://127.0.0.1:99999", &error));
  EXPECT_NE(error.find("port '99999' is not a number 0..65535"), std::string::npos) << error;
  EXPECT_FALSE(parse_source_url("/dev/ttyUSB0", &error));
  EXPECT_NE(error.find("expected SCHEME://"), std::string::npos);
  EXPECT_FALSE(parse_source_url("ftp://x", &error));
  EXPECT_NE(error.find("unsupported scheme 'ftp'"), std::string::npos);
  EXPECT_FALSE(parse_source_url("udp://127.0.0.1:1?protocol", &error));
  EXPECT_NE(error.find("option 'protocol' is not KEY=VALUE"), std::string::npos);
}

TEST(Source, OpenErrorsNameTheProblem) {
  std::string error;
  EXPECT_FALSE(Source::open("file:///nonexistent/capture.bin?protocol=xbus", &error));
  EXPECT_NE(error.find("/nonexistent/capture.bin: No such file or directory"), std::string::npos)
      << error;
  EXPECT_FALSE(Source::open("udp://127.0.0.1:0?protocol=nope", &error));
  EXPECT_NE(error.find("unknown protocol 'nope'"), std::string::npos) << error;
  EXPECT_FALSE(Source::open("serial:///dev/ttyUSB0?baud=12345", &error));
  EXPECT_NE(error.find("unsupported baud rate '12345'"), std::string::npos) << error;
  EXPECT_FALSE(Source::open("udp://10.1.2.3:0", &error)) << "not an address of this machine";
}

TEST(Source, UdpStreamsInOrderAndCountsGaps) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap", &error);
  ASSERT_TRUE(source) << error;
  ASSERT_GT(source->local_port(), 0);
  UdpSender sender(source->local_port());
  // 200 frames of 3 sensors; frames 50..54 are "lost", 60 is sent twice, 70 arrives after 71.
  for (std::uint16_t c = 0; c < 200; ++c) {
    if (c >= 50 && c < 55) continue;
    if (c == 70) continue;
    sender.send(frame(c, 3));
    if (c == 60) sender.send(frame(c, 3));
    if (c == 71) sender.send(frame(70, 3));
    if (c % 20 == 0) std::this_thread::sleep_for(1ms);  // stay within the socket's buffer
  }
  const auto samples = drain_until(*source, (200 - 6) * 3);
  ASSERT_EQ(samples.size(), std::size_t(200 - 6) * 3);
  std::map<std::uint32_t, std::uint64_t> last;
  for (const SensorSample& s : samples) {
    if (last.count(s.sensor_id)) EXPECT_GT(s.counter, last[s.sensor_id]) << "in order per sensor";
    last[s.sensor_id] = s.counter;
    EXPECT_GT(s.arrival_ns, 0);
  }
  const SourceStatus st = source->status();
  EXPECT_EQ(st.state, SourceState::streaming);
  ASSERT_EQ(st.sensors.size(), 3u);
  for (const SensorStats& s : st.sensors) {
    EXPECT_EQ(s.samples, 194u);
    EXPECT_EQ(s.missing, 6u) << "50..54 and 70 (which came too late to deliver)";
    EXPECT_EQ(s.duplicates, 1u);
    EXPECT_EQ(s.late, 1u);
  }
  std::vector<SensorSample> latest(8);
  ASSERT_EQ(source->latest(latest), 3u);
  EXPECT_EQ(latest[0].counter, 199u);
  EXPECT_EQ(latest[2].sensor_id, 2u);
  source->close();
  EXPECT_EQ(source->status().state, SourceState::closed);
}

TEST(Source, AnswersASlimeVrTrackersHandshakeThenStreams) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=slimevr", &error);
  ASSERT_TRUE(source) << error;
  const int fd = ::socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(std::uint16_t(source->local_port()));
  ::inet_pton(AF_INET, "127.0.0.1", &to.sin_addr);
  auto be = [](std::vector<std::uint8_t>& out, std::uint64_t v, int bytes) {
    for (int i = bytes - 1; i >= 0; --i) out.push_back(std::uint8_t(v >> (8 * i)));
  };
  // Handshake: type 3, packet number, board, imu, mcu, 3 reserved, protocol version, firmware, MAC.
  std::vector<std::uint8_t> hello;
  be(hello, 3, 4);
  be(hello, 1, 8);
  for (int i = 0; i < 7; ++i) be(hello, 0, 4);
  hello.push_back(4);
  for (char c : std::string("test")) hello.push_back(std::uint8_t(c));
  for (int i = 0; i < 6; ++i) hello.push_back(std::uint8_t(0x10 + i));
  ASSERT_EQ(::sendto(fd, hello.data(), hello.size(), 0, reinterpret_cast<sockaddr*>(&to), sizeof to),
            ssize_t(hello.size()));
  timeval wait{2, 0};
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &wait, sizeof wait);
  std::uint8_t reply[64];
  const ssize_t n = ::recv(fd, reply, sizeof reply, 0);
  ASSERT_GT(n, 1) << "the source must answer the handshake";
  EXPECT_EQ(reply[0], 3);
  EXPECT_EQ(std::string(reinterpret_cast<char*>(reply + 1), std::size_t(n - 1)), "Hey OVR =D 5");
  // Rotation data from sensor 1: type 17, number, sensor id, data type, x y z w floats, accuracy.
  std::vector<std::uint8_t> rotation;
  be(rotation, 17, 4);
  be(rotation, 2, 8);
  rotation.push_back(1);
  rotation.push_back(1);
  for (float c : {0.0f, 0.0f, 0.0f, 1.0f}) be(rotation, std::bit_cast<std::uint32_t>(c), 4);
  rotation.push_back(3);
  ::sendto(fd, rotation.data(), rotation.size(), 0, reinterpret_cast<sockaddr*>(&to), sizeof to);
  const auto samples = drain_until(*source, 1);
  ASSERT_EQ(samples.size(), 1u);
  EXPECT_EQ(samples[0].sensor_id, 1u);
  EXPECT_EQ(samples[0].orientation, Quat(1, 0, 0, 0));
  ::close(fd);
}

TEST(Source, KeepsEachSlimeVrTrackerAliveOnItsOwn) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=slimevr", &error);
  ASSERT_TRUE(source) << error;
  // Two trackers: handshakes (type 3, number 0, then a body of 7 zero ints, firmware "t<n>").
  UdpSender first(source->local_port()), second(source->local_port());
  const auto hello = [](char name) {
    std::vector<std::uint8_t> h(12 + 28 + 3, 0);
    h[3] = 3;
    h[40] = 2;
    h[41] = 't';
    h[42] = std::uint8_t(name);
    return h;
  };
  first.send(hello('1'));
  second.send(hello('2'));
  for (UdpSender* tracker : {&first, &second}) {
    const std::vector<std::uint8_t> reply = tracker->receive(2s);
    ASSERT_EQ(reply.size(), 13u);
    EXPECT_EQ(reply[0], 3);
  }
  // Whatever else happens, each gets a heartbeat (type 1) and a ping (type 10) within 500 ms,
  // the ping echoed back as a tracker does.
  for (int round = 0; round < 3; ++round) {
    for (UdpSender* tracker : {&first, &second}) {
      const auto started = std::chrono::steady_clock::now();
      std::vector<std::uint8_t> beat, ping;
      while ((beat.empty() || ping.empty()) && std::chrono::steady_clock::now() - started < 1s) {
        std::vector<std::uint8_t> got = tracker->receive(1s);
        if (got.size() == 12 && got[3] == 1) beat = got;
        if (got.size() == 16 && got[3] == 10) ping = got;
      }
      ASSERT_FALSE(beat.empty()) << "round " << round;
      ASSERT_FALSE(ping.empty()) << "round " << round;
      EXPECT_LT(std::chrono::steady_clock::now() - started, 600ms);
      tracker->send(ping);
    }
  }
  SourceStatus st;
  const auto deadline = std::chrono::steady_clock::now() + 2s;
  do {
    std::this_thread::sleep_for(20ms);
    st = source->status();
  } while ((st.peers.size() < 2 || st.peers[1].ping_ms < 0) && std::chrono::steady_clock::now() < deadline);
  ASSERT_EQ(st.peers.size(), 2u);
  EXPECT_EQ(st.peers[0].firmware, "t1");
  EXPECT_EQ(st.peers[1].firmware, "t2");
  for (const PeerStatus& p : st.peers) {
    EXPECT_TRUE(p.connected);
    EXPECT_EQ(p.connects, 1u);
    EXPECT_GE(p.ping_ms, 0.0);
    EXPECT_GE(p.messages_sent, 7u);
  }
  EXPECT_NE(st.peers[0].origin, st.peers[1].origin);
}

TEST(Source, KeepLateDeliversReorderedSamplesWithTheirPlace) {
  std::string error;
  SourceOptions options;
  options.keep_late = true;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap", options, &error);
  ASSERT_TRUE(source) << error;
  UdpSender sender(source->local_port());
  // As above: 50..54 lost, 60 twice, 70 after 71, and 70 once more after 72 (a late duplicate).
  for (std::uint16_t c = 0; c < 200; ++c) {
    if ((c >= 50 && c < 55) || c == 70) continue;
    sender.send(frame(c, 1));
    if (c == 60) sender.send(frame(c, 1));
    if (c == 71) sender.send(frame(70, 1));
    if (c == 72) sender.send(frame(70, 1));
    if (c % 20 == 0) std::this_thread::sleep_for(1ms);
  }
  const auto samples = drain_until(*source, 200 - 5);
  ASSERT_EQ(samples.size(), 200u - 5u);
  for (std::size_t i = 0; i < samples.size(); ++i) {
    EXPECT_EQ(samples[i].sequence, std::int64_t(samples[i].counter)) << "the counter's place";
    if (samples[i].counter == 70) EXPECT_EQ(samples[i - 1].counter, 71u) << "delivered as it came";
  }
  const SensorStats s = source->status().sensors.at(0);
  EXPECT_EQ(s.samples, 195u);
  EXPECT_EQ(s.missing, 5u) << "70 came late, not never";
  EXPECT_EQ(s.duplicates, 2u) << "60 again, and 70 again";
  EXPECT_EQ(s.late, 1u);
  std::vector<SensorSample> latest(1);
  ASSERT_EQ(source->latest(latest), 1u);
  EXPECT_EQ(latest[0].counter, 199u) << "latest never goes back";
}

TEST(Source, WaitBlocksUntilSomethingComes) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap", &error);
  ASSERT_TRUE(source) << error;
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_FALSE(source->wait(150)) << "nothing sent";
  EXPECT_GE(std::chrono::steady_clock::now() - t0, 140ms);
  std::thread later([port = source->local_port()] {
    std::this_thread::sleep_for(50ms);
    UdpSender(port).send(frame(0, 1));
  });
  const auto t1 = std::chrono::steady_clock::now();
  EXPECT_TRUE(source->wait(5000));
  EXPECT_LT(std::chrono::steady_clock::now() - t1, 4000ms) << "woken by the datagram, not the timeout";
  later.join();
  EXPECT_EQ(drain_until(*source, 1).size(), 1u);
  std::thread closer([&] {
    std::this_thread::sleep_for(50ms);
    source->close();
  });
  EXPECT_TRUE(source->wait(5000)) << "closing wakes a waiter";
  closer.join();
}

TEST(Source, FollowsACounterThatStartsAgain) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap", &error);
  ASSERT_TRUE(source) << error;
  UdpSender sender(source->local_port());
  auto burst = [&](std::uint16_t first, int n) {
    for (int k = 0; k < n; ++k) {
      sender.send(frame(std::uint16_t(first + k), 1));
      if (k % 20 == 0) std::this_thread::sleep_for(1ms);
    }
  };
  // The board reboots after a pause: the first sample after it is followed at once.
  burst(1000, 100);
  std::this_thread::sleep_for(1100ms);
  burst(0, 100);
  EXPECT_EQ(drain_until(*source, 200).size(), 200u);
  SensorStats st = source->status().sensors.at(0);
  EXPECT_EQ(st.restarts, 1u);
  EXPECT_EQ(st.late, 0u);
  EXPECT_EQ(st.missing, 0u) << "a restart is not a gap";
  // It reboots at once: a run of "late" samples means a restart; that run is lost, no more.
  burst(5000, 50);
  burst(10, 100);
  EXPECT_EQ(drain_until(*source, 50 + 93).size(), 50u + 93u);
  st = source->status().sensors.at(0);
  EXPECT_EQ(st.restarts, 2u);
  EXPECT_EQ(st.late, 7u);
}

TEST(Source, ACounterThatNeverMovesIsNotACounter) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap", &error);
  ASSERT_TRUE(source) << error;
  UdpSender sender(source->local_port());
  for (int k = 0; k < 100; ++k) sender.send(frame(0, 1));  // firmware that leaves it at 0
  EXPECT_EQ(drain_until(*source, 92).size(), 92u) << "all but the first 8, which looked doubled";
  EXPECT_EQ(source->status().sensors.at(0).duplicates, 8u);
}

TEST(Source, SendersToOnePortAreToldApart) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap", &error);
  ASSERT_TRUE(source) << error;
  UdpSender a(source->local_port()), b(source->local_port());
  for (std::uint16_t c = 0; c < 50; ++c) {
    a.send(frame(c, 2));
    b.send(frame(std::uint16_t(c + 300), 2));
  }
  EXPECT_EQ(drain_until(*source, 200).size(), 200u);
  const SourceStatus st = source->status();
  ASSERT_EQ(st.sensors.size(), 4u);
  EXPECT_EQ(st.sensors[0].sensor_id, 0u);
  EXPECT_EQ(st.sensors[2].sensor_id, 256u) << "the second sender's sensor 0";
  for (const SensorStats& s : st.sensors) {
    EXPECT_EQ(s.samples, 50u);
    EXPECT_EQ(s.late, 0u);
  }
}

TEST(Source, MisspeltOptionsAndFifosAreRefused) {
  std::string error;
  EXPECT_FALSE(Source::open("udp://127.0.0.1:0?protocl=xbus", &error));
  EXPECT_NE(error.find("unknown option 'protocl' (udp sources take: protocol buffer)"),
            std::string::npos) << error;
  const std::string fifo = ::testing::TempDir() + "/microcap-fifo";
  ::unlink(fifo.c_str());
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  EXPECT_FALSE(Source::open("file://" + fifo + "?protocol=xbus", &error));
  EXPECT_NE(error.find("not a regular file (for a FIFO or a device use serial://"),
            std::string::npos) << error;
  ::unlink(fifo.c_str());
}

TEST(Source, AFileWaitsForItsConsumer) {
  const std::string path = ::testing::TempDir() + "/microcap-capture.bin";
  {
    std::ofstream out(path, std::ios::binary);
    for (std::uint16_t c = 0; c < 2000; ++c) {
      const auto f = frame(c, 4);
      out.write(reinterpret_cast<const char*>(f.data()), std::streamsize(f.size()));
    }
  }
  std::string error;
  auto source = Source::open("file://" + path + "?protocol=microcap&buffer=64", &error);
  ASSERT_TRUE(source) << error;
  EXPECT_EQ(drain_until(*source, 8000).size(), 8000u) << "nothing dropped for a slow reader";
  EXPECT_EQ(source->status().missed_by_consumer, 0u);
}

TEST(Source, ReplayAtTheRecordedPace) {
  // 101 frames 10 ms apart by the device's clock: at least one second to replay.
  const std::string path = ::testing::TempDir() + "/microcap-paced.bin";
  {
    std::ofstream out(path, std::ios::binary);
    for (std::uint16_t c = 0; c <= 100; ++c) {
      std::vector<mcframe::Record> r(1);
      const auto f = mcframe::encode_frame(c, 10000u * c, r);
      out.write(reinterpret_cast<const char*>(f.data()), std::streamsize(f.size()));
    }
  }
  std::string error;
  EXPECT_FALSE(Source::open("file://" + path + "?pace=slow", &error));
  EXPECT_NE(error.find("pace must be 'recorded' or 'fast'"), std::string::npos) << error;
  const auto start = std::chrono::steady_clock::now();
  auto source = Source::open("file://" + path + "?protocol=microcap&pace=recorded", &error);
  ASSERT_TRUE(source) << error;
  const auto samples = drain_until(*source, 101);
  ASSERT_EQ(samples.size(), 101u);
  EXPECT_GE(std::chrono::steady_clock::now() - start, 950ms) << "not faster than recorded";
  EXPECT_GE(samples.back().arrival_ns - samples.front().arrival_ns, 950'000'000);
}

TEST(Source, ASlowConsumerNeverStallsTheReader) {
  std::string error;
  auto source = Source::open("udp://127.0.0.1:0?protocol=microcap&buffer=64", &error);
  ASSERT_TRUE(source) << error;
  UdpSender sender(source->local_port());
  for (std::uint16_t c = 0; c < 500; ++c) {
    sender.send(frame(c, 1));
    if (c % 50 == 0) std::this_thread::sleep_for(1ms);
  }
  // Nobody drains; the reader keeps going and the live snapshot keeps up.
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  std::vector<SensorSample> latest(1);
  while (std::chrono::steady_clock::now() < deadline &&
         !(source->latest(latest) == 1 && latest[0].counter == 499)) {
    std::this_thread::sleep_for(1ms);
  }
  EXPECT_EQ(latest[0].counter, 499u);
  const SourceStatus st = source->status();
  EXPECT_EQ(st.sensors.at(0).samples, 500u);
  EXPECT_EQ(st.missed_by_consumer, 500u - 64u) << "what the ring could not hold is counted";
  EXPECT_EQ(drain_until(*source, 64).size(), 64u);
}

TEST(Source, SerialOverAPseudoTerminal) {
  const int master = open_pseudo_terminal();
  ASSERT_GE(master, 0);
  const std::string slave = ::ptsname(master);
  std::string error;
  auto source = Source::open("serial://" + slave + "?protocol=microcap&baud=921600", &error);
  ASSERT_TRUE(source) << error;
  std::vector<std::uint8_t> stream;
  for (std::uint16_t c = 0; c < 100; ++c) {
    const auto f = frame(c, 2);
    stream.insert(stream.end(), f.begin(), f.end());
  }
  // Written in odd-sized pieces, as a UART delivers them.
  for (std::size_t pos = 0; pos < stream.size(); pos += 37) {
    const std::size_t n = std::min<std::size_t>(37, stream.size() - pos);
    ASSERT_EQ(::write(master, stream.data() + pos, n), ssize_t(n));
  }
  EXPECT_EQ(drain_until(*source, 200).size(), 200u);
  const SourceStatus st = source->status();
  EXPECT_EQ(st.decode.frames, 100u);
  EXPECT_EQ(st.sensors.at(0).missing, 0u);
  // The device goes away: the source says so and waits for it.
  ::close(master);
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  while (source->status().state != SourceState::reconnecting &&
         std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(5ms);
  }
  EXPECT_EQ(source->status().state, SourceState::reconnecting);
  EXPECT_NE(source->status().message.find("device gone"), std::string::npos)
      << source->status().message;
}

TEST(Source, PutsAnXsensOnASerialLineIntoMeasurementMode) {
  const int master = open_pseudo_terminal();
  ASSERT_GE(master, 0);
  const std::string slave = ::ptsname(master);
  std::string error;
  auto source = Source::open("serial://" + slave + "?protocol=xbus&baud=115200", &error);
  ASSERT_TRUE(source) << error;
  std::uint8_t sent[16] = {};
  ssize_t n = 0;
  for (int tries = 0; tries < 100 && n < 5; ++tries) {
    const ssize_t r = ::read(master, sent + n, sizeof sent - std::size_t(n));
    if (r > 0) n += r;
    else std::this_thread::sleep_for(10ms);
  }
  ASSERT_EQ(n, 5);
  EXPECT_EQ(std::vector<std::uint8_t>(sent, sent + 5),
            (std::vector<std::uint8_t>{0xFA, 0xFF, 0x10, 0x00, 0xF1})) << "GoToMeasurement";
  source.reset();
  auto quiet = Source::open("serial://" + slave + "?protocol=xbus&measure=0", &error);
  ASSERT_TRUE(quiet) << error;
  ::close(master);
}

TEST(Source, FileReplayOfARealCapture) {
  const std::string capture =
      std::string(MICROCAP_SOURCE_DIR) + "/../shared/data/xsens_xbus/testdata5/output.bin";
  if (!std::filesystem::exists(capture)) {
    GTEST_SKIP() << "real Xsens capture not present: " << capture;
  }
  std::string error;
  auto source = Source::open("file://" + capture + "?protocol=xbus", &error);
  ASSERT_TRUE(source) << error;
  EXPECT_EQ(drain_until(*source, 92).size(), 92u);
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  while (source->status().state == SourceState::streaming &&
         std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(1ms);
  }
  const SourceStatus st = source->status();
  EXPECT_EQ(st.state, SourceState::finished);
  EXPECT_EQ(st.decode.frames, 100u);
  ASSERT_EQ(st.sensors.size(), 1u);
  EXPECT_EQ(st.sensors[0].missing, 0u)
      << "the 8 messages without an orientation carry counters too: they are not gaps";
}

double process_cpu_seconds() {
  timespec t{};
  ::clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

// Points `link` at `target` in one step, as udev does: a new symlink renamed over the old one.
void point_link(const std::string& link, const std::string& target) {
  const std::string fresh = link + ".new";
  ::unlink(fresh.c_str());
  ASSERT_EQ(::symlink(target.c_str(), fresh.c_str()), 0) << std::strerror(errno);
  ASSERT_EQ(::rename(fresh.c_str(), link.c_str()), 0) << std::strerror(errno);
}

// Frames first..first+count-1 of `sensors` sensors, written in odd-sized pieces as a UART does.
void write_frames(int master, std::uint16_t first, int count, std::uint8_t sensors) {
  std::vector<std::uint8_t> stream;
  for (int k = 0; k < count; ++k) {
    const auto f = frame(std::uint16_t(first + k), sensors);
    stream.insert(stream.end(), f.begin(), f.end());
  }
  for (std::size_t pos = 0; pos < stream.size(); pos += 37) {
    const std::size_t n = std::min<std::size_t>(37, stream.size() - pos);
    ASSERT_EQ(::write(master, stream.data() + pos, n), ssize_t(n));
  }
}

// A USB-serial adapter is opened through its udev link (/dev/serial/by-id/...). Unplugged, its
// tty and the link go away; plugged back, it may come back as another /dev/ttyUSBn, and udev
// points the link at that. Here the link points at a pseudo-terminal's serial side.
TEST(Source, ASerialDeviceComesBackUnderItsUdevLink) {
  char dir_template[] = "/tmp/microcap-by-id-XXXXXX";
  ASSERT_NE(::mkdtemp(dir_template), nullptr);
  const std::string dir = dir_template;
  const std::string link = dir + "/usb-FTDI_FT232R_USB_UART_A50285BI-if00-port0";
  int first = open_pseudo_terminal();
  ASSERT_GE(first, 0);
  const std::string first_tty = ::ptsname(first);
  ASSERT_NO_FATAL_FAILURE(point_link(link, first_tty));
  std::string error;
  auto source = Source::open("serial://" + link + "?protocol=microcap", &error);
  ASSERT_TRUE(source) << error;
  ASSERT_NO_FATAL_FAILURE(write_frames(first, 0, 100, 2));
  ASSERT_EQ(drain_until(*source, 200).size(), 200u);

  // Unplugged in the middle of a frame: the tty goes, and udev removes its link.
  const auto cut = frame(100, 2);
  const std::size_t fed = 100 * cut.size() + cut.size() / 2;
  ASSERT_EQ(::write(first, cut.data(), cut.size() / 2), ssize_t(cut.size() / 2));
  // Let the reader take them (the status's decoder figures may lag a read; checked below).
  eventually([&] { return source->status().decode.bytes == fed; }, 3s);
  // The tty it comes back as, another than the first (which the source still holds open).
  int second = open_pseudo_terminal();
  ASSERT_GE(second, 0);
  const std::string second_tty = ::ptsname(second);
  ASSERT_NE(second_tty, first_tty);
  ASSERT_EQ(::unlink(link.c_str()), 0);
  ::close(first);
  ASSERT_TRUE(eventually([&] { return source->status().state == SourceState::reconnecting; }));
  SourceStatus st = source->status();
  EXPECT_NE(st.message.find("device gone (" + link + ": "), std::string::npos) << st.message;
  EXPECT_NE(st.message.find("waiting for it to return"), std::string::npos) << st.message;
  EXPECT_EQ(st.decode.bytes, fed) << "the half frame was read before the device went";

  // While it is away the source retries now and then, without spinning a core.
  const double cpu_before = process_cpu_seconds();
  const auto wall_before = std::chrono::steady_clock::now();
  std::this_thread::sleep_for(2s);  // a window to measure, not an assertion about timing
  const double cpu = process_cpu_seconds() - cpu_before;
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_before).count();
  std::printf("[   INFO   ] reconnecting: %.2f ms of CPU in %.2f s away (%.3f%% of a core)\n",
              cpu * 1e3, wall, 100 * cpu / wall);
  EXPECT_LT(cpu, 0.1 * wall) << "a reconnect loop that spins would use about a whole core";
  EXPECT_EQ(source->status().state, SourceState::reconnecting) << "nothing at the link yet";

  // Plugged back: udev points the link at the new tty. The board was power-cycled with it, so
  // its frame counter starts again from 0.
  ASSERT_NO_FATAL_FAILURE(point_link(link, second_tty));
  ASSERT_TRUE(eventually([&] { return source->status().state == SourceState::streaming; }))
      << source->status().message;
  EXPECT_EQ(source->status().message, "device back");
  ASSERT_NO_FATAL_FAILURE(write_frames(second, 0, 100, 2));
  auto after = drain_until(*source, 200);
  ASSERT_EQ(after.size(), 200u) << "every frame after the restart is delivered";
  EXPECT_EQ(after.front().counter, 0u);
  EXPECT_EQ(after.back().counter, 99u);
  st = source->status();
  EXPECT_EQ(st.state, SourceState::streaming);
  EXPECT_EQ(st.decode.frames, 200u);
  EXPECT_GE(st.decode.drops(DropReason::bad_checksum), 1u)
      << "the half frame from before the unplugging, completed by the new device's bytes";
  ASSERT_EQ(st.sensors.size(), 2u);
  for (const SensorStats& s : st.sensors) {
    EXPECT_EQ(s.samples, 200u);
    EXPECT_EQ(s.restarts, 1u) << "sensor " << s.sensor_id << ": a reconnect restarts the counter";
    EXPECT_EQ(s.missing, 0u) << "sensor " << s.sensor_id << ": a restart is not a gap";
    EXPECT_EQ(s.late, 0u);
    EXPECT_EQ(s.duplicates, 0u);
  }

  // Only the cable this time: the board kept counting while it was away (frames 100..149 lost),
  // and it comes back under the link at once.
  int third = open_pseudo_terminal();
  ASSERT_GE(third, 0);
  const std::string third_tty = ::ptsname(third);
  ASSERT_EQ(::unlink(link.c_str()), 0);
  ::close(second);
  ASSERT_TRUE(eventually([&] { return source->status().state == SourceState::reconnecting; }));
  ASSERT_NO_FATAL_FAILURE(point_link(link, third_tty));
  ASSERT_TRUE(eventually([&] { return source->status().state == SourceState::streaming; }))
      << source->status().message;
  ASSERT_NO_FATAL_FAILURE(write_frames(third, 150, 50, 2));
  after = drain_until(*source, 100);
  ASSERT_EQ(after.size(), 100u);
  EXPECT_EQ(after.front().counter, 150u);
  st = source->status();
  ASSERT_EQ(st.sensors.size(), 2u);
  for (const SensorStats& s : st.sensors) {
    EXPECT_EQ(s.samples, 250u);
    EXPECT_EQ(s.missing, 50u) << "sensor " << s.sensor_id << ": 100..149 never arrived";
    EXPECT_EQ(s.restarts, 1u) << "sensor " << s.sensor_id << ": the counter went on";
  }
  source->close();
  EXPECT_EQ(source->status().state, SourceState::closed);
  ::close(third);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace microcap
