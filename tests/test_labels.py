"""Automatic style labels: constructed poses, soft-label ramps, minimum durations, label files."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from blender_addon.core.errors import MannError
from blender_addon.core.features import FPS, NUM_STYLES, STYLE_INDEX, STYLE_NAMES
from blender_addon.core.skeleton import (BONE_INDEX, BONE_NAMES, CONTACT_INDICES, OFFSETS, PARENTS,
                                         STANDING_EULER_ZXY, STANDING_HIPS_HEIGHT, standing_pose)
from trainer import labels as L
from trainer.clip import Clip

MOCAP_DIR = Path(os.environ.get("MANN_MOCAP_DIR", Path(__file__).resolve().parents[1] / "../shared/data/mann_dog_mocap"))
HIPS, CHEST = BONE_INDEX["Hips"], BONE_INDEX["Spine1"]
FRONT_PAWS = CONTACT_INDICES[:2]


def standing_clip(frames: int = 240, velocity=(0.0, 0.0, 0.0), name: str = "synthetic") -> Clip:
    """The standing dog, translated at a constant velocity (m/s)."""
    pos, rot = standing_pose()
    positions = pos + (np.arange(frames) / FPS)[:, None, None] * np.asarray(velocity)
    return Clip(name, positions, np.broadcast_to(rot, (frames, 27, 3, 3)).copy())


def posed(clip: Clip, frames=slice(None), **heights) -> Clip:
    """Set joint heights (metres) over some frames: hips=, chest=, front_paws=."""
    index = {"hips": [HIPS, BONE_INDEX["Spine"]], "chest": [CHEST], "front_paws": list(FRONT_PAWS)}
    for part, y in heights.items():
        clip.positions[frames, index[part], 1] = y
    return clip


def strongest(styles: np.ndarray) -> list[str]:
    return [STYLE_NAMES[i] for i in np.argmax(styles, axis=1)]


def only(styles: np.ndarray, name: str) -> bool:
    return np.allclose(styles[:, STYLE_INDEX[name]], 1.0)


# ------------------------------------------------------------------------ constructed poses

def test_standing_still_is_idle():
    assert only(L.auto_label(standing_clip()), "idle")


def test_moving_at_one_metre_per_second_is_move():
    assert only(L.auto_label(standing_clip(velocity=(0.0, 0.0, 1.0))), "move")
    assert only(L.auto_label(standing_clip(velocity=(0.1, 0.0, 0.0))), "idle")  # a slow drift is not walking


def test_hips_low_with_chest_high_is_sit():
    assert only(L.auto_label(posed(standing_clip(), hips=0.09, chest=0.23)), "sit")


def test_hips_and_chest_low_is_lie():
    assert only(L.auto_label(posed(standing_clip(), hips=0.15, chest=0.08)), "lie")
    assert only(L.auto_label(posed(standing_clip(), hips=0.06, chest=0.05)), "lie")


def test_front_paws_high_is_stand():
    rearing = posed(standing_clip(), hips=0.37, chest=0.55, front_paws=0.45)
    begging = posed(standing_clip(), hips=0.07, chest=0.22, front_paws=0.40)  # sitting up, the common case in the data
    assert only(L.auto_label(rearing), "stand") and only(L.auto_label(begging), "stand")
    one_paw = posed(standing_clip(), hips=0.07, chest=0.22)
    one_paw.positions[:, FRONT_PAWS[0], 1] = 0.40  # giving a paw while sitting is still sitting
    assert only(L.auto_label(one_paw), "sit")


def jumping_clip(flight_frames: int, lift: float, frames: int = 300, speed: float = 1.5, takeoff: int = 120) -> Clip:
    """Moving at `speed`; the paws stand still on the ground (a stride is irrelevant here)
    except during a flight where everything rises by up to `lift` metres."""
    clip = standing_clip(frames, velocity=(0.0, 0.0, speed))
    land = takeoff + flight_frames
    paws = clip.positions[:, CONTACT_INDICES].copy()
    paws[:takeoff] = paws[takeoff]
    paws[land:] = paws[land]
    clip.positions[:, CONTACT_INDICES] = paws
    arc = lift * np.sin(np.pi * (np.arange(flight_frames) + 0.5) / flight_frames)
    clip.positions[takeoff:land, :, 1] += arc[:, None]
    return clip


def test_all_paws_off_the_ground_while_moving_is_jump():
    labels = strongest(L.auto_label(jumping_clip(flight_frames=24, lift=0.35)))
    margin = round(L.JUMP_MARGIN_S * FPS)
    assert set(labels[120 - margin + 8:144 + margin - 8]) == {"jump"}
    assert set(labels[:120 - margin - 8]) == {"move"} and set(labels[144 + margin + 8:]) == {"move"}


def test_a_gallops_short_low_suspension_is_not_a_jump():
    assert only(L.auto_label(jumping_clip(flight_frames=7, lift=0.07, speed=4.0)), "move")
    # Nor is a high flight in place (a jump needs the dog mostly moving).
    assert "jump" not in strongest(L.auto_label(jumping_clip(flight_frames=24, lift=0.35, speed=0.0)))


def test_ground_follows_a_table():
    """On a 0.76 m table, standing is still standing: heights are above the ground under the paws."""
    clip = standing_clip()
    clip.positions[..., 1] += 0.76
    features = L.style_features(clip)
    np.testing.assert_allclose(features.ground, 0.76 + standing_pose()[0][CONTACT_INDICES, 1].min())
    assert only(L.auto_label(clip), "idle")


# ------------------------------------------------------------------------ segments and soft labels

def test_soft_labels_sum_to_one_and_ramps_are_linear():
    segments = [L.Segment("idle", 0, 100), L.Segment("sit", 100, 250), L.Segment("lie", 250, 400)]
    soft = L.labels_from_segments(segments, 400)
    assert soft.shape == (400, NUM_STYLES)
    np.testing.assert_allclose(soft.sum(axis=1), 1.0)
    sit, ramp = soft[:, STYLE_INDEX["sit"]], L.TRANSITION_FRAMES
    half = ramp // 2
    np.testing.assert_allclose(np.diff(sit[100 - half - 1:100 + half + 1]), 1.0 / ramp)  # a straight line ...
    assert sit[100 - half - 1] == 0 and sit[100 + half] == 1  # ... from 0 to 1 over `ramp` frames, centred
    np.testing.assert_allclose(soft[:100 - half, STYLE_INDEX["idle"]], 1.0)
    np.testing.assert_allclose(soft[250 + half:, STYLE_INDEX["lie"]], 1.0)
    assert set(np.unique(soft)) - {0.0, 1.0} <= {k / ramp for k in range(1, ramp)}


def test_auto_labels_ramp_at_the_posture_change():
    clip = posed(standing_clip(420), slice(120, 300), hips=0.09, chest=0.23)
    soft = L.auto_label(clip)
    np.testing.assert_allclose(soft.sum(axis=1), 1.0)
    assert strongest(soft)[:115] == ["idle"] * 115 and strongest(soft)[125:295] == ["sit"] * 170
    segments = L.auto_segments(clip)
    assert [(s.style, s.start, s.end) for s in segments] == [("idle", 0, 120), ("sit", 120, 300), ("idle", 300, 420)]


def test_short_runs_merge_into_neighbours():
    idle, move, sit = STYLE_INDEX["idle"], STYLE_INDEX["move"], STYLE_INDEX["sit"]
    hard = np.array([idle] * 50 + [move] * 10 + [idle] * 50)
    assert (L.merge_short_runs(hard) == idle).all()  # both neighbours agree
    hard = np.array([idle] * 40 + [move] * 10 + [sit] * 60)
    assert (L.merge_short_runs(hard) == np.array([idle] * 40 + [sit] * 70)).all()  # into the longer neighbour
    # A 0.2 s sit inside standing is no sit.
    assert only(L.auto_label(posed(standing_clip(), slice(100, 112), hips=0.09, chest=0.23)), "idle")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(range(6)), st.integers(1, 60)), min_size=1, max_size=30))
def test_minimum_durations_hold(runs):
    hard = np.repeat([s for s, _ in runs], [n for _, n in runs])
    merged = L.merge_short_runs(hard)
    assert len(merged) == len(hard)
    segments = L.segments_from_hard(merged)
    assert len(segments) == 1 or all(s.end - s.start >= L.MIN_SECONDS[s.style] * FPS for s in segments)
    assert segments[0].start == 0 and segments[-1].end == len(hard)
    assert all(a.end == b.start and a.style != b.style for a, b in zip(segments, segments[1:]))


# ------------------------------------------------------------------------ label files

def test_manual_segments_win_on_relabelling(tmp_path):
    clip = standing_clip(300, name="dog")
    soft = L.load_or_create_labels(clip, tmp_path)
    path = tmp_path / "dog.json"
    data = json.loads(path.read_text())
    assert data == {"clip": "dog", "frames": 300, "fps": 60,
                    "segments": [{"style": "idle", "start": 0, "end": 300, "source": "auto"}]}
    assert only(soft, "idle")
    data["segments"] = [{"style": "idle", "start": 0, "end": 100, "source": "auto"},
                        {"style": "eat", "start": 100, "end": 200, "source": "manual"},
                        {"style": "lie", "start": 200, "end": 300, "source": "auto"}]  # an auto edit is recomputed
    path.write_text(json.dumps(data))
    soft = L.load_or_create_labels(clip, tmp_path)
    labels = strongest(soft)
    assert labels[110:190] == ["eat"] * 80 and labels[210:] == ["idle"] * 90
    assert json.loads(path.read_text())["segments"] == [
        {"style": "idle", "start": 0, "end": 100, "source": "auto"},
        {"style": "eat", "start": 100, "end": 200, "source": "manual"},
        {"style": "idle", "start": 200, "end": 300, "source": "auto"}]
    # Changed thresholds (here: a changed clip) update the auto segments, and the manual one stays.
    posed(clip, slice(220, 300), hips=0.09, chest=0.23)
    L.load_or_create_labels(clip, tmp_path)
    assert [s["style"] for s in json.loads(path.read_text())["segments"]] == ["idle", "eat", "idle", "sit"]
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("content, expected", [
    ("{not json", "is not valid JSON"),
    ('{"segments": 3}', 'is not an object with a "segments" list'),
    ('{"frames": 10, "segments": []}', "was made for 10 frames but the clip has 300"),
    ('{"segments": [{"style": "run", "start": 0, "end": 5, "source": "manual"}]}', "unknown style 'run'"),
    ('{"segments": [{"style": "sit", "start": 0, "end": 301, "source": "manual"}]}', "bad frames 0..301"),
    ('{"segments": [{"style": "sit", "start": 50, "end": 50, "source": "manual"}]}', "bad frames 50..50"),
    ('{"segments": [{"style": "sit", "start": 0.5, "end": 9, "source": "manual"}]}', "bad frames 0.5..9"),
    ('{"segments": [{"style": "sit", "start": 0, "end": 9, "source": "me"}]}', "source 'me'"),
    ('{"segments": [{"style": "sit", "start": 0, "end": 90, "source": "manual"},'
     ' {"style": "lie", "start": 80, "end": 120, "source": "manual"}]}', "overlapping manual segments sit 0..90 and lie 80..120"),
])
def test_bad_label_files_give_one_sentence(tmp_path, content, expected):
    path = tmp_path / "dog.json"
    path.write_text(content)
    with pytest.raises(L.LabelError) as err:
        L.load_or_create_labels(standing_clip(300, name="dog"), tmp_path)
    message = str(err.value)
    assert isinstance(err.value, MannError) and expected in message and str(path) in message
    assert message.endswith(".") and "\n" not in message
    assert path.read_text() == content  # a bad file is left for the person to fix


# ------------------------------------------------------------------------ reports and the command

def test_breakdown_counts_the_strongest_style():
    a = np.eye(NUM_STYLES)[[STYLE_INDEX["idle"]] * 60 + [STYLE_INDEX["sit"]] * 120]
    b = L.labels_from_segments([L.Segment("move", 0, 60)], 60)
    rows = L.breakdown([a, standing_clip(60).with_styles(b)])
    by_style = {r["style"]: r for r in rows}
    assert by_style["idle"]["frames"] == 60 and by_style["sit"]["seconds"] == 2.0 and by_style["move"]["share"] == 0.25
    assert by_style["total"]["frames"] == 240 and [r["style"] for r in rows] == [*STYLE_NAMES, "total"]
    text = L.format_breakdown(rows)
    assert "Sit" in text and "50.0%" in text and text.splitlines()[-1].startswith("Total")


def test_plot_timeline_writes_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    clip = posed(standing_clip(200), slice(80, 200), hips=0.09, chest=0.23)
    L.plot_timeline(clip, L.auto_label(clip), tmp_path / "png" / "t.png")
    assert (tmp_path / "png" / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def write_standing_bvh(path: Path, frames: int, speed_cm_s: float) -> None:
    """The standing pose as a BVH (cm, Z X Y), walking along +Z at a constant speed."""
    lines = ["HIERARCHY"]

    def emit(j: int) -> None:
        offset = " ".join(map(str, OFFSETS[j] * 100))
        if BONE_NAMES[j].endswith("Site"):
            lines.extend(["End Site", "{", f"OFFSET {offset}", "}"])
            return
        lines.extend([f"{'ROOT' if j == 0 else 'JOINT'} {BONE_NAMES[j]}", "{", f"OFFSET {offset}",
                      f"CHANNELS {'6 Xposition Yposition Zposition' if j == 0 else '3'} Zrotation Xrotation Yrotation"])
        for child in np.flatnonzero(PARENTS == j):
            emit(int(child))
        lines.append("}")

    emit(0)
    angles = [a for n in BONE_NAMES if not n.endswith("Site") for a in STANDING_EULER_ZXY.get(n, (0.0, 0.0, 0.0))]
    rows = [[0.0, STANDING_HIPS_HEIGHT * 100, f * speed_cm_s / FPS, *angles] for f in range(frames)]
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0166667"] + [" ".join(f"{v:.5f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def test_labels_command(tmp_path):
    pytest.importorskip("matplotlib")
    (tmp_path / "bvh").mkdir()
    write_standing_bvh(tmp_path / "bvh" / "a_still.bvh", 120, 0.0)
    write_standing_bvh(tmp_path / "bvh" / "b_walk.bvh", 240, 100.0)
    text = L.labels_command(tmp_path / "bvh", tmp_path / "labels", tmp_path / "png")
    assert sorted(p.name for p in (tmp_path / "labels").iterdir()) == ["a_still.json", "b_walk.json"]
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == ["a_still.png", "b_walk.png"]
    rows = {line.split()[0]: line.split() for line in text.splitlines()[1:] if not line.startswith("-")}
    assert rows["Idle"][1:3] == ["2.0", "120"] and rows["Move"][1:3] == ["4.0", "240"] and rows["Total"][2] == "360"


# ------------------------------------------------------------------------ real data

@pytest.mark.skipif(not MOCAP_DIR.is_dir(), reason=f"the MANN dog mocap is not at {MOCAP_DIR} (set MANN_MOCAP_DIR)")
@pytest.mark.parametrize("clip_name, style, least", [
    ("D1_003_KAN01_001", "sit", 0.95),      # sitting throughout
    ("D1_005_KAN01_001", "lie", 0.75),      # lying, then getting up
    ("D1_010_KAN01_002", "move", 0.95),     # galloping: no false jumps in the suspension phases
    ("D1_086_KAN02_001", "stand", 0.10),    # sitting with several begging episodes
    ("D1_057_KAN01_001", "jump", 0.02),     # one high jump
])
def test_real_clips_get_their_obvious_labels(clip_name, style, least):
    from trainer.bvh import read_bvh
    labels = strongest(L.auto_label(read_bvh(MOCAP_DIR / f"{clip_name}.bvh")))
    assert labels.count(style) / len(labels) >= least
