"""Leg/head IK (blender_addon.core.ik) and the synthetic IK styles (trainer.ik_styles)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from blender_addon.core import ik
from blender_addon.core.features import FPS, NUM_STYLES, STYLE_INDEX
from blender_addon.core.rotations import axis_angle_matrix
from blender_addon.core.skeleton import (BONE_INDEX, CONTACT_INDICES, CONTACT_SITES, OFFSETS, PARENTS, bone_lengths,
                                         forward_kinematics, local_from_world, standing_pose)
from trainer import ik_styles
from trainer.clip import Clip

PAWS = {s: ik.LEG_CHAINS[s] for s in CONTACT_SITES}


def perturbed_poses(frames: int, seed: int = 0, degrees: float = 12.0, root_speed: float = 0.0):
    """Standing poses with every joint turned a little at random (FK-consistent), the root
    optionally walking along +Z."""
    rng = np.random.default_rng(seed)
    _, rotations = standing_pose()
    local = np.repeat(local_from_world(rotations)[None], frames, 0)
    turn = axis_angle_matrix(rng.normal(size=(frames, len(PARENTS), 3)),
                             np.radians(rng.uniform(0, degrees, (frames, len(PARENTS)))))
    local[:, 1:] = turn[:, 1:] @ local[:, 1:]
    root = np.stack([np.zeros(frames), np.full(frames, 0.47), np.arange(frames) * root_speed / FPS], -1)
    return forward_kinematics(root, local)


def standing_frames(frames: int):
    positions, rotations = standing_pose()
    return np.repeat(positions[None], frames, 0), np.repeat(rotations[None], frames, 0)


def assert_rigid(positions, rotations):
    """Bone lengths are the skeleton's and the pose is what FK makes of its rotations."""
    lengths = np.linalg.norm(positions - positions[:, np.maximum(PARENTS, 0)], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(bone_lengths(), lengths.shape), atol=1e-9)
    fk_positions, fk_rotations = forward_kinematics(positions[:, 0], local_from_world(rotations))
    np.testing.assert_allclose(fk_positions, positions, atol=1e-9)
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, -1, -2), np.broadcast_to(np.eye(3), rotations.shape),
                               atol=1e-9)


# ---------------------------------------------------------------- leg IK

@pytest.mark.parametrize("site", CONTACT_SITES)
def test_leg_reaches_reachable_targets(site):
    """Targets that another pose of the leg reaches (with its paw rotation) are met to < 1 mm."""
    positions, rotations = perturbed_poses(64, seed=1, degrees=5)
    goal_pos, goal_rot = perturbed_poses(64, seed=2, degrees=25)
    chain = PAWS[site]
    lengths = bone_lengths()[list(chain[-3:-1])]
    stretch = np.linalg.norm(goal_pos[:, chain[-2]] - goal_pos[:, chain[-4]], axis=-1) / lengths.sum()
    shift = positions[:, chain[-4]] - goal_pos[:, chain[-4]]  # the goal leg hung from this pose's hip/arm joint
    target = goal_pos[:, chain[-1]] + shift
    solved, solved_rot = ik.solve_leg(positions, rotations, site, target, paw_rotation=goal_rot[:, chain[-2]],
                                      lead_fraction=0.0)
    error = np.linalg.norm(solved[:, chain[-1]] - target, axis=-1)
    inside = stretch < 0.985  # outside the last 1.5 % of the reach, where the soft clamp eases in
    assert inside.sum() > 40
    assert error[inside].max() < 1e-3
    np.testing.assert_allclose(solved_rot[:, chain[-2]], goal_rot[:, chain[-2]], atol=1e-9)
    assert_rigid(solved, solved_rot)
    # Nothing outside the chain moves.
    others = np.setdiff1d(np.arange(len(PARENTS)), chain)
    np.testing.assert_allclose(solved[:, others], positions[:, others], atol=1e-12)


