# SPDX-License-Identifier: GPL-3.0-or-later
"""Live session benchmark (blender -b): 17 sensors at 100 Hz streamed over UDP by the simulator
(another process, the CMU walk 131_01 looped, a 2 s T-pose first) into a live session on the
H-Anim reference armature, for SECONDS (default 60). The timer function is called by this
script at the scene's frame rate (blender -b runs no timers while a script runs), as Blender's
timer loop would. Reports the latency from a sample's arrival (the source's steady-clock stamp)
to its bone being set (median, p99), and the work per tick (median, p99, max; the tick that
calibrates is reported apart). Goal: p99 work per tick under 2 ms. Two sessions in the same run:
a suit sharing one world, then one whose sensors each have their own heading and drift (the
per-sensor heading estimator calibrating after the pose, then following the drift every tick),
whose pose is also compared with the truth over the last minute (unrestricted; the live figure of
docs/calibration.md section 7 is `--sessions shared:shared:60,own:shared:120,own:per-sensor:600`:
10 minutes streamed in real time, beside the same suit solved as one world).

    blender -b --factory-startup --python bench/bench_live.py -- [--seconds 60] [--fps 60] \
        [--build build/python] [--sessions shared:shared,own:per-sensor] [--json out.json]
"""
import argparse
import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
PROJECT = os.path.dirname(HERE)
argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
parser = argparse.ArgumentParser(prog="bench_live.py")
parser.add_argument("--seconds", type=float, default=60.0)
parser.add_argument("--fps", type=int, default=60)
parser.add_argument("--build", default=os.path.join(PROJECT, "build", "python"))
parser.add_argument("--motion", default=os.path.normpath(os.path.join(PROJECT, "..", "shared", "data",
                                                                      "cmu_bvh", "131_01.bvh")))
parser.add_argument("--sessions", default="shared:shared,own:per-sensor",
                    help="the sessions to run, in order, each SUIT:WORLDS[:SECONDS]: SUIT shared (one "
                         "world) or own (each sensor its own heading and drift, with accelerometers), "
                         "WORLDS the live session's choice (auto, shared, per-sensor; "
                         "per-sensor-reference: per-sensor with the estimator's reference path, "
                         "LiveWorlds(reference=True), the baseline in the same run)")
parser.add_argument("--no-truth", dest="truth", action="store_false",
                    help="do not trace the own-heading sessions' poses to compare with the truth "
                         "(the trace itself costs work per tick)")
parser.add_argument("--parts", action="store_true",
                    help="also time the parts of each tick (perf_counter_ns around the functions a "
                         "tick calls: drain, the heading estimator's grid, updates and steps, the "
                         "solve, setting the bones): median / p99 / mean per part")
parser.add_argument("--json")
args = parser.parse_args(argv)

sys.path.insert(0, os.path.abspath(args.build))
sys.path.insert(0, os.path.join(PROJECT, "addon"))
sys.path.insert(0, os.path.join(PROJECT, "tests", "blender"))
sys.path.insert(0, HERE)

import bpy  # noqa: E402
import microcap  # noqa: E402
import numpy as np  # noqa: E402

from microcap.simulate import DEFAULT_SENSORS  # noqa: E402
from microcap_blender import armature, live  # noqa: E402
from live_support import drive, python_for_microcap, start_sender, trace_errors  # noqa: E402
from tick_parts import TickParts, print_summary  # noqa: E402

if not os.path.isfile(args.motion):
    print(f"bench_live: SKIPPED: {args.motion} is missing (real test data beside the project)")
    sys.exit(0)
if python_for_microcap() is None:
    print("bench_live: SKIPPED: no Python of Blender's version with numpy to run the simulator in")
    sys.exit(0)

SENSORS = dict(DEFAULT_SENSORS, LHipJoint="sacrum")   # 17: every LOA-1 segment
assignment = {i: seg for i, seg in enumerate(SENSORS.values())}
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = args.fps, 1.0
FIND_S = 20.0   # per-sensor worlds: the motion after the pose that finds each sensor's heading


