"""What survives a save and reload of the .blend, and path.json export/import."""
from __future__ import annotations

import json

import pytest

bpy = pytest.importorskip("bpy")

import numpy as np  # noqa: E402

from addon_helpers import (PATH, add_wolf, baked_curves, enable_addon, key_frames, operator_error, scene_state,  # noqa: E402
                           set_style, world_heads)
from blender_addon.scene import control_points, path_spec  # noqa: E402
from blender_addon.core.features import STYLE_INDEX  # noqa: E402
from blender_addon.core.io import read_path  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")


def authored_wolf():
    wolf = add_wolf()
    points = control_points(wolf)
    set_style(points[1], sit=1.0)
    points[1].mann_point.motion_time = 1.5
    set_style(points[2], move=0.5, sneak=0.5)
    settings = wolf.mann
    settings.cyclic, settings.time_interval, settings.frame_start = False, 1.25, 5
    settings.control, settings.correction = 0.4, 0.7
    return wolf


def test_properties_and_the_baked_action_survive_save_and_reload(tmp_path):
    wolf = authored_wolf()
    assert bpy.ops.mann.point_action(action="DOWN", index=2) == {"FINISHED"}  # an order that is not creation order
    assert bpy.ops.mann.bake() == {"FINISHED"}
    scene = bpy.context.scene
    probe = scene.frame_start + 17
    scene.frame_set(probe)
    heads = world_heads(wolf)
    names = [p.name for p in control_points(wolf)]
    before = scene_state()
    curves_before = {k: key_frames(fc).tolist() for k, fc in baked_curves(wolf).items()}

    path = str(tmp_path / "wolf.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)  # really drop everything in between
    enable_addon()
    assert len(bpy.data.objects) == 0
    bpy.ops.wm.open_mainfile(filepath=path)

    wolf = bpy.data.objects["Wolf"]
    assert scene_state() == before
    settings = wolf.mann
    assert (settings.cyclic, settings.frame_start) == (False, 5)
    assert (settings.time_interval, settings.control, settings.correction) == pytest.approx((1.25, 0.4, 0.7))
    assert settings.path is not None and [p.name for p in control_points(wolf)] == names
    assert settings.baked_action == wolf.animation_data.action
    held = bpy.data.objects[names[1]].mann_point
    assert held.motion_time == pytest.approx(1.5) and held.styles[STYLE_INDEX["sit"]] == pytest.approx(1.0)
    assert {k: key_frames(fc).tolist() for k, fc in baked_curves(wolf).items()} == curves_before
    bpy.context.scene.frame_set(probe)
    np.testing.assert_allclose(world_heads(wolf), heads, atol=1e-6)

    # A reloaded wolf bakes again, replacing its action.
    bpy.context.view_layer.objects.active = wolf
    assert bpy.ops.mann.bake() == {"FINISHED"}
    assert len(bpy.data.actions) == 1


def test_path_json_round_trip(tmp_path):
    wolf = authored_wolf()
    wolf.mann.cyclic = True
    exported = tmp_path / "path.json"
    assert bpy.ops.mann.export_path(filepath=str(exported)) == {"FINISHED"}

    data = json.loads(exported.read_text())
    assert data["version"] == 1 and data["cyclic"] is True and data["time_interval"] == pytest.approx(1.25)
    assert len(data["control_points"]) == 4
    assert data["control_points"][1]["styles"] == {"sit": 1.0}
    assert data["control_points"][1]["motion_time"] == pytest.approx(1.5)
    original = path_spec(wolf)
    spec = read_path(exported)
    np.testing.assert_allclose(spec.positions, original.positions, atol=1e-6)

    # Into a second wolf that had other points: they are replaced.
    other = add_wolf(points=[(9.0, 9.0, 0.0)] * 2, cursor=(9.0, 9.0, 0.0))
    assert bpy.ops.mann.import_path(filepath=str(exported)) == {"FINISHED"}
    imported = path_spec(other)
    np.testing.assert_allclose(imported.positions, original.positions, atol=1e-6)
    np.testing.assert_allclose(imported.styles, original.styles, atol=1e-6)
    np.testing.assert_allclose(imported.motion_times, original.motion_times, atol=1e-6)
    assert (imported.cyclic, imported.time_interval) == (True, pytest.approx(1.25))
    assert len(control_points(other)) == 4

    again = tmp_path / "again.json"
    assert bpy.ops.mann.export_path(filepath=str(again)) == {"FINISHED"}
    first, second = json.loads(exported.read_text()), json.loads(again.read_text())
    for point in first["control_points"] + second["control_points"]:
        point.pop("name", None)  # the empties' names differ between the wolves
    assert first == second


def test_the_example_path_imports_and_bakes():
    from pathlib import Path
    example = Path(__file__).resolve().parents[2] / "examples" / "demo_path.json"
    if not example.exists():
        pytest.skip("no examples/demo_path.json")
    wolf = add_wolf(points=[])
    assert bpy.ops.mann.import_path(filepath=str(example)) == {"FINISHED"}
    assert len(control_points(wolf)) == len(read_path(example).positions)
    assert bpy.ops.mann.bake() == {"FINISHED"}


def test_a_bad_path_file_changes_nothing(tmp_path):
    wolf = add_wolf()
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1, "control_points": [{"position": [0, 0]}]}')
    before = scene_state()
    operator_error(bpy.ops.mann.import_path, filepath=str(bad))
    bad.write_text("{not json")
    operator_error(bpy.ops.mann.import_path, filepath=str(bad))
    operator_error(bpy.ops.mann.import_path, filepath=str(tmp_path / "missing.json"))
    assert scene_state() == before
    assert len(control_points(wolf)) == 4