@pytest.mark.parametrize("site", CONTACT_SITES)
def test_leg_with_shoulder_lead_reaches_nearby_targets(site):
    positions, rotations = perturbed_poses(64, seed=3, degrees=5)
    offsets = np.random.default_rng(4).uniform(-0.06, 0.06, (64, 3))
    chain = ik.LEG_CHAINS[site]
    target = positions[:, chain[-1]] + offsets
    solved, solved_rot = ik.solve_leg(positions, rotations, site, target)
    error = np.linalg.norm(solved[:, chain[-1]] - target, axis=-1)
    stretch = (np.linalg.norm(solved[:, chain[-2]] - solved[:, chain[-4]], axis=-1)
               / bone_lengths()[list(chain[-3:-1])].sum())
    inside = stretch < 0.98  # targets out of reach end at (nearly) full stretch instead
    assert inside.sum() > 32
    assert error[inside].max() < 1e-3
    assert_rigid(solved, solved_rot)


@pytest.mark.parametrize("site", CONTACT_SITES)
def test_unreachable_targets_clamp_smoothly(site):
    positions, rotations = standing_frames(5)
    chain = PAWS[site]
    top = positions[:, chain[-4]]
    target = np.stack([top[0] + [0.0, -2.0, 0.0],        # far below
                       top[1] + [0.3, 0.0, 1.0],         # far to the side
                       top[2],                           # on the hip/shoulder joint itself
                       positions[2, chain[-3]],          # on the knee
                       top[4] + [0.0, 1e-12, 0.0]])      # next to the joint
    solved, solved_rot = ik.solve_leg(positions, rotations, site, target, lead_fraction=0.0)
    assert np.isfinite(solved).all() and np.isfinite(solved_rot).all()
    assert_rigid(solved, solved_rot)
    # Far targets: the leg points at them, almost straight.
    reach = np.linalg.norm(solved[:2, chain[-2]] - solved[:2, chain[-4]], axis=-1)
    full = bone_lengths()[list(chain[-3:-1])].sum()
    assert np.all(reach > 0.99 * full) and np.all(reach <= full + 1e-12)
    aim = solved[:2, chain[-2]] - solved[:2, chain[-4]]
    wanted = (target - rotations[:, chain[-2]] @ OFFSETS[chain[-1]])[:2] - solved[:2, chain[-4]]
    cosine = np.sum(aim * wanted, -1) / np.linalg.norm(aim, axis=-1) / np.linalg.norm(wanted, axis=-1)
    assert np.all(cosine > 1 - 1e-9)


def test_reach_eases_into_full_stretch():
    """Pulling a target away past full reach moves the paw continuously (no snap)."""
    positions, rotations = standing_frames(200)
    chain = PAWS["LeftFootSite"]
    down = np.array([0.0, -1.0, 0.0])
    target = positions[:, chain[-1]] + np.linspace(0, 0.2, 200)[:, None] * down
    solved, _ = ik.solve_leg(positions, rotations, "LeftFootSite", target)
    heights = solved[:, chain[-1], 1]
    step = 0.2 / 199
    assert np.all(np.diff(heights) <= 1e-12)                      # monotone
    # A hard clamp turns the slope from -step to 0 in one frame (second difference = step).
    assert np.abs(np.diff(heights, 2)).max() < 0.3 * step


def test_straight_leg_uses_hinge():
    positions, rotations = standing_frames(1)
    chain = PAWS["LeftFootSite"]
    upper, lower = chain[0], chain[1]
    # Straighten the knee: lower bone along the upper bone.
    straight = ik.swing(positions[:, chain[2]] - positions[:, lower], positions[:, lower] - positions[:, upper])
    positions, rotations = ik.rotate_joint(positions, rotations, lower, straight)
    target = positions[:, chain[-1]] + [0.0, 0.1, 0.05]
    solved, solved_rot = ik.solve_leg(positions, rotations, "LeftFootSite", target)
    assert np.isfinite(solved).all()
    assert np.linalg.norm(solved[:, chain[-1]] - target) < 1e-3
    assert_rigid(solved, solved_rot)


def test_bend_plane_is_kept():
    """The knee stays on its side: the bend-plane normal turns only with the leg."""
    positions, rotations = standing_frames(1)
    chain = PAWS["LeftFootSite"]
    target = positions[:, chain[-1]] + [0.0, 0.08, 0.0]
    solved, _ = ik.solve_leg(positions, rotations, "LeftFootSite", target)

    def normal(p):
        a, b, c = p[0, chain[0]], p[0, chain[1]], p[0, chain[2]]
        n = np.cross(b - a, c - b)
        return n / np.linalg.norm(n)
    assert normal(solved) @ normal(positions) > 0.99
    assert solved[0, chain[1], 2] > positions[0, chain[1], 2]  # a bent hind knee comes forward


