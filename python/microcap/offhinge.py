# SPDX-License-Identifier: GPL-3.0-or-later
"""Off-hinge test motions: procedural motions on LOA-1 in which the knees do what real knees do in
hops, landings, lunges and kneeling and a hinge cannot: ab/adduct and turn the tibia by 5-15
degrees. LOA-1's knee is a hinge (docs/dynamics.md), so restricting these motions must hand
what the knee may not take to the hip's twist and the ankle, or the shank and foot move off
where the sensors put them (issue 14). The built-in performance (microcap.performance) stays
as it is; these are motions of their own, made the same way.

    motion = offhinge_motion()          # a microcap.motion.Motion on LOA-1 (14.5 s at 60 Hz)
    bvh = performance.performance_bvh(motion=motion)   # for simulate()/simulate_to_take()

Timeline (seconds; every change eased with performance's quintic smoothstep):

    0.0 - 3.0    the performance's opening: T-pose hold to 2 s, then a relaxed stand
    3.0 - 6.0    three hops on both feet: crouch, push off on the toes, land and absorb
    6.0 - 7.5    a deep landing (knees to 95 degrees), the knees collapsing inward
    7.5 - 10.5   a lunge forward on the left leg, then on the right
    10.5 - 13.5  kneeling on the right knee, the left foot planted in front
    13.5 - 14.5  standing relaxed

The knees' ab/adduction and tibia twist grow with their flexion (a straight knee locks; real
knees collapse inward and turn as they bend under load), up to 15 and 12 degrees.
"""
from __future__ import annotations

import math

import numpy as np

from .performance import (DEFAULT_RATE_HZ, _ramp, _window, held_then_relaxed,
                          performance_local_rotations, performance_motion)

DURATION_S = 14.5
PHASES = (("tpose", 0.0, 2.0), ("arms down", 2.0, 3.0), ("hops", 3.0, 6.0),
          ("landing", 6.0, 7.5), ("lunges", 7.5, 10.5), ("kneeling", 10.5, 13.5),
          ("stand", 13.5, DURATION_S))


def offhinge_parameters(times, skeleton):
    """(F, J, 3) joint-frame swing-twist parameters (degrees), the root's heading and forward lean
    (F,), (F,) degrees, as performance.performance_parameters."""
    t = np.asarray(times, np.float64)
    ix = {n: i for i, n in enumerate(skeleton.joint_names)}
    P, add, _ = held_then_relaxed(t, skeleton)
    lean = np.zeros(len(t))
    heading = np.zeros(len(t))

    def leg(side, amount, hip, knee, ankle, valgus, turn):
        """One leg bent by `amount` (F,) in [0, 1]: hip, knee, ankle flexion (degrees) and the
        knee's off-hinge part, ab/adduction (Y) and tibia twist (X), which LOA-1 locks."""
        sign = 1.0 if side == "l" else -1.0
        add(f"{side}_hip", "z", -hip * amount)
        add(f"{side}_knee", "z", knee * amount)
        add(f"{side}_talocrural", "z", -ankle * amount)
        add(f"{side}_knee", "y", sign * valgus * amount)
        add(f"{side}_knee", "x", sign * turn * amount)

    # Hops: a crouch once a second (the landing absorbs into the next take-off), the ankles
    # pushing off on the toes between crouches, the arms swinging up with the push.
    e = _window(t, 3.0, 3.3, 5.7, 6.0)
    u = 2 * math.pi * (t - 3.0)
    crouch = e * (0.5 - 0.5 * np.cos(u))
    push = e * np.maximum(np.sin(u - math.pi / 2), 0.0) ** 2
    for side in ("l", "r"):
        leg(side, crouch, 45.0, 70.0, 25.0, 12.0, 10.0)
        add(f"{side}_talocrural", "z", 20.0 * push)
        add(f"{side}_shoulder", "z", 50.0 * push)
        add(f"{side}_elbow", "z", 40.0 * crouch + 60.0 * push)  # the arms swing bent
    lean += 15.0 * crouch

    # A deep landing: the knees bend to 95 degrees and collapse inward (valgus) as they absorb.
    land = _window(t, 6.0, 6.5, 6.9, 7.5)
    for side in ("l", "r"):
        leg(side, land, 70.0, 95.0, 35.0, 15.0, 12.0)
        add(f"{side}_shoulder", "z", 40.0 * land)
        add(f"{side}_elbow", "z", 70.0 * land)
    lean += 25.0 * land

    # Lunges: the front thigh forward, its knee over the foot and a little inward; the rear leg
    # back, its knee bent and turned out.
    for front, rear, a, b in (("l", "r", 7.5, 9.0), ("r", "l", 9.0, 10.5)):
        w = _window(t, a, a + 0.5, b - 0.5, b)
        leg(front, w, 80.0, 90.0, 20.0, 10.0, 8.0)
        leg(rear, w, -12.0, 80.0, -15.0, -6.0, -12.0)
        add("vl5", "z", 8.0 * w)
        for side in ("l", "r"):
            add(f"{side}_elbow", "z", 90.0 * w)  # hands on the hips
    # Kneeling on the right knee: the left foot planted in front, the right shank on the floor.
    k = _window(t, 10.5, 11.3, 12.7, 13.5)
    leg("l", k, 90.0, 90.0, 15.0, 8.0, 10.0)
    leg("r", k, 0.0, 110.0, -20.0, -8.0, -12.0)
    add("vl5", "z", 10.0 * k)
    P[:, ix["humanoid_root"]] = 0.0
    return P, heading, lean


def offhinge_local_rotations(times, skeleton):
    """(F, J, 4) float64 local rotations of the off-hinge motion (without the root translation)."""
    return performance_local_rotations(times, skeleton, parameters=offhinge_parameters)


def offhinge_motion(rate_hz: float = DEFAULT_RATE_HZ, skeleton=None, duration_s: float = DURATION_S):
    """The off-hinge motion as a microcap.motion.Motion on `skeleton` (default LOA-1), its root
    path from foot contact."""
    return performance_motion(rate_hz, skeleton, duration_s, local_rotations=offhinge_local_rotations)
