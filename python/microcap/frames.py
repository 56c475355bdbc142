# SPDX-License-Identifier: GPL-3.0-or-later
"""Sensor readings on one clock (paper section 2.2): a take's samples, each sensor on its own
clock and rate, resampled onto one grid of frames the calibration and the solve work on.

    frames = frames_from_take(read_take("walk.mctake"))       # (F, S, 4) readings, NaN: no sample

Where a device has its own clock it is used, unwrapped and mapped onto the recording clock;
between two samples the orientation is interpolated (normalised lerp), in longer gaps and outside
a sensor's samples the reading is NaN. Quaternions are numpy float32 (..., 4) x, y, z, w.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

from ._core import quat
from .take import HAS_ACCEL, HAS_RATE, OWN_HEADING


@dataclass
class Frames:
    """Sensor readings on one clock: readings[f, s] is sensor s at times[f] (NaN: no sample)."""
    times: np.ndarray                 # (F,) seconds from the first frame
    readings: np.ndarray              # (F, S, 4) float32 q_WS, x y z w
    names: List[str]                  # per sensor
    segments: List[Optional[str]]     # per sensor: the H-Anim segment it is on (None: unassigned)
    sensor_ids: List[int] = field(default_factory=list)
    protocols: List[str] = field(default_factory=list)  # per sensor, where known
    start_s: float = 0.0              # times[0] on the recording clock (seconds)
    warnings: List[str] = field(default_factory=list)   # what resampling had to work around
    # per sensor: its samples say their heading is the sensor's own (no magnetometer)
    own_heading: List[bool] = field(default_factory=list)
    # (F, S, 3) float32 specific force (m/s²) and angular rate (rad/s) in the sensor frame, NaN
    # where a sensor sends none; None when no sensor of the take sends any
    accelerations: Optional[np.ndarray] = None
    angular_rates: Optional[np.ndarray] = None

    @property
    def frame_time(self) -> float:
        return float(np.median(np.diff(self.times))) if len(self.times) > 1 else 0.01

    def select(self, keep: Sequence[int]) -> "Frames":
        """The same frames with only the sensors `keep` (indices)."""
        keep = list(keep)

        def columns(values):
            return None if values is None else np.ascontiguousarray(values[:, keep])

        return Frames(self.times, np.ascontiguousarray(self.readings[:, keep]),
                      [self.names[i] for i in keep], [self.segments[i] for i in keep],
                      [self.sensor_ids[i] for i in keep] if self.sensor_ids else [],
                      [self.protocols[i] for i in keep] if self.protocols else [],
                      self.start_s, list(self.warnings),
                      [self.own_heading[i] for i in keep] if self.own_heading else [],
                      columns(self.accelerations), columns(self.angular_rates))

    def assigned(self, skeleton=None) -> "Frames":
        """Only the sensors that have a segment (of the skeleton's, when one is given)."""
        known = None if skeleton is None else set(skeleton.segment_names) | set(skeleton.joint_names)
        return self.select([i for i, s in enumerate(self.segments)
                            if s and (known is None or s in known)])


# Device clocks that wrap, by protocol: seconds until they come round (docs/protocol.md, Xbus
# SampleTimeFine at 10 kHz).
DEVICE_CLOCK_WRAP_S = {"microcap": 2.0 ** 32 * 1e-6, "xbus": 2.0 ** 32 / 1e4}
MAX_RATE_HZ = 10000.0
# Protocols whose orientation fusion has no magnetometer: each sensor's heading is its own.
NO_SHARED_HEADING = ("slimevr", "bno08x-rvc")


def _spread_bursts(t: np.ndarray) -> np.ndarray:
    """Arrival stamps of samples that came in one read (equal stamps) spread evenly over the time
    since the previous read, in order: a burst was measured before it arrived."""
    if len(t) < 2:
        return t
    change = np.flatnonzero(np.diff(t) > 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(t)]])
    out = t.astype(np.float64).copy()
    gaps = np.diff(t[starts])
    typical = float(np.median(gaps)) if len(gaps) else 0.0
    for k, (a, b) in enumerate(zip(starts, ends)):
        n = b - a
        if n > 1:
            previous_gap = gaps[k - 1] if k > 0 else typical
            out[a:b] = t[a] - previous_gap * (n - 1 - np.arange(n)) / n
    return out


