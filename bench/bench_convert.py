# SPDX-License-Identifier: GPL-3.0-or-later
"""`microcap convert` end to end against the native solve alone, in the same run:

    PYTHONPATH=build/python /usr/bin/python3 bench/bench_convert.py [--take PATH] [--minutes 10]
        [--rounds 3] [--profile]

A 10-minute take (the built-in performance played forward and backward, the simulator's default
suit of 16 sensors at 100 Hz, a 2 s T-pose first: bench_batch.make_takes) converted with
microcap.convert.convert to BVH and to CSV, T-pose calibration, beside microcap.solver.solve over
the same frames and calibration (the native solve of every frame, the floor of what convert can
take). --take converts that take instead of making one. Each round prints the seconds (wall and
CPU) and the ratios to the solve; then the medians. --profile also prints where one BVH
conversion spends its time (cProfile). The goal: BVH and CSV each <= 1.5 s for the 10-minute
take.
"""
import argparse
import cProfile
import os
import pstats
import statistics
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "build", "python"))
sys.path.insert(0, HERE)

from microcap.calibration import calibrate  # noqa: E402
from microcap.convert import convert, load_frames, ConvertOptions  # noqa: E402
from microcap.rig import load_skeleton  # noqa: E402
from microcap.solver import solve  # noqa: E402

GOAL_S = 1.5


def timed(work):
    start, cpu = time.perf_counter(), time.process_time()
    work()
    return time.perf_counter() - start, time.process_time() - cpu


def main():
    p = argparse.ArgumentParser(prog="bench_convert.py")
    p.add_argument("--take")
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--profile", action="store_true")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="microcap-bench-convert-") as work:
        take = args.take
        if take is None:
            import bench_batch
            take = bench_batch.make_takes(work, 1, args.minutes)[0]
        skeleton = load_skeleton()
        frames = load_frames(take, ConvertOptions(), work)
        calibration = calibrate(skeleton, frames, "tpose")
        sensors = sum(1 for s in frames.segments if s)
        print(f"convert: {take}: {len(frames.times)} frames x {sensors} sensors; load "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
        results = {"solve": [], "bvh": [], "csv": []}
        for r in range(args.rounds):
            ts = timed(lambda: solve(skeleton, calibration, frames))
            tb = timed(lambda: convert(take, os.path.join(work, "out.bvh")))
            tc = timed(lambda: convert(take, os.path.join(work, "out.csv")))
            for key, t in zip(results, (ts, tb, tc)):
                results[key].append(t)
            print(f"  round {r + 1}: solve alone {ts[0]:.3f} s ({ts[1]:.3f} s CPU); convert to BVH "
                  f"{tb[0]:.3f} s ({tb[1]:.3f} s CPU, {tb[0] / ts[0]:.1f}x the solve); to CSV "
                  f"{tc[0]:.3f} s ({tc[1]:.3f} s CPU, {tc[0] / ts[0]:.1f}x)")
        med = {k: (statistics.median(t[0] for t in v), statistics.median(t[1] for t in v))
               for k, v in results.items()}
        print(f"median: solve alone {med['solve'][0]:.3f} s ({med['solve'][1]:.3f} s CPU); BVH "
              f"{med['bvh'][0]:.3f} s ({med['bvh'][1]:.3f} s CPU), CSV {med['csv'][0]:.3f} s "
              f"({med['csv'][1]:.3f} s CPU); goal <= {GOAL_S} s: BVH "
              f"{'met' if med['bvh'][0] <= GOAL_S else 'NOT met'}, CSV "
              f"{'met' if med['csv'][0] <= GOAL_S else 'NOT met'}; load {os.getloadavg()[0]:.2f}")
        if args.profile:
            profile = cProfile.Profile()
            profile.runcall(convert, take, os.path.join(work, "out.bvh"))
            pstats.Stats(profile).sort_stats("cumulative").print_stats(25)


if __name__ == "__main__":
    main()
