"""Retargeting the MANN dog's motion onto another quadruped rig (numpy only).

A target rig is described by the bones the bake keys (`KeyedBone`): each has a source (a MANN
joint, or the ground-level travel `ROOT_SOURCE`), its rest matrix in armature space, and the
bone whose pose carries it (its *driver*: the nearest keyed bone it follows rigidly, or the
armature) with the constant `carry` matrix between them, so that

    pose(bone) = pose(driver) @ carry @ basis(bone)

where `basis` is what the bake keys. For a plain armature the carry is the rest-relative
matrix of the bone hierarchy; for a rig with constraints (Rigify's controls) the bpy layer
measures it. Everything here is in armature space, metres, Z up, the rig facing -Y.

Retargeting, per frame:
1. World orientations go through each bone's rest frame: a bone turns from its own rest
   orientation by the same rotation its MANN joint turns from the dog's standing pose, so
   differing bone axes and rolls do not matter.
2. Proportions: the motion arrives scaled by the rig's size (`rig_size`: hind-leg height
   against the dog's), so it travels the authored path with strides of the rig's own size;
   bones that carry location (the hips, the travel root) are placed from the scaled joints.
3. Legs: after the forward pass the paws are off where the rig's proportions put them, so a
   two-bone IK on each leg's upper and lower bone brings the paw bone's end to the scaled
   source paw (shifted by the rest-pose difference of the two paws), with the paw bone keeping
   its world orientation: planted paws stay planted.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import axes, skeleton
from .ik import swing, two_bone
from .rotations import make_continuous, quat_from_matrix

ROOT_SOURCE = -1   # the source of a bone that carries the travel: the ground-level root
ARMATURE = -1      # the driver of a bone carried by the armature object itself
HIND_LEGS = (("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftFootSite"),
             ("RightUpLeg", "RightLeg", "RightFoot", "RightFootSite"))
FRONT_LEGS = (("LeftArm", "LeftForeArm", "LeftHand", "LeftHandSite"),
              ("RightArm", "RightForeArm", "RightHand", "RightHandSite"))
LEGS = FRONT_LEGS + HIND_LEGS
HIPS = skeleton.ROOT
UP_LEGS = tuple(skeleton.BONE_INDEX[leg[0]] for leg in HIND_LEGS)
SITES = frozenset(skeleton.BONE_INDEX[n] for n in skeleton.END_SITES)


def source_rest() -> tuple[np.ndarray, np.ndarray]:
    """The MANN dog's standing pose in Blender coordinates, facing -Y: joint positions (27, 3)
    and rotations (27, 3, 3), the rest pose every target bone's rest is matched to."""
    positions, rotations = skeleton.standing_pose()
    return axes.to_blender(positions), axes.rotations_to_blender(rotations)


@dataclass(frozen=True)
class KeyedBone:
    name: str
    source: int             # MANN joint index, or ROOT_SOURCE
    rest: np.ndarray        # (4, 4) rest matrix in armature space
    driver: int             # index of the keyed bone carrying this one (earlier in the list), or ARMATURE
    carry: np.ndarray       # (4, 4) pose(bone) = pose(driver) @ carry @ basis
    keys_location: bool     # the bake keys its location as well as its rotation
    length: float = 0.0     # head to tail
    # (M, 3) points in the bone's own frame that it carries and that are not keyed bones' joints:
    # the heads and tails of the rig's deforming bones it moves (what a key's error is measured at)
    marks: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class Leg:
    """A leg the IK corrects: keyed-bone indices of its upper, lower and paw bone (each carried
    by the one before), and the MANN end site its paw bone's tail stands for."""
    upper: int
    lower: int
    paw: int
    site: int


@dataclass(frozen=True)
class TargetRig:
    bones: tuple[KeyedBone, ...]
    legs: tuple[Leg, ...]
    size: float             # the rig's size in units of the MANN dog's (see rig_size)
    ground: float = 0.0     # the height its rest pose stands on (armature space); the dog's is 0

    def __post_init__(self):
        for i, bone in enumerate(self.bones):
            if not -1 <= bone.driver < i:
                raise ValueError(f"bone '{bone.name}' is carried by a bone that comes after it")
        for leg in self.legs:
            if self.bones[leg.lower].driver != leg.upper or self.bones[leg.paw].driver != leg.lower:
                raise ValueError(f"leg '{self.bones[leg.upper].name}' is not a chain of keyed bones")


def tail(rest: np.ndarray, length: float) -> np.ndarray:
    """The tail of a bone with rest matrix `rest` (..., 4, 4) and this length."""
    return rest[..., :3, 3] + length * rest[..., :3, 1]


def leg_length(positions: np.ndarray) -> float:
    """The length of a leg chain (upper, lower, paw, end site) from its joint positions (4, 3)."""
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=-1).sum())


