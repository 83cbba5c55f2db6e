"""The centripetal Catmull-Rom spline (blender_addon.core.spline)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from blender_addon.core.errors import PathError
from blender_addon.core.spline import CatmullRomSpline

RNG = np.random.default_rng(7)
WANDER = np.cumsum(RNG.normal(size=(7, 3)) * [2.0, 2.0, 0.1], axis=0)


def uniform_catmull_rom(points, segment, u, cyclic=False):
    """The reference's uniform spline (REFERENCE_IMPL.md §1.4), with our phantom end points."""
    n = len(points)
    if cyclic:
        ext = points[np.arange(-1, n + 2) % n]
    else:
        ext = np.concatenate([2 * points[:1] - points[1:2], points, 2 * points[-1:] - points[-2:-1]])
    c0, c1, c2, c3 = (ext[segment + j] for j in range(4))
    u = np.asarray(u)[:, None]
    return 0.5 * (2 * c1 + (c2 - c0) * u + (2 * c0 - 5 * c1 + 4 * c2 - c3) * u ** 2
                  + (-c0 + 3 * c1 - 3 * c2 + c3) * u ** 3)


def self_intersects(polyline) -> bool:
    """Whether two non-adjacent pieces of a 2D polyline cross."""
    a, d = polyline[:-1], np.diff(polyline, axis=0)

    def cross(x, y):
        return x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]

    offset = a[None, :] - a[:, None]
    den = cross(d[:, None], d[None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        s, t = cross(offset, d[None, :]) / den, cross(offset, d[:, None]) / den
    i, j = np.indices(den.shape)
    return bool(np.any((j > i + 1) & (np.abs(den) > 1e-15) & (s > 0) & (s < 1) & (t > 0) & (t < 1)))


def point_parameters(spline):
    """(segment, u) of each control point."""
    n = len(spline.points)
    seg = np.minimum(np.arange(n), spline.num_segments - 1)
    return seg, (np.arange(n) > seg).astype(float)


@pytest.mark.parametrize("cyclic", [False, True])
@pytest.mark.parametrize("points", [WANDER, WANDER[:, :2], WANDER[:2]])
def test_passes_through_every_point(points, cyclic):
    spline = CatmullRomSpline(points, cyclic=cyclic)
    assert spline.num_segments == len(points) - (0 if cyclic else 1)
    np.testing.assert_allclose(spline.evaluate(*point_parameters(spline)), points, atol=1e-12)
    if cyclic:  # the last segment closes the loop
        np.testing.assert_allclose(spline.evaluate(spline.num_segments - 1, 1.0), points[0], atol=1e-12)


@pytest.mark.parametrize("cyclic", [False, True])
def test_alpha_zero_is_the_uniform_spline(cyclic):
    spline = CatmullRomSpline(WANDER, cyclic=cyclic, alpha=0.0)
    seg, u = spline.dense_parameters(9)
    np.testing.assert_allclose(spline.evaluate(seg, u), uniform_catmull_rom(WANDER, seg, u, cyclic), atol=1e-12)


def test_derivative_matches_finite_differences():
    spline = CatmullRomSpline(WANDER)
    seg = np.repeat(np.arange(spline.num_segments), 5)
    u = np.tile(np.linspace(0.05, 0.95, 5), spline.num_segments)
    h = 1e-6
    numeric = (spline.evaluate(seg, u + h) - spline.evaluate(seg, u - h)) / (2 * h)
    np.testing.assert_allclose(spline.derivative(seg, u), numeric, atol=1e-6)
    value, slope = spline.evaluate_with_derivative(seg, u)
    np.testing.assert_array_equal(value, spline.evaluate(seg, u))
    np.testing.assert_array_equal(slope, spline.derivative(seg, u))


@pytest.mark.parametrize("cyclic", [False, True])
def test_c1_in_the_knot_parameter(cyclic):
    # Unevenly spaced points with sharp turns: the tangent direction is continuous at every
    # joint, and so is the velocity with respect to the knot parameter t (u times |dP|^0.5).
    points = np.array([(0, 0, 0), (3, 0, 0.5), (3.2, 0.4, 0.5), (1, 2, 0), (1.1, 2.1, 0), (5, 5, 1)], float)
    spline = CatmullRomSpline(points, cyclic=cyclic)
    segs = np.arange(spline.num_segments)
    joints = segs[:-1] if not cyclic else segs
    after = (joints + 1) % spline.num_segments
    end, start = spline.derivative(joints, np.ones(len(joints))), spline.derivative(after, np.zeros(len(joints)))
    cosine = np.sum(end * start, axis=1) / np.linalg.norm(end, axis=1) / np.linalg.norm(start, axis=1)
    np.testing.assert_allclose(cosine, 1.0, atol=1e-12)
    nxt = np.roll(points, -1, axis=0)
    span = np.linalg.norm(nxt - points, axis=1) ** 0.5  # knot interval of each segment
    np.testing.assert_allclose(end / span[joints, None], start / span[after, None], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("points", [
    [(0, 0), (1, 0), (1.1, 0), (1, 1)],           # a short hop before a sharp turn back
    [(0, 0), (1, 0), (1.05, 0.05), (0, 1)],       # a hairpin around a close point
])
def test_sharp_corner_makes_a_loop_only_in_the_uniform_spline(points):
    points = np.array(points, float)
    spline = CatmullRomSpline(points)
    seg, u = spline.dense_parameters(400)
    assert self_intersects(uniform_catmull_rom(points, seg, u))
    assert not self_intersects(spline.evaluate(seg, u))
    # No cusp either: the speed along the curve stays well away from zero.
    speed = np.linalg.norm(spline.derivative(seg, u), axis=1)
    chord = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert speed.min() > 0.2 * chord.min()


def test_collinear_points_stay_on_the_line_and_never_turn_back():
    x = np.array([0.0, 0.1, 3.0, 3.05, 10.0])
    spline = CatmullRomSpline(np.column_stack([x, 2 * x, np.zeros_like(x)]))
    curve = spline.sample(100)
    np.testing.assert_allclose(curve[:, 1], 2 * curve[:, 0], atol=1e-12)
    assert np.all(np.diff(curve[:, 0]) > 0)


@pytest.mark.parametrize("cyclic", [False, True])
def test_duplicate_points_give_a_constant_segment_and_finite_neighbours(cyclic):
    points = np.array([(0, 0, 0), (0, 0, 0), (1, 0, 0), (1, 0, 0), (1, 0, 0), (2, 1, 0), (2, 1, 0)], float)
    spline = CatmullRomSpline(points, cyclic=cyclic)
    seg, u = spline.dense_parameters(32)
    value, slope = spline.evaluate_with_derivative(seg, u)
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(slope))
    for k in (0, 2, 3, 5):  # segments between equal points
        on = seg == k
        np.testing.assert_array_equal(value[on], np.broadcast_to(points[k], value[on].shape))
        np.testing.assert_array_equal(slope[on], 0.0)
    np.testing.assert_allclose(spline.evaluate(*point_parameters(spline)), points, atol=1e-12)
    # The segment between distinct points stays between them (no overshoot, no NaN).
    assert np.all((value[seg == 1, 0] >= 0) & (value[seg == 1, 0] <= 1))


def test_all_points_equal():
    spline = CatmullRomSpline(np.ones((4, 3)))
    value, slope = spline.evaluate_with_derivative(*spline.dense_parameters(8))
    np.testing.assert_array_equal(value, 1.0)
    np.testing.assert_array_equal(slope, 0.0)
    assert spline.arc_length_table(8).total == 0.0


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1e3, 1e5])
def test_shape_does_not_depend_on_scale(scale):
    # Centripetal knots scale uniformly with the points, so the curve scales with them.
    reference = CatmullRomSpline(WANDER).sample(16)
    scaled = CatmullRomSpline(WANDER * scale).sample(16)
    np.testing.assert_allclose(scaled / scale, reference, rtol=1e-9, atol=1e-9)