def _line_fit(x: np.ndarray, y: np.ndarray):
    """(slope, intercept) of the least-squares line through (x, y), as np.polyfit(x, y, 1) gives
    them, in closed form about the means (polyfit's SVD took a tenth of a second a take)."""
    xm, ym = float(x.mean()), float(y.mean())
    xc = x - xm
    slope = float(xc @ (y - ym)) / float(xc @ xc)
    return slope, ym - slope * xm


def _sensor_times(s: dict, label: str, warnings: List[str],
                  rate_hz: Optional[float] = None) -> np.ndarray:
    """A sensor's sample times in seconds on the recording (arrival) clock. Where the device has
    its own clock, that clock is used, unwrapped (DEVICE_CLOCK_WRAP_S) and mapped onto the arrival
    clock by a fitted offset and rate, so devices whose crystals differ stay together over long
    takes; else the arrival stamps, with samples that came in one read spread out."""
    arrival = s["arrival_ns"].astype(np.float64) * 1e-9
    device = np.asarray(s["device_time_s"], np.float64)
    if len(device) > 1 and np.all(np.isfinite(device)):
        d = device.copy()
        wrap = DEVICE_CLOCK_WRAP_S.get(s.get("protocol", ""))
        if wrap:
            back = np.diff(d) < -0.5 * wrap
            if back.any():
                d[1:] += wrap * np.cumsum(back)
                warnings.append(f"sensor '{label}': its device clock wrapped {int(back.sum())} "
                                f"time(s); unwrapped")
        span = d.max() - d.min()
        if span > 0:
            if np.ptp(arrival) < 0.5 * span:
                # Arrival much faster than the device's own clock: a file replayed as fast as it
                # could be read, so the arrival times say nothing and the device clock is all.
                return d - d[0] + arrival[0]
            if len(d) >= 10:
                rate, offset = _line_fit(d - d[0], arrival)
                if 0.99 < rate < 1.01:
                    return offset + rate * (d - d[0])
                warnings.append(f"sensor '{label}': its device clock runs {rate:.3f} times the "
                                f"recording clock; using the arrival times instead")
            else:
                return d + float(np.median(arrival - d))
    if len(arrival) > 1 and np.ptp(arrival) == 0:
        # No device clock, and everything came in one read (a capture file replayed as fast as it
        # could be read): only a rate the user knows can place the samples.
        if rate_hz is None:
            raise ValueError(f"sensor '{label}': its samples carry no device time and all arrived "
                             f"at once (a capture replayed from a file?); give the sensor's rate "
                             f"with --rate HZ")
        warnings.append(f"sensor '{label}': no device clock; its samples are placed 1/{rate_hz:g} s "
                        f"apart in the order they came")
        return arrival[0] + np.arange(len(arrival)) / rate_hz
    return _spread_bursts(arrival)


def _resolve_assignment(sensors: list, assignment: Dict[str, str]) -> Dict[int, Optional[str]]:
    """{index into sensors: segment} from user keys: a sensor's name, its protocol id ("3"), or
    SOURCE:ID ("2:3"). Unknown or ambiguous keys are errors."""
    out = {}
    for key, segment in assignment.items():
        key = str(key)
        source, _, ident = key.rpartition(":")
        hits = [i for i, s in enumerate(sensors) if s["name"] == key]
        if not hits and ident.isdigit():
            hits = [i for i, s in enumerate(sensors) if int(s["sensor_key"]) == int(ident)
                    and (not source or str(s.get("source_id", "")) == source)]
        if not hits:
            known = ", ".join(f"{s['name']} ({s.get('source_id', '?')}:{s['sensor_key']})" for s in sensors)
            raise ValueError(f"assignment '{key}={segment}': no such sensor (sensors: {known})")
        if len(hits) > 1:
            raise ValueError(f"assignment '{key}={segment}': {len(hits)} sensors answer to '{key}'; "
                             f"write SOURCE:ID (" + ", ".join(
                                 f"{sensors[i].get('source_id', '?')}:{sensors[i]['sensor_key']}"
                                 for i in hits) + ")")
        out[hits[0]] = segment or None
    return out


