"""BVH reading: hand-computed forward kinematics on small written files, errors, real clips."""
from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from blender_addon.core.errors import MannError
from blender_addon.core.rotations import axis_angle_matrix
from blender_addon.core.skeleton import BONE_INDEX, BONE_NAMES, CONTACT_INDICES, OFFSETS, PARENTS
from trainer.bvh import BvhError, list_bvh, read_bvh
from trainer.clip import root_trajectory, root_velocity, smooth

MOCAP_DIR = Path(os.environ.get("MANN_MOCAP_DIR", Path(__file__).resolve().parents[1] / "../shared/data/mann_dog_mocap"))
ROTATING = [n for n in BONE_NAMES if not n.endswith("Site")]
ZXY = "Zrotation Xrotation Yrotation"


def bvh_text(root_cm, angles, frame_time=1 / 60, names=None, orders=None) -> str:
    """A BVH of the MANN hierarchy (centimetres). `root_cm` (F, 3); `angles` maps a joint name
    to (F, 3) degrees in its channel order (default Z X Y); `orders` overrides channel orders;
    `names` renames joints in the file."""
    names, orders = names or {}, orders or {}
    frames = len(root_cm)
    lines: list[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad, name = "  " * depth, BONE_NAMES[j]
        if name.endswith("Site"):
            lines.extend([f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET {' '.join(map(str, OFFSETS[j] * 100))}", f"{pad}}}"])
            return
        channels = orders.get(name, ZXY)
        kind = "ROOT" if j == 0 else "JOINT"
        lines.extend([f"{pad}{kind} {names.get(name, name)}", f"{pad}{{",
                      f"{pad}  OFFSET {' '.join(map(str, OFFSETS[j] * 100))}",
                      f"{pad}  CHANNELS {6 if j == 0 else 3} {'Xposition Yposition Zposition ' if j == 0 else ''}{channels}"])
        for child in np.flatnonzero(PARENTS == j):
            emit(int(child), depth + 1)
        lines.append(f"{pad}}}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {frame_time:.7f}"]
    columns = [np.asarray(root_cm, float)] + [np.asarray(angles.get(n, np.zeros((frames, 3))), float) for n in ROTATING]
    rows = np.concatenate(columns, axis=1)
    lines += [" ".join(f"{v:.6f}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def rot(axis: str, degrees: float) -> np.ndarray:
    return axis_angle_matrix(np.eye(3)["XYZ".index(axis)], np.radians(degrees))


def one_sentence(message: str) -> bool:
    return message.endswith(".") and "\n" not in message and len(message) < 400


@pytest.fixture
def known_clip(tmp_path):
    """Four frames: rest pose, hips yawed 90, Spine rolled 90 about Z, Spine1 with order X Y Z."""
    root = np.array([[10.0, 20.0, 30.0]] * 4)
    angles = {"Hips": np.zeros((4, 3)), "Spine": np.zeros((4, 3)), "Spine1": np.zeros((4, 3))}
    angles["Hips"][1] = (0, 0, 90)        # Z X Y: Yrotation 90
    angles["Spine"][2] = (90, 0, 0)       # Zrotation 90
    angles["Spine1"][3] = (90, 0, 90)     # X Y Z: Xrotation 90, Zrotation 90
    path = tmp_path / "known.bvh"
    path.write_text(bvh_text(root, angles, orders={"Spine1": "Xrotation Yrotation Zrotation"}))
    return read_bvh(path)


def test_rest_pose_is_the_sum_of_offsets(known_clip):
    clip = known_clip
    assert clip.name == "known" and clip.positions.shape == (4, 27, 3) and clip.rotations.shape == (4, 27, 3, 3)
    rest = clip.positions[0]
    root = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(rest[0], root)
    np.testing.assert_allclose(rest[BONE_INDEX["Spine1"]], root + [0.19, 0, 0])
    np.testing.assert_allclose(rest[BONE_INDEX["Neck"]], root + [0.19 + 0.225, 0.006, 0])
    np.testing.assert_allclose(rest[BONE_INDEX["LeftHandSite"]], root + [0.19 + 0.198 + 0.08 + 0.152 + 0.178 + 0.072, 0.037, 0.043])
    np.testing.assert_allclose(rest[BONE_INDEX["RightFootSite"]], root + [0.0598425 + 0.34, -0.0766598 - 0.108, -0.0478879])
    np.testing.assert_allclose(clip.rotations[0], np.broadcast_to(np.eye(3), (27, 3, 3)), atol=1e-12)


def test_rotations_compose_in_channel_order(known_clip):
    pos, rots = known_clip.positions, known_clip.rotations
    root = np.array([0.1, 0.2, 0.3])
    spine1, neck = BONE_INDEX["Spine1"], BONE_INDEX["Neck"]
    # Hips Yrotation 90 turns +X to -Z, for everything below the hips.
    np.testing.assert_allclose(pos[1, spine1], root + [0, 0, -0.19], atol=1e-9)
    np.testing.assert_allclose(pos[1, BONE_INDEX["Tail"]], root + [0, -0.00722574, -0.0683696], atol=1e-9)
    np.testing.assert_allclose(rots[1, 0], rot("Y", 90), atol=1e-12)
    # Spine Zrotation 90 turns +X to +Y.
    np.testing.assert_allclose(pos[2, spine1], root + [0, 0.19, 0], atol=1e-9)
    np.testing.assert_allclose(pos[2, neck], root + [0, 0.19, 0] + [-0.006, 0.225, 0], atol=1e-9)
    # Spine1 with channels X Y Z: R = Rx(90) @ Rz(90) (Z X Y would give another result).
    np.testing.assert_allclose(rots[3, spine1], rot("X", 90) @ rot("Z", 90), atol=1e-12)
    np.testing.assert_allclose(pos[3, neck], root + [0.19, 0, 0] + [-0.006, 0, 0.225], atol=1e-9)
    np.testing.assert_allclose(rots[3, BONE_INDEX["HeadSite"]], rots[3, BONE_INDEX["Head"]])


def test_other_frame_rates_resample_to_60_hz(tmp_path):
    root = np.array([[0.0, 40.0, 0.0], [10.0, 40.0, 0.0], [20.0, 40.0, 0.0]])
    hips = np.array([[0, 0, 0], [0, 0, 90], [0, 0, 90]], float)
    path = tmp_path / "thirty.bvh"
    path.write_text(bvh_text(root, {"Hips": hips}, frame_time=1 / 30))
    clip = read_bvh(path)
    assert clip.frames == 5
    np.testing.assert_allclose(clip.positions[:, 0, 0], [0, 0.05, 0.1, 0.15, 0.2], atol=1e-6)  # "0.0333333"
    np.testing.assert_allclose(clip.rotations[1, 0], rot("Y", 45), atol=1e-6)  # slerp halfway
    lengths = np.linalg.norm(clip.positions[:, 1:] - clip.positions[:, PARENTS[1:]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(OFFSETS[1:], axis=-1), lengths.shape), atol=1e-9)


def test_name_map_reads_other_rigs(tmp_path):
    path = tmp_path / "renamed.bvh"
    path.write_text(bvh_text(np.zeros((2, 3)), {}, names={"LeftHand": "L_Paw", "Tail": "tail_01"}))
    with pytest.raises(BvhError) as err:
        read_bvh(path)
    message = str(err.value)
    assert "'renamed.bvh' has no joints 'LeftHand' and 1 more" in message and "pass a name map" in message
    assert one_sentence(message) and isinstance(err.value, MannError)
    clip = read_bvh(path, name_map={"L_Paw": "LeftHand", "tail_01": "Tail"})  # the End Site follows its parent
    np.testing.assert_allclose(clip.positions[0, BONE_INDEX["LeftHandSite"]] - clip.positions[0, BONE_INDEX["LeftHand"]], [0.072, 0, 0])


def test_offsets_that_differ_from_the_mann_skeleton_warn(tmp_path):
    path = tmp_path / "long.bvh"
    path.write_text(bvh_text(np.zeros((2, 3)), {}).replace("OFFSET 16.0 0.0 0.0", "OFFSET 17.0 0.0 0.0", 1))
    with pytest.warns(UserWarning, match="differ from the MANN skeleton by up to 10.0 mm"):
        clip = read_bvh(path)
    assert clip.meta["max_offset_error_m"] == pytest.approx(0.01)


@pytest.mark.parametrize("damage, expected", [
    (lambda t: t[: t.rindex(" ")], "is truncated: "),
    (lambda t: t.replace("Frames: 3", "Frames: 2"), "has extra values"),
    (lambda t: t.replace("MOTION", "MOTON"), "has no MOTION section"),
    (lambda t: t.replace("HIERARCHY", "HIER"), "is not a BVH file"),
    (lambda t: t.replace("Frame Time", "Time"), "has no 'Frames:' and 'Frame Time:'"),
    (lambda t: t.replace("0.000000", "nan?", 1), "non-numeric value"),
    (lambda t: t.replace("Zrotation Xrotation Yrotation", "Zrotation Xrotation Wrotation", 1), "unknown channels"),
    (lambda t: t.replace("}\nMOTION", "\nMOTION"), "braces do not close"),
])
def test_damaged_files_raise_one_sentence(tmp_path, damage, expected):
    path = tmp_path / "bad.bvh"
    path.write_text(damage(bvh_text(np.zeros((3, 3)), {})))
    with pytest.raises(BvhError) as err:
        read_bvh(path)
    assert expected in str(err.value) and "'bad.bvh'" in str(err.value) and one_sentence(str(err.value))


def test_missing_and_non_bvh_files(tmp_path):
    with pytest.raises(BvhError, match="does not exist") as err:
        read_bvh(tmp_path / "nowhere.bvh")
    assert one_sentence(str(err.value))
    binary = tmp_path / "picture.bvh"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(BvhError, match="is not a BVH file"):
        read_bvh(binary)


def test_list_bvh(tmp_path):
    with pytest.raises(BvhError, match="does not exist"):
        list_bvh(tmp_path / "missing")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(BvhError, match="holds no .bvh files"):
        list_bvh(tmp_path)
    for name in ("b.bvh", "a.BVH", "c.bvh"):
        (tmp_path / name).write_text("")
    assert [p.name for p in list_bvh(tmp_path)] == ["a.BVH", "b.bvh", "c.bvh"]


# ------------------------------------------------------------------------ real data

needs_mocap = pytest.mark.skipif(not MOCAP_DIR.is_dir(), reason=f"the MANN dog mocap is not at {MOCAP_DIR} (set MANN_MOCAP_DIR)")


@needs_mocap
def test_real_clip_is_a_plausible_dog():
    clip = read_bvh(MOCAP_DIR / "D1_001_KAN01_001.bvh")
    lengths = np.linalg.norm(clip.positions[:, 1:] - clip.positions[:, PARENTS[1:]], axis=-1)
    assert np.abs(lengths - lengths[0]).max() < 1e-6
    np.testing.assert_allclose(lengths[0], np.linalg.norm(OFFSETS[1:], axis=-1), atol=1e-6)
    root, _ = root_trajectory(clip)
    slow = np.linalg.norm(smooth(root_velocity(root), 6), axis=-1) < 0.1
    assert slow.mean() > 0.5
    assert 0.35 < np.median(clip.positions[slow, 0, 1]) < 0.55
    paws = clip.positions[slow][:, CONTACT_INDICES, 1]
    assert -0.02 < np.median(paws) < 0.05 and np.percentile(paws, 95) < 0.08


@needs_mocap
@pytest.mark.slow
def test_all_real_clips_read_fast_and_match_the_skeleton():
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an offset mismatch would warn
        clips = [read_bvh(p) for p in list_bvh(MOCAP_DIR)]
    elapsed = time.perf_counter() - start
    assert len(clips) == 42 and elapsed < 60  # about 2 s on 2 cores
    assert max(c.meta["max_offset_error_m"] for c in clips) < 1e-3
    assert sum(c.frames for c in clips) == 91941
