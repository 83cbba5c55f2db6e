"""Fixtures for the add-on suite. It runs inside real Blender: the bpy module from PyPI
(`python tests/run_in_blender.py`) or a Blender binary (`blender -b --python tests/run_in_blender.py`).
Collected by a Python without bpy, every test module here is skipped (each starts with
`pytest.importorskip("bpy")`).

Each test starts from an empty factory scene with the add-on freshly enabled and a small, fast
STAND-IN model (random weights, 4 experts, 64 hidden) set as the add-on's model file in its
preferences.
"""
from __future__ import annotations

import os
import tempfile

# Before bpy is imported anywhere: keep Blender away from the user's ~/.config.
if not os.environ.get("BLENDER_USER_RESOURCES"):
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="mann-blender-user-")

import pytest

try:
    import bpy
except ImportError:  # plain pytest without Blender: the test modules skip themselves
    bpy = None


def factory_reset():
    from addon_helpers import factory_reset  # imports bpy: only once a test that needs it runs
    factory_reset()


@pytest.fixture(scope="session")
def small_model(tmp_path_factory):
    """A small STAND-IN model file: random weights around the standing pose (4 experts, 64 hidden)."""
    from blender_addon.core import model_files
    from blender_addon.core.mann_model import write_stand_in_model
    path = tmp_path_factory.mktemp("models") / "stand_in_e4_h64.onnx"
    write_stand_in_model(path, seed=3, experts=4, hidden=64, **model_files._stand_in_statistics())
    return path


@pytest.fixture
def empty_blender():
    """An empty factory scene without the add-on (for the register/unregister tests)."""
    factory_reset()
    yield bpy.context.scene
    factory_reset()


@pytest.fixture
def addon(small_model):
    """An empty factory scene with the add-on enabled and the small stand-in as its model."""
    from addon_helpers import enable_addon
    factory_reset()
    enable_addon()
    from blender_addon.preferences import preferences
    preferences(bpy.context).model_path = str(small_model)
    yield bpy.context.scene
    factory_reset()
