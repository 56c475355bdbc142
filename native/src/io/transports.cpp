// SPDX-License-Identifier: GPL-3.0-or-later
// The transports behind source URLs: UDP sockets, serial lines (termios), files; USB and HID
// are usb_hid.cpp's.
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <charconv>
#include <cstring>
#include <map>
#include <vector>

#include "io/usb_hid.h"
#include "microcap/io/transport.h"

namespace microcap {
namespace {

std::string errno_text() { return std::strerror(errno); }

bool parse_int(std::string_view text, int& out) {
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), out);
  return ec == std::errc() && end == text.data() + text.size();
}

// Waits for `fd` to be readable: 1 ready, 0 timeout, -1 error (errno set).
int wait_readable(int fd, int timeout_ms) {
  pollfd p{fd, POLLIN, 0};
  for (;;) {
    const int r = ::poll(&p, 1, timeout_ms);
    if (r < 0 && errno == EINTR) continue;
    if (r > 0 && (p.revents & (POLLERR | POLLNVAL))) {
      errno = EIO;
      return -1;
    }
    return r;
  }
}

class UdpTransport final : public Transport {
 public:
  ~UdpTransport() override {
    if (fd_ >= 0) ::close(fd_);
  }
  bool open(const SourceUrl& url, std::string* why) {
    fd_ = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) return fail(why, "socket: " + errno_text());
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(std::uint16_t(url.port));
    if (::inet_pton(AF_INET, url.host.c_str(), &addr.sin_addr) != 1) {
      return fail(why, url.text + ": '" + url.host + "' is not an IPv4 address");
    }
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
      return fail(why, url.text + ": cannot listen on " + url.host + ":" +
                           std::to_string(url.port) + ": " + errno_text());
    }
    // A large receive buffer rides out the moments the reader thread is not scheduled.
    const int size = 4 << 20;
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &size, sizeof size);
    sockaddr_in bound{};
    socklen_t len = sizeof bound;
    ::getsockname(fd_, reinterpret_cast<sockaddr*>(&bound), &len);
    port_ = ntohs(bound.sin_port);
    return true;
  }
  Read read(std::span<std::uint8_t> buffer, int timeout_ms, std::string* why) override {
    const int ready = wait_readable(fd_, timeout_ms);
    if (ready == 0) return {Status::timeout};
    if (ready < 0) return error(why);
    sockaddr_in from{};
    socklen_t from_len = sizeof from;
    const ssize_t n = ::recvfrom(fd_, buffer.data(), buffer.size(), 0,
                                 reinterpret_cast<sockaddr*>(&from), &from_len);
    if (n < 0) return errno == EAGAIN || errno == EINTR ? Read{Status::timeout} : error(why);
    const std::uint64_t peer = (std::uint64_t(from.sin_addr.s_addr) << 16) | from.sin_port;
    const auto [it, added] = origins_.emplace(peer, std::uint32_t(origins_.size()));
    if (added) senders_.push_back(from);
    origin_ = it->second;
    return {Status::data, std::size_t(n)};
  }
  bool datagrams() const override { return true; }
  bool send_to(std::uint32_t origin, std::span<const std::uint8_t> bytes) override {
    if (origin >= senders_.size()) return false;
    // MSG_DONTWAIT: a full send buffer costs this datagram, never the reader's time.
    return ::sendto(fd_, bytes.data(), bytes.size(), MSG_DONTWAIT,
                    reinterpret_cast<const sockaddr*>(&senders_[origin]),
                    sizeof(sockaddr_in)) == ssize_t(bytes.size());
  }
  int local_port() const override { return port_; }
  std::uint32_t origin() const override { return origin_; }

 private:
  static bool fail(std::string* why, std::string message) {
    if (why) *why = std::move(message);
    return false;
  }
  static Read error(std::string* why) {
    if (why) *why = "receive failed: " + errno_text();
    return {Status::error};
  }
  int fd_ = -1;
  int port_ = 0;
  std::map<std::uint64_t, std::uint32_t> origins_;  // sender address and port -> origin
  std::vector<sockaddr_in> senders_;                // origin -> sender address and port
  std::uint32_t origin_ = 0;
};

speed_t baud_constant(int baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 921600: return B921600;
    case 1000000: return B1000000;
    case 2000000: return B2000000;
    case 3000000: return B3000000;
    case 4000000: return B4000000;
    default: return 0;
  }
}

