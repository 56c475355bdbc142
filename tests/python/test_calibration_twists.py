# SPDX-License-Identifier: GPL-3.0-or-later
"""Perfect sensors (no noise, no drift) and the twist refinement (calibration.refine_mounting_twists):
the calibration pose comes out as the rig defines it, within the joints' limits, and the
refinement never makes the solve worse. On the shared CMU walk (131_01, a T-pose put before it)
and the built-in performance (which opens with the rig's T-pose), seeds not used while developing.

- The held pose: every sensed segment's solved orientation in the calibration window is the
  pose's, turned about the segment's own axis by exactly the twist the refinement reports
  (within 0.5 deg); no joint loses more than 0.5 deg to its limits there, and no frame of it is
  flagged LIMITED; the calibration warns of nothing.
- The built-in performance holds exactly the rig's T-pose and moves within the rig's limits: no
  twist, every joint of the held pose within 0.5 deg of the pose's, no frame LIMITED at all
  (convert's "held at its limits" warning stays quiet).
- The CMU walk's prelude points each bone the rig's way but keeps the BVH's twist of the arms,
  so its elbows bend about an axis turned about 25 deg from the rig's: the refinement turns each
  arm as a whole (upper arm, forearm, hand alike), and must leave the pose within the limits.
- Error against the truth (bone directions, evaluate.py): unrestricted, with the refinement no
  worse than without (a twist about a segment's own axis moves no bone); restricted, no worse
  either (the refinement's purpose: less taken away by the dynamics model)."""
import math
import os

import numpy as np
import pytest

import microcap
from microcap import evaluate, quat
from microcap.calibration import calibrate
from microcap.frames import frames_from_take
from microcap.simulate import SimulationOptions, simulate_to_take
from microcap.solver import SolveFlags, solve
from microcap.take import read_take

POSE_DEG = 0.5


def _take(tmp_path_factory, motion_path, seed):
    # The performance opens with the rig's own T-pose; the CMU walk gets one put before it.
    prelude = dict(prelude="tpose:2", prelude_rig="hanim/loa1") if motion_path else {}
    opts = SimulationOptions(rate_hz=100, mount_deg=30, noise_deg=0.0, seed=seed, **prelude)
    path = str(tmp_path_factory.mktemp("perfect") / "take.mctake")
    truth = simulate_to_take(motion_path, opts, path)
    return frames_from_take(read_take(path)), truth


@pytest.fixture(scope="module", params=["cmu_walk", "performance"])
def perfect(request, tmp_path_factory):
    if request.param == "cmu_walk":
        path = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                            "..", "shared", "data", "cmu_bvh", "131_01.bvh")
        if not os.path.isfile(path):
            pytest.skip(f"real test data not present: {os.path.abspath(path)} is missing")
        frames, truth = _take(tmp_path_factory, path, seed=17)
    else:
        frames, truth = _take(tmp_path_factory, None, seed=23)
    sk = microcap.load_skeleton()
    out = {"kind": request.param, "frames": frames, "truth": truth, "skeleton": sk}
    for refine in (False, True):
        cal = calibrate(sk, frames, "tpose", refine_twists=refine)
        out[refine] = {"calibration": cal, "restricted": solve(sk, cal, frames, restrict=True),
                       "free": solve(sk, cal, frames, restrict=False)}
    return out


def _held_pose_errors(sk, cal, solved):
    """{segment: worst angle (deg) in the calibration window between its solved orientation and
    the pose's turned by the reported twist}, and the worst angle any joint lost to its limits."""
    first, end = cal.window
    pose = sk.pose_world_rotations(cal.pose)
    names, segs = list(sk.joint_names), list(sk.segment_names)
    x_axes = quat.rotate(sk.joint_frames, np.float32([1, 0, 0]))
    out = {}
    for s in cal.sensors:
        j = names.index(s.segment) if s.segment in names else segs.index(s.segment)
        twist = quat.from_axis_angle(x_axes[j] / np.linalg.norm(x_axes[j]), np.float32(math.radians(s.twist_deg)))
        want = quat.multiply(pose[j], twist)
        got = solved["world_rotations"][first:end, j]
        dots = np.abs(np.sum(got * want, axis=-1)).clip(0, 1)
        out[s.segment] = float(np.degrees(2 * np.arccos(dots)).max())
    lost = float(np.degrees(solved["removed_angles"][first:end]).max())
    return out, lost


def _bone_error(perfect, solved):
    frames = perfect["frames"]
    return evaluate.summary(evaluate.bone_direction_errors(
        perfect["skeleton"], solved["world_rotations"], perfect["truth"],
        times=frames.start_s + frames.times))["mean"]


def test_the_held_pose_is_the_rigs_within_its_limits(perfect):
    sk = perfect["skeleton"]
    cal, solved = perfect[True]["calibration"], perfect[True]["restricted"]
    twists = {s.segment: round(s.twist_deg, 1) for s in cal.sensors if abs(s.twist_deg) >= 0.05}
    errors, lost = _held_pose_errors(sk, cal, solved)
    first, end = cal.window
    limited = int(np.count_nonzero(solved["flags"][first:end] & SolveFlags.LIMITED))
    print(f"\n{perfect['kind']}, perfect sensors: twists {twists}; held pose worst {max(errors.values()):.3f} "
          f"deg off the rig's pose (twist included), worst {lost:.3f} deg lost to the limits")
    assert cal.warnings == []
    assert max(errors.values()) < POSE_DEG, errors
    assert lost < POSE_DEG and limited == 0
    if perfect["kind"] == "performance":
        # The rig's own pose, within its limits throughout: nothing to refine, nothing limited.
        assert twists == {}
        assert int(np.count_nonzero(solved["flags"] & SolveFlags.LIMITED)) == 0
    else:
        # An arm turned in the pose turns as a whole: its elbow and wrist are not twisted.
        for side in "lr":
            arm = [s.twist_deg for s in cal.sensors if s.segment in (f"{side}_upperarm", f"{side}_forearm", f"{side}_carpal")]
            assert max(arm) - min(arm) < 1.0, (side, arm)


def test_the_refinement_never_makes_the_solve_worse(perfect):
    free = {r: _bone_error(perfect, perfect[r]["free"]) for r in (False, True)}
    restricted = {r: _bone_error(perfect, perfect[r]["restricted"]) for r in (False, True)}
    limited = {r: int(np.count_nonzero(perfect[r]["restricted"]["flags"] & SolveFlags.LIMITED)) for r in (False, True)}
    print(f"\n{perfect['kind']}, perfect sensors, mean bone-direction error (deg) without / with the "
          f"refinement: unrestricted {free[False]:.3f} / {free[True]:.3f}, restricted "
          f"{restricted[False]:.3f} / {restricted[True]:.3f}; frames LIMITED {limited[False]} / {limited[True]}")
    assert free[True] <= free[False] + 1e-3
    assert restricted[True] <= restricted[False] + 1e-3
    assert limited[True] <= limited[False]
