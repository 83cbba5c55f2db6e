"""The authored timeline (blender_addon.core.timeline): timing, holds, styles, validation."""
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from blender_addon.core.errors import PathError
from blender_addon.core.features import FPS, NUM_STYLES, STYLE_INDEX
from blender_addon.core.timeline import HOLD_STYLE_LEAD, Timeline, TimelineSample

MOVE, SIT, IDLE = STYLE_INDEX["move"], STYLE_INDEX["sit"], STYLE_INDEX["idle"]
# A walk with a sharp turn, unequal spacing and some height.
PATH = np.array([(0, 0, 0), (2, 0, 0.1), (2.5, 1.5, 0.3), (0.5, 2, 0.2), (-1, 3, 0)], float)


def one_hot(*indices):
    styles = np.zeros((len(indices), NUM_STYLES))
    styles[np.arange(len(indices)), indices] = 1.0
    return styles


def timeline(cyclic=False, motion=(0.0, 0.0, 2.0, 0.0, 1.5), **kw):
    return Timeline(PATH, one_hot(MOVE, MOVE, SIT, MOVE, IDLE), np.array(motion), cyclic=cyclic, **kw)


def horizontal_speed(sample):
    return np.linalg.norm(sample.velocity[:, :2], axis=1)


# --- timing --------------------------------------------------------------------------------

@pytest.mark.parametrize("cyclic", [False, True])
def test_segment_and_hold_times_add_up(cyclic):
    tl = timeline(cyclic, time_interval=0.8)
    segments = len(PATH) - (0 if cyclic else 1)
    np.testing.assert_allclose(tl.segment_durations, 0.8)
    assert len(tl.segment_durations) == segments
    assert tl.duration == pytest.approx(0.8 * segments + 3.5)
    np.testing.assert_allclose(tl.arrival_times, [0, 0.8, 1.6, 4.4, 5.2])
    np.testing.assert_allclose(tl.departure_times - tl.arrival_times, tl.motion_time)
    assert [p.index for p in tl.schedule] == list(range(5))
    assert tl.schedule[2].arrival == pytest.approx(1.6) and tl.schedule[2].departure == pytest.approx(3.6)


def test_segment_duration_override():
    tl = timeline(segment_duration=[np.nan, 2.0, None, 0.5, 99.0], time_interval=1.0)
    np.testing.assert_allclose(tl.segment_durations, [1.0, 2.0, 1.0, 0.5])  # the last is unused (open)
    np.testing.assert_allclose(tl.arrival_times, [0, 1, 3, 6, 6.5])
    assert tl.duration == pytest.approx(4.5 + 3.5)
    assert len(timeline(True, segment_duration=[None] * 4 + [3.0]).segment_durations) == 5


@pytest.mark.parametrize("cyclic", [False, True])
def test_at_each_point_at_its_arrival_and_departure_time(cyclic):
    tl = timeline(cyclic)
    for times in (tl.arrival_times, tl.departure_times):
        np.testing.assert_allclose(tl.sample(times).position, PATH, atol=1e-3)
        np.testing.assert_array_equal(tl.point_index_at(times), np.arange(len(PATH)))


@pytest.mark.parametrize("cyclic", [False, True])
def test_hold_is_a_true_stop(cyclic):
    tl = timeline(cyclic)
    k = 2  # sits for 2 s
    times = np.linspace(tl.arrival_times[k], tl.departure_times[k], 241)
    s = tl.sample(times)
    assert np.linalg.norm(s.position - PATH[k], axis=1).max() < 1e-3
    assert horizontal_speed(s).max() < 1e-9
    np.testing.assert_allclose(s.styles, np.broadcast_to(one_hot(SIT), s.styles.shape), atol=1e-12)
    # The direction during the hold is the path's tangent at the point: defined and unit length.
    np.testing.assert_allclose(np.linalg.norm(s.direction, axis=1), 1.0)
    tangent = tl.spline.derivative(k, 0.0)[:2]
    np.testing.assert_allclose(s.direction[:, :2], np.broadcast_to(tangent / np.linalg.norm(tangent), (241, 2)))


