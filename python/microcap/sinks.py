# SPDX-License-Identifier: GPL-3.0-or-later
"""Where the simulator's bytes go: a UDP socket (for slimevr a tracker's connection), a file, or a
pseudo-terminal standing in for a serial line."""
from __future__ import annotations

import fcntl
import os
import socket
import struct
import termios
import time
import tty
from typing import Tuple

from .slimevr_tracker import SlimeVrTracker


def udp_address(sink: str) -> Tuple[str, int]:
    host, _, port = sink[len("udp://"):].rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 < number < 65536:
        raise ValueError(f"sink '{sink}': expected udp://HOST:PORT with a port 1..65535")
    return host or "127.0.0.1", number


def open_sink(sink: str, protocol: str, seed: int, sensor_count: int, progress,
              handshake_timeout_s: float):
    """(send, close, report) for the sink: report() is what the sink adds to run()'s summary.
    slimevr over UDP is a tracker's connection, as its firmware keeps it (slimevr_tracker.py)."""
    if sink.startswith("udp://"):
        address = udp_address(sink)
        if protocol != "slimevr":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            return (lambda b: s.sendto(b, address)), s.close, dict
        # Sensor ids are 0, 1, ... in the order of the sensors, as the simulator numbers them.
        mac = bytes([0x02, 0x4D, 0x43]) + int(seed & 0xFFFFFF).to_bytes(3, "big")  # locally administered
        tracker = SlimeVrTracker(address, range(sensor_count), mac)
        try:
            tracker.connect(handshake_timeout_s)
        except BaseException:
            tracker.close()
            raise
        return tracker.send, tracker.close, lambda: {"tracker": tracker.summary()}
    if sink.startswith("file://"):
        f = open(sink[len("file://"):], "wb")
        return f.write, f.close, dict
    if sink == "serial":
        pty = PseudoTerminal(progress)
        if progress:
            progress(f"serial: streaming on {pty.name} (open serial://{pty.name}?protocol={protocol})")
        return pty.write, pty.close, dict
    raise ValueError(f"sink '{sink}': expected udp://HOST:PORT, file://PATH or serial")


class PseudoTerminal:
    """The serial sink: a pseudo-terminal in raw mode (a new one is cooked, CR turned to LF and
    echoed, which would mangle bytes written before a reader sets its own mode). Like a line with
    nobody listening, it does not wait for ever: once the terminal has taken nothing for a second,
    what it will not take is dropped (and reported through progress at the end) until it takes
    bytes again. Closing waits up to 2 s for a reader to take what is still queued."""

    def __init__(self, progress=None):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.name = os.ttyname(self.slave)
        self.progress = progress
        self.dropped_bytes = 0
        self.stuck_since = None

    def write(self, data: bytes):
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.master, view):]
                self.stuck_since = None
            except BlockingIOError:
                now = time.monotonic()
                self.stuck_since = self.stuck_since or now
                if now - self.stuck_since > 1.0:
                    self.dropped_bytes += len(view)
                    return
                time.sleep(0.001)

    def queued(self) -> int:
        return struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0]

    def close(self):
        # The kernel hands written bytes to the reading side a moment later, so "nothing
        # queued" counts only when seen twice, 20 ms apart.
        give_up, empty = time.monotonic() + 2.0, 0
        try:
            while empty < 2 and time.monotonic() < give_up:
                time.sleep(0.02)
                empty = empty + 1 if not self.queued() else 0
        finally:
            os.close(self.master)
            os.close(self.slave)
        if self.dropped_bytes and self.progress:
            self.progress(f"serial: {self.dropped_bytes} bytes dropped: nobody read {self.name}")
