# SPDX-License-Identifier: GPL-3.0-or-later
"""The simulator's SlimeVR tracker: the connection a real tracker's firmware keeps with its server,
around the datagrams the simulator makes (encoders.py has the packets).

A real tracker (../shared/reference/protocols.md, SlimeVR section):
- looks for its server by sending a handshake once a second until one answers with 3
  "Hey OVR =D 5", and takes the address that answered as its server;
- drops that server when it has heard nothing from it for 3 s, and looks for it again the same
  way; every sample made meanwhile is lost (it is never sent);
- once connected, sends its feature flags every 0.5 s (at most 15 times) until the server
  answers with its own, and sends bundles only once those include bundle support: before, a
  bundle goes as its inner packets, each a packet of its own (carrying the bundle's number, so
  that every sensor's counter stays the simulator's);
- sends each sensor's info every second until the server acknowledges that sensor's state;
- answers the server's heartbeat (type 1) with one of its own (type 0) and echoes its ping
  (type 10).
The tracker's own packets (feature flags, sensor info, heartbeats) carry the number of the last
packet the simulator sent, so the numbers on the wire never go back.
"""
from __future__ import annotations

import socket
import time
from typing import Callable, Iterable, Optional, Tuple

from . import encoders

TIMEOUT_S = 3.0
HANDSHAKE_PERIOD_S = 1.0
FEATURE_FLAGS_PERIOD_S = 0.5
FEATURE_FLAGS_ATTEMPTS = 15
SENSOR_INFO_PERIOD_S = 1.0


