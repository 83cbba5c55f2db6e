"""Training samples agree with the run-time conventions (no mocap needed: synthetic clips)."""
import numpy as np
import pytest

from blender_addon.core import skeleton
from blender_addon.core.control_signal import ground3, root_matrix, to_world, turn, yaw_between
from blender_addon.core.features import FPS, NUM_STYLES, decode_input, decode_output
from trainer.clip import Clip, mirror_clip, root_trajectory
from blender_addon.core.features import CONTACT_HEIGHT
from trainer.dataset import Dataset, FeatureOptions, clip_features, contact_labels


def walking_in_a_circle(frames=300, radius=2.0, speed=1.0):
    """The standing pose carried around a circle, with a swinging tail (a synthetic clip)."""
    t = np.arange(frames) / FPS
    angle = speed * t / radius
    centre = np.stack([radius * (1 - np.cos(angle)), np.zeros(frames), radius * np.sin(angle)], -1)
    yaw = angle  # facing the tangent: starts toward +Z, turning toward +X
    c, s = np.cos(yaw), np.sin(yaw)
    turn_m = np.zeros((frames, 3, 3))
    turn_m[:, 0, 0], turn_m[:, 0, 2], turn_m[:, 1, 1], turn_m[:, 2, 0], turn_m[:, 2, 2] = c, s, 1, -s, c
    pos, rot = skeleton.standing_pose()
    local = np.repeat(skeleton.local_from_world(rot)[None], frames, 0)
    local[:, 0] = turn_m @ rot[0]
    wag = np.zeros((frames, 3))
    wag[:, 1] = 0.4 * np.sin(2 * np.pi * t)
    from blender_addon.core.rotations import euler_zxy_matrix
    local[:, skeleton.BONE_INDEX["Tail"]] = local[:, skeleton.BONE_INDEX["Tail"]] @ euler_zxy_matrix(np.degrees(wag))
    positions, rotations = skeleton.forward_kinematics(centre + [0, pos[0, 1], 0], local)
    return Clip("circle", positions, rotations)


def test_consecutive_samples_agree():
    x, y, _ = clip_features(walking_in_a_circle())
    traj, bones = decode_input(x)
    out = decode_output(y)
    assert np.abs(out.traj.pos[:, 0]).max() < 1e-12  # sample 0 of Y is the new root itself
    assert np.allclose(traj.pos[1:, 6:], out.traj.pos[:-1]) and np.allclose(traj.dir[1:, 6:], out.traj.dir[:-1])
    assert np.allclose(bones.pos[1:], out.bones.pos[:-1], atol=1e-6)
    assert np.allclose(bones.vel[1:], out.bones.vel[:-1], atol=1e-4)


@pytest.mark.parametrize("root_smoothing", [2.0, 12.0])
def test_the_run_time_update_reproduces_the_clip_from_true_outputs(root_smoothing):
    """Decoding Y(t) with the engine's own root and pose updates lands on frame t + 1."""
    clip = walking_in_a_circle()
    options = FeatureOptions(root_smoothing=root_smoothing)
    root, facing = root_trajectory(clip, root_smoothing, options.root_keeps_bends)
    _, y, _ = clip_features(clip, options)
    out = decode_output(y.astype(np.float64))
    t = np.arange(1, clip.frames - 1)
    new_root = root[t] + to_world(out.root[:, [0, 2]] / FPS, facing[t])
    new_facing = turn(facing[t], out.root[:, 1] / FPS)
    assert np.abs(new_root - root[t + 1]).max() < 1e-5
    assert np.abs(new_facing - facing[t + 1]).max() < 1e-5
    world = out.bones.pos @ np.swapaxes(root_matrix(facing[t]), -1, -2) + ground3(root[t])[:, None]
    assert np.abs(world - clip.positions[t + 1]).max() < 1e-5
    # Walking forward: positive forward speed near 1 m/s, turning toward +X (positive yaw rate).
    assert np.median(out.root[:, 2]) == pytest.approx(1.0, abs=0.05)
    assert np.median(out.root[:, 1]) == pytest.approx(0.5, abs=0.05)


