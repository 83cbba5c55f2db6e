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

from .core import skeleton
from .core.retarget import Retargeted, TargetRig, retarget
from .core.rotations import matrix_from_quat

ACTION_PREFIX = "MANN Bake"
CONTACT_PROPERTY = "mann_contact_{}"
SETTING_PATH = 'pose.bones["{}"]["{}"]'


def bone_keys(target: TargetRig, wolf_matrix: np.ndarray, motion) -> Retargeted:
    """The keys for the character's keyed bones (`target`) reproducing `motion` (world
    coordinates, at the character's size) on the armature placed at `wolf_matrix` (4 x 4)."""
    scale = np.linalg.norm(wolf_matrix[:3, :3], axis=0)
    inv_rot = (wolf_matrix[:3, :3] / scale).T
    origin = wolf_matrix[:3, 3]

    def local(points):
        return ((points - origin) @ inv_rot.T) / scale

    return retarget(target, local(motion.positions), inv_rot @ matrix_from_quat(motion.rotations),
                    local(motion.root_position), inv_rot @ matrix_from_quat(motion.root_rotation))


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


def _record_pose(wolf, target: TargetRig, settings: dict) -> str:
    """The rotation modes and values of every channel the bake keys, as JSON."""
    bones = {}
    for keyed in target.bones:
        bone = wolf.pose.bones[keyed.name]
        bones[keyed.name] = {"rotation_mode": bone.rotation_mode,
                             "rotation_quaternion": list(bone.rotation_quaternion),
                             "rotation_euler": list(bone.rotation_euler),
                             "rotation_axis_angle": list(bone.rotation_axis_angle)}
        if keyed.keys_location:
            bones[keyed.name]["location"] = list(bone.location)
    values = {bone: {key: wolf.pose.bones[bone].get(key) for key in props} for bone, props in settings.items()}
    return json.dumps({"bones": bones, "settings": values})


def _restore_pose(wolf, recorded: str) -> None:
    recorded = json.loads(recorded)
    if "bones" not in recorded:  # recorded by a version that keyed only the built-in wolf's bones
        recorded = {"bones": recorded, "settings": {}}
    for name, channels in recorded["bones"].items():
        bone = wolf.pose.bones.get(name)
        if bone is None:
            continue
        for attribute, value in channels.items():
            setattr(bone, attribute, value)
    for name, props in recorded["settings"].items():
        bone = wolf.pose.bones.get(name)
        for key, value in props.items() if bone is not None else ():
            if value is None:
                bone.pop(key, None)
            else:
                bone[key] = value


def _new_action(wolf, motion, target: TargetRig, keys: Retargeted, settings: dict, frames):
    action = bpy.data.actions.new(f"{ACTION_PREFIX} {wolf.name}")
    slot = action.slots.new(id_type="OBJECT", name=wolf.name) if hasattr(action, "slots") else None
    channelbag = _channelbag(action, slot)
    for k, bone in enumerate(target.bones):
        group = channelbag.groups.new(bone.name)
        for i in range(4):
            _write_curve(channelbag, f'pose.bones["{bone.name}"].rotation_quaternion', i, frames,
                         keys.rotations[:, k, i], group)
        if bone.keys_location:
            for i in range(3):
                _write_curve(channelbag, f'pose.bones["{bone.name}"].location', i, frames, keys.locations[:, k, i],
                             group)
    if settings:
        group = channelbag.groups.new("Rig Settings")
        for bone, props in settings.items():
            for key, value in props.items():
                _write_curve(channelbag, SETTING_PATH.format(bone, key), 0, frames[:1], np.array([value]), group)
    contacts = channelbag.groups.new("Contacts")
    for k, site in enumerate(skeleton.CONTACT_SITES):
        _write_curve(channelbag, f'["{CONTACT_PROPERTY.format(site)}"]', 0, frames, motion.contacts[:, k], contacts)
    return action, slot


def write_bake(view_layer, wolf, wolf_matrix: np.ndarray, motion, frame_start: int, target: TargetRig,
               rig_settings: dict):
    """Key `motion` (sampled at the scene's rate) on every frame from `frame_start` onto the
    character's keyed bones (`target`, with the `rig_settings` keyed as constants) into a new
    action made active on the character, replacing its previous bake; returns the action."""
    keys = bone_keys(target, wolf_matrix, motion)
    frames = frame_start + np.arange(motion.frames, dtype=np.float64)
    action, slot = _new_action(wolf, motion, target, keys, rig_settings, frames)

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
        settings.pre_bake_pose = _record_pose(wolf, target, rig_settings)
    for bone in target.bones:
        wolf.pose.bones[bone.name].rotation_mode = "QUATERNION"
    for bone, props in rig_settings.items():
        for key, value in props.items():
            wolf.pose.bones[bone][key] = value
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
