"""Post-processing (blender_addon.core.postprocess): paw locking, release, terrain, rigidity,
and that it never feeds back into the network's rollout."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from blender_addon.core import axes, ik, postprocess, skeleton
from blender_addon.core.engine import load_engine
from blender_addon.core.mann_model import write_stand_in_model
from blender_addon.core.model_files import _stand_in_statistics
from blender_addon.core.rollout import synthesize
from blender_addon.core.timeline import Timeline
from trainer import motion_metrics

FPS = 60.0
SITES = skeleton.CONTACT_INDICES
# The predicted contact alone drives the locks (no paw is "touching" by its height).
CONTACT_ONLY = dataclasses.replace(postprocess.DEFAULT_SETTINGS, touch_height=-1.0)


def gliding(frames: int, speed: float, start=(0.0, 0.0, 0.0)):
    """The standing pose gliding along the network's +Z at `speed` m/s, paws and all (so every
    paw slides): positions, rotations, root (network frame)."""
    stand_pos, stand_rot = skeleton.standing_pose()
    shift = np.zeros((frames, 3))
    shift[:, 2] = np.arange(frames) * speed / FPS
    shift += start
    positions = stand_pos[None] + shift[:, None]
    rotations = np.repeat(stand_rot[None], frames, 0)
    root = shift.copy()
    root[:, 1] = start[1]
    return positions, rotations, root


def assert_rigid(positions, rotations):
    assert motion_metrics.bone_length_error(axes.to_blender(positions)) < 1e-9
    fk, _ = skeleton.forward_kinematics(positions[:, 0], skeleton.local_from_world(rotations))
    assert np.abs(fk - positions).max() < 1e-9


def test_planted_paws_stay_within_a_centimetre_while_locked():
    positions, rotations, root = gliding(40, speed=0.15)
    contacts = np.ones((40, 4))
    done = postprocess.post_process(positions, rotations, contacts, root)
    locked = done.lock_weight == 1.0
    assert locked.mean() > 0.8, "paws in contact all along should be locked nearly all along"
    for k, site in enumerate(SITES):
        frames = np.flatnonzero(locked[:, k])
        touchdown = done.positions[frames[0], site]
        drift = np.linalg.norm(done.positions[frames, site] - touchdown, axis=-1)
        assert drift.max() < 0.01, f"{skeleton.CONTACT_SITES[k]} moved {drift.max() * 100:.1f} cm while locked"
        # ... while the input paw slid 10 cm.
        assert np.linalg.norm(positions[frames[-1], site] - positions[frames[0], site]) > 0.08
    assert_rigid(done.positions, done.rotations)
    # The body itself is untouched on flat ground.
    np.testing.assert_allclose(done.positions[:, 0], positions[:, 0], atol=1e-12)


def test_a_locked_paw_releases_without_a_jump():
    frames = 60
    positions, rotations, root = gliding(frames, speed=0.1)
    contacts = np.zeros((frames, 4))
    contacts[:30] = 1.0
    done = postprocess.post_process(positions, rotations, contacts, root, settings=CONTACT_ONLY)
    for k, site in enumerate(SITES):
        paw = done.positions[:, site]
        step = np.linalg.norm(np.diff(paw, axis=0), axis=-1)
        assert step.max() < 0.012, f"{skeleton.CONTACT_SITES[k]} jumps {step.max() * 100:.1f} cm in one frame"
        accel = np.linalg.norm(np.diff(paw, 2, axis=0), axis=-1) * FPS * FPS
        assert accel.max() < 30.0, f"{skeleton.CONTACT_SITES[k]} accelerates at {accel.max():.0f} m/s^2"
        # The paw lifts as it catches up (never through the ground) and ends exactly as animated.
        assert paw[:, 1].min() >= min(positions[:, site, 1].min(), 0.0) - 1e-9
        assert paw[30:45, 1].max() > positions[30, site, 1] + 0.005
        released = np.flatnonzero(done.lock_weight[30:, k] == 0) + 30
        assert len(released) and released[0] > 31
        np.testing.assert_allclose(done.positions[released[0]:, site], positions[released[0]:, site], atol=1e-12)
    assert_rigid(done.positions, done.rotations)


def test_a_lock_lets_go_when_the_animation_runs_away():
    """Contact says planted but the animated paw glides off: the lock releases before the leg
    overstretches, and re-locks further on."""
    frames = 120
    positions, rotations, root = gliding(frames, speed=1.0)
    done = postprocess.post_process(positions, rotations, np.ones((frames, 4)), root)
    for k, site in enumerate(SITES):
        w = done.lock_weight[:, k]
        assert np.any(w < 1.0) and np.any(w == 1.0)
        gap = np.linalg.norm(done.positions[:, site] - positions[:, site], axis=-1)
        assert gap.max() < postprocess.DEFAULT_SETTINGS.max_drift + 0.05
        step = np.linalg.norm(np.diff(done.positions[:, site], axis=0), axis=-1)
        assert step.max() < 0.06  # catching up, never teleporting
    assert_rigid(done.positions, done.rotations)


def test_a_landing_paw_comes_down_onto_its_lock_instead_of_skidding_in():
    """The network's paws often land moving fast, low over the ground; the post-processed paw
    decelerates smoothly along its path and sets down, so it slides far less (thesis metric)."""
    frames, site = 50, "LeftFootSite"
    k = skeleton.CONTACT_SITES.index(site)
    positions, rotations, root = gliding(frames, speed=0.0)
    start = positions[0, SITES[k]]
    t = np.arange(frames) / FPS
    # The paw swings forward at 1 m/s from frame 8, descending from 4 cm to the ground at frame 20,
    # and skids on to a stop over 12 frames.
    speed = np.where(t < 8 / FPS, 0.0, np.where(t < 20 / FPS, 1.0, np.maximum(1.0 - 5.0 * (t - 20 / FPS), 0.0)))
    target = np.repeat(start[None], frames, 0)
    target[:, 2] += np.cumsum(speed) / FPS - 0.12
    target[:, 1] = start[1] + np.clip(0.04 * (20 - np.arange(frames)) / 8, 0.0, 0.04)
    positions, rotations = ik.solve_leg(positions, rotations, site, target)
    contacts = np.zeros((frames, 4))
    contacts[:, k] = np.clip((np.arange(frames) - 18) / 4, 0, 1)  # the contact lags the touch-down
    done = postprocess.post_process(positions, rotations, contacts, root, settings=CONTACT_ONLY)
    paw, before = done.positions[:, SITES[k]], positions[:, SITES[k]]
    step = np.linalg.norm(np.diff(paw, axis=0), axis=-1)
    assert step.max() <= np.linalg.norm(np.diff(before, axis=0), axis=-1).max() + 1e-6  # never faster than animated
    accel = np.linalg.norm(np.diff(paw, 2, axis=0), axis=-1) * FPS * FPS
    assert accel.max() < 60.0
    locked = np.flatnonzero(done.lock_weight[:, k] == 1.0)
    assert len(locked) > 10 and np.ptp(paw[locked], axis=0).max() < 1e-6

    def slide(p):  # (Blender's horizontal is x, y) heights above the paw's resting height (1.5 cm)
        return motion_metrics.sliding(axes.to_blender(p)[:, None], FPS, (p[:, None, 1] - start[1])).sum()
    assert slide(paw) < 0.5 * slide(before)


def test_a_paw_skidding_on_the_ground_is_locked_whatever_the_predicted_contact():
    """All four paws glide along the ground (1.5 cm up) at 0.8 m/s; the network says no contact."""
    positions, rotations, root = gliding(60, speed=0.8)
    no_contact = np.zeros((60, 4))
    done = postprocess.post_process(positions, rotations, no_contact, root)
    assert (done.lock_weight == 1.0).mean() > 0.3  # between steps (every max_drift of glide)
    ignored = postprocess.post_process(positions, rotations, no_contact, root, settings=CONTACT_ONLY)
    assert not ignored.lock_weight.any()

    def slide(p):
        sites = axes.to_blender(p[:, SITES])
        return motion_metrics.sliding(sites, FPS, p[:, SITES, 1] - root[:, None, 1]).sum(axis=1).mean()
    assert slide(done.positions) < 0.3 * slide(positions)
    lifted = positions.copy()
    lifted[:, :, 1] += 0.05  # the same glide 5 cm higher is a swing, not a skid
    assert not postprocess.post_process(lifted, rotations, no_contact, root).lock_weight.any()
    assert_rigid(done.positions, done.rotations)


def step_terrain(x, y):
    """Blender terrain: a 0.3 m step for y < -5 (the network's z > 5)."""
    return np.where(np.asarray(y) < -5.0, 0.3, 0.0)


def test_the_terrain_lifts_the_skeleton():
    positions, rotations, root = gliding(30, speed=0.0, start=(0.0, 0.0, 6.0))  # Blender y = -6: on the step
    done = postprocess.post_process(positions, rotations, np.zeros((30, 4)), root, ground_height=step_terrain)
    np.testing.assert_allclose(done.positions, positions + [0.0, 0.3, 0.0], atol=1e-6)
    np.testing.assert_allclose(done.root_position[:, 1], 0.3)
    assert_rigid(done.positions, done.rotations)
    # Off the step (Blender y = +6) nothing moves.
    positions, rotations, root = gliding(30, speed=0.0, start=(0.0, 0.0, -6.0))
    done = postprocess.post_process(positions, rotations, np.zeros((30, 4)), root, ground_height=step_terrain)
    np.testing.assert_allclose(done.positions, positions, atol=1e-6)


def slope(x, y):
    """Blender terrain rising 0.25 m per metre toward -Y (ahead of a wolf facing the network's +Z)."""
    return -0.25 * np.asarray(y, dtype=np.float64)


def test_on_a_slope_the_body_pitches_and_every_paw_keeps_its_clearance():
    positions, rotations, root = gliding(20, speed=0.0, start=(0.0, 0.0, 1.0))
    done = postprocess.post_process(positions, rotations, np.zeros((20, 4)), root, ground_height=slope)
    ground = postprocess.network_ground(slope)
    clearance = positions[:, SITES, 1]
    after = done.positions[:, SITES, 1] - ground(done.positions[:, SITES][..., [0, 2]])
    assert np.abs(after - clearance).max() < 0.01
    neck = postprocess.NECK
    neck_clearance = done.positions[:, neck, 1] - ground(done.positions[:, neck, [0, 2]])
    assert np.abs(neck_clearance - positions[:, neck, 1]).max() < 0.02
    hips = done.positions[:, 0]
    assert np.allclose(hips[:, 1] - ground(hips[:, [0, 2]]), positions[:, 0, 1], atol=1e-6)
    assert_rigid(done.positions, done.rotations)


def test_no_ground_under_the_wolf_means_the_path_height():
    positions, rotations, root = gliding(30, speed=0.2)
    contacts = np.ones((30, 4))
    flat = postprocess.post_process(positions, rotations, contacts, root)
    nowhere = postprocess.post_process(positions, rotations, contacts, root,
                                       ground_height=lambda x, y: np.full(np.shape(x), np.nan))
    np.testing.assert_allclose(nowhere.positions, flat.positions, atol=1e-9)


def test_the_input_arrays_are_left_alone():
    positions, rotations, root = gliding(30, speed=0.2)
    copies = positions.copy(), rotations.copy(), root.copy()
    postprocess.post_process(positions, rotations, np.ones((30, 4)), root)
    for a, b in zip((positions, rotations, root), copies):
        np.testing.assert_array_equal(a, b)


@pytest.fixture(scope="module")
def walking_stand_in(tmp_path_factory):
    path = tmp_path_factory.mktemp("models") / "walking_stand_in.onnx"
    write_stand_in_model(path, seed=3, experts=4, hidden=64, **_stand_in_statistics())
    return load_engine(path)


def test_post_processing_never_feeds_back_into_the_network(walking_stand_in):
    timeline = Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -2.0, 0.0], [1.5, -3.5, 0.0], [3.0, -4.0, 0.0]]))
    raw, = synthesize(walking_stand_in, [timeline], post_process=False)
    done, = synthesize(walking_stand_in, [timeline])
    np.testing.assert_array_equal(done.contacts, raw.contacts)
    np.testing.assert_array_equal(done.root_rotation, raw.root_rotation)
    np.testing.assert_allclose(done.positions[:, 0], raw.positions[:, 0], atol=1e-12)
    assert np.abs(done.positions - raw.positions).max() > 1e-4, "post-processing should have moved the paws"
    # The same pass applied afterwards gives the same motion (at the network's 60 Hz).
    after = postprocess.post_process_motion(raw)
    assert np.abs(after.positions - done.positions).max() < 1e-9
    # On terrain the rollout is the same too; only the pose follows the ground.
    hill, = synthesize(walking_stand_in, [timeline], ground_height=lambda x, y: 0.2 + 0.0 * np.asarray(x))
    np.testing.assert_array_equal(hill.contacts, raw.contacts)
    np.testing.assert_allclose(hill.positions[:, 0, 2], raw.positions[:, 0, 2] + 0.2, atol=1e-9)


@pytest.mark.parametrize("fps", [24, 30])
def test_post_processed_motion_is_rigid_at_any_frame_rate(walking_stand_in, fps):
    timeline = Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -2.0, 0.0], [1.5, -3.5, 0.4]]))
    m, = synthesize(walking_stand_in, [timeline], fps=fps, ground_height=lambda x, y: 0.1 * np.asarray(x))
    assert motion_metrics.bone_length_error(m.positions) < 1e-6
    from blender_addon.core.rotations import matrix_from_quat
    offsets = axes.to_blender(skeleton.OFFSETS)
    rot = matrix_from_quat(m.rotations)
    parents = skeleton.PARENTS[1:]
    predicted = m.positions[:, parents] + np.einsum("fjab,jb->fja", rot[:, parents], offsets[1:])
    assert np.abs(predicted - m.positions[:, 1:]).max() < 1e-6
