# SPDX-License-Identifier: GPL-3.0-or-later
"""A live tick's work without Blender: 17 sensors at 100 Hz (the CMU walk 131_01, looped, a 2 s
T-pose first, as bench_live.py; the built-in performance and 16 sensors without the shared data), cut into ticks at --fps on the arrival clock as a live session's
timer drains its source, each tick solved by solver.LiveSolver: a suit sharing one world (the
solve alone) and, in the same run and the same ticks (interleaved, so a loaded machine weighs on
both alike), a suit whose sensors each have their own heading in ±180° and drift, with
accelerometers, solved with per-sensor worlds (the heading estimator live_headings.LiveWorlds fed
the tick's samples, then the solve with each sensor turned by its offset). Calibrated in the
pose, FIND_S of motion to find the headings, then --seconds measured. Reports per session the
work per tick (wall clock and the process's CPU time, median and p99; the tick that calibrates
apart), the estimator's share, and the per-sensor pose against the truth over the last minute
(unrestricted). Goal: per-sensor p99 < 2 ms a tick (docs/calibration.md section 7).

    PYTHONPATH=build/python python3 bench/bench_live_heading.py [--seconds 90] [--fps 60] \
        [--motion PATH.bvh] [--json out.json]
"""
import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

from microcap import evaluate, load_skeleton
from microcap.calibration import find_still_window
from microcap.frames import Frames, frames_from_take
from microcap.performance import performance_bvh
from microcap.simulate import DEFAULT_SENSORS, SimulationOptions, simulate_to_take
from microcap.solver import LiveSolver
from microcap.take import drained_samples, read_take

FIND_S = 20.0   # the motion after the pose that finds each sensor's heading (as bench_live)
SENSORS = dict(DEFAULT_SENSORS, LHipJoint="sacrum")   # 17 on the CMU walk: every LOA-1 segment
WALK = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared",
                                     "data", "cmu_bvh", "131_01.bvh"))


def simulate(motion, seconds: float, own: bool, tmp: str):
    clip = 8.2 if motion is not None else 12.0
    loops = int(np.ceil((seconds + 4 + FIND_S) / clip))
    extra = dict(heading_spread_deg=180, drift_deg_per_min=2, drift_per_sensor=True, imu=True) if own else {}
    sensors = dict(SENSORS if motion is not None else DEFAULT_SENSORS)   # the performance has no sacrum
    opts = SimulationOptions(rate_hz=100, prelude="tpose:2", prelude_rig="hanim/loa1", mount_deg=20,
                             noise_deg=0.3, seed=7, loop=loops, sensors=sensors, **extra)
    path = os.path.join(tmp, "own.mctake" if own else "shared.mctake")
    truth = simulate_to_take(motion if motion is not None else performance_bvh(), opts, path)
    frames = frames_from_take(read_take(path)).assigned()
    return frames, truth, drained_samples(path)


class Session:
    """One suit's live session: a tick takes the samples that arrived since the last one."""

    def __init__(self, skeleton, frames: Frames, samples: dict, worlds: str, reference: bool = False):
        self.frames, self.samples, self.worlds = frames, samples, worlds
        first, end = find_still_window(frames)
        pose = Frames(frames.times[first:end], frames.readings[first:end], frames.names,
                      frames.segments, frames.sensor_ids, frames.protocols, frames.start_s)
        self.solver = LiveSolver(skeleton, restrict=False, worlds=worlds)
        self.solver.calibrate(pose, "tpose")
        self.pose_end_ns = int((frames.start_s + frames.times[end - 1]) * 1e9)
        self.arrival = samples["arrival_ns"]
        self.done = int(np.searchsorted(self.arrival, self.pose_end_ns, side="right"))
        self.latest = {}
        self.ids = np.asarray(frames.sensor_ids, np.int64)
        self.work, self.cpu, self.estimator = [], [], []
        self.world, self.times = [], []
        if worlds == "per-sensor":
            since = int((frames.start_s + frames.times[first]) * 1e9)
            head = {k: v[:self.done] for k, v in samples.items()}
            self.solver.track_headings(head, since, self.pose_end_ns, "tpose", FIND_S)
            # the reference path: numpy's grid, a step every tick, the pure-Python reference steps
            self.solver.tracker.reference = self.solver.tracker.estimator.reference = reference
        self.clock = frames.start_s + frames.times
        self.fresh = np.ones(len(self.ids), bool)
        self.calibrating_ms = 0.0

    def tick(self, now_ns: int, keep: bool, record: bool) -> None:
        upto = int(np.searchsorted(self.arrival, now_ns, side="right"))
        fresh = {k: v[self.done:upto] for k, v in self.samples.items()}
        self.done = upto
        # The latest reading of each sensor (the take's frame at this instant, as a source's
        # latest() gives it), taken before the clock starts.
        f = max(int(np.searchsorted(self.clock, now_ns * 1e-9, side="right")) - 1, 0)
        orientations = self.frames.readings[f]
        c0 = time.process_time_ns()     # outside the wall clock's span: it costs microseconds
        w0 = time.perf_counter_ns()
        result = ""
        if self.solver.tracker is not None:
            result = self.solver.feed_headings(fresh)
        w1 = time.perf_counter_ns()
        pose = self.solver.solve(self.ids, orientations, self.fresh)
        w2 = time.perf_counter_ns()
        c2 = time.process_time_ns()
        if result == "calibrated":
            self.calibrating_ms = (w2 - w0) * 1e-6
        elif keep:
            self.work.append(w2 - w0)
            self.cpu.append(c2 - c0)
            self.estimator.append(w1 - w0)
        if record:
            self.world.append(pose.world_rotations.copy())
            self.times.append(self.clock[f])

    @property
    def ready(self) -> bool:
        return self.worlds == "shared" or (self.solver.tracker is not None and self.solver.tracker.calibrated)


