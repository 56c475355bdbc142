# SPDX-License-Identifier: GPL-3.0-or-later
"""The simulator's protocol encoders (Python, from the protocol facts) against real bytes and
against MicroCap's C++ decoders, which were written separately."""
import struct

import numpy as np
import pytest

import microcap
from microcap import encoders

# A real MTi-300 MTData2 message (../shared/reference/protocols.md): PacketCounter 18050,
# SampleTimeFine 29686846, Quaternion float32 ENU, StatusWord.
REAL_MTI300 = bytes.fromhex("FAFF3626102002468210600401C4FC3E2010103F71CE6CBEA56BCF3C613BD8BD691D25"
                            "E0200400400003" "12")


def test_xbus_framing_matches_real_bytes():
    assert encoders.xbus_message(encoders.XBUS_MID_GOTO_CONFIG) == bytes.fromhex("FAFF3000D1")
    assert encoders.xbus_message(encoders.XBUS_MID_GOTO_MEASUREMENT) == bytes.fromhex("FAFF1000F1")
    # Rebuild the real message from its values: same bytes, checksum included.
    w, x, y, z = struct.unpack(">4f", REAL_MTI300[19:35])
    status = encoders.mtdata2_item(encoders.XBUS_STATUS_WORD, bytes.fromhex("00400003"))
    ours = encoders.xbus_mtdata2(18050, 29686846 / 10000, (x, y, z, w), "float32", "enu", [status])
    assert ours == REAL_MTI300
    s = microcap.decode("xbus", ours)
    np.testing.assert_allclose(s["orientation"][0], [-0.323088, 0.013747, -0.056913, 0.944556], atol=2e-6)


def test_xbus_extended_length_starts_at_255_data_bytes():
    for data_bytes in (254, 255, 600, 2048):
        # PacketCounter (5) + Quaternion float32 (19) + a temperature (7), then items of an ID
        # decoders do not know, which they skip by their size, up to the length wanted.
        items = [encoders.mtdata2_item(encoders.XBUS_TEMPERATURE, struct.pack(">f", 21.5))]
        fill = data_bytes - 31
        while fill:
            take = min(258, fill)
            if 0 < fill - take < 3:
                take = fill - 3
            items.append(encoders.mtdata2_item(0x7F70, bytes(take - 3)))
            fill -= take
        msg = encoders.xbus_mtdata2(counter=7, quaternion_xyzw=(0, 0, 0.6, 0.8), extra_items=items)
        if data_bytes <= 254:
            assert msg[3] == data_bytes and len(msg) == 4 + data_bytes + 1
        else:
            assert msg[3] == 0xFF and struct.unpack(">H", msg[4:6])[0] == data_bytes
            assert len(msg) == 6 + data_bytes + 1
        assert sum(msg[1:]) % 256 == 0
        d = microcap.Decoder("xbus")
        s = d.feed(msg[:100])
        s2 = d.feed(msg[100:])
        assert len(s["sensor_id"]) == 0 and len(s2["sensor_id"]) == 1, data_bytes
        assert s2["counter"][0] == 7 and d.stats["dropped"]["bad_checksum"] == 0
        np.testing.assert_allclose(s2["orientation"][0], [0, 0, 0.6, 0.8], atol=1e-7)
    with pytest.raises(encoders.EncodeError, match="2049 data bytes"):
        encoders.xbus_message(0x36, b"\0" * 2049)


@pytest.mark.parametrize("precision,tolerance", [("float32", 1e-7), ("fp1220", 2 ** -20),
                                                 ("fp1632", 1e-7), ("float64", 1e-7)])
