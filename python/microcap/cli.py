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
    from ._core import Decoder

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
    from .record import cmd_record as record

    return record(args)


def parse_assignments(items) -> dict:
    from .record import parse_assignments as parse

    return parse(items)


def cmd_assign(args) -> int:
    """Sets which segment each sensor of a take is on, from arguments or a simulator's truth."""
    import json

    from .rig import load_skeleton
    from .take import assign_segments, read_take

    if args.auto:
        return _assign_auto(args)
    assignment = {}
    if args.truth:
        import numpy as np
        with np.load(args.truth) as truth:
            if "sensor_to_segment" not in truth.files:
                print(f"microcap assign: {args.truth}: not a simulator's ground truth (it has no "
                      f"sensor_to_segment)", file=sys.stderr)
                return 1
            assignment.update(json.loads(str(truth["sensor_to_segment"])))
    assignment.update(parse_assignments(args.pairs))
    if not assignment:
        for s in read_take(args.take)["sensors"].values():
            print(f"{s['name']} (id {s['sensor_key']}): {s['segment'] or 'not assigned'}")
        return 0
    segments = list(load_skeleton(args.rig).segment_names)
    for name, old, new in assign_segments(args.take, assignment, segments):
        print(f"{name}: {old or 'not assigned'} -> {new or 'not assigned'}", file=sys.stderr)
    return 0


def _assign_auto(args) -> int:
    """assign --auto: every sensor's segment from the pose and the motion after it."""
    from .auto_assign import AssignError, assign_take, report_lines

    if args.pairs or args.truth:
        print("microcap assign: --auto finds every sensor's segment; give no SENSOR=SEGMENT or "
              "--truth with it", file=sys.stderr)
        return 2
    segments = [s for s in args.segments.split(",") if s] if args.segments else None
    try:
        result = assign_take(args.take, rig=args.rig, pose=args.pose, segments=segments)
    except AssignError as exc:
        for line in report_lines(exc.result) if exc.result else []:
            print(line)
        print(f"microcap assign: {args.take}: {exc}", file=sys.stderr)
        return 1
    for line in report_lines(result):
        print(line)
    print(f"microcap assign: {args.take}: {len(result.assignment)} sensors assigned", file=sys.stderr)
    return 0


def cmd_convert(args) -> int:
    from .convert import ConvertError, ConvertOptions, convert

    import math

    if args.amount is not None and not 0.0 <= args.amount <= 1.0:
        print("microcap convert: --amount must lie in [0, 1]", file=sys.stderr)
        return 2
    for option, value in (("--heading", args.heading), ("--height", args.height), ("--rate", args.rate)):
        if value is not None and not math.isfinite(value):
            print(f"microcap convert: {option} {value}: expected a number", file=sys.stderr)
            return 2
    window = None
    if args.calibration_window:
        try:
            first, last = (float(v) for v in args.calibration_window.split(":"))
            if not 0 <= first < last:
                raise ValueError
            window = (first, last)
        except ValueError:
            print(f"microcap convert: --calibration-window {args.calibration_window}: expected "
                  f"START:END in seconds, START < END", file=sys.stderr)
            return 2
    lengths, nudges = {}, []
    for item in args.segment_length or []:
        segment, sep, metres = item.partition("=")
        try:
            lengths[segment] = float(metres)
        except ValueError:
            sep = ""
        if not sep or not segment:
            print(f"microcap convert: --segment-length {item}: expected SEGMENT=METRES", file=sys.stderr)
            return 2
    for item in args.nudge or []:
        try:
            sensor, rest = item.split("=", 1)
            axis, degrees = rest.split(":", 1)
            nudges.append((sensor, [float(v) for v in axis.split(",")], float(degrees)))
            if len(nudges[-1][1]) != 3 or not any(nudges[-1][1]):
                raise ValueError
        except ValueError:
            print(f"microcap convert: --nudge {item}: expected SENSOR=X,Y,Z:DEGREES (a non-zero "
                  f"axis in the segment's frame)", file=sys.stderr)
            return 2
    options = ConvertOptions(rig=args.rig, calibrate=args.calibrate, root_motion=args.root_motion,
                             filter_mode=args.filter,
                             amount=0.5 if args.amount is None else args.amount,
                             source=args.from_ or "auto", rate_hz=args.rate,
                             restrict=not args.no_limits, heading_deg=args.heading,
                             height=args.height,
                             assignment=parse_assignments([a for a in args.assign or [] if a != "auto"]),
                             auto_assign="auto" in (args.assign or []),
                             segment_lengths=lengths, nudges=nudges,
                             save_calibration=args.save_calibration, calibration_window_s=window,
                             worlds=args.worlds, guided_step=args.guided_step)
    interactive = sys.stderr.isatty()
    try:
        result = convert(args.input, args.out, options,
                         progress=(lambda m: print(m, file=sys.stderr, flush=True)) if interactive or args.verbose else None)
    except ConvertError as exc:
        print(f"microcap convert: {exc}", file=sys.stderr)
        return 1
    for warning in result.warnings:
        print(f"microcap convert: warning: {warning}", file=sys.stderr)
    m = result.motion
    print(f"{args.out}: {m.frame_count} frames of {m.joint_count} joints"
          + (f"; {result.frames_with_missing_sensors} frames held a missing sensor's segment"
             if result.frames_with_missing_sensors else "")
          + (f"; in {result.frames_limited} frames a joint was held at its limits by more than "
             f"10 deg (docs/calibration.md)" if result.frames_limited else ""), file=sys.stderr)
    return 0