def test_speed_eases_to_zero_into_and_out_of_a_hold_without_overshoot():
    tl = timeline()
    k = 2
    before = tl.arrival_times[k] - np.array([0.2, 0.1, 0.05, 0.01, 0.0])
    after = tl.departure_times[k] + np.array([0.0, 0.01, 0.05, 0.1, 0.2])
    v_in, v_out = horizontal_speed(tl.sample(before)), horizontal_speed(tl.sample(after))
    assert np.all(np.diff(v_in) < 0) and v_in[-1] < 1e-9 and v_in[-2] < 0.1 * v_in[0]
    assert np.all(np.diff(v_out) > 0) and v_out[0] < 1e-9
    # The distance along the path never passes the point and comes back (the reference's
    # duplicate-point holds overshot by about 7 % of the segment).
    t = np.linspace(0, tl.duration, 4001)
    s = tl.distance(t)
    assert np.all(np.diff(s) >= -1e-12)
    arrival = tl.distance(tl.arrival_times[k])
    assert np.all(s[t <= tl.departure_times[k]] <= arrival + 1e-12)


def test_open_path_starts_and_ends_at_rest():
    tl = timeline(motion=(0.0,) * 5)
    s = tl.sample([0.0, 1e-3, tl.duration - 1e-3, tl.duration])
    assert horizontal_speed(s)[[0, 3]].max() < 1e-9
    assert horizontal_speed(s)[[1, 2]].max() < 0.05
    assert s.speed[3] == 0.0  # nothing left to cover


def test_speed_is_continuous_through_points_without_hold():
    tl = timeline(motion=(0.0,) * 5)
    h = 1e-6
    for t in tl.arrival_times[1:-1]:
        v = tl.sample([t - h, t + h]).velocity
        np.testing.assert_allclose(v[0], v[1], atol=1e-4)
        assert np.linalg.norm(v[0]) > 0.1


@pytest.mark.parametrize("cyclic", [False, True])
def test_velocity_is_the_rate_of_change_of_position(cyclic):
    tl = timeline(cyclic)
    t = np.linspace(0.05, tl.duration - 0.05, 400)
    h = 1e-5
    moved = (tl.sample(t + h).position - tl.sample(t - h).position)[:, :2] / (2 * h)
    velocity = tl.sample(t).velocity
    # Within 1 %: the place follows the smooth speed, not a sawtooth around it.
    error = np.linalg.norm(velocity[:, :2] - moved, axis=1)
    assert np.all(error <= 0.01 * np.linalg.norm(velocity[:, :2], axis=1) + 1e-4)
    np.testing.assert_array_equal(velocity[:, 2], 0.0)


def test_cyclic_path_wraps_smoothly():
    tl = timeline(True, motion=(0.0,) * 5)
    t = np.linspace(-3, 3, 50)
    a, b = tl.sample(t), tl.sample(t + 2 * tl.duration)
    for field in ("position", "direction", "velocity", "speed", "styles"):
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=1e-9)
    # Periodic slope at the wrap: the velocity just before the end equals the one just after 0.
    h = 1e-6
    v = tl.sample([tl.duration - h, h]).velocity
    np.testing.assert_allclose(v[0], v[1], atol=1e-4)
    assert np.linalg.norm(v[0]) > 0.1
    # Speed looks one second ahead, across the wrap.
    late = tl.duration - 0.5
    assert tl.sample([late]).speed[0] == pytest.approx(tl.distance(late + 1.0)[0] - tl.distance(late)[0])
    assert tl.sample([late]).speed[0] > 0.5


def test_open_path_clamps_outside_its_duration():
    tl = timeline()
    s = tl.sample([-5.0, 0.0, tl.duration, tl.duration + 7])
    np.testing.assert_allclose(s.position[0], s.position[1])
    np.testing.assert_allclose(s.position[2], s.position[3])
    np.testing.assert_allclose(s.position[[0, 3]], PATH[[0, -1]], atol=1e-12)


def test_speed_is_the_distance_over_the_next_second():
    x = np.arange(6.0)
    tl = Timeline(np.column_stack([x, 0 * x, 0 * x]), time_interval=1.0)
    s = tl.sample(np.array([1.0, 2.0, 3.5, tl.duration - 0.5, tl.duration]))
    # Evenly spaced 1 m apart, one second each: 1 m per second in the middle of the path.
    np.testing.assert_allclose(s.speed[:2], 1.0, rtol=1e-6)
    np.testing.assert_allclose(s.speed, tl.distance(np.minimum(s.time + 1, tl.duration)) - tl.distance(s.time))
    assert s.speed[-1] == 0.0 and 0 < s.speed[-2] < 0.5


# --- direction ------------------------------------------------------------------------------

