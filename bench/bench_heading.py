# SPDX-License-Identifier: GPL-3.0-or-later
"""Sensors without a shared north (issue 12, docs/calibration.md "Sensors without a shared
north"): the main-case accuracy figures, each beside its baseline measured in the same run.

    PYTHONPATH=build/python python3 bench/bench_heading.py [--minutes 10] [--seed 3] [--json out.json]

Per motion (the CMU walk 131_01 from ../shared/data, and the built-in performance), looped to
--minutes, 16 sensors, 20 deg mounts, 0.5 deg noise, a 2 s T-pose prelude, every sensor's world
turned by its own angle in +-180 deg and drifting at its own rate up to 2 deg/min
(--heading-spread 180 --drift 2 --drift-per-sensor), with --imu, with --imu but its gyros
dropped (accelerations only, as SlimeVR's accel packets and BNO08x-RVC frames: the rates come from
the orientations), without --imu, and without --imu with the guided step after the T-pose
(--prelude tpose:2+nsquat, convert --guided-step nsquat; offline only, so no causal row):

- per-sensor: what `convert --worlds per-sensor` does (worlds.estimate_worlds, Worlds.apply, the
  solve), unrestricted (--no-limits) and restricted;
- shared: the same take solved as one world (`--worlds shared`, today's solve);
- one world: the same motion simulated with one shared, non-drifting world, restricted (the
  restricted goal is this + 0.5 deg);
- causal: causal_worlds.CausalWorlds fed frame by frame in Python (what a live session runs per
  tick; not over UDP), unrestricted; its mean time per frame.

Limb-direction error after one global rotation (evaluate.py) over the last minute: mean and worst
(the largest error of any compared bone in any frame). Goals: per-sensor with --imu mean <= 1.5,
worst <= 10, restricted <= one world + 0.5; without --imu mean <= 3; causal mean <= 2.5.
"""
import argparse
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
WALK = os.path.join(ROOT, "..", "shared", "data", "cmu_bvh", "131_01.bvh")

parser = argparse.ArgumentParser(prog="bench_heading.py")
parser.add_argument("--minutes", type=float, default=10.0)
parser.add_argument("--seed", type=int, default=3, help="the simulator's (not one the method was developed on)")
parser.add_argument("--motions", default="walk,performance")
parser.add_argument("--no-causal", dest="causal", action="store_false")
parser.add_argument("--cases", default="imu,no-gyros,orientations,guided",
                    help="imu (accelerometers and gyros), no-gyros (accelerations only, as SlimeVR's "
                         "accel packets and BNO08x-RVC: the rates from the orientations), orientations, "
                         "guided (orientations, with the guided step nsquat after the T-pose)")
parser.add_argument("--json")
args = parser.parse_args()
sys.path.insert(0, os.path.join(ROOT, "build", "python"))

from microcap import evaluate, load_skeleton, worlds as worlds_module  # noqa: E402
from microcap.causal_worlds import CausalWorlds  # noqa: E402
from microcap.bvh import read_bvh  # noqa: E402
from microcap.calibration import calibrate  # noqa: E402
from microcap.frames import frames_from_take  # noqa: E402
from microcap.performance import performance_bvh  # noqa: E402
from microcap.simulate import SimulationOptions, simulate_to_take  # noqa: E402
from microcap.solver import solve  # noqa: E402
from microcap.take import read_take  # noqa: E402

LAST_S = 60.0


def last_minute(skeleton, frames, cal, truth, restrict):
    solved = solve(skeleton, cal, frames, restrict=restrict)
    times = frames.start_s + frames.times
    keep = times >= times[-1] - LAST_S
    s = evaluate.summary(evaluate.bone_direction_errors(skeleton, solved["world_rotations"][keep],
                                                        truth, times=times[keep]))
    return {"mean": s["mean"], "worst": s["worst"]}


def simulate(motion, duration_s, workdir, name, step=None, **extra):
    loops = max(1, int(math.ceil(args.minutes * 60.0 / duration_s)))
    options = dict(rate_hz=100, prelude="tpose:2" + (f"+{step}" if step else ""),
                   prelude_rig="hanim/loa1", mount_deg=20,
                   noise_deg=0.5, seed=args.seed, loop=loops)
    options.update(extra)
    path = os.path.join(workdir, f"{name}.mctake")
    truth = simulate_to_take(motion, SimulationOptions(**options), path)
    return frames_from_take(read_take(path)), truth


