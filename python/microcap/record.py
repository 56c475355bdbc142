# SPDX-License-Identifier: GPL-3.0-or-later
"""`microcap record`: a source into a take. Every delivered sample is kept, in each sensor's
counter order: the source hands over the samples that came after their successor as well
(`keep_late`), and the recorder holds what arrived in the last HOLD_NS back so that a late one is
written in its place. The loop runs in native code (microcap._core.Recorder, with the native take
writer); CounterOrder and the Python TakeWriter are the reference (`record --writer python`).
Waiting for data blocks (Source.wait), so an idle recorder costs nothing.
SIGTERM ends a take as Ctrl-C does: the take is closed and the summary printed."""
from __future__ import annotations

import signal
import sys
import threading
import time

import numpy as np

# A sample waits this long for late ones that belong before it. A sample later than that is kept
# too, after the ones already written (docs/take-format.md).
HOLD_NS = 50_000_000
WAIT_S = 0.25  # the longest an idle wait blocks: how soon Ctrl-C, SIGTERM and --duration are seen
BATCH_S = 0.01  # while data flows, one write per 10 ms


def parse_assignments(items) -> dict:
    """NAME=SEGMENT arguments as {name: segment}; an empty SEGMENT clears it."""
    out = {}
    for item in items:
        name, sep, segment = item.partition("=")
        if not sep or not name:
            raise ValueError(f"'{item}': expected SENSOR=SEGMENT (SENSOR: its name or id)")
        out[name] = segment
    return out


class CounterOrder:
    """Drained samples (Source.drain() with keep_late) put back in each sensor's counter order
    (their 'sequence') before they are written. ready() gives what can be written now: per sensor,
    the samples in order up to the first that arrived less than HOLD_NS ago."""

    def __init__(self, hold_ns: int = HOLD_NS):
        self.hold_ns = hold_ns
        self._pending = None

    @property
    def holding(self) -> bool:
        return self._pending is not None

    def push(self, samples) -> None:
        if not len(samples["sensor_id"]):
            return
        if self._pending is None:
            self._pending = dict(samples)
        else:
            self._pending = {k: np.concatenate((self._pending[k], samples[k])) for k in samples}

    def ready(self, now_ns=None, everything: bool = False):
        """The samples to write, grouped by sensor, each sensor's in counter order; None if none."""
        p = self._pending
        if p is None:
            return None
        order = np.lexsort((p["sequence"], p["sensor_id"]))  # stable: equal sequences keep arrival order
        sensor = p["sensor_id"][order]
        if everything:
            write = np.ones(len(order), bool)
        else:
            now_ns = time.monotonic_ns() if now_ns is None else now_ns  # the source's steady clock
            recent = (p["arrival_ns"][order] > now_ns - self.hold_ns).astype(np.int64)
            # Held: a recent sample and every one after it in its sensor's order.
            starts = np.flatnonzero(np.r_[True, sensor[1:] != sensor[:-1]])
            counts = np.cumsum(recent)
            before_group = np.repeat(np.r_[0, counts][starts], np.diff(np.r_[starts, len(order)]))
            write = counts - before_group == 0
        out = {k: v[order[write]] for k, v in p.items()}
        held = order[~write]
        self._pending = {k: v[np.sort(held)] for k, v in p.items()} if len(held) else None
        return out if len(out["sensor_id"]) else None


def native_counter_order(hold_ns: int = HOLD_NS):
    """The native CounterOrder (native/src/take/take_writer.cpp) that the native loop uses: push()
    and ready(now_ns, everything) as this one's (ready gives sensor_id, sequence and arrival_ns,
    empty rather than None). For the tests that hold the two against each other."""
    from ._core import CounterOrder as Native
    return Native(hold_ns)


def describe_sensor(stats: dict, name: str) -> str:
    """One sensor's line of the summary: what the take has and what the stream lost."""
    return (f"  {name}: {stats['samples']} samples, {stats['missing']} missing, "
            f"{stats['duplicates']} duplicates dropped, {stats['late']} late (kept in counter order)"
            + (f", {stats['restarts']} counter restarts" if stats.get("restarts") else ""))


class _Stop:
    """SIGTERM and SIGINT while recording: end the loop at its next turn, not in a write."""

    def __init__(self):
        self.requested = False
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():  # signals reach the main thread only
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _progress_line(take, source) -> None:
    status = source.status()
    rate = sum(s["rate_hz"] for s in status["sensors"])
    missing = sum(s["missing"] for s in status["sensors"])
    errors = sum(n for k, n in status["decode"]["dropped"].items() if k != "garbage")
    print(f"\r{take.samples_written} samples, {len(status['sensors'])} sensors, "
          f"{rate:.0f} samples/s, {missing} missing, {errors} errors   ",
          end="", file=sys.stderr, flush=True)