def cmd_simulate(args) -> int:
    from .bvh import BvhError
    from .simulate import DEFAULT_SENSORS, SimulationError, SimulationOptions, check_options, run

    if not args.motion:
        print("microcap simulate: no --motion: playing the built-in performance (T-pose, walk, "
              "arm raise, squat, turn; 21 s)", file=sys.stderr)
    sensors = dict(DEFAULT_SENSORS)
    if args.sensor:
        sensors = {}
        for item in args.sensor:
            joint, _, segment = item.partition("=")
            segment = segment or DEFAULT_SENSORS.get(joint, "")
            if not joint or not segment:
                print(f"microcap simulate: --sensor {item}: no H-Anim segment known for joint "
                      f"'{joint}'; name it: --sensor {joint or 'JOINT'}=SEGMENT", file=sys.stderr)
                return 2
            sensors[joint] = segment
    options = SimulationOptions(rate_hz=args.rate, mount_deg=args.mount, noise_deg=args.noise,
                                drift_deg_per_min=args.drift, heading_deg=args.heading,
                                heading_spread_deg=args.heading_spread,
                                drift_per_sensor=args.drift_per_sensor, imu=args.imu,
                                motion_unit_m=args.motion_unit,
                                loss=args.loss, reorder=args.reorder, duplicate=args.duplicate,
                                jitter_ms=args.jitter,
                                prelude=args.prelude, seed=args.seed, sensors=sensors,
                                prelude_rig=None if args.prelude_rig == "none" else args.prelude_rig,
                                protocol=args.protocol, precision=args.precision or "float32",
                                bundle=args.bundle, loop=args.loop)
    if args.protocol == "vmc":  # a pose source: the solved pose itself, no sensors or faults
        return _simulate_vmc(args)
    try:
        check_options(options, args.to)  # options that do not go together: a usage error
    except SimulationError as exc:
        print(f"microcap simulate: {exc}", file=sys.stderr)
        return 2
    try:
        summary = run(args.motion or None, args.to, options, realtime=not args.fast, truth_path=args.truth,
                      progress=lambda m: print(m, file=sys.stderr, flush=True),
                      handshake_timeout_s=args.handshake_timeout)
    except (BvhError, SimulationError, OSError) as exc:
        print(f"microcap simulate: {exc}", file=sys.stderr)
        return 1
    print(f"sent {summary['frames_sent']} {args.protocol} "
          f"{'datagrams' if args.protocol == 'slimevr' else 'frames'} of {summary['sensors']} "
          f"sensors to {args.to} ({summary['frames_lost']} lost on purpose); ground truth in "
          f"{summary['truth']}", file=sys.stderr)
    if "tracker" in summary:  # slimevr: the connection as the tracker kept it
        t = summary["tracker"]
        print(f"tracker: {t['reconnects']} reconnects after {t['timeouts']} server time-outs, "
              f"{t['dropped_without_server']} datagrams dropped without a server, "
              f"{'bundles' if t['bundles'] else 'no bundles (the server allowed none)'}", file=sys.stderr)
    return 0


