# SPDX-License-Identifier: GPL-3.0-or-later
"""A VMC performer: an H-Anim LOA-1 pose sent as a Unity humanoid over OSC 1.0, for the simulator
(`microcap simulate --protocol vmc`) and for a live session's VMC out. Written from the OSC 1.0
specification and ../shared/reference/protocols.md, independently of the C++ decoder
(native/src/protocols/vmc.cpp) and of the native mapping (body/pose_map.h), so that a test that
sends here and receives there checks both.

OSC 1.0: strings are NUL-terminated and NUL-padded to a multiple of 4 bytes; i and f arguments
are big-endian 32-bit; a message is address, type tag string (",sfffffff"), arguments; a bundle
is "#bundle", an 8-byte time tag (1: "immediately"), then each element as i32 size + bytes.

The humanoid: Unity's T-pose with every rest rotation the identity (VRM-normalised), H-Anim's
rest pose but for the arms, level to the sides. A bone b driven by joint j has the world rotation
P_b = Q_j a_b, with Q_j the joint's solved world rotation and a_b the smallest rotation taking
the bone's T-pose direction onto the joint's H-Anim segment direction (the retarget's rest
alignment, addon retarget.py); bones the sender has no joint for (Chest, UpperChest, the
shoulders, toes) are sent as the identity. Locals are P_parent* P_b, then turned into Unity's
left-handed frame by mirroring X: rotations (x, -y, -z, w), positions (-x, y, z)
(docs/conventions.md "Pose sources"). The hips carry the root: LOA-1's humanoid_root, whose
position is the root's rest centre plus its translation; H-Anim's pelvis (sacroiliac) has no bone
of its own in Unity's humanoid, so its turn goes into the thighs, as the mapping presets do.
"""
from __future__ import annotations

import struct
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from . import qmath

# Unity bone -> (LOA-1 joint, Unity parent among the bones sent, T-pose direction or None for
# "as H-Anim rests it").
HUMANOID: Dict[str, Tuple[str, Optional[str], Optional[Tuple[float, float, float]]]] = {
    "Hips": ("humanoid_root", None, None),
    "LeftUpperLeg": ("l_hip", "Hips", None), "LeftLowerLeg": ("l_knee", "LeftUpperLeg", None),
    "LeftFoot": ("l_talocrural", "LeftLowerLeg", None),
    "RightUpperLeg": ("r_hip", "Hips", None), "RightLowerLeg": ("r_knee", "RightUpperLeg", None),
    "RightFoot": ("r_talocrural", "RightLowerLeg", None),
    "Spine": ("vl5", "Hips", None), "Neck": ("vc4", "Spine", None), "Head": ("skullbase", "Neck", None),
    "LeftUpperArm": ("l_shoulder", "Spine", (1.0, 0.0, 0.0)),
    "LeftLowerArm": ("l_elbow", "LeftUpperArm", (1.0, 0.0, 0.0)),
    "LeftHand": ("l_radiocarpal", "LeftLowerArm", (1.0, 0.0, 0.0)),
    "RightUpperArm": ("r_shoulder", "Spine", (-1.0, 0.0, 0.0)),
    "RightLowerArm": ("r_elbow", "RightUpperArm", (-1.0, 0.0, 0.0)),
    "RightHand": ("r_radiocarpal", "RightLowerArm", (-1.0, 0.0, 0.0)),
}
# Sent as the identity every frame, so a receiver composing the full humanoid finds them at rest.
AT_REST = ("Chest", "UpperChest", "LeftShoulder", "RightShoulder", "LeftToes", "RightToes")
RECEIVER_PORT = 39539


# --- OSC 1.0 -----------------------------------------------------------------------------------

def osc_string(text: str) -> bytes:
    raw = text.encode("ascii") + b"\0"
    return raw + b"\0" * (-len(raw) % 4)


def osc_message(address: str, tags: str, *args) -> bytes:
    """address, type tags without the comma ("sfffffff"), then the arguments (s, f, i only)."""
    out = [osc_string(address), osc_string("," + tags)]
    if len(tags) != len(args):
        raise ValueError(f"{address}: {len(tags)} type tags for {len(args)} arguments")
    for tag, value in zip(tags, args):
        if tag == "s":
            out.append(osc_string(value))
        elif tag == "f":
            out.append(struct.pack(">f", float(value)))
        elif tag == "i":
            out.append(struct.pack(">i", int(value)))
        else:
            raise ValueError(f"{address}: type tag '{tag}' is not written here")
    return b"".join(out)


def osc_bundle(elements: Iterable[bytes], time_tag: int = 1) -> bytes:
    out = [b"#bundle\0", struct.pack(">Q", time_tag)]
    for e in elements:
        out += [struct.pack(">i", len(e)), e]
    return b"".join(out)


# --- the humanoid --------------------------------------------------------------------------------

