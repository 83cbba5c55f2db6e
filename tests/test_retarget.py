"""Retargeting the dog's motion onto a keyed rig: orientations through rest frames, scale, leg IK."""
import dataclasses

import numpy as np
import pytest

from blender_addon.core import axes, retarget, skeleton
from blender_addon.core.retarget import ARMATURE, LEGS, KeyedBone, Leg, TargetRig, rig_size, source_rest
from blender_addon.core.rotations import axis_angle_matrix, matrix_from_quat, swing_matrix

REST_POSITIONS, REST_ROTATIONS = source_rest()
FRAMES = 24
PAWS = tuple(skeleton.BONE_INDEX[leg[2]] for leg in LEGS)
SITES = tuple(skeleton.BONE_INDEX[leg[3]] for leg in LEGS)
# Each paw's length: its joint to its end site in the standing pose.
PAW_LENGTHS = {p: float(np.linalg.norm(REST_POSITIONS[s] - REST_POSITIONS[p])) for p, s in zip(PAWS, SITES)}


def _matrix(rotation, translation) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation, translation
    return m


def _random_rotations(rng, shape, max_angle) -> np.ndarray:
    return axis_angle_matrix(rng.normal(size=shape + (3,)), rng.uniform(0.0, max_angle, shape))


def _blender_y_along_bones() -> list[np.ndarray]:
    """Per joint, the turn of its local frame putting local +Y along its bone (toward its only child),
    as Blender's bones point; the identity for joints with several children or none."""
    out = []
    for j in range(skeleton.NUM_BONES):
        child = skeleton.PRIMARY_CHILD[j]
        if child is None:
            out.append(np.eye(3))
        else:
            out.append(swing_matrix(np.array([0.0, 1.0, 0.0]), axes.to_blender(skeleton.OFFSETS[child])))
    return out


def _dog_rig(size=1.0, turns=None, rest_positions=None, legs=False, lengths=None, located_all=False) -> TargetRig:
    """The dog itself as a keyed rig: one bone per joint, each carried by its parent's as in a plain
    armature, the hips' location keyed (every bone's with `located_all`); `turns` turns each bone's
    axes within its joint (a different bone roll and direction), `rest_positions` (27, 3) default to
    the standing dog's scaled by `size`."""
    turns = [np.eye(3)] * skeleton.NUM_BONES if turns is None else turns
    positions = size * REST_POSITIONS if rest_positions is None else rest_positions
    rests = [_matrix(REST_ROTATIONS[j] @ turns[j], positions[j]) for j in range(skeleton.NUM_BONES)]
    bones = []
    for j, parent in enumerate(skeleton.PARENTS):
        carry = rests[j] if parent < 0 else np.linalg.inv(rests[parent]) @ rests[j]
        bones.append(KeyedBone(skeleton.BONE_NAMES[j], j, rests[j], ARMATURE if parent < 0 else int(parent),
                               carry, keys_location=located_all or parent < 0, length=(lengths or {}).get(j, 0.0)))
    rig_legs = tuple(Leg(*(skeleton.BONE_INDEX[n] for n in leg)) for leg in LEGS) if legs else ()
    return TargetRig(tuple(bones), rig_legs, size)


def _motion(seed=0, frames=FRAMES, scale=1.0, max_angle=0.5, spin=0.0):
    """A valid dog motion in Blender's frame: the standing pose with every joint turned by up to
    `max_angle` rad, the hips somewhere random, the whole dog turned about Z through `spin` rad over
    the clip; the ground-level root under the hips, turned by a yaw."""
    rng = np.random.default_rng(seed)
    _, standing = skeleton.standing_pose()
    local = skeleton.local_from_world(standing) @ _random_rotations(rng, (frames, skeleton.NUM_BONES), max_angle)
    hips = np.array([0.0, skeleton.STANDING_HIPS_HEIGHT, 0.0]) + rng.normal(0.0, 0.3, (frames, 3))
    positions, rotations = skeleton.forward_kinematics(hips, local)
    positions, rotations = scale * axes.to_blender(positions), axes.rotations_to_blender(rotations)
    turn = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.linspace(0.0, spin, frames))
    positions, rotations = np.einsum("fij,fkj->fki", turn, positions), turn[:, None] @ rotations
    root_position = positions[:, skeleton.ROOT].copy()
    root_position[:, 2] = 0.0
    yaw = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi, frames))
    return positions, rotations, root_position, yaw