def test_batched_equals_per_frame():
    positions, rotations = perturbed_poses(12, seed=5)
    targets = {s: positions[:, BONE_INDEX[s]] + np.random.default_rng(6).uniform(-0.05, 0.05, (12, 3))
               for s in CONTACT_SITES[:3]}
    targets["RightFootSite"] = None
    offset = np.random.default_rng(7).uniform(-0.1, 0.05, (12, 3))
    turn = axis_angle_matrix(np.random.default_rng(8).normal(size=(12, 3)), np.full(12, 0.2))
    weights = np.linspace(0, 1, 12)
    batched = ik.solve_pose(positions, rotations, offset, turn, targets, weights)
    head_target = positions[:, ik.HEAD_SITE] + [0.0, -0.2, 0.05]
    batched_head = ik.reach(positions, rotations, head_target)
    for f in range(12):
        one = ik.solve_pose(positions[f], rotations[f], offset[f], turn[f],
                            {s: None if t is None else t[f] for s, t in targets.items()}, weights[f])
        np.testing.assert_allclose(one[0], batched[0][f], atol=1e-12)
        np.testing.assert_allclose(one[1], batched[1][f], atol=1e-12)
        head = ik.reach(positions[f], rotations[f], head_target[f])
        np.testing.assert_allclose(head[0], batched_head[0][f], atol=1e-12)


# ---------------------------------------------------------------- pose helpers

def test_lower_hips_keeps_planted_paws():
    positions, rotations = perturbed_poses(20, seed=9, degrees=4)
    drop = np.linspace(0.0, 0.15, 20)
    lowered, lowered_rot = ik.lower_hips(positions, rotations, drop)
    np.testing.assert_allclose(lowered[:, 0, 1], positions[:, 0, 1] - drop, atol=1e-12)
    np.testing.assert_allclose(lowered[:, CONTACT_INDICES], positions[:, CONTACT_INDICES], atol=1e-3)
    assert_rigid(lowered, lowered_rot)


def test_solve_pose_weights_ramp():
    positions, rotations = perturbed_poses(5, seed=10)
    weights = np.array([0.0, 0.25, 0.5, 1.0, 0.0])
    full = ik.solve_pose(positions, rotations, [0.0, -0.1, 0.0], leg_targets={s: None for s in CONTACT_SITES})
    ramped = ik.solve_pose(positions, rotations, [0.0, -0.1, 0.0], leg_targets={s: None for s in CONTACT_SITES},
                           weights=weights)
    for f in (0, 4):  # weight 0: the input, bit for bit
        assert np.array_equal(ramped[0][f], positions[f]) and np.array_equal(ramped[1][f], rotations[f])
    assert np.array_equal(ramped[0][3], full[0][3])
    np.testing.assert_allclose(ramped[0][2, 0, 1], positions[2, 0, 1] - 0.05, atol=1e-12)
    assert_rigid(*ramped)


def test_reach_head_target():
    positions, rotations = standing_frames(3)
    target = np.array([[0.0, 0.3, 0.6], [0.1, 0.1, 0.5], [-0.1, 0.45, 0.7]])
    reached, reached_rot = ik.reach(positions, rotations, target)
    assert np.linalg.norm(reached[:, ik.HEAD_SITE] - target, axis=-1).max() < 1e-3
    assert_rigid(reached, reached_rot)
    # The hips and hind legs are not part of the chain.
    hind = [BONE_INDEX[n] for n in ("Hips", "LeftUpLeg", "LeftFootSite", "RightFootSite", "Tail1Site")]
    np.testing.assert_allclose(reached[:, hind], positions[:, hind], atol=1e-12)


def test_reach_about_one_axis_stays_in_its_plane():
    """Turns only about the lateral axis (off_axis 0) keep every joint in its sagittal plane."""
    positions, rotations = standing_frames(2)
    target = np.array([[0.0, 0.05, 0.55], [0.0, 0.3, 0.62]])
    nodded, nodded_rot = ik.reach(positions, rotations, target, axis=[1.0, 0.0, 0.0], off_axis=0.0, iterations=20)
    np.testing.assert_allclose(nodded[..., 0], positions[..., 0], atol=1e-12)
    assert np.abs(nodded[:, ik.HEAD_SITE, 1:] - target[:, 1:]).max() < 0.02  # as close as the plane allows
    assert_rigid(nodded, nodded_rot)


