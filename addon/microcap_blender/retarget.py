# SPDX-License-Identifier: GPL-3.0-or-later
"""Retargeting a solved H-Anim motion onto any armature through rest frames.

Notation (all rotations unit quaternions x y z w; "armature space" = the armature object's own
frame, Blender's axes, which the motion is placed in; the object's transform then places the
whole performance in the scene):

  Q_j(t)   the solved world rotation of H-Anim joint j (Motion.world_rotations: rotation from
           H-Anim's rest pose, where every joint's rest orientation is the identity), turned into
           Blender's frame: Q_j = C Q_H,j C* (blender_frames, C = +90 deg about X)
  d_j      the H-Anim segment's rest direction (joint frame X, toward x_toward), C applied
  R_b      bone b's rest orientation in armature space (Bone.matrix_local's rotation)
  y_b      bone b's rest direction (head -> tail) = R_b (0, 1, 0)

Rest alignment (the per-bone correction, computed once): a_b = the smallest rotation taking
y_b onto d_j (identity for joints without a segment direction: the root and pelvis, whose rest
orientation in every rig is "upright, facing -Y", as H-Anim's). So a_b turns the bone from the
armature's rest pose (T-pose, A-pose, N-pose, any roll) into H-Anim's rest pose about the axis
perpendicular to both directions, as calibration poses are defined (docs/calibration.md).
The feet (talocrural) are the exception: every rest pose stands its feet flat on the floor, but
rigs slope their foot bone differently (LOA-1's ankle -> toe tip 16 deg down, the metarig's
ankle -> ball 32 deg, a BVH's ankle -> toe joint its own), so a_b aligns only the foot's heading:
the smallest rotation taking y_b's horizontal onto d_j's, a turn about the vertical. The foot
keeps its own pitch, and its sole lies flat wherever the performer's does (the full alignment
stood the metarig on its heels with its toes 16 deg up whenever the performer stood flat).

Bone world orientation at time t (armature space):

    P_b(t) = Q_j(t) a_b R_b          (mapped bones)

so the bone points along Q_j(t) d_j, the solved segment's direction, whatever its rest pose
and roll, and turns about it with the segment (a foot: along Q_j(t) a_b y_b, its own rest
direction turned to the segment's heading). Unmapped bones keep their rest relative to
their parent: P_b = P_parent R_parent* R_b. Bones above the topmost mapped bone are taken at
rest (not keyed). Blender composes a pose bone as P_b = P_parent R_parent* R_b q_b (with
"inherit rotation"; P_b = R_b q_b without), so the pose-bone local rotation written to
rotation_quaternion is

    q_b(t) = R_b* R_parent P_parent(t)* P_b(t)      (R_b* P_b(t) without a parent or inheritance)

Root position: the bone mapped to the motion's root joint moves by the root's displacement
from rest, turned into Blender's frame and scaled to the armature: head(t) = head_rest +
s C T(t), T = Motion.root_translations, s = the armature's leg length over the H-Anim
skeleton's: (|hip->knee| + |knee->ankle|) of the mapped bones' heads in armature space over the
same of the motion's rest joint centres, averaged over the sides mapped; without mapped legs
the root->skullbase height ratio; without that 1. The floor is the armature's z = 0, and the
root's height comes from the rig's own feet, posed: with feet mapped, each frame the root is
raised or lowered so the lowest point of either foot touches the floor (feet_lift: the foot
bone's and its descendants' heads and tails, and its sole, the point under the ankle on the rest
floor, carried with the foot; the rest floor is the feet's lowest rest point). So the feet stand
on the floor whatever height the rig rests its root at (Blender's BVH importer rests the hips at
the origin) and however its feet are shaped, with or without foot-contact root motion:
head(t) = head_rest + s C T(t) with its vertical replaced by that lift. Without feet mapped
(root_location's lift None), head(t) = head_rest + s C T(t). Live (live.py) sets the same
vertical each tick from that tick's pose.
Written as the bone's location:
loc = R_b* (head(t) - head_rest) (local location, the default; armature-space delta otherwise).

Only the armature's rest data (bones) are read; nothing is written here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from . import blender_frames, qmath
from .armature import segment_axes
from .errors import BakeError


@dataclass
class BonePlan:
    name: str
    joint: Optional[int]          # motion joint index, None for an unmapped bone
    parent: int                   # index into RetargetPlan.bones, -1 when no parent in the plan
    rest: np.ndarray              # R_b (4,)
    rest_head: np.ndarray         # (3,) armature space
    inherit_rotation: bool
    local_location: bool
    connected: bool
    correction: np.ndarray        # a_b (4,)
    keyed: bool                   # written to the action
    root: bool = False            # takes the root translation


@dataclass
class RetargetPlan:
    bones: List[BonePlan]
    scale: float
    scale_from: str
    joint_names: List[str]
    warnings: List[str] = field(default_factory=list)
    # Per mapped foot: (plan index, (P, 3) its floor-contact points at rest, relative to its head).
    feet: List[tuple] = field(default_factory=list)
    feet_chain: Optional[object] = None  # feet_lift's precomputation, made on first use

    def index(self, name: str) -> int:
        return [b.name for b in self.bones].index(name)

    @property
    def keyed(self) -> List[BonePlan]:
        return [b for b in self.bones if b.keyed]


def _leg_scale(bones_by_joint, rest_heads, motion_rest, joint_names):
    def length(points):
        return sum(float(np.linalg.norm(points[k + 1] - points[k])) for k in range(len(points) - 1))

    ratios = []
    for side in "lr":
        chain = [f"{side}_hip", f"{side}_knee", f"{side}_talocrural"]
        if all(j in bones_by_joint and j in joint_names for j in chain):
            arm = length([rest_heads[bones_by_joint[j]] for j in chain])
            ref = length([motion_rest[joint_names.index(j)] for j in chain])
            if arm > 1e-9 and ref > 1e-9:
                ratios.append(arm / ref)
    if ratios:
        return float(np.mean(ratios)), "leg length (hip-knee-ankle) ratio"
    chain = ["humanoid_root", "skullbase"]
    if all(j in bones_by_joint and j in joint_names for j in chain):
        arm = float(np.linalg.norm(rest_heads[bones_by_joint[chain[1]]] - rest_heads[bones_by_joint[chain[0]]]))
        ref = float(np.linalg.norm(motion_rest[joint_names.index(chain[1])] - motion_rest[joint_names.index(chain[0])]))
        if arm > 1e-9 and ref > 1e-9:
            return arm / ref, "root-to-skullbase height ratio (no legs mapped)"
    return 1.0, "1 (neither legs nor root and skullbase mapped)"


FOOT_JOINTS = ("l_talocrural", "r_talocrural")


def _foot_heading(y, d):
    """A foot's rest alignment aligns only its heading (module docstring): y and d with their
    vertical (Blender z) dropped; y and d as they are when either points straight up or down."""
    y_h, d_h = np.array([y[0], y[1], 0.0]), np.array([d[0], d[1], 0.0])
    if min(np.linalg.norm(y_h), np.linalg.norm(d_h)) < 1e-6:
        return y, d
    return y_h / np.linalg.norm(y_h), d_h / np.linalg.norm(d_h)


def _feet(bones_data, bones_by_joint, index):
    """RetargetPlan.feet (module docstring): per mapped foot, its plan index and its contact
    points at rest relative to its head; [] without feet mapped."""
    feet = [bones_data[bones_by_joint[j]] for j in FOOT_JOINTS if j in bones_by_joint]
    if not feet:
        return []
    chains = [[foot] + list(foot.children_recursive) for foot in feet]
    floor = min(min(b.head_local[2], b.tail_local[2]) for chain in chains for b in chain)
    out = []
    for foot, chain in zip(feet, chains):
        head = np.array(foot.head_local, np.float64)
        points = [np.array(b.tail_local, np.float64) for b in chain]
        points += [np.array(b.head_local, np.float64) for b in chain[1:]]
        points.append(np.array([head[0], head[1], floor]))  # the sole under the ankle
        out.append((index[foot.name], np.array(points) - head))
    return out


def plan(armature_obj, mapping, skeleton, motion_joint_names, motion_rest_positions) -> RetargetPlan:
    """The retargeting plan for `armature_obj` (rest bones read from its data) and a resolved
    mapping (mapping.check), for a motion on `skeleton` (its joint frames give the segment
    directions)."""
    joint_names = list(motion_joint_names)
    axes = segment_axes(skeleton)
    sk_names = list(skeleton.joint_names)
    bones_data = armature_obj.data.bones
    bones_by_joint = {j: b for j, b in mapping.mapped.items()}
    missing_joints = [j for j in bones_by_joint if j not in joint_names]
    if missing_joints:
        raise BakeError(f"the motion has no joint {', '.join(missing_joints)} that mapping "
                        f"'{mapping.name}' maps (motion joints: {', '.join(joint_names)})")
    joint_of_bone = {b: joint_names.index(j) for j, b in bones_by_joint.items()}
    # The bones in the plan: mapped bones and all their ancestors, parents first.
    wanted = set()
    for b in joint_of_bone:
        bone = bones_data[b]
        while bone is not None and bone.name not in wanted:
            wanted.add(bone.name)
            bone = bone.parent
    order = [b.name for b in bones_data if b.name in wanted]  # Blender lists parents first...
    depth = {n: 0 for n in order}
    for n in order:
        p, d = bones_data[n].parent, 0
        while p is not None:
            d += 1
            p = p.parent
        depth[n] = d
    order.sort(key=lambda n: depth[n])  # ...but sort by depth to be sure
    index = {n: i for i, n in enumerate(order)}
    rest_heads = {n: np.array(bones_data[n].head_local, np.float64) for n in order}

    def has_mapped_ancestor(bone):
        p = bone.parent
        while p is not None:
            if p.name in joint_of_bone:
                return True
            p = p.parent
        return False

    plans: List[BonePlan] = []
    root_joint = 0  # Motion: the root is index 0
    for n in order:
        bone = bones_data[n]
        rest = blender_frames.matrix_rotation(bone.matrix_local)
        j = joint_of_bone.get(n)
        correction = qmath.IDENTITY.copy()
        if j is not None:
            name = joint_names[j]
            if name in sk_names:
                direction = axes[sk_names.index(name)][0]
                if direction is not None:
                    d = blender_frames.vectors_to_blender(direction)
                    y = qmath.rotate(rest, [0.0, 1.0, 0.0])
                    correction = qmath.swing(*_foot_heading(y, d) if name in FOOT_JOINTS else (y, d))
        parent = index[bone.parent.name] if bone.parent is not None and bone.parent.name in index else -1
        keyed = j is not None or has_mapped_ancestor(bone)
        plans.append(BonePlan(name=n, joint=j, parent=parent, rest=rest, rest_head=rest_heads[n],
                              inherit_rotation=bool(bone.use_inherit_rotation),
                              local_location=bool(bone.use_local_location),
                              connected=bool(bone.use_connect), correction=correction, keyed=keyed,
                              root=(j == root_joint)))
    scale, scale_from = _leg_scale({j: b for j, b in bones_by_joint.items()}, rest_heads,
                                   np.asarray(motion_rest_positions, np.float64), joint_names)
    warnings = []
    for b in plans:
        if b.root and b.connected:
            warnings.append(f"bone '{b.name}' takes the root motion but is connected to its parent: "
                            f"its location is ignored by Blender")
    return RetargetPlan(bones=plans, scale=scale, scale_from=scale_from, joint_names=joint_names,
                        warnings=warnings, feet=_feet(bones_data, bones_by_joint, index))


def solve(plan_: RetargetPlan, world_rotations_hanim, root_translations_hanim) -> Dict[str, dict]:
    """Pose-bone values for K frames: {bone: {"rotation": (K, 4) x y z w local rotation,
    "location": (K, 3) or None}} for every keyed bone. world_rotations_hanim (K, J, 4) in the
    H-Anim frame, root_translations_hanim (K, 3) metres. Rotations are hemisphere-continuous
    along the frames, the first with w >= 0. (All frames at once; bake.py runs solve_frames a
    block of frames at a time instead.)"""
    fp = frame_plan(plan_)
    pose = bone_world(fp, world_rotations_hanim)
    local = continuous_blocks(local_rotations(fp, pose))
    location = root_location(plan_, root_translations_hanim, feet_lift(plan_, pose))
    out: Dict[str, dict] = {}
    for n, name in enumerate(fp.names):
        b = plan_.bones[fp.keyed[n]]
        out[name] = {"rotation": local[:, n], "location": location if b.root else None}
    return out


def root_location(plan_: RetargetPlan, root_translations_hanim, lift=None) -> Optional[np.ndarray]:
    """(K, 3) location values of the bone taking the root motion (module docstring), None
    when no keyed bone takes it. lift: (K,) feet_lift of the same frames (the root's height from
    the posed feet); None: the motion's vertical, scaled, from the rest height."""
    b = next((b for b in plan_.bones if b.root and b.keyed), None)
    if b is None:
        return None
    delta = plan_.scale * blender_frames.vectors_to_blender(np.asarray(root_translations_hanim, np.float64))
    if lift is not None:
        delta[..., 2] = lift
    if b.local_location:
        return delta @ qmath.to_matrix(b.rest)  # R_b* delta, row vectors: delta R_b
    return delta