def _leg_joints(positions) -> np.ndarray:
    """(4, 4, 3): each leg's upper, lower, paw and end site, in LEGS order (rig_size's input)."""
    return np.stack([positions[[skeleton.BONE_INDEX[n] for n in leg]] for leg in LEGS])


# --- the dog onto itself ----------------------------------------------------------------------------------------

def test_the_dog_onto_itself_reproduces_the_motion():
    positions, rotations, root_position, yaw = _motion()
    out = retarget.retarget(_dog_rig(), positions, rotations, root_position, yaw)
    assert out.poses.shape == (FRAMES, 27, 4, 4)
    assert np.allclose(out.poses[..., :3, :3], rotations, rtol=0, atol=1e-9)
    assert np.allclose(out.poses[..., :3, 3], positions, rtol=0, atol=1e-9)
    assert np.allclose(out.poses[..., 3, :], [0, 0, 0, 1], rtol=0, atol=0)


def test_only_located_bones_get_locations():
    positions, rotations, root_position, yaw = _motion()
    out = retarget.retarget(_dog_rig(), positions, rotations, root_position, yaw)
    assert out.locations.shape == (FRAMES, 27, 3)
    assert np.all(out.locations[:, 1:] == 0)
    assert np.ptp(out.locations[:, 0], axis=0).min() > 0.1   # the root's location is keyed and moves


def test_the_keys_give_the_poses():
    # pose(bone) = pose(driver) @ carry @ basis, with the basis built from the returned keys.
    positions, rotations, root_position, yaw = _motion(seed=1)
    rig = _dog_rig()
    out = retarget.retarget(rig, positions, rotations, root_position, yaw)
    for k, bone in enumerate(rig.bones):
        basis = np.zeros((FRAMES, 4, 4))
        basis[:, :3, :3], basis[:, :3, 3], basis[:, 3, 3] = matrix_from_quat(out.rotations[:, k]), out.locations[:, k], 1
        carried = bone.carry if bone.driver == ARMATURE else out.poses[:, bone.driver] @ bone.carry
        assert np.allclose(carried @ basis, out.poses[:, k], rtol=0, atol=1e-9), bone.name


def test_rotations_are_unit_and_continuous():
    # The dog turns round twice: the hips' key passes half a turn, where w >= 0 quaternions would flip.
    positions, rotations, root_position, yaw = _motion(seed=2, frames=60, spin=4 * np.pi)
    out = retarget.retarget(_dog_rig(), positions, rotations, root_position, yaw)
    assert np.allclose(out.poses[..., :3, :3], rotations, rtol=0, atol=1e-9)
    assert out.rotations.shape == (60, 27, 4)
    assert np.allclose(np.linalg.norm(out.rotations, axis=-1), 1.0, rtol=0, atol=1e-12)
    dots = np.sum(out.rotations[1:] * out.rotations[:-1], axis=-1)
    assert dots.min() >= 0.0
    assert out.rotations[:, skeleton.ROOT, 0].min() < -0.5   # the sign was carried past the half turn


def test_a_rig_twice_the_dog_places_its_hips_on_the_scaled_motion():
    positions, rotations, root_position, yaw = _motion(seed=3, scale=2.0)
    unscaled, _, _, _ = _motion(seed=3)
    out = retarget.retarget(_dog_rig(size=2.0), positions, rotations, root_position, yaw)
    assert np.allclose(out.poses[:, skeleton.ROOT, :3, 3], 2.0 * unscaled[:, skeleton.ROOT], rtol=0, atol=1e-9)
    assert np.allclose(out.poses[..., :3, 3], 2.0 * unscaled, rtol=0, atol=1e-9)
    assert np.allclose(out.poses[..., :3, :3], rotations, rtol=0, atol=1e-9)


def test_located_bones_of_a_scaled_rig_land_on_the_scaled_joints():
    positions, rotations, root_position, yaw = _motion(seed=3, scale=2.0)
    out = retarget.retarget(_dog_rig(size=2.0, located_all=True), positions, rotations, root_position, yaw)
    assert np.allclose(out.poses[..., :3, 3], positions, rtol=0, atol=1e-9)
    assert np.abs(out.locations[:, 1:]).max() < 1e-9   # each already sits where its parent carries it