def _native_loop(source, take, source_id, duration, stop, progress) -> None:
    """The loop in native code (microcap._core.Recorder: drain, hold, order and write on a thread
    of its own, no Python object per sample); this thread only waits for the stop."""
    from ._core import Recorder

    recorder = Recorder(source, take, source_id, HOLD_NS)
    started = time.monotonic()
    try:
        while not stop.requested:
            left = None if duration is None else duration - (time.monotonic() - started)
            if left is not None and left <= 0:
                break
            if recorder.wait_ended(WAIT_S if left is None else min(WAIT_S, left)):
                break  # the source finished or failed, or a write failed (finish() says which)
            progress()
    except KeyboardInterrupt:  # outside the main thread, or before the handler was set
        pass
    recorder.finish()


def _python_loop(source, take, source_id, duration, stop, progress) -> None:
    """The reference loop (CounterOrder and the Python TakeWriter, a batch of Python rows at a
    time): `record --writer python`, which bench/bench_soak.py measures beside the native one."""
    ordered = CounterOrder()
    started = time.monotonic()

    def save(everything=False):
        # Samples first: a sample's packet is kept before it is decoded, so it is among the
        # packets drained after it, in the same 100 ms transaction or an earlier one.
        ordered.push(source.drain())
        ready = ordered.ready(everything=everything)
        if ready is not None:
            take.append(source_id, ready)
        while True:
            packets = source.drain_packets()
            take.append_packets(source_id, packets)
            if not everything or not len(packets["arrival_ns"]):
                break

    try:
        while not stop.requested:
            left = None if duration is None else duration - (time.monotonic() - started)
            if left is not None and left <= 0:
                break
            # Held samples are written once their HOLD_NS is over, even if nothing follows.
            wait_s = HOLD_NS * 1e-9 if ordered.holding else WAIT_S
            if source.wait(wait_s if left is None else min(wait_s, left)):
                time.sleep(BATCH_S)  # let a batch gather: one write per 10 ms while data flows
            save()
            if source.status()["state"] in ("finished", "failed"):
                break
            progress()
    except KeyboardInterrupt:  # outside the main thread, or before the handler was set
        pass
    source.close()
    save(everything=True)


def cmd_record(args) -> int:
    from ._core import Source
    from .take import TakeWriter, native_writer

    # Checked before anything is opened or created, so a typo leaves no take behind.
    assignment = parse_assignments(args.assign or [])
    if assignment:
        from .rig import load_skeleton
        segments = list(load_skeleton().segment_names)
        for key, segment in assignment.items():
            if not key.isdigit():
                raise ValueError(f"--assign {key}={segment}: while recording, name a sensor by its "
                                 f"protocol id (e.g. 0=pelvis); rename later with microcap assign")
            if segment and segment not in segments:
                raise ValueError(f"--assign {key}={segment}: '{segment}' is not a segment of the "
                                 f"H-Anim LOA-1 rig ({', '.join(segments)})")
    # The take keeps the raw bytes as well, and the samples that came after their successor.
    source = Source(args.source, packets=True, keep_late=True)
    in_python = getattr(args, "writer", "native") == "python"
    take = (TakeWriter if in_python else native_writer)(args.out, {"source": args.source})
    interactive = sys.stderr.isatty()
    last_line = [0.0]

    def progress():
        if interactive and time.monotonic() - last_line[0] > 0.5:
            last_line[0] = time.monotonic()
            _progress_line(take, source)

    try:
        with _Stop() as stop:
            source_id = take.add_source(args.source, source.protocol)
            for key, segment in assignment.items():
                take.label_sensor(source_id, int(key), segment=segment)
            (_python_loop if in_python else _native_loop)(source, take, source_id, args.duration, stop, progress)
    finally:
        source.close()
        take.close()
    status = source.status()
    if interactive:
        print(file=sys.stderr)
    missed = status["missed_by_consumer"]
    missed_packets = status["packets_missed_by_consumer"]
    sensors = status["sensors"]
    totals = {k: sum(s[k] for s in sensors) for k in ("missing", "duplicates", "late")}
    print(f"{args.out}: {take.samples_written} samples from {len(sensors)} sensors, "
          f"{take.packets_written} packets ({status['state']}: {status['message'] or 'stopped'}); "
          f"{totals['missing']} missing, {totals['duplicates']} duplicates dropped, "
          f"{totals['late']} late (kept in counter order)"
          + (f"; {missed} samples LOST because recording fell behind" if missed else "")
          + (f"; {missed_packets} raw packets LOST because recording fell behind" if missed_packets else ""),
          file=sys.stderr)
    for s in sensors:
        key = s["sensor_id"]
        segment = assignment.get(str(key))
        print(describe_sensor(s, f"sensor {key}" + (f" ({segment})" if segment else "")), file=sys.stderr)
    return 1 if status["state"] == "failed" or missed or missed_packets else 0
