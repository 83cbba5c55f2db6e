"""Motion-quality metrics (trainer.motion_metrics) on constructed motions with known answers."""
from __future__ import annotations

import numpy as np
import pytest

from blender_addon.core import axes, ik, skeleton
from blender_addon.core.features import NUM_STYLES, STYLE_INDEX
from blender_addon.core.rollout import Motion
from blender_addon.core.rotations import make_continuous, quat_from_matrix, yaw_matrix
from blender_addon.core.timeline import Timeline
from trainer import motion_metrics

FPS = 60.0


def motion_along(timeline: Timeline, pose=None, fps: float = FPS, shift=(0.0, 0.0)) -> Motion:
    """A Motion whose hips follow the timeline exactly (plus `shift`, Blender x, y), in a fixed
    pose (network frame, root at the origin) turned to face along the path."""
    times = np.arange(int(np.floor(timeline.duration * fps + 1e-9)) + 1) / fps
    sample = timeline.sample(times)
    positions, rotations = pose if pose is not None else skeleton.standing_pose()
    # Facing: the network's +Z along the path's direction (network ground x, z).
    direction = axes.to_network(sample.direction)
    yaw = np.arctan2(direction[:, 0], direction[:, 2])
    turn = yaw_matrix(yaw)
    local = positions - positions[skeleton.ROOT] * [1, 0, 1]
    net = np.einsum("fab,jb->fja", turn, local)
    world_rot = turn[:, None] @ rotations[None]
    root_position = np.column_stack([sample.position[:, :2] + shift, sample.position[:, 2]])  # Blender
    net = net + axes.to_network(root_position)[:, None]
    return Motion(fps=fps, times=times, root_position=root_position,
                  root_rotation=make_continuous(quat_from_matrix(axes.rotations_to_blender(turn))),
                  positions=axes.to_blender(net),
                  rotations=make_continuous(quat_from_matrix(axes.rotations_to_blender(world_rot))),
                  contacts=np.ones((len(times), 4)))


def curve() -> Timeline:
    return Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -2.0, 0.0], [1.5, -3.5, 0.0], [3.5, -3.5, 0.0], [4.5, -2.0, 0.0]]))


def styles(**weights) -> np.ndarray:
    row = np.zeros(NUM_STYLES)
    for name, value in weights.items():
        row[STYLE_INDEX[name]] = value
    return row


def test_a_path_followed_exactly_has_no_deviation_and_no_timing_error():
    timeline = curve()
    motion = motion_along(timeline)
    deviation = motion_metrics.path_deviation(motion, timeline)
    assert deviation.mean < 1e-6 and deviation.max < 1e-4
    assert deviation.mean_same_time < 1e-9
    for point in motion_metrics.timing(motion, timeline):
        assert abs(point.error) <= 1 / FPS + 1e-9 and point.reached and point.stay is None


def test_an_offset_path_deviates_by_the_offset():
    timeline = Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -3.0, 0.0], [0.0, -6.0, 0.0]]))
    motion = motion_along(timeline, shift=(0.07, 0.0))
    deviation = motion_metrics.path_deviation(motion, timeline)
    assert deviation.mean == pytest.approx(0.07, abs=1e-6)
    assert deviation.mean_same_time == pytest.approx(0.07, abs=1e-6)


def test_timing_sees_a_late_character_and_a_hold():
    timeline = Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, -4.0, 0.0]]), motion_time=[0.0, 2.0, 0.0])
    motion = motion_along(timeline)
    late = 0.3
    delayed = Motion(motion.fps, motion.times, motion.root_position, motion.root_rotation,
                     np.concatenate([np.repeat(motion.positions[:1], int(late * FPS), 0), motion.positions])[:motion.frames],
                     motion.rotations, motion.contacts)
    points = motion_metrics.timing(delayed, timeline)
    hold, passing = points[1], points[2]
    exact = motion_metrics.timing(motion, timeline)
    assert hold.hold and hold.stay > 0.8 and not passing.hold
    # Reaching the hold's point 0.3 s later shows as 0.3 s of error; on time, none (the hips come
    # HOLD_RADIUS near before the authored arrival, and so does the authored path).
    assert abs(exact[1].error) <= 1 / FPS + 1e-9 and hold.error == pytest.approx(late, abs=1.5 / FPS)


