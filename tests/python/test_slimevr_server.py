# SPDX-License-Identifier: GPL-3.0-or-later
"""microcap.Source as a SlimeVR server, against a tracker emulator written here from the firmware's
connection rules (../shared/reference/protocols.md, SlimeVR section), with struct alone: it drops
a server it heard nothing from for 3 s, exactly as the firmware checks it (before reading what
came), looks for it again with a handshake a second, sends bundles only once the server's feature
flags allow them, and repeats each sensor's info every second until acknowledged."""
import socket
import struct
import threading
import time

import numpy as np
import pytest

import microcap

TIMEOUT_S = 3.0
ACCEL, ROTATION, BUNDLE, BATTERY, SENSOR_INFO, FLAGS, PING = 4, 17, 100, 12, 15, 22, 10
ACCELERATION_FIELD = 1 << 2  # SensorSample::kAcceleration in the samples' "fields"


def rotation(k, sensor):
    """A unit quaternion (x, y, z, w) that changes with each sample k."""
    angle = 0.01 * k + 0.5 * sensor
    return (0.0, 0.0, float(np.sin(angle / 2)), float(np.cos(angle / 2)))


def acceleration(k, sensor):
    return (0.001 * (k % 1000), -0.5 * sensor, 9.80665)


class Tracker:
    """One emulated tracker: its own socket, its sensors, its firmware state. update() is one pass
    of the firmware's loop; sample(k) makes and sends sample k of every sensor when connected."""

    def __init__(self, port, sensors, name):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.server = ("127.0.0.1", port)
        self.sensors, self.name = sensors, name
        self.connected, self.server_flags = False, None
        self.number = 0
        self.last_packet = self.last_search = self.last_flags = self.last_info = -10.0
        self.flag_attempts, self.acked = 0, {}
        self.timeouts = self.connections = 0
        self.sent = []            # (k, sensor) of every sample sent
        self.bundles = self.single = self.info_sent = self.lost_offline = 0
        self.keep_alive_times = []

    def packet(self, kind, body=b""):
        self.number += 1
        return struct.pack(">IQ", kind, self.number) + body

    def send(self, data):
        try:
            self.sock.sendto(data, self.server)
        except (ConnectionRefusedError, BlockingIOError):
            pass

    def handshake(self):
        body = struct.pack(">7i", 4, 10, 2, 0, 0, 0, 17) + bytes([len(self.name)]) + self.name.encode()
        self.send(struct.pack(">IQ", 3, 0) + body + bytes([2, 0, 0, 0, 0, self.sensors[0] + 1]))

    def update(self):
        now = time.monotonic()
        if not self.connected:
            self.search(now)
            return
        if self.last_packet + TIMEOUT_S < now:  # the firmware's check, before it reads anything
            self.connected, self.server_flags, self.acked = False, None, {}
            self.timeouts += 1
            return
        while True:
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, ConnectionRefusedError):
                break
            self.last_packet = time.monotonic()
            kind = struct.unpack(">I", data[:4])[0] if len(data) >= 4 else -1
            if kind == 1:  # the server's heartbeat
                self.keep_alive_times.append(self.last_packet)
                self.send(self.packet(0))
            elif kind == PING:
                self.send(data)
            elif kind == SENSOR_INFO and len(data) >= 6:
                self.acked[data[4]] = data[5]
            elif kind == FLAGS and len(data) >= 13:
                self.server_flags = data[12:]
        if self.server_flags is None and self.flag_attempts < 15 and now - self.last_flags >= 0.5:
            self.last_flags, self.flag_attempts = now, self.flag_attempts + 1
            self.send(self.packet(FLAGS, b"\x00"))
        waiting = [s for s in self.sensors if self.acked.get(s) != 1]
        if waiting and now - self.last_info >= 1.0:
            self.last_info = now
            for s in waiting:
                self.info_sent += 1
                self.send(self.packet(SENSOR_INFO, bytes([s, 1, 10])))

    def search(self, now):
        while True:
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, ConnectionRefusedError):
                break
            if data[:1] == b"\x03" and data[1:13] == b"Hey OVR =D 5":
                self.connected, self.last_packet = True, time.monotonic()
                self.connections += 1
                self.flag_attempts = 0
                return
        if now - self.last_search >= 1.0:
            self.last_search = now
            self.handshake()

    def sample(self, k):
        if not self.connected:
            self.lost_offline += len(self.sensors)
            return
        packets = [(ROTATION, struct.pack(">BB4fB", s, 1, *rotation(k, s), 3)) for s in self.sensors]
        accels = [(ACCEL, struct.pack(">3fB", *acceleration(k, s), s)) for s in self.sensors]
        if self.server_flags and self.server_flags[0] & 1:  # bundle support: bit 0
            inner = [p for pair in zip(packets, accels) for p in pair]
            body = b"".join(struct.pack(">HI", 4 + len(b), t) + b for t, b in inner)
            self.send(self.packet(BUNDLE, body))
            self.sent.extend((self.number, s) for s in self.sensors)
            self.bundles += 1
        else:  # each sensor's rotation, then its acceleration, as packets of their own
            for s, (rt, rb), (at, ab) in zip(self.sensors, packets, accels):
                self.send(self.packet(rt, rb))
                self.sent.append((self.number, s))
                self.send(self.packet(at, ab))
            self.single += 1

    def battery(self, voltage, level):
        if self.connected:
            self.send(self.packet(BATTERY, struct.pack(">ff", voltage, level)))


