"""The motion-quality suite and report (trainer.quality, `python -m trainer quality`).

The machinery runs on a small STAND-IN model; the quality checks (DESIGN.md "Quality") run on
the bundled model, slow, and skip when it is not there. A check the bundled model is known to
miss is an xfail(strict=True) with the measured figure in its reason: a regression of any other
check fails, and an improvement that meets the target fails too, until the entry is removed.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from blender_addon.core.engine import load_engine
from blender_addon.core.features import INPUT_DIM
from blender_addon.core.model_files import BUNDLED_MODEL
from trainer import quality
from trainer.dataset import clip_features, load_clip

ROOT = Path(__file__).resolve().parents[1]

# Checks the bundled model misses today: id -> the measured figure (the reason shown by pytest);
# a strict xfail, so a check that starts to pass must leave this list. None at present.
# Measured with the shipped blender_addon/models/mann_wolf.onnx (preset wolf, 30 epochs).
KNOWN_MISSES: dict[str, str] = {}


def test_the_suite_covers_the_issue():
    names = {c.name for c in quality.suite()}
    assert {"circle", "s_curve", "corners", "stop_and_sit", "lie_and_get_up", "figure_eight_walk",
            "figure_eight_canter", "hill"} <= names
    styles = {c.style for c in quality.suite() if c.style}
    assert styles == {"sit", "lie", "stand", "jump", "eat", "hydrate", "sneak"}
    for case in quality.suite():
        assert 3.0 <= case.timeline.duration <= 20.0, case.name
    hill = next(c for c in quality.suite() if c.name == "hill")
    # Its control points lie on the terrain it is evaluated on.
    points = hill.timeline.positions
    np.testing.assert_allclose(points[:, 2], hill.ground_height(points[:, 0], points[:, 1]))
    long = quality.random_path(600.0)
    assert long.duration >= 600.0


def test_the_suite_runs_and_writes_a_report(stand_in_model, tmp_path):
    pytest.importorskip("matplotlib")
    results = quality.run_suite(load_engine(stand_in_model), quick=True, mocap=None)
    assert [c.id for c in results.checks] == quality.check_ids(quick=True)
    assert results.stand_in and results.grid.shape == (2, 2) and np.all(np.isfinite(results.grid))
    for r in results.cases:
        assert r.bone_error < 1e-6, r.case.name
    index = quality.write_report(results, tmp_path / "report")
    text = index.read_text()
    for check in results.checks:
        assert f"`{check.id}`" in text
    assert "STAND-IN" in text and "Closing notes" in text
    assert "## Planted paws" in text and "BVH files are absent" in text and "from the network alone" in text
    for png in ("tau_rho_grid.png", "sliding_vs_turning.png", "planted_vs_speed.png", "top_view.png",
                "contact_sheet.png", "hill.png"):
        assert (tmp_path / "report" / png).stat().st_size > 1000, png
        assert f"]({png})" in text
    data = json.loads((tmp_path / "report" / "results.json").read_text())
    assert [c["id"] for c in data["checks"]] == quality.check_ids(quick=True)
    assert set(data["cases"]) == {c.name for c in quality.suite()}
    planted = data["planted_by_speed"]
    assert sum(planted["network"]["frames"]) > 0 and len(planted["network"]["share"]) == len(planted["speed_bins"])
    # Beside a mocap reference, the walk and trot ratios are stated.
    bins = len(planted["speed_bins"])
    results.mocap = {"speed_bins": planted["speed_bins"], "planted_frames": [100] * bins,
                     "planted_share": [[0.25] * 4] * bins}
    lines = "\n".join(quality._planted_lines(results, {}))
    assert "At walk speeds (1.2-2 m/s)" in lines and "At trot speeds (2-2.8 m/s)" in lines and "(100 frames)" in lines
    # Without the mocap no path has the real dog's jitter beside it; with it, each path the real dog's
    # at the path's own speeds: its bins' jitter weighted by the path's frames in them.
    assert all(c["jitter_mocap_at_speeds"] is None for c in data["cases"].values())
    dog = [10.0, 200.0, 1400.0, 2000.0, 1500.0, None]
    results.mocap.update(clips=42, locomotion_frames=30_000, foot_sliding=0.17, jitter=161.0, jitter_by_speed=dog)
    circle = next(r for r in results.cases if r.case.name == "circle")
    frames = circle.jitter_frames
    assert frames.sum() == len(circle.processed.positions) - 2 and frames[-1] == 0
    expected = np.dot(frames[:-1], dog[:-1]) / frames[:-1].sum()
    assert quality.mocap_jitter(results.mocap, circle) == pytest.approx(expected)
    text = quality._markdown(results, {})
    assert "the real dog at the path's speeds" in text
    assert f"| {circle.case.title} | {circle.jitter_raw:.1f} | {circle.jitter:.1f} | {expected:.1f} (with: " in text


def test_checks_state_the_margin():
    upper = quality.Check("x", "under 9 cm", 0.07, 0.09, "m", True)
    lower = quality.Check("y", "at least 0.6", 0.5, 0.6, "", False)
    assert upper.passed and upper.margin == pytest.approx(0.02)
    assert not lower.passed and lower.margin == pytest.approx(-0.1)
    assert quality._margin(upper) == "2.0 cm inside" and quality._margin(lower) == "0.10 outside"


def test_quality_without_matplotlib_says_so_in_one_sentence(tmp_path):
    fake = tmp_path / "site" / "matplotlib"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('no matplotlib here')\n")
    result = subprocess.run([sys.executable, "-m", "trainer", "quality", "--out", str(tmp_path / "r")],
                            cwd=ROOT, capture_output=True, text=True, timeout=120,
                            env={"PYTHONPATH": f"{tmp_path / 'site'}:{ROOT}", "PATH": "/usr/bin:/bin"})
    assert result.returncode == 2, result.stderr
    message = result.stderr.strip()
    assert "Traceback" not in message and message.count("\n") == 0
    assert "matplotlib" in message and message.startswith("error: ")


@pytest.mark.slow
def test_the_mocap_reference(tmp_path):
    directory = quality.mocap_directory()
    if not directory.is_dir():
        pytest.skip(f"the MANN dog mocap is not at {directory} (set {quality.MOCAP_DIR_ENV})")
    reference = quality.mocap_reference(directory, cache_dir=tmp_path)
    # shared/data/README.md: "about 0.15 m/s over frames where the root moves faster than 0.3 m/s".
    assert 0.1 < reference["foot_sliding"] < 0.25
    assert reference["jitter"] > 0 and reference["locomotion_frames"] > 10_000
    # The all-frame jitter is mostly the standing frames'; at a walk and faster the real dog's is
    # over five times as high.
    by_speed, frames = np.array(reference["jitter_by_speed"], float), np.array(reference["jitter_frames"])
    assert frames[0] > frames.sum() / 2 and by_speed[0] < reference["jitter"] < 5 * reference["jitter"] < by_speed[2:].min()
    # The real dog plants each paw on about 0.26-0.34 of the walking frames, 0.10-0.21 trotting.
    walk, trot = quality.mocap_planted(reference).share[list(quality.motion_metrics.GAIT_BINS.values())]
    assert np.all((0.15 < walk) & (walk < 0.5)) and np.all((0.05 < trot) & (trot < 0.35)), reference["planted_share"]
    # Only scalars, cached outside the repository, and read back the second time.
    cached = list(tmp_path.glob("mocap_reference_*.json"))
    assert len(cached) == 1 and quality.mocap_reference(directory, cache_dir=tmp_path) == reference


# --- quality with the bundled model (DESIGN.md "Quality") --------------------------------------

@pytest.fixture(scope="module")
def bundled_results():
    if not BUNDLED_MODEL.exists():
        pytest.skip(f"no bundled model at {BUNDLED_MODEL.relative_to(ROOT)}: the quality checks need the trained wolf")
    engine = load_engine(BUNDLED_MODEL)
    return quality.run_suite(engine, quick=False)


def _quality_params():
    params = []
    for check_id in quality.check_ids(quick=False):
        marks = [pytest.mark.xfail(strict=True, reason=KNOWN_MISSES[check_id])] if check_id in KNOWN_MISSES else []
        params.append(pytest.param(check_id, marks=marks, id=check_id))
    return params


@pytest.mark.slow
@pytest.mark.parametrize("check_id", _quality_params())
def test_the_bundled_model_meets_design_quality(bundled_results, check_id):
    check = bundled_results.check(check_id)
    assert check.passed, (f"{check.id}: {check.target}: measured {quality._fmt(check.measured, check.unit)}, "
                          f"{quality._margin(check)} ({check.detail})")


# --- the run-time loop along the clips' own paths ------------------------------------------------

def test_the_input_quantities_cover_every_input_once():
    columns = np.concatenate([c for _, c in quality._input_groups()])
    assert np.array_equal(np.sort(columns), np.arange(INPUT_DIM))
    rng = np.random.default_rng(3)
    data = rng.normal(0.0, 2.0, (500, INPUT_DIM))
    gaps = quality.input_gap(data, data)
    assert set(gaps.values()) == {0.0}
    # Moving one quantity by one of its stds moves its gap to 1 and no other's.
    name, future_speed = next((n, c) for n, c in quality._input_groups() if n == "future speed")
    moved = data.copy()
    moved[:, future_speed] += data[:, future_speed].std(axis=0)
    gaps = quality.input_gap(moved, data)
    assert gaps.pop(name) == pytest.approx(1.0, rel=1e-9) and set(gaps.values()) == {0.0}


def test_the_recording_engine_keeps_the_marked_inputs_in_nonzero_order():
    class Zeros:
        def run(self, x):
            return np.zeros((len(x), 1))
    wanted = np.array([[True, False, True], [False, False, False], [False, True, True]])
    recorder = quality._RecordingEngine(Zeros(), wanted)
    inputs = [np.arange(3)[:, None] + 10 * step + np.zeros((3, 2)) for step in range(4)]
    for x in inputs:
        recorder.run(x)
    step, character = np.nonzero(wanted)
    np.testing.assert_array_equal(np.concatenate(recorder.kept),
                                  np.stack([inputs[s][c] for s, c in zip(step, character)]))


@pytest.fixture(scope="module")
def walking_clip():
    path = quality.mocap_directory() / "D1_009_KAN01_001.bvh"  # 9 s, most of it at a walk or a trot
    if not path.is_file():
        pytest.skip(f"the MANN dog mocap is not at {path.parent}")
    return load_clip(path)


def test_a_clips_timeline_passes_its_points_when_the_clip_does(walking_clip):
    timeline = quality.clip_timeline(walking_clip, every=30)
    frames = np.arange(0, walking_clip.frames, 30)
    _, root, _, _ = quality.clip_in_blender(walking_clip)
    sample = timeline.sample(frames / 60.0)
    np.testing.assert_allclose(sample.position[:, :2], root[frames], atol=1e-6)
    np.testing.assert_allclose(sample.position[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(timeline.styles, walking_clip.styles[frames], atol=1e-6)


@pytest.mark.skipif(not BUNDLED_MODEL.exists(), reason="needs the bundled model")
def test_the_loop_along_a_clips_path(walking_clip):
    clip = walking_clip
    x = clip_features(clip)[0]
    feet = quality.loop_footfalls(load_engine(BUNDLED_MODEL), [clip], [x], every=30)
    # The loop follows the clip's path and, where it moves, its facing.
    assert feet["clips"] == 1 and feet["root_gap_m"] < 0.5 and feet["facing_gap_deg"] < 30, feet
    # The clip's side is the clip's own paws over the scored frames, binned by its speed.
    f = (clip.frames - 1) // 30 * 30 + 1
    positions, _, _, speed = quality.clip_in_blender(clip)
    sites = positions[quality.LOOP_SKIP:f, quality.motion_metrics.PAW_SITES]
    own = quality.motion_metrics.planted_by_speed(quality.motion_metrics.planted(sites, 60.0, sites[..., 2]),
                                                  speed[quality.LOOP_SKIP:f])
    assert feet["frames"] == own.counts.tolist() and sum(feet["frames"]) > 300
    np.testing.assert_allclose(np.array(feet["data"], float), own.share, equal_nan=True)
    # The root's gaps by the clip's speed: over the same frames as its footfalls, so their
    # frame-weighted mean is the overall mean.
    for key, overall in (("root_gap_by_speed_m", "root_gap_m"), ("facing_gap_by_speed_deg", "facing_gap_deg")):
        by_speed = np.array(feet[key], float)
        assert len(by_speed) == len(feet["frames"]) and np.isnan(by_speed).tolist() == (own.counts == 0).tolist()
        filled = own.counts > 0
        assert np.average(by_speed[filled], weights=own.counts[filled]) == pytest.approx(feet[overall], rel=1e-6)
    # The inputs' gaps: the root sample's own position and facing are the root frame's in both; the
    # loop's styles follow the clip's labels; its own pose is not the clip's.
    gap = feet["input_gap"]
    assert gap["root position"] == 0.0 and gap["root direction"] == 0.0
    assert gap["root styles"] < 0.3 and 0.2 < gap["bone positions"] < 5.0, gap
    without = quality.loop_footfalls(load_engine(BUNDLED_MODEL), [clip], every=30)
    assert "input_gap" not in without and without["model"] == feet["model"]
