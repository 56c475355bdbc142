# SPDX-License-Identifier: GPL-3.0-or-later
"""Encoders for the sensor protocols the simulator speaks, written with `struct` from the protocol
facts in ../shared/reference/protocols.md, independently of the C++ decoders, so that a test that
encodes here and decodes there is a real cross-check of both.

Quaternions come in MicroCap's order, x, y, z, w (docs/conventions.md); each encoder puts them in
its wire's order.

Xsens Xbus (serial/USB byte stream, big-endian)
    A message is ``FA BID MID LEN DATA CS``. A device sends bus id ``FF``. ``LEN`` is the data
    length when it is at most 254; for 255 to 2048 bytes ``LEN`` is ``FF`` and two big-endian
    length bytes follow (an extended message). ``CS`` makes every byte after ``FA`` (bus id, MID,
    length bytes, data and CS itself) sum to 0 mod 256. MTData2 (MID ``36``) data is a run of
    items ``ID (u16) | size (u8) | data``; the encoder writes PacketCounter (``1020``, u16),
    SampleTimeFine (``1060``, u32 ticks of 10 kHz) and Quaternion (``2010`` | precision, w x y z
    in the east-north-up frame) in float32, FP12.20, FP16.32 or float64; with an IMU also
    Acceleration (``4020`` | precision, x y z m/s², sensor frame, gravity included) and
    RateOfTurn (``8020`` | precision, x y z rad/s, sensor frame).

SlimeVR tracker (UDP datagrams to the server, big-endian)
    Every packet is ``u32 type | u64 packet number | body``. Handshake (type 3): i32 board,
    i32 IMU type, i32 MCU, 3 × i32 reserved, i32 protocol version, firmware as a short string
    (u8 length, bytes), 6-byte MAC. The server answers with the byte 3 and ASCII ``Hey OVR =D 5``.
    Rotation data (type 17): u8 sensor id, u8 data type, f32 x, y, z, w, u8 accuracy (31 bytes
    with the header). Accel (type 4): f32 x, y, z (m/s², sensor frame), then u8 sensor id (the
    id comes last). Bundle (type 100): the header, then repeated ``u16 length | u32 type |
    body`` (inner packets carry no packet number; the length counts their type and body).

BNO08x UART-RVC (serial byte stream, little-endian)
    A 19-byte frame: ``AA AA``, u8 index, i16 yaw, pitch, roll (0.01°), i16 acceleration x, y, z
    (mg, sensor frame, gravity included), 3 reserved bytes (0 here), and a checksum byte: the sum
    of bytes 2 to 17 mod 256. The angles are Tait-Bryan z-y'-x'': the orientation is
    Rz(yaw) Ry(pitch) Rx(roll), sensor frame to the sensor's world (Z up, its heading its own).
"""
from __future__ import annotations

import math
import struct
from typing import Iterable, Optional, Sequence, Tuple

# --- Xsens Xbus --------------------------------------------------------------------------------

XBUS_PREAMBLE = 0xFA
XBUS_DEVICE_BUS_ID = 0xFF  # what a device (not an Xbus Master's sub-device) sends
XBUS_MID_MTDATA2 = 0x36
XBUS_MID_GOTO_CONFIG = 0x30
XBUS_MID_GOTO_MEASUREMENT = 0x10
XBUS_MAX_DATA = 2048

XBUS_PACKET_COUNTER = 0x1020
XBUS_SAMPLE_TIME_FINE = 0x1060
XBUS_TEMPERATURE = 0x0810
XBUS_QUATERNION = 0x2010
XBUS_ACCELERATION = 0x4020
XBUS_RATE_OF_TURN = 0x8020
XBUS_STATUS_WORD = 0xE020

XBUS_TICKS_PER_SECOND = 10000  # SampleTimeFine
XBUS_PRECISIONS = {"float32": 0, "fp1220": 1, "fp1632": 2, "float64": 3}  # ID & 0x0003
XBUS_FRAMES = {"enu": 0x0, "ned": 0x4, "nwu": 0x8}  # ID & 0x000C