def test_a_late_arrival_at_the_end_of_an_open_path_is_timed_as_a_stop():
    """The hips stand ever closer to the last point once there: its timing is the arrival, not
    the closest approach (which could come any time after)."""
    timeline = Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, -4.0, 0.0]]))
    motion = motion_along(timeline)
    late, settle = 0.3, 1.0
    positions = np.concatenate([np.repeat(motion.positions[:1], int(late * FPS), 0), motion.positions,
                                np.repeat(motion.positions[-1:], int(settle * FPS), 0)])
    # The same, but halting 3 cm short and creeping the last 3 cm over the settling second: its
    # closest approach comes at the very end.
    short = 0.03
    hips_y = positions[:, motion_metrics.HIPS, 1]
    offset = np.maximum(0.0, (-4.0 + short) - hips_y)
    offset[-int(settle * FPS):] = np.linspace(short, 0.0, int(settle * FPS))
    creeping = positions + offset[:, None, None] * [0.0, 1.0, 0.0]
    frames = len(positions)
    times = np.arange(frames) / FPS
    for pose in (positions, creeping):
        moved = Motion(FPS, times, np.resize(motion.root_position, (frames, 3)),
                       np.resize(motion.root_rotation, (frames, 4)), pose,
                       np.resize(motion.rotations, (frames,) + motion.rotations.shape[1:]), np.ones((frames, 4)))
        end = motion_metrics.timing(moved, timeline)[-1]
        assert end.reached and end.error == pytest.approx(late, abs=1.5 / FPS)


def test_a_sliding_paw_gives_the_expected_sliding():
    frames = 31
    sites = np.zeros((frames, 3, 3))
    sites[:, :, 0] = np.arange(frames)[:, None] * 0.5 / FPS  # all three slide along x at 0.5 m/s
    heights = np.array([0.0, 0.0125, 0.03])
    sites[:, :, 2] = heights
    s = motion_metrics.sliding(sites, FPS, np.broadcast_to(heights, (frames, 3)))
    np.testing.assert_allclose(s[1:, 0], 0.5)                         # on the ground: the full speed
    np.testing.assert_allclose(s[1:, 1], 0.5 * (2 - np.sqrt(2)))      # half of H up: weight 2 - 2^0.5
    np.testing.assert_allclose(s[1:, 2], 0.0)                         # above H: nothing
    # Vertical motion does not count.
    lifting = np.zeros((frames, 1, 3))
    lifting[:, 0, 2] = np.arange(frames) * 0.001
    assert np.all(motion_metrics.sliding(lifting, FPS, np.zeros((frames, 1))) == 0)


def test_foot_sliding_of_a_gliding_wolf_counts_only_locomotion():
    timeline = Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, -2.0, 0.0]]), motion_time=[0.0, 1.0, 0.0])
    motion = motion_along(timeline)
    # Put every paw site on the ground: they glide with the body at the root's speed.
    motion.positions[:, motion_metrics.PAW_SITES, 2] = 0.0
    result = motion_metrics.foot_sliding(motion)
    speed = motion_metrics.root_speed(motion)
    assert 0 < result.locomotion.mean() < 1
    np.testing.assert_allclose(result.per_paw, speed[result.locomotion].mean(), rtol=1e-6)
    assert result.total == pytest.approx(4 * speed[result.locomotion].mean(), rel=1e-6)
    # Binned by turning speed: a straight path lands in the lowest bin.
    binned = motion_metrics.sliding_by_turning(result.summed, motion_metrics.root_turning_speed(motion), result.locomotion)
    assert binned.counts[0] == result.locomotion.sum() and binned.mean[0] == pytest.approx(result.total, rel=1e-6)