def run(suit: str, worlds: str, seconds: float) -> dict:
    """One live session on a suit sharing one world (magnetometers) or with each sensor's own
    heading in ±180° and drift, with accelerometers (suit "own"; solved per sensor, the
    estimator calibrates FIND_S after the pose, then follows the drift every tick; its pose is
    compared with the truth over the last minute, unrestricted)."""
    reference = worlds == "per-sensor-reference"
    worlds = "per-sensor" if reference else worlds
    arm = armature.create_hanim_armature()
    own = suit == "own"
    traced = own and args.truth
    status = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim", assignment,
                             worlds=worlds, trace=traced, restrict=not own)
    loops = int(np.ceil((seconds + 4 + (FIND_S if own else 0)) / 8.2))
    tmp = tempfile.mkdtemp()
    truth_path = os.path.join(tmp, "truth.npz")
    extra = dict(heading_spread_deg=180, drift_deg_per_min=2, drift_per_sensor=True, imu=True) if own else {}
    sender = start_sender(args.motion, status["local_port"], truth_path, rate_hz=100,
                          prelude="tpose:2", prelude_rig="hanim/loa1", seed=7, loop=loops,
                          sensors=SENSORS, noise_deg=0.3, **extra)
    parts = TickParts(patch=args.parts)   # process CPU per tick (and with --parts, its parts)
    timed_tick = parts.tick(live.tick)
    try:
        drive(live.tick, 60.0, args.fps, until=lambda: any(s["samples"] for s in live.live_status()["sensors"]))
        drive(live.tick, 1.2, args.fps)
        live.calibrate_now("tpose", 0.9, find_headings_s=FIND_S)
        if reference and live._session.solver.tracker is not None:
            # the estimator as before the lean grid: numpy's grid, a step every tick, the
            # pure-Python reference steps (LiveWorlds(reference=True))
            live._session.solver.tracker.reference = live._session.solver.tracker.estimator.reference = True
        st = live.live_status()
        if not st["calibrated"]:
            raise SystemExit(f"bench_live: calibration failed: {st['message']}")
        calibration_tick_ms = max(live._session.work_ns) * 1e-6 if live._session.work_ns else 0.0
        if live._session.finding_due_ns is not None:
            live._session.work_ns.clear()
            drive(live.tick, FIND_S + 10, args.fps, until=lambda: live.live_status()["finding_headings_s"] is None)
            st = live.live_status()
            if not st["message"].startswith("found"):
                raise SystemExit(f"bench_live: per-sensor headings not found: {st['message']}")
            calibration_tick_ms = max(live._session.work_ns) * 1e-6
        live._session.work_ns.clear()
        live._session.latencies_ns.clear()
        if traced:
            live._session.trace.clear()
        last_minute = []

        def keep_last_minute(_k):   # the trace of the last 60 s only, so a long run stays small
            trace = live._session.trace
            if trace and len(trace) > 2 * 60 * args.fps:
                del trace[:len(trace) - 60 * args.fps]

        parts.clear()
        t0 = time.monotonic()
        ticks = drive(timed_tick, seconds, args.fps, after_tick=keep_last_minute if traced else None)
        elapsed = time.monotonic() - t0
        final = live.live_status()
        if traced:
            end_ns = live._session.trace[-1]["set_ns"]
            last_minute = [t for t in live._session.trace if t["set_ns"] >= end_ns - 60e9]
    finally:
        parts.restore()
        sender.kill()
        sender.wait()
        live.stop_live()
    lat, work = final["latency_ms"], final["work_ms"]
    rates = [s["rate_hz"] for s in final["sensors"]]
    result = {
        "suit": suit, "worlds": worlds + ("-reference" if reference else ""), "sensors": len(final["sensors"]), "rate_hz_min": min(rates),
        "seconds": round(elapsed, 1), "fps": args.fps, "ticks": ticks, "blender": bpy.app.version_string,
        "python": sys.version.split()[0],
        "latency_ms": {k: lat[k] for k in ("median", "p99", "max", "count")},
        "work_per_tick_ms": {k: work[k] for k in ("median", "p99", "max", "count")},
        "cpu_per_tick_ms": parts.summary()["cpu"], "thread_cpu_per_tick_ms": parts.summary()["thread"],
        "calibration_tick_ms": calibration_tick_ms,
        "missing": sum(s["missing"] for s in final["sensors"]),
    }
    if traced:
        s, compared = trace_errors(last_minute, truth_path, microcap.load_skeleton())
        result["last_minute_deg"] = {"mean": s["mean"], "worst": s["worst"], "ticks": compared}
    print(f"bench_live, {'own-heading' if own else 'shared-world'} suit, worlds {result['worlds']}: {result['sensors']} sensors at {min(rates):.0f}+ Hz for "
          f"{elapsed:.0f} s, {ticks} ticks at {args.fps} fps (Blender {result['blender']}, Python "
          f"{result['python']})")
    print(f"  latency arrival -> bone set: median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms, "
          f"max {lat['max']:.1f} ms over {lat['count']} samples")
    print(f"  work per tick: median {work['median']:.3f} ms, p99 {work['p99']:.3f} ms, max "
          f"{work['max']:.2f} ms (goal p99 < 2 ms: {'met' if work['p99'] < 2 else 'NOT met'}); "
          f"calibrating tick {calibration_tick_ms:.1f} ms")
    c = result["cpu_per_tick_ms"]
    h = result["thread_cpu_per_tick_ms"]
    print(f"  process CPU per tick: median {c['median']:.3f} ms, p99 {c['p99']:.3f} ms, mean {c['mean']:.3f} ms; "
          f"the tick's thread alone: median {h['median']:.3f} ms, p99 {h['p99']:.3f} ms")
    if args.parts:
        result["parts_ms"] = parts.summary()
        print("  the tick's parts (wall clock, inclusive; grid, offsets, bones, rest exclusive):")
        print_summary(result["parts_ms"], "    ")
    if traced:
        e = result["last_minute_deg"]
        print(f"  unrestricted, against the truth over the last minute ({e['ticks']} ticks): limb "
              f"directions mean {e['mean']:.2f} deg, worst {e['worst']:.1f} deg (goal mean <= 2.5)")
    return result


