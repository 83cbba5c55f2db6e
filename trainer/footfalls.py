"""The paws in the dataset's layout: where the data has them standing, how far a paw moves over
the ground from one frame's features to the next, and where the run-time pose step puts the bones.
Shared by the stance and slide losses and the rollout feedback (`train`) and the rollout footfalls
of `evaluate`. numpy only; `ground_step` and `pose_step` also take torch tensors.

A paw of the data stands as the quality report counts it planted (motion_metrics.PLANTED_SPEED,
PLANTED_HEIGHT): 1.2-1.5x the paws the 2.5 cm contact labels have down (they miss resting paws:
half the standing paw sites are above 2.2 cm).
"""
from __future__ import annotations

import numpy as np

from blender_addon.core.features import BONE_WIDTH, FPS, INPUT, OUTPUT
from blender_addon.core.rollout import POSE_STEP_KEEP
from blender_addon.core.skeleton import BONE_NAMES, CONTACT_SITES
from .motion_metrics import PLANTED_HEIGHT, PLANTED_SPEED

PAW_BONES = np.array([BONE_NAMES.index(s) for s in CONTACT_SITES])  # (4,) the paw sites' bone indices
_PAW_OFFSETS = BONE_WIDTH * PAW_BONES
PAW_OUTPUT_COLUMNS = OUTPUT.bones.start + _PAW_OFFSETS  # (4,) first output column of each paw site's features
PAW_INPUT_COLUMNS = INPUT.bones.start + _PAW_OFFSETS    # ... and of the input's


def stance_targets(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) float32 1 where a paw of the raw outputs Y stands (`PLANTED_SPEED`, `PLANTED_HEIGHT`),
    and (N, 4, 3) its position there (in the root frame, as the output has it)."""
    paws = Y[:, PAW_OUTPUT_COLUMNS[:, None] + np.arange(BONE_WIDTH)]  # (N, 4, 12): pos, fwd, up, vel
    standing = (np.hypot(paws[..., 9], paws[..., 11]) < PLANTED_SPEED) & (paws[..., 1] < PLANTED_HEIGHT)
    return standing.astype(np.float32), np.ascontiguousarray(paws[..., :3], dtype=np.float32)


def arrival_motion(Y: np.ndarray, continues: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 the root motion (dx m/s, dyaw rad/s, dz m/s) from each row's input frame's
    root to its output frame's root (the previous row's root output), and (N,) float32 1 where the
    previous row is that frame (`continues`), else 0 (the motion then 0)."""
    motion = np.zeros((len(Y), 3), np.float32)
    valid = np.zeros(len(Y), np.float32)
    valid[1:] = continues[:-1]
    motion[1:] = Y[:-1, OUTPUT.root] * valid[1:, None]
    return motion, valid


def ground_step(before, after, motion, cos, sin):
    """(dx, dz), each (N, 4): how far the paws move over the ground from `before` (N, 4, 3; an
    input's paw positions: the input frame, relative to the root before it) to `after` (an
    output's: the next frame, relative to the input frame's root), carried into one frame by the
    root motion between those roots (`motion` (N, 3), dx m/s, dyaw rad/s, dz m/s); `cos` and `sin`
    of the turn over the frame (motion[:, 1:2] / FPS), computed by the caller with its own library."""
    dx = after[..., 0] * cos + after[..., 2] * sin + motion[:, 0:1] / FPS - before[..., 0]
    dz = after[..., 2] * cos - after[..., 0] * sin + motion[:, 2:3] / FPS - before[..., 2]
    return dx, dz


def pose_step(shown, predicted, velocity, motion, cos, sin):
    """(x, y, z), each (N, B): the bones' next positions as the run-time loop's pose step puts them
    (core.rollout's `_Smoothing`): POSE_STEP_KEEP x (the last positions `shown` (N, B, 3; the input
    frame, relative to the root before it) moved into the input frame's root by `motion` (N, 3), as
    for `ground_step`, plus the predicted `velocity` (N, B, 3) over a frame) + the rest x the
    `predicted` positions (N, B, 3; relative to the input frame's root)."""
    x = shown[..., 0] - motion[:, 0:1] / FPS
    z = shown[..., 2] - motion[:, 2:3] / FPS
    moved = (x * cos - z * sin, shown[..., 1], x * sin + z * cos)
    return tuple(POSE_STEP_KEEP * (m + velocity[..., i] / FPS) + (1.0 - POSE_STEP_KEEP) * predicted[..., i]
                 for i, m in enumerate(moved))
