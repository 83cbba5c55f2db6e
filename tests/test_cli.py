"""The command line: `python -m blender_addon.core synthesize|bench`.

Bad input ends with one sentence and a non-zero exit, never a traceback.
"""
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from blender_addon.core.mann_model import random_mann_weights, standard_metadata, write_mann_onnx
from blender_addon.core.rollout import available_workers

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "blender_addon.core", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def write_json(path, doc):
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


def good_path():
    return {"version": 1, "cyclic": False, "time_interval": 1.0,
            "control_points": [{"position": [0, 0, 0]}, {"position": [0, -1.5, 0], "styles": {"sit": 1},
                                                          "motion_time": 0.5}]}


def test_synthesize_writes_the_documented_arrays(tmp_path, stand_in_model):
    path = write_json(tmp_path / "p.json", good_path())
    out = tmp_path / "out" / "poses.npz"
    result = run_cli("synthesize", path, "--out", out, "--model", stand_in_model, "--fps", 30)
    assert result.returncode == 0, result.stderr
    assert "STAND-IN" in result.stdout
    with np.load(out) as npz:
        frames = int(np.floor(1.5 * 30 + 1e-6)) + 1  # one 1 s segment and a 0.5 s hold
        assert npz["positions"].shape == (frames, 27, 3)
        assert npz["rotations"].shape == (frames, 27, 4)
        assert npz["contacts"].shape == (frames, 4)
        assert npz["times"].shape == (frames,) and float(npz["fps"]) == 30.0
        assert list(npz["bone_names"])[:2] == ["Hips", "Spine"]


def test_without_a_bundled_model_the_stand_in_says_so(tmp_path):
    path = write_json(tmp_path / "p.json", good_path())
    result = run_cli("synthesize", path, "--out", tmp_path / "poses.npz", "--engine", "numpy")
    assert result.returncode == 0, result.stderr
    if not (ROOT / "blender_addon" / "models" / "mann_wolf.onnx").exists():
        assert "STAND-IN" in result.stdout and "random weights" in result.stdout


def _wrong_layout_model(tmp_path):
    path = tmp_path / "six_styles.onnx"
    metadata = standard_metadata(4, 32, trained_on="nothing (stand-in)", license="none", stand_in=True)
    metadata["mann.styles"] = "idle,move,jump,sit,stand,lie"
    write_mann_onnx(path, random_mann_weights(0, experts=4, hidden=32), metadata)
    return path


BAD_PATHS = {
    "missing file": None,
    "invalid json": "{oops",
    "one point": {"version": 1, "control_points": [{"position": [0, 0, 0]}]},
    "nan": '{"version": 1, "control_points": [{"position": [NaN, 0, 0]}, {"position": [1, 0, 0]}]}',
    "infinite": '{"version": 1, "control_points": [{"position": [Infinity, 0, 0]}, {"position": [1, 0, 0]}]}',
    "unknown style": {"version": 1, "control_points": [{"position": [0, 0, 0], "styles": {"gallop": 1}},
                                                       {"position": [1, 0, 0]}]},
    "negative motion time": {"version": 1, "control_points": [{"position": [0, 0, 0], "motion_time": -2},
                                                              {"position": [1, 0, 0]}]},
    "integer of 400 digits": '{"version": 1, "control_points": [{"position": [%s, 0, 0]}, {"position": [1, 0, 0]}]}'
                             % ("9" * 400),
    "100,000 nested brackets": "[" * 100_000 + "]" * 100_000,
    "time interval below the add-on's": {**good_path(), "time_interval": 0.001},
}


@pytest.mark.parametrize("case", sorted(BAD_PATHS))
def test_bad_paths_fail_with_one_sentence(tmp_path, stand_in_model, case):
    doc = BAD_PATHS[case]
    path = tmp_path / "p.json" if doc is None else write_json(tmp_path / "p.json", doc)
    out = tmp_path / "poses.npz"
    result = run_cli("synthesize", path, "--out", out, "--model", stand_in_model)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and lines[0].endswith("."), result.stderr
    assert not out.exists()


def test_a_path_file_with_a_byte_order_mark_synthesizes(tmp_path, stand_in_model):
    path = tmp_path / "notepad.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(good_path()).encode("utf-8"))
    result = run_cli("synthesize", path, "--out", tmp_path / "poses.npz", "--model", stand_in_model)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "poses.npz").exists()


@pytest.mark.parametrize("case", ["missing", "garbage", "truncated", "wrong layout"])
def test_bad_models_fail_with_one_sentence(tmp_path, stand_in_model, case):
    if case == "missing":
        model = tmp_path / "nope.onnx"
    elif case == "garbage":
        model = tmp_path / "garbage.onnx"
        model.write_bytes(np.random.default_rng(0).bytes(5000))
    elif case == "truncated":
        model = tmp_path / "truncated.onnx"
        model.write_bytes(Path(stand_in_model).read_bytes()[:20000])
    else:
        model = _wrong_layout_model(tmp_path)
    path = write_json(tmp_path / "p.json", good_path())
    for engine in ("onnxruntime", "numpy"):
        result = run_cli("synthesize", path, "--out", tmp_path / "poses.npz", "--model", model, "--engine", engine)
        assert result.returncode != 0 and "Traceback" not in result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
        if case == "wrong layout":
            assert "styles" in lines[0]
    assert not (tmp_path / "poses.npz").exists()


def test_bad_options_are_refused_by_the_parser(tmp_path):
    path = write_json(tmp_path / "p.json", good_path())
    result = run_cli("synthesize", path, "--out", tmp_path / "o.npz", "--control", "1.5")
    assert result.returncode == 2 and "Traceback" not in result.stderr and "between 0 and 1" in result.stderr


def test_bench_reports_network_and_rollout_speed(stand_in_model):
    result = run_cli("bench", "--model", stand_in_model, "--seconds", 2, "--wolves", 4)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert "ms per call" in out and "character-frames/s" in out
    # "Live preview"'s figures, each beside what it was when the issue was filed.
    engine_lines = [line for line in out.splitlines() if line.startswith("engine (rollout")]
    assert len(engine_lines) == (3 if available_workers() > 1 else 2)
    assert all("wolf-frames/s" in line and "2026-12-18: " in line for line in engine_lines)
    # ... and in calls of the file's own float32 graph, a ratio that holds on a busy machine.
    calls = [float(re.search(r"costs ([0-9.]+) calls of the file's float32 graph for one wolf \(2026-12-18: ", line).group(1))
             for line in engine_lines]
    assert all(c > 0.0 for c in calls)
    assert (" in 2 groups on 2 threads" in engine_lines[-1]) == (available_workers() > 1)
    assert "per frame, one wolf: network" in out and "(2026-12-18: network 0.25 ms" in out
    for where in ("end", "middle"):
        assert f"refresh after moving the point at the {where} " in out


def _bench_against(*args):
    return subprocess.run([sys.executable, str(ROOT / "tests" / "bench_against.py"), *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="make bench-against reads the repository's history")
def test_bench_against_an_earlier_revision_prints_both_and_their_ratio():
    """Against this checkout's own last commit (the ratios near 1), and one sentence for a revision git
    does not know."""
    result = _bench_against("HEAD", "--rounds", 1, "--seconds", 1, "--wolves", 2)
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith(("1 wolf", "2 wolf"))]
    assert len(lines) == 2 and all("HEAD" in line and "this checkout" in line and "x)" in line for line in lines)
    result = _bench_against("no-such-revision", "--rounds", 1)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert "git cannot take out revision 'no-such-revision'" in result.stderr + result.stdout