def test_a_travel_root_bone_follows_the_ground_level_root():
    ground = 0.05   # the rig's rest pose stands on z = 0.05; the motion's ground is z = 0
    dog = _dog_rig(rest_positions=REST_POSITIONS + [0.0, 0.0, ground])
    root_rest = _matrix(axis_angle_matrix(np.array([1.0, 0.0, 0.0]), np.pi / 2), [0.0, 0.1, ground])
    root = KeyedBone("root", retarget.ROOT_SOURCE, root_rest, ARMATURE, root_rest, keys_location=True)
    hips = dataclasses.replace(dog.bones[0], driver=0, carry=np.linalg.inv(root_rest) @ dog.bones[0].rest)
    bones = (root, hips) + tuple(dataclasses.replace(b, driver=b.driver + 1) for b in dog.bones[1:])
    rig = TargetRig(bones, (), 1.0, ground=ground)
    positions, rotations, root_position, yaw = _motion(seed=7)
    out = retarget.retarget(rig, positions, rotations, root_position, yaw)
    assert np.allclose(out.poses[:, 0, :3, :3], yaw @ root_rest[:3, :3], rtol=0, atol=1e-12)
    assert np.allclose(out.poses[:, 0, :3, 3], root_position + yaw @ [0.0, 0.1, 0.0], rtol=0, atol=1e-12)
    # The hips carry their own location: the rest of the rig follows the motion, its ground on the motion's.
    assert np.allclose(out.poses[:, 1:, :3, 3], positions, rtol=0, atol=1e-9)
    assert np.allclose(out.poses[:, 1:, :3, :3], rotations, rtol=0, atol=1e-9)


def test_the_rigs_hip_joints_are_put_on_the_dogs():
    # A rig whose hind legs hang 4 cm further back and 3 cm higher on its body than the dog's.
    rest = REST_POSITIONS.copy()
    hind = [skeleton.BONE_INDEX[n] for leg in retarget.HIND_LEGS for n in leg]
    rest[hind] += [0.0, 0.04, 0.03]
    rig = _dog_rig(rest_positions=rest)
    positions, rotations, root_position, yaw = _motion(seed=8)
    out = retarget.retarget(rig, positions, rotations, root_position, yaw)
    up_legs = list(retarget.UP_LEGS)
    assert np.allclose(out.poses[:, up_legs][..., :3, 3], positions[:, up_legs], rtol=0, atol=1e-9)
    assert np.allclose(out.poses[..., :3, :3], rotations, rtol=0, atol=1e-9)
    # So the body is off the dog's by the hips' turn of the difference.
    turn = rotations[:, skeleton.ROOT] @ REST_ROTATIONS[skeleton.ROOT].T
    assert np.allclose(out.poses[:, skeleton.ROOT, :3, 3],
                       positions[:, skeleton.ROOT] - turn @ [0.0, 0.04, 0.03], rtol=0, atol=1e-9)


def test_bone_axes_and_rolls_do_not_matter():
    rng = np.random.default_rng(4)
    turns = list(_random_rotations(rng, (27,), np.pi))
    rig = _dog_rig(turns=turns)
    positions, rotations, root_position, yaw = _motion(seed=4)
    out = retarget.retarget(rig, positions, rotations, root_position, yaw)
    rest = np.stack([bone.rest[:3, :3] for bone in rig.bones])
    change = out.poses[..., :3, :3] @ np.swapaxes(rest, -1, -2)
    assert np.allclose(change, rotations @ np.swapaxes(REST_ROTATIONS, -1, -2), rtol=0, atol=1e-9)
    assert np.allclose(out.poses[..., :3, 3], positions, rtol=0, atol=1e-9)
    # The bones really do point elsewhere than the dog's joint frames.
    assert np.abs(out.poses[..., :3, :3] - rotations).max() > 0.5


# --- TargetRig's checks -----------------------------------------------------------------------------------------

def test_a_bone_carried_by_a_later_bone_is_refused():
    bones = list(_dog_rig().bones)
    bones[1], bones[2] = bones[2], bones[1]   # Spine1 (driver 1) now comes before Spine
    bones[1] = dataclasses.replace(bones[1], driver=2)
    with pytest.raises(ValueError, match="comes after"):
        TargetRig(tuple(bones), (), 1.0)
    itself = list(_dog_rig().bones)
    itself[3] = dataclasses.replace(itself[3], driver=3)
    with pytest.raises(ValueError, match="'Neck'"):
        TargetRig(tuple(itself), (), 1.0)


