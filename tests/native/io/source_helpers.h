// SPDX-License-Identifier: GPL-3.0-or-later
// What the Source tests share: draining until enough arrived, a MicroCap frame, a UDP sender
// on 127.0.0.1, and polling until something holds.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <chrono>
#include <thread>
#include <vector>

#include "microcap/io/source.h"
#include "microcap/protocols/microcap.h"

namespace microcap::source_testing {

using namespace std::chrono_literals;

// Drains until `count` samples arrived or 5 s passed.
inline std::vector<SensorSample> drain_until(Source& source, std::size_t count) {
  std::vector<SensorSample> all, chunk(1024);
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  while (all.size() < count && std::chrono::steady_clock::now() < deadline) {
    const std::size_t n = source.drain(chunk);
    all.insert(all.end(), chunk.begin(), chunk.begin() + std::ptrdiff_t(n));
    if (n == 0) std::this_thread::sleep_for(1ms);
  }
  return all;
}

inline std::vector<std::uint8_t> frame(std::uint16_t counter, std::uint8_t sensors) {
  std::vector<mcframe::Record> records(sensors);
  for (std::uint8_t i = 0; i < sensors; ++i) {
    records[i].sensor_id = i;
    records[i].orientation = from_axis_angle(Vec3(0, 0, 1), 0.001f * counter + 0.1f * i);
  }
  return mcframe::encode_frame(counter, counter * 1000u, records);
}

class UdpSender {
 public:
  explicit UdpSender(int port) : fd_(::socket(AF_INET, SOCK_DGRAM, 0)) {
    to_.sin_family = AF_INET;
    to_.sin_port = htons(std::uint16_t(port));
    ::inet_pton(AF_INET, "127.0.0.1", &to_.sin_addr);
  }
  ~UdpSender() { ::close(fd_); }
  void send(const std::vector<std::uint8_t>& bytes) {
    ASSERT_EQ(::sendto(fd_, bytes.data(), bytes.size(), 0, reinterpret_cast<sockaddr*>(&to_),
                       sizeof to_),
              ssize_t(bytes.size()));
  }
  // The next datagram sent back to this sender, empty after `timeout`.
  std::vector<std::uint8_t> receive(std::chrono::milliseconds timeout) {
    timeval wait{timeout.count() / 1000, (timeout.count() % 1000) * 1000};
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &wait, sizeof wait);
    std::vector<std::uint8_t> out(2048);
    const ssize_t n = ::recv(fd_, out.data(), out.size(), 0);
    out.resize(n > 0 ? std::size_t(n) : 0);
    return out;
  }

 private:
  int fd_;
  sockaddr_in to_{};
};

// Polls until `done()` holds or `timeout` passes; whether it held.
template <typename Done>
bool eventually(Done done, std::chrono::milliseconds timeout = 10s) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!done()) {
    if (std::chrono::steady_clock::now() > deadline) return done();
    std::this_thread::sleep_for(2ms);
  }
  return true;
}

}  // namespace microcap::source_testing
