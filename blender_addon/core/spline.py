"""Centripetal Catmull-Rom spline: the geometry of the authored path.

Barry and Goldman's pyramidal formulation with knot intervals |P[i+1] - P[i]| ** alpha
(alpha = 0.5, centripetal). Unlike the uniform spline of the reference (alpha = 0), the
centripetal one never forms a cusp or a loop inside a segment (Yuksel, Schaefer & Keyser 2011), so sharp
corners and unevenly spaced points give a tight, well-behaved curve.

Each segment i runs from control point i (u = 0) to point i + 1 (u = 1) and is shaped by four
points. Open ends use reflected phantom points (P[-1] = 2 P[0] - P[1], P[N] = 2 P[N-1] - P[N-2]);
a cyclic spline wraps and has N segments instead of N - 1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import PathError

# Knot intervals are raised to at least this fraction of the largest one, so a zero-length
# segment (two equal consecutive points) keeps a positive knot span and its neighbours, which
# divide by that span, stay finite.
KNOT_FLOOR = 1e-9

# The pyramid's three levels: level l blends neighbouring values of the level below with the
# knots (lo[j], hi[j]) (Barry & Goldman 1988); the last level spans the segment itself.
_PYRAMID = (
    (np.array([0, 1, 2]), np.array([1, 2, 3])),
    (np.array([0, 1]), np.array([2, 3])),
    (np.array([1]), np.array([2])),
)


@dataclass(frozen=True)
class ArcLengthTable:
    """Dense samples of a spline with their cumulative horizontal (x, y) arc length."""

    segment: np.ndarray      # (K,) segment index of each sample
    u: np.ndarray            # (K,) parameter in the segment, [0, 1]
    points: np.ndarray       # (K, D) positions
    derivatives: np.ndarray  # (K, D) d/du
    length: np.ndarray       # (K,) cumulative horizontal arc length, length[0] = 0, non-decreasing
    # Horizontal |d/du| at the start and end of each step between samples, in the step's own
    # segment (at a joint the two segments' u run at different rates).
    speed_start: np.ndarray  # (K - 1,)
    speed_end: np.ndarray    # (K - 1,)

    @property
    def parameter(self) -> np.ndarray:
        """Global parameter segment + u: increases along the curve, control point k at k."""
        return self.segment + self.u

    @property
    def total(self) -> float:
        return float(self.length[-1])

    def locate(self, distance) -> tuple[np.ndarray, np.ndarray]:
        """(segment, u) at horizontal arc length `distance` (clamped to the curve).

        Between two samples the speed along the curve is taken to vary linearly (scaled so the
        step's length is the table's), and the quadratic arc length is inverted exactly. Plain
        linear interpolation of u would make the place move in a sawtooth of speed (a few per
        cent at sharp turns) around the smooth speed the caller asked for.
        """
        distance = np.asarray(distance, dtype=float)
        g = self.parameter
        j = np.clip(np.searchsorted(self.length, distance, side="right") - 1, 0, len(g) - 2)
        step = self.length[j + 1] - self.length[j]
        along = np.clip(distance - self.length[j], 0.0, step)
        a, c = self.speed_start[j], self.speed_end[j]
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            # Fraction x of the step: step * (a x + (c - a) x^2 / 2) / ((a + c) / 2) = along.
            scale = 2 * step / (a + c)
            b, q = scale * a, scale * (c - a) / 2
            x = 2 * along / (b + np.sqrt(np.maximum(b * b + 4 * q * along, 0.0)))
            linear = along / step
        x = np.where(np.isfinite(x), x, np.where(np.isfinite(linear), linear, 0.0))
        g = g[j] + np.clip(x, 0.0, 1.0) * (g[j + 1] - g[j])
        segment = np.minimum(np.floor(g), self.segment[-1]).astype(np.intp)
        return segment, g - segment


class CatmullRomSpline:
    """A Catmull-Rom spline through `points` (N, D), D = 2 or 3, N >= 2.

    The pyramid defines each segment; at construction it gives every segment's end points and
    end tangents, and since a segment is a cubic in u these fix its power-basis coefficients
    exactly, so evaluation is a gather and a Horner step per sample.
    """

    def __init__(self, points, cyclic: bool = False, alpha: float = 0.5):
        p = np.array(points, dtype=float)
        if p.ndim != 2 or p.shape[0] < 2 or p.shape[1] not in (2, 3):
            raise PathError("A spline needs at least 2 points with 2 or 3 coordinates each.")
        if not np.all(np.isfinite(p)):
            raise PathError("A spline point has a coordinate that is not a finite number.")
        p.flags.writeable = False
        self.points, self.cyclic, self.alpha = p, bool(cyclic), float(alpha)
        n = len(p)
        if self.cyclic:
            extended = p[np.arange(-1, n + 2) % n]
        else:
            extended = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
        window = np.arange(self.num_segments)[:, None] + np.arange(4)
        control = extended[window]                              # (S, 4, D)
        interval = np.linalg.norm(np.diff(extended, axis=0), axis=1) ** self.alpha
        largest = interval.max()
        interval = np.maximum(interval, KNOT_FLOOR * largest if largest > 0 else 1.0)
        spans = interval[window[:, :3]]                         # (S, 3)
        # Each segment's four knots, shifted so that the segment itself starts at t = 0.
        knots = np.stack([-spans[:, 0], np.zeros(len(spans)), spans[:, 1],
                          spans[:, 1] + spans[:, 2]], axis=1)
        start, end = control[:, 1], control[:, 2]
        m0 = _barry_goldman_derivative(control, knots, 0.0)
        m1 = _barry_goldman_derivative(control, knots, 1.0)
        # Between two equal points the curve is that point (exactly, not up to the knot floor).
        constant = np.all(start == end, axis=1)
        m0[constant] = m1[constant] = 0.0
        # Hermite data -> power basis c0 + c1 u + c2 u^2 + c3 u^3: (4, S, D), one contiguous
        # block per power so that evaluation runs on contiguous arrays.
        self._coefficients = np.stack([start, m0, 3 * (end - start) - 2 * m0 - m1,
                                       2 * (start - end) + m0 + m1])

    @property
    def num_segments(self) -> int:
        return len(self.points) if self.cyclic else len(self.points) - 1

    @property
    def dimension(self) -> int:
        return self.points.shape[1]

    def evaluate(self, segment_index, u) -> np.ndarray:
        """Positions (..., D) at parameter u in [0, 1] of the given segments."""
        (c0, c1, c2, c3), u = self._gather(segment_index, u)
        return ((c3 * u + c2) * u + c1) * u + c0

    def derivative(self, segment_index, u) -> np.ndarray:
        """d/du (..., D) at parameter u in [0, 1] of the given segments."""
        (_, c1, c2, c3), u = self._gather(segment_index, u)
        return (3 * c3 * u + 2 * c2) * u + c1

    def evaluate_with_derivative(self, segment_index, u) -> tuple[np.ndarray, np.ndarray]:
        """Positions and d/du, each (..., D)."""
        (c0, c1, c2, c3), u = self._gather(segment_index, u)
        return ((c3 * u + c2) * u + c1) * u + c0, (3 * c3 * u + 2 * c2) * u + c1

    def _gather(self, segment_index, u) -> tuple[np.ndarray, np.ndarray]:
        seg, u = np.broadcast_arrays(np.asarray(segment_index, dtype=np.intp), np.asarray(u, dtype=float))
        return np.take(self._coefficients, seg, axis=1), u[..., None]

    def dense_parameters(self, samples_per_segment: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """(segment, u) of `samples_per_segment` even steps per segment plus the curve's end."""
        n = int(samples_per_segment)
        if n < 1:
            raise ValueError("samples_per_segment must be at least 1.")
        segment = np.append(np.repeat(np.arange(self.num_segments), n), self.num_segments - 1)
        u = np.append(np.tile(np.arange(n) / n, self.num_segments), 1.0)
        return segment, u

    def sample(self, samples_per_segment: int = 16) -> np.ndarray:
        """A dense polyline (S * samples_per_segment + 1, D) along the whole curve, e.g. to draw it."""
        return self.evaluate(*self.dense_parameters(samples_per_segment))

    def arc_length_table(self, samples_per_segment: int = 64) -> ArcLengthTable:
        """Cumulative horizontal arc length (first two coordinates) at dense samples.

        Control point k sits at sample k * samples_per_segment, so the table's length there is
        the path distance of that point.
        """
        segment, u = self.dense_parameters(samples_per_segment)
        n = int(samples_per_segment)
        # Every segment shares the same u grid: one matrix product per output instead of a gather.
        grid = u[:n, None] ** np.arange(4)                                   # (n, 4)
        slope_grid = np.arange(4) * np.concatenate([np.zeros((n, 1)), grid[:, :3]], axis=1)
        def on_grid(basis):  # (n, 4) x (4, S, D) -> (S * n, D), segment-major
            return np.tensordot(basis, self._coefficients, axes=1).swapaxes(0, 1).reshape(-1, self.dimension)
        points = np.concatenate([on_grid(grid), self.points[-1:] if not self.cyclic else self.points[:1]])
        derivatives = np.concatenate([on_grid(slope_grid), self.derivative(self.num_segments - 1, 1.0)[None]])
        steps = np.hypot(*np.diff(points[:, :2], axis=0).T)
        length = np.concatenate([[0.0], np.cumsum(steps)])
        speed = np.hypot(derivatives[:, 0], derivatives[:, 1])
        # The step ending at a joint ends with its own segment's d/du at u = 1.
        speed_end = speed[1:].copy()
        joint_end = np.sum(self._coefficients[1:] * np.arange(1, 4)[:, None, None], axis=0)[:-1, :2]
        speed_end[n - 1:-1:n] = np.hypot(joint_end[:, 0], joint_end[:, 1])
        return ArcLengthTable(segment, u, points, derivatives, length, speed[:-1], speed_end)


def _barry_goldman_derivative(control: np.ndarray, knots: np.ndarray, u: float) -> np.ndarray:
    """d/du (S, D) of each segment at parameter u, through Barry and Goldman's pyramid.

    control (S, 4, D) are each segment's four points, knots (S, 4) their knot values with the
    segment spanning [knots[:, 1], knots[:, 2]].
    """
    t = (u * knots[:, 2])[:, None, None]
    value, slope = control, np.zeros_like(control)
    for lo, hi in _PYRAMID:
        start = knots[:, lo][..., None]
        span = knots[:, hi][..., None] - start
        w = (t - start) / span
        # Written as a + w (b - a) so that equal points give exactly that point however far the
        # weight extrapolates (next to a zero-length segment w is huge).
        step = value[:, 1:] - value[:, :-1]
        slope = slope[:, :-1] + w * (slope[:, 1:] - slope[:, :-1]) + step / span
        value = value[:, :-1] + w * step
    return slope[:, 0] * knots[:, 2:3]  # d/du = d/dt * the segment's knot span
