# SPDX-License-Identifier: GPL-3.0-or-later
"""Which H-Anim segment each sensor id of a live source is on: MicroCap's default suit order, or
what the user types in the Sensors field (live.py uses it; also importable as live.parse_assignment);
and a recorded take's sensors assigned from its pose and motion (assign_take_sensors, the Sensors
panel's Assign button: microcap assign --auto)."""
from __future__ import annotations

import json
import os
from typing import Dict, List

from .core import require
from .errors import AssignmentError, LiveError, TakeNotFoundError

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


def assign_take_sensors(path: str, pose: str = "tpose", rig: str = "hanim/loa1") -> List[str]:
    """Finds every sensor's segment of the take at `path` from the held `pose` and the motion after
    it and writes it into the take (microcap assign --auto). Returns one line per sensor (segment
    and confidence, the least sure first). AssignmentError naming the sensors, and nothing
    written, when two cannot be told apart."""
    if not path or not os.path.isfile(path):
        raise TakeNotFoundError(f"{path or 'no take given'}: no such take file")
    core = require()
    auto = core.auto_assign
    try:
        result = auto.assign_take(path, rig=rig, pose=pose)
    except auto.AssignError as exc:
        raise AssignmentError(f"{path}: {exc}") from None
    except (core.TakeError, ValueError) as exc:
        raise AssignmentError(f"{path}: {exc}") from None
    return auto.report_lines(result)