def frames_from_take(take: dict, rate_hz: Optional[float] = None, max_gap_s: float = 0.1,
                     assignment: Optional[Dict[str, str]] = None) -> Frames:
    """Resamples every sensor of a take (read_take's dict) onto one clock at rate_hz (default: the
    fastest sensor's rate). Between two samples at most max_gap_s apart the orientation is
    interpolated (normalised lerp, shortest way); in longer gaps, and outside a sensor's first and
    last sample, the reading is NaN, which the solve treats as "no sample". `assignment` maps
    sensors (name, protocol id or SOURCE:ID) to segments, over what the take says."""
    sensors = list(take["sensors"].values())
    if not sensors:
        raise ValueError("the take has no sensors")
    if rate_hz is not None and not (0 < rate_hz <= MAX_RATE_HZ):
        raise ValueError(f"rate {rate_hz} Hz: expected more than 0 and at most {MAX_RATE_HZ:.0f}")
    warnings: List[str] = []
    labels = [s["name"] or f"sensor {s['sensor_key']}" for s in sensors]
    series = []
    for s, label in zip(sensors, labels):
        q = np.asarray(s["orientation"], np.float32)
        n = len(q)
        # Acceleration and rate ride along with the orientation (NaN where a sample has none).
        extra = np.concatenate([np.asarray(s.get(k, np.full((n, 3), np.nan)), np.float32).reshape(n, 3)
                                for k in ("acceleration", "angular_rate")], axis=1)
        t = _sensor_times(s, label, warnings, rate_hz)
        ok = np.all(np.isfinite(q), axis=1) & np.isfinite(t)
        t, q, extra = t[ok], q[ok], extra[ok]
        order = np.argsort(t, kind="stable")   # reordered packets: back in time order
        t, q, extra = t[order], q[order], extra[order]
        if len(t) > 1:
            keep = np.concatenate([[True], np.diff(t) > 0])   # duplicates: the first one counts
            t, q, extra = t[keep], q[keep], extra[keep]
        series.append((t, q, extra))
    valid = [t for t, _, _ in series if len(t) > 1]
    if not valid:
        raise ValueError("no sensor of the take has two samples at different times")
    start = min(t[0] for t in valid)
    end = max(t[-1] for t in valid)
    if rate_hz is None:
        rates = [1.0 / float(np.median(np.diff(t))) for t in valid if np.median(np.diff(t)) > 0]
        if not rates:
            raise ValueError("cannot tell the sensors' rate from their clocks; give one (--rate HZ)")
        rate_hz = min(max(rates), MAX_RATE_HZ)
    rate_hz = float(round(rate_hz, 3))
    count = int(np.floor((end - start) * rate_hz + 0.5)) + 1
    if count > 50_000_000:
        raise ValueError(f"{count} frames at {rate_hz} Hz is more than this converter handles at once")
    grid = np.arange(count) / rate_hz
    out = np.full((len(grid), len(sensors), 4), np.nan, np.float32)
    with_extra = any(np.isfinite(extra).any() for _, _, extra in series)
    motion = np.full((len(grid), len(sensors), 6), np.nan, np.float32) if with_extra else None
    tolerance = 1e-6
    for k, (t, q, extra) in enumerate(series):
        if len(t) == 0:
            continue
        t = t - start
        q = quat.make_continuous(q.copy())
        if len(t) == 1:
            out[np.abs(grid - t[0]) <= 0.5 / rate_hz, k] = q[0]
            continue
        i1 = np.clip(np.searchsorted(t, grid, side="left"), 1, len(t) - 1)
        i0 = i1 - 1
        t0, t1 = t[i0], t[i1]
        span = t1 - t0
        a = np.clip((grid - t0) / np.where(span > 0, span, 1), 0, 1).astype(np.float32)[:, None]
        mixed = (1 - a) * q[i0] + a * q[i1]
        mixed /= np.linalg.norm(mixed, axis=1, keepdims=True)
        within = (grid >= t[0] - tolerance) & (grid <= t[-1] + tolerance)
        bridged = span <= max_gap_s + tolerance
        exact = (np.abs(grid - t0) <= tolerance) | (np.abs(grid - t1) <= tolerance)
        use = within & (bridged | exact)
        out[use, k] = mixed[use]
        if motion is not None:
            motion[use, k] = ((1 - a) * extra[i0] + a * extra[i1])[use]
    segments = [s["segment"] for s in sensors]
    for i, segment in _resolve_assignment(sensors, assignment or {}).items():
        segments[i] = segment
    protocols = [s.get("protocol", "") for s in sensors]
    shared = sorted({p for p, g in zip(protocols, segments) if g and p in NO_SHARED_HEADING})
    if shared:
        warnings.append(f"{', '.join(shared)} sensors fuse without a magnetometer, so each has its "
                        f"own heading (--worlds auto or per-sensor finds each one's; "
                        f"docs/calibration.md)")
    own = [bool(np.any(np.asarray(s.get("own_heading", False)))) for s in sensors]
    return Frames(grid, out, labels, segments, [int(s["sensor_key"]) for s in sensors], protocols,
                  float(start), warnings, own,
                  None if motion is None else np.ascontiguousarray(motion[..., :3]),
                  None if motion is None else np.ascontiguousarray(motion[..., 3:]))


