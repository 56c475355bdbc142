# SPDX-License-Identifier: GPL-3.0-or-later
"""The devices keeping a connection with a live source (SlimeVR trackers), in words short enough
for the sidebar: microcap.Source.status()["connections"] made into rows for the Sensors panel
(ui.py) and live_status(). Plain functions, no bpy."""
from __future__ import annotations

from typing import Dict, List, Optional


def _age(seconds: float) -> str:
    """3 s, 12 min, 2.5 h."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def describe(connection: dict, assignment: Optional[Dict[int, str]] = None) -> dict:
    """One connection as a row: name, link, battery, reconnect (each a few characters), details
    (everything else, one line), and the figures they came from."""
    assignment = assignment or {}
    c = connection
    segments = [assignment.get(int(i)) or str(int(i)) for i in c["sensor_ids"]]
    if c["connected"]:
        link = f"ok {c['ping_ms']:.0f} ms" if c.get("ping_ms") is not None else "ok"
    else:
        link = f"lost {_age(max(0.0, c['last_heard_age_s']))}"
    level = c.get("battery_level")
    battery = f"{level * 100:.0f}%" if level is not None else "-"
    n = int(c["reconnects"])
    reconnect = "never" if n == 0 else f"{n}x, {_age(max(0.0, c['connected_age_s']))} ago"
    details = [c["firmware"] or "firmware unknown"]
    if c.get("firmware_build", -1) >= 0:
        details[0] += f" (build {c['firmware_build']})"
    if c.get("board", -1) >= 0:
        details.append(f"board {c['board']}")
    if c.get("battery_voltage") is not None:
        details.append(f"{c['battery_voltage']:.2f} V")
    if c.get("mac"):
        details.append(c["mac"])
    details.append("sensors " + ", ".join(segments) if segments else "no samples yet")
    return {"origin": int(c["origin"]), "name": f"T{int(c['origin'])}", "connected": bool(c["connected"]),
            "link": link, "battery": battery, "reconnect": reconnect, "details": "; ".join(details),
            "battery_level": level, "reconnects": n, "sensor_ids": [int(i) for i in c["sensor_ids"]],
            "segments": segments}


def describe_all(connections: List[dict], assignment: Optional[Dict[int, str]] = None) -> List[dict]:
    return [describe(c, assignment) for c in connections]
