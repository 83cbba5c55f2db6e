"""`python -m trainer`: bad input ends with one sentence and a non-zero exit, never a traceback."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_bvh import bvh_text
from trainer.quality import mocap_directory

ROOT = Path(__file__).resolve().parents[1]


def run_trainer(*args):
    return subprocess.run([sys.executable, "-m", "trainer", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def assert_one_sentence(result, fragment):
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], result.stderr


def walking_bvh(frames=40, names=None):
    root = np.stack([np.zeros(frames), np.full(frames, 47.0), np.arange(frames) * 2.0], -1)
    return bvh_text(root, {"Hips": np.tile([0.0, 0.0, 90.0], (frames, 1))}, names=names)


def test_missing_folder(tmp_path):
    assert_one_sentence(run_trainer("prepare", "--bvh", tmp_path / "nope", "--out", tmp_path / "d.npz"), "nope")


def test_other_joint_names_without_a_map(tmp_path):
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "odd.bvh").write_text(walking_bvh(names={"LeftHand": "L_Paw"}))
    assert_one_sentence(run_trainer("prepare", "--bvh", tmp_path / "clips", "--out", tmp_path / "d.npz",
                                    "--labels", tmp_path / "labels"), "LeftHand")
    assert not (tmp_path / "d.npz").exists()


def test_truncated_bvh(tmp_path):
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "cut.bvh").write_text(walking_bvh()[:-400])
    assert_one_sentence(run_trainer("prepare", "--bvh", tmp_path / "clips", "--out", tmp_path / "d.npz",
                                    "--labels", tmp_path / "labels"), "cut.bvh")


def test_prepare_then_train_refuses_an_empty_dataset(tmp_path):
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "walk.bvh").write_text(walking_bvh())
    out = tmp_path / "d.npz"
    result = run_trainer("prepare", "--bvh", tmp_path / "clips", "--out", out, "--labels", tmp_path / "labels",
                         "--no-ik-styles", "--workers", 1)
    assert result.returncode == 0, result.stderr
    with np.load(out) as npz:
        assert npz["X"].shape == (2 * 38, 516) and npz["Y"].shape == (2 * 38, 367)
        data = {k: npz[k] for k in npz.files}
    empty = tmp_path / "empty.npz"
    np.savez(empty, **{k: (v[:0] if v.ndim and k not in ("group_names", "source_names") else v)  # not the options
                       for k, v in data.items()})
    assert_one_sentence(run_trainer("train", empty, "--out", tmp_path / "run"), "no rows")


def test_checkpoint_of_another_layout(tmp_path):
    torch = pytest.importorskip("torch")
    bad = tmp_path / "other.pt"
    torch.save({"model": {"expert0_w": torch.zeros(480, 8 * 512)}, "epoch": 3}, bad)
    assert_one_sentence(run_trainer("export", bad, "--out", tmp_path / "m.onnx"), "other.pt")
    assert not (tmp_path / "m.onnx").exists()
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert_one_sentence(run_trainer("export", tmp_path / "junk.pt", "--out", tmp_path / "m.onnx"), "junk.pt")


def test_evaluate_refuses_a_loop_spacing_below_a_timelines(tmp_path):
    result = run_trainer("evaluate", "--model", "m.onnx", "--bvh", tmp_path, "--json", tmp_path / "e.json",
                         "--loop-every", 2)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "--loop-every: must be 0 (none) or between 3 and 600 frames, not 2" in result.stderr


def test_train_help_says_settings_follow_as_options_and_a_misspelt_one_is_one_sentence(tmp_path):
    result = run_trainer("train", "--help")
    assert result.returncode == 0 and "--epochs 150 --slide-loss 0.1" in " ".join(result.stdout.split())
    result = run_trainer("train", tmp_path / "none.npz", "--slide-lss", 0.1)
    assert_one_sentence(result, "Unknown training setting 'slide-lss'")


def test_evaluate_along_a_clips_path(tmp_path):
    clip = mocap_directory() / "D1_009_KAN01_001.bvh"
    model = ROOT / "blender_addon" / "models" / "mann_wolf.onnx"
    if not (clip.is_file() and model.is_file()):
        pytest.skip("needs the MANN dog mocap and the bundled model")
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / clip.name).symlink_to(clip)
    result = run_trainer("evaluate", "--model", model, "--bvh", tmp_path / "clips", "--labels", tmp_path / "labels",
                         "--json", tmp_path / "e.json", "--loop-every", 30)
    assert result.returncode == 0, result.stderr
    # The root's gaps by speed: one entry for each speed bin the clip has frames in.
    feet = json.loads((tmp_path / "e.json").read_text())["loop_footfalls"]
    line = next(l for l in result.stdout.splitlines() if l.startswith("the loop's root from the clips'"))
    assert line.count(" deg") == 1 + sum(n > 0 for n in feet["frames"]), line
    assert f"0.3-1.2 m/s {feet['root_gap_by_speed_m'][0]:.2f} m" in line, line
