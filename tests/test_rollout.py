"""The autoregressive rollout: determinism, batching, resampling, stability.

All models here are STAND-INs with random weights (centred on the standing pose
gliding forward): these tests check the machinery, not the quality of motion.
"""
import threading

import numpy as np
import pytest

from blender_addon.core import axes, skeleton
from blender_addon.core.control_signal import (KEPT_OFFSETS, POS, STYLE_BLEND, STYLE_PAD, VEL, AuthoredSignal,
                                               TrajectoryBuffer, normalise_styles, style_gate)
from blender_addon.core.engine import load_engine
from blender_addon.core.errors import ModelError
from blender_addon.core.mann_model import write_stand_in_model
from blender_addon.core.model_files import _stand_in_statistics
from blender_addon.core.rollout import MIN_GROUP, contact_smoothstep, pack_groups, synthesize, synthesize_steps
from blender_addon.core.rotations import matrix_from_quat
from blender_addon.core.timeline import Timeline
from trainer.quality import stability_run


@pytest.fixture(scope="module")
def walking_stand_in(tmp_path_factory):
    """A small STAND-IN (random weights) whose outputs centre on a plausible walking state."""
    path = tmp_path_factory.mktemp("models") / "walking_stand_in.onnx"
    write_stand_in_model(path, seed=3, experts=4, hidden=64, **_stand_in_statistics())
    return path


def random_timeline(seed, points=8, cyclic=False):
    rng = np.random.default_rng(seed)
    positions = np.cumsum(rng.normal(scale=1.0, size=(points, 3)) * [1, 1, 0], axis=0)
    styles = rng.random((points, 9)) * (rng.random((points, 9)) < 0.3)
    motion = np.where(rng.random(points) < 0.3, rng.uniform(0, 2, points), 0.0)
    return Timeline(positions, styles, motion, cyclic=cyclic, time_interval=float(rng.uniform(0.5, 1.5)))


def test_style_gate_never_produces_nan():
    styles = np.array([[1.0, 0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0.6, 0.5, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0, 0, 0, 0],
                       [0, 0, 0, 1.0 + 1e-7, 0, 0, 0, 0, 0]])
    gate = style_gate(styles)
    assert np.all(np.isfinite(gate)) and gate[2] == 1.0 and gate[0] == 0.0 and gate[3] == 0.0
    assert np.allclose(normalise_styles(np.zeros((2, 9))).sum(-1), 1.0)