sessions = []
for token in args.sessions.split(","):
    suit, worlds, *rest = token.split(":")
    sessions.append((suit, worlds, float(rest[0]) if rest else args.seconds))
results = [run(*session) for session in sessions]
if len(results) >= 2:
    a = results[0]["work_per_tick_ms"]
    for r in results[1:]:
        b = r["work_per_tick_ms"]
        print(f"  {r['suit']}:{r['worlds']} against {results[0]['suit']}:{results[0]['worlds']} in the "
              f"same run: work per tick median {b['median'] / a['median']:.2f}x, p99 {b['p99'] / a['p99']:.2f}x")
        a_cpu, b_cpu = results[0]["cpu_per_tick_ms"], r["cpu_per_tick_ms"]
        a_th, b_th = results[0]["thread_cpu_per_tick_ms"], r["thread_cpu_per_tick_ms"]
        print(f"  {'':{len(r['suit'] + r['worlds']) + 1}s} process CPU per tick median "
              f"{b_cpu['median'] / a_cpu['median']:.2f}x, p99 {b_cpu['p99'] / a_cpu['p99']:.2f}x; thread CPU "
              f"median {b_th['median'] / a_th['median']:.2f}x, p99 {b_th['p99'] / a_th['p99']:.2f}x")
result = results[0] if len(results) == 1 else {"runs": results}
if args.json:
    with open(args.json, "w") as f:
        json.dump(result, f, indent=1)