def rig_size(legs: np.ndarray) -> float:
    """The rig's size against the MANN dog: the shortest ratio of a leg's length (upper, lower
    and paw bone) to the dog's same leg. Legs (4, 4, 3) are the rig's joints in LEGS order (the
    heads of the upper, lower and paw bone and the paw bone's tail). Scaled by it, the dog's
    motion asks no leg to reach farther than it can, whatever the rig's rest pose."""
    positions, _ = source_rest()
    ratios = [leg_length(rig_leg) / leg_length(positions[[skeleton.BONE_INDEX[n] for n in names]])
              for rig_leg, names in zip(legs, LEGS)]
    if not min(ratios) > 1e-4:
        raise ValueError("a leg has no length")
    return min(ratios)


def _targets(rig: TargetRig, positions, rotations, root_position, root_rotation, root_travels: bool):
    """Each keyed bone's wanted pose (F, K, 4, 4) from the source motion (step 1 and 2); a
    ROOT_SOURCE bone stays at its rest pose unless `root_travels`."""
    rest_positions, rest_rotations = source_rest()
    frames = len(positions)
    wanted = np.zeros((frames, len(rig.bones), 4, 4))
    wanted[..., 3, 3] = 1.0
    ground = np.array([0.0, 0.0, rig.ground])
    for k, bone in enumerate(rig.bones):
        if bone.source == ROOT_SOURCE and not root_travels:
            wanted[:, k] = bone.rest
            continue
        if bone.source == ROOT_SOURCE:
            turn, origin, rest_origin = root_rotation, root_position, np.zeros(3)
        else:
            j = bone.source
            turn = rotations[:, j] @ rest_rotations[j].T
            origin, rest_origin = positions[:, j], rig.size * rest_positions[j]
        wanted[:, k, :3, :3] = turn @ bone.rest[:3, :3]
        wanted[:, k, :3, 3] = origin + np.einsum("fij,j->fi", turn, bone.rest[:3, 3] - ground - rest_origin)
    return wanted


def _hip_shift(rig: TargetRig, pose: np.ndarray, positions: np.ndarray) -> np.ndarray | None:
    """(F, 3) how far the rig's hip joints' midpoint is from the scaled dog's, or None when the
    rig has no located Hips bone and hind legs to measure it by."""
    hips = [k for k, b in enumerate(rig.bones) if b.source == HIPS and b.keys_location]
    legs = [k for k, b in enumerate(rig.bones) if b.source in UP_LEGS]
    if not hips or len(legs) != len(UP_LEGS):
        return None
    return positions[:, list(UP_LEGS)].mean(axis=1) - pose[:, legs][..., :3, 3].mean(axis=1)