def test_a_smoother_root_leaves_the_hips_sway_to_the_bones():
    """Hips swaying 3 cm sideways at 2 Hz on a straight walk: the default root keeps the sway, a
    root smoothed over 12 frames (0.2 s) leaves it to the bones, and either stays on the path at
    the clip's ends (reflected through them, not pulled back)."""
    frames, t = 240, np.arange(240) / FPS
    pos, rot = skeleton.standing_pose()
    sway = 0.03 * np.sin(2 * np.pi * 2.0 * t)
    positions = pos[None] + np.stack([sway, np.zeros(frames), 1.5 * t], -1)[:, None]
    clip = Clip("sway", positions, np.repeat(rot[None], frames, 0))
    for smoothing, kept in ((2.0, (0.8, 1.0)), (12.0, (0.0, 0.05))):
        root, _ = root_trajectory(clip, smoothing)
        middle = slice(40, frames - 40)
        assert kept[0] < np.abs(root[middle, 0]).max() / 0.03 < kept[1], smoothing
        assert np.abs(root[[0, -1], 1] - positions[[0, -1], 0, 2]).max() < 1e-3, smoothing  # on the path
        x, _, _ = clip_features(clip, FeatureOptions(root_smoothing=smoothing))
        hips = decode_input(x)[1].pos[:, 0, 0]  # the hips' sideways offset from the root (a frame before)
        assert np.abs(hips[middle]).max() > (0.02 if smoothing > 2 else 0.0)


def test_a_smoother_future_leaves_the_root_the_past_and_the_pose_alone():
    """future_smoothing takes the future samples (input and output) from a smoother root, seen from
    the root's own frame: their sway goes, the past samples, the pose and the root motion stay,
    and consecutive rows still agree."""
    frames, t = 240, np.arange(240) / FPS
    pos, rot = skeleton.standing_pose()
    sway = 0.03 * np.sin(2 * np.pi * 2.0 * t)
    clip = Clip("sway", pos[None] + np.stack([sway, np.zeros(frames), 1.5 * t], -1)[:, None],
                np.repeat(rot[None], frames, 0))
    (x, y, _), (xs, ys, _) = clip_features(clip), clip_features(clip, FeatureOptions(future_smoothing=12.0))
    (traj, bones), (traj_s, bones_s) = decode_input(x), decode_input(xs)
    np.testing.assert_array_equal(traj_s.pos[:, :7], traj.pos[:, :7])
    np.testing.assert_array_equal(bones_s.pos, bones.pos)
    np.testing.assert_array_equal(decode_output(ys).root, decode_output(y).root)
    # Sideways in the world (the walk keeps its facing): the sample half a second ahead.
    middle, root_x = slice(60, frames - 60), root_trajectory(clip)[0][1:-1, 0]
    swaying, smooth = (np.ptp(tr.pos[middle, 9, 0] + root_x[middle]) for tr in (traj, traj_s))
    assert swaying > 0.04 and smooth < 0.1 * swaying, (swaying, smooth)
    out = decode_output(ys)
    assert np.allclose(traj_s.pos[1:, 6:], out.traj.pos[:-1]) and np.allclose(traj_s.dir[1:, 6:], out.traj.dir[:-1])


def test_a_smoother_future_keeps_the_bends():
    """The future's smoothing keeps a circle's radius, where a plain Gaussian over as many frames
    pulls it in by about (speed x sigma)^2 / (2 radius): the bends the network learns to follow are
    the authored path's, not tighter ones."""
    radius, speed, sigma = 2.5, 1.3, 20.0
    clip = walking_in_a_circle(frames=900, radius=radius, speed=speed)
    middle = slice(150, -150)

    def radii(root):
        return np.linalg.norm(root[middle] - [radius, 0.0], axis=-1)
    exact = radii(root_trajectory(clip, 0.0)[0])
    plain = radii(root_trajectory(clip, sigma)[0])
    kept = radii(root_trajectory(clip, sigma, keep_bends=True)[0])
    pulled_in = (speed * sigma / FPS) ** 2 / (2 * radius)
    assert np.median(exact - plain) == pytest.approx(pulled_in, rel=0.1)
    assert np.abs(kept - exact).max() < 0.1 * pulled_in
    (traj, _), (traj_s, _) = (decode_input(clip_features(clip, FeatureOptions(future_smoothing=f))[0])
                              for f in (0.0, sigma))
    assert np.abs(traj_s.pos[middle, 7:] - traj.pos[middle, 7:]).max() < 0.1 * pulled_in
    # A root smoothed above the default keeps its bends too: every sample seen from it lies as on
    # the exact circle, where a pulled-in root would shrink the samples' offsets by pulled_in / radius.
    traj_exact, traj_r = (decode_input(clip_features(clip, FeatureOptions(root_smoothing=r))[0])[0] for r in (0.0, sigma))
    offsets = np.linalg.norm(traj_exact.pos[middle], axis=-1)
    assert np.abs(traj_r.pos[middle] - traj_exact.pos[middle]).max() < 0.1 * offsets.max() * pulled_in / radius


