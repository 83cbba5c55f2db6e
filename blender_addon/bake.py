"""From the scene to the engine and back: read a wolf's path, write its baked action.

Keys go in through the fast path (keyframe_points.add + foreach_set), never
keyframe_insert in a loop; the action uses slotted-action channelbags, which
work on Blender 4.4, 4.5 and 5.0.
"""
from __future__ import annotations

import bpy
import numpy as np

from . import rig
from .core import skeleton
from .core.errors import MannError, PathError
from .core.features import NUM_STYLES
from .core.io import PathSpec
from .core.rotations import make_continuous, matrix_from_quat, quat_from_matrix

ACTION_PREFIX = "MANN Bake"
CONTACT_PROPERTY = "mann_contact_{}"


class BakeError(MannError):
    """The scene cannot be baked as it is."""


# --- scene -> core -----------------------------------------------------------------------------

def control_points(wolf) -> list:
    """The wolf's control-point empties, in path order."""
    path = wolf.mann.path
    return [o for o in path.objects if o.type == "EMPTY"] if path else []


def path_spec(wolf) -> PathSpec:
    """The wolf's authored path as the core sees it (world coordinates)."""
    points = control_points(wolf)
    if len(points) < 2:
        raise PathError(f"'{wolf.name}' needs at least 2 control points to bake; it has {len(points)}.")
    positions = np.array([tuple(o.matrix_world.translation) for o in points], dtype=np.float64)
    bad = [o.name for o, p in zip(points, positions) if not np.all(np.isfinite(p))]
    if bad:
        raise PathError(f"Control point '{bad[0]}' has a location that is not a finite number.")
    styles = np.array([tuple(o.mann_point.styles) for o in points], dtype=np.float64).reshape(-1, NUM_STYLES)
    motion = np.array([o.mann_point.motion_time for o in points], dtype=np.float64)
    s = wolf.mann
    return PathSpec(positions, styles, motion, cyclic=s.cyclic, time_interval=s.time_interval,
                    names=[o.name for o in points])