def test_look_at_points_the_head():
    positions, rotations = standing_frames(2)
    direction = np.array([[1.0, -0.2, 0.3], [-0.5, -1.0, 0.5]])
    looked, looked_rot = ik.look_at(positions, rotations, direction)
    head = looked[:, ik.HEAD_SITE] - looked[:, BONE_INDEX["Head"]]
    cosine = np.sum(head * direction, -1) / np.linalg.norm(head, axis=-1) / np.linalg.norm(direction, axis=-1)
    np.testing.assert_allclose(cosine, 1.0, atol=1e-9)
    assert_rigid(looked, looked_rot)


# ---------------------------------------------------------------- styles

def ramp_frames(frames: int, rise: int = 24):
    return ik_styles.ramp(frames, 0, frames, rise, rise)


def paw_error(new_positions, positions, sites):
    idx = [BONE_INDEX[s] for s in sites]
    return np.linalg.norm(new_positions[:, idx] - positions[:, idx], axis=-1).max()


def test_ramp_shape():
    r = ik_styles.ramp(100, 10, 90, 20, 30)
    assert r[:11].max() == 0 and r[89:].max() == 0 and r[30:60].min() == 1
    assert np.all(np.diff(r[10:31]) >= 0) and np.all(np.diff(r[59:90]) <= 0)


def test_sneak_pose():
    positions, rotations = perturbed_poses(80, seed=11, degrees=3, root_speed=0.8)
    intensity = ramp_frames(80)
    sneaky, sneaky_rot = ik_styles.sneak_pose(positions, rotations, intensity)
    assert paw_error(sneaky, positions, CONTACT_SITES) < 0.01
    np.testing.assert_allclose(sneaky[:, 0, 1], positions[:, 0, 1] - ik_styles.SNEAK_DEPTH * intensity, atol=1e-12)
    head = ik.HEAD_SITE
    assert np.all(sneaky[intensity == 1, head, 1] < positions[intensity == 1, head, 1] - 0.15)
    assert_rigid(sneaky, sneaky_rot)
    for f in (0, -1):
        assert np.array_equal(sneaky[f], positions[f]) and np.array_equal(sneaky_rot[f], rotations[f])


def test_eat_pose():
    positions, rotations = perturbed_poses(60, seed=12, degrees=3)
    intensity = ramp_frames(60)
    eating, eating_rot, miss = ik_styles.eat_pose(positions, rotations, intensity)
    assert miss.max() < ik_styles.EAT_TOLERANCE
    full = intensity == 1
    assert np.all(eating[full, ik.HEAD_SITE, 1] < 0.02)
    assert paw_error(eating, positions, ik_styles.FRONT_PAWS) < 0.01
    assert paw_error(eating, positions, ik_styles.HIND_PAWS) < 0.01
    assert_rigid(eating, eating_rot)
    assert np.array_equal(eating[0], positions[0]) and np.array_equal(eating_rot[-1], rotations[-1])


def test_sneak_keeps_the_nose_off_the_floor():
    positions, rotations = standing_frames(30)
    # A dog sniffing: the neck and head nodded down until the nose is 6 cm above the floor.
    positions, rotations = ik.reach(positions, rotations, positions[:, ik.HEAD_SITE] * [1, 0, 1] + [0, 0.06, 0])
    floor = ik_styles.ground_height(positions)
    sneaky, _ = ik_styles.sneak_pose(positions, rotations, np.ones(30))
    assert np.all(sneaky[:, ik.HEAD_SITE, 1] >= floor + ik_styles.SNEAK_NOSE_CLEARANCE - 1e-3)
    assert paw_error(sneaky, positions, CONTACT_SITES) < 0.01


