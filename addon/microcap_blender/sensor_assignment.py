# SPDX-License-Identifier: GPL-3.0-or-later
"""Which H-Anim segment each sensor id of a live source is on: MicroCap's default suit order, or
what the user types in the Sensors field (live.py uses it; also importable as live.parse_assignment)."""
from __future__ import annotations

import json
from typing import Dict

from .core import require
from .errors import LiveError

MAX_SENSORS = 256          # microcap.Source's kMaxSensors


def default_assignment() -> Dict[int, str]:
    """Sensor id -> H-Anim segment in the order MicroCap's simulator (and the frame protocol's
    reference suit) numbers its sensors: microcap.simulate.DEFAULT_SENSORS' segments, ids 0..15."""
    return {i: seg for i, seg in enumerate(require().simulate.DEFAULT_SENSORS.values())}


def parse_assignment(assignment) -> Dict[int, str]:
    """An assignment {sensor id: segment} from a dict, a JSON object text, "ID=SEGMENT, ..."
    text, or None / "" / "default" (default_assignment()). LiveError naming what is wrong."""
    if assignment is None or (isinstance(assignment, str) and assignment.strip() in ("", "default")):
        return default_assignment()
    if isinstance(assignment, str):
        text = assignment.strip()
        if text.startswith("{"):
            try:
                assignment = json.loads(text)
            except json.JSONDecodeError as exc:
                raise LiveError(f"sensor assignment: not valid JSON ({exc})") from None
        else:
            pairs = {}
            for item in text.replace(";", ",").split(","):
                if not item.strip():
                    continue
                key, sep, seg = item.partition("=")
                if not sep:
                    raise LiveError(f"sensor assignment: '{item.strip()}' is not ID=SEGMENT")
                pairs[key.strip()] = seg.strip()
            assignment = pairs
    if not isinstance(assignment, dict):
        raise LiveError(f"sensor assignment: expected {{sensor id: segment}}, got {type(assignment).__name__}")
    segments = set(require().load_skeleton().segment_names)
    out: Dict[int, str] = {}
    for key, seg in assignment.items():
        try:
            sid = int(key)
        except (TypeError, ValueError):
            raise LiveError(f"sensor assignment: sensor id '{key}' is not a number") from None
        if not 0 <= sid < MAX_SENSORS:
            raise LiveError(f"sensor assignment: sensor id {sid} is not in 0..{MAX_SENSORS - 1}")
        if seg not in segments:
            raise LiveError(f"sensor assignment: '{seg}' (sensor {sid}) is not a segment of H-Anim "
                            f"LOA-1 ({', '.join(sorted(segments))})")
        out[sid] = str(seg)
    if len(set(out.values())) != len(out):
        raise LiveError("sensor assignment: two sensors on one segment")
    return out
