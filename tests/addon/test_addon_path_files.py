"""Import Path on files that break JSON readers, with a byte order mark, or outside the time-interval range."""
from __future__ import annotations

import json

import pytest

bpy = pytest.importorskip("bpy")

from addon_helpers import operator_error, scene_state  # noqa: E402
from blender_addon.core.timeline import TIME_INTERVAL_MAX, TIME_INTERVAL_MIN  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")

POINTS = [{"position": [0.0, 0.0, 0.0]}, {"position": [0.0, -1.5, 0.0], "styles": {"sit": 1.0}, "motion_time": 0.5},
          {"position": [1.0, -3.0, 0.0]}]


def path_document(**overrides) -> dict:
    return {"version": 1, "cyclic": False, "time_interval": 1.0, "control_points": POINTS, **overrides}


def wolf_with_two_points():
    """A wolf made through the operators, with two points of its own (what a refused import must keep)."""
    assert bpy.ops.mann.add_wolf() == {"FINISHED"}
    wolf = bpy.context.active_object
    for location in ((0.0, 0.0, 0.0), (0.0, -2.0, 0.0)):
        assert bpy.ops.mann.add_control_point(location=location) == {"FINISHED"}
    return wolf


def path_points(wolf) -> list:
    return [obj for obj in wolf.mann.path.objects if obj.type == "EMPTY"]


HOSTILE_FILES = {
    "integer of 400 digits": b'{"version": 1, "control_points": [{"position": [' + b"9" * 400 + b', 0, 0]}, '
                             b'{"position": [1, 0, 0]}]}',
    "100,000 nested brackets": b"[" * 100_000 + b"]" * 100_000,
    "time interval below the property's minimum": json.dumps(path_document(time_interval=0.001)).encode(),
    "time interval above the maximum": json.dumps(path_document(time_interval=1e6)).encode(),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_FILES))
def test_a_hostile_path_file_is_one_sentence_and_changes_nothing(tmp_path, case):
    wolf = wolf_with_two_points()
    target = tmp_path / "path.json"
    target.write_bytes(HOSTILE_FILES[case])
    before = scene_state()
    message = operator_error(bpy.ops.mann.import_path, filepath=str(target))
    if "time interval" in case:
        assert f"between {TIME_INTERVAL_MIN:g} and {TIME_INTERVAL_MAX:g} seconds" in message
    assert scene_state() == before
    assert len(path_points(wolf)) == 2


def test_a_path_file_with_a_byte_order_mark_imports(tmp_path):
    wolf = wolf_with_two_points()
    target = tmp_path / "notepad.json"
    target.write_bytes(b"\xef\xbb\xbf" + json.dumps(path_document(time_interval=0.75)).encode("utf-8"))
    assert bpy.ops.mann.import_path(filepath=str(target)) == {"FINISHED"}
    points = path_points(wolf)
    assert sorted(tuple(round(v, 6) for v in p.location) for p in points) == sorted(
        tuple(p["position"]) for p in POINTS)
    assert wolf.mann.time_interval == pytest.approx(0.75)


def test_the_time_interval_range_ends_import_unchanged(tmp_path):
    wolf = wolf_with_two_points()
    for interval in (TIME_INTERVAL_MIN, TIME_INTERVAL_MAX):
        target = tmp_path / f"interval_{interval:g}.json"
        target.write_text(json.dumps(path_document(time_interval=interval)))
        assert bpy.ops.mann.import_path(filepath=str(target)) == {"FINISHED"}
        assert wolf.mann.time_interval == pytest.approx(interval)
