"""One-step error of a model file next to a no-learning baseline (no torch needed).

NMSE = mean over frames and the 367 outputs of ((prediction - Y) / s)^2, where s
is the per-column population std of Y over the *evaluated* frames (flat columns:
1). That scale depends only on the data, not on the model, so any two models
(and the baseline) are scored on the same clips by the same yardstick; 1.0 is
what always predicting the clips' mean output would score. Per-style figures
use the same s, computed over all evaluated frames.

The baseline carries the input forward: the input's bone features as the next
pose, the input's trajectory samples 6..11 as the future samples, the root
sample's velocity (no turn) as the root motion, and the input's contact state
(a paw site below 2.5 cm and slower than 1 m/s) as the contacts.
"""
from __future__ import annotations

import os

import numpy as np

from blender_addon.core.engine import load_engine
from blender_addon.core.features import (INPUT_DIM, NUM_STYLES, OUTPUT, OUTPUT_DIM, STYLE_NAMES,
                                         carry_forward_matrix, contact_carry_matrix, input_contacts)
from .config import MIN_STD
from .dataset import DatasetError



def baseline_prediction(X: np.ndarray) -> np.ndarray:
    """The carry-forward prediction (N, 367) for raw inputs X (N, 516)."""
    X = np.asarray(X, np.float32)
    return X @ carry_forward_matrix() + input_contacts(X) @ contact_carry_matrix()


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
    std = Y.std(axis=0, dtype=np.float64)
    scale = np.where(std < MIN_STD, 1.0, std)

    def squared(pred):  # (N, 367) normalised squared errors
        return np.square((pred.astype(np.float64) - Y) / scale)
    sq_model, sq_base = squared(predicted), squared(baseline_prediction(X))
    row_model, row_base = sq_model.mean(axis=1), sq_base.mean(axis=1)
    style = styles.argmax(axis=1)
    report = {"model": os.path.basename(os.fspath(model_path)),
              "normalisation": "per-output std of Y over the evaluated frames",
              "overall": _scores(row_model, row_base),
              "per_style": {name: _scores(row_model[style == s], row_base[style == s])
                            for s, name in enumerate(STYLE_NAMES) if (style == s).any()},
              "per_output": {part: _scores(sq_model[:, cols].mean(axis=1), sq_base[:, cols].mean(axis=1))
                             for part, cols in (("trajectory", OUTPUT.traj), ("bones", OUTPUT.bones),
                                                ("root", OUTPUT.root), ("contacts", OUTPUT.contacts))}}
    return report
