# SPDX-License-Identifier: GPL-3.0-or-later
"""Keyframe reduction speed: the native microcap.keyframes.reduce_keys against the numpy
reference (today's Python, reduce_keys_reference) in the same run:

    PYTHONPATH=build/python /usr/bin/python3 bench/bench_reduce.py [--minutes 10] [--rate 100]
        [--bones 17] [--bound 0.5] [--rounds 5]

A take's worth of curves as the bake reduces them: --bones bones of --minutes at --rate Hz, each
turning about a wandering axis (a few slow sines per axis, a different fixed seed per bone) with
0.05 degrees of sensor noise, the first bone with a walking root path (its location bound 1 mm).
Each round reduces every bone with both; prints each round's seconds and the ratio, then the
medians. Both must keep the same keys (checked). The goal: native <= 0.4 s for 10 minutes at 100 Hz
on 17 bones.
"""
import argparse
import math
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "build", "python"))

from microcap import qmath  # noqa: E402
from microcap.keyframes import reduce_keys, reduce_keys_reference  # noqa: E402

GOAL_S = 0.4


def curves(frames, bones, rate):
    t = np.arange(frames) / rate
    out = []
    for b in range(bones):
        rng = np.random.default_rng(b + 1)
        rotvec = np.zeros((frames, 3))
        for axis in range(3):
            for _ in range(3):
                rotvec[:, axis] += rng.uniform(0.05, 0.6) * np.sin(rng.uniform(0.2, 4.0) * t + rng.uniform(0, 6.3))
        rotvec += math.radians(0.05) * rng.standard_normal((frames, 3))
        q = qmath.continuous(qmath.from_rotvec(rotvec))
        loc = None
        if b == 0:
            loc = np.stack([0.3 * np.sin(0.05 * t), 0.02 * np.sin(6 * t), 0.3 * np.cos(0.05 * t)], 1)
            loc += 2e-4 * rng.standard_normal((frames, 3))
        out.append((q, loc))
    return out


def run(reduce, data, bound):
    """(wall seconds, CPU seconds of this process, kept keys per bone)."""
    start, cpu = time.perf_counter(), time.process_time()
    kept = [reduce(q, loc, bound, 1e-3) for q, loc in data]
    return time.perf_counter() - start, time.process_time() - cpu, kept


def main():
    p = argparse.ArgumentParser(prog="bench_reduce.py")
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--bones", type=int, default=17)
    p.add_argument("--bound", type=float, default=0.5, help="degrees")
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    frames = int(round(args.minutes * 60 * args.rate))
    data = curves(frames, args.bones, args.rate)
    print(f"keyframe reduction: {args.bones} bones x {frames} frames ({args.minutes:g} min at "
          f"{args.rate:g} Hz), bound {args.bound} deg, load {os.getloadavg()[0]:.2f}")
    native_s, python_s, native_cpu, python_cpu = [], [], [], []
    for r in range(args.rounds):
        tn, cn, kn = run(reduce_keys, data, args.bound)
        tp, cp, kp = run(reduce_keys_reference, data, args.bound)
        same = all(np.array_equal(a, b) for a, b in zip(kn, kp))
        keys = sum(len(k) for k in kn)
        print(f"  round {r + 1}: native {tn:.3f} s ({cn:.3f} s CPU), python {tp:.3f} s ({cp:.3f} s CPU), "
              f"{tp / tn:.1f}x; {keys} keys of {frames * args.bones}; same keys: {same}")
        if not same:
            sys.exit("bench_reduce: the native reduction kept other keys than the reference")
        native_s.append(tn)
        python_s.append(tp)
        native_cpu.append(cn)
        python_cpu.append(cp)
    tn, tp = statistics.median(native_s), statistics.median(python_s)
    print(f"median: native {tn:.3f} s ({statistics.median(native_cpu):.3f} s CPU), python {tp:.3f} s "
          f"({statistics.median(python_cpu):.3f} s CPU), {tp / tn:.1f}x "
          f"(goal: native <= {GOAL_S} s: {'met' if tn <= GOAL_S else 'NOT met'}); load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