def _simulate_vmc(args) -> int:
    from .vmc_performer import simulate_vmc

    if args.motion:
        print("microcap simulate: --protocol vmc plays the built-in performance (no --motion yet)",
              file=sys.stderr)
        return 2
    try:
        summary = simulate_vmc(args.to, rate_hz=args.rate, realtime=not args.fast, truth_path=args.truth)
    except (ValueError, OSError) as exc:
        print(f"microcap simulate: {exc}", file=sys.stderr)
        return 1
    print(f"sent {summary['frames_sent']} vmc bundles of {summary['sensors']} bones to {args.to}; "
          f"ground truth in {summary['truth']}", file=sys.stderr)
    return 0


def describe_device(d: dict) -> str:
    """One line per device: kind, VID:PID, its own name, where it is, and a URL to try."""
    ident = f"{d['vid']:04x}:{d['pid']:04x}" if d["vid"] or d["pid"] else "-"
    name = " ".join(p for p in (d["manufacturer"], d["product"]) if p) or d["description"]
    serial = f" serial {d['serial']}" if d["serial"] else ""
    line = f"{d['kind']:<6} {ident:<9} {name}{serial} ({d['path']})"
    if name != d["description"]:
        line += f"\n       {d['description']}"
    if d["url"]:
        line += f"\n       source: {d['url']}"
    return line


def cmd_devices(args) -> int:
    from . import _core

    scan = _core.scan_devices()
    for warning in scan["warnings"]:
        print(f"microcap devices: warning: {warning}", file=sys.stderr)
    if args.json:
        import json
        print(json.dumps(scan, indent=2))
        return 0
    if not scan["devices"]:
        print(f"No supported sensor devices found ({scan['usb_devices_seen']} USB devices seen).")
        return 0
    for d in scan["devices"]:
        print(describe_device(d))
    return 0


def cmd_import(args) -> int:
    from .importers import import_file
    from .take import TakeError

    from .importers import import_xsens_dot_csv

    try:
        entries = os.listdir(args.input) if os.path.isdir(args.input) else []
        csvs = sorted(os.path.join(args.input, e) for e in entries if e.lower().endswith(".csv"))
        if csvs and not any(e.lower().endswith(".xml") for e in entries):
            summary = import_xsens_dot_csv(csvs, args.out)  # a folder of DOT exports: one sensor each
        else:
            summary = import_file(args.input, args.out)
    except TakeError as exc:
        print(f"microcap import: {exc}", file=sys.stderr)
        return 1
    skipped = summary.get("skipped") or []
    print(f"{args.out}: imported {args.input}"
          + (f"; skipped {len(skipped)} unusable rows (first: {skipped[0]})" if skipped else ""),
          file=sys.stderr)
    return 0


def cmd_export(args) -> int:
    from .importers import export_csv
    from .take import TakeError

    try:
        export_csv(args.take, args.csv)
    except TakeError as exc:
        print(f"microcap export: {exc}", file=sys.stderr)
        return 1
    return 0


def cmd_repair(args) -> int:
    from .repair import describe_repair, repair_take

    if os.path.abspath(args.out) == os.path.abspath(args.take):
        print(f"microcap repair: --out must be a new file; {args.take} is never written", file=sys.stderr)
        return 2
    report = repair_take(args.take, args.out)
    print(describe_repair(args.take, args.out, report), file=sys.stderr)
    return 0