class EncodeError(ValueError):
    """Values a protocol cannot carry (out of range, too long); the message says which."""


def xbus_message(mid: int, data: bytes = b"", bus_id: int = XBUS_DEVICE_BUS_ID) -> bytes:
    """One Xbus message with its checksum; extended length for more than 254 data bytes."""
    if not 0 <= mid <= 0xFF or not 0 <= bus_id <= 0xFF:
        raise EncodeError(f"xbus: MID {mid} and bus id {bus_id} must be bytes")
    n = len(data)
    if n > XBUS_MAX_DATA:
        raise EncodeError(f"xbus: {n} data bytes do not fit a message (at most {XBUS_MAX_DATA})")
    head = struct.pack(">BBB", bus_id, mid, n) if n < 0xFF else struct.pack(">BBBH", bus_id, mid, 0xFF, n)
    checksum = (-sum(head + data)) & 0xFF
    return bytes([XBUS_PREAMBLE]) + head + bytes(data) + bytes([checksum])


def mtdata2_item(item_id: int, payload: bytes) -> bytes:
    if len(payload) > 0xFF:
        raise EncodeError(f"xbus: an MTData2 item holds at most 255 bytes, got {len(payload)}")
    return struct.pack(">HB", item_id, len(payload)) + bytes(payload)


def xbus_value(value: float, precision: str) -> bytes:
    """One number in an Xbus precision: float32, FP12.20 (signed 32-bit / 2^20), FP16.32 (u32
    fraction, then the signed 16-bit integer part; value = int + frac / 2^32) or float64."""
    if precision == "float32":
        return struct.pack(">f", value)
    if precision == "float64":
        return struct.pack(">d", value)
    if precision == "fp1220":
        raw = int(round(value * (1 << 20)))
        if not -(1 << 31) <= raw < (1 << 31):
            raise EncodeError(f"xbus: {value} does not fit FP12.20")
        return struct.pack(">i", raw)
    if precision == "fp1632":
        raw = int(round(value * (1 << 32)))  # the whole number in units of 2^-32
        integer, fraction = raw >> 32, raw & 0xFFFFFFFF  # floor division keeps frac >= 0
        if not -(1 << 15) <= integer < (1 << 15):
            raise EncodeError(f"xbus: {value} does not fit FP16.32")
        return struct.pack(">Ih", fraction, integer)
    raise EncodeError(f"xbus: precision '{precision}': expected one of {', '.join(XBUS_PRECISIONS)}")


def xbus_quantize(value: float, precision: str) -> float:
    """What a decoder reads back from xbus_value(value, precision)."""
    b = xbus_value(value, precision)
    if precision == "float32":
        return struct.unpack(">f", b)[0]
    if precision == "float64":
        return struct.unpack(">d", b)[0]
    if precision == "fp1220":
        return struct.unpack(">i", b)[0] / float(1 << 20)
    fraction, integer = struct.unpack(">Ih", b)
    return integer + fraction / 4294967296.0


