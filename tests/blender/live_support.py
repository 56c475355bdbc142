# SPDX-License-Identifier: GPL-3.0-or-later
"""Helpers for the live tests and bench: the simulator streaming a BVH over UDP from another
process (so its sending does not compete with Blender's Python for the GIL), and a tick loop
driving live.tick() by hand (blender -b runs no timers while a script runs)."""
import os
import subprocess
import sys
import time

import pytest

import microcap

PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(microcap.__file__)))

SENDER = """
import sys, json
from microcap.simulate import SimulationOptions, run
motion, sink, truth, opts = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
run(motion, sink, SimulationOptions(**opts), realtime=True, truth_path=truth)
"""


def python_for_microcap():
    """An interpreter of Blender's own Python version (the built module is for it), or None."""
    want = f"{sys.version_info[0]}.{sys.version_info[1]}"
    for exe in (sys.executable, f"/usr/bin/python{want}", "/usr/bin/python3"):
        if not exe or not os.path.isfile(exe):
            continue
        try:
            out = subprocess.run([exe, "-c", "import sys, numpy; print('%d.%d' % sys.version_info[:2])"],
                                 capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if out.returncode == 0 and out.stdout.strip() == want:
            return exe
    return None


def start_sender(motion, port, truth_path, **options):
    """The simulator in a subprocess, sending MicroCap frames to udp://127.0.0.1:PORT in real time."""
    import json
    exe = python_for_microcap()
    if exe is None:
        return None
    env = dict(os.environ, PYTHONPATH=PACKAGE_PARENT)
    return subprocess.Popen([exe, "-c", SENDER, motion, f"udp://127.0.0.1:{port}", str(truth_path),
                             json.dumps(options)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def drive(tick, seconds, fps, after_tick=None, until=None):
    """Calls `tick` (the registered timer function) at `fps` for `seconds`, as Blender's timer loop
    would, sleeping between calls; after_tick(k) runs after each call (outside the tick's time).
    Stops early when until() is true or the tick returns None."""
    period = 1.0 / fps
    end = time.monotonic() + seconds
    k = 0
    next_t = time.monotonic()
    while time.monotonic() < end:
        if tick() is None:
            return k
        if after_tick is not None:
            after_tick(k)
        k += 1
        if until is not None and until():
            return k
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()
    return k


@pytest.fixture(name="scene")
def live_scene():
    """The scene as the test found it afterwards, and no live session left running (a test
    module takes it with `from live_support import live_scene`)."""
    from bake_support import SceneGuard
    from microcap_blender import live
    guard = SceneGuard()
    yield guard
    live.stop_live()
    guard.cleanup()


def trace_errors(ticks, truth_path, skeleton, pelvis_segment="pelvis"):
    """Limb-direction errors (evaluate.summary) of a live session's traced ticks against the
    simulator's truth: each tick compared at the instant its pelvis sample was made (the counter
    it carried), after one global rotation. Returns (summary, ticks compared)."""
    import numpy as np
    from microcap import evaluate
    with np.load(truth_path) as f:
        truth = {k: f[k] for k in f.files}
    pelvis = int(truth["sensor_ids"][list(truth["segments"]).index(pelvis_segment)])
    rows = {c: k for k, c in enumerate(truth["counter"][:, 0].tolist())}
    used = [dict(zip(t["sensor_id"].tolist(), t["counter"].tolist())).get(pelvis) for t in ticks]
    keep = [k for k, c in enumerate(used) if c in rows]
    world = np.stack([ticks[k]["world"] for k in keep])
    times = truth["time_s"][[rows[used[k]] for k in keep]]
    return evaluate.summary(evaluate.bone_direction_errors(skeleton, world, truth, times=times)), len(keep)