def connect(trackers, timeout=3.0):
    """Runs the trackers' loops without sampling until each has found its server."""
    deadline = time.monotonic() + timeout
    while not all(t.connected for t in trackers) and time.monotonic() < deadline:
        for t in trackers:
            t.update()
        time.sleep(0.002)
    assert all(t.connected for t in trackers), "no answer to the handshakes"


def run_trackers(trackers, seconds, rate_hz=100.0, every=None):
    """The trackers' loops at rate_hz for `seconds`, on absolute deadlines; every(k) runs between."""
    start = time.monotonic()
    k = 0
    while True:
        due = start + k / rate_hz
        while (left := due - time.monotonic()) > 0:
            for t in trackers:
                t.update()
            time.sleep(min(left, 0.002))
        if k >= seconds * rate_hz:
            break
        for t in trackers:
            t.update()
            t.sample(k)
        if every:
            every(k)
        k += 1


class Drainer(threading.Thread):
    """Drains a source as a recorder would, keeping everything."""

    def __init__(self, source):
        super().__init__(daemon=True)
        self.source, self.parts, self.stop = source, [], threading.Event()

    def run(self):
        while not self.stop.is_set():
            self.parts.append(self.source.drain())
            time.sleep(0.05)

    def finish(self, expect, timeout=5.0):
        deadline = time.monotonic() + timeout
        while sum(len(p["sensor_id"]) for p in self.parts) < expect and time.monotonic() < deadline:
            time.sleep(0.05)
        self.stop.set()
        self.join()
        self.parts.append(self.source.drain())
        return {key: np.concatenate([p[key] for p in self.parts]) for key in self.parts[0]}


def wait_for(condition, timeout=3.0):
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.02)
    return condition()


def test_trackers_stay_connected_for_a_minute_at_100_hz():
    """Zero reconnects over 60 s at 100 Hz, every sample delivered with its acceleration, bundles
    once the feature flags were answered, sensor info acknowledged at its first sending."""
    with microcap.Source("udp://127.0.0.1:0?protocol=slimevr") as source:
        trackers = [Tracker(source.local_port, [0, 1], "t-a"), Tracker(source.local_port, [0], "t-b")]
        drainer = Drainer(source)
        drainer.start()
        connect(trackers)
        run_trackers(trackers, 60.0, every=lambda k: k % 500 == 0 and [
            t.battery(3.9, 0.8 - 0.1 * i) for i, t in enumerate(trackers)])
        got = drainer.finish(sum(len(t.sent) for t in trackers))
        status = source.status()
    for t in trackers:
        assert t.timeouts == 0 and t.connections == 1, f"{t.name}: the server went silent"
        assert t.lost_offline == 0
        assert t.bundles >= 5990 and t.single <= 5, f"{t.name}: {t.single} instants not bundled"
        assert t.info_sent == len(t.sensors), "each sensor's info acknowledged at once"
        gaps = np.diff(t.keep_alive_times)
        # "At least every 500 ms": 120 in the minute; the server aims at 400 ms, and the count
        # allows a loaded machine's late ticks (the 95th percentile still within 500 ms).
        assert len(gaps) >= 114, f"{t.name}: {len(gaps) + 1} heartbeats in 60 s"
        assert np.percentile(gaps, 95) <= 0.5 and gaps.max() < 1.5, gaps.max()
    # Every sample, in order, with the sensor's acceleration.
    origin_of = {c["firmware"]: c["origin"] for c in status["connections"]}
    assert sorted(origin_of) == ["t-a", "t-b"]
    for t in trackers:
        for s in t.sensors:
            key = (origin_of[t.name] << 8) | s
            mine = got["sensor_id"] == key
            counters = [n for n, sensor in t.sent if sensor == s]
            np.testing.assert_array_equal(got["counter"][mine], counters)
            # Every one with its acceleration, but for a first one sent before the feature flags
            # were answered: an acceleration in a packet of its own joins its rotation only once
            # that sensor is known to send them so (slimevr.h).
            has = (got["fields"][mine] & ACCELERATION_FIELD) != 0
            assert has[1:].all() and (has[0] or t.single > 0)
            ks = np.arange(len(counters))
            want = np.array([acceleration(k, s) for k in ks], np.float32)
            np.testing.assert_array_equal(got["acceleration"][mine][has], want[has])
            np.testing.assert_allclose(got["orientation"][mine],
                                       np.array([rotation(k, s) for k in ks]), atol=1e-6)
    assert status["decode"]["dropped"]["malformed"] == 0
    for i, c in enumerate(sorted(status["connections"], key=lambda c: c["firmware"])):
        assert c["connected"] and c["reconnects"] == 0 and c["connects"] == 1
        assert c["features_answered"] and c["sensors_acknowledged"] == len(trackers[i].sensors)
        assert c["battery_voltage"] == pytest.approx(3.9) and c["battery_level"] == pytest.approx(0.8 - 0.1 * i)
        assert c["board"] == 4 and c["mcu"] == 2 and c["imu"] == 10 and c["firmware_build"] == 17
        assert c["connected_age_s"] > 59 and 0 <= c["last_heard_age_s"] < 1
        assert c["ping_ms"] is not None and 0 <= c["ping_ms"] < 500
        assert c["sensor_ids"] == [(c["origin"] << 8) | s for s in trackers[i].sensors]