def _forward(rig: TargetRig, wanted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bases (F, K, 4, 4) reaching the wanted orientations (and locations, where keyed), and the
    poses (F, K, 4, 4) they give, drivers first. The carried frames are rigid, so a bone's pose
    (carried @ basis) turns as wanted and sits where wanted if it keys its location, else where
    it is carried."""
    pose = np.zeros_like(wanted)
    pose[..., 3, 3] = 1.0
    basis = pose.copy()
    for k, bone in enumerate(rig.bones):
        carried = bone.carry if bone.driver == ARMATURE else pose[:, bone.driver] @ bone.carry
        back = np.swapaxes(carried[..., :3, :3], -1, -2)  # the carried frame's inverse turn
        basis[:, k, :3, :3] = back @ wanted[:, k, :3, :3]
        pose[:, k, :3, :3] = wanted[:, k, :3, :3]
        if bone.keys_location:
            basis[:, k, :3, 3] = (back @ (wanted[:, k, :3, 3] - carried[..., :3, 3])[..., None])[..., 0]
            pose[:, k, :3, 3] = wanted[:, k, :3, 3]
        else:
            pose[:, k, :3, 3] = carried[..., :3, 3]
    return basis, pose


def _reach_paws(rig: TargetRig, wanted, pose, positions, root_rotation) -> np.ndarray:
    """The wanted poses with each leg's upper and lower bone turned so its paw bone's end
    reaches the scaled source paw; the paw bone keeps its world orientation (step 3)."""
    rest_positions, _ = source_rest()
    wanted = wanted.copy()
    hind = [b.rest[:3, 3] for b in rig.bones if b.source in UP_LEGS]
    rest_shift = np.mean(hind, axis=0) - rig.size * rest_positions[list(UP_LEGS)].mean(axis=0)  # as _hip_shift
    for leg in rig.legs:
        paw, upper = rig.bones[leg.paw], rig.bones[leg.upper]
        # The dog's paw moved by where the rig's leg hangs from its body against the dog's (turned
        # with the travel), and lifted by the rig's paw-end height above the ground against the dog's:
        # the paw goes where the dog's goes relative to the leg, and planted paws stay put.
        offset = upper.rest[:3, 3] - rig.size * rest_positions[upper.source] - rest_shift
        offset[2] = tail(paw.rest, paw.length)[2] - rig.ground - rig.size * rest_positions[leg.site, 2]
        paw_target = positions[:, leg.site] + np.einsum("fij,j->fi", root_rotation, offset)
        hip, knee, ankle = (pose[:, i, :3, 3] for i in (leg.upper, leg.lower, leg.paw))
        ankle_target = paw_target - (tail(pose[:, leg.paw], paw.length) - ankle)
        upper_turn, lower_turn, _ = two_bone(hip, knee, ankle, ankle_target, hinge=pose[:, leg.upper, :3, 0])
        wanted[:, leg.upper, :3, :3] = upper_turn @ pose[:, leg.upper, :3, :3]
        wanted[:, leg.lower, :3, :3] = lower_turn @ pose[:, leg.lower, :3, :3]
        wanted[:, leg.paw, :3, :3] = pose[:, leg.paw, :3, :3]
    return wanted


def _toes_above_ground(rig: TargetRig, wanted, pose, ground: np.ndarray) -> np.ndarray:
    """The wanted poses with every bone mapped to a paw's end site (a toe) turned up about its
    head, where its tip would go below the ground (heights (F,)), until the tip touches it."""
    wanted = wanted.copy()
    for k, bone in enumerate(rig.bones):
        if bone.source not in SITES or bone.length <= 0:
            continue
        head, direction = pose[:, k, :3, 3], pose[:, k, :3, 1]
        depth = ground - (head[:, 2] + bone.length * direction[:, 2])
        low = depth > 0
        if not np.any(low):
            continue
        # The lifted direction keeps its heading; its height is what puts the tip on the ground.
        z = np.clip((ground - head[:, 2]) / bone.length, -1.0, 1.0)
        flat = direction[:, :2] / np.maximum(np.linalg.norm(direction[:, :2], axis=-1, keepdims=True), 1e-9)
        lifted = np.concatenate([flat * np.sqrt(1.0 - z ** 2)[:, None], z[:, None]], axis=-1)
        turn = swing(direction, np.where(low[:, None], lifted, direction))
        wanted[:, k, :3, :3] = turn @ pose[:, k, :3, :3]
    return wanted


@dataclass
class Retargeted:
    rotations: np.ndarray   # (F, K, 4) each keyed bone's basis rotation (w, x, y, z), continuous in time
    locations: np.ndarray   # (F, K, 3) each keyed bone's basis location (zero where not keyed)
    poses: np.ndarray       # (F, K, 4, 4) the poses they give, in armature space


def in_place(positions: np.ndarray, rotations: np.ndarray, root_position: np.ndarray, root_rotation: np.ndarray):
    """The motion seen from its ground-level root (arguments as `retarget`'s): the travel and the
    turning removed, the root at the origin facing the rest direction, for clips a game engine
    moves itself."""
    to_root = np.swapaxes(root_rotation, -1, -2)
    frames = len(positions)
    return (np.einsum("fij,fkj->fki", to_root, positions - root_position[:, None]), to_root[:, None] @ rotations,
            np.zeros((frames, 3)), np.broadcast_to(np.eye(3), (frames, 3, 3)).copy())


def retarget(rig: TargetRig, positions: np.ndarray, rotations: np.ndarray, root_position: np.ndarray,
             root_rotation: np.ndarray, root_travels: bool = True) -> Retargeted:
    """The keys for `rig` reproducing a MANN motion given in the rig's armature space, already
    scaled to the rig's size: joint positions (F, 27, 3) and rotations (F, 27, 3, 3), the
    ground-level root's position (F, 3) and yaw (F, 3, 3). The bone standing for the root (if
    any) carries the travel when `root_travels`, else it stays at rest and the Hips carry it."""
    wanted = _targets(rig, positions, rotations, root_position, root_rotation, root_travels)
    basis, pose = _forward(rig, wanted)
    shift = _hip_shift(rig, pose, positions)
    if shift is not None:  # the rig's own hip joints on the dog's, whatever its proportions
        for k, bone in enumerate(rig.bones):
            if bone.source == HIPS and bone.keys_location:
                wanted[:, k, :3, 3] += shift
        basis, pose = _forward(rig, wanted)
    if rig.legs:
        wanted = _reach_paws(rig, wanted, pose, positions, root_rotation)
        basis, pose = _forward(rig, wanted)
    if rig.legs and any(b.source in SITES for b in rig.bones):
        basis, pose = _forward(rig, _toes_above_ground(rig, wanted, pose, root_position[:, 2]))
    return Retargeted(make_continuous(quat_from_matrix(basis[..., :3, :3])), basis[..., :3, 3].copy(), pose)


def continued(earlier: Retargeted, kept: int, later: Retargeted) -> Retargeted:
    """`earlier`'s first `kept` frames followed by `later` (keys retargeted from frame kept - 1 on),
    its quaternions' signs continuing `earlier`'s at the join."""
    flip = np.where(np.einsum("ki,ki->k", earlier.rotations[kept - 1], later.rotations[0]) < 0, -1.0, 1.0)
    return Retargeted(np.concatenate([earlier.rotations[:kept], later.rotations[1:] * flip[None, :, None]]),
                      np.concatenate([earlier.locations[:kept], later.locations[1:]]),
                      np.concatenate([earlier.poses[:kept], later.poses[1:]]))