class SlimeVrTracker:
    """One tracker on its own UDP socket, sending to `address`. Call connect() once, then send()
    each datagram the simulator makes; everything the connection needs happens inside send() and
    connect(), on the caller's thread. close() when done."""

    def __init__(self, address: Tuple[str, int], sensor_ids: Iterable[int], mac: bytes,
                 clock: Callable[[], float] = time.monotonic):
        self.address = address
        self.sensor_ids = [int(i) for i in sensor_ids]
        self.hello = encoders.slimevr_handshake(0, mac=mac)
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(address)
        self.sock.setblocking(False)
        self.connected = False
        self.refused = False
        self.number = 0             # the last packet number sent
        self.connections = 0        # handshakes the server answered
        self.timeouts = 0           # times the server went silent for TIMEOUT_S
        self.dropped = 0            # datagrams not sent for want of a server
        self.split_bundles = 0      # bundles sent as single packets (no bundle support yet)
        self.handshakes_sent = 0
        self.feature_flags_sent = 0
        self.sensor_info_sent = 0
        self.last_heard = 0.0
        self.last_hello = -HANDSHAKE_PERIOD_S
        self._reset_connection()

    def _reset_connection(self):
        self.server_flags: Optional[bytes] = None
        self.flags_attempts = 0
        self.last_flags = -FEATURE_FLAGS_PERIOD_S
        self.acknowledged = {}  # sensor id -> the state the server acknowledged
        self.last_sensor_info = -SENSOR_INFO_PERIOD_S

    @property
    def reconnects(self) -> int:
        return max(0, self.connections - 1)

    @property
    def bundles(self) -> bool:
        return self.server_flags is not None and encoders.slimevr_has_flag(
            self.server_flags, encoders.SLIMEVR_SERVER_FEATURE_BUNDLES)

    def connect(self, timeout_s: float):
        """Looks for the server until it answers (TimeoutError naming the address after
        timeout_s)."""
        deadline = self.clock() + timeout_s
        while not self.connected:
            self.poll()
            if self.connected:
                break
            if self.clock() >= deadline:
                host, port = self.address
                raise TimeoutError(
                    f"slimevr: no answer to the tracker handshake from udp://{host}:{port} within "
                    f"{timeout_s:g} s" + (" (the port refused: nothing listens there)" if self.refused else "")
                    + f"; start a SlimeVR server or a MicroCap source (udp://{host}:{port}"
                    f"?protocol=slimevr) there first")
            time.sleep(min(0.01, max(0.0, deadline - self.clock())))

    def send(self, datagram: bytes):
        """Sends one datagram the simulator made, as the tracker would: not at all while it has no
        server, a bundle as single packets until the server said it takes bundles."""
        self.poll()
        if not self.connected:
            self.dropped += 1
            return
        number = int.from_bytes(datagram[4:12], "big") if len(datagram) >= 12 else self.number
        self.number = max(self.number, number)
        parts = None if self.bundles else encoders.slimevr_split_bundle(datagram)
        if parts is not None:
            self.split_bundles += 1
        for part in parts if parts is not None else [datagram]:
            self._send(part)

    def poll(self):
        """Reads what the server sent and does what is due: time-out, handshakes, feature flags,
        sensor info."""
        while True:
            try:
                self._receive(self.sock.recv(2048))
            except BlockingIOError:
                break
            except ConnectionRefusedError:
                self.refused = True  # nothing listens there (yet): keep looking
        now = self.clock()
        if self.connected and now - self.last_heard > TIMEOUT_S:
            self.connected = False
            self.timeouts += 1
            self._reset_connection()
        if not self.connected:
            if now - self.last_hello >= HANDSHAKE_PERIOD_S:
                self.last_hello = now
                self.handshakes_sent += 1
                self._send(self.hello)
            return
        if (self.server_flags is None and self.flags_attempts < FEATURE_FLAGS_ATTEMPTS
                and now - self.last_flags >= FEATURE_FLAGS_PERIOD_S):
            self.last_flags, self.flags_attempts = now, self.flags_attempts + 1
            self.feature_flags_sent += 1
            self._send(encoders.slimevr_feature_flags(self.number))
        waiting = [i for i in self.sensor_ids if self.acknowledged.get(i) != encoders.SLIMEVR_SENSOR_OK]
        if waiting and now - self.last_sensor_info >= SENSOR_INFO_PERIOD_S:
            self.last_sensor_info = now
            for i in waiting:
                self.sensor_info_sent += 1
                self._send(encoders.slimevr_sensor_info(self.number, i))

    def _receive(self, datagram: bytes):
        try:
            kind, _, body = encoders.slimevr_server_message(datagram)
        except encoders.EncodeError:
            return
        if not self.connected:
            # Searching: only the handshake reply counts, as the firmware reads it.
            if encoders.is_slimevr_handshake_reply(datagram):
                self.connected = True
                self.connections += 1
                self.last_heard = self.clock()
            return
        self.last_heard = self.clock()
        if kind == encoders.SLIMEVR_SERVER_HEARTBEAT:
            self._send(encoders.slimevr_packet(encoders.SLIMEVR_HEARTBEAT, self.number))
        elif kind == encoders.SLIMEVR_PING:
            self._send(datagram)
        elif kind == encoders.SLIMEVR_FEATURE_FLAGS and body:
            self.server_flags = body
        elif kind == encoders.SLIMEVR_SENSOR_INFO and len(body) >= 2:
            self.acknowledged[body[0]] = body[1]

    def _send(self, datagram: bytes):
        try:
            self.sock.send(datagram)
        except ConnectionRefusedError:
            self.refused = True  # nothing listens there (or not for a moment): a tracker goes on
        except BlockingIOError:
            pass  # the socket's buffer is full: lost, as on the air

    def summary(self) -> dict:
        return {"connections": self.connections, "reconnects": self.reconnects,
                "timeouts": self.timeouts, "dropped_without_server": self.dropped,
                "bundles_split": self.split_bundles, "bundles": self.bundles,
                "handshakes_sent": self.handshakes_sent,
                "feature_flags_sent": self.feature_flags_sent,
                "sensor_info_sent": self.sensor_info_sent}

    def close(self):
        self.sock.close()