def continuous_blocks(local, state=None) -> np.ndarray:
    """Makes (K, N, 4) quaternions hemisphere-continuous along axis 0 in place (and returns
    them), the first frame with w >= 0, as qmath.continuous followed by one sign choice per
    bone. `state` (a dict, empty at the first block) carries the signs from one block of
    frames to the next, so blocks give the same result as the whole."""
    state = {} if state is None else state
    K = len(local)
    if K == 0:
        return local
    sign = np.empty(local.shape[:-1])
    if "last" in state:  # continue the previous block's signs
        turn = np.einsum("ni,ni->n", state["last"], local[0]) < 0
        sign[0] = np.where(turn, -state["sign"], state["sign"])
    else:
        sign[0] = np.where(local[0, :, 3] < 0, -1.0, 1.0)
    if K > 1:
        flips = np.cumsum(np.einsum("kni,kni->kn", local[1:], local[:-1]) < 0, axis=0) % 2
        sign[1:] = sign[0] * (1.0 - 2.0 * flips)
    state["last"] = local[-1].copy()   # the raw value: the next block compares against it
    state["sign"] = sign[-1].copy()
    local *= sign[..., None]
    return local


# ----------------------------------------------------------------------------------------------
# One frame at a time (live): the same pose-bone rotations as solve() for K = 1, without the
# per-bone numpy overhead (mapped bones in one batch; only unmapped bones between them go one by
# one). Root location is not computed here.


