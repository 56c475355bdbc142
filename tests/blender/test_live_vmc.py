# SPDX-License-Identifier: GPL-3.0-or-later
"""VMC in, live in Blender: the simulator's VMC performer (microcap simulate --protocol vmc) sends
1.5 s of the built-in performance's walk over UDP from another process to a live session on the
H-Anim reference armature. The session poses it without a calibration and records it (the raw
OSC datagrams), and the take is baked. The live pose after the last bundle and the baked action
are checked against the simulation's truth within 0.05 degrees on every bone whose joint the
Unity humanoid carries, and the session's VMC out, read by liblo, against its solved pose within
0.01 degrees (all but the pelvis, sacroiliac: Unity's hips are H-Anim's root and pelvis
at once, so its turn is carried by the thighs)."""
import os
import subprocess
import time

import bpy
import numpy as np
import pytest

import microcap
from microcap.motion import Motion

from microcap_blender import armature, bake, live

from bake_support import angles_deg, evaluated_directions, expected_directions
from live_support import PACKAGE_PARENT, drive, live_scene, python_for_microcap  # noqa: F401 (fixture)

RATE = 60
TOLERANCE_DEG = 0.05
SENDER = """
import sys
from microcap.vmc_performer import simulate_vmc
simulate_vmc(sys.argv[1], rate_hz=60.0, start_s=8.0, duration_s=1.5, truth_path=sys.argv[2])
"""


class VmcReceiver:
    """liblo (Debian's python3-liblo) listening as a VMC marionette, keeping each bone's last
    transform; None where Blender's Python cannot import liblo (the chroots' Blenders)."""

    def __init__(self):
        try:
            import liblo
        except ImportError as exc:
            print(f"VMC out not checked here: python3-liblo is not importable from Blender's Python ({exc})")
            self.server, self.url = None, None
            return
        self.bones = {}
        self.server = liblo.ServerThread()
        self.server.add_method("/VMC/Ext/Bone/Pos", "sfffffff", self._bone)
        self.server.add_method("/VMC/Ext/Root/Pos", "sfffffff", self._bone)
        self.server.start()
        self.url = f"udp://127.0.0.1:{self.server.port}"

    def _bone(self, path, args):
        self.bones["Root" if path.endswith("Root/Pos") else args[0]] = args[1:]

    def pose(self, skeleton):
        """The last bones received as LOA-1 world rotations (Unity's frame mirrored back)."""
        names = microcap.pose_source.pose_skeleton("vmc")["bones"]
        rotations = np.tile(np.float32([0, 0, 0, 1]), (1, len(names), 1))
        positions = np.zeros((1, len(names), 3), np.float32)
        for name, (x, y, z, qx, qy, qz, qw) in dict(self.bones).items():
            positions[0, names.index(name)] = (-x, y, z)
            rotations[0, names.index(name)] = microcap.qmath.normalize(np.array([qx, -qy, -qz, qw]))
        local, root = microcap.pose_source.PoseMapper(skeleton, "vmc").map(rotations, positions)
        return microcap.forward_kinematics(skeleton, local[0], root[0])[0]

    def close(self):
        self.server.stop()
        self.server.free()


def test_vmc_live_record_and_bake_match_the_truth(scene, tmp_path):
    exe = python_for_microcap()
    if exe is None:
        pytest.skip("no Python interpreter of Blender's version with numpy to run the simulator in")
    bpy.context.scene.render.fps = RATE
    bpy.context.scene.render.fps_base = 1.0
    arm = armature.create_hanim_armature()
    receiver = VmcReceiver()
    status = live.start_live(arm, "udp://127.0.0.1:0?protocol=vmc", "hanim", trace=True,
                             vmc_out=receiver.url)
    assert status["calibrated"], "a pose source needs no calibration"
    take_path = live.start_recording(str(tmp_path / "vmc.mctake"))
    truth_path = tmp_path / "truth.npz"
    sender = subprocess.Popen([exe, "-c", SENDER, f"udp://127.0.0.1:{status['local_port']}", str(truth_path)],
                              env=dict(os.environ, PYTHONPATH=PACKAGE_PARENT),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        drive(live.tick, 20.0, RATE, until=lambda: sender.poll() is not None)
        drive(live.tick, 0.3, RATE)  # the last bundles
    finally:
        sender.kill()
        _, err = sender.communicate()
    assert sender.returncode == 0 or truth_path.exists(), err.decode()
    truth = np.load(truth_path)
    skeleton = microcap.load_skeleton()
    names = list(skeleton.joint_names)
    keep = [j for j, n in enumerate(names) if n != "sacroiliac"]
    st = live.live_status()
    assert st["posed_ticks"] > RATE, st
    assert all(s["quality"] == "pose source" for s in st["sensors"]), st["sensors"]
    last = live._session.trace[-1]["world"]
    err_live = np.degrees(microcap.qmath.angle(last[keep], truth["world_rotations"][-1][keep]))
    assert err_live.max() < TOLERANCE_DEG, dict(zip([names[j] for j in keep], err_live))

    if receiver.server is not None:  # VMC out, read by liblo: the last tick's solved pose
        time.sleep(0.2)
        received = receiver.pose(skeleton)
        receiver.close()
        err_out = np.degrees(microcap.qmath.angle(received[keep], last[keep]))
        print(f"VMC out against the solved pose: worst {err_out.max():.5f} deg")
        assert err_out.max() < 0.01, dict(zip([names[j] for j in keep], err_out))

    path = live.stop_recording()
    live.stop_live()
    take = microcap.read_take(path, packets=True)
    assert len(take["packets"]["arrival_ns"]) >= len(truth["times"]) - 2  # every bundle kept, give or take
    first_s = min(float(np.nanmin(s["device_time_s"])) for s in take["sensors"].values())
    result = bake.bake_take(arm, path, "hanim", calibrate="none", reduce_error_deg=0.001)
    offset = int(round(first_s * RATE))
    frames = np.arange(result.frame_start, result.frame_start + min(result.frame_count, 40))
    times = truth["times"][offset + frames - result.frame_start]
    motion = Motion.from_local(skeleton, truth["times"], truth["local_rotations"], truth["root_translations"])
    mapped = {j: b for j, b in result.mapping.bones.items() if b and j != "sacroiliac"}
    want = expected_directions(motion, skeleton, arm, mapped, times)
    got = evaluated_directions(arm, list(mapped.values()), frames)
    err = angles_deg(got, want)
    print(f"VMC bake against the truth: worst {err.max():.4f} deg over {len(frames)} frames, "
          f"{len(mapped)} bones; live {err_live.max():.4f} deg")
    assert err.max() < TOLERANCE_DEG, dict(zip(mapped, err.max(axis=0)))
