"""Writing a bake into the character's action, and taking it out again.

Keys go in through the fast path (keyframe_points.add + foreach_set), never keyframe_insert in
a loop; the action uses slotted-action channelbags (Blender 4.4, 4.5 and 5.0). Nothing of the
user's is lost: the action the character played is kept on `mann.user_action` (a real user, so
it survives saving) and Clear Bake makes it active again; the rotation modes and values of the
channels the bake keys are recorded before the first bake and restored by Clear Bake.
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from . import rig
from .core import skeleton
from .core.rotations import make_continuous, matrix_from_quat, quat_from_matrix

ACTION_PREFIX = "MANN Bake"
CONTACT_PROPERTY = "mann_contact_{}"
ROOT_BONE = skeleton.BONE_NAMES[skeleton.ROOT]


def pose_channels(wolf, wolf_matrix: np.ndarray, motion) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame pose-bone rotations (F, 27, 4) and the root bone's location (F, 3), in the
    bones' own rest frames, reproducing `motion`'s world joints on this armature placed at
    `wolf_matrix` (4 x 4, world)."""
    rest = rig.bone_rest_matrices(wolf)
    rest_rot = rest[:, :3, :3]
    _, standing = rig.rest_pose()
    # The constant turn from each joint frame to its Blender bone frame, read off the rest pose.
    joint_to_bone = np.swapaxes(standing, -1, -2) @ rest_rot
    scale = np.linalg.norm(wolf_matrix[:3, :3], axis=0)
    inv_rot = (wolf_matrix[:3, :3] / scale).T

    posed = inv_rot @ matrix_from_quat(motion.rotations) @ joint_to_bone  # (F, 27, 3, 3) armature space
    parents = np.maximum(skeleton.PARENTS, 0)
    # matrix_basis = (rest_parent^-1 rest)^-1 (posed_parent^-1 posed)
    rest_rel = np.swapaxes(rest_rot[parents], -1, -2) @ rest_rot
    posed_rel = np.swapaxes(posed[:, parents], -1, -2) @ posed
    basis = np.swapaxes(rest_rel, -1, -2) @ posed_rel
    basis[:, skeleton.ROOT] = rest_rot[skeleton.ROOT].T @ posed[:, skeleton.ROOT]

    hips_world = motion.positions[:, skeleton.ROOT]
    hips_local = ((hips_world - wolf_matrix[:3, 3]) @ inv_rot.T) / scale
    location = (hips_local - rest[skeleton.ROOT, :3, 3]) @ rest_rot[skeleton.ROOT]
    return make_continuous(quat_from_matrix(basis)), location


def _channelbag(action, slot):
    """Where the action's F-curves and groups live: the slot's channelbag (Blender 4.4+),
    or the action itself (legacy actions of Blender 4.2 and 4.3, slot None)."""
    if slot is None:
        return action
    try:
        from bpy_extras.anim_utils import action_ensure_channelbag_for_slot
    except ImportError:  # Blender 4.4: no helper yet
        layer = action.layers[0] if action.layers else action.layers.new("Layer")
        strip = layer.strips[0] if layer.strips else layer.strips.new(type="KEYFRAME")
        return strip.channelbag(slot, ensure=True)
    return action_ensure_channelbag_for_slot(action, slot)


def _write_curve(channelbag, data_path: str, index: int, frames: np.ndarray, values: np.ndarray, group) -> None:
    fc = channelbag.fcurves.new(data_path, index=index)
    fc.group = group
    points = fc.keyframe_points
    points.add(len(frames))
    co = np.empty(2 * len(frames), dtype=np.float32)
    co[0::2], co[1::2] = frames, values
    points.foreach_set("co", co)
    points.foreach_set("interpolation", np.full(len(frames), 1, dtype=np.int32))  # LINEAR
    fc.update()


def _record_pose(wolf) -> str:
    """The rotation modes and values of every channel the bake keys, as JSON."""
    bones = {}
    for name in skeleton.BONE_NAMES:
        bone = wolf.pose.bones[name]
        bones[name] = {"rotation_mode": bone.rotation_mode, "rotation_quaternion": list(bone.rotation_quaternion),
                       "rotation_euler": list(bone.rotation_euler),
                       "rotation_axis_angle": list(bone.rotation_axis_angle)}
        if name == ROOT_BONE:
            bones[name]["location"] = list(bone.location)
    return json.dumps(bones)