def check_wolf(wolf) -> None:
    if wolf is None or wolf.type != "ARMATURE":
        raise BakeError("Select a wolf armature first (add one with Add > MANN Wolf).")
    missing = rig.missing_bones(wolf)
    if missing:
        raise BakeError(f"Armature '{wolf.name}' is missing {len(missing)} MANN bone(s), e.g. '{missing[0]}'; "
                        "add a new wolf instead.")
    if wolf.mann.path is None:
        raise BakeError(f"Armature '{wolf.name}' has no control-point collection; add control points first.")


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def ground_height_function(context, ground):
    """The wolf's ground object as a height function h(x, y) -> z on numpy arrays (world
    coordinates; NaN where nothing of it lies under a point), or None without a mesh object.
    The evaluated mesh (modifiers applied) is put into a BVH tree once, in world space."""
    if ground is None or ground.type != "MESH":
        return None
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree
    evaluated = ground.evaluated_get(context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    try:
        matrix = evaluated.matrix_world
        vertices = [matrix @ v.co for v in mesh.vertices]
        tree = BVHTree.FromPolygons(vertices, [tuple(p.vertices) for p in mesh.polygons])
        top = max((v.z for v in vertices), default=0.0) + 1.0  # just above: far starts cost float precision
    finally:
        evaluated.to_mesh_clear()
    down = Vector((0.0, 0.0, -1.0))

    def height(x, y):
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        out = np.full(x.shape, np.nan)
        flat = out.reshape(-1)
        for i, (px, py) in enumerate(zip(x.reshape(-1).tolist(), y.reshape(-1).tolist())):
            hit = tree.ray_cast(Vector((px, py, top)), down)[0]
            if hit is not None:
                flat[i] = hit.z
        return out
    return height


# --- core -> scene -----------------------------------------------------------------------------

def pose_channels(wolf, motion) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame pose-bone rotations (F, 27, 4) and the Hips' location (F, 3), in the
    bones' own rest frames, reproducing `motion`'s world joints on this armature."""
    rest = rig.bone_rest_matrices(wolf)
    rest_rot = rest[:, :3, :3]
    _, standing = rig.rest_pose()
    # The constant turn from each joint frame to its Blender bone frame, read off the rest pose.
    joint_to_bone = np.swapaxes(standing, -1, -2) @ rest_rot
    world = np.array(wolf.matrix_world)
    scale = np.linalg.norm(world[:3, :3], axis=0)
    inv_rot = (world[:3, :3] / scale).T

    posed = inv_rot @ matrix_from_quat(motion.rotations) @ joint_to_bone  # (F, 27, 3, 3) armature space
    parents = np.maximum(skeleton.PARENTS, 0)
    # matrix_basis = (rest_parent^-1 rest)^-1 (posed_parent^-1 posed)
    rest_rel = np.swapaxes(rest_rot[parents], -1, -2) @ rest_rot
    posed_rel = np.swapaxes(posed[:, parents], -1, -2) @ posed
    basis = np.swapaxes(rest_rel, -1, -2) @ posed_rel
    basis[:, skeleton.ROOT] = rest_rot[skeleton.ROOT].T @ posed[:, skeleton.ROOT]

    hips_world = motion.positions[:, skeleton.ROOT]
    hips_local = ((hips_world - world[:3, 3]) @ inv_rot.T) / scale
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


def write_action(wolf, motion, frame_start: int):
    """Key `motion` (sampled at the scene's rate) on every frame into a new action on the
    wolf, replacing its previous bake; returns the action."""
    rotations, location = pose_channels(wolf, motion)
    frames = frame_start + np.arange(motion.frames, dtype=np.float64)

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
        prop = CONTACT_PROPERTY.format(site)
        wolf[prop] = float(motion.contacts[0, k])
        _write_curve(channelbag, f'["{prop}"]', 0, frames, motion.contacts[:, k], contacts)

    bpy.context.view_layer.update()  # BLENDER_NOTES.md: evaluate before swapping actions
    for bone in wolf.pose.bones:
        bone.rotation_mode = "QUATERNION"
    animation = wolf.animation_data or wolf.animation_data_create()
    previous = wolf.mann.baked_action
    animation.action = action
    if slot is not None:
        animation.action_slot = slot
    wolf.mann.baked_action = action
    if previous is not None and previous != action and previous.users == 0:
        bpy.data.actions.remove(previous)
        action.name = f"{ACTION_PREFIX} {wolf.name}"  # take back the name the removed bake held
    return action


def clear_action(wolf) -> bool:
    """Remove the wolf's baked action and contact properties; returns whether there was one."""
    action = wolf.mann.baked_action
    if action is None:
        return False
    bpy.context.view_layer.update()
    if wolf.animation_data and wolf.animation_data.action == action:
        wolf.animation_data.action = None
    wolf.mann.baked_action = None
    if action.users == 0:
        bpy.data.actions.remove(action)
    for site in skeleton.CONTACT_SITES:
        wolf.pop(CONTACT_PROPERTY.format(site), None)
    for bone in wolf.pose.bones:
        bone.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
        bone.location = (0.0, 0.0, 0.0)
    return True


def engine_for(context):
    """The inference engine the preferences ask for (cached per model/threads/backend/weights)."""
    from .core.model_files import DEFAULT_WEIGHTS, open_model
    from .properties import preferences
    prefs = preferences(context)
    path = bpy.path.abspath(prefs.model_path) if prefs and prefs.model_path else None
    threads = prefs.threads if prefs else 1
    backend = {"AUTO": "auto", "ONNXRUNTIME": "onnxruntime", "NUMPY": "numpy"}[prefs.engine if prefs else "AUTO"]
    weights = prefs.weights.lower() if prefs else DEFAULT_WEIGHTS
    # The file's modification time is part of the key, so a retrained model at the same path is reloaded.
    key = (path, _mtime(path), threads, backend, weights)
    if key not in _ENGINES:
        _ENGINES.clear()
        _ENGINES[key] = open_model(path, threads=threads, backend=backend, weights=weights)
    return _ENGINES[key]


def _mtime(path) -> float | None:
    import os
    try:
        return os.path.getmtime(path) if path else None
    except OSError:
        return None


_ENGINES: dict = {}

FALLBACK_NOTICE = ("onnxruntime could not be loaded, so bakes use the slower numpy engine; "
                   "the motion is the same.")
if "_FALLBACK_TOLD" not in globals():  # survives importlib.reload: tell the user once per session
    _FALLBACK_TOLD: list = []


def fallback_notice(engine, engine_preference: str) -> str | None:
    """The one-time notice that the numpy fallback runs (None if it was asked for, or told)."""
    if engine.backend != "numpy" or engine_preference == "NUMPY" or _FALLBACK_TOLD:
        return None
    _FALLBACK_TOLD.append(True)
    return FALLBACK_NOTICE


# --- one bake, start to end --------------------------------------------------------------------

class BakeJob:
    """One bake of a wolf, in three parts that both the synchronous and the modal operator use:
    creating the job validates the scene and the model, `step()` advances the rollout, `finish()`
    writes the action. Nothing in the scene changes before `finish()`, so a job abandoned midway
    (Esc) leaves the scene exactly as it was."""

    def __init__(self, context, wolf):
        from .core.rollout import synthesize_steps
        check_wolf(wolf)
        timeline = path_spec(wolf).timeline()
        from .properties import preferences
        self.engine, self.notice = engine_for(context)
        prefs = preferences(context)
        self.fallback_notice = fallback_notice(self.engine, prefs.engine if prefs else "AUTO")
        settings = wolf.mann
        self.wolf, self.scene = wolf, context.scene
        self.wolf_name = wolf.name
        self.duration = timeline.duration
        self.fraction = 0.0
        self.motion = None
        self._steps = synthesize_steps(self.engine, [timeline], fps=scene_fps(context.scene),
                                       control=settings.control, correction=settings.correction,
                                       post_process=settings.post_process,
                                       ground_height=ground_height_function(context, settings.ground)
                                       if settings.post_process else None)

    @property
    def done(self) -> bool:
        return self.motion is not None

    def step(self) -> bool:
        """Run the next chunk of network frames; True once the whole rollout is done."""
        if self.motion is None:
            try:
                self.fraction = next(self._steps)
            except StopIteration as finished:
                self.motion, self.fraction, self._steps = finished.value[0], 1.0, None
        return self.motion is not None

    def run(self) -> None:
        while not self.step():
            pass

    def finish(self) -> str:
        """Write the baked action and the scene's frame range; returns the message for the user."""
        if self.motion is None:
            raise RuntimeError("BakeJob.finish() before the rollout is done")
        try:
            wolf, scene = self.wolf, self.scene
            frame_start = wolf.mann.frame_start
        except ReferenceError:  # the wolf or scene was deleted while a modal bake ran
            raise BakeError(f"'{self.wolf_name}' was deleted during the bake; nothing was baked.") from None
        write_action(wolf, self.motion, frame_start)
        scene.frame_start = frame_start
        scene.frame_end = frame_start + self.motion.frames - 1
        return f"Baked {self.motion.frames} frames ({self.duration:.1f} s) on '{wolf.name}'."

