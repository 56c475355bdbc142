# SPDX-License-Identifier: GPL-3.0-or-later
"""Sensors that assign themselves (issue 14 item 2, docs/calibration.md §1): `microcap assign
TAKE --auto` on simulated takes whose 16 sensors carry their ids in random order.

    PYTHONPATH=build/python python3 bench/bench_assign.py [--seeds 20] [--first-seed 100] [--imu]

Per case (the built-in performance and the shared CMU walk 131_01, each with one shared world and
with --heading-spread 180 --drift 2 --drift-per-sensor), per seed: 20 deg mounts, 0.5 deg noise,
a 2 s T-pose prelude, the sensors' order drawn from the seed (simulate.shuffled_sensors), the
take's assignment cleared, then auto_assign.assign_take. Counts: right (every sensor on its
segment), refused (ambiguous, nothing written: the sensors named) and wrong, with the least
confidence seen; the baseline in the same run is the suit's default order (ids 0-15 as
simulate.DEFAULT_SENSORS, what a live session assumes), right when the drawn order happens to be
it. Seeds from 100 on were never used in development.
"""
import argparse
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
WALK = os.path.join(ROOT, "..", "shared", "data", "cmu_bvh", "131_01.bvh")

parser = argparse.ArgumentParser(prog="bench_assign.py")
parser.add_argument("--seeds", type=int, default=20)
parser.add_argument("--first-seed", type=int, default=100)
parser.add_argument("--imu", action="store_true", help="simulate accelerometers and gyros too")
args = parser.parse_args()

from microcap import auto_assign, simulate  # noqa: E402
from microcap.take import assign_segments, read_take  # noqa: E402


def one(motion, seed: int, spread: float, folder: str):
    sensors = simulate.shuffled_sensors(seed)
    options = simulate.SimulationOptions(sensors=sensors, mount_deg=20, noise_deg=0.5, seed=seed,
                                         prelude="tpose:2", prelude_rig="hanim/loa1",
                                         heading_spread_deg=spread, drift_deg_per_min=2 if spread else 0,
                                         drift_per_sensor=bool(spread), imu=args.imu)
    path = os.path.join(folder, f"take-{len(os.listdir(folder))}.mctake")
    truth = simulate.simulate_to_take(motion, options, path)
    names = {str(int(i)): f"sensor {int(i)}" for i in truth["sensor_ids"]}
    assign_segments(path, {n: "" for n in names.values()})
    expected = {f"sensor {int(i)}": str(s) for i, s in zip(truth["sensor_ids"], truth["segments"])}
    default = dict(zip(simulate.DEFAULT_SENSORS.values(), range(16)))
    baseline = all(default[s] == int(i) for i, s in zip(truth["sensor_ids"], truth["segments"]))
    start = time.monotonic()
    try:
        result = auto_assign.assign_take(path)
        wrong = {n: (s, expected[n]) for n, s in result.assignment.items() if s != expected[n]}
        outcome = f"wrong: (found, true) {wrong}" if wrong else "right"
        least = min(result.confidence.values())
    except auto_assign.AssignError as exc:
        outcome, least = f"refused: {exc}", min(exc.result.confidence.values()) if exc.result else 0.0
    seconds = time.monotonic() - start
    if outcome == "right":
        stored = {s["name"]: s["segment"] for s in read_take(path)["sensors"].values()}
        outcome = "right" if stored == expected else "wrong (not written)"
    return outcome, least, baseline, seconds


cases = [("built-in performance", None), ("CMU walk 131_01", WALK)]
if not os.path.isfile(WALK):
    print(f"bench_assign: {WALK} not found: the CMU walk is left out", file=sys.stderr)
    cases = cases[:1]
print(f"{args.seeds} seeds from {args.first_seed}, 16 sensors in random order, 20 deg mounts, "
      f"0.5 deg noise, T-pose prelude{', --imu' if args.imu else ''}")
print("| take | worlds | right | refused | wrong | least confidence (right) | baseline: default order right | s per take |")
print("|---|---|---|---|---|---|---|---|")
with tempfile.TemporaryDirectory() as folder:
    for label, motion in cases:
        for spread in (0.0, 180.0):
            counts = {"right": 0, "refused": 0, "wrong": 0}
            least_right, base, seconds = 1.0, 0, 0.0
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                outcome, least, baseline, took = one(motion, seed, spread, folder)
                counts[outcome.split(":")[0].split(" ")[0]] += 1
                if outcome == "right":
                    least_right = min(least_right, least)
                base += baseline
                seconds += took
                if outcome != "right":
                    print(f"  {label}, spread {spread:g}, seed {seed}: {outcome}", file=sys.stderr)
            worlds = "per-sensor, ±180°, drift" if spread else "shared"
            print(f"| {label} | {worlds} | {counts['right']}/{args.seeds} | {counts['refused']} | "
                  f"{counts['wrong']} | {least_right:.3f} | {base}/{args.seeds} | "
                  f"{seconds / args.seeds:.2f} |", flush=True)