@dataclass
class FramePlan:
    plan: RetargetPlan
    names: List[str]              # keyed bones, in plan order (the rows solve_frame returns)
    mapped: np.ndarray            # plan indices of mapped bones
    mapped_joints: np.ndarray     # their motion joints
    mapped_constant: np.ndarray   # (M, 4) a_b R_b
    chained: List[tuple]          # (plan index, parent plan index or -1, constant (4,)) unmapped
    keyed: np.ndarray             # plan indices of keyed bones
    keyed_parent: np.ndarray      # their parent plan index (-1: none or no inheritance)
    keyed_left: np.ndarray        # (N, 4) R_b* R_parent (or R_b* without a parent)
    keyed_unmapped: np.ndarray    # (N,) bool: unmapped keyed bones (identity)


def frame_plan(plan_: RetargetPlan) -> FramePlan:
    """Precomputes what solve_frame needs from a plan (once per armature and mapping)."""
    bones = plan_.bones
    mapped = np.array([i for i, b in enumerate(bones) if b.joint is not None], np.int64)
    constant = np.array([qmath.mul(bones[i].correction, bones[i].rest) for i in mapped]).reshape(-1, 4)
    chained = []
    for i, b in enumerate(bones):
        if b.joint is not None:
            continue
        parent = bones[b.parent] if b.parent >= 0 else None
        if parent is not None and b.inherit_rotation:
            chained.append((i, b.parent, qmath.mul(qmath.conj(parent.rest), b.rest)))
        else:
            chained.append((i, -1, np.asarray(b.rest, np.float64)))
    keyed = np.array([i for i, b in enumerate(bones) if b.keyed], np.int64)
    kp, left, unmapped = [], [], []
    for i in keyed:
        b = bones[i]
        parent = bones[b.parent] if b.parent >= 0 else None
        if parent is not None and b.inherit_rotation:
            kp.append(b.parent)
            left.append(qmath.mul(qmath.conj(b.rest), parent.rest))
        else:
            kp.append(-1)
            left.append(qmath.conj(b.rest))
        unmapped.append(b.joint is None)
    return FramePlan(plan=plan_, names=[bones[i].name for i in keyed], mapped=mapped,
                     mapped_joints=np.array([bones[i].joint for i in mapped], np.int64),
                     mapped_constant=constant, chained=chained, keyed=keyed,
                     keyed_parent=np.array(kp, np.int64), keyed_left=np.array(left).reshape(-1, 4),
                     keyed_unmapped=np.array(unmapped, bool))


