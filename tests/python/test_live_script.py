# SPDX-License-Identifier: GPL-3.0-or-later
"""scripts/live.sh for real: Blender's window (under Xvfb, Mesa's software OpenGL: no GPU here),
the simulator streaming the built-in performance over UDP, the add-on started as the panel's
Start button starts it and calibrated in the simulated T-pose. The script's --screenshot mode
saves the window and the live status after 10 s: the character must be calibrated, posed by
every sensor, and moving."""
import json
import os
import shutil
import socket
import subprocess

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_live_sh_drives_the_character_in_a_window(tmp_path):
    if "asan" in os.environ.get("LD_PRELOAD", ""):
        pytest.skip("live.sh runs Blender's window with the plain build: the unsanitized Python suite runs it")
    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run is not installed (package xvfb; scripts/setup.sh installs it): no display to open Blender in")
    if shutil.which("blender") is None:
        pytest.skip("blender is not installed (scripts/setup.sh installs it)")
    shot, status_path = tmp_path / "live.png", tmp_path / "live.json"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    run = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", "scripts/live.sh",
                          "--port", str(free_udp_port()), "--screenshot", str(shot), "--after", "10",
                          "--status", str(status_path)],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    said = [line for line in (run.stdout + run.stderr).splitlines() if "live" in line]
    print("\n" + "\n".join(said))
    assert run.returncode == 0, run.stderr[-2000:]
    status = json.loads(status_path.read_text())
    assert "error" not in status, status["error"] if "error" in status else ""
    print(f"live.sh: {status['state']}, {status['message']}; {status['posed_ticks']} posed ticks; "
          f"work per tick median {status['work_ms']['median']:.2f} ms")
    assert status["running"] and status["state"] == "streaming" and status["calibrated"]
    assert status["pose"] == "tpose" and status["mapping"] == "H-Anim"
    assert len(status["sensors"]) == 16 and all(s["rate_hz"] > 50 for s in status["sensors"])
    assert status["posed_ticks"] >= 3
    before, after = status["pose_before"], status["pose_after"]
    assert before and set(before) == set(after)
    turned = max(np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(before[b], after[b]))))))
                 for b in before)
    print(f"live.sh: the most a bone turned in the last second: {turned:.1f} deg")
    assert turned > 5, "the character did not move in the last second"
    assert shot.stat().st_size > 50_000  # a window with the character in it, not an empty file