@pytest.mark.parametrize("cyclic", [False, True])
def test_direction_is_a_unit_horizontal_tangent(cyclic):
    tl = timeline(cyclic)
    s = tl.lut()
    np.testing.assert_allclose(np.linalg.norm(s.direction, axis=1), 1.0)
    np.testing.assert_array_equal(s.direction[:, 2], 0.0)
    moving = horizontal_speed(s) > 1e-3
    cosine = np.sum(s.direction[moving, :2] * s.velocity[moving, :2], axis=1) / horizontal_speed(s)[moving]
    np.testing.assert_allclose(cosine, 1.0)


def test_direction_defined_on_duplicates_and_vertical_paths():
    dup = Timeline([(0, 0, 0), (1, 0, 0), (1, 0, 0), (1, 2, 0)], motion_time=[0, 1, 0, 0])
    vertical = Timeline([(3, 3, 0), (3, 3, 1), (3, 3, 3)], cyclic=True)
    for tl in (dup, vertical):
        s = tl.lut()
        assert np.all(np.isfinite(s.direction)) and np.all(np.isfinite(s.position))
        np.testing.assert_allclose(np.linalg.norm(s.direction, axis=1), 1.0)
    np.testing.assert_allclose(vertical.sample(vertical.arrival_times).position, vertical.positions, atol=1e-9)
    np.testing.assert_allclose(dup.sample(dup.arrival_times).position, dup.positions, atol=1e-9)


# --- styles ---------------------------------------------------------------------------------

@pytest.mark.parametrize("cyclic", [False, True])
def test_styles_are_weights_that_follow_the_points(cyclic):
    tl = timeline(cyclic)
    s = tl.lut()
    assert np.all((s.styles >= 0) & (s.styles <= 1))
    np.testing.assert_allclose(s.styles.sum(axis=1), 1.0)
    at_points = tl.sample(tl.arrival_times).styles
    np.testing.assert_allclose(at_points, one_hot(MOVE, MOVE, SIT, MOVE, IDLE), atol=1e-12)
    # Smooth: no jumps between 60 Hz frames.
    assert np.abs(np.diff(s.styles, axis=0)).max() < 0.05


def test_styles_change_smoothly_through_a_point():
    sneak = STYLE_INDEX["sneak"]
    styles = np.zeros((5, NUM_STYLES))
    styles[:, sneak] = [0.0, 0.3, 0.6, 0.8, 1.0]
    styles[:, MOVE] = 1 - styles[:, sneak]
    tl = Timeline(PATH, styles)
    h, t = 1e-5, tl.arrival_times[2]
    left, mid, right = tl.sample([t - h, t, t + h]).styles
    np.testing.assert_allclose((mid - left) / h, (right - mid) / h, atol=1e-3)  # C1
    assert (right - mid)[sneak] / h > 0.1  # still changing there, not pausing


def test_styles_do_not_overshoot_between_points():
    styles = np.zeros((5, NUM_STYLES))
    styles[:, MOVE] = [1.0, 0.2, 1.0, 0.0, 0.6]
    styles[:, SIT] = [0.0, 0.8, 0.0, 1.0, 0.4]
    tl = Timeline(PATH, styles)
    s = tl.sample(np.linspace(0, tl.duration, 2001))
    knot = np.searchsorted(tl.arrival_times, s.time, side="right") - 1
    for channel in (MOVE, SIT):
        lo = np.minimum(styles[knot, channel], styles[np.minimum(knot + 1, 4), channel])
        hi = np.maximum(styles[knot, channel], styles[np.minimum(knot + 1, 4), channel])
        assert np.all((s.styles[:, channel] >= lo - 1e-9) & (s.styles[:, channel] <= hi + 1e-9))


def test_all_zero_styles_mean_move():
    styles = np.zeros((5, NUM_STYLES))
    styles[2, SIT] = 0.5
    tl = Timeline(PATH, styles)
    expected = one_hot(MOVE, MOVE, SIT, MOVE, MOVE)
    np.testing.assert_allclose(tl.styles, expected)
    np.testing.assert_allclose(tl.sample(tl.arrival_times).styles, expected, atol=1e-12)
    default = Timeline(PATH).lut().styles  # no styles given at all
    np.testing.assert_allclose(default, np.broadcast_to(one_hot(MOVE), default.shape))


# --- look-up table --------------------------------------------------------------------------