def solve_frame(fp: FramePlan, world_rotations_hanim) -> np.ndarray:
    """(N, 4) x y z w local rotations of the keyed bones (fp.names order) for one frame of world
    rotations (J, 4) in the H-Anim frame: solve()'s rotations for that frame (up to sign; here
    w >= 0)."""
    return solve_frame_pose(fp, world_rotations_hanim)[0]


def solve_frame_pose(fp: FramePlan, world_rotations_hanim) -> tuple:
    """(solve_frame's rotations, (1, bones, 4) the plan bones' world orientations P_b, which
    feet_lift takes as bone_world's)."""
    q_b = blender_frames.rotations_to_blender(np.asarray(world_rotations_hanim, np.float64))
    pose = np.empty((len(fp.plan.bones), 4))
    if len(fp.mapped):
        pose[fp.mapped] = qmath.mul(q_b[fp.mapped_joints], fp.mapped_constant)
    for i, parent, constant in fp.chained:
        pose[i] = qmath.mul(pose[parent], constant) if parent >= 0 else constant
    p = pose[fp.keyed]
    has_parent = fp.keyed_parent >= 0
    rel = p.copy()
    if has_parent.any():
        rel[has_parent] = qmath.mul(qmath.conj(pose[fp.keyed_parent[has_parent]]), p[has_parent])
    local = qmath.mul(fp.keyed_left, rel)
    local[fp.keyed_unmapped] = qmath.IDENTITY
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    local[local[:, 3] < 0] *= -1
    return local, pose[None]


