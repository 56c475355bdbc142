# SPDX-License-Identifier: GPL-3.0-or-later
"""Seeds for take_fuzzer: small real takes written by microcap.TakeWriter (so the fuzzer starts
from the schema and values the recorder writes), with 512-byte pages to keep them a few KiB.
    PYTHONPATH=build/python python3 tests/fuzz/make_take_seeds.py OUT_DIR"""
import os
import sqlite3
import sys
import tempfile

import numpy as np

import microcap


def samples(n, sensor, fields):
    angle = np.arange(n) * 0.05 + sensor
    q = np.zeros((n, 4), np.float32)
    q[:, 2], q[:, 3] = np.sin(angle / 2), np.cos(angle / 2)
    return {
        "sensor_id": np.full(n, sensor, np.uint32), "fields": np.full(n, fields, np.uint32),
        "counter": np.arange(n, dtype=np.uint64), "device_time_s": np.arange(n) * 0.01,
        "arrival_ns": 10**9 + np.arange(n, dtype=np.int64) * 10**7, "orientation": q,
        "acceleration": np.tile(np.float32([0, 0, 9.81]), (n, 1)),
        "angular_rate": np.tile(np.float32([0.1, 0, 0]), (n, 1)), "status": np.full(n, 3, np.uint32),
    }


def packets(payloads, origins):
    offsets = np.cumsum([0] + [len(p) for p in payloads]).astype(np.uint64)
    return {"bytes": np.frombuffer(b"".join(payloads), np.uint8), "offsets": offsets,
            "arrival_ns": 10**9 + np.arange(len(payloads), dtype=np.int64), "origin": np.uint32(origins)}


def write(path, build):
    with microcap.TakeWriter(path, {"performer": "seed"}) as take:
        build(take)
    db = sqlite3.connect(path)
    db.execute("PRAGMA page_size = 512")
    db.execute("VACUUM")
    db.close()


def main(out):
    os.makedirs(out, exist_ok=True)

    def full(take):
        src = take.add_source("udp://127.0.0.1:6969?protocol=microcap", "microcap")
        take.append(src, samples(12, 0, 31))
        take.append(src, samples(5, 257, 1 | 2))
        frames = [b"MC\x01\x0c" + bytes(range(i, i + 14)) for i in range(4)]
        take.append_packets(src, packets(frames, [0, 1, 0, 1]))
        take.add_event("tpose", {"seconds": 2})

    def bare(take):
        take.add_source("file://x.bin?protocol=xbus", "xbus")

    def two_sources(take):
        a = take.add_source("serial:///dev/ttyUSB0?protocol=xbus", "xbus")
        b = take.add_source("hid://1234:5678", "hid-orientation")
        take.append(a, samples(6, 1, 1))
        take.append(b, samples(6, 0, 2 | 4))

    for name, build in (("full", full), ("bare", bare), ("two-sources", two_sources)):
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "seed.mctake")
            write(path, build)
            with open(path, "rb") as f, open(os.path.join(out, f"take-{name}"), "wb") as g:
                g.write(f.read())


if __name__ == "__main__":
    main(sys.argv[1])