// A serial device in raw mode. A device that disappears (USB unplugged) reads as an error, and
// reopen() tries the same path again.
class SerialTransport final : public Transport {
 public:
  // `wake` is written after every open: the decoder's wake command (Decoder::wake_command()).
  SerialTransport(std::string path, speed_t speed, std::vector<std::uint8_t> wake)
      : path_(std::move(path)), speed_(speed), wake_(std::move(wake)) {}
  ~SerialTransport() override { close_fd(); }
  bool open(std::string* why) {
    close_fd();
    fd_ = ::open(path_.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
    if (fd_ < 0) {
      if (why) *why = path_ + ": " + errno_text();
      return false;
    }
    termios t{};
    if (::tcgetattr(fd_, &t) == 0) {
      ::cfmakeraw(&t);
      ::cfsetispeed(&t, speed_);
      ::cfsetospeed(&t, speed_);
      t.c_cflag |= CLOCAL | CREAD;
      t.c_cc[VMIN] = 0;
      t.c_cc[VTIME] = 0;
      ::tcsetattr(fd_, TCSANOW, &t);
    }  // not a tty (a FIFO, say): read it as it is
    if (!wake_.empty() && ::write(fd_, wake_.data(), wake_.size()) != ssize_t(wake_.size())) {
      if (why) *why = path_ + ": cannot send the measurement command: " + errno_text();
      close_fd();
      return false;
    }
    return true;
  }
  Read read(std::span<std::uint8_t> buffer, int timeout_ms, std::string* why) override {
    if (fd_ < 0) {
      if (why) *why = path_ + ": not open";
      return {Status::error};
    }
    const int ready = wait_readable(fd_, timeout_ms);
    if (ready == 0) return {Status::timeout};
    const ssize_t n = ready < 0 ? -1 : ::read(fd_, buffer.data(), buffer.size());
    if (n > 0) return {Status::data, std::size_t(n)};
    if (n < 0 && (errno == EAGAIN || errno == EINTR)) return {Status::timeout};
    // Readable with nothing to read, or an error: the device went away.
    if (why) *why = path_ + ": " + (n == 0 ? std::string("device closed") : errno_text());
    close_fd();
    return {Status::error};
  }
  bool can_reopen() const override { return true; }
  bool reopen(std::string* why) override { return open(why); }

 private:
  void close_fd() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }
  std::string path_;
  speed_t speed_;
  std::vector<std::uint8_t> wake_;
  int fd_ = -1;
};

// A capture file, read as fast as the decoder takes it.
class FileTransport final : public Transport {
 public:
  ~FileTransport() override {
    if (fd_ >= 0) ::close(fd_);
  }
  bool open(const std::string& path, std::string* why) {
    fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK);
    if (fd_ < 0) {
      if (why) *why = path + ": " + errno_text();
      return false;
    }
    struct stat st {};
    if (::fstat(fd_, &st) != 0 || !S_ISREG(st.st_mode)) {
      // A read on a FIFO or a device would block past close(); those are serial:// sources.
      if (why) *why = path + ": not a regular file (for a FIFO or a device use serial://" + path + ")";
      return false;
    }
    return true;
  }
  bool paced_by_consumer() const override { return true; }
  Read read(std::span<std::uint8_t> buffer, int, std::string* why) override {
    const ssize_t n = ::read(fd_, buffer.data(), buffer.size());
    if (n > 0) return {Status::data, std::size_t(n)};
    if (n == 0) return {Status::end};
    if (why) *why = "read failed: " + errno_text();
    return {Status::error};
  }

 private:
  int fd_ = -1;
};

}  // namespace

std::unique_ptr<Transport> open_transport(const SourceUrl& url,
                                          std::span<const std::uint8_t> wake_command,
                                          std::string* error) {
  if (url.scheme == "udp") {
    auto t = std::make_unique<UdpTransport>();
    if (!t->open(url, error)) return nullptr;
    return t;
  }
  if (url.scheme == "usb") return open_usb_transport(url, wake_command, error);
  if (url.scheme == "hid") return open_hid_transport(url, error);
  if (url.scheme == "serial") {
    int baud = 115200;
    if (const auto it = url.options.find("baud"); it != url.options.end()) {
      if (!parse_int(it->second, baud) || baud_constant(baud) == 0) {
        if (error) *error = url.text + ": unsupported baud rate '" + it->second + "'";
        return nullptr;
      }
    }
    // Some devices stream only once told to (an Xsens in measurement mode): send the decoder's
    // wake command unless ?measure=0.
    std::vector<std::uint8_t> wake;
    const auto measure = url.options.find("measure");
    if (measure == url.options.end() || measure->second != "0") {
      wake.assign(wake_command.begin(), wake_command.end());
    }
    auto t = std::make_unique<SerialTransport>(url.path, baud_constant(baud), std::move(wake));
    if (!t->open(error)) return nullptr;
    return t;
  }
  auto t = std::make_unique<FileTransport>();
  if (!t->open(url.path, error)) return nullptr;
  return t;
}

}  // namespace microcap