def info_of_source(url: str) -> int:
    """`microcap info file://PATH?protocol=NAME`: the capture read through a Source, as record
    and convert read it."""
    from ._core import Source

    if not url.startswith("file://"):
        print(f"microcap info: {url}: info reads files: a take, a raw capture, or "
              f"file://PATH?protocol=NAME; record a live source into a take first", file=sys.stderr)
        return 1
    sensors, samples = set(), 0
    with Source(url) as source:  # a file waits for its reader, so nothing is missed
        while True:
            source.wait(0.1)
            drained = source.drain()
            samples += len(drained["sensor_id"])
            sensors.update(drained["sensor_id"].tolist())
            status = source.status()
            if status["state"] in ("finished", "failed"):
                drained = source.drain()
                samples += len(drained["sensor_id"])
                sensors.update(drained["sensor_id"].tolist())
                break
    if status["state"] == "failed":
        print(f"microcap info: {url}: {status['message']}", file=sys.stderr)
        return 1
    stats = dict(status["decode"], samples=samples)
    print(describe_stats(url, stats).replace(": ", f": {source.protocol} capture, ", 1)
          + f"; sensors {sorted(sensors)}")
    if not samples:
        print(f"microcap info: {url}: no {source.protocol} samples in it", file=sys.stderr)
        return 1
    return 0