def test_styles_use_the_floor_under_the_paws():
    """A dog on a 0.75 m platform eats from the platform, not from y = 0."""
    positions, rotations = perturbed_poses(60, seed=16, degrees=3)
    positions = positions + [0.0, 0.75, 0.0]
    floor = ik_styles.ground_height(positions)
    np.testing.assert_allclose(floor, positions[:, CONTACT_INDICES, 1].min(-1).mean(), atol=0.02)
    eating, _, miss = ik_styles.eat_pose(positions, rotations, ramp_frames(60))
    assert miss.max() < ik_styles.EAT_TOLERANCE
    assert np.abs(eating[ramp_frames(60) == 1, ik.HEAD_SITE, 1] - floor[ramp_frames(60) == 1]).max() < 0.02
    raised, _ = ik_styles.hydrate_pose(positions, rotations, ramp_frames(60))
    assert np.all(raised[ramp_frames(60) == 1, BONE_INDEX["LeftFootSite"], 1] > 0.75 + 0.2)


def test_hydrate_pose():
    positions, rotations = perturbed_poses(60, seed=13, degrees=3)
    intensity = ramp_frames(60)
    raised, raised_rot = ik_styles.hydrate_pose(positions, rotations, intensity)
    assert paw_error(raised, positions, ("LeftHandSite", "RightHandSite", "RightFootSite")) < 0.01
    full = intensity == 1
    paw = raised[full, BONE_INDEX["LeftFootSite"]]
    hips = raised[full, 0]
    assert np.all(paw[:, 1] > 0.2)                                   # lifted ...
    assert np.all(paw[:, 0] - hips[:, 0] > 0.2)                      # ... out to the left ...
    assert np.all(np.abs(paw[:, 2] - hips[:, 2]) < 0.15)             # ... beside the hips
    np.testing.assert_allclose(raised[full, 0, 1], positions[full, 0, 1] - ik_styles.HYDRATE_DROP, atol=1e-9)
    assert_rigid(raised, raised_rot)
    assert np.array_equal(raised[0], positions[0])


def labelled_clip(idle_seconds: float = 4.0, move_seconds: float = 4.0) -> Clip:
    """Standing still, then walking at 0.8 m/s, with one-hot idle/move labels."""
    idle, move = int(idle_seconds * FPS), int(move_seconds * FPS)
    still = perturbed_poses(idle, seed=14, degrees=2)
    walking = perturbed_poses(move, seed=15, degrees=2, root_speed=0.8)
    labels = np.zeros((idle + move, NUM_STYLES))
    labels[:idle, STYLE_INDEX["idle"]] = 1
    labels[idle:, STYLE_INDEX["move"]] = 1
    positions = np.concatenate([still[0], walking[0]])
    return Clip("synthetic", positions, np.concatenate([still[1], walking[1]]), labels, source="mocap")


