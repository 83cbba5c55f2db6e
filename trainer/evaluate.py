"""One-step error of a model file next to a no-learning baseline, and its footfalls in rollouts
from the data's own trajectory (no torch needed).

NMSE = mean over frames and the 367 outputs of ((prediction - Y) / s)^2, where s
is the per-column population std of Y over the *evaluated* frames, floored at a
tenth of the pooled std of the columns of its quantity (`output_scale`). That
scale depends only on the data, not on the model, so any two models (and the
baseline) are scored on the same clips by the same yardstick; about 1.0 is what
always predicting the clips' mean output would score. Per-style figures use the
same s, computed over all evaluated frames.

The baseline carries the input forward: the input's bone features as the next
pose, the input's trajectory samples 6..11 as the future samples, the root
sample's velocity (no turn) as the root motion, and the input's contact state
(a paw site below 2.5 cm and slower than 1 m/s) as the contacts.
"""
from __future__ import annotations

import os

import numpy as np

from blender_addon.core.engine import load_engine
from blender_addon.core.features import (BONE_WIDTH, FPS, INPUT, INPUT_DIM, NUM_BONES, NUM_STYLES, OUTPUT,
                                         OUTPUT_DIM, STYLE_NAMES, carry_forward_matrix, contact_carry_matrix,
                                         input_contacts, output_quantities)
from .config import MIN_STD
from .dataset import DatasetError, rollout_starts
from .footfalls import PAW_BONES, PAW_INPUT_COLUMNS, arrival_motion, ground_step, pose_step, stance_targets
from .motion_metrics import PLANTED_HEIGHT, PLANTED_SPEED, json_numbers, planted_by_speed

FLOOR_SHARE = 0.1  # of the pooled std of an output's quantity: no column weighs over 100x its kind


def baseline_prediction(X: np.ndarray) -> np.ndarray:
    """The carry-forward prediction (N, 367) for raw inputs X (N, 516)."""
    X = np.asarray(X, np.float32)
    return X @ carry_forward_matrix() + input_contacts(X) @ contact_carry_matrix()


def output_scale(Y: np.ndarray) -> np.ndarray:
    """(367,) the yardstick: each output's std over the evaluated frames, but at least
    FLOOR_SHARE of the pooled (root mean square) std of the outputs of its quantity
    (features.output_quantities). Without the floor a column nearly constant on the evaluated
    clips (a tail's forward y varies by 0.0008 on the real validation clips: 0.05 degrees)
    outweighs all the rest by its own tiny spread. Flat quantities (std below MIN_STD) count 1."""
    std = np.asarray(Y, np.float64).std(axis=0)
    quantity = output_quantities()
    pooled = np.zeros_like(std)
    for name in np.unique(quantity):
        columns = quantity == name
        pooled[columns] = np.sqrt(np.mean(np.square(std[columns])))
    scale = np.maximum(std, FLOOR_SHARE * pooled)
    return np.where(scale < MIN_STD, 1.0, scale)


def _scores(err_model: np.ndarray, err_base: np.ndarray) -> dict:
    model, base = float(err_model.mean()), float(err_base.mean())
    return {"model_nmse": model, "baseline_nmse": base, "frames": int(len(err_model)),
            "ratio": model / base if base > 0 else None}


def evaluate(model_path: str | os.PathLike, X: np.ndarray, Y: np.ndarray, styles: np.ndarray,
             batch_size: int = 4096, threads: int = 1, backend: str = "auto") -> dict:
    """Scores of the model and of the baseline, overall, per style (argmax) and per output part."""
    X, Y, styles = (np.asarray(a, np.float32) for a in (X, Y, styles))
    for name, array, width in (("inputs", X, INPUT_DIM), ("outputs", Y, OUTPUT_DIM), ("styles", styles, NUM_STYLES)):
        if array.ndim != 2 or array.shape[1] != width:
            raise DatasetError(f"The evaluation {name} have shape {array.shape}, but the layout needs (N, {width}).")
        if len(array) != len(X):
            raise DatasetError(f"The evaluation data has {len(X)} input rows but {len(array)} rows of {name}.")
    if len(X) == 0:
        raise DatasetError("There are no frames to evaluate.")
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise DatasetError("The evaluation data has NaN or infinite values.")

    engine = load_engine(model_path, threads=threads, backend=backend)
    predicted = np.concatenate([engine.run(X[i:i + batch_size]) for i in range(0, len(X), batch_size)])
    scale = output_scale(Y)

    def squared(pred):  # (N, 367) normalised squared errors
        return np.square((pred.astype(np.float64) - Y) / scale)
    sq_model, sq_base = squared(predicted), squared(baseline_prediction(X))
    row_model, row_base = sq_model.mean(axis=1), sq_base.mean(axis=1)
    style = styles.argmax(axis=1)
    report = {"model": os.path.basename(os.fspath(model_path)),
              "normalisation": (f"per-output std of Y over the evaluated frames, at least {FLOOR_SHARE} of "
                                "the pooled std of the outputs of its quantity"),
              "overall": _scores(row_model, row_base),
              "per_style": {name: _scores(row_model[style == s], row_base[style == s])
                            for s, name in enumerate(STYLE_NAMES) if (style == s).any()},
              "per_output": {part: _scores(sq_model[:, cols].mean(axis=1), sq_base[:, cols].mean(axis=1))
                             for part, cols in (("trajectory", OUTPUT.traj), ("bones", OUTPUT.bones),
                                                ("root", OUTPUT.root), ("contacts", OUTPUT.contacts))}}
    return report


