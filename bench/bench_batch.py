# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch conversion speed: --jobs 2 against --jobs 1 in the same run, and Blender's start-up
per take against the work per take:

    PYTHONPATH=build/python /usr/bin/python3 bench/bench_batch.py [--takes 20] [--minutes 1]
        [--formats blend,bvh] [--jobs 2] [--repeat 1]

Makes `--takes` simulated takes of `--minutes` each (the built-in performance played forward
and backward up to that length, the simulator's default suit at 100 Hz, a 2 s T-pose first, a
different seed and mounting per take), then converts all of them with scripts/batch_convert.py
in `blender -b` (--force, onto the reference character, made first into the work folder by this
Blender) with --jobs 1 and with --jobs N, after one untimed warm-up conversion (the file cache).
Per run: the wall time, the work (the seconds batch_convert reports per input: solve, bake,
write, summed), the start-up and overhead (wall - work with one process; N x wall - work with
N: Blender starting, loading the character, the parent's own start), each per take. Also a bare
`blender -b --factory-startup` start and exit, for scale. --build is the microcap package the
Blender processes use (copy build/python elsewhere first to bench while others rebuild it).
The goal: --jobs 2 at least 1.7x as fast as --jobs 1.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
GOAL = 1.7


def parse():
    p = argparse.ArgumentParser(prog="bench_batch.py")
    p.add_argument("--build", default=os.path.join(ROOT, "build", "python"))
    p.add_argument("--takes", type=int, default=20)
    p.add_argument("--minutes", type=float, default=1.0)
    p.add_argument("--formats", default="blend,bvh")
    p.add_argument("--jobs", type=int, default=2, help="the parallel run's --jobs")
    p.add_argument("--blender", default=shutil.which("blender") or "blender")
    p.add_argument("--repeat", type=int, default=1, help="runs of each, alternating; the fastest counts")
    p.add_argument("--keep", metavar="DIR", help="work in DIR and keep it (default: a temporary folder)")
    return p.parse_args()


def make_takes(folder, count, minutes):
    import numpy as np

    from microcap import load_skeleton, performance
    from microcap.motion import Motion
    from microcap.simulate import SimulationOptions, simulate_to_take

    rate = 100.0
    base = performance.performance_motion(rate_hz=rate)
    n = len(base.times)
    frames = int(round(minutes * 60 * rate)) + 1
    cycle = np.concatenate([np.arange(n), np.arange(n - 2, 0, -1)])  # forward, backward: continuous
    idx = np.resize(cycle, frames)
    long = Motion.from_local(load_skeleton(), np.arange(frames) / rate, base.local_rotations[idx],
                             base.root_translations[idx])
    bvh = performance.performance_bvh(rate_hz=rate, motion=long)
    paths = []
    for k in range(count):
        path = os.path.join(folder, f"take{k + 1:02d}.mctake")
        simulate_to_take(bvh, SimulationOptions(rate_hz=rate, prelude="tpose:2", prelude_rig="hanim/loa1",
                                                seed=100 + k, mount_deg=15 + k % 10, noise_deg=0.3), path)
        paths.append(path)
    return paths


def make_character(args, work):
    """The reference character, made here by this Blender (not the shared build/ cache)."""
    path = os.path.join(work, "character.blend")
    run = subprocess.run([args.blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python",
                          os.path.join(ROOT, "scripts", "make_character.py"), "--", "--out", path,
                          "--build", os.path.abspath(args.build)], capture_output=True, text=True)
    if run.returncode != 0 or not os.path.isfile(path):
        sys.exit(f"bench_batch: making the character failed:\n{run.stdout[-2000:]}{run.stderr[-2000:]}")
    return path


def batch(args, inputs, out, jobs, report):
    cmd = [args.blender, "-b", "--factory-startup", args.character, "--python",
           os.path.join(ROOT, "scripts", "batch_convert.py"),
           "--", *inputs, "--out", out, "--formats", args.formats, "--force", "--jobs", str(jobs),
           "--report", report, "--build", os.path.abspath(args.build)]
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
        sys.exit(f"bench_batch: batch_convert --jobs {jobs} failed (exit code {run.returncode}):\n"
                 f"{run.stdout[-3000:]}{run.stderr[-2000:]}")
    try:
        with open(report) as f:
            results = json.load(f)
    except (OSError, ValueError) as exc:
        sys.exit(f"bench_batch: batch_convert --jobs {jobs} wrote no report {report} ({exc}):\n"
                 f"{run.stdout[-3000:]}{run.stderr[-2000:]}")
    bad = [r for r in results if r["status"] != "converted"]
    if bad or len(results) != len(inputs):
        sys.exit(f"bench_batch: --jobs {jobs}: {len(bad)} of {len(results)} inputs not converted: {bad[:2]}")
    return wall, results


def bare_start(args, repeat=3):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([args.blender, "-b", "--factory-startup", "--python-expr", "import sys; sys.exit(0)"],
                       capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def main():
    args = parse()
    sys.path.insert(0, os.path.abspath(args.build))
    work = args.keep or tempfile.mkdtemp(prefix="microcap-bench-batch-")
    os.makedirs(work, exist_ok=True)
    try:
        t0 = time.perf_counter()
        takes = make_takes(work, args.takes, args.minutes)
        print(f"bench_batch: {args.takes} simulated takes of {args.minutes:g} min (100 Hz) made in "
              f"{time.perf_counter() - t0:.1f} s; formats {args.formats}; {os.cpu_count()} CPUs", flush=True)
        args.character = make_character(args, work)
        batch(args, takes[:1], os.path.join(work, "warm"), 1, os.path.join(work, "warm.json"))
        start = bare_start(args)
        runs = {}
        load = [os.getloadavg()[0]]
        for rep in range(max(1, args.repeat)):
            for jobs in (1, args.jobs):
                out = os.path.join(work, f"out-jobs{jobs}")
                wall, results = batch(args, takes, out, jobs, os.path.join(work, f"jobs{jobs}.json"))
                if jobs not in runs or wall < runs[jobs][0]:
                    runs[jobs] = (wall, results)
                print(f"bench_batch: --jobs {jobs}: {wall:.1f} s (1-min load average {os.getloadavg()[0]:.2f})",
                      flush=True)
                load.append(os.getloadavg()[0])
                shutil.rmtree(out, ignore_errors=True)
        n = args.takes
        frames = sum(r["frames"] for r in runs[1][1]) / n
        print()
        print(f"batch conversion, {n} takes x {args.minutes:g} min ({frames:.0f} solved frames each), "
              f"blender -b, formats {args.formats}")
        print(f"{'run':<10} {'wall s':>8} {'work s':>8} {'work/take':>10} {'start-up+overhead/take':>23} {'speed-up':>9}")
        w1 = runs[1][0]
        for jobs, (wall, results) in runs.items():
            work_s = sum(r["seconds"] for r in results)
            overhead = jobs * wall - work_s
            print(f"--jobs {jobs:<3} {wall:>8.1f} {work_s:>8.1f} {work_s / n:>10.2f} {overhead / n:>23.2f} "
                  f"{w1 / wall:>8.2f}x")
        print(f"bare blender -b --factory-startup start and exit: {start:.2f} s (median of 3)")
        print(f"1-min load average during the runs: {min(load):.2f}-{max(load):.2f} on {os.cpu_count()} CPUs "
              f"(other work on the machine slows --jobs {args.jobs} most); fastest of {max(1, args.repeat)} "
              f"run(s) each")
        # What the start-up leaves possible: one process pays one start and all the work; N pay
        # the parent's start, then share the work and the others' starts (which overlap its work).
        work1 = sum(r["seconds"] for r in runs[1][1])
        s1 = w1 - work1
        bound = (s1 + work1) / (s1 + (work1 + (args.jobs - 1) * start) / args.jobs)
        print(f"bound from start-up alone (one start of {s1:.1f} s, {args.jobs - 1} more of {start:.1f} s shared, "
              f"work as with --jobs 1): {bound:.2f}x")
        speedup = w1 / runs[args.jobs][0]
        verdict = "met" if speedup >= GOAL else "NOT met"
        print(f"--jobs {args.jobs} vs --jobs 1: {speedup:.2f}x (goal >= {GOAL}x: {verdict})")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