def xbus_mtdata2(counter: Optional[int] = None, time_s: Optional[float] = None,
                 quaternion_xyzw: Optional[Sequence[float]] = None, precision: str = "float32",
                 frame: str = "enu", extra_items: Iterable[bytes] = ()) -> bytes:
    """A whole MTData2 message: PacketCounter (counter mod 65536), SampleTimeFine (time_s in
    10 kHz ticks, mod 2^32) and Quaternion (w, x, y, z on the wire), each only if given, then
    any extra items (from mtdata2_item) in order."""
    data = b""
    if counter is not None:
        data += mtdata2_item(XBUS_PACKET_COUNTER, struct.pack(">H", counter & 0xFFFF))
    if time_s is not None:
        ticks = int(round(time_s * XBUS_TICKS_PER_SECOND)) & 0xFFFFFFFF
        data += mtdata2_item(XBUS_SAMPLE_TIME_FINE, struct.pack(">I", ticks))
    if quaternion_xyzw is not None:
        if precision not in XBUS_PRECISIONS:
            raise EncodeError(f"xbus: precision '{precision}': expected one of "
                              f"{', '.join(XBUS_PRECISIONS)}")
        if frame not in XBUS_FRAMES:
            raise EncodeError(f"xbus: frame '{frame}': expected one of {', '.join(XBUS_FRAMES)}")
        x, y, z, w = (float(c) for c in quaternion_xyzw)
        if not all(math.isfinite(c) for c in (x, y, z, w)):
            raise EncodeError(f"xbus: quaternion {quaternion_xyzw} is not finite")
        item_id = XBUS_QUATERNION | XBUS_FRAMES[frame] | XBUS_PRECISIONS[precision]
        data += mtdata2_item(item_id, b"".join(xbus_value(c, precision) for c in (w, x, y, z)))
    for item in extra_items:
        data += item
    return xbus_message(XBUS_MID_MTDATA2, data)


def xbus_vector(item_type: int, xyz: Sequence[float], precision: str = "float32") -> bytes:
    """An MTData2 item of three numbers (Acceleration, RateOfTurn) in `precision`, for
    xbus_mtdata2's extra_items."""
    if precision not in XBUS_PRECISIONS:
        raise EncodeError(f"xbus: precision '{precision}': expected one of {', '.join(XBUS_PRECISIONS)}")
    values = [float(v) for v in xyz]
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise EncodeError(f"xbus: {xyz} is not three finite numbers")
    return mtdata2_item(item_type | XBUS_PRECISIONS[precision],
                        b"".join(xbus_value(v, precision) for v in values))


# --- SlimeVR -----------------------------------------------------------------------------------

SLIMEVR_SERVER_PORT = 6969
SLIMEVR_HEARTBEAT = 0
SLIMEVR_HANDSHAKE = 3
SLIMEVR_ACCEL = 4
SLIMEVR_ROTATION_DATA = 17
SLIMEVR_BUNDLE = 100
SLIMEVR_DATA_TYPE_NORMAL = 1  # the "data type" byte of rotation data: an ordinary reading
SLIMEVR_REPLY_PREFIX = bytes([SLIMEVR_HANDSHAKE]) + b"Hey OVR =D"  # then " 5" (a version)

# What the simulated tracker says about itself. The board, IMU and MCU codes are 0 ("unknown"
# to MicroCap, which reads none of them); the protocol version is only informative here.
SLIMEVR_FIRMWARE = "microcap-simulator"
SLIMEVR_PROTOCOL_VERSION = 0


def slimevr_packet(packet_type: int, number: int, body: bytes = b"") -> bytes:
    if not 0 <= number < (1 << 64):
        raise EncodeError(f"slimevr: packet number {number} is not a u64")
    return struct.pack(">IQ", packet_type, number) + bytes(body)


def slimevr_handshake(number: int = 0, mac: bytes = b"\x02\x00\x00\x00\x00\x01",
                      firmware: str = SLIMEVR_FIRMWARE, board: int = 0, imu: int = 0, mcu: int = 0,
                      protocol_version: int = SLIMEVR_PROTOCOL_VERSION) -> bytes:
    name = firmware.encode("ascii")
    if len(name) > 255 or len(mac) != 6:
        raise EncodeError("slimevr: the firmware name holds at most 255 bytes and a MAC 6")
    body = struct.pack(">iiiiiii", board, imu, mcu, 0, 0, 0, protocol_version)
    body += struct.pack(">B", len(name)) + name + bytes(mac)
    return slimevr_packet(SLIMEVR_HANDSHAKE, number, body)


def is_slimevr_handshake_reply(datagram: bytes) -> bool:
    """The server's answer: the byte 3, then ASCII "Hey OVR =D" and a version digit."""
    return bytes(datagram[:len(SLIMEVR_REPLY_PREFIX)]) == SLIMEVR_REPLY_PREFIX