def test_a_paw_stands_while_it_is_slow_and_low_and_is_binned_by_speed():
    frames = 120
    sites = np.zeros((frames, 2, 3))
    # Paw 0 stands for the first half, then swings: 1 m/s forward at 6 cm up.
    sites[60:, 0, 0] = np.arange(1, 61) / FPS
    sites[60:, 0, 2] = 0.06
    # Paw 1 creeps at 0.2 m/s (standing, by the speed) but hovers 6 cm up from frame 30 on.
    sites[:, 1, 0] = np.arange(frames) * 0.2 / FPS
    sites[30:, 1, 2] = 0.06
    standing = motion_metrics.planted(sites, FPS, sites[..., 2])
    assert standing[:60, 0].all() and not standing[61:, 0].any()
    assert standing[:30, 1].all() and not standing[30:, 1].any()

    speed = np.where(np.arange(frames) < 60, 1.5, 2.5)  # a walk, then a trot
    share = motion_metrics.planted_by_speed(standing, speed)
    walk, trot = motion_metrics.GAIT_BINS["walk"], motion_metrics.GAIT_BINS["trot"]
    assert motion_metrics.SPEED_BINS[walk:trot + 2] == (1.2, 2.0, 2.8)
    assert share.counts[walk] == 60 and share.counts[trot] == 60 and share.counts.sum() == frames
    np.testing.assert_allclose(share.share[walk], [1.0, 0.5])
    np.testing.assert_allclose(share.share[trot], [0.0, 0.0])
    assert np.isnan(share.share[0]).all()  # no frames in the slowest bin
    merged = motion_metrics.merge_planted([share, motion_metrics.planted_by_speed(np.ones((60, 2), bool),
                                                                                 np.full(60, 1.5))])
    np.testing.assert_allclose(merged.share[walk], [1.0, 0.75])
    np.testing.assert_allclose(share.ratio(merged)[walk], [1.0, 0.5 / 0.75])
    # Below the first bin's edge (standing about) nothing counts.
    assert motion_metrics.planted_by_speed(standing, np.zeros(frames)).counts.sum() == 0


def test_turning_speed_of_a_circle():
    radius, points = 2.0, 24
    angle = 2 * np.pi * np.arange(points + 1) / points
    timeline = Timeline(np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(points + 1)]),
                        time_interval=0.5)
    times = np.arange(int(np.floor(timeline.duration * FPS + 1e-9)) + 1) / FPS
    middle = (times > 2) & (times < timeline.duration - 2)
    expected = 360.0 / timeline.duration  # one lap, uniform speed away from the ends
    turning = motion_metrics.authored_turning_speed(timeline, times, FPS)
    assert np.median(turning[middle]) == pytest.approx(expected, rel=0.05)
    motion = motion_along(timeline)
    assert np.median(motion_metrics.root_turning_speed(motion)[middle]) == pytest.approx(expected, rel=0.05)


def sit_timeline():
    s = np.array([styles(move=1), styles(move=1), styles(sit=1), styles(move=1)])
    return Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -1.3, 0.0], [0.0, -2.6, 0.0], [0.0, -3.9, 0.0]]), s,
                    [0.0, 0.0, 3.0, 0.0])


def test_a_sitting_pose_passes_the_sit_check_and_a_standing_one_fails_it():
    timeline = sit_timeline()
    standing = skeleton.standing_pose()
    crouch = ik.lower_hips(*standing, 0.3)
    assert crouch[0][0, 1] < 0.25
    standing_motion = motion_along(timeline, standing)
    sitting_motion = motion_along(timeline, crouch)
    stand_checks = motion_metrics.style_checks(standing_motion, timeline, styles=("sit",))
    sit_checks = motion_metrics.style_checks(sitting_motion, timeline, styles=("sit",))
    assert len(stand_checks) == len(sit_checks) == 1
    assert sit_checks[0].passed and sit_checks[0].measured == 1.0
    assert not stand_checks[0].passed and stand_checks[0].measured == 0.0
    # The interval checked is the hold.
    assert sit_checks[0].start == pytest.approx(2.0) and sit_checks[0].end == pytest.approx(5.0)