def _restore_pose(wolf, recorded: str) -> None:
    for name, channels in json.loads(recorded).items():
        bone = wolf.pose.bones.get(name)
        if bone is None:
            continue
        for attribute, value in channels.items():
            setattr(bone, attribute, value)


def _new_action(wolf, motion, rotations, location, frames):
    action = bpy.data.actions.new(f"{ACTION_PREFIX} {wolf.name}")
    slot = action.slots.new(id_type="OBJECT", name=wolf.name) if hasattr(action, "slots") else None
    channelbag = _channelbag(action, slot)
    for j, name in enumerate(skeleton.BONE_NAMES):
        group = channelbag.groups.new(name)
        for i in range(4):
            _write_curve(channelbag, f'pose.bones["{name}"].rotation_quaternion', i, frames, rotations[:, j, i], group)
        if j == skeleton.ROOT:
            for i in range(3):
                _write_curve(channelbag, f'pose.bones["{name}"].location', i, frames, location[:, i], group)
    contacts = channelbag.groups.new("Contacts")
    for k, site in enumerate(skeleton.CONTACT_SITES):
        _write_curve(channelbag, f'["{CONTACT_PROPERTY.format(site)}"]', 0, frames, motion.contacts[:, k], contacts)
    return action, slot


def write_bake(view_layer, wolf, wolf_matrix: np.ndarray, motion, frame_start: int):
    """Key `motion` (sampled at the scene's rate) on every frame from `frame_start` into a new
    action made active on the character, replacing its previous bake; returns the action."""
    rotations, location = pose_channels(wolf, wolf_matrix, motion)
    frames = frame_start + np.arange(motion.frames, dtype=np.float64)
    action, slot = _new_action(wolf, motion, rotations, location, frames)

    view_layer.update()  # BLENDER_NOTES.md: evaluate before swapping actions
    settings = wolf.mann
    animation = wolf.animation_data or wolf.animation_data_create()
    previous = settings.baked_action
    playing = animation.action
    if playing is not None and playing != previous:  # the user's own action: keep it
        settings.user_action = playing
        slot_playing = getattr(animation, "action_slot", None)
        settings.user_action_slot = slot_playing.identifier if slot_playing else ""
    if not settings.pre_bake_pose:  # recorded until Clear Bake: later bakes find the modes already forced
        settings.pre_bake_pose = _record_pose(wolf)
    for name in skeleton.BONE_NAMES:
        wolf.pose.bones[name].rotation_mode = "QUATERNION"
    for k, site in enumerate(skeleton.CONTACT_SITES):
        wolf[CONTACT_PROPERTY.format(site)] = float(motion.contacts[0, k])
    animation.action = action
    if slot is not None:
        animation.action_slot = slot
    settings.baked_action = action
    if previous is not None and previous != action and previous.users == 0:
        bpy.data.actions.remove(previous)
        action.name = f"{ACTION_PREFIX} {wolf.name}"  # take back the name the removed bake held
    return action


def clear_bake(view_layer, wolf) -> bool:
    """Take the bake off the character: its previous action active again, the keyed channels as
    they were before the bake, the contact properties gone. Returns whether there was a bake."""
    settings = wolf.mann
    action = settings.baked_action
    if action is None:
        return False
    view_layer.update()  # BLENDER_NOTES.md: evaluate before swapping actions
    animation = wolf.animation_data
    if animation is not None and animation.action == action:
        user_action = settings.user_action
        animation.action = user_action
        if user_action is not None and hasattr(user_action, "slots"):
            slot = next((s for s in user_action.slots if s.identifier == settings.user_action_slot), None)
            if slot is not None:
                animation.action_slot = slot
        settings.user_action = None
        settings.user_action_slot = ""
    settings.baked_action = None
    if action.users == 0:
        bpy.data.actions.remove(action)
    if settings.pre_bake_pose:
        _restore_pose(wolf, settings.pre_bake_pose)
        settings.pre_bake_pose = ""
    for site in skeleton.CONTACT_SITES:
        wolf.pop(CONTACT_PROPERTY.format(site), None)
    return True
