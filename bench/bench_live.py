# SPDX-License-Identifier: GPL-3.0-or-later
"""Live session benchmark (blender -b): 17 sensors at 100 Hz streamed over UDP by the simulator
(another process, the CMU walk 131_01 looped, a 2 s T-pose first) into a live session on the
H-Anim reference armature, for SECONDS (default 60). The timer function is called by this
script at the scene's frame rate (blender -b runs no timers while a script runs), as Blender's
timer loop would. Reports the latency from a sample's arrival (the source's steady-clock stamp)
to its bone being set (median, p99), and the work per tick (median, p99, max; the tick that
calibrates is reported apart). Goal: p99 work per tick under 2 ms.

    blender -b --factory-startup --python bench/bench_live.py -- [--seconds 60] [--fps 60] \
        [--build build/python] [--json out.json]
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
parser.add_argument("--json")
args = parser.parse_args(argv)

sys.path.insert(0, os.path.abspath(args.build))
sys.path.insert(0, os.path.join(PROJECT, "addon"))
sys.path.insert(0, os.path.join(PROJECT, "tests", "blender"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from microcap.simulate import DEFAULT_SENSORS  # noqa: E402
from microcap_blender import armature, live  # noqa: E402
from live_support import drive, python_for_microcap, start_sender  # noqa: E402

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
arm = armature.create_hanim_armature()
status = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim", assignment)
loops = int(np.ceil((args.seconds + 4) / 8.2))
tmp = tempfile.mkdtemp()
sender = start_sender(args.motion, status["local_port"], os.path.join(tmp, "truth.npz"), rate_hz=100,
                      prelude="tpose:2", prelude_rig="hanim/loa1", seed=7, loop=loops,
                      sensors=SENSORS, noise_deg=0.3)
try:
    drive(live.tick, 10.0, args.fps, until=lambda: any(s["samples"] for s in live.live_status()["sensors"]))
    live.start_calibration("tpose", countdown_s=1.2)
    drive(live.tick, 3.0, args.fps, until=lambda: live.live_status()["calibrated"])
    st = live.live_status()
    if not st["calibrated"]:
        raise SystemExit(f"bench_live: calibration failed: {st['message']}")
    calibration_tick_ms = max(live._session.work_ns) * 1e-6
    live._session.work_ns.clear()
    live._session.latencies_ns.clear()
    t0 = time.monotonic()
    ticks = drive(live.tick, args.seconds, args.fps)
    elapsed = time.monotonic() - t0
    final = live.live_status()
finally:
    sender.kill()
    sender.wait()
    live.stop_live()

lat, work = final["latency_ms"], final["work_ms"]
rates = [s["rate_hz"] for s in final["sensors"]]
result = {
    "sensors": len(final["sensors"]), "rate_hz_min": min(rates), "seconds": round(elapsed, 1),
    "fps": args.fps, "ticks": ticks, "blender": bpy.app.version_string,
    "python": sys.version.split()[0],
    "latency_ms": {k: lat[k] for k in ("median", "p99", "max", "count")},
    "work_per_tick_ms": {k: work[k] for k in ("median", "p99", "max", "count")},
    "calibration_tick_ms": calibration_tick_ms,
    "missing": sum(s["missing"] for s in final["sensors"]),
}
print(f"bench_live: {result['sensors']} sensors at {min(rates):.0f}+ Hz for {elapsed:.0f} s, "
      f"{ticks} ticks at {args.fps} fps (Blender {result['blender']}, Python {result['python']})")
print(f"  latency arrival -> bone set: median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms, "
      f"max {lat['max']:.1f} ms over {lat['count']} samples")
print(f"  work per tick: median {work['median']:.3f} ms, p99 {work['p99']:.3f} ms, max {work['max']:.2f} ms "
      f"(goal p99 < 2 ms: {'met' if work['p99'] < 2 else 'NOT met'}); calibrating tick {calibration_tick_ms:.1f} ms")
if args.json:
    with open(args.json, "w") as f:
        json.dump(result, f, indent=1)