def percentiles(values_ns) -> dict:
    v = np.asarray(values_ns, np.float64) * 1e-6
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(v.max()),
            "count": int(len(v))}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_live_heading.py")
    parser.add_argument("--seconds", type=float, default=90.0, help="measured after the headings are found")
    parser.add_argument("--fps", type=int, default=60)
    parser.add_argument("--motion", default=WALK if os.path.isfile(WALK) else None,
                        help="a BVH file (default: the CMU walk 131_01 beside the project, 17 sensors; "
                             "the built-in performance, 16 sensors, when it is absent)")
    parser.add_argument("--reference", action="store_true",
                        help="also a third session: the same per-sensor suit with the heading "
                             "estimator's pure-Python reference steps (CausalWorlds(reference=True), "
                             "today's before this change), in the same ticks")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    skeleton = load_skeleton()
    tmp = tempfile.mkdtemp()
    t0 = time.monotonic()
    shared_frames, _, shared_samples = simulate(args.motion, args.seconds, False, tmp)
    own_frames, own_truth, own_samples = simulate(args.motion, args.seconds, True, tmp)
    print(f"bench_live_heading: simulated 2 x {own_frames.times[-1]:.0f} s in {time.monotonic() - t0:.0f} s")
    shared = Session(skeleton, shared_frames, shared_samples, "shared")
    own = Session(skeleton, own_frames, own_samples, "per-sensor")
    sessions = [("shared", shared), ("per_sensor", own)]
    if args.reference:
        sessions.append(("reference", Session(skeleton, own_frames, own_samples, "per-sensor", reference=True)))
    step = int(1e9 / args.fps)
    start = max(shared.pose_end_ns, own.pose_end_ns)
    end = min(shared.arrival[-1], own.arrival[-1])
    found_ns = None
    for k, now in enumerate(range(start + step, int(end), step)):
        keep = found_ns is not None
        record = keep and now >= end - 60e9
        # Interleaved, each in turn first, so the machine's load and the caches weigh on all alike.
        turn = k % len(sessions)
        for _, s in sessions[turn:] + sessions[:turn]:
            s.tick(now, keep, record)
        if found_ns is None and all(s.ready for _, s in sessions):
            found_ns = now
        if found_ns is None and any(s.solver.tracker is None for _, s in sessions[1:]):
            raise SystemExit("bench_live_heading: the per-sensor headings were not found")
        if found_ns is None and now - own.pose_end_ns > (FIND_S + 20) * 1e9:
            raise SystemExit("bench_live_heading: no calibration 40 s after the pose")
    result = {"sensors": len(own.ids), "fps": args.fps, "seconds": round((end - found_ns) * 1e-9, 1),
              "motion": args.motion or "built-in performance", "python": sys.version.split()[0]}
    for name, s in sessions:
        result[name] = {"work_per_tick_ms": percentiles(s.work), "cpu_per_tick_ms": percentiles(s.cpu)}
        if name != "shared":
            errors = evaluate.summary(evaluate.bone_direction_errors(skeleton, np.stack(s.world), own_truth,
                                                                     times=s.times))
            result[name].update(estimator_ms=percentiles(s.estimator), calibrating_tick_ms=s.calibrating_ms,
                                last_minute_deg={"mean": errors["mean"], "worst": errors["worst"]})
    print(f"bench_live_heading: {result['sensors']} sensors at 100 Hz, {result['motion']}, "
          f"{result['seconds']:.0f} s measured at {args.fps} ticks/s after the headings were found "
          f"(Python {result['python']}, no Blender)")
    for name, _ in sessions:
        r = result[name]
        w, c = r["work_per_tick_ms"], r["cpu_per_tick_ms"]
        print(f"  {name:10s} work per tick: median {w['median']:.3f} ms, p99 {w['p99']:.3f} ms, max "
              f"{w['max']:.2f} ms; CPU per tick median {c['median']:.3f} ms, p99 {c['p99']:.3f} ms")
        if name == "shared":
            continue
        e, err = r["estimator_ms"], r["last_minute_deg"]
        print(f"  {'':10s} estimator alone: median {e['median']:.3f} ms, p99 {e['p99']:.3f} ms, max "
              f"{e['max']:.2f} ms; calibrating tick {r['calibrating_tick_ms']:.0f} ms; unrestricted "
              f"against the truth over the last minute: mean {err['mean']:.2f} deg, worst {err['worst']:.1f} deg")
        for key in ("work_per_tick_ms", "cpu_per_tick_ms"):
            a, b = result["shared"][key], r[key]
            print(f"  {'':10s} against shared, {key}: median {b['median'] / a['median']:.2f}x, p99 "
                  f"{b['p99'] / a['p99']:.2f}x")
    work, cpu = result["per_sensor"]["work_per_tick_ms"]["p99"], result["per_sensor"]["cpu_per_tick_ms"]["p99"]
    print(f"  goal per-sensor p99 < 2 ms: CPU time {'met' if cpu < 2.0 else 'NOT met'} ({cpu:.2f} ms), wall clock "
          f"{'met' if work < 2.0 else 'NOT met'} ({work:.2f} ms: on a loaded machine, the scheduler's)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
