# SPDX-License-Identifier: GPL-3.0-or-later
"""Soak: 32 sensors x 1000 Hz over UDP into `microcap record` for minutes on end:

    /usr/bin/python3 bench/bench_soak.py [--build build/python] [--minutes 10] [--sensors 32] [--rate 1000]
                                         [--writers native,python]

A sender process sends every sensor's sample per tick (--rate ticks a second, paced by the
clock, a burst every 10 ms; one MicroCap frame per 16 sensors) to 127.0.0.1; first for --baseline-s seconds to a bare
receiver (a Python socket reading and discarding each datagram: the baseline, in the same run),
then for --minutes to `microcap record`, once per --writers loop (native: the default; python: the
reference, `record --writer python`). Reported: samples sent and lost (sent but not in the
take; goal 0), the recorder's CPU in % of a core (goal < 10 %) and against the bare receiver's,
and its resident memory at minute 1 against the last minute (goal flat, within 5 %).
"""
import argparse
import os
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

SENDER = r"""
import sys, time, socket
sys.path.insert(0, sys.argv[1])
from microcap import _core
import numpy as np
port, sensors, rate, seconds = int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
groups = [np.arange(first, min(first + 16, sensors), dtype=np.uint32) for first in range(0, sensors, 16)]
qs = [np.tile(np.float32([0, 0, 0, 1]), (len(g), 1)) for g in groups]
tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
start, sent = time.monotonic(), 0
while True:
    due = int((time.monotonic() - start) * rate)
    if due >= seconds * rate:
        break
    while sent < due:
        for ids, q in zip(groups, qs):  # a frame holds at most 24 sensors: one datagram per 16
            tx.sendto(_core.encode_microcap_frame(sent & 0xFFFF, int(sent * 1e6 / rate) & 0xFFFFFFFF, ids, q),
                      ("127.0.0.1", port))
        sent += 1
    time.sleep(0.01)
print(sent)
"""

RECEIVER = r"""
import socket, sys
rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
rx.bind(("127.0.0.1", 0))
rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
print(rx.getsockname()[1], flush=True)
while True:
    rx.recv(65536)
"""


def proc_stat(pid):
    """(CPU seconds, resident bytes) of a process, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return cpu, int(fields[21]) * os.sysconf("SC_PAGE_SIZE")


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def send(build, port, args, seconds):
    return subprocess.Popen([sys.executable, "-c", SENDER, build, str(port), str(args.sensors),
                             str(args.rate), str(seconds)], stdout=subprocess.PIPE, text=True)


def main():
    p = argparse.ArgumentParser(prog="bench_soak.py")
    p.add_argument("--build", default=os.path.join(ROOT, "build", "python"))
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--sensors", type=int, default=32)
    p.add_argument("--rate", type=float, default=1000.0, help="frames (of every sensor) a second")
    p.add_argument("--baseline-s", type=float, default=20.0, help="seconds into the bare receiver")
    p.add_argument("--writers", default="native",
                   help="record's loops to soak, one after the other: native, python (the reference) "
                        "or both, comma-separated")
    args = p.parse_args()
    build = os.path.abspath(args.build)
    env = dict(os.environ, PYTHONPATH=build)

    # The baseline: a bare receiver on the same stream.
    receiver = subprocess.Popen([sys.executable, "-c", RECEIVER], stdout=subprocess.PIPE, text=True)
    port = int(receiver.stdout.readline())
    cpu0, _ = proc_stat(receiver.pid)
    sender = send(build, port, args, args.baseline_s)
    sender.communicate()
    bare_cpu = proc_stat(receiver.pid)[0] - cpu0
    receiver.kill()
    receiver.wait()
    bare_pct = 100 * bare_cpu / args.baseline_s
    print(f"bare receiver: {bare_pct:.2f} % of a core over {args.baseline_s:.0f} s", flush=True)

    for writer in args.writers.split(","):
        soak(build, env, args, writer, bare_pct)
    return 0


def soak(build, env, args, writer, bare_pct):
    """One recording of the stream through `record --writer WRITER`, and its figures."""
    with tempfile.TemporaryDirectory(prefix="microcap-soak-") as tmp:
        take = os.path.join(tmp, "soak.mctake")
        port = free_port()
        recorder = subprocess.Popen(
            [sys.executable, "-m", "microcap", "record", f"udp://127.0.0.1:{port}?protocol=microcap",
             "--out", take, "--writer", writer], env=env, stderr=subprocess.PIPE, text=True)
        while not os.path.exists(take):
            time.sleep(0.05)
        seconds = args.minutes * 60
        sender = send(build, port, args, seconds)
        started = time.monotonic()
        cpu_start, _ = proc_stat(recorder.pid)
        samples = []  # (seconds since start, CPU seconds, RSS)
        while sender.poll() is None:
            time.sleep(1.0)
            samples.append((time.monotonic() - started, *proc_stat(recorder.pid)))
        frames = int(sender.communicate()[0])
        time.sleep(1.0)
        end_cpu, end_rss = proc_stat(recorder.pid)
        elapsed = time.monotonic() - started
        recorder.terminate()
        _, err = recorder.communicate(timeout=120)
        db = sqlite3.connect(f"file:{take}?mode=ro", uri=True)
        stored = db.execute("SELECT count(*) FROM samples").fetchone()[0]
        db.close()
    sent = frames * args.sensors
    minute = min(60.0, seconds / 2)
    rss_first = next(r for t, c, r in samples if t >= minute)
    rss_last = samples[-1][2]
    pct = 100 * (end_cpu - cpu_start) / elapsed
    print(f"--writer {writer} (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print(err.strip().splitlines()[0] if err.strip() else "(no summary)")
    print(f"soak: {args.sensors} sensors x {args.rate:.0f} Hz for {args.minutes:g} min: {sent} samples "
          f"sent, {stored} in the take, {sent - stored} lost")
    print(f"recorder CPU: {pct:.2f} % of a core ({pct / bare_pct if bare_pct else float('nan'):.1f}x the "
          f"bare receiver's {bare_pct:.2f} %); goal < 10 %")
    print(f"recorder RSS: {rss_first / 2**20:.1f} MiB at {minute:.0f} s, {rss_last / 2**20:.1f} MiB at "
          f"the end ({100 * (rss_last - rss_first) / rss_first:+.1f} %); goal within 5 %", flush=True)


if __name__ == "__main__":
    sys.exit(main())
