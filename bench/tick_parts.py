# SPDX-License-Identifier: GPL-3.0-or-later
"""Where a live tick's time goes (bench_live.py --parts): perf_counter_ns around the functions a
tick calls, patched in for the bench only (each wrapper costs about a microsecond a call), summed
per tick. Times are inclusive; exclusive shares ("grid": LiveWorlds.feed without the updates and
the step; "offsets": LiveSolver.feed_headings without the feed; "bones": _pose without the solve
and the retarget) are the differences."""
import time

import numpy as np

INCLUSIVE = ("drain", "headings", "feed", "take", "gridding", "updates", "step", "pose", "solve", "turn",
             "retarget")


class TickParts:
    """Patches live.py's tick parts and the estimator's; tick(fn) wraps the timer function so each
    call's parts (and its wall and process CPU time) are kept. restore() undoes the patches.
    patch=False: only the tick's wall clock, process CPU time (every thread: the source's
    receiving one too) and the calling thread's CPU time."""

    def __init__(self, patch: bool = True):
        from microcap import causal_worlds, live_headings, solver
        from microcap_blender import live, retarget
        self.now = dict.fromkeys(INCLUSIVE, 0)
        self.rows = []
        targets = {"drain": (live, "_drain"), "headings": (live, "_track_headings"),
                   "feed": (live_headings.LiveWorlds, "feed"),
                   "take": (live_headings.LiveWorlds, "_take"), "gridding": (live_headings.LiveWorlds, "grid"),
                   "updates": (causal_worlds.CausalWorlds, "update"),
                   "step": (causal_worlds.CausalWorlds, "measure"),
                   "pose": (live, "_pose"), "solve": (solver.LiveSolver, "solve"),
                   "turn": (live_headings.SensorHeadings, "apply"),
                   "retarget": (retarget, "solve_frame")}
        self._saved = []
        for name, (owner, attr) in (targets.items() if patch else ()):
            original = getattr(owner, attr)
            self._saved.append((owner, attr, original))
            setattr(owner, attr, self._timed(name, original))

    def _timed(self, name, fn):
        now = self.now

        def timed(*a, **k):
            t0 = time.perf_counter_ns()
            try:
                return fn(*a, **k)
            finally:
                now[name] += time.perf_counter_ns() - t0
        return timed

    def tick(self, fn):
        def timed_tick():
            for k in self.now:
                self.now[k] = 0
            c0, h0, w0 = time.process_time_ns(), time.thread_time_ns(), time.perf_counter_ns()
            out = fn()
            w1, h1, c1 = time.perf_counter_ns(), time.thread_time_ns(), time.process_time_ns()
            self.rows.append([w1 - w0, c1 - c0, h1 - h0] + [self.now[k] for k in INCLUSIVE])
            return out
        return timed_tick

    def clear(self):
        self.rows.clear()

    def restore(self):
        for owner, attr, original in reversed(self._saved):
            setattr(owner, attr, original)

    def summary(self) -> dict:
        """Per part {median, p99, mean} in ms over the ticks kept."""
        if not self.rows:
            return {}
        a = np.asarray(self.rows, np.float64) * 1e-6
        col = {k: a[:, i + 3] for i, k in enumerate(INCLUSIVE)}
        parts = {"tick": a[:, 0], "cpu": a[:, 1], "thread": a[:, 2], **col,
                 "grid": col["feed"] - col["updates"] - col["step"],
                 "feed_rest": col["feed"] - col["updates"] - col["step"] - col["take"] - col["gridding"],
                 "offsets": col["headings"] - col["feed"],
                 "bones": col["pose"] - col["solve"] - col["retarget"],
                 "rest": a[:, 0] - col["drain"] - col["headings"] - col["pose"]}
        return {k: {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
                    "mean": float(v.mean())} for k, v in parts.items()}


def print_summary(parts: dict, indent: str = "  ") -> None:
    for name, v in parts.items():
        print(f"{indent}{name:9s} median {v['median']:.3f} ms, p99 {v['p99']:.3f} ms, mean {v['mean']:.3f} ms")