def solve_frames(fp: FramePlan, world_rotations_hanim) -> np.ndarray:
    """(K, N, 4) x y z w local rotations of the keyed bones (fp.names order) for K frames of
    world rotations (K, J, 4) in the H-Anim frame: solve_frame for every frame at once, without
    its normalising and sign choice (products of unit quaternions: unit to rounding; make them
    continuous with continuous_blocks)."""
    return local_rotations(fp, bone_world(fp, world_rotations_hanim))


def bone_world(fp: FramePlan, world_rotations_hanim) -> np.ndarray:
    """(K, bones + 1, 4) each plan bone's world orientation P_b in armature space for K frames
    (the last row the identity, the "parent" of bones without one)."""
    q = np.asarray(world_rotations_hanim, np.float64)
    K = q.shape[0]
    nb = len(fp.plan.bones)
    pose = np.empty((K, nb + 1, 4))
    pose[:, nb] = qmath.IDENTITY  # row -1: the "parent" of bones without one
    if len(fp.mapped):
        q_b = blender_frames.rotations_to_blender(q[:, fp.mapped_joints])
        pose[:, fp.mapped] = qmath.mul(q_b, fp.mapped_constant)
    for i, parent, constant in fp.chained:
        pose[:, i] = qmath.mul(pose[:, parent], constant) if parent >= 0 else constant
    return pose


