"""path.json and poses.npz."""
import json

import numpy as np
import pytest

from blender_addon.core.errors import PathError
from blender_addon.core.io import parse_path, path_to_json, read_path, write_path
from blender_addon.core.timeline import TIME_INTERVAL_MAX, TIME_INTERVAL_MIN


def _doc(**overrides):
    doc = {"version": 1, "cyclic": False, "time_interval": 1.0,
           "control_points": [{"position": [0, 0, 0], "styles": {"move": 1.0}, "motion_time": 0.0},
                              {"position": [1, 2, 0], "styles": {"sit": 0.5, "move": 0.5}, "motion_time": 2.5}]}
    doc.update(overrides)
    return doc


def test_round_trip_through_a_file(tmp_path):
    spec = parse_path(_doc(cyclic=True, time_interval=0.8))
    target = tmp_path / "path.json"
    write_path(target, spec)
    again = read_path(target)
    assert again.cyclic and again.time_interval == 0.8
    assert np.array_equal(again.positions, spec.positions)
    assert np.array_equal(again.styles, spec.styles)
    assert np.array_equal(again.motion_times, [0.0, 2.5])
    assert path_to_json(again) == path_to_json(spec)


def test_missing_styles_are_zero():
    spec = parse_path(_doc())
    assert spec.styles[1].tolist() == [0, 0.5, 0, 0.5, 0, 0, 0, 0, 0]


@pytest.mark.parametrize("mutate, fragment", [
    (lambda d: d.update(version=2), "version 2"),
    (lambda d: d.update(control_points=d["control_points"][:1]), "at least 2 control points"),
    (lambda d: d["control_points"][0].update(position=[0, float("nan"), 0]), "finite number"),
    (lambda d: d["control_points"][0].update(position=[0, float("inf"), 0]), "finite number"),
    (lambda d: d["control_points"][0].update(position=[0, 0]), "three numbers"),
    (lambda d: d["control_points"][1]["styles"].update(run=1.0), "unknown style 'run'"),
    (lambda d: d["control_points"][1]["styles"].update(sit=1.5), "between 0 and 1"),
    (lambda d: d["control_points"][1].update(motion_time=-1), "negative motion_time"),
    (lambda d: d.update(time_interval=0), "between 0.05 and 3600 seconds"),
    (lambda d: d.update(time_interval=0.001), "between 0.05 and 3600 seconds, not 0.001"),
    (lambda d: d.update(time_interval=4000), "between 0.05 and 3600 seconds, not 4000"),
    (lambda d: d["control_points"][0].update(position=[10 ** 400, 0, 0]), "an integer of 401 digits"),
    (lambda d: d["control_points"][1].update(motion_time=-10 ** 400), "an integer of 401 digits"),
    (lambda d: d.update(time_interval=10 ** 400), "an integer of 401 digits"),
    (lambda d: d["control_points"][0].update(position=[[[0]], 0, 0]), "not a list"),
    (lambda d: d["control_points"][0].update(position=["x" * 5000, 0, 0]), "not a string"),
    (lambda d: d["control_points"][0].update(name=["Point"]), "'name' must be a string"),
    (lambda d: d.update(cyclic="yes"), "true or false"),
    (lambda d: d.pop("control_points"), "no 'control_points'"),
])
def test_bad_paths_give_one_sentence(mutate, fragment):
    doc = _doc()
    mutate(doc)
    with pytest.raises(PathError) as err:
        parse_path(doc)
    message = str(err.value)
    assert fragment in message and message.endswith(".") and "\n" not in message


def test_file_errors(tmp_path):
    with pytest.raises(PathError, match="does not exist"):
        read_path(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PathError, match="not valid JSON"):
        read_path(bad)
    bad.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PathError, match="cannot be read|not valid JSON"):
        read_path(bad)
    (tmp_path / "list.json").write_text(json.dumps([1, 2]))
    with pytest.raises(PathError, match="JSON object"):
        read_path(tmp_path / "list.json")


def test_the_time_interval_range_ends_are_allowed():
    for interval in (TIME_INTERVAL_MIN, TIME_INTERVAL_MAX):
        assert parse_path(_doc(time_interval=interval)).time_interval == interval


# What breaks Python's JSON reader or float conversion, written as bytes the way a hostile file would be.
HOSTILE_FILES = {
    "integer of 400 digits": b'{"version": 1, "control_points": [{"position": [' + b"9" * 400 + b', 0, 0]}, '
                             b'{"position": [1, 0, 0]}]}',
    "integer of 5000 digits": b'{"version": 1, "time_interval": ' + b"1" * 5000 + b', "control_points": []}',
    "100,000 nested brackets": b"[" * 100_000 + b"]" * 100_000,
    "nested objects": b'{"a": ' * 100_000 + b"1" + b"}" * 100_000,
}


@pytest.mark.parametrize("case", sorted(HOSTILE_FILES))
def test_files_that_break_json_readers_give_one_sentence(tmp_path, case):
    target = tmp_path / "path.json"
    target.write_bytes(HOSTILE_FILES[case])
    with pytest.raises(PathError) as err:
        read_path(target)
    message = str(err.value)
    assert message.endswith(".") and "\n" not in message and len(message) < 300, message
    assert str(target) in message


def test_a_utf8_file_with_a_byte_order_mark_reads(tmp_path):
    target = tmp_path / "notepad.json"
    target.write_bytes(b"\xef\xbb\xbf" + json.dumps(_doc()).encode("utf-8"))
    assert path_to_json(read_path(target)) == path_to_json(parse_path(_doc()))


def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "path.json"
    write_path(target, parse_path(_doc()))
    before = target.read_bytes()
    spec = parse_path(_doc())
    spec.positions[0, 0] = np.nan  # would write a file we cannot read back
    with pytest.raises(PathError):
        write_path(target, spec)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["path.json"]