def test_xbus_precisions_decode(precision, tolerance):
    rng = np.random.default_rng(5)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    stream = b"".join(encoders.xbus_mtdata2(k + 65530, k * 0.01 + 429496.5, q[k], precision)
                      for k in range(50))
    s = microcap.decode("xbus", stream)
    assert len(s["counter"]) == 50
    np.testing.assert_array_equal(s["counter"], (np.arange(50) + 65530) % 65536)  # wraps
    ticks = (np.round((np.arange(50) * 0.01 + 429496.5) * 10000).astype(np.int64)) % (1 << 32)
    assert ticks[0] > ticks[-1]  # SampleTimeFine wrapped
    np.testing.assert_allclose(s["device_time_s"], ticks / 10000, rtol=0, atol=1e-9)
    got = s["orientation"].astype(np.float64)
    got *= np.sign(np.sum(got * q, axis=1))[:, None]
    assert np.abs(got - q).max() < tolerance + 1e-7


def test_xbus_fixed_point_values():
    assert encoders.xbus_value(-0.25, "fp1632") == struct.pack(">Ih", 3 << 30, -1)
    assert encoders.xbus_value(1.5, "fp1220") == struct.pack(">i", 3 << 19)
    for v in (-1.0, -0.999999, -1e-9, 0.0, 0.3, 0.9999999999):
        assert abs(encoders.xbus_quantize(v, "fp1632") - v) <= 2 ** -33
    with pytest.raises(encoders.EncodeError, match="precision 'q14'"):
        encoders.xbus_mtdata2(quaternion_xyzw=(0, 0, 0, 1), precision="q14")


def test_slimevr_packets_decode():
    rot = encoders.slimevr_rotation(2 ** 40 + 5, 3, (0.0, 0.6, 0.0, 0.8), accuracy=2)
    assert len(rot) == 31 and rot[:4] == b"\0\0\0\x11"
    d = microcap.Decoder("slimevr")
    s = d.feed(rot)
    assert s["sensor_id"].tolist() == [3] and s["counter"].tolist() == [2 ** 40 + 5]
    assert s["status"].tolist() == [2]
    np.testing.assert_allclose(s["orientation"][0], [0, 0.6, 0, 0.8], atol=1e-7)
    bundle = encoders.slimevr_bundle(9, [(encoders.SLIMEVR_ROTATION_DATA,
                                          encoders.slimevr_rotation_body(i, (0, 0, 0, 1))) for i in range(4)]
                                     + [(encoders.SLIMEVR_HEARTBEAT, b"")])
    assert len(bundle) == 12 + 4 * (2 + 4 + 19) + 2 + 4
    s = d.feed(bundle)
    assert s["sensor_id"].tolist() == [0, 1, 2, 3] and set(s["counter"].tolist()) == {9}
    assert d.stats["other_messages"] == 1 and sum(d.stats["dropped"].values()) == 0


def test_slimevr_handshake_layout():
    hello = encoders.slimevr_handshake(0, mac=bytes.fromhex("024D43000001"), firmware="abc")
    typ, number = struct.unpack(">IQ", hello[:12])
    assert (typ, number) == (3, 0)
    assert struct.unpack(">7i", hello[12:40]) == (0, 0, 0, 0, 0, 0, encoders.SLIMEVR_PROTOCOL_VERSION)
    assert hello[40] == 3 and hello[41:44] == b"abc" and hello[44:] == bytes.fromhex("024D43000001")
    assert encoders.is_slimevr_handshake_reply(b"\x03Hey OVR =D 5")
    assert not encoders.is_slimevr_handshake_reply(b"\x03Hey")
    assert not encoders.is_slimevr_handshake_reply(hello)


def test_bno08x_rvc_frame_layout():
    """Byte by byte from the layout (protocols.md): yaw 90°, pitch 0, roll 0 (a turn about Z),
    acceleration (0, 0, 1 g) = 1000 mg."""
    q = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    frame = encoders.bno08x_rvc_frame(258, q, (0.0, 0.0, encoders.RVC_STANDARD_GRAVITY))
    body = bytes([2]) + struct.pack("<6h", 9000, 0, 0, 0, 0, 1000) + bytes(3)
    assert frame == b"\xAA\xAA" + body + bytes([sum(body) & 0xFF]) and len(frame) == 19
    # A general orientation, decoded by the C++ decoder (Rz(yaw) Ry(pitch) Rx(roll)).
    q = np.array([0.3, -0.2, 0.5, 0.7])
    q /= np.linalg.norm(q)
    s = microcap.decode("bno08x-rvc", encoders.bno08x_rvc_frame(7, q, (1.0, -2.0, 9.0)))
    got = s["orientation"][0] * np.sign(s["orientation"][0] @ q)
    np.testing.assert_allclose(got, q, atol=2e-4)
    np.testing.assert_allclose(s["acceleration"][0], (1.0, -2.0, 9.0), atol=0.005)
    with pytest.raises(encoders.EncodeError, match="acceleration"):
        encoders.bno08x_rvc_frame(0, q, (400.0, 0, 0))  # 40 g does not fit an i16 of mg