def test_a_leg_that_is_not_a_chain_is_refused():
    bones = _dog_rig().bones
    index = skeleton.BONE_INDEX
    with pytest.raises(ValueError, match="not a chain"):   # the hand is carried by the forearm, not the arm
        TargetRig(bones, (Leg(index["LeftArm"], index["LeftHand"], index["LeftHandSite"], index["LeftHandSite"]),),
                  1.0)
    with pytest.raises(ValueError, match="not a chain"):   # the paw is not carried by the lower bone
        TargetRig(bones, (Leg(index["LeftUpLeg"], index["LeftLeg"], index["RightFoot"], index["LeftFootSite"]),),
                  1.0)
    TargetRig(bones, (Leg(index["LeftUpLeg"], index["LeftLeg"], index["LeftFoot"], index["LeftFootSite"]),), 1.0)


# --- rig_size ---------------------------------------------------------------------------------------------------

def test_the_dog_is_its_own_size():
    assert rig_size(_leg_joints(REST_POSITIONS)) == pytest.approx(1.0, abs=1e-12)
    assert rig_size(1.7 * _leg_joints(REST_POSITIONS) + [0.3, -2.0, 0.1]) == pytest.approx(1.7, abs=1e-12)


def test_the_shortest_leg_sets_the_size():
    legs = 1.7 * _leg_joints(REST_POSITIONS)
    legs[2] *= 0.5 / 1.7   # the left hind leg is half the dog's
    assert rig_size(legs) == pytest.approx(0.5, abs=1e-12)


def test_a_leg_of_no_length_is_refused():
    legs = _leg_joints(REST_POSITIONS)
    legs[1] = legs[1, 0]
    with pytest.raises(ValueError, match="no length"):
        rig_size(legs)


# --- leg IK -----------------------------------------------------------------------------------------------------

def test_on_the_dog_itself_the_paws_stay_on_the_dogs_paws():
    # Bones along +Y as Blender's are, so each paw bone's tail is its end site in the rest pose.
    rig = _dog_rig(turns=_blender_y_along_bones(), legs=True, lengths=PAW_LENGTHS)
    for p, s in zip(PAWS, SITES):
        assert np.allclose(retarget.tail(rig.bones[p].rest, PAW_LENGTHS[p]), REST_POSITIONS[s], rtol=0, atol=1e-12)
    positions, rotations, root_position, yaw = _motion(seed=5)
    out = retarget.retarget(rig, positions, rotations, root_position, yaw)
    for p, s in zip(PAWS, SITES):
        assert np.allclose(retarget.tail(out.poses[:, p], PAW_LENGTHS[p]), positions[:, s], rtol=0, atol=1e-9)
    assert np.allclose(out.poses[..., :3, 3], positions, rtol=0, atol=1e-9)
    rest = np.stack([bone.rest[:3, :3] for bone in rig.bones])
    assert np.allclose(out.poses[..., :3, :3] @ np.swapaxes(rest, -1, -2),
                       rotations @ np.swapaxes(REST_ROTATIONS, -1, -2), rtol=0, atol=1e-9)


def _reach_offset(rig: TargetRig, leg: Leg) -> np.ndarray:
    """Where the module asks a paw's end to go, relative to the dog's end site (before the travel's yaw):
    the leg's attachment against the dog's less the hind legs' mean difference, and in height the rig's
    paw-end height in its rest pose against the dog's end site."""
    hind = [skeleton.BONE_INDEX[leg[0]] for leg in retarget.HIND_LEGS]
    rig_hind = np.mean([b.rest[:3, 3] for b in rig.bones if b.source in hind], axis=0)
    shift = rig_hind - rig.size * REST_POSITIONS[hind].mean(axis=0)
    upper, paw = rig.bones[leg.upper], rig.bones[leg.paw]
    offset = upper.rest[:3, 3] - rig.size * REST_POSITIONS[upper.source] - shift
    offset[2] = retarget.tail(paw.rest, paw.length)[2] - rig.ground - rig.size * REST_POSITIONS[leg.site, 2]
    return offset