def test_travel_directions_follow_the_path_not_the_body(tmp_path):
    """future_directions "travel": the future samples point where the root goes (an authored
    path's tangent), not where the body faces; standing still they are the facing; the past
    samples keep the facing; a dataset keeps its options through save and load."""
    frames, t = 240, np.arange(240) / FPS
    pos, rot = skeleton.standing_pose()
    crab = Clip("crab", pos[None] + np.stack([0.5 * t, np.zeros(frames), 1.5 * t], -1)[:, None],
                np.repeat(rot[None], frames, 0))
    _, facing = root_trajectory(crab)
    off_facing = np.degrees(yaw_between(facing[120], np.array([0.5, 1.5]) / np.hypot(0.5, 1.5)))
    assert abs(off_facing) > 5
    options = FeatureOptions(future_directions="travel")
    (x, y, _), (xt, yt, _) = clip_features(crab), clip_features(crab, options)
    (traj, _), (traj_t, _) = decode_input(x), decode_input(xt)
    np.testing.assert_allclose(traj_t.dir[:, :7], traj.dir[:, :7])
    angle = np.degrees(yaw_between(traj.dir[60:-60, 9], traj_t.dir[60:-60, 9]))
    np.testing.assert_allclose(angle, off_facing, atol=0.5)
    assert np.allclose(traj_t.dir[1:, 6:], decode_output(yt).traj.dir[:-1])
    still = Clip("still", np.repeat(pos[None], 60, 0), np.repeat(rot[None], 60, 0))
    np.testing.assert_allclose(clip_features(still, options)[0], clip_features(still)[0], atol=1e-6)

    data = Dataset(X=xt, Y=yt, styles=np.zeros((len(xt), NUM_STYLES), np.float32), group=np.zeros(len(xt), np.int32),
                   group_names=np.array(["crab"]), source=np.zeros(len(xt), np.int8), source_names=np.array(["mocap"]),
                   features=FeatureOptions(root_smoothing=4.0, future_smoothing=12.0, future_directions="travel"))
    data.save(tmp_path / "crab.npz")
    assert Dataset.load(tmp_path / "crab.npz").features == data.features


def test_speed_is_the_path_length_over_the_next_second():
    traj, _ = decode_input(clip_features(walking_in_a_circle(frames=400))[0])
    assert np.median(traj.speed[:200, 6]) == pytest.approx(1.0, abs=0.02)


def test_mirroring_twice_is_the_identity_and_mirrors_the_turn():
    clip = walking_in_a_circle()
    twice = mirror_clip(mirror_clip(clip))
    assert np.allclose(twice.positions, clip.positions) and np.allclose(twice.rotations, clip.rotations)
    once = decode_output(clip_features(mirror_clip(clip))[1])
    assert np.median(once.root[:, 1]) == pytest.approx(-0.5, abs=0.05)  # it now turns the other way


def test_contact_labels_need_a_low_and_slow_paw():
    positions = np.zeros((3, 27, 3))
    velocities = np.zeros((3, 27, 3))
    sites = skeleton.CONTACT_INDICES
    positions[1, sites[0], 1] = CONTACT_HEIGHT + 0.001  # too high
    velocities[2, sites[1], 0] = 1.5                    # too fast
    labels = contact_labels(positions, velocities)
    assert labels.tolist() == [[1, 1, 1, 1], [0, 1, 1, 1], [1, 0, 1, 1]]