def slimevr_rotation_body(sensor_id: int, quaternion_xyzw: Sequence[float], accuracy: int = 0,
                          data_type: int = SLIMEVR_DATA_TYPE_NORMAL) -> bytes:
    if not 0 <= sensor_id <= 255:
        raise EncodeError(f"slimevr: sensor id {sensor_id} is not a byte (0..255)")
    x, y, z, w = (float(c) for c in quaternion_xyzw)
    return struct.pack(">BBffffB", sensor_id, data_type, x, y, z, w, accuracy)


def slimevr_rotation(number: int, sensor_id: int, quaternion_xyzw: Sequence[float],
                     accuracy: int = 0) -> bytes:
    """One rotation data packet (31 bytes): one sensor's orientation, x y z w as float32."""
    return slimevr_packet(SLIMEVR_ROTATION_DATA, number,
                          slimevr_rotation_body(sensor_id, quaternion_xyzw, accuracy))


def slimevr_accel_body(sensor_id: int, xyz: Sequence[float]) -> bytes:
    if not 0 <= sensor_id <= 255:
        raise EncodeError(f"slimevr: sensor id {sensor_id} is not a byte (0..255)")
    x, y, z = (float(c) for c in xyz)
    return struct.pack(">fffB", x, y, z, sensor_id)


def slimevr_accel(number: int, sensor_id: int, xyz: Sequence[float]) -> bytes:
    """One accel packet (25 bytes): one sensor's acceleration, m/s² in its frame, float32."""
    return slimevr_packet(SLIMEVR_ACCEL, number, slimevr_accel_body(sensor_id, xyz))


def slimevr_bundle(number: int, inner: Iterable[Tuple[int, bytes]]) -> bytes:
    """A bundle of (type, body) packets under one header and packet number."""
    body = b""
    for packet_type, packet_body in inner:
        if packet_type == SLIMEVR_BUNDLE:
            raise EncodeError("slimevr: a bundle cannot hold another bundle")
        inner_packet = struct.pack(">I", packet_type) + bytes(packet_body)
        if len(inner_packet) > 0xFFFF:
            raise EncodeError("slimevr: an inner packet holds at most 65535 bytes")
        body += struct.pack(">H", len(inner_packet)) + inner_packet
    return slimevr_packet(SLIMEVR_BUNDLE, number, body)


# --- BNO08x UART-RVC ---------------------------------------------------------------------------

RVC_SYNC = b"\xAA\xAA"
RVC_FRAME_SIZE = 19
RVC_ANGLE_UNIT_DEG = 0.01
RVC_STANDARD_GRAVITY = 9.80665  # m/s² per g: the frame's acceleration is in mg