def test_the_dogs_own_joint_frames_put_the_paw_target_at_the_tail_height():
    # The literal identity rig: each bone keeps the dog's joint frame, whose +Y is not along the paw
    # (the dog's bones point along +X; the hind paw's site lies along -Y). The paw bone's tail is then
    # not its end site, and the module lifts the paw target by the tail's rest height above the site.
    rig = _dog_rig(legs=True, lengths=PAW_LENGTHS)
    positions, rotations, root_position, yaw = _motion(seed=5, max_angle=0.1)   # every target within reach
    out = retarget.retarget(rig, positions, rotations, root_position, yaw)
    for leg in rig.legs:
        name = rig.bones[leg.paw].name
        offset = _reach_offset(rig, leg)
        rest_tail = retarget.tail(rig.bones[leg.paw].rest, PAW_LENGTHS[leg.paw])
        assert np.allclose(offset, [0.0, 0.0, rest_tail[2] - REST_POSITIONS[leg.site, 2]], rtol=0, atol=1e-12), name
        target = positions[:, leg.site] + np.einsum("fij,j->fi", yaw, offset)
        assert np.allclose(retarget.tail(out.poses[:, leg.paw], PAW_LENGTHS[leg.paw]), target,
                           rtol=0, atol=1e-9), name
        assert np.allclose(out.poses[:, leg.paw, :3, :3], rotations[:, leg.paw], rtol=0, atol=1e-9), name


def _longer_legs_rig(lower=1.15, upper=0.95, hind_shift=(0.0, 0.04, 0.03)) -> TargetRig:
    """The Blender-like dog rig with every leg's lower bone `lower` times and upper bone `upper` times
    the dog's, the hind legs hung `hind_shift` away from the dog's, standing in the dog's standing
    pose; size 1."""
    offsets = skeleton.OFFSETS.copy()
    for leg in LEGS:
        offsets[skeleton.BONE_INDEX[leg[1]]] *= upper   # the lower joint's offset is the upper bone
        offsets[skeleton.BONE_INDEX[leg[2]]] *= lower
    _, standing = skeleton.standing_pose()
    rest, _ = skeleton.forward_kinematics(np.array([0.0, skeleton.STANDING_HIPS_HEIGHT, 0.0]),
                                          skeleton.local_from_world(standing), offsets)
    rest = axes.to_blender(rest)
    rest[[skeleton.BONE_INDEX[n] for leg in retarget.HIND_LEGS for n in leg]] += hind_shift
    return _dog_rig(turns=_blender_y_along_bones(), rest_positions=rest, legs=True, lengths=PAW_LENGTHS)


def test_other_proportions_bring_each_paw_end_to_its_target():
    rig = _longer_legs_rig()
    front, hind = _reach_offset(rig, rig.legs[0]), _reach_offset(rig, rig.legs[2])
    assert np.allclose(front[:2], [0.0, -0.04], atol=1e-12) and np.allclose(hind[:2], 0.0, atol=1e-12)
    positions, rotations, root_position, yaw = _motion(seed=6, max_angle=0.2)   # every target within reach
    no_ik = retarget.retarget(TargetRig(rig.bones, (), rig.size), positions, rotations, root_position, yaw)
    out = retarget.retarget(rig, positions, rotations, root_position, yaw)
    for leg in rig.legs:
        target = positions[:, leg.site] + np.einsum("fij,j->fi", yaw, _reach_offset(rig, leg))
        before = retarget.tail(no_ik.poses[:, leg.paw], PAW_LENGTHS[leg.paw])
        after = retarget.tail(out.poses[:, leg.paw], PAW_LENGTHS[leg.paw])
        name = rig.bones[leg.paw].name
        assert np.linalg.norm(before - target, axis=-1).min() > 1e-3, name   # the IK has work to do
        assert np.allclose(after, target, rtol=0, atol=1e-9), name
        # The paw bone keeps the world orientation the forward pass gave it.
        assert np.allclose(out.poses[:, leg.paw, :3, :3], no_ik.poses[:, leg.paw, :3, :3], rtol=0, atol=1e-9), name
    # The body is not touched by the leg IK.
    body = [skeleton.BONE_INDEX[n] for n in ("Hips", "Spine", "Spine1", "Neck", "Head", "Tail", "Tail1")]
    assert np.allclose(out.poses[:, body], no_ik.poses[:, body], rtol=0, atol=1e-12)
