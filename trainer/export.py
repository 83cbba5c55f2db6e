"""Export a checkpoint to the add-on's ONNX model file, and prove it computes the same.

    python -m trainer export out/train/best.pt --out model.onnx --trained-on "..." --license "..."

The normalisation goes into the graph (x_mean/x_std/y_mean/y_std initializers),
so the file maps raw features to raw outputs. Before the file appears under its
name, the engine (its graph built from the file's weights) and onnxruntime on the
file's own graph run it on real dataset rows (or on inputs drawn from the
normalisation statistics) next to the torch model in eval mode; if any raw
output differs by more than the tolerance, nothing is written.
"""
from __future__ import annotations

import math
import os

import numpy as np
import torch

from blender_addon.core.engine import load_engine
from blender_addon.core.errors import ModelError
from blender_addon.core.features import INPUT_DIM
from blender_addon.core.mann_model import standard_metadata, write_mann_onnx
from .config import ExportError
from .model import to_mann_weights
from .dataset import Dataset
from .train import load_checkpoint, model_from_checkpoint

TOLERANCE = 1e-4  # max abs difference of raw outputs (DESIGN.md: torch and ONNX agree to 1e-4)


def check_inputs(model, dataset: str | os.PathLike | None, samples: int, seed: int) -> np.ndarray:
    """(samples, 516) raw inputs: random dataset rows, else Gaussian draws around the training statistics."""
    rng = np.random.default_rng(seed)
    if dataset is not None:
        X = Dataset.load(dataset).X
        return X[rng.choice(len(X), min(samples, len(X)), replace=False)]
    mean, std = model.x_mean.numpy(), model.x_std.numpy()
    return (mean + std * rng.standard_normal((samples, INPUT_DIM))).astype(np.float32)


def _run_own_graph(path: str, x: np.ndarray) -> np.ndarray:
    """The model file's own graph in onnxruntime (the engine never runs it)."""
    import onnxruntime
    try:
        session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
        return session.run(["y"], {"x": x})[0]
    except Exception as exc:  # onnxruntime raises its own exception types
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ExportError(f"onnxruntime cannot run the exported file's own graph ({reason[:160]}).") from None


def export(checkpoint: str | os.PathLike, out_path: str | os.PathLike, trained_on: str, license: str,
           dataset: str | os.PathLike | None = None, samples: int = 2048, tolerance: float = TOLERANCE,
           seed: int = 0) -> dict:
    """Write the checkpoint's model to `out_path` if onnxruntime reproduces torch; returns the check's figures."""
    if not trained_on.strip() or not license.strip():
        raise ExportError("A shipped model must say what it was trained on and under which license; "
                          "give both texts.")
    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(ckpt, os.path.basename(os.fspath(checkpoint))).eval()
    weights = to_mann_weights(model)
    metadata = standard_metadata(weights.experts, weights.hidden, trained_on=trained_on, license=license,
                                 stand_in=False, gating_indices=weights.gating_indices)
    val_loss = ckpt.get("val_loss", math.nan)
    metadata.update({"mann.epochs": str(ckpt["epoch"]),
                     "mann.validation_loss": "nan" if val_loss is None or math.isnan(val_loss) else f"{val_loss:.6g}",
                     "mann.train_samples": str(ckpt.get("split", {}).get("train_rows", ""))})

    out = os.fspath(out_path)
    try:
        os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    except OSError as exc:
        raise ExportError(f"Cannot create the folder for '{out}' ({exc.strerror}).") from None
    temp = os.path.join(os.path.dirname(out) or ".", f".{os.path.basename(out)}.{os.getpid()}.checking.onnx")
    x = check_inputs(model, dataset, samples, seed)
    try:
        write_mann_onnx(temp, weights, metadata)
        # Both what the add-on runs (its graph built from the file's weights) and the file's own
        # graph, which other ONNX tools run.
        engine = load_engine(temp, threads=1, backend="onnxruntime")
        outputs = [engine.run(x), _run_own_graph(temp, x)]
        del engine  # release the file before renaming it (Windows)
        with torch.no_grad():
            expected = model.forward_raw(torch.from_numpy(x)).numpy()
        diff = max(float(np.abs(y.astype(np.float64) - expected).max()) for y in outputs) if len(x) else 0.0
        if not math.isfinite(diff) or diff > tolerance:
            raise ExportError(f"The exported model differs from the checkpoint by up to {diff:.3g} on "
                              f"{len(x)} samples (tolerance {tolerance:g}), so '{out}' was not written.")
        os.replace(temp, out)
    except ModelError as exc:  # the engine refused the file we just wrote
        raise ExportError(f"The exported model does not load ({exc}), so '{out}' was not written.") from None
    finally:
        if os.path.exists(temp):
            os.remove(temp)
    return {"path": out, "max_abs_diff": diff, "samples": len(x), "tolerance": tolerance,
            "experts": weights.experts, "hidden": weights.hidden, "epochs": ckpt["epoch"],
            "validation_loss": val_loss, "checked_on": "dataset rows" if dataset is not None else "random inputs"}


def export_command(checkpoint: str | os.PathLike, out: str | os.PathLike, trained_on: str, license: str,
                   dataset: str | os.PathLike | None = None, samples: int = 2048) -> dict:
    """`python -m trainer export CHECKPOINT --out M.onnx --trained-on TEXT --license TEXT [--dataset D.npz]`."""
    return export(checkpoint, out, trained_on, license, dataset=dataset, samples=samples)
