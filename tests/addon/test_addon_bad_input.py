"""Bad input never reaches the user as a traceback: the operator is cancelled with one sentence
in an ERROR report, and the scene is left as it was.

Two views of each failure: through bpy.ops (what a script sees: Blender raises RuntimeError
"Error: <the report>" for an operator that reported an ERROR) and through the operator's own
execute() with a stand-in `self` (what the UI sees: the return value and every report)."""
from __future__ import annotations

import math

import pytest

bpy = pytest.importorskip("bpy")

from addon_helpers import PATH, add_wolf, assert_one_sentence, call_directly, operator_error, scene_state  # noqa: E402
from blender_addon import operators  # noqa: E402
from blender_addon.scene import control_points  # noqa: E402
from blender_addon.core import model_files  # noqa: E402
from blender_addon.core.mann_model import random_mann_weights, standard_metadata, write_mann_onnx  # noqa: E402
from blender_addon.preferences import preferences  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")


def assert_bake_refused(*words) -> str:
    """mann.bake fails with one sentence (mentioning `words`) and changes nothing."""
    before = scene_state()
    message = operator_error(bpy.ops.mann.bake)
    assert scene_state() == before, "a failed bake changed the scene"
    result, reports, _ = call_directly(operators.MANN_OT_bake)
    assert result == {"CANCELLED"}
    errors = [m for kinds, m in reports if "ERROR" in kinds]
    assert errors == [message], reports
    assert scene_state() == before
    for word in words:
        assert word.lower() in message.lower(), message
    return message


def test_no_wolf_at_all():
    assert_bake_refused("wolf")
    for op in (bpy.ops.mann.add_control_point, bpy.ops.mann.clear_bake, bpy.ops.mann.export_path,
               bpy.ops.mann.import_path, bpy.ops.mann.snap_to_ground, bpy.ops.mann.point_action):
        message = operator_error(op)
        assert "wolf" in message.lower() or "control point" in message.lower(), message
    assert len(bpy.data.objects) == 0


def test_active_object_is_not_a_wolf():
    add_wolf()
    bpy.ops.mesh.primitive_cube_add()
    assert_bake_refused("wolf")
    result, reports, _ = call_directly(operators.MANN_OT_add_control_point)
    assert result == {"CANCELLED"} and [k for k, _ in reports] == [{"ERROR"}]


def test_no_active_object():
    add_wolf()
    bpy.context.view_layer.objects.active = None
    assert_bake_refused("wolf")


@pytest.mark.parametrize("count", [0, 1])
def test_too_few_points(count):
    add_wolf(points=PATH[:count])
    assert_bake_refused("2 control points", f"has {count}")


def test_a_point_with_a_nan_location():
    wolf = add_wolf()
    point = control_points(wolf)[2]
    point.location = (math.nan, 0.0, 0.0)
    assert_bake_refused(point.name, "finite")


def test_adding_a_point_at_a_nan_location():
    wolf = add_wolf(points=PATH[:2])
    before = scene_state()
    message = operator_error(bpy.ops.mann.add_control_point, location=(0.0, math.inf, math.nan))
    assert "finite" in message
    assert scene_state() == before and len(control_points(wolf)) == 2


def test_a_missing_model_file(tmp_path):
    add_wolf()
    preferences(bpy.context).model_path = str(tmp_path / "no_such_model.onnx")
    assert_bake_refused("no_such_model.onnx", "does not exist")


def test_a_model_file_that_is_not_onnx(tmp_path):
    add_wolf()
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a model" * 10)
    preferences(bpy.context).model_path = str(junk)
    assert_bake_refused("junk.onnx")


@pytest.mark.parametrize("engine", ["AUTO", "NUMPY"])
def test_a_model_with_the_wrong_layout(tmp_path, engine):
    """A model trained for 6 styles: the engine names the difference."""
    add_wolf()
    metadata = standard_metadata(4, 64, trained_on="a test", license="none", stand_in=True)
    metadata["mann.styles"] = "idle,move,jump,sit,stand,lie"
    path = tmp_path / "six_styles.onnx"
    write_mann_onnx(path, random_mann_weights(0, experts=4, hidden=64, **model_files._stand_in_statistics()),
                    metadata)
    prefs = preferences(bpy.context)
    prefs.model_path, prefs.engine = str(path), engine
    assert_bake_refused("six_styles.onnx", "styles")


def test_an_armature_missing_bones():
    wolf = add_wolf()
    bpy.ops.object.mode_set(mode="EDIT")
    wolf.data.edit_bones.remove(wolf.data.edit_bones["Tail1"])
    bpy.ops.object.mode_set(mode="OBJECT")
    assert_bake_refused("Tail1", "no bone")


def test_an_armature_that_is_not_a_wolf():
    data = bpy.data.armatures.new("Other")
    obj = bpy.data.objects.new("Other", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    assert_bake_refused("Other", "not a MANN character")


def test_the_report_sentences_read_well():
    """Spot checks of the sentence checker itself, so it can fail."""
    assert_one_sentence("Armature 'Wolf' is missing 1 MANN bone(s), e.g. 'Tail1'; add a new wolf instead.")
    for bad in ("lower case start.", "No full stop", "Two sentences. Here.", "Line\nbreak.",
                "Traceback (most recent call last): x."):
        with pytest.raises(AssertionError):
            assert_one_sentence(bad)