@dataclass
class _FeetChain:
    """What feet_lift needs of a plan, precomputed: the bones from the top of the plan down to
    each foot, so a frame's lift is a few array operations (live pays it every tick)."""
    parents: np.ndarray       # (n,) plan index of each chain bone's parent
    parent_rest_conj: np.ndarray  # (n, 4) R_parent*
    offsets: np.ndarray       # (n, 3) rest_head - parent's rest_head
    paths: np.ndarray         # (feet, n) 1 where the chain bone lies between the top and the foot
    tops: np.ndarray          # (feet, 3) the rest head of each foot's topmost bone
    feet: np.ndarray          # (feet,) plan index of the foot
    feet_rest_conj: np.ndarray  # (feet, 4) R_foot*
    points: np.ndarray        # (feet, P, 3) contact points (plan.feet; a shorter list repeats its last)


def _feet_chain(plan_: RetargetPlan) -> _FeetChain:
    bones = plan_.bones
    rows, paths, tops = {}, [], []
    for foot, _ in plan_.feet:
        path, i = [], foot
        while bones[i].parent >= 0:
            path.append(rows.setdefault(i, len(rows)))
            i = bones[i].parent
        paths.append(path)
        tops.append(bones[i].rest_head)
    chain = sorted(rows, key=rows.get)
    mask = np.zeros((len(paths), len(chain)))
    for f, path in enumerate(paths):
        mask[f, path] = 1.0
    P = max(len(points) for _, points in plan_.feet)
    points = np.array([np.concatenate([pts, np.repeat(pts[-1:], P - len(pts), axis=0)]) for _, pts in plan_.feet])
    return _FeetChain(parents=np.array([bones[i].parent for i in chain], np.int64),
                      parent_rest_conj=np.array([qmath.conj(bones[bones[i].parent].rest) for i in chain]).reshape(-1, 4),
                      offsets=np.array([bones[i].rest_head - bones[bones[i].parent].rest_head for i in chain]).reshape(-1, 3),
                      paths=mask, tops=np.array(tops), feet=np.array([i for i, _ in plan_.feet], np.int64),
                      feet_rest_conj=np.array([qmath.conj(bones[i].rest) for i, _ in plan_.feet]), points=points)


def feet_lift(plan_: RetargetPlan, pose) -> Optional[np.ndarray]:
    """(K,) how far to raise the root (armature units) so the lowest contact point of the
    posed feet touches z = 0 (module docstring), from bone_world's poses; None without feet."""
    if not plan_.feet:
        return None
    if plan_.feet_chain is None:
        plan_.feet_chain = _feet_chain(plan_)
    c = plan_.feet_chain
    K = len(pose)
    # A head is its parent's head plus its rest offset turned as the parent turned from rest.
    moved = qmath.rotate(qmath.mul(pose[:, c.parents], c.parent_rest_conj), np.broadcast_to(c.offsets, (K,) + c.offsets.shape))
    heads_z = c.tops[:, 2] + moved[..., 2] @ c.paths.T                              # (K, feet)
    turn = qmath.mul(pose[:, c.feet], c.feet_rest_conj)                             # (K, feet, 4)
    z = qmath.rotate(np.broadcast_to(turn[:, :, None], (K,) + c.points.shape[:2] + (4,)),
                     np.broadcast_to(c.points, (K,) + c.points.shape))[..., 2]     # (K, feet, P)
    return -(heads_z[..., None] + z).min(axis=(1, 2))


def local_rotations(fp: FramePlan, pose) -> np.ndarray:
    """solve_frames' local rotations from bone_world's poses."""
    rel = qmath.mul(qmath.conj(pose[:, fp.keyed_parent]), pose[:, fp.keyed])
    local = qmath.mul(fp.keyed_left, rel)
    local[:, fp.keyed_unmapped] = qmath.IDENTITY
    return local
