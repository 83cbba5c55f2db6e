"""The add-on as Blender 4.2+ installs it: the extension `mann_authoring` in an extension
repository, imported as `bl_ext.<repo>.mann_authoring` (relative imports, __package__ preferences)."""
from __future__ import annotations

import os

import pytest

bpy = pytest.importorskip("bpy")

from pathlib import Path  # noqa: E402

from addon_helpers import PATH  # noqa: E402

ADDON_DIR = Path(__file__).resolve().parents[2] / "blender_addon"
REPO_MODULE = "mann_test_repo"
EXTENSION = f"bl_ext.{REPO_MODULE}.mann_authoring"


def _raise(exc):
    raise exc


def test_enabled_as_an_extension_it_bakes(empty_blender, tmp_path, small_model):
    import addon_utils
    directory = tmp_path / "extensions"
    directory.mkdir()
    os.symlink(ADDON_DIR, directory / "mann_authoring", target_is_directory=True)
    repos = bpy.context.preferences.extensions.repos
    repo = repos.new(name="MANN test", module=REPO_MODULE, custom_directory=str(directory), source="USER")
    try:
        addon_utils.enable(EXTENSION, default_set=True, handle_error=_raise)
        try:
            assert EXTENSION in bpy.context.preferences.addons
            prefs = bpy.context.preferences.addons[EXTENSION].preferences
            assert prefs is not None and hasattr(prefs, "model_path")
            prefs.model_path = str(small_model)
            bpy.ops.mann.add_wolf()
            wolf = bpy.context.active_object
            for location in PATH:
                bpy.ops.mann.add_control_point(location=location)
            assert bpy.ops.mann.bake() == {"FINISHED"}
            assert wolf.animation_data.action is not None
        finally:
            addon_utils.disable(EXTENSION, default_set=True, handle_error=_raise)
        assert not hasattr(bpy.types.Object, "mann")
    finally:
        repos.remove(repo)