def test_a_tracker_whose_server_goes_silent_reconnects():
    """A MicroCap restarted on the same port: the tracker times out after 3 s, finds the new one,
    and says so; a tracker that restarts counts as a reconnection at the server."""
    first = microcap.Source("udp://127.0.0.1:0?protocol=slimevr")
    port = first.local_port
    tracker = Tracker(port, [0], "t")
    connect([tracker])
    run_trackers([tracker], 1.0)
    assert tracker.connections == 1 and tracker.bundles > 50
    first.close()
    del first  # the socket goes with the object
    silent_at = time.monotonic()
    run_trackers([tracker], 2.5)
    assert tracker.timeouts == 0, "dropped before 3 s"
    run_trackers([tracker], 1.0)
    assert tracker.timeouts == 1 and not tracker.connected
    assert 3.0 <= time.monotonic() - silent_at
    with microcap.Source(f"udp://127.0.0.1:{port}?protocol=slimevr") as second:
        run_trackers([tracker], 2.5)
        assert tracker.connected and tracker.connections == 2 and tracker.lost_offline > 0
        # The tracker reboots: it looks for the server again from the same address.
        tracker.connected = False
        tracker.last_search = -10.0
        run_trackers([tracker], 1.5)
        assert tracker.connections == 3
        assert wait_for(lambda: second.status()["connections"][0]["reconnects"] == 1)
        c = second.status()["connections"][0]
        assert c["connected"] and c["connected_age_s"] < 2.0  # since the reboot, not the first handshake
        # Silent for more than 3 s, the server shows it disconnected.
        assert wait_for(lambda: not second.status()["connections"][0]["connected"], timeout=5.0)


def test_malformed_control_packets_are_counted_drops():
    with microcap.Source("udp://127.0.0.1:0?protocol=slimevr") as source:
        tracker = Tracker(source.local_port, [0], "t")
        connect([tracker])
        run_trackers([tracker], 0.5)
        bad = [struct.pack(">IQ", FLAGS, 1),                   # no flag byte
               struct.pack(">IQ", SENSOR_INFO, 2) + b"\x00",   # no state
               struct.pack(">IQ", BATTERY, 3) + b"\x40\x00",   # half a float
               struct.pack(">IQ", ACCEL, 4) + bytes(7)]        # short of three floats
        for data in bad:
            tracker.send(data)
        run_trackers([tracker], 0.5)
        assert wait_for(lambda: source.status()["decode"]["dropped"]["malformed"] == len(bad))
        status = source.status()
        assert status["state"] == "streaming"
        assert status["connections"][0]["battery_level"] is None
        assert tracker.connected and tracker.timeouts == 0
        assert len(source.drain()["sensor_id"]) == len(tracker.sent)


def test_accelerations_go_into_takes(tmp_path):
    with microcap.Source("udp://127.0.0.1:0?protocol=slimevr") as source:
        tracker = Tracker(source.local_port, [0, 1], "t")
        connect([tracker])
        run_trackers([tracker], 1.0)
        assert wait_for(lambda: source.status()["sensors"] and
                        sum(s["samples"] for s in source.status()["sensors"]) == len(tracker.sent))
        got = source.drain()
        path = str(tmp_path / "slimevr.mctake")
        with microcap.TakeWriter(path, {"source": "test"}) as take:
            take.append(take.add_source(source.url, "slimevr"), got)
    stored = microcap.read_take(path)["sensors"]
    assert len(stored) == 2
    for sensor in stored.values():
        a = sensor["acceleration"]
        assert len(a) > 90 and not np.isnan(a[1:]).any()
        k = np.arange(len(a))
        s = int(round(-2 * a[1, 1]))  # acceleration(k, s)[1] is -0.5 s: which sensor this is
        want = np.array([acceleration(i, s) for i in k], np.float32)
        ok = ~np.isnan(a[:, 0])
        np.testing.assert_allclose(a[ok], want[ok], rtol=0, atol=1e-6)