@pytest.mark.parametrize("cyclic", [False, True])
@pytest.mark.parametrize("fps", [FPS, 24])
def test_lut_covers_the_whole_duration_and_is_cached(cyclic, fps):
    tl = timeline(cyclic)
    lut = tl.lut(fps)
    assert isinstance(lut, TimelineSample) and tl.lut(fps) is lut
    count = int(np.ceil(tl.duration * fps - 1e-9)) + 1
    assert lut.position.shape == (count, 3) and lut.styles.shape == (count, NUM_STYLES)
    np.testing.assert_allclose(lut.time, np.arange(count) / fps)
    assert lut.time[-1] >= tl.duration - 1e-12
    with pytest.raises(ValueError):
        lut.position[0] = 1.0  # read-only, so the cache cannot be corrupted


def test_builds_a_hundred_points():
    rng = np.random.default_rng(3)
    points = np.cumsum(rng.normal(size=(100, 3)) * [1, 1, 0.05], axis=0)
    tl = Timeline(points, rng.random((100, NUM_STYLES)), np.where(rng.random(100) < 0.2, 2.0, 0.0))
    lut = tl.lut()
    assert lut.position.shape[0] == int(np.ceil(tl.duration * FPS - 1e-9)) + 1
    assert np.all(np.isfinite(lut.position)) and np.all(np.isfinite(lut.velocity))


# --- validation -----------------------------------------------------------------------------

GOOD = dict(positions=PATH, styles=one_hot(*[MOVE] * 5), motion_time=np.zeros(5))


def with_(**changes):
    return {**GOOD, **changes}


@pytest.mark.parametrize("kwargs", [
    with_(positions=PATH[:1], styles=one_hot(MOVE), motion_time=[0.0]),
    with_(positions=np.zeros((0, 3)), styles=np.zeros((0, 9)), motion_time=[]),
    with_(positions=PATH[:, :2]),
    with_(positions="nowhere"),
    with_(positions=np.where(np.arange(15).reshape(5, 3) == 7, np.nan, PATH)),
    with_(positions=np.where(np.arange(15).reshape(5, 3) == 4, np.inf, PATH)),
    with_(styles=np.zeros((5, 8))),
    with_(styles=np.zeros((4, 9))),
    with_(styles=np.full((5, 9), np.nan)),
    with_(styles=np.full((5, 9), 1.5)),
    with_(styles=-one_hot(*[MOVE] * 5)),
    with_(motion_time=[0, 0, -1.0, 0, 0]),
    with_(motion_time=[0, 0, np.inf, 0, 0]),
    with_(motion_time=[0, 0, None, 0, 0]),
    with_(motion_time=[0, 0, 0]),
    with_(time_interval=0.0),
    with_(time_interval=-1.0),
    with_(time_interval=np.nan),
    with_(time_interval=np.inf),
    with_(time_interval="soon"),
    with_(segment_duration=[1.0, 0.0, 1.0, 1.0, 1.0]),
    with_(segment_duration=[1.0, np.inf, 1.0, 1.0, 1.0]),
    with_(segment_duration=[1.0, 1.0]),
    with_(segment_duration=[1.0, 1e-4, 1.0, 1.0, 1.0]),
    with_(time_interval=1e-5),
    with_(motion_time=[0, 0, 4000.0, 0, 0]),
    with_(motion_time=[1e308] * 5),
    with_(positions=PATH + [0, 2e7, 0]),
])
def test_invalid_input_raises_path_error_with_one_sentence(kwargs):
    with pytest.raises(PathError) as caught:
        Timeline(**kwargs)
    message = str(caught.value)
    assert re.fullmatch(r"[A-Z][^\n]*[^.]\.", message), message
    assert ". " not in message, message  # one sentence


# --- properties -----------------------------------------------------------------------------

paths = st.integers(2, 8).flatmap(lambda n: st.fixed_dictionaries(dict(
    coords=st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3), min_size=n, max_size=n),
    repeat=st.lists(st.booleans(), min_size=n, max_size=n),      # copy the previous point
    scale=st.sampled_from([1e-6, 1e-2, 1.0, 1e2, 1e5]),
    collinear=st.booleans(),
    styles=st.lists(st.lists(st.sampled_from([0.0, 0.0, 0.3, 1.0]), min_size=9, max_size=9),
                    min_size=n, max_size=n),
    motion=st.lists(st.sampled_from([0.0, 0.0, 1e-300, 1e-9, 0.25, 1.0, 3.0]), min_size=n, max_size=n),
    durations=st.lists(st.sampled_from([np.nan, 0.05, 0.5, 2.0]), min_size=n, max_size=n),
    interval=st.sampled_from([0.1, 1.0, 2.5]),
    cyclic=st.booleans(),
)))