def rollout_footfalls(run, X: np.ndarray, Y: np.ndarray, continues: np.ndarray, steps: int,
                      every: int | None = None, feedback: str = "pose_step") -> dict:
    """How often the paws of a model (`run`: raw inputs (N, 516) to raw outputs, as an engine's
    `run`) stand in rollouts of `steps` frames from the data's own inputs, one starting every
    `every` frames (by default half a rollout, so that the scored halves tile the clips): as in
    rollout training, each step's input is the data's trajectory with the pose the model output a
    step before, and the root moves by the root motion it output. `feedback` (config.ROLLOUT_FEEDBACK)
    says which pose: "pose_step" as the run-time loop moves the bones (footfalls.pose_step),
    "prediction" the model's as it is. A paw stands as the quality report counts it (slower than
    PLANTED_SPEED over the ground, from the input's pose to the next, lower than PLANTED_HEIGHT),
    scored over each rollout's second half and binned by the data's root speed
    (motion_metrics.SPEED_BINS), next to the data's standing paws of the same rows. Without the
    run time's authored trajectory and path correction, it shows whether the network keeps its
    footfalls once its own poses feed back."""
    X, Y = np.asarray(X, np.float32), np.asarray(Y, np.float32)
    starts = rollout_starts(np.asarray(continues, bool), steps)[::every or max(steps // 2, 1)]
    if steps < 2 or len(starts) == 0:
        raise DatasetError(f"The clips have no {steps} consecutive frames for rollouts of {steps} frames "
                           "(at least 2).")
    data_standing = stance_targets(Y)[0] > 0
    motion = arrival_motion(Y, continues)[0][starts]  # the data's, into the first step's frame
    x, kept = X[starts], []
    for step in range(steps):
        rows = starts + step
        if step:
            x = X[rows].copy()
            x[:, INPUT.bones] = shown.reshape(len(x), -1)
            motion = y[:, OUTPUT.root]
        angle = motion[:, 1:2] / FPS
        cos, sin = np.cos(angle), np.sin(angle)
        y = run(x)
        # The pose the next step shows (and reads).
        shown = y[:, OUTPUT.bones].reshape(len(y), NUM_BONES, BONE_WIDTH).copy()
        if feedback == "pose_step":
            last = x[:, INPUT.bones].reshape(len(x), NUM_BONES, BONE_WIDTH)[..., :3]
            shown[..., :3] = np.stack(pose_step(last, shown[..., :3], shown[..., 9:12], motion, cos, sin), -1)
        if step >= steps // 2:
            before = x[:, PAW_INPUT_COLUMNS[:, None] + np.arange(3)]
            after = shown[:, PAW_BONES, :3]
            dx, dz = ground_step(before, after, motion, cos, sin)
            kept.append(((np.hypot(dx, dz) * FPS < PLANTED_SPEED) & (after[..., 1] < PLANTED_HEIGHT), rows))
    planted = np.concatenate([p for p, _ in kept])
    rows = np.concatenate([r for _, r in kept])
    speed = np.hypot(Y[rows, OUTPUT.root.start], Y[rows, OUTPUT.root.start + 2])
    model, data = planted_by_speed(planted, speed), planted_by_speed(data_standing[rows], speed)
    return {"steps": steps, "feedback": feedback, "rollouts": len(starts),
            "speed_bins": [float(e) for e in model.edges[:-1]],
            "frames": model.counts.tolist(), "model": json_numbers(model.share), "data": json_numbers(data.share),
            "ratio": json_numbers(model.ratio(data))}