def run_case(skeleton, motion, duration_s, imu, workdir, name, gyros=True, step=None):
    row = {}
    t0 = time.perf_counter()
    frames, truth = simulate(motion, duration_s, workdir, name, step, imu=imu, heading_spread_deg=180,
                             drift_deg_per_min=2.0, drift_per_sensor=True)
    if imu and not gyros:
        frames.angular_rates = np.full_like(frames.angular_rates, np.nan)
    row["minutes"] = len(frames.times) * frames.frame_time / 60.0
    row["sensors"] = len([s for s in frames.segments if s])
    t1 = time.perf_counter()
    worlds = worlds_module.estimate_worlds(skeleton, frames, "tpose", step=step)
    row["estimate_s"] = time.perf_counter() - t1
    turned = worlds.apply(frames)
    row["per-sensor"] = last_minute(skeleton, turned, worlds.calibration, truth, restrict=False)
    row["per-sensor restricted"] = last_minute(skeleton, turned, worlds.calibration, truth, restrict=True)
    shared_cal = calibrate(skeleton, frames, "tpose")
    row["shared"] = last_minute(skeleton, frames, shared_cal, truth, restrict=False)
    row["shared restricted"] = last_minute(skeleton, frames, shared_cal, truth, restrict=True)
    one, one_truth = simulate(motion, duration_s, workdir, name + "-one", step, imu=imu)
    row["one world restricted"] = last_minute(skeleton, one, calibrate(skeleton, one, "tpose"),
                                              one_truth, restrict=True)
    if args.causal and not step:
        assigned = frames.assigned(skeleton)
        t2 = time.perf_counter()
        live = CausalWorlds(skeleton, assigned.segments, "tpose", rate_hz=1.0 / assigned.frame_time,
                            names=assigned.names)
        corrected = assigned.select(range(len(assigned.segments)))
        corrected.readings = live.run(assigned)
        row["causal_ms_per_frame"] = 1e3 * (time.perf_counter() - t2) / len(assigned.times)
        row["causal"] = (last_minute(skeleton, corrected, live.calibration, truth, restrict=False)
                         if live.calibrated else {"mean": math.nan, "worst": math.nan, "error": live.error})
    row["total_s"] = time.perf_counter() - t0
    return row


def main():
    skeleton = load_skeleton("hanim/loa1")
    motions = []
    for which in args.motions.split(","):
        if which == "walk":
            if not os.path.isfile(WALK):
                print(f"skipping the CMU walk: {os.path.abspath(WALK)} is missing", file=sys.stderr)
                continue
            bvh = read_bvh(WALK)
            motions.append(("CMU walk 131_01", WALK, bvh.frame_time * len(bvh.motion)))
        elif which == "performance":
            bvh = performance_bvh()
            motions.append(("built-in performance", bvh, bvh.frame_time * len(bvh.motion)))
    results = {}
    with tempfile.TemporaryDirectory() as workdir:
        for label, motion, duration in motions:
            cases = {"imu": (True, True, "with --imu"),
                     "no-gyros": (True, False, "with --imu, accelerations only (no gyros)"),
                     "orientations": (False, False, "without --imu"),
                     "guided": (False, False, "without --imu, guided step nsquat")}
            for case in args.cases.split(","):
                imu, gyros, words = cases[case]
                key = f"{label}, {words}"
                row = run_case(skeleton, motion, duration, imu, workdir, f"m{len(results)}", gyros,
                               "nsquat" if case == "guided" else None)
                results[key] = row
                print(f"\n{key}: {row['minutes']:.1f} min, {row['sensors']} sensors, estimate "
                      f"{row['estimate_s']:.0f} s"
                      + (f", causal {row['causal_ms_per_frame']:.2f} ms per frame" if "causal" in row else ""),
                      flush=True)
                for name in ("per-sensor", "per-sensor restricted", "causal", "shared",
                             "shared restricted", "one world restricted"):
                    if name in row:
                        print(f"  {name:24s} mean {row[name]['mean']:6.2f} deg, worst "
                              f"{row[name]['worst']:6.1f} deg", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