def test_accelerations_in_xbus_and_slimevr():
    item = encoders.xbus_vector(encoders.XBUS_ACCELERATION, (0.5, -1.0, 9.81))
    assert item == bytes.fromhex("40200C") + struct.pack(">3f", 0.5, -1.0, 9.81)
    rate = encoders.xbus_vector(encoders.XBUS_RATE_OF_TURN, (0.1, 0.2, 0.3), "float64")
    assert rate[:3] == bytes.fromhex("802318")
    s = microcap.decode("xbus", encoders.xbus_mtdata2(1, 0.0, (0, 0, 0, 1), extra_items=[item, rate]))
    np.testing.assert_allclose(s["acceleration"][0], (0.5, -1.0, 9.81), rtol=1e-6)
    np.testing.assert_allclose(s["angular_rate"][0], (0.1, 0.2, 0.3), rtol=1e-6)
    packet = encoders.slimevr_accel(9, 3, (0.5, -1.0, 9.81))
    assert packet == struct.pack(">IQfffB", 4, 9, 0.5, -1.0, 9.81, 3) and len(packet) == 25


def test_slimevr_connection_packets():
    """The tracker's side of the connection, byte for byte, and read by MicroCap's decoder as
    valid packets; the server's side as a tracker parses it."""
    assert encoders.slimevr_feature_flags(7, b"\x05") == struct.pack(">IQB", 22, 7, 5)
    assert encoders.slimevr_sensor_info(8, 2) == struct.pack(">IQBBB", 15, 8, 2, 1, 0)
    assert encoders.slimevr_battery(9, 3.9, 0.5) == struct.pack(">IQff", 12, 9, 3.9, 0.5)
    d = microcap.Decoder("slimevr")
    for packet in (encoders.slimevr_feature_flags(1), encoders.slimevr_sensor_info(2, 0),
                   encoders.slimevr_battery(3, 4.1, 1.0)):
        d.feed(packet)
    assert d.stats["other_messages"] == 3 and sum(d.stats["dropped"].values()) == 0
    assert encoders.slimevr_server_message(b"\x03Hey OVR =D 5") == (3, None, b"Hey OVR =D 5")
    assert encoders.slimevr_server_message(struct.pack(">IBB", 15, 4, 1)) == (15, None, b"\x04\x01")
    assert encoders.slimevr_server_message(struct.pack(">IQi", 10, 6, -1)) == (10, 6, struct.pack(">i", -1))
    with pytest.raises(encoders.EncodeError, match="12-byte header"):
        encoders.slimevr_server_message(struct.pack(">IB", 1, 0))
    assert encoders.slimevr_has_flag(b"\x01", 0) and not encoders.slimevr_has_flag(b"\x02", 0)
    assert encoders.slimevr_has_flag(b"\x00\x04", 10) and not encoders.slimevr_has_flag(b"\x01", 9)
    # A bundle split into packets of their own keeps the bundle's number on each.
    rotation = encoders.slimevr_rotation_body(3, (0, 0, 0, 1))
    bundle = encoders.slimevr_bundle(42, [(encoders.SLIMEVR_ROTATION_DATA, rotation), (0, b"")])
    assert encoders.slimevr_split_bundle(bundle) == [encoders.slimevr_rotation(42, 3, (0, 0, 0, 1)),
                                                    encoders.slimevr_packet(0, 42)]
    assert encoders.slimevr_split_bundle(encoders.slimevr_rotation(1, 0, (0, 0, 0, 1))) is None