def test_the_other_style_checks_on_constructed_poses():
    standing_pos, standing_rot = skeleton.standing_pose()
    heights = np.repeat(axes.to_blender(standing_pos)[None], 10, 0)[..., 2]
    moving = np.ones(10, bool)
    assert motion_metrics.style_measure("stand", heights, moving, FPS) == 0.0
    assert motion_metrics.style_measure("jump", heights, moving, FPS) == 0.0
    assert motion_metrics.style_measure("eat", heights, moving, FPS) == 0.0
    assert motion_metrics.style_measure("hydrate", heights, moving, FPS) == 0.0
    assert motion_metrics.style_measure("sneak", heights, moving, FPS) == pytest.approx(skeleton.STANDING_HIPS_HEIGHT)
    flying = heights + 0.2
    assert motion_metrics.style_measure("jump", flying, moving, FPS) == pytest.approx(10 / FPS)
    raised = heights.copy()
    raised[:, motion_metrics.HIND_SITES[0]] = 0.3
    assert motion_metrics.style_measure("hydrate", raised, moving, FPS) == 1.0
    lowered = heights.copy()
    lowered[:, motion_metrics.HEAD_SITE] = 0.05
    assert motion_metrics.style_measure("eat", lowered, moving, FPS) == 1.0
    begging = heights.copy()
    begging[:, motion_metrics.FRONT_SITES] = 0.4
    assert motion_metrics.style_measure("stand", begging, moving, FPS) == 1.0


def test_jitter_and_bone_lengths():
    timeline = Timeline(np.array([[0.0, 0.0, 0.0], [0.0, -3.0, 0.0]]))
    motion = motion_along(timeline)
    assert motion_metrics.bone_length_error(motion.positions) < 1e-9
    # Uniform motion has no acceleration; a shaking joint has.
    uniform = np.cumsum(np.ones((30, 27, 3)) * 0.01, axis=0)
    assert motion_metrics.jitter(uniform, FPS) == pytest.approx(0.0, abs=1e-9)
    shaky = uniform.copy()
    shaky[::2, 5, 2] += 0.001
    assert motion_metrics.jitter(shaky, FPS) == pytest.approx((0.002 * FPS * FPS) ** 2 / 27, rel=1e-6)
    # By the root's speed: the shake sits in the bins of the frames it is in, and the bins'
    # frame-weighted mean is the jitter.
    speed = np.where(np.arange(30) < 15, 0.1, 2.5)
    frames, by_speed = motion_metrics.jitter_by_speed(shaky, FPS, speed)
    assert len(frames) == len(motion_metrics.JITTER_SPEED_BINS) - 1 and frames.sum() == 28
    assert frames[0] == 14 and frames[3] == 14 and np.isnan(by_speed[1])
    assert np.nansum(by_speed * frames) / frames.sum() == pytest.approx(motion_metrics.jitter(shaky, FPS))
    calm = shaky.copy()
    calm[:15] = uniform[:15]
    _, calm_by_speed = motion_metrics.jitter_by_speed(calm, FPS, speed)
    assert calm_by_speed[0] < 0.1 * by_speed[0] and calm_by_speed[3] > 0.9 * by_speed[3]
    # A reference's jitter at those speeds weighs its bins by the frames; bins it lacks are left out.
    reference = np.array([10.0, 20.0, 30.0, 40.0, np.nan, np.nan])
    assert motion_metrics.jitter_at_speeds(reference, frames) == pytest.approx(25.0)
    assert np.isnan(motion_metrics.jitter_at_speeds(reference, [0, 0, 0, 0, 0, 5]))  # no bin in common
    stretched = motion.positions.copy()
    site, head = skeleton.BONE_INDEX["HeadSite"], skeleton.BONE_INDEX["Head"]
    stretched[:, site] += 0.01 * (stretched[:, site] - stretched[:, head]) / np.linalg.norm(
        stretched[:, site] - stretched[:, head], axis=-1, keepdims=True)
    assert motion_metrics.bone_length_error(stretched) == pytest.approx(0.01)


def test_heights_use_the_ground_function():
    points = np.array([[[0.0, 0.0, 0.5], [1.0, 0.0, 0.5]]])
    root = np.array([[0.0, 0.0, 0.1]])
    np.testing.assert_allclose(motion_metrics.heights_above_ground(points, root), [[0.4, 0.4]])
    ground = lambda x, y: np.where(np.asarray(x) > 0.5, 0.3, np.nan)  # noqa: E731
    np.testing.assert_allclose(motion_metrics.heights_above_ground(points, root, ground), [[0.4, 0.2]])