def test_style_segment_labels_follow_the_ramp():
    clip = labelled_clip()
    out = ik_styles.style_segment(clip, "sneak", 300, 420, np.random.default_rng(0))
    first, last = out.meta["frames"]
    assert (first, last) == (270, 450) and out.frames == 180 and out.source == "ik:sneak"
    sneak = out.styles[:, STYLE_INDEX["sneak"]]
    np.testing.assert_allclose(out.styles.sum(-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(out.styles[:, STYLE_INDEX["move"]], 1 - sneak, atol=1e-12)
    drop = clip.positions[first:last, 0, 1] - out.positions[:, 0, 1]
    np.testing.assert_allclose(drop, sneak * ik_styles.SNEAK_DEPTH * out.meta["scale"], atol=1e-12)
    assert sneak[:31].max() == 0 and sneak[-31:].max() == 0 and sneak.max() == 1
    untouched = sneak == 0
    assert np.array_equal(out.positions[untouched], clip.positions[first:last][untouched])


def test_synthesize_styles(monkeypatch):
    clip = labelled_clip(idle_seconds=8, move_seconds=8)
    monkeypatch.setattr(ik_styles, "STYLE_SHARE", dict.fromkeys(ik_styles.SYNTHETIC_STYLES, 1.0))
    out = ik_styles.synthesize_styles(clip, clip.styles, np.random.default_rng(1))
    sources = {o.source for o in out}
    assert sources == {"ik:sneak", "ik:eat", "ik:hydrate"}
    for o in out:
        style = o.source.split(":")[1]
        first, last = o.meta["frames"]
        start, stop = o.meta["segment"]
        assert o.name.startswith("synthetic~" + style) and stop - start >= 1.5 * FPS
        base = clip.styles[start, :]
        assert base[STYLE_INDEX["move"] if style == "sneak" and start >= 8 * FPS else STYLE_INDEX["idle"]] == 1
        assert o.styles[:, STYLE_INDEX[style]].max() == 1
        assert_rigid(o.positions, o.rotations)
        planted = ("LeftHandSite", "RightHandSite", "RightFootSite") if style == "hydrate" else CONTACT_SITES
        assert paw_error(o.positions, clip.positions[first:last], planted) < 0.01
    seconds = {s: sum(o.meta["segment"][1] - o.meta["segment"][0] for o in out if o.source == "ik:" + s) / FPS
               for s in ik_styles.SYNTHETIC_STYLES}
    assert seconds["sneak"] >= 15 and seconds["eat"] >= 7.5 and seconds["hydrate"] >= 7.5
    assert ik_styles.synthesize_styles(clip, None, np.random.default_rng(1)) == []


def test_synthesize_drops_segments_it_cannot_hold(monkeypatch):
    clip = labelled_clip(idle_seconds=8, move_seconds=8)
    monkeypatch.setattr(ik_styles, "STYLE_SHARE", dict.fromkeys(ik_styles.SYNTHETIC_STYLES, 1.0))
    made = ik_styles.synthesize_styles(clip, clip.styles, np.random.default_rng(1))
    assert all(o.meta["paw_error_m"] <= ik_styles.PLANT_TOLERANCE for o in made)
    assert all(o.meta["floor_penetration_m"] <= ik_styles.FLOOR_TOLERANCE for o in made)
    monkeypatch.setattr(ik_styles, "PLANT_TOLERANCE", -1.0)
    assert ik_styles.synthesize_styles(clip, clip.styles, np.random.default_rng(1)) == []


def test_unknown_style_is_refused():
    with pytest.raises(ValueError, match="not a synthetic style"):
        ik_styles.style_segment(labelled_clip(), "dance", 10, 200)


# ---------------------------------------------------------------- real mocap (skipped without it)

def mocap_dir() -> Path:
    here = Path(__file__).resolve().parents[1]
    return Path(os.environ.get("MANN_MOCAP_DIR", here.parent / "shared" / "data" / "mann_dog_mocap"))


@pytest.mark.slow
def test_styles_on_real_mocap():
    directory = mocap_dir()
    if not directory.is_dir() or not any(directory.glob("*.bvh")):
        pytest.skip(f"the MANN dog mocap is not at {directory} (set MANN_MOCAP_DIR)")
    bvh = pytest.importorskip("trainer.bvh")
    clip = bvh.read_bvh(sorted(directory.glob("*.bvh"))[0])
    # Crude labels (the real ones come from trainer.labels): still and standing = idle, else move.
    speed = np.linalg.norm(np.gradient(clip.positions[:, 0, [0, 2]], axis=0), axis=-1) * FPS
    labels = np.zeros((clip.frames, NUM_STYLES))
    labels[np.arange(clip.frames), np.where(speed < 0.25, STYLE_INDEX["idle"], STYLE_INDEX["move"])] = 1
    labels[clip.positions[:, 0, 1] < 0.3] = np.eye(NUM_STYLES)[STYLE_INDEX["sit"]]
    out = ik_styles.synthesize_styles(clip, labels, np.random.default_rng(2))
    assert {o.source for o in out} == {"ik:sneak", "ik:eat", "ik:hydrate"}
    for o in out:
        first, last = o.meta["frames"]
        base = clip.positions[first:last]
        lengths = np.linalg.norm(o.positions - o.positions[:, np.maximum(PARENTS, 0)], axis=-1)
        base_lengths = np.linalg.norm(base - base[:, np.maximum(PARENTS, 0)], axis=-1)
        np.testing.assert_allclose(lengths, base_lengths, atol=1e-9)
        planted = ("LeftHandSite", "RightHandSite", "RightFootSite") if o.source == "ik:hydrate" else CONTACT_SITES
        if o.source == "ik:eat":
            planted = ik_styles.FRONT_PAWS + ik_styles.HIND_PAWS
            assert o.meta["head_out_of_reach_frames"] == 0 and o.meta["head_miss_m"] < ik_styles.EAT_TOLERANCE
        assert paw_error(o.positions, base, planted) < 0.01
        assert o.meta["floor_penetration_m"] <= ik_styles.FLOOR_TOLERANCE
        assert np.isfinite(o.positions).all()
