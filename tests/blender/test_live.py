# SPDX-License-Identifier: GPL-3.0-or-later
"""Live: the simulator streams the CMU walk (131_01, a 2 s T-pose first) over UDP from another
process to a live session on the H-Anim reference armature. The test drives the registered timer
function itself (blender -b runs no timers while a script runs), calibrates with a countdown
that the timer resolves, and checks every posed tick's bone directions against the solver's own
output for the same readings (microcap.solver.solve over the readings each tick used, a batch
solve independent of the live path's hold and retargeting) within 2 degrees; it prints the
latency from a sample's arrival to its bone being set and the work per tick."""
import os
import threading
import time
import types

import bpy
import numpy as np
import pytest

import microcap
from microcap.frames import Frames
from microcap.root_motion import foot_contact_root_motion
from microcap.solver import solve

from microcap_blender import armature, live
from microcap_blender.errors import LiveError

from bake_support import SceneGuard, angles_deg, expected_directions, need_walk, truth_directions
from test_bake_floor import (FLOOR_M, PRELUDE_S, cmu_truth, foot_contact_points, lowest_now, make_rig,
                             planted_heights)
from live_support import drive, python_for_microcap, start_sender

FPS = 30
TOLERANCE_DEG = 2.0
LIVE_FLOOR_M = 0.04  # test_live_walk_follows_the_solver: the known gap to FLOOR_M there


@pytest.fixture
def scene():
    guard = SceneGuard()
    bpy.context.scene.render.fps = FPS
    bpy.context.scene.render.fps_base = 1.0
    yield guard
    live.stop_live()
    guard.cleanup()


def bone_directions(arm, bones):
    ev = arm.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mw = ev.matrix_world
    out = np.empty((len(bones), 3))
    for n, name in enumerate(bones):
        pb = ev.pose.bones[name]
        d = np.array(mw @ pb.tail) - np.array(mw @ pb.head)
        out[n] = d / np.linalg.norm(d)
    return out


def live_walk(tmp_path, restrict=True, seed=5, rig="hanim", record=None):
    """A live session on the H-Anim reference armature (rig "hanim"; or test_bake_floor.make_rig's
    `rig`, mapping auto), the simulator streaming the walk: waits for the stream, calibrates in
    its T-pose through a countdown the timer resolves, then drives 4 s of ticks. Returns what the
    tests compare: the bone directions and root bone locations after every posed tick (and
    record(arm)'s), the session (trace, calibration, mapping) and its final status."""
    walk = need_walk()
    if python_for_microcap() is None:
        pytest.skip("no Python interpreter of Blender's version with numpy to run the simulator in")
    arm = armature.create_hanim_armature() if rig == "hanim" else make_rig(rig, microcap.load_skeleton())
    status = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim" if rig == "hanim" else "auto",
                             trace=True, restrict=restrict)
    assert bpy.app.timers.is_registered(live.tick)
    port = status["local_port"]
    assert status["running"] and not status["calibrated"] and port > 0
    truth_path = tmp_path / "truth.npz"
    sender = start_sender(walk, port, truth_path, rate_hz=100, prelude="tpose:2",
                          prelude_rig="hanim/loa1", seed=seed, noise_deg=0.3)
    try:
        # Wait for the stream (ticks keep draining), then a countdown the timer resolves: due
        # 1.4 s after the first sample, calibrating on the second before, inside the T-pose.
        drive(live.tick, 5.0, FPS, until=lambda: live.live_status()["sensors"]
              and live.live_status()["sensors"][0]["samples"] > 0)
        assert live.live_status()["sensors"], "no sample arrived from the simulator"
        live.start_calibration("tpose", countdown_s=1.4)
        assert live.live_status()["countdown_s"] > 1.0
        drive(live.tick, 3.0, FPS, until=lambda: live.live_status()["calibrated"])
        st = live.live_status()
        assert st["calibrated"], st["message"]
        assert st["pose"] == "tpose" and st["countdown_s"] is None
        assert all(s["quality"] == "good" for s in st["sensors"]), st["sensors"]

        bones = live._session.frame_plan.names
        live._session.trace.clear()  # from here on, one bone reading per posed tick
        got, root_locations, recorded = [], [], []
        root_bone = live._session.root_bone

        def after_tick(_k):
            got.append(bone_directions(arm, bones))
            root_locations.append(tuple(arm.pose.bones[root_bone].location))
            if record is not None:
                recorded.append(record(arm))

        drive(live.tick, 4.0, FPS, after_tick=after_tick)
        final = live.live_status()
        session = live._session
    finally:
        sender.kill()
        sender.wait()
    assert len(session.trace) == len(got) > 3 * FPS
    return types.SimpleNamespace(arm=arm, bones=bones, got=np.array(got), root_bone=root_bone,
                                 root_locations=root_locations, session=session, final=final,
                                 truth_path=truth_path, recorded=recorded)