def test_exporting_to_an_unwritable_place_is_one_sentence(tmp_path):
    add_wolf()
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    operator_error(bpy.ops.mann.export_path, filepath=str(blocker / "path.json"))


def test_path_json_round_trips_any_authored_values(tmp_path):
    """Random positions, style mixes, holds and settings survive export and import."""
    from hypothesis import HealthCheck, given, settings, strategies as st

    wolf = add_wolf(points=PATH[:2])
    target = add_wolf(points=PATH[:2], cursor=(9.0, 0.0, 0.0))
    # float32 like Blender's properties; no subnormals (Blender's process flushes them to zero).
    def floats(low, high):
        return st.floats(low, high, width=32, allow_subnormal=False)
    coordinate = floats(-50.0, 50.0)
    point = st.tuples(st.tuples(coordinate, coordinate, coordinate),
                      st.lists(floats(0.0, 1.0), min_size=9, max_size=9), floats(0.0, 20.0))

    @settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(points=st.lists(point, min_size=2, max_size=6), cyclic=st.booleans(),
           interval=floats(0.125, 5.0))
    def round_trip(points, cyclic, interval):
        bpy.context.view_layer.objects.active = wolf
        for old in control_points(wolf):
            bpy.data.objects.remove(old)
        for location, styles, hold in points:
            assert bpy.ops.mann.add_control_point(location=location) == {"FINISHED"}
            added = control_points(wolf)[-1]
            added.mann_point.styles, added.mann_point.motion_time = styles, hold
        wolf.mann.cyclic, wolf.mann.time_interval = cyclic, interval
        exported = tmp_path / "random.json"
        assert bpy.ops.mann.export_path(filepath=str(exported)) == {"FINISHED"}
        bpy.context.view_layer.objects.active = target
        assert bpy.ops.mann.import_path(filepath=str(exported)) == {"FINISHED"}
        bpy.context.view_layer.update()
        a, b = path_spec(wolf), path_spec(target)
        np.testing.assert_allclose(b.positions, a.positions, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(b.styles, a.styles)
        np.testing.assert_array_equal(b.motion_times, a.motion_times)
        assert (b.cyclic, b.time_interval) == (a.cyclic, a.time_interval)

    round_trip()