def cmd_info(args) -> int:
    """What a take or a raw capture holds."""
    from .take import TakeError, read_take

    if "://" in args.file:
        return info_of_source(args.file)
    try:
        take = read_take(args.file)
    except TakeError as exc:
        if "not a readable take" not in str(exc) and "not a MicroCap take" not in str(exc):
            print(f"microcap info: {exc}", file=sys.stderr)
            return 1
        take = None
    if take is not None:
        import numpy as np
        meta = take["meta"]
        print(f"{args.file}: MicroCap take, version {meta.get('version')}, created {meta.get('created_utc')}")
        for key, value in sorted(meta.items()):
            if key not in ("format", "version", "created_utc"):
                print(f"  {key}: {value}")
        for s in take["sensors"].values():
            n = len(s["arrival_ns"])
            # The device's own clock where it has one: a capture replayed fast arrives at once.
            device = s["device_time_s"]
            if n > 1 and np.all(np.isfinite(device)) and device[-1] > device[0]:
                span = float(device[-1] - device[0])
            else:
                span = (s["arrival_ns"][-1] - s["arrival_ns"][0]) * 1e-9 if n > 1 else 0.0
            rate = (n - 1) / span if span > 0 else 0.0
            bad = s["bad_orientations"]
            print(f"  sensor {s['name']!r} ({s['segment'] or 'no segment'}): {n} samples, "
                  f"{span:.2f} s, {rate:.1f} Hz, from {s['source_url']}"
                  + (f"; {bad} orientations not unit quaternions (read as NaN)" if bad else ""))
        return 0
    # A raw capture: try each byte-stream protocol and report the one that decodes.
    from . import decode
    best = None
    for protocol in ("xbus", "microcap", "bno08x-rvc"):
        s = decode(protocol, args.file)
        if best is None or s["stats"]["samples"] > best[1]["stats"]["samples"]:
            best = (protocol, s)
    protocol, s = best
    if not s["stats"]["samples"]:
        print(f"{args.file}: neither a take nor a capture of a known protocol", file=sys.stderr)
        return 1
    sensors = sorted(set(s["sensor_id"].tolist()))
    print(describe_stats(args.file, s["stats"]).replace(": ", f": {protocol} capture, ", 1)
          + f"; sensors {sensors}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from ._core import protocols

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
    v = verbs.add_parser("devices", help="list attached sensors and a source URL for each",
                         description="Lists USB devices of supported vendors, HID sensors (usage "
                                     "page 0x20) and serial ports, with a source URL to try.")
    v.add_argument("--json", action="store_true", help="print the whole scan as JSON")
    v.set_defaults(run=cmd_devices)
    r = verbs.add_parser("record", help="record a take from a sensor source",
                         description="Records every sample of SOURCE (udp://HOST:PORT, "
                                     "serial:///dev/ttyUSB0?baud=N, file://PATH, each with "
                                     "?protocol=NAME) into a take file, committed every 100 ms.")
    r.add_argument("source")
    r.add_argument("--out", required=True, metavar="TAKE", help="the take file to create")
    r.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C or SIGTERM)")
    r.add_argument("--assign", action="append", metavar="ID=SEGMENT",
                   help="the H-Anim segment the sensor with this protocol id is on (repeatable; "
                        "change it later with microcap assign)")
    r.add_argument("--writer", choices=("native", "python"), default="native",
                   help="the loop that writes the take: native (default) or the Python reference "
                        "(slower; for comparison, bench/bench_soak.py)")
    r.set_defaults(run=cmd_record)
    i = verbs.add_parser("import", help="turn a recording of another program into a take",
                         description="Imports Xsens DOT CSV, OpenSense/Xsens MTw text (a folder "
                                     "or its mapping .xml) or MVNX into a take.")
    i.add_argument("input")
    i.add_argument("--out", required=True, metavar="TAKE")
    i.set_defaults(run=cmd_import)
    e = verbs.add_parser("export", help="write a take's samples as CSV",
                         description="One row per sample: frame,time_s,sensor,qw,qx,qy,qz.")
    e.add_argument("take")
    e.add_argument("--csv", required=True, metavar="OUT")
    e.set_defaults(run=cmd_export)
    a = verbs.add_parser("assign", help="show or set which segment each sensor of a take is on",
                         description="Without pairs, lists the take's sensors and their segments. "
                                     "SENSOR=SEGMENT sets one (SENSOR: its name, its protocol id, "
                                     "or SOURCE:ID; an empty SEGMENT clears it); --truth takes the "
                                     "assignment a simulator wrote. Segments are the rig's (H-Anim "
                                     "names: pelvis, l_thigh, l_calf, ...).")
    a.add_argument("take")
    a.add_argument("pairs", nargs="*", metavar="SENSOR=SEGMENT")
    a.add_argument("--truth", metavar="FILE.truth.npz", help="a simulator's ground truth")
    a.add_argument("--rig", default="hanim/loa1", help="the rig whose segments are allowed")
    a.add_argument("--auto", action="store_true",
                   help="find every sensor's segment from the calibration pose and the motion "
                        "after it (walk and swing the arms); prints a confidence per sensor and "
                        "writes nothing when two sensors cannot be told apart")
    a.add_argument("--pose", default="tpose", help="with --auto: the rig pose held at the start")
    a.add_argument("--segments", metavar="SEG,SEG,...",
                   help="with --auto: the segments the suit's sensors are on (default the "
                        "16-sensor suit: pelvis, l5, c4, skull, arms, hands, legs, feet)")
    a.set_defaults(run=cmd_assign)
    c = verbs.add_parser("convert", help="solve a recording into an H-Anim motion (BVH or CSV)",
                         description="Calibrates and solves INPUT (a take, a raw capture "
                                     "file://PATH?protocol=NAME, MVNX, Xsens DOT CSV or an OpenSense "
                                     "folder/mapping .xml) into the H-Anim skeleton and writes "
                                     "OUTPUT: .bvh (Blender's BVH importer reads it) or .csv (one "
                                     "row per frame and joint: frame,time_s,joint,qw,qx,qy,qz,"
                                     "px,py,pz, H-Anim frame, metres). docs/calibration.md explains "
                                     "each step.")
    c.add_argument("input")
    c.add_argument("--out", required=True, metavar="OUTPUT", help="a .bvh or .csv file to write")
    c.add_argument("--rig", default="hanim/loa1", help="rig file or bundled rig name (default hanim/loa1)")
    c.add_argument("--calibrate", default="tpose", metavar="tpose|npose|none",
                   help="the static pose at the start of the take (a pose of the rig), or none to "
                        "take the straps as aligned with their segments (default tpose)")
    c.add_argument("--root-motion", default="none", choices=["foot-contact", "none"],
                   help="move the root so the planted foot stays put (default none; keep it off "
                        "for upper-body setups)")
    c.add_argument("--filter", default="off", choices=["off", "smooth", "predict"],
                   help="smooth (lags by amount x 100 ms) or predict (no lag on steady motion, "
                        "overshoots when it stops); default off")
    c.add_argument("--amount", type=float, metavar="A", help="filter amount in [0, 1] (default 0.5)")
    c.add_argument("--from", dest="from_", choices=["segments", "sensors"],
                   help="MVNX: the file's own solved segments (default) or its raw sensors")
    c.add_argument("--rate", type=float, metavar="HZ", help="output frame rate (default: the fastest sensor's)")
    c.add_argument("--heading", type=float, metavar="DEG",
                   help="the performer's heading in the sensors' world at calibration, if known "
                        "(default: estimated from the knees' motion)")
    c.add_argument("--worlds", default="auto", choices=["auto", "shared", "per-sensor"],
                   help="shared: the sensors share one north (a magnetometer in their fusion: "
                        "Xsens); per-sensor: each has its own heading, found at calibration and "
                        "followed through the take (SlimeVR, BNO08x); auto (default): per-sensor "
                        "where the protocol or the sensor says it has no magnetometer")
    c.add_argument("--guided-step", default="none", choices=["none", "nsquat"],
                   help="with per-sensor worlds: the guided step the performer did right after "
                        "the calibration pose (nsquat: arms down, a squat leaning forward with the "
                        "chin to the chest, up onto the toes, heels down, each held half a second; "
                        "docs/calibration.md); it pins every sensor's heading without relying on "
                        "the take's motion (for orientations-only suits)")
    c.add_argument("--height", type=float, metavar="M", help="the subject's height: scale the rig to it")
    c.add_argument("--segment-length", action="append", metavar="SEGMENT=METRES",
                   help="a measured segment length (l_thigh=0.43; repeatable), after --height")
    c.add_argument("--nudge", action="append", metavar="SENSOR=X,Y,Z:DEG",
                   help="turn one sensor's mounting by hand, about an axis of its segment's frame "
                        "(repeatable)")
    c.add_argument("--calibration-window", metavar="START:END",
                   help="the seconds of the take in which the pose is held (default: the stillest "
                        "second of the first ten)")
    c.add_argument("--save-calibration", action="store_true",
                   help="store the calibration in the input take (its calibrations table)")
    c.add_argument("--assign", action="append", metavar="SENSOR=SEGMENT|auto",
                   help="override the take's sensor-to-segment assignment (repeatable); auto: "
                        "find every sensor's segment from the pose and the motion after it, as "
                        "microcap assign --auto, without changing the input")
    c.add_argument("--no-limits", action="store_true",
                   help="do not restrict joints to the dynamics model's degrees of freedom")
    c.add_argument("--verbose", action="store_true", help="progress messages even when not on a terminal")
    c.set_defaults(run=cmd_convert)
    n = verbs.add_parser("info", help="what a take or a raw capture holds",
                         description="FILE: a take, a raw capture (its protocol guessed), or "
                                     "file://PATH?protocol=NAME as record and convert take it.")
    n.add_argument("file")
    n.set_defaults(run=cmd_info)
    p = verbs.add_parser("repair", help="save what can be read of a truncated or damaged take",
                         description="Reads every row SQLite can still read of TAKE (a copy of it: "
                                     "TAKE is never written) into the new take NEW, stepping over "
                                     "damaged pages, and says how much was saved.")
    p.add_argument("take")
    p.add_argument("--out", required=True, metavar="NEW", help="the take file to create")
    p.set_defaults(run=cmd_repair)
    s = verbs.add_parser("simulate", help="turn a recorded motion into the streams of a sensor suit",
                         description="Straps virtual IMUs on a BVH motion's segments and sends "
                                     "what they would, in the protocol asked (MicroCap frames, "
                                     "Xsens Xbus MTData2 of one sensor, or a SlimeVR tracker "
                                     "that shakes hands with the server first), with mounting "
                                     "offsets, noise, drift, heading, network faults and a "
                                     "calibration pose first as asked, in real time or --fast. "
                                     "The ground truth (segment and sensor orientations per "
                                     "sample, sensor id to segment, counters, the prelude pose) "
                                     "is written beside the output (.truth.npz). The poses are "
                                     "defined in microcap/simulate.py.")
    s.add_argument("--motion", metavar="FILE.bvh",
                   help="the motion (e.g. a CMU capture); default: the built-in performance "
                        "(microcap/performance.py: a T-pose hold, a walk, an arm raise, a squat "
                        "and a turn on the LOA-1 skeleton, 21 s, joints named as CMU's)")
    from .simulate import DEFAULT_SENSORS, PROTOCOLS as SIM_PROTOCOLS
    s.add_argument("--protocol", default="microcap", choices=list(SIM_PROTOCOLS),
                   help="; ".join(f"{k}: {v}" for k, v in SIM_PROTOCOLS.items())
                   + " (default microcap)")
    s.add_argument("--to", required=True, metavar="SINK",
                   help="udp://HOST:PORT, file://PATH or serial (a pseudo-terminal; its path is "
                        "printed)")
    s.add_argument("--sensor", action="append", metavar="JOINT[=SEGMENT]",
                   help="a BVH joint to strap a sensor on, and its H-Anim segment (known for "
                        "CMU joints); repeat for more; sensor ids follow this order (default: "
                        f"{len(DEFAULT_SENSORS)} CMU joints, pelvis to feet). xbus takes exactly one")
    s.add_argument("--precision", choices=["float32", "fp1220", "fp1632", "float64"],
                   help="xbus only: the Quaternion's number format (default float32)")
    s.add_argument("--bundle", action="store_true",
                   help="slimevr only: one bundle per instant instead of a packet per sensor")
    s.add_argument("--handshake-timeout", type=float, default=5.0, metavar="S",
                   help="slimevr: give up when the server has not answered in S seconds (default 5)")
    s.add_argument("--rate", type=float, default=100.0, help="samples per second (default 100)")
    s.add_argument("--mount", type=float, default=20.0, help="mounting offset size, degrees (default 20)")
    s.add_argument("--noise", type=float, default=0.0, help="orientation noise, degrees RMS")
    s.add_argument("--drift", type=float, default=0.0, help="heading drift, degrees per minute")
    s.add_argument("--heading", type=float, default=0.0, help="the sensor world's heading, degrees")
    s.add_argument("--heading-spread", type=float, default=0.0, metavar="DEG",
                   help="each sensor's world turned about the vertical by its own angle, uniform "
                        "in +-DEG (0 to 180; magnetometer-free IMUs); default 0: one shared world")
    s.add_argument("--drift-per-sensor", action="store_true",
                   help="each sensor's world drifts at its own rate, --drift times a factor "
                        "uniform in [-1, 1] (needs --drift)")
    s.add_argument("--imu", action="store_true",
                   help="accelerometers and gyroscopes too: the strap point's specific force "
                        "(gravity included) and the segment's angular rate, sensor frame, with "
                        "noise and bias, wherever the protocol carries them (microcap/imu_model.py)")
    s.add_argument("--motion-unit", type=float, metavar="M",
                   help="--imu: metres per BVH unit (default: guessed from the figure's height)")
    s.add_argument("--loss", type=float, default=0.0, help="fraction of frames lost")
    s.add_argument("--reorder", type=float, default=0.0, help="fraction of frames swapped with the next")
    s.add_argument("--duplicate", type=float, default=0.0, help="fraction of frames sent twice")
    s.add_argument("--jitter", type=float, default=0.0, metavar="MS",
                   help="each frame leaves up to MS milliseconds late, overtaken by later ones "
                        "that are due first (default 0)")
    s.add_argument("--prelude", metavar="tpose:S|npose:S|tpose:S+nsquat",
                   help="hold a calibration pose for S seconds first: tpose or npose as the "
                        "--prelude-rig defines them, or rest (the BVH's rest pose); +nsquat: "
                        "then the guided step (convert --guided-step nsquat; without --imu)")
    s.add_argument("--prelude-rig", default="hanim/loa1", metavar="RIG",
                   help="the rig whose tpose/npose the performer holds, segment by segment "
                        "(default hanim/loa1, what microcap convert calibrates against); 'none' "
                        "makes the poses from the BVH's rest pose, arms turned, legs as at rest")
    s.add_argument("--fast", action="store_true", help="as fast as possible instead of real time")
    s.add_argument("--truth", metavar="FILE",
                   help="where to write the ground truth (.npz; default: beside a file:// sink, "
                        "else microcap-simulation-truth.npz here)")
    s.add_argument("--loop", type=int, default=1, metavar="N",
                   help="play the motion N times, forward then backward (no jump where passes "
                        "meet; the prelude only once); default 1")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(run=cmd_simulate)
    return parser


def main(argv=None) -> int:
    import sqlite3

    from .take import TakeError

    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except BrokenPipeError:
        # Output cut short by a reader that had enough (`| head`): not an error of ours.
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except (OSError, ValueError, TakeError, sqlite3.Error) as exc:
        print(f"microcap {args.verb}: {exc}", file=sys.stderr)
        return 1