def measured_motion(samples: Dict[str, np.ndarray]):
    """(acceleration, angular rate) of drained columns (Source.drain()), NaN where a sample's
    fields say it carries none (the Source leaves zeros there). Columns of any shape (N, ...)."""
    bits = np.asarray(samples["fields"], np.uint32)[..., None]
    return (np.where((bits & HAS_ACCEL) > 0, samples["acceleration"], np.nan),
            np.where((bits & HAS_RATE) > 0, samples["angular_rate"], np.nan))


def frames_from_samples(samples: Dict[str, np.ndarray], assignment: Dict[int, str], protocol: str,
                        since_ns: Optional[int] = None) -> Frames:
    """Frames from the columns a Source drains (Source.drain(), several drains concatenated):
    the assigned sensor ids ({sensor id: segment}), from arrival since_ns on. Acceleration and
    angular rate count only where the sample's fields say it carries them; own_heading where one
    says its heading is its own. ValueError when no assigned sensor has two samples there, or as
    frames_from_take."""
    keep = np.ones(len(samples["sensor_id"]), bool) if since_ns is None else samples["arrival_ns"] >= since_ns
    fields = samples["fields"]
    acceleration, angular_rate = measured_motion(samples)
    sensors = {}
    for sid, segment in assignment.items():
        m = keep & (samples["sensor_id"] == sid)
        if m.sum() < 2:
            continue
        bits = fields[m]
        sensors[sid] = {
            "name": f"sensor {sid}", "segment": segment, "sensor_key": sid, "protocol": protocol,
            "arrival_ns": samples["arrival_ns"][m], "device_time_s": samples["device_time_s"][m],
            "counter": samples["counter"][m].astype(np.int64), "orientation": samples["orientation"][m],
            "acceleration": acceleration[m], "angular_rate": angular_rate[m],
            "own_heading": (bits & OWN_HEADING) > 0}
    if not sensors:
        raise ValueError(f"no assigned sensor sent two samples (assigned ids: "
                         f"{', '.join(str(i) for i in sorted(assignment))})")
    return frames_from_take({"sensors": sensors})
