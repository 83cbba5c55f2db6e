"""Shared fixtures. Model files are written once per test session."""
from __future__ import annotations

import numpy as np
import pytest

from blender_addon.core.features import INPUT_DIM, OUTPUT_DIM
from blender_addon.core.mann_model import write_stand_in_model


def random_statistics(seed: int) -> dict[str, np.ndarray]:
    """Non-trivial normalisation statistics, so tests exercise the in-graph (de)normalisation."""
    rng = np.random.default_rng(seed)
    return {"x_mean": rng.normal(0, 1, INPUT_DIM), "x_std": rng.uniform(0.5, 2, INPUT_DIM),
            "y_mean": rng.normal(0, 1, OUTPUT_DIM), "y_std": rng.uniform(0.5, 2, OUTPUT_DIM)}


@pytest.fixture(scope="session")
def stand_in_model(tmp_path_factory):
    """A small STAND-IN model file (random weights: 4 experts, 64 hidden, random statistics)."""
    path = tmp_path_factory.mktemp("models") / "stand_in_small.onnx"
    write_stand_in_model(path, seed=1, experts=4, hidden=64, **random_statistics(1))
    return path


@pytest.fixture(scope="session")
def thesis_size_stand_in_model(tmp_path_factory):
    """A STAND-IN model file of the thesis's size (8 experts, 512 hidden; random weights)."""
    path = tmp_path_factory.mktemp("models") / "stand_in_thesis_size.onnx"
    write_stand_in_model(path, seed=0, experts=8, hidden=512, **random_statistics(0))
    return path
