# SPDX-License-Identifier: GPL-3.0-or-later
"""The `microcap` command line. Each verb is a plain function, so tests and scripts call the same
code the terminal does; errors name the file and end with exit code 1 (2 for usage errors)."""
from __future__ import annotations

import argparse
import csv
import os
import sys

CSV_HEADER = ["frame", "time_s", "sensor", "qw", "qx", "qy", "qz"]


def decode_to_csv(protocol: str, path: str, out) -> dict:
    """Writes one CSV row per sample of a raw capture; returns the decoder's statistics.
    frame is the device's counter where it has one (else the sample's index), time_s the
    device's clock where it has one (else empty)."""
    from . import Decoder

    decoder = Decoder(protocol)
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_HEADER)
    index = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 16):
            s = decoder.feed(chunk)
            has_counter = (s["fields"] & 1) != 0
            has_time = (s["fields"] & 2) != 0
            for i in range(len(s["sensor_id"])):
                x, y, z, w = (float(c) for c in s["orientation"][i])
                writer.writerow([
                    int(s["counter"][i]) if has_counter[i] else index,
                    f"{s['device_time_s'][i]:.6f}" if has_time[i] else "",
                    int(s["sensor_id"][i]),
                    f"{w:.7f}", f"{x:.7f}", f"{y:.7f}", f"{z:.7f}",
                ])
                index += 1
    return decoder.stats


def describe_stats(path: str, stats: dict) -> str:
    dropped = ", ".join(f"{n} {k}" for k, n in stats["dropped"].items() if n) or "none"
    return (f"{path}: {stats['samples']} samples from {stats['frames']} frames "
            f"({stats['bytes']} bytes); dropped: {dropped}")


DATAGRAM_PROTOCOLS = {"slimevr"}  # a file of them has lost the datagram boundaries they need


def cmd_decode(args) -> int:
    if args.protocol in DATAGRAM_PROTOCOLS:
        print(f"microcap decode: {args.protocol} is a UDP datagram protocol; a raw file keeps no "
              f"datagram boundaries (record it into a take instead)", file=sys.stderr)
        return 1
    if not os.path.isfile(args.file):
        print(f"microcap decode: {args.file}: no such file", file=sys.stderr)
        return 1
    if args.csv:
        with open(args.csv, "w", newline="") as out:
            stats = decode_to_csv(args.protocol, args.file, out)
    else:
        stats = decode_to_csv(args.protocol, args.file, sys.stdout)
    print(describe_stats(args.file, stats), file=sys.stderr)
    return 0


def cmd_record(args) -> int:
    import time

    from . import Source
    from .take import TakeWriter

    source = Source(args.source)
    interactive = sys.stderr.isatty()
    started = time.monotonic()
    last_line = 0.0
    with TakeWriter(args.out, {"source": args.source}) as take:
        source_id = take.add_source(args.source, source.protocol)
        try:
            while args.duration is None or time.monotonic() - started < args.duration:
                take.append(source_id, source.drain())
                status = source.status()
                if status["state"] in ("finished", "failed"):
                    break
                if interactive and time.monotonic() - last_line > 0.5:
                    last_line = time.monotonic()
                    rate = sum(s["rate_hz"] for s in status["sensors"])
                    missing = sum(s["missing"] for s in status["sensors"])
                    errors = sum(n for k, n in status["decode"]["dropped"].items() if k != "garbage")
                    print(f"\r{take.samples_written} samples, {len(status['sensors'])} sensors, "
                          f"{rate:.0f} samples/s, {missing} missing, {errors} errors   ",
                          end="", file=sys.stderr, flush=True)
                time.sleep(0.01)
        except KeyboardInterrupt:
            pass
        source.close()
        take.append(source_id, source.drain())
        status = source.status()
    if interactive:
        print(file=sys.stderr)
    print(f"{args.out}: {take.samples_written} samples from {len(status['sensors'])} sensors "
          f"({status['state']}: {status['message'] or 'stopped'})", file=sys.stderr)
    return 1 if status["state"] == "failed" else 0


def build_parser() -> argparse.ArgumentParser:
    from . import protocols

    parser = argparse.ArgumentParser(prog="microcap", description="MicroCap: inertial motion capture.")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    names = sorted(protocols())
    d = verbs.add_parser("decode", help="decode a raw sensor capture into CSV",
                         description="Decodes a raw capture into CSV with the header "
                                     + ",".join(CSV_HEADER) + " (one row per sample).")
    d.add_argument("--protocol", required=True, choices=names,
                   help="; ".join(f"{k}: {v}" for k, v in sorted(protocols().items())))
    d.add_argument("file", help="the raw capture")
    d.add_argument("--csv", metavar="OUT", help="write here instead of standard output")
    d.set_defaults(run=cmd_decode)
    r = verbs.add_parser("record", help="record a take from a sensor source",
                         description="Records every sample of SOURCE (udp://HOST:PORT, "
                                     "serial:///dev/ttyUSB0?baud=N, file://PATH, each with "
                                     "?protocol=NAME) into a take file, committed every 100 ms.")
    r.add_argument("source")
    r.add_argument("--out", required=True, metavar="TAKE", help="the take file to create")
    r.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    r.set_defaults(run=cmd_record)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (OSError, ValueError) as exc:
        print(f"microcap {args.verb}: {exc}", file=sys.stderr)
        return 1