def test_arc_length_of_a_line_and_a_circle():
    line = CatmullRomSpline([(0, 0, 5), (1, 0, 0), (4, 0, -3), (4.5, 0, 0)]).arc_length_table()
    assert line.total == pytest.approx(4.5, rel=1e-12)  # horizontal only: the height does not count
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    circle = CatmullRomSpline(np.column_stack([np.cos(angles), np.sin(angles)]) * 3, cyclic=True)
    table = circle.arc_length_table()
    assert table.total == pytest.approx(2 * np.pi * 3, rel=1e-3)
    assert np.all(np.diff(table.length) > 0) and table.length[0] == 0.0
    # locate() inverts the table: control point k sits at sample k * 64.
    seg, u = table.locate(table.length[::64])
    np.testing.assert_allclose(seg + u, np.arange(13), atol=1e-12)
    np.testing.assert_allclose(circle.evaluate(seg, u), np.vstack([circle.points, circle.points[:1]]), atol=1e-12)


@pytest.mark.parametrize("points", [[(0, 0, 0)], [], [(0, 0, 0, 0), (1, 1, 1, 1)], [(0, np.nan), (1, 1)],
                                    [(0, np.inf, 0), (1, 1, 1)]])
def test_invalid_points_raise_path_error(points):
    with pytest.raises(PathError):
        CatmullRomSpline(points)


coordinate_sets = st.integers(2, 9).flatmap(lambda n: st.tuples(
    st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3), min_size=n, max_size=n),
    st.lists(st.integers(0, 3), min_size=n, max_size=n),   # 0: repeat the previous point
    st.sampled_from([1e-6, 1e-3, 1.0, 1e3, 1e5]),
    st.booleans(), st.booleans()))


@settings(max_examples=100, deadline=None)
@given(coordinate_sets)
def test_property_always_finite_and_through_the_points(case):
    coords, kinds, scale, cyclic, collinear = case
    points = np.array(coords) * scale
    if collinear:
        points = points[:, :1] * np.array([1.0, -2.0, 0.5])
    for k in range(1, len(points)):
        if kinds[k] == 0:
            points[k] = points[k - 1]
    spline = CatmullRomSpline(points, cyclic=cyclic)
    value, slope = spline.evaluate_with_derivative(*spline.dense_parameters(16))
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(slope))
    np.testing.assert_allclose(spline.evaluate(*point_parameters(spline)), points, rtol=0, atol=1e-9 * scale)
    table = spline.arc_length_table(16)
    assert np.all(np.diff(table.length) >= 0)
    # The curve stays near its control points (no blow-up next to zero-length segments).
    extent = np.ptp(points, axis=0).max()
    assert np.all(np.abs(value - points.mean(axis=0)) <= 3 * extent + 1e-9 * scale)