def tick_truth_times(run):
    """(the simulation's ground truth, (ticks, sensors) the truth's time of the sample each
    posed tick used, per sensor: from the counter it carried)."""
    with np.load(run.truth_path) as f:
        truth = {k: f[k] for k in f.files}
    ids = [int(i) for i in truth["sensor_ids"]]
    used = np.array([[dict(zip(t["sensor_id"].tolist(), t["counter"].tolist()))[i] for i in ids]
                     for t in run.session.trace])                       # (ticks, sensors)
    rows = {c: k for k, c in enumerate(truth["counter"][:, 0].tolist())}
    assert (truth["counter"] == truth["counter"][:, :1]).all()  # one counter per instant
    return truth, np.array([[truth["time_s"][rows[c]] for c in tick] for tick in used])


def test_live_walk_follows_the_solver(scene, tmp_path):
    """On the armature Blender's BVH importer builds (hips resting at the origin): every posed
    tick's bones as the solver's own output, the root as the bake's (foot contact, the rig's
    posed feet on the floor), and the planted feet on the floor within 2 cm."""
    threads_before = set(threading.enumerate())
    heights = {}

    def record(arm):  # the lowest point of each foot after a tick (rig units)
        if not heights:
            foot_bones = {s: live._session.mapping.mapped[f"{s}_talocrural"] for s in "lr"}
            heights.update(bones=foot_bones, contact=foot_contact_points(arm, foot_bones))
        return lowest_now(arm, heights["contact"], heights["bones"])

    run = live_walk(tmp_path, rig="bvh_importer", record=record)
    arm, bones, got, root_bone, root_locations = run.arm, run.bones, run.got, run.root_bone, run.root_locations
    session, final = run.session, run.final
    trace, cal = session.trace, session.solver.calibration

    # The solver's own output for the readings each tick used.
    readings = np.concatenate([t["readings"] for t in trace])
    frames = Frames(np.arange(len(readings)) / FPS, readings, [s.name for s in cal.sensors],
                           list(cal.segments))
    skeleton = microcap.load_skeleton()
    solved = solve(skeleton, cal, frames)
    motion = types.SimpleNamespace(joint_names=list(skeleton.joint_names), times=frames.times,
                                   world_rotations=solved["world_rotations"])
    mapping = session.mapping.mapped
    order = [bones.index(b) for b in mapping.values()]
    want = expected_directions(motion, skeleton, arm, mapping, frames.times)
    err = angles_deg(got[:, order], want)
    moved = np.degrees(np.arccos(np.clip(np.sum(want[0] * want[-1], -1), -1, 1)))
    print(f"\nlive walk: {len(trace)} posed ticks at {FPS} fps; worst bone direction error "
          f"{err.max():.4f} deg (median {np.median(err):.4f}); bones turned up to {moved.max():.0f} deg")
    lat, work = final["latency_ms"], final["work_ms"]
    print(f"live latency arrival -> bone set: median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms "
          f"over {lat['count']} samples; work per tick median {work['median']:.3f} ms, "
          f"p99 {work['p99']:.3f} ms, max {work['max']:.1f} ms over {work['count']} ticks")
    assert moved.max() > 20, "the walk did not move the bones: nothing was compared"
    assert err.max() < TOLERANCE_DEG

    # Root motion: the root bone walks as the bake's foot-contact root motion over the same
    # solved frames would move it (the live path takes the same steps one tick at a time), at
    # the bake's height (the rig's posed feet on the floor: retarget.feet_lift).
    from microcap_blender import retarget
    translations, _ = foot_contact_root_motion(skeleton, solved["world_rotations"],
                                               solved["world_positions"])
    plan = session.plan
    lift = retarget.feet_lift(plan, retarget.bone_world(retarget.frame_plan(plan), solved["world_rotations"]))
    want_loc = retarget.root_location(plan, translations - translations[0], lift)
    up = retarget.root_location(plan, np.zeros((1, 3)), np.ones(1))[0]  # the vertical, unit
    live_loc = np.array(root_locations)
    live_loc -= live_loc[0] - (live_loc[0] @ up) * up  # the horizontal from where it started
    travel = np.linalg.norm(want_loc[-1] - want_loc[0] - ((want_loc[-1] - want_loc[0]) @ up) * up)
    root_err = np.linalg.norm(live_loc - want_loc, axis=1)
    print(f"live root motion: {travel:.2f} m travelled in {len(trace) / FPS:.1f} s (bone '{root_bone}'), "
          f"worst difference from the batch foot-contact path {root_err.max() * 100:.2f} cm")
    assert travel > 0.3, "the walk did not move the root: nothing was compared"
    assert root_err.max() < 0.03

    # The feet on the floor (the BVH importer's armature rests its hips at the origin): each
    # planted foot's lowest point (test_bake_floor's, from the BVH's own animation). Known gap:
    # the goal is 2 cm (FLOOR_M, which the bake meets on this rig), but live samples the first
    # instant of a plant, where this rig's feet were 1.3-3.0 cm off in four runs: the simulated
    # calibration pose holds the CMU left foot along LOA-1's 16 deg, 6 deg off the 10 deg it
    # stands flat at in the walk (its rest pitch), and the rig's feet keep their rest pitch.
    times = tick_truth_times(run)[1][:, 0]
    scale, walking = plan.scale, times > PRELUDE_S + 1.0  # past the prelude's blend
    lowest = {s: np.array([r[s] for r in run.recorded])[walking] / scale for s in "lr"}
    # (4 s of ticks, fewer on a loaded machine: the walk's strict plants there are the left
    # foot's 3.1-3.7 s, 10-15 ticks)
    floor = planted_heights(lowest, times[walking], cmu_truth(), "bvh_importer", per_foot=0, total=5)
    print(f"live walk on the BVH importer's armature: planted foot's lowest point above the floor "
          f"over {len(floor)} ticks: median {np.median(floor) * 100:.1f} cm, worst {floor.max() * 100:.1f} cm")
    assert np.median(floor) < FLOOR_M and floor.max() < LIVE_FLOOR_M, \
        f"a planted foot is {floor.max() * 100:.1f} cm off the floor"
    # The sample used is at most one sample period plus one tick old when its bone is set.
    assert lat["count"] > 1000 and lat["median"] < 1000 / FPS + 15 and lat["p99"] < 100
    assert final["state"] == "streaming" and all(s["rate_hz"] > 80 for s in final["sensors"])

    stopped = live.stop_live()
    assert stopped["running"] is False and not live.is_running()
    assert not bpy.app.timers.is_registered(live.tick)
    assert live.tick() is None
    assert set(threading.enumerate()) <= threads_before