def build(case):
    points = np.array(case["coords"]) * case["scale"]
    if case["collinear"]:
        points = points[:, :1] * np.array([1.0, 0.5, 0.1])
    for k, repeat in enumerate(case["repeat"]):
        if repeat and k:
            points[k] = points[k - 1]
    return Timeline(points, case["styles"], case["motion"], cyclic=case["cyclic"],
                    time_interval=case["interval"], segment_duration=case["durations"])


@settings(max_examples=100, deadline=None)
@given(paths, st.lists(st.floats(-20, 60), min_size=1, max_size=20))
def test_property_timeline_is_always_well_formed(case, extra_times):
    try:
        tl = build(case)
    except PathError:
        return
    times = np.concatenate([np.linspace(0, tl.duration, 97), extra_times, tl.arrival_times, tl.departure_times])
    s = tl.sample(times)
    for field in ("position", "direction", "velocity", "speed", "styles"):
        assert np.all(np.isfinite(getattr(s, field))), field
    np.testing.assert_allclose(np.linalg.norm(s.direction, axis=1), 1.0)
    assert np.all(s.speed >= 0)
    assert np.all((s.styles >= 0) & (s.styles <= 1))
    np.testing.assert_allclose(s.styles.sum(axis=1), 1.0)
    expected = np.sum(tl.segment_durations) + np.sum(tl.motion_time)
    assert tl.duration == pytest.approx(expected)
    # At each point on time, and still while it holds.
    tolerance = max(1e-3, 1e-9 * case["scale"])
    for times in (tl.arrival_times, tl.departure_times, (tl.arrival_times + tl.departure_times) / 2):
        np.testing.assert_allclose(tl.sample(times).position, tl.positions, rtol=0, atol=tolerance)
    assert np.all(np.diff(tl.distance(np.linspace(0, tl.duration, 200))) >= -1e-12 * max(tl.length, 1e-9))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none()),
                         min_size=0, max_size=4), min_size=0, max_size=4),
       st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none()), st.booleans())
def test_property_bad_input_only_ever_raises_path_error(coords, number, cyclic):
    n = len(coords)
    for kwargs in (dict(positions=coords), dict(positions=PATH, time_interval=number),
                   dict(positions=PATH, motion_time=[number] * 5),
                   dict(positions=PATH, styles=[[number] * 9] * 5),
                   dict(positions=PATH, segment_duration=[number] * 5),
                   dict(positions=PATH, motion_time=[0.0] * n)):
        try:
            tl = Timeline(cyclic=cyclic, **kwargs)
        except PathError:
            continue
        assert np.all(np.isfinite(tl.lut(10).position))


def test_a_held_style_blends_in_just_before_the_point_and_out_just_after():
    pts = np.array([[0.0, 0, 0], [0, -4, 0], [0, -8, 0], [0, -12, 0]])
    styles = np.zeros((4, NUM_STYLES))
    styles[:, MOVE] = 1.0
    styles[1] = 0.0
    styles[1, SIT] = 1.0
    tl = Timeline(pts, styles, motion_time=[0, 3, 0, 0], time_interval=3.0)
    arrive, depart = tl.arrival_times[1], tl.departure_times[1]
    sit = lambda t: tl.sample(np.atleast_1d(t)).styles[:, SIT]  # noqa: E731
    # Walking the 3 s segment in: no sitting until HOLD_STYLE_LEAD before the point.
    assert np.all(sit(np.linspace(0, arrive - HOLD_STYLE_LEAD, 50)) < 1e-12)
    assert 0.2 < sit(arrive - HOLD_STYLE_LEAD / 2)[0] < 0.8
    np.testing.assert_allclose(sit(np.linspace(arrive, depart, 20)), 1.0, atol=1e-12)
    # ... and up again within HOLD_STYLE_LEAD of leaving.
    assert np.all(sit(np.linspace(depart + HOLD_STYLE_LEAD, tl.duration, 50)) < 1e-12)
    assert np.abs(np.diff(tl.lut().styles, axis=0)).max() < 0.05  # still smooth at 60 Hz