class Humanoid:
    """LOA-1 poses of `skeleton` (a microcap.Skeleton) as Unity humanoid bone locals."""

    def __init__(self, skeleton):
        names = list(skeleton.joint_names)
        self.joint_of = {b: names.index(j) for b, (j, _, _) in HUMANOID.items()}
        frames = np.asarray(skeleton.joint_frames, np.float64)   # joint frame -> H-Anim
        self.align = {}
        for bone, (joint, _, tpose) in HUMANOID.items():
            segment = qmath.rotate(frames[names.index(joint)], np.array([1.0, 0.0, 0.0]))
            self.align[bone] = qmath.swing(tpose, segment) if tpose else np.array([0.0, 0.0, 0.0, 1.0])
        rest = np.asarray(skeleton.rest_positions, np.float64)
        self.root_rest = rest[names.index("humanoid_root")]
        self.offsets = {b: rest[self.joint_of[b]] - (rest[self.joint_of[p]] if p else 0.0)
                        for b, (_, p, _) in HUMANOID.items()}

    def bones(self, world_rotations, root_translation=None) -> List[Tuple[str, np.ndarray, np.ndarray]]:
        """One frame: world_rotations (J, 4) x y z w of LOA-1 (the solve's, or forward kinematics')
        -> [(Unity bone, local position (3,), local rotation (4,) x y z w)], Unity's frame."""
        q = np.asarray(world_rotations, np.float64)
        world = {b: qmath.mul(q[self.joint_of[b]], self.align[b]) for b in HUMANOID}
        out = []
        for bone, (_, parent, _) in HUMANOID.items():
            local = world[bone] if parent is None else qmath.mul(qmath.conj(world[parent]), world[bone])
            local = local / np.linalg.norm(local)
            if parent is None:
                position = self.root_rest + (np.zeros(3) if root_translation is None else np.asarray(root_translation, np.float64))
            else:
                position = qmath.rotate(qmath.conj(self.align[parent]), self.offsets[bone])
            out.append((bone, position * [-1.0, 1.0, 1.0], local * [1.0, -1.0, -1.0, 1.0]))
        out += [(b, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])) for b in AT_REST]
        return out

    def bundle(self, world_rotations, root_translation=None, time_s: Optional[float] = None) -> bytes:
        """One frame as a VMC bundle: the root at the origin, every bone, the time, and OK (loaded)."""
        elements = [osc_message("/VMC/Ext/Root/Pos", "sfffffff", "root", 0, 0, 0, 0, 0, 0, 1)]
        for bone, p, r in self.bones(world_rotations, root_translation):
            elements.append(osc_message("/VMC/Ext/Bone/Pos", "sfffffff", bone, *p, *r))
        if time_s is not None:
            elements.append(osc_message("/VMC/Ext/T", "f", time_s))
        elements.append(osc_message("/VMC/Ext/OK", "i", 1))
        return osc_bundle(elements)


# --- the simulator's VMC performer -------------------------------------------------------------

def simulate_vmc(sink: str, rate_hz: float = 60.0, motion=None, realtime: bool = True,
                 truth_path: Optional[str] = None, start_s: float = 0.0,
                 duration_s: Optional[float] = None) -> dict:
    """Sends `motion` (a microcap.motion.Motion; default the built-in performance at rate_hz),
    from start_s for duration_s (default: to its end), to udp://HOST:PORT as a VMC performer, one
    bundle per frame stamped with its time from the start (/VMC/Ext/T), in real time or as fast
    as possible. Writes its truth (times from the start, LOA-1 local and world rotations, root
    translations) to truth_path (default microcap-simulation-truth.npz). Returns a summary."""
    import socket
    import time

    from .performance import performance_motion
    from .sinks import udp_address

    if not sink.startswith("udp://"):
        raise ValueError(f"sink '{sink}': vmc goes over UDP only (udp://HOST:{RECEIVER_PORT})")
    address = udp_address(sink)
    end_s = np.inf if duration_s is None else start_s + duration_s
    if motion is None:  # made only as far as it is sent (the performance takes a moment)
        motion = performance_motion(rate_hz) if duration_s is None else performance_motion(rate_hz, duration_s=end_s)
    pick = np.flatnonzero((motion.times >= start_s - 1e-9) & (motion.times < end_s - 1e-9))
    if not len(pick):
        raise ValueError(f"no frames of the motion between {start_s} s and {end_s} s")
    times = motion.times[pick] - motion.times[pick[0]]
    world, root = motion.world_rotations[pick], motion.root_translations[pick]
    humanoid = Humanoid(motion.skeleton)
    truth_path = truth_path or "microcap-simulation-truth.npz"
    np.savez(truth_path, times=times, local_rotations=motion.local_rotations[pick], world_rotations=world,
             root_translations=root, joint_names=np.array(motion.joint_names), protocol="vmc")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        start = time.monotonic()
        for t, w, r in zip(times, world, root):
            if realtime:
                delay = start + float(t) - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            sock.sendto(humanoid.bundle(w, r, time_s=float(t)), address)
    finally:
        sock.close()
    return {"frames_sent": len(pick), "frames_lost": 0, "sensors": len(HUMANOID),
            "truth": truth_path, "protocol": "vmc"}


class VmcOut:
    """VMC out: a live session's solved LOA-1 pose sent as a VMC performer to udp://HOST:PORT
    (a marionette: VSeeFace, Warudo, ...), one bundle per send()."""

    def __init__(self, skeleton, url: str):
        import socket

        from .sinks import udp_address

        if not isinstance(url, str) or not url.startswith("udp://"):
            raise ValueError(f"VMC out '{url}': expected udp://HOST:PORT (a marionette listens on {RECEIVER_PORT})")
        self.url = url
        self.address = udp_address(url)
        self.humanoid = Humanoid(skeleton)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.setblocking(False)  # a live tick never waits for the network
        self.sent = 0
        self.failed = 0

    def send(self, world_rotations, root_translation=None, time_s: Optional[float] = None) -> bool:
        try:
            self.socket.sendto(self.humanoid.bundle(world_rotations, root_translation, time_s), self.address)
        except OSError:  # nobody listening (ICMP refused) or the buffer full: the next tick tries again
            self.failed += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        self.socket.close()
