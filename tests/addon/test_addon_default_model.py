"""The add-on's own model choice, without a model file set in the preferences."""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

import numpy as np  # noqa: E402

from addon_helpers import add_wolf, call_directly, current_engine, engine_motion, world_heads  # noqa: E402
from blender_addon import operators  # noqa: E402
from blender_addon.scene import path_spec, scene_fps  # noqa: E402

MM = 1e-3


def test_without_preferences_the_bake_uses_the_default_model(empty_blender):
    """Registered directly (no add-on preferences), the bake uses the bundled model or, until
    one is bundled, the thesis-size stand-in, and says so."""
    import blender_addon
    from blender_addon.core.model_files import BUNDLED_MODEL, STAND_IN_NOTICE, open_model, stand_in_model_path
    from blender_addon.preferences import preferences
    blender_addon.register()
    try:
        assert preferences(bpy.context) is None
        wolf = add_wolf(points=[(0.0, 0.0, 0.0), (0.0, -1.5, 0.0)])
        result, reports, _ = call_directly(operators.MANN_OT_bake)
        assert result == {"FINISHED"}
        engine, notice = current_engine()
        expected = BUNDLED_MODEL if BUNDLED_MODEL.exists() else stand_in_model_path()
        assert engine.path == str(expected)
        if not BUNDLED_MODEL.exists():
            assert engine.experts == 8 and notice == STAND_IN_NOTICE
            assert ({"WARNING"}, STAND_IN_NOTICE) in reports
        assert reports[-1][0] == {"INFO"}
        motion = engine_motion(wolf)
        reference = open_model(None)[0]
        from blender_addon.core.rollout import synthesize
        # The wolf's own settings: Blender stores them as float32, and the 8-bit network's
        # rounding of its layer inputs turns a 1e-8 difference in the control into 1e-4 m.
        direct = synthesize(reference, [path_spec(wolf).timeline()], fps=scene_fps(bpy.context.scene),
                            control=wolf.mann.control, correction=wolf.mann.correction)[0]
        np.testing.assert_allclose(motion.positions, direct.positions, atol=1e-6)
        scene = bpy.context.scene
        for i in (0, motion.frames // 2, motion.frames - 1):
            scene.frame_set(scene.frame_start + i)
            assert np.abs(world_heads(wolf) - motion.positions[i]).max() < MM
    finally:
        blender_addon.unregister()
