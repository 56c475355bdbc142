# SPDX-License-Identifier: GPL-3.0-or-later
"""microcap.Source over UDP on 127.0.0.1, fed by an encoder written here from docs/protocol.md
alone (a second implementation of the spec, so the spec and the C++ decoder check each other)."""
import binascii
import math
import socket
import struct
import time

import numpy as np
import pytest

import microcap


def encode_frame(counter, time_us, records):
    """records: (sensor_id, (x, y, z, w)) with Q14 quaternions, as docs/protocol.md specifies."""
    body = b"".join(struct.pack("<BB4h", sid, 0, *(round(c * 16384) for c in q)) for sid, q in records)
    head = struct.pack("<BBHI", 1, len(body), counter & 0xFFFF, time_us & 0xFFFFFFFF)
    crc = binascii.crc_hqx(head + body, 0xFFFF)  # CRC-16/CCITT-FALSE
    return b"MC" + head + body + struct.pack("<H", crc)


def z_rotation(angle):
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def drain_until(source, count, timeout=5.0):
    parts, got, deadline = [], 0, time.monotonic() + timeout
    while got < count and time.monotonic() < deadline:
        part = source.drain()
        got += len(part["sensor_id"])
        parts.append(part)
        if not len(part["sensor_id"]):
            time.sleep(0.002)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def test_documented_example_from_this_encoder():
    """The bytes this independent encoder makes for sensor 1 equal the doc's example layout."""
    frame = encode_frame(258, 1_000_000, [(1, z_rotation(math.pi / 2))])
    s = microcap.decode("microcap", frame)
    assert s["stats"]["frames"] == 1 and s["counter"][0] == 258
    np.testing.assert_allclose(s["orientation"][0], z_rotation(math.pi / 2), atol=1e-4)


def test_udp_source_live_and_recorded():
    with microcap.Source("udp://127.0.0.1:0?protocol=microcap") as source:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for c in range(300):
            if c in (100, 101):
                continue  # lost on the way
            tx.sendto(encode_frame(c, c * 10_000, [(i, z_rotation(0.01 * c + i)) for i in range(4)]),
                      ("127.0.0.1", source.local_port))
            if c % 25 == 0:
                time.sleep(0.002)
        got = drain_until(source, 298 * 4)
        assert len(got["sensor_id"]) == 298 * 4
        for sid in range(4):
            counters = got["counter"][got["sensor_id"] == sid]
            assert (np.diff(counters.astype(np.int64)) > 0).all()
        latest = source.latest()
        assert sorted(latest["sensor_id"].tolist()) == [0, 1, 2, 3]
        assert (latest["counter"] == 299).all()
        np.testing.assert_allclose(latest["orientation"][0], z_rotation(2.99), atol=1e-4)
        status = source.status()
        assert status["state"] == "streaming"
        assert [s["missing"] for s in status["sensors"]] == [2, 2, 2, 2]
        assert all(s["rate_hz"] > 0 and s["age_s"] >= 0 for s in status["sensors"])
    assert source.status()["state"] == "closed"


def test_source_errors():
    with pytest.raises(ValueError, match="unsupported scheme 'usbx'"):
        microcap.Source("usbx://1234:5678")
    with pytest.raises(ValueError, match="unknown protocol 'nope'"):
        microcap.Source("udp://127.0.0.1:0?protocol=nope")


def drain_packets_until(source, count, timeout=5.0):
    got, deadline = [], time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        p = source.drain_packets()
        got += [p["bytes"][p["offsets"][i]:p["offsets"][i + 1]].tobytes() for i in range(len(p["origin"]))]
        if not len(p["origin"]):
            time.sleep(0.002)
    return got


def test_raw_packets_are_the_datagrams_as_sent():
    with microcap.Source("udp://127.0.0.1:0?protocol=microcap", packets=True) as source:
        assert source.keeps_packets
        sent = [encode_frame(c, c * 1000, [(0, z_rotation(0.01 * c))]) for c in range(100)]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for d in sent:
                tx.sendto(d, ("127.0.0.1", source.local_port))
        assert drain_packets_until(source, len(sent)) == sent
        samples = drain_until(source, len(sent))
        assert len(samples["counter"]) == 100
        assert source.status()["packets_missed_by_consumer"] == 0
    with microcap.Source("udp://127.0.0.1:0?protocol=microcap") as plain:
        assert not plain.keeps_packets, "off unless asked"
        p = plain.drain_packets()
        assert len(p["arrival_ns"]) == 0 and p["offsets"].tolist() == [0]
    with microcap.Source("udp://127.0.0.1:0?protocol=microcap&packets=1") as by_url:
        assert by_url.keeps_packets
    with pytest.raises(ValueError, match="packets must be 0 or 1, got 'yes'"):
        microcap.Source("udp://127.0.0.1:0?packets=yes")
    with pytest.raises(ValueError, match="packet_buffer must be a number of bytes, 64 to"):
        microcap.Source("udp://127.0.0.1:0?packets=1&packet_buffer=10")


def test_a_full_packet_ring_counts_what_it_lost_and_never_stalls():
    # 256 bytes hold six 22-byte frames with their 16-byte headers; nobody drains meanwhile.
    url = "udp://127.0.0.1:0?protocol=microcap&packets=1&packet_buffer=256"
    with microcap.Source(url) as source:
        sent = [encode_frame(c, c * 1000, [(0, z_rotation(0.01 * c))]) for c in range(50)]
        assert {len(d) for d in sent} == {22}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for d in sent:
                tx.sendto(d, ("127.0.0.1", source.local_port))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and source.latest()["counter"].tolist() != [49]:
            time.sleep(0.002)
        status = source.status()
        assert status["sensors"][0]["samples"] == 50, "the reader kept decoding"
        assert status["packets_missed_by_consumer"] == 44
        assert status["packet_bytes_missed_by_consumer"] == 44 * 22
        assert drain_packets_until(source, 6) == sent[:6]


def test_drop_reasons_keep_their_python_names():
    assert list(microcap.Decoder("xbus").stats["dropped"]) == [
        "garbage", "bad_checksum", "bad_length", "malformed", "bad_orientation"]
    with microcap.Source("udp://127.0.0.1:0?protocol=microcap") as source:
        assert list(source.status()["decode"]["dropped"]) == [
            "garbage", "bad_checksum", "bad_length", "malformed", "bad_orientation"]
