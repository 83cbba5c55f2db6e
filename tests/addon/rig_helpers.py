"""Users' rigs for the tests: Rigify's generated wolf rig and meta-rigs, built with Rigify's own
code, and measurements of a baked rig with the quality suite's metrics (needs bpy)."""
from __future__ import annotations

from dataclasses import dataclass, replace

import addon_utils
import bpy
import numpy as np

from blender_addon.core.retarget import source_rest
from trainer import motion_metrics

RIGIFY = "rigify"
# The points each rig is measured at: the hip joints' midpoint (pelvis), the paw points its IK
# places (the paw bones' tails, as the MANN dog's end sites), and the toes' tips (lowest points).
BUILT_IN_POINTS = {"hips": ("LeftUpLeg", "RightUpLeg"),
                   "paws": ("LeftHand", "RightHand", "LeftFoot", "RightFoot"), "toes": ()}
RIGIFY_RIG_POINTS = {"hips": ("ORG-thigh.L", "ORG-thigh.R"),
                     "paws": ("ORG-front_foot.L", "ORG-front_foot.R", "ORG-foot.L", "ORG-foot.R"),
                     "toes": ("ORG-front_toe.L", "ORG-front_toe.R", "ORG-toe.L", "ORG-toe.R")}
METARIG_POINTS = {"hips": ("thigh.L", "thigh.R"),
                  "paws": ("front_foot.L", "front_foot.R", "foot.L", "foot.R"),
                  "toes": ("front_toe.L", "front_toe.R", "toe.L", "toe.R")}


def enable_rigify():
    addon_utils.enable(RIGIFY, default_set=True)


def disable_rigify():
    addon_utils.disable(RIGIFY, default_set=True)


def _new_armature(name: str):
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def wolf_metarig():
    """Rigify's Wolf meta-rig, as Add > Armature > Rigify Meta-Rigs > Animals > Wolf makes it."""
    from rigify.metarigs.Animals import wolf
    obj = _new_armature("metarig")
    wolf.create(obj)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def basic_quadruped():
    from rigify.metarigs.Basic import basic_quadruped as quadruped
    obj = _new_armature("quadruped")
    quadruped.create(obj)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def generated_wolf_rig():
    """The rig Rigify generates from its Wolf meta-rig (pose.rigify_generate, ~10-20 s); the
    meta-rig is removed, the generated rig is active."""
    metarig = wolf_metarig()
    assert bpy.ops.pose.rigify_generate() == {"FINISHED"}
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o is not metarig and "rig_id" in o.data)
    bpy.data.objects.remove(metarig)
    for other in bpy.context.scene.objects:
        other.select_set(False)
    bpy.context.view_layer.objects.active = rig
    rig.select_set(True)
    return rig


@dataclass
class RigMeasure:
    size: float                # the body's size (the rig's against the MANN dog, times its scale)
    frames: int
    deviation: float           # m: mean distance of the pelvis's ground projection from the path
    sliding: float             # m/s per body size: the thesis's metric, four paws, locomotion frames
    lowest: float              # m: the lowest any paw point or toe tip went (the ground is z = 0)
    pelvis: np.ndarray         # (F,) pelvis height per body size


def evaluated_points(rig, names, frames, tails=True) -> np.ndarray:
    """World positions (F, N, 3) of bones' tails (or heads), evaluated frame by frame."""
    scene = bpy.context.scene
    matrix_of = [rig.pose.bones[n] for n in names]
    out = np.empty((len(frames), len(names), 3))
    for i, frame in enumerate(frames):
        scene.frame_set(int(frame))
        world = np.array(rig.matrix_world)
        for k, bone in enumerate(matrix_of):
            p = np.array(bone.tail if tails else bone.head)
            out[i, k] = world[:3, :3] @ p + world[:3, 3]
    return out


def measure(rig, points: dict, motion, timeline, size: float) -> RigMeasure:
    """The baked rig measured with the quality suite's metrics. `motion` is the engine's motion
    of the bake (its times and root), `timeline` the authored one; the rig's pelvis and paws
    replace the MANN joints the metrics read."""
    start = rig.mann.frame_start
    frames = start + np.arange(motion.frames)
    hips = evaluated_points(rig, points["hips"], frames, tails=False).mean(axis=1)
    paws = evaluated_points(rig, points["paws"], frames)
    toes = evaluated_points(rig, points["toes"], frames) if points["toes"] else paws
    rest_height = np.array([np.array(rig.data.bones[n].tail_local)[2] for n in points["paws"]]) * rig.scale[0]
    positions = motion.positions.copy()
    positions[:, motion_metrics.HIPS] = hips
    # Paw heights as the dog's end sites would have them (from the paws' standing heights, per body
    # size), so the sliding metric's 2.5 cm means the same on every rig.
    dog_rest = source_rest()[0][motion_metrics.PAW_SITES, 2]
    positions[:, motion_metrics.PAW_SITES, :2] = paws[..., :2]
    positions[:, motion_metrics.PAW_SITES, 2] = (paws[..., 2] - rest_height) / size + dog_rest
    measured = replace(motion, positions=positions, root_position=motion.root_position * [1, 1, 0])
    deviation = motion_metrics.path_deviation(measured, timeline).mean
    sliding = motion_metrics.foot_sliding(measured).total / size
    lowest = float(min(paws[..., 2].min(), toes[..., 2].min()))
    return RigMeasure(size, motion.frames, deviation, sliding, lowest, hips[:, 2] / size)


def hold_share_low(measured: RigMeasure, motion, timeline, index: int, height: float = 0.25) -> float:
    """The share of the hold at control point `index` during which the pelvis (per body size) is
    lower than `height` (the quality suite's sit criterion: the hips below 0.25 m)."""
    point = timeline.schedule[index]
    inside = (motion.times >= point.arrival) & (motion.times <= point.departure)
    return float(np.mean(measured.pelvis[inside] < height))