def test_the_buffer_reads_styles_blended_step_by_step_on_the_clock():
    """The styles (known before the rollout) are what blending every kept point toward the
    authored styles at its offset each step gives, and the network's past samples read the
    root's of 60, 50, .. 10 steps ago (the first state before the first step)."""
    signal = AuthoredSignal.from_timelines([random_timeline(4), random_timeline(5)])
    table, gates = signal.blended_styles
    blended = signal.styles[:, KEPT_OFFSETS]
    states = {-1: blended}
    for k in range(130):
        blended = blended + STYLE_BLEND * (signal.styles[:, k + KEPT_OFFSETS] - blended)
        states[k] = blended
    for k in (0, 59, 60, 129):  # summed in another order (by doubling): equal to rounding
        np.testing.assert_allclose(table[:, STYLE_PAD + k], states[k], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(table[:, :STYLE_PAD], np.broadcast_to(states[-1][:, None], table[:, :STYLE_PAD].shape))
    np.testing.assert_allclose(gates[:, STYLE_PAD + 129], style_gate(states[129][:, 0]), rtol=0, atol=1e-6)
    buffer = TrajectoryBuffer(signal)
    for step in (20, 75):
        buffer.step = step
        samples = np.empty((2, 12, 16))
        buffer.write_samples(samples)
        np.testing.assert_array_equal(samples[:, 6:, 7:], table[:, STYLE_PAD + step])
        for i, k in enumerate(range(step - 60, step, 10)):
            np.testing.assert_allclose(samples[:, i, 7:], states[max(k, -1)][:, 0], rtol=0, atol=1e-15)


def _straight_signal(hold: float = 0.0) -> AuthoredSignal:
    """About 2 m/s along a straight line, optionally holding at the middle point."""
    points = np.array([[0, 0, 0], [0, -2, 0], [0, -4, 0], [0, -6, 0], [0, -8, 0]], float)
    holds = [0, 0, hold, 0, 0]
    return AuthoredSignal.from_timelines([Timeline(points, np.zeros((5, 9)), holds, time_interval=1.0)])


def test_a_character_on_time_sees_the_timeline_itself():
    signal = _straight_signal()
    for frame in (0, 30, 90, 150):
        on_time = signal.window(frame, signal.track[:, frame, POS])
        clock = signal.window(frame)
        np.testing.assert_allclose(on_time.track, clock.track, atol=1e-9)
        np.testing.assert_allclose(on_time.speed, clock.speed, atol=1e-9)


def test_a_late_character_sees_the_path_from_its_feet_and_is_asked_to_hurry():
    signal = _straight_signal()
    frame, late = 120, 30  # half a second (1 m) behind the clock, and 20 cm off to the side
    behind = signal.track[:, frame - late, POS]
    along = signal.track[0, frame, POS] - behind[0]
    aside = 0.2 * np.array([[-along[1], along[0]]]) / np.linalg.norm(along)
    window = signal.window(frame, behind + aside)
    assert signal.progress(frame, behind)[0] == pytest.approx(frame - late, abs=1e-6)
    np.testing.assert_allclose(window.track[:, 0, POS], behind, atol=1e-6)  # on the path, not at the root
    np.testing.assert_allclose(window.track[:, -1, POS], signal.track[:, frame + 50, POS], atol=1e-9)
    clock = signal.window(frame)
    ratio = np.linalg.norm(window.track[0, 1:, VEL], axis=-1) / np.linalg.norm(clock.track[0, 1:, VEL], axis=-1)
    np.testing.assert_allclose(ratio[5:-5], (50 + late) / 50, rtol=0.02)  # away from the ease-in
    halfway = frame - late + (50 + late) // 2  # the timeline frame the window's point 25 stands for
    assert window.speed[0, 25] == pytest.approx(signal.speed[0, halfway] * (50 + late) / 50, rel=1e-6)
    np.testing.assert_array_equal(window.styles, clock.styles)  # styles keep to the clock


def test_progress_is_the_nearest_point_of_the_path_within_its_search():
    """Against every step of the path searched in full (the nearest point of each, clamped to
    it, ranked with the tie-break), for roots up to a metre off a wandering path with a hold."""
    rng = np.random.default_rng(3)
    positions = np.cumsum(rng.normal(scale=1.0, size=(12, 3)), axis=0) * [1.0, 1.0, 0.0]
    signal = AuthoredSignal.from_timelines([Timeline(positions, np.eye(9)[np.ones(12, int)], np.r_[np.zeros(5), 1.5,
                                                                                                  np.zeros(6)])])
    path = signal.track[0, :, POS]
    for frame in range(0, signal.track.shape[1], 17):
        root = path[min(frame + int(rng.integers(-40, 25)), len(path) - 1)] + rng.normal(scale=0.4, size=2)
        lo, hi = max(0, frame - 60), min(len(path) - 1, frame + 30)
        start, step = path[lo:hi], path[lo + 1:hi + 1] - path[lo:hi]
        t = np.clip(((root - start) * step).sum(-1) / np.maximum((step * step).sum(-1), 1e-12), 0.0, 1.0)
        at = np.arange(lo, hi) + t
        cost = ((root - start - t[:, None] * step) ** 2).sum(-1) + (1e-3 * (at - frame)) ** 2
        assert signal.progress(frame, root[None])[0] == pytest.approx(at[cost.argmin()], abs=1e-9)


def test_a_character_at_a_held_point_is_not_pulled_back_along_the_hold():
    signal = _straight_signal(hold=2.0)
    frame = 150  # point 2 is reached at 2 s (frame 120) and held until 4 s
    here = signal.track[:, frame, POS]
    assert signal.progress(frame, here)[0] == pytest.approx(frame, abs=1e-6)
    np.testing.assert_allclose(signal.window(frame, here).track, signal.window(frame).track, atol=1e-9)


def test_contact_smoothstep_matches_the_reference_curve():
    assert contact_smoothstep(np.array(1 - np.sqrt(0.5))) == pytest.approx(0.5)
    assert contact_smoothstep(np.array([-1.0, 0.0, 1.0, 2.0])).tolist() == [0.0, 0.0, 1.0, 1.0]


def test_rollout_is_deterministic_and_well_formed(walking_stand_in):
    engine = load_engine(walking_stand_in)
    timeline = random_timeline(0)
    a, = synthesize(engine, [timeline])
    b, = synthesize(engine, [timeline])
    for field in ("positions", "rotations", "contacts", "root_position", "root_rotation"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    frames = int(np.floor(timeline.duration * 60 + 1e-6)) + 1
    assert a.positions.shape == (frames, 27, 3) and a.rotations.shape == (frames, 27, 4)
    assert a.contacts.shape == (frames, 4) and np.all((a.contacts >= 0) & (a.contacts <= 1))
    assert np.allclose(np.linalg.norm(a.rotations, axis=-1), 1.0)
    assert np.all(np.sum(a.rotations[1:] * a.rotations[:-1], -1) >= 0)  # continuous quaternion signs


def test_the_first_frame_stands_at_the_first_point_facing_along_the_path(walking_stand_in):
    timeline = Timeline(np.array([[2.0, 1.0, 0.0], [2.0, 3.0, 0.0], [2.0, 5.0, 0.0]]), time_interval=1.0)
    m, = synthesize(load_engine(walking_stand_in), [timeline])
    assert np.allclose(m.root_position[0], [2.0, 1.0, 0.0])
    # The network's forward +Z, turned into Blender coordinates, points along +Y here.
    forward = matrix_from_quat(m.root_rotation[0]) @ axes.to_blender([0.0, 0.0, 1.0])
    assert np.allclose(forward, [0.0, 1.0, 0.0], atol=1e-6)
    stand, _ = skeleton.standing_pose()
    assert m.positions[0, 0, 2] == pytest.approx(stand[0, 1])


def test_poses_are_rigid_so_a_rig_reproduces_them(walking_stand_in):
    m, = synthesize(load_engine(walking_stand_in), [random_timeline(1)], fps=30)
    offsets = axes.to_blender(skeleton.OFFSETS)
    rot = matrix_from_quat(m.rotations)
    parents = skeleton.PARENTS[1:]
    predicted = m.positions[:, parents] + np.einsum("fjab,jb->fja", rot[:, parents], offsets[1:])
    assert np.abs(predicted - m.positions[:, 1:]).max() < 1e-6


@pytest.mark.parametrize("fps", [24, 25, 30, 50, 60])
def test_resampling_keeps_the_authored_timing(walking_stand_in, fps):
    timeline = random_timeline(2)
    m, = synthesize(load_engine(walking_stand_in), [timeline], fps=fps)
    assert m.fps == fps
    assert np.allclose(np.diff(m.times), 1 / fps)
    assert m.times[-1] <= timeline.duration + 1e-9 and timeline.duration - m.times[-1] < 1 / fps
    ref, = synthesize(load_engine(walking_stand_in), [timeline], fps=60)
    # Frames that fall on 60 Hz instants equal the 60 Hz rollout.
    common = np.flatnonzero(np.isclose((m.times * 60) % 1, 0) | np.isclose((m.times * 60) % 1, 1))
    idx = np.round(m.times[common] * 60).astype(int)
    assert np.abs(m.positions[common] - ref.positions[idx]).max() < 1e-6


def test_settling_rolls_on_past_the_end_without_changing_what_came_before(walking_stand_in):
    engine = load_engine(walking_stand_in)
    timeline = random_timeline(5)
    plain, = synthesize(engine, [timeline], post_process=False)
    settled, = synthesize(engine, [timeline], post_process=False, settle=1.0)
    assert settled.frames == plain.frames + 60
    np.testing.assert_array_equal(settled.positions[:plain.frames], plain.positions)


def test_a_batch_equals_single_rollouts(walking_stand_in):
    engine = load_engine(walking_stand_in)
    timelines = [random_timeline(seed, points=4 + seed, cyclic=seed % 2 == 1) for seed in range(4)]
    batched = synthesize(engine, timelines)
    for timeline, motion in zip(timelines, batched):
        single, = synthesize(engine, [timeline])
        assert motion.frames == single.frames
        assert np.abs(motion.positions - single.positions).max() < 1e-4
        assert np.abs(motion.contacts - single.contacts).max() < 1e-4


def test_a_batch_takes_each_characters_own_settings(walking_stand_in):
    engine = load_engine(walking_stand_in)
    timelines = [random_timeline(seed, points=5) for seed in (7, 8)]
    batched = synthesize(engine, timelines, control=np.array([0.2, 0.9]), correction=np.array([0.8, 0.1]),
                         post_process=[False, True], ground_height=[None, lambda x, y: 0.05 * np.asarray(x)])
    singles = [synthesize(engine, [timelines[0]], control=0.2, correction=0.8, post_process=False)[0],
               synthesize(engine, [timelines[1]], control=0.9, correction=0.1,
                          ground_height=lambda x, y: 0.05 * np.asarray(x))[0]]
    for motion, single in zip(batched, singles):
        assert motion.frames == single.frames
        assert np.abs(motion.positions - single.positions).max() < 1e-4
    assert np.abs(batched[0].positions - synthesize(engine, [timelines[0]])[0].positions).max() > 1e-3


def test_a_pack_costs_one_network_call_per_frame(walking_stand_in):
    engine = load_engine(walking_stand_in)
    calls = []
    run = engine.run
    engine.run = lambda x: calls.append(x.shape[0]) or run(x)
    timelines = [random_timeline(seed) for seed in range(3)]
    synthesize(engine, timelines)
    frames = max(int(np.ceil(t.duration * 60 - 1e-9)) + 1 for t in timelines)
    assert calls == [3] * (frames - 1)


def test_packs_split_into_groups_of_two_or_more():
    assert pack_groups(1, 4) == [[0]] and pack_groups(3, 4) == [[0, 1, 2]]
    assert pack_groups(5, 2) == [[0, 2, 4], [1, 3]] and pack_groups(8, 1) == [list(range(8))]
    for n in range(1, 12):
        for workers in range(1, 6):
            groups = pack_groups(n, workers)
            assert sorted(sum(groups, [])) == list(range(n)) and len(groups) <= workers
            assert len(groups) == 1 or min(map(len, groups)) >= MIN_GROUP


@pytest.mark.parametrize("weights", ["int8", "float32"])
def test_a_pack_in_threads_moves_as_in_one_batch(walking_stand_in, weights):
    engine = load_engine(walking_stand_in, weights=weights)
    timelines = [random_timeline(seed, points=4 + seed % 3) for seed in range(5)]
    one_batch = synthesize(engine, timelines, post_process=[True, False, True, False, True], fps=30)
    calls = []
    run = engine.run
    engine.run = lambda x: calls.append(x.shape[0]) or run(x)
    in_threads = synthesize(engine, timelines, post_process=[True, False, True, False, True], fps=30, workers=2)
    assert sorted(set(calls)) == [2, 3]  # the groups of pack_groups(5, 2)
    for batched, threaded in zip(one_batch, in_threads):
        assert threaded.frames == batched.frames
        for name in ("positions", "rotations", "root_position", "contacts"):
            assert np.array_equal(getattr(threaded, name), getattr(batched, name)), name


def test_a_pack_in_threads_reports_progress_stops_when_closed_and_raises_a_threads_error(walking_stand_in):
    engine = load_engine(walking_stand_in)
    timelines = [random_timeline(seed, points=8) for seed in range(4)]
    steps = synthesize_steps(engine, timelines, workers=2)
    fractions = [next(steps) for _ in range(3)]
    assert all(0.0 <= f <= 1.0 for f in fractions) and fractions == sorted(fractions)
    steps.close()  # as a cancelled bake drops its rollout
    assert not [t for t in threading.enumerate() if t.name.startswith("mann-rollout")]

    calls = []
    run = engine.run

    def failing(x):
        calls.append(1)
        if len(calls) > 40:
            raise ModelError("The test engine failed.")
        return run(x)
    engine.run = failing
    with pytest.raises(ModelError, match="The test engine failed."):
        synthesize(engine, timelines, workers=2)
    assert not [t for t in threading.enumerate() if t.name.startswith("mann-rollout")]


def test_a_model_whose_output_turns_non_finite_stops_the_rollout_with_one_sentence(walking_stand_in):
    engine = load_engine(walking_stand_in)
    calls = []
    run = engine.run

    def blowing_up(x):  # the STAND-IN's output, turning infinite after 30 frames, as an unstable model's does
        calls.append(1)
        return run(x) * (np.inf if len(calls) > 30 else 1.0)
    engine.run = blowing_up
    with pytest.raises(ModelError) as error:
        synthesize(engine, [random_timeline(2)])
    assert str(error.value) == ("The model's output stopped being finite 0.5 s into the path: "
                                "the model is unstable, so nothing was synthesised.")
    assert len(calls) == 31
    stability = stability_run(engine, seconds=5)
    assert stability["finite"] is False and stability["plausible"] is False


def test_onnxruntime_and_numpy_give_the_same_poses(walking_stand_in):
    timeline = random_timeline(5)
    ort, = synthesize(load_engine(walking_stand_in, backend="onnxruntime"), [timeline])
    npy, = synthesize(load_engine(walking_stand_in, backend="numpy"), [timeline])
    assert np.abs(ort.positions - npy.positions).max() < 1e-4


@pytest.mark.slow
def test_ten_minutes_on_a_random_path_stay_finite(walking_stand_in):
    rng = np.random.default_rng(7)
    n = 400
    positions = np.cumsum(rng.normal(scale=1.2, size=(n, 3)) * [1, 1, 0], axis=0)
    styles = np.eye(9)[rng.integers(0, 9, n)]
    motion = np.where(rng.random(n) < 0.2, rng.uniform(0, 5, n), 0.0)
    timeline = Timeline(positions, styles, motion, time_interval=1.0)
    assert timeline.duration >= 600
    m, = synthesize(load_engine(walking_stand_in), [timeline], fps=30)
    assert np.all(np.isfinite(m.positions)) and np.all(np.isfinite(m.rotations))
    # Plausible: the skeleton stays attached to its root, near the ground.
    hips_to_root = np.linalg.norm(m.positions[:, 0, :2] - m.root_position[:, :2], axis=-1)
    assert hips_to_root.max() < 1.0 and np.abs(m.positions[..., 2]).max() < 2.0