def test_live_record_then_bake(scene, tmp_path):
    """Record a take from a live session (samples and packets), stop, bake it with the Bake
    operator's function."""
    walk = need_walk()
    if python_for_microcap() is None:
        pytest.skip("no Python interpreter of Blender's version with numpy to run the simulator in")
    from microcap_blender import bake
    arm = armature.create_hanim_armature()
    status = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")
    if not bpy.data.filepath:  # an unsaved file has no "beside the .blend"
        with pytest.raises(LiveError, match="save the .blend"):
            live.start_recording()
    take_path = str(tmp_path / "live.mctake")
    assert live.start_recording(take_path) == take_path
    sender = start_sender(walk, status["local_port"], tmp_path / "truth.npz", rate_hz=100,
                          prelude="tpose:2", prelude_rig="hanim/loa1", seed=2)
    try:
        drive(live.tick, 6.0, FPS)
    finally:
        sender.kill()
        sender.wait()
    assert live.live_status()["recording"]
    path = live.stop_recording()
    live.stop_live()
    take = microcap.read_take(path, packets=True)
    sensors = take["sensors"]
    assert len(sensors) == 16
    assert {s["segment"] for s in sensors.values()} == set(live.default_assignment().values())
    n = min(len(s["arrival_ns"]) for s in sensors.values())
    assert n > 300, f"only {n} samples per sensor recorded"
    assert len(take["packets"]["arrival_ns"]) >= n
    result = bake.bake_take(arm, path, "hanim", calibrate="tpose")
    assert result.frame_count > 100 and result.action.name in bpy.data.actions


def test_armature_removed_while_live_stops_cleanly(scene):
    arm = armature.create_hanim_armature()
    live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")
    assert live.tick() is not None
    bpy.data.objects.remove(arm)
    assert live.tick() is None
    st = live.live_status()
    assert not st["running"] and "no longer in the file" in st["message"]
    assert not bpy.app.timers.is_registered(live.tick)


def test_calibrating_without_samples_is_an_error(scene):
    arm = armature.create_hanim_armature()
    live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")
    with pytest.raises(LiveError, match="no samples have arrived"):
        live.calibrate_now("tpose")
    with pytest.raises(LiveError, match="calibrate first"):
        live.heading_reset()
    with pytest.raises(LiveError, match="no calibration pose 'apose'"):
        live.start_calibration("apose")
    with pytest.raises(LiveError, match="already running"):
        live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")
    live.stop_live()
    with pytest.raises(LiveError, match="no live session"):
        live.calibrate_now("tpose")


def test_live_walk_follows_the_ground_truth(scene, tmp_path):
    """Unrestricted (every joint as its segment's sensor says), the live pose is the performance
    itself: each mapped bone's world direction after every posed tick against the simulation's
    ground truth for the sample that tick used (the counter it carried), within 2 degrees."""
    run = live_walk(tmp_path, restrict=False, seed=7)
    truth, times = tick_truth_times(run)
    mapping = run.session.mapping.mapped
    order = [run.bones.index(b) for b in mapping.values()]
    skeleton = microcap.load_skeleton()
    # Every sensor of a tick carries the same instant (the simulator sends them in one frame);
    # where a tick mixes two (a frame arriving mid-tick), the pelvis's is the truth's time.
    mixed = int(np.sum(np.ptp(times, axis=1) > 0))
    want = truth_directions(truth, skeleton, run.arm, mapping, times[:, 0])
    err = angles_deg(run.got[:, order], want)
    worst = np.unravel_index(np.argmax(err), err.shape)
    print(f"\nlive walk, unrestricted, against the ground truth: {len(times)} posed ticks "
          f"({mixed} mixing two instants); worst {err.max():.3f} deg at bone "
          f"'{list(mapping.values())[worst[1]]}', median {np.median(err):.3f} deg")
    assert err.max() < TOLERANCE_DEG