def rvc_euler_deg(quaternion_xyzw: Sequence[float]) -> Tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees with R = Rz(yaw) Ry(pitch) Rx(roll) for a unit quaternion
    x y z w; pitch in [-90, 90]."""
    x, y, z, w = (float(c) for c in quaternion_xyzw)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return math.degrees(yaw), math.degrees(pitch), math.degrees(roll)


def _i16(value: float, what: str) -> int:
    raw = int(round(value))
    if not -32768 <= raw <= 32767:
        raise EncodeError(f"bno08x-rvc: {what} {value} does not fit a 16-bit field")
    return raw


def bno08x_rvc_frame(index: int, quaternion_xyzw: Sequence[float], acceleration_xyz: Sequence[float]) -> bytes:
    """One UART-RVC frame: index (mod 256), the orientation as yaw, pitch, roll in 0.01°, the
    acceleration (m/s², sensor frame) in mg, 3 reserved zero bytes, the checksum."""
    angles = rvc_euler_deg(quaternion_xyzw)
    mg = [float(a) / RVC_STANDARD_GRAVITY * 1000.0 for a in acceleration_xyz]
    body = struct.pack("<Bhhhhhh", index & 0xFF,
                       *(_i16(a / RVC_ANGLE_UNIT_DEG, "angle") for a in angles),
                       *(_i16(a, "acceleration (mg)") for a in mg)) + bytes(3)
    return RVC_SYNC + body + bytes([sum(body) & 0xFF])


# --- SlimeVR: the connection between a tracker and its server ------------------------------------
# (../shared/reference/protocols.md; the layouts protocols.md does not give are the SlimeVR
# server's and firmware's, as their packet definitions read them.)

SLIMEVR_SERVER_HEARTBEAT = 1   # server -> tracker: u32 1 | u64 number; answered with type 0
SLIMEVR_PING = 10              # server -> tracker: ... | i32 ping id; the tracker echoes it whole
SLIMEVR_BATTERY = 12           # tracker -> server: f32 voltage, f32 level (0..1)
SLIMEVR_SENSOR_INFO = 15       # tracker: u8 id, u8 state, u8 IMU type; server: u32 15 | u8 id | u8 state
SLIMEVR_FEATURE_FLAGS = 22     # both ways: header, then flag bytes, bit n in byte n // 8
SLIMEVR_SERVER_FEATURE_BUNDLES = 0  # the server's flag bit: it parses bundles (type 100)
SLIMEVR_SENSOR_OK = 1          # sensor state: working


def slimevr_feature_flags(number: int, flags: bytes = b"\x00") -> bytes:
    """A tracker's feature flags (type 22): it repeats them until the server answers with its own."""
    return slimevr_packet(SLIMEVR_FEATURE_FLAGS, number, bytes(flags))


def slimevr_sensor_info(number: int, sensor_id: int, state: int = SLIMEVR_SENSOR_OK,
                        imu_type: int = 0) -> bytes:
    """A tracker's sensor info (type 15), repeated every second until the server acknowledges the
    state."""
    return slimevr_packet(SLIMEVR_SENSOR_INFO, number, struct.pack(">BBB", sensor_id, state, imu_type))


def slimevr_battery(number: int, voltage: float, level: float) -> bytes:
    """A tracker's battery (type 12): volts and the charge 0..1."""
    return slimevr_packet(SLIMEVR_BATTERY, number, struct.pack(">ff", voltage, level))


def slimevr_server_message(datagram: bytes) -> Tuple[int, Optional[int], bytes]:
    """(type, packet number or None, body) of a datagram a server sends a tracker. The handshake
    reply (first byte 3) and the sensor info acknowledgement (type 15) carry no packet number;
    everything else is u32 type | u64 number | body. EncodeError when it is too short to be one."""
    data = bytes(datagram)
    if data[:1] == bytes([SLIMEVR_HANDSHAKE]):
        return SLIMEVR_HANDSHAKE, None, data[1:]
    if len(data) >= 6 and struct.unpack(">I", data[:4])[0] == SLIMEVR_SENSOR_INFO:
        return SLIMEVR_SENSOR_INFO, None, data[4:]
    if len(data) < 12:
        raise EncodeError(f"slimevr: a server packet has a 12-byte header, got {len(data)} bytes")
    packet_type, number = struct.unpack(">IQ", data[:12])
    return packet_type, number, data[12:]


def slimevr_has_flag(flags: bytes, bit: int) -> bool:
    """Whether feature flag `bit` is set in flag bytes (bit n in byte n // 8, at 1 << n % 8)."""
    return bit // 8 < len(flags) and bool(flags[bit // 8] & (1 << bit % 8))


def slimevr_split_bundle(datagram: bytes) -> Optional[list]:
    """A bundle's inner packets as packets of their own, each with the bundle's packet number (what
    a tracker sends when its server does not take bundles); None if it is not a bundle."""
    data = bytes(datagram)
    if len(data) < 12 or struct.unpack(">I", data[:4])[0] != SLIMEVR_BUNDLE:
        return None
    header, pos, out = data[4:12], 12, []
    while pos + 2 <= len(data):
        (length,) = struct.unpack(">H", data[pos:pos + 2])
        inner = data[pos + 2:pos + 2 + length]
        out.append(inner[:4] + header + inner[4:])
        pos += 2 + length
    return out
