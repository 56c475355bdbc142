# SPDX-License-Identifier: GPL-3.0-or-later
"""The live session's messages in lines that fit the sidebar: live_status() (its warnings and its
per-sensor figures) made into short panel lines, one line per kind of warning however many
sensors have it, each sensor named by its segment (its name when unassigned); the full text of
every warning stays reachable as the line's tooltip and in the Sensors table's row for the
sensor. Plain functions, no bpy: ui.py measures the text with blf and passes `fits`.

    lines = warning_lines(status, fits)           # [PanelLine("3 moved in the pose: l_hand +2", ...)]
    detail(status, lines[0].key)                  # the full text behind a line (its tooltip)
    rows = sensor_rows(status)                    # per sensor: label, short state, icon, full detail

A warning about one sensor reads "sensor 'NAME' (SEGMENT): WHAT" (or "sensor 'NAME': WHAT", or
"sensors 'A' (SEG) and 'B' (SEG) ..." for a pair) wherever MicroCap writes it (calibration.py,
frames.py, worlds.py); WHAT is matched against KINDS to group it. A warning of a kind not in
KINDS still groups (as "other warnings"), so nothing is listed once per sensor.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

Fits = Callable[[str], bool]

# What each kind of per-sensor warning is called on a panel line, longest first: the first form
# that fits is used. `match` is a regular expression searched in the warning's text.
KINDS: Tuple[Tuple[str, str, Tuple[str, ...]], ...] = (
    ("silent", r"^no samples$", ("sent nothing", "silent")),
    ("lost", r"^lost$", ("lost (no recent sample)", "lost")),
    ("unread", r"no reading during the calibration", ("no reading in the pose", "no reading")),
    ("left_out", r"reads in only", ("left out: hardly read", "left out")),
    ("moved", r"during the calibration pose", ("moved in the pose", "moved")),
    ("upside_down", r"upside down", ("upside down?", "upside down")),
    ("off_mounting", r"from (its )?expected mounting", ("far from their mounting", "off mounting")),
    ("swapped", r"look swapped", ("look swapped", "swapped")),
    ("off_rig", r"which rig .* does not have", ("not on the rig: ignored", "off rig")),
    ("clock", r"device clock", ("clock worked around", "clock")),
    ("step", r"guided step did not turn", ("step did not turn them", "step")),
    ("heading", r"heading|hardly moved against", ("heading not pinned", "heading")),
    ("other", r"", ("other warnings", "warnings")),
)
KIND_KEYS = tuple(k for k, _, _ in KINDS)
# Warnings about no one sensor, named in a few words where known (else their first words).
GENERAL: Tuple[Tuple[str, str], ...] = (
    (r"^heading: the take has too little", "heading unknown: assumed north"),
    (r"^calibration window: only", "pose held too briefly"),
    (r"fuse without a magnetometer", "own headings (no magnetometer)"),
    (r"^guided step .*: not used", "guided step not used"),
)
ELLIPSIS = "…"
# The 3D view's sidebar at UI scale 1, tabs included, as Blender 3.4 opens it (Region.width).
SIDEBAR_DEFAULT_PX = 229
MAX_GENERAL = 4            # warnings about no sensor shown one a line; the rest as "N more notes"

_ONE = re.compile(r"^sensor '([^']*)'(?: \(([^)]*)\))?:? (.*)$", re.S)
_PAIR = re.compile(r"^sensors '([^']*)' \(([^)]*)\) and '([^']*)' \(([^)]*)\) (.*)$", re.S)


@dataclass
class PanelLine:
    text: str                 # what the panel shows: fits the width it was made for
    icon: str                 # a Blender icon name
    key: str                  # detail(status, key) gives its tooltip
    sensors: List[str] = field(default_factory=list)   # the sensors it stands for, by label


@dataclass
class SensorWarning:
    kind: str
    names: List[str]          # the sensors' names as the warning gives them
    segments: List[str]       # and their segments ('' where it gives none)
    what: str                 # the warning after the names
    text: str                 # the warning as written


def char_budget(chars: int) -> Fits:
    """A `fits` without a font to measure: at most `chars` characters."""
    return lambda text: len(text) <= chars


def label_of(name: str, segment: Optional[str]) -> str:
    """A sensor by its segment, by its name when unassigned."""
    return segment or name


def kind_of(what: str) -> str:
    for key, pattern, _ in KINDS:
        if re.search(pattern, what):
            return key
    return "other"


def parse_warning(text: str) -> Optional[SensorWarning]:
    """The sensors a warning is about and what it says of them; None for a warning about none."""
    pair = _PAIR.match(text)
    if pair:
        a, sa, b, sb, what = pair.groups()
        return SensorWarning(kind_of(what), [a, b], [sa, sb], what, text)
    one = _ONE.match(text)
    if one:
        name, segment, what = one.groups()
        return SensorWarning(kind_of(what), [name], [segment or ""], what, text)
    return None


def _sensor_name(sensor: dict) -> str:
    return sensor.get("name") or f"sensor {sensor['sensor_id']}"


def _live_warnings(status: dict, stale_s: float) -> List[SensorWarning]:
    """The session's own per-sensor state as warnings: an assigned sensor that sent nothing, one
    whose latest sample is older than stale_s (its joint holds its last pose)."""
    out = []
    for s in status.get("sensors", []):
        name, segment = _sensor_name(s), s.get("segment") or ""
        if s.get("samples", 0) == 0 and s.get("age_s", -1.0) < 0:
            if segment:
                out.append(SensorWarning("silent", [name], [segment], "no samples",
                                         f"{label_of(name, segment)} ({name}): no sample has arrived "
                                         f"from it; its segment follows its parent"))
        elif s.get("age_s", 0.0) > stale_s:
            out.append(SensorWarning("lost", [name], [segment], "lost",
                                     f"{label_of(name, segment)} ({name}): no sample for "
                                     f"{s['age_s']:.1f} s; its joint holds its last pose"))
    return out


def _segments_by_name(status: dict) -> Dict[str, str]:
    return {_sensor_name(s): s.get("segment") or "" for s in status.get("sensors", [])}


def sensor_warnings(status: dict, stale_s: float = 0.2) -> Tuple[List[SensorWarning], List[str]]:
    """(every warning about sensors, the live state's first; the warnings about no sensor)."""
    about, general = _live_warnings(status, stale_s), []
    segments = _segments_by_name(status)
    for text in status.get("warnings", []):
        w = parse_warning(text)
        if w is None:
            general.append(text)
            continue
        w.segments = [seg or segments.get(n, "") for n, seg in zip(w.names, w.segments)]
        about.append(w)
    return about, general


def _full(w: SensorWarning) -> str:
    """The warning led by the sensors' segments (the names kept in brackets)."""
    if w.kind in ("silent", "lost"):
        return w.text
    who = " and ".join(f"{label_of(n, g)} ({n})" if g else n for n, g in zip(w.names, w.segments))
    return f"{who}: {w.what}"


def shorten(text: str, fits: Fits) -> str:
    """`text`, or as many of its first words as fit, with an ellipsis; at worst a cut word."""
    if fits(text):
        return text
    words = text.split(" ")
    for n in range(len(words) - 1, 0, -1):
        cut = " ".join(words[:n]).rstrip(",;:") + ELLIPSIS
        if fits(cut):
            return cut
    for n in range(len(text) - 1, 0, -1):
        if fits(text[:n] + ELLIPSIS):
            return text[:n] + ELLIPSIS
    return ELLIPSIS


def wrap(text: str, fits: Fits, max_lines: int = 6) -> List[str]:
    """`text` over as few lines as fit (at most max_lines, the last shortened), broken between
    words, inside a word too long for a line (a URL, a path)."""
    lines: List[str] = []
    rest = text.strip()
    while rest and len(lines) < max_lines - 1:
        if fits(rest):
            break
        words = rest.split(" ")
        n = len(words)
        while n > 1 and not fits(" ".join(words[:n])):
            n -= 1
        line = " ".join(words[:n])
        if not fits(line):  # one word too long (a URL, a path): cut it after a separator
            k = max((i for i in range(1, len(line) + 1) if fits(line[:i])), default=1)
            k = max((i + 1 for i in range(k) if line[i] in "/?&=:._-"), default=k)
            line = line[:k]
        lines.append(line)
        rest = rest[len(line):].strip()
    if rest:
        lines.append(shorten(rest, fits))
    return lines


def _count_line(count: int, labels: Sequence[str], forms: Sequence[str], fits: Fits) -> str:
    """The shortest-to-read line that fits for `count` sensors of one kind: with every label,
    then with the first ones and "+N", then without them, in the longer then the shorter form."""
    if count == 1:
        candidates = [f"{labels[0]}: {form}" for form in forms]
    else:
        candidates = []
        for form in forms:
            candidates.append(f"{count} {form}: {', '.join(labels)}")
            candidates += [f"{count} {form}: {', '.join(labels[:k])} +{len(labels) - k}"
                           for k in range(len(labels) - 1, 0, -1)]
            candidates.append(f"{count} sensors {form}")
            candidates.append(f"{count} {form}")
    for line in candidates:
        if fits(line):
            return line
    return shorten(candidates[-1], fits)


def warning_lines(status: dict, fits: Fits, stale_s: float = 0.2) -> List[PanelLine]:
    """The panel's warning lines: one per kind of per-sensor warning (KINDS' order), then each
    warning about no sensor shortened (at most MAX_GENERAL, then how many more); every line fits."""
    about, general = sensor_warnings(status, stale_s)
    lines = []
    forms = {key: f for key, _, f in KINDS}
    for key in KIND_KEYS:
        labels: List[str] = []
        for w in about:
            if w.kind == key:
                label = "/".join(label_of(n, g) for n, g in zip(w.names, w.segments))
                if label not in labels:
                    labels.append(label)
        if labels:
            count = sum(len(label.split("/")) for label in labels)
            lines.append(PanelLine(_count_line(count, labels, forms[key], fits), "ERROR",
                                   f"kind:{key}", labels))
    for i, text in enumerate(general[:MAX_GENERAL]):
        short = next((name for pattern, name in GENERAL if re.search(pattern, text)), None)
        lines.append(PanelLine(shorten(short if short and not fits(text) else text, fits), "INFO",
                               f"note:{i}"))
    if len(general) > MAX_GENERAL:
        more = len(general) - MAX_GENERAL
        lines.append(PanelLine(shorten(f"{more} more notes", fits), "INFO", "note:more"))
    return lines


def detail(status: dict, key: str, stale_s: float = 0.2) -> str:
    """The full text behind a line of warning_lines() or a row of sensor_rows(): every warning
    it stands for, one a line, each led by its sensors' segments. '' for an unknown key."""
    about, general = sensor_warnings(status, stale_s)
    kind, _, arg = key.partition(":")
    if kind == "kind":
        return "\n".join(_full(w) for w in about if w.kind == arg)
    if kind == "note":
        if arg == "more":
            return "\n".join(general[MAX_GENERAL:])
        return general[int(arg)] if arg.isdigit() and int(arg) < len(general) else ""
    if kind == "sensor":
        row = next((r for r in sensor_rows(status, stale_s) if str(r["sensor_id"]) == arg), None)
        return row["detail"] if row else ""
    return ""


def _state(sensor: dict, kinds: List[str]) -> str:
    """A sensor's state in a few characters for the Sensors table."""
    if "silent" in kinds:
        return "silent"
    if "lost" in kinds:
        return "lost"
    if kinds:
        return dict((k, f[-1]) for k, _, f in KINDS)[kinds[0]]
    quality = sensor.get("quality", "")
    return {"good": "ok", "not calibrated": "uncalibrated", "not assigned": "unassigned"}.get(quality, quality)


def sensor_rows(status: dict, stale_s: float = 0.2) -> List[dict]:
    """Per sensor of live_status(): its label (segment, else name), state (a few characters),
    icon, and detail: its figures and every warning about it in full (the row's tooltip)."""
    about, _ = sensor_warnings(status, stale_s)
    rows = []
    for s in status.get("sensors", []):
        name, segment = _sensor_name(s), s.get("segment") or ""
        mine = [w for w in about if name in w.names]
        kinds = [w.kind for w in mine]
        age, latency = s.get("age_s", -1.0), s.get("latency_ms")
        figures = (f"{name} on {segment or 'no segment'}: {s.get('rate_hz', 0.0):.0f} Hz, "
                   f"{s.get('missing', 0)} missing, last sample "
                   f"{f'{age * 1000:.0f} ms ago' if age >= 0 else 'never'}, latency "
                   f"{f'{latency:.1f} ms' if latency is not None else '-'}; "
                   f"calibration: {s.get('quality', '-')}")
        rows.append({"sensor_id": s["sensor_id"], "label": label_of(name, segment),
                     "state": _state(s, kinds), "icon": "ERROR" if mine else "CHECKMARK",
                     "detail": "\n".join([figures] + [_full(w) for w in mine])})
    return rows
