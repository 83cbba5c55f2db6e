"""The control signal: a 111-point trajectory buffer blended toward the authored timeline.

Everything here takes and gives arrays batched over characters (leading axis B;
the buffer steps them one by one inside, in Python complex numbers x + iz) and lives in the
network's ground plane: 2D vectors are (x, z) of the network frame (`axes`). A root frame is a
ground position plus a unit facing direction; its local +X is the character's left, +Z its
forward.

One step (REFERENCE_IMPL.md §3.5, §3.9, with its flaws fixed):
1. `blend_toward`: pull the future half of the buffer toward the authored
   timeline (re-timed from where the character is: `AuthoredSignal.window_parts`),
   by `control` (tau) times the style gate;
2. `write_samples`: sample 12 points relative to the current root (into the network's input);
3. `advance`: shift the past, move the root by the network's root motion
   (scaled by the style gate), and correct the future by the network's
   prediction, by `correction` (rho) times the style gate.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import axes
from .features import (BUFFER_POINTS, BUFFER_ROOT, FPS, NUM_FUTURE_SAMPLES, NUM_STYLES, OUTPUT, ROOT_SAMPLE,
                       SAMPLE_BUFFER_INDICES, SAMPLE_STRIDE, SAMPLE_STYLES, STATIC_STYLES, STYLE_INDEX)
from .rotations import normalize

DEFAULT_CONTROL = 0.6     # tau: how strongly the authored path steers the future trajectory
DEFAULT_CORRECTION = 0.6  # rho: how strongly the network's own prediction replaces the future
STYLE_BLEND = 0.95        # styles follow the authored timeline almost at once
STYLE_SCAN_FLOOR = 1e-20  # `AuthoredSignal.blended_styles` sums the blend's terms down to this weight
TRAVEL_SPEED = 0.5        # m/s: authored travel at least this fast is never gated by style
# From a trot to a canter the authored velocities are followed less and less (positions and
# directions as ever): at speed the network's own sense of its gait steers through a bend better
# than the spline's velocities do (measured: canter figure eight 16.5 -> 7.8 cm mean deviation,
# 4 m/s circles of 6 and 10 m radius 19.9 -> 7.7 and 12.8 -> 5.1 cm; walking paths unchanged).
FAST_SPEEDS = (2.0, 4.0)  # m/s: full velocity follow at the first, FAST_VELOCITY_FOLLOW from the second
FAST_VELOCITY_FOLLOW = 0.4
FUTURE_FRAMES = BUFFER_POINTS - BUFFER_ROOT - 1  # 50
WINDOW_OFFSETS = np.arange(FUTURE_FRAMES + 1)  # the authored window's points: buffer indices 60 + these
# The future points the network reads (buffer indices 70, 80, .. 110), as frames after the root;
# they are the predicted samples 1 .. 5 exactly (`TrajectoryBuffer`).
SAMPLED_FUTURE = tuple(range(SAMPLE_STRIDE, NUM_FUTURE_SAMPLES * SAMPLE_STRIDE, SAMPLE_STRIDE))
PROGRESS_BEHIND = 60      # frames: how late a character may run and still find its place on the path
PROGRESS_AHEAD = 30       # ... and how early
PROGRESS_TIE_BREAK = 1e-3  # m per frame: among equally near path points, prefer the clock's
_IDLE = STYLE_INDEX["idle"]
_STATIC = np.isin(np.arange(NUM_STYLES), [STYLE_INDEX[s] for s in STATIC_STYLES]).astype(np.float64)
_MOVE = np.eye(NUM_STYLES)[STYLE_INDEX["move"]]  # all-zero styles mean "move"


def style_gate(styles: np.ndarray) -> np.ndarray:
    """How much the character may travel, from style vectors (..., 9) (each in [0, 1]): 1 while
    moving, toward 0 when idle or performing a static style (sit, stand, lie, eat, hydrate). The
    bases are clamped so a style sum a little above 1 can never produce NaN."""
    not_idle = np.maximum(1.0 - styles[..., _IDLE], 0.0)
    not_static = np.maximum(1.0 - styles @ _STATIC, 0.0)
    return np.minimum(np.sqrt(np.sqrt(not_idle)), np.sqrt(not_static))


def normalise_styles(styles: np.ndarray) -> np.ndarray:
    """Clamp to [0, 1] and make each style vector sum to 1 (all zero: move)."""
    styles = np.minimum(np.maximum(styles, 0.0), 1.0)
    total = styles.sum(-1, keepdims=True)
    return np.where(total > 1e-9, styles / np.maximum(total, 1e-9), _MOVE)


# --- root frames on the ground --------------------------------------------------------------

# The helpers fill preallocated arrays rather than np.stack: they run several times per
# 60 Hz frame, where numpy's per-call overhead is most of the cost.

def frame_matrix(facing: np.ndarray) -> np.ndarray:
    """(..., 2, 2) M with `v @ M` = v in the frame of `facing` and `v @ M^T` back in the world."""
    fx, fz = facing[..., 0], facing[..., 1]
    m = np.empty(facing.shape[:-1] + (2, 2))
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = fz, fx, -fx, fz
    return m


def to_local(v: np.ndarray, facing: np.ndarray) -> np.ndarray:
    """World ground vectors (..., 2) into the frame of `facing` (..., 2); broadcasts."""
    return (v[..., None, :] @ frame_matrix(facing))[..., 0, :]


def to_world(v: np.ndarray, facing: np.ndarray) -> np.ndarray:
    """Inverse of `to_local`."""
    return (v[..., None, :] @ np.swapaxes(frame_matrix(facing), -1, -2))[..., 0, :]


def turn(facing: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate ground directions by `angle` radians about up (positive turns +Z toward +X)."""
    c, s = np.cos(angle), np.sin(angle)
    fx, fz = facing[..., 0], facing[..., 1]
    out = np.empty(np.broadcast_shapes(fx.shape, np.shape(c)) + (2,))
    out[..., 0], out[..., 1] = c * fx + s * fz, c * fz - s * fx
    return out


def yaw_between(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Signed angle (radians) that `turn` needs to rotate direction `start` onto `end`."""
    cross = start[..., 1] * end[..., 0] - start[..., 0] * end[..., 1]
    return np.arctan2(cross, np.sum(start * end, axis=-1))


def to_local_factor(facing: complex) -> complex:
    """v * this: the ground vector v, as a complex number x + iz, in the frame of the unit
    direction `facing` (x + iz), as `to_local` turns it."""
    return 1j * facing.conjugate()


def to_world_factor(facing: complex) -> complex:
    """The inverse of `to_local_factor`."""
    return -1j * facing


def root_matrix(facing: np.ndarray) -> np.ndarray:
    """3D rotation (..., 3, 3) of a root frame facing `facing` (x, z): columns left, up, forward."""
    fx, fz = facing[..., 0], facing[..., 1]
    r = np.zeros(facing.shape[:-1] + (3, 3))
    r[..., 0, 0], r[..., 2, 0], r[..., 1, 1], r[..., 0, 2], r[..., 2, 2] = fz, -fx, 1.0, fx, fz
    return r


def ground3(xz: np.ndarray, height: float | np.ndarray = 0.0) -> np.ndarray:
    """Lift ground (x, z) points to 3D network points at `height`."""
    out = np.empty(xz.shape[:-1] + (3,))
    out[..., 0], out[..., 1], out[..., 2] = xz[..., 0], height, xz[..., 1]
    return out


# --- the authored signal ----------------------------------------------------------------------

# Packed ground vectors: track[..., 0, :] position, [..., 1, :] facing, [..., 2, :] velocity.
POS, DIR, VEL = 0, 1, 2


@dataclass
class AuthoredSignal:
    """Timelines sampled at 60 Hz in the network ground frame, padded to a common length L."""
    track: np.ndarray    # (B, L, 3, 2) position, unit direction, velocity
    speed: np.ndarray    # (B, L)
    styles: np.ndarray   # (B, L, 9)
    height: np.ndarray   # (B, L) Blender z of the path
    frames: np.ndarray   # (B,) 60 Hz frames in each timeline, both ends included

    @classmethod
    def from_timelines(cls, timelines, lookahead: int = BUFFER_POINTS - BUFFER_ROOT,
                       settle: float = 0.0) -> "AuthoredSignal":
        """settle: seconds to go on past each timeline's end (an open one holds its last point, a
        cyclic one goes on round), one number or one per timeline."""
        settles = np.broadcast_to(np.asarray(settle, dtype=np.float64), (len(timelines),))
        frames = np.array([int(np.ceil((t.duration + s) * FPS - 1e-9)) + 1 for t, s in zip(timelines, settles)])
        length = int(frames.max()) + lookahead
        parts = []
        for timeline in timelines:
            # Past the end the timeline clamps (open) or wraps (cyclic) by itself.
            s = timeline.sample(np.arange(length) / FPS)
            track = np.stack([axes.ground_to_network(s.position[:, :2]),
                              normalize(axes.ground_to_network(s.direction[:, :2]), fallback=(0.0, 1.0)),
                              axes.ground_to_network(s.velocity[:, :2])], axis=1)
            parts.append((track, s.speed, normalise_styles(s.styles), s.position[:, 2]))
        track, speed, styles, height = (np.stack(a) for a in zip(*parts))
        return cls(track, speed, styles, height, frames)

    def select(self, characters: list[int]) -> "AuthoredSignal":
        """The signal of these characters alone (the common length kept)."""
        return AuthoredSignal(self.track[characters], self.speed[characters], self.styles[characters],
                              self.height[characters], self.frames[characters])

    def window(self, frame: int, root: np.ndarray | None = None) -> "AuthoredSignal":
        """`window_parts` of all 51 points as a signal of its own (B, 51 frames; styles on the clock),
        root (B, 2) as (x, z)."""
        vectors, speed = self.window_parts(frame, None if root is None else _complex_points(root))
        b, n = len(vectors), len(vectors[0])
        track = np.array(vectors, dtype=np.complex128).view(np.float64).reshape(b, n, 3, 2)
        return AuthoredSignal(track, np.array(speed), self.styles[:, frame:frame + n],
                              self.height[:, frame:frame + n], self.frames)

    def window_parts(self, frame: int, root: list[complex] | None = None,
                     offsets: np.ndarray = WINDOW_OFFSETS) -> tuple[list, list]:
        """The authored points for buffer indices 60 + offsets (offsets in 0..50) at reference
        frame `frame`: per character a list of their (position, direction, velocity) ground vectors
        (Python complex numbers x + iz, as `TrajectoryBuffer` keeps them) and a list of their speeds.

        Without `root`: the timeline's frames `frame + offsets`. With the characters'
        root positions `root` (x + iz each): the path from where each character is (`progress`) to where
        the timeline will be at `frame + 50`, re-timed evenly over the 50 frames, velocities and
        speeds scaled to match. A character running late then sees the path start under its feet
        and a trajectory that asks it to hurry, instead of a path starting a metre ahead that it
        can only reach by cutting the bend (the canter figure eight cut 28 cm inside that way).
        (Styles stay on the clock: `blended_styles`.)"""
        vector_table, speed_table = self._tables
        if root is None:
            frames = (frame + offsets).tolist()
            return ([[table[f] for f in frames] for table in vector_table],
                    [[table[f] for f in frames] for table in speed_table])
        last = self.speed.shape[1] - 1
        offsets = offsets.tolist()
        vectors, speeds = [], []
        for vector_rows, speed_row, start in zip(vector_table, speed_table, self._starts(frame, root)):
            rate = (frame + FUTURE_FRAMES - start) / FUTURE_FRAMES
            points, point_speeds = [], []
            for o in offsets:
                at = start + rate * o
                low = int(at)  # at >= 0: truncation is floor
                high, t = min(low + 1, last), at - low
                (p0, d0, v0), (p1, d1, v1) = vector_rows[low], vector_rows[high]
                # The velocity and speed that catch up.
                points.append((p0 + t * (p1 - p0), _unit(d0 + t * (d1 - d0)), (v0 + t * (v1 - v0)) * rate))
                point_speeds.append((speed_row[low] + t * (speed_row[high] - speed_row[low])) * rate)
            vectors.append(points)
            speeds.append(point_speeds)
        return vectors, speeds

    @cached_property
    def _tables(self) -> tuple[list, list]:
        """Per character, every frame's (position, direction, velocity) as Python complex numbers,
        and every frame's speed: for the per-character Python of `window_parts`."""
        b, length = self.speed.shape
        vectors = [[tuple(v) for v in rows] for rows in self.track.reshape(b, length, 6).view(np.complex128).tolist()]
        return vectors, self.speed.tolist()

    @cached_property
    def blended_styles(self) -> tuple[np.ndarray, np.ndarray]:
        """(B, STYLE_PAD + S, 6, 9) the styles of the buffer's kept points (the root and its
        future) after each step's blend and (B, STYLE_PAD + S) the root's style gate, for the S
        steps the signal's length allows: index STYLE_PAD + k after step k, STYLE_PAD - 1 before
        the first (the authored styles at the kept offsets), and that first state before it too,
        so the past of the first steps reads it. The styles follow the clock, not the character,
        so they are known before the rollout.

        Step k's blend is s_k = keep s_(k-1) + STYLE_BLEND a_k (keep = 1 - STYLE_BLEND, a_k the
        authored styles at the kept offsets from frame k), summed for all steps at once by doubling:
        after the pass with shift d each s_k holds its terms back to k - 2d + 1 (keep^d times the
        partial sums d steps before); the passes stop where keep^d is below STYLE_SCAN_FLOOR, as
        the terms further back change no style (a share of 1 at most) by more than that."""
        steps = self.speed.shape[1] - FUTURE_FRAMES
        styles = np.empty((len(self.speed), STYLE_PAD + steps, len(KEPT_OFFSETS), NUM_STYLES))
        before = self.styles[:, KEPT_OFFSETS]
        styles[:, :STYLE_PAD] = before[:, None]
        blended = styles[:, STYLE_PAD:]
        np.multiply(self.styles[:, np.arange(steps)[:, None] + KEPT_OFFSETS], STYLE_BLEND, out=blended)
        keep = 1.0 - STYLE_BLEND
        blended[:, 0] += keep * before
        shift, factor = 1, keep
        while shift < steps and factor > STYLE_SCAN_FLOOR:
            blended[:, shift:] += factor * blended[:, :-shift]  # the right side is read before the sum is stored
            shift, factor = 2 * shift, factor * factor
        return styles, style_gate(styles[:, :, 0])

    @cached_property
    def _vertex_terms(self) -> np.ndarray:
        """(B, L, 4) per frame j the coefficients that give, times (x, z, 1, frame) of a root and a
        reference frame, the cost `_starts` ranks frame j's path point by: its squared distance
        plus (PROGRESS_TIE_BREAK x (j - frame)) squared, less the terms that are the same for every j."""
        x, z = self.track[:, :, POS, 0], self.track[:, :, POS, 1]
        j = np.arange(x.shape[1], dtype=np.float64)
        tie = PROGRESS_TIE_BREAK * PROGRESS_TIE_BREAK
        return np.ascontiguousarray(np.stack([-2.0 * x, -2.0 * z, x * x + z * z + tie * j * j,
                                              np.broadcast_to(-2.0 * tie * j, x.shape)], axis=-1))

    def progress(self, frame: int, root: np.ndarray) -> np.ndarray:
        """(B,) the fractional 60 Hz frame of each timeline's path nearest to `root` (B, 2), searched
        from PROGRESS_BEHIND frames before `frame` to PROGRESS_AHEAD after (so a path that crosses
        itself is never confused with its other pass). Ties (a held point: many frames, one place)
        go to the frame nearest `frame`."""
        return np.array(self._starts(frame, _complex_points(root)))

    def _starts(self, frame: int, root: list[complex]) -> list[float]:
        """`progress` as a list. The path point nearest to the root is searched among the frames'
        points (one matrix product) and then on the two steps of the path at the nearest one: a
        nearer point inside another step is nearer by less than half a step (at most 3.5 cm at
        4 m/s), where the two passes of a path doubling back on itself touch."""
        lo, hi = max(0, frame - PROGRESS_BEHIND), min(self.track.shape[1] - 1, frame + PROGRESS_AHEAD)
        if hi == lo:
            return [float(lo)] * len(root)
        starts = []
        for rows, terms, here in zip(self._tables[0], self._vertex_terms, root):
            j = int(terms[lo:hi + 1].dot(np.array((here.real, here.imag, 1.0, frame))).argmin()) + lo
            best, best_cost = float(j), math.inf
            for first in range(max(j - 1, lo), min(j + 1, hi)):  # the steps lo .. hi - 1 that touch j
                point = rows[first][POS]
                step = rows[first + 1][POS] - point
                away = here - point
                length_sq = step.real * step.real + step.imag * step.imag
                t = min(max((away.real * step.real + away.imag * step.imag) / max(length_sq, 1e-12), 0.0), 1.0)
                gap, late = away - t * step, PROGRESS_TIE_BREAK * (first + t - frame)
                cost = gap.real * gap.real + gap.imag * gap.imag + late * late
                if cost < best_cost:
                    best, best_cost = first + t, cost
            starts.append(best)
        return starts


# --- the trajectory buffer --------------------------------------------------------------------

class TrajectoryBuffer:
    """REFERENCE_IMPL.md's 111 points per character (60 past frames, the current root at index 60,
    50 future frames), keeping the ones that matter: every future point evolves on its own (it is
    blended toward the authored point at its offset, moves and turns with the root, and is
    corrected toward the prediction at its offset), and the network reads only every tenth, so the
    45 future points between those never feed back and are not kept; the past is the roots of the
    last 60 steps.

    A point is its position, direction and velocity, Python complex numbers x + iz (turning a
    ground vector into or out of a root frame is one multiplication, `to_local_factor`), and its
    speed, stepped one character at a time: a few dozen complex operations cost less than numpy's
    overhead per call on such small arrays. Its styles follow the clock alone and are read from
    the authored signal (`AuthoredSignal.blended_styles`)."""

    def __init__(self, authored: AuthoredSignal):
        # The future starts as the authored future, the root standing still at the first point.
        vectors, speeds = authored.window_parts(0, offsets=KEPT_OFFSETS)
        self.points = [[[*v, s] for v, s in zip(rows, row_speeds)] for rows, row_speeds in zip(vectors, speeds)]
        for points in self.points:  # per character: [position, direction, velocity, speed] of each point
            points[0][VEL] = 0j
        still = [(points[0][POS], points[0][DIR], 0j, 0.0) for points in self.points]
        self.past = [deque([root] * BUFFER_ROOT, maxlen=BUFFER_ROOT) for root in still]
        self.travel = [0.0] * len(self.points)
        self.styles, gates = authored.blended_styles
        self.gates = gates.tolist()
        self.step = 0  # the loop's step this state enters

    def root_points(self) -> list[tuple[complex, complex]]:
        """Each root's position and facing (x + iz)."""
        return [(points[0][POS], points[0][DIR]) for points in self.points]

    def last_step_moves(self) -> list[tuple[complex, complex]]:
        """Per character (turn, shift): a ground point p (x + iz) relative to the root one step ago
        (buffer index 59) is p * turn + shift relative to the current root (index 60)."""
        moves = []
        for past, points in zip(self.past, self.points):
            (before, before_facing), (here, facing) = past[-1][:2], points[0][:2]
            to_here = to_local_factor(facing)
            moves.append((to_world_factor(before_facing) * to_here, (before - here) * to_here))
        return moves

    def blend_toward(self, authored: tuple, control: list[float]) -> None:
        """Pull the root's speed and the future toward this step's authored window at the kept
        points (`AuthoredSignal.window_parts` at KEPT_OFFSETS), by `control` (tau) per character.
        (The root's position, direction and velocity move only by the network's root motion.)"""
        before = STYLE_PAD + self.step - 1  # the styles' state before this step's blend
        for b, (points, targets, target_speeds, control) in enumerate(zip(self.points, *authored, control)):
            now_speed = abs(targets[0][VEL])
            self.travel[b] = travel = min(now_speed / TRAVEL_SPEED, 1.0)
            w = control * max(self.gates[b][before], travel)
            w_vel = w * _velocity_follow(now_speed)
            root = points[0]
            root[SPEED] += w * (target_speeds[0] - root[SPEED])
            for p, (position, direction, velocity), speed in zip(points[1:], targets[1:], target_speeds[1:]):
                p[POS] += w * (position - p[POS])
                p[DIR] = _unit(p[DIR] + w * (direction - p[DIR]))
                p[VEL] += w_vel * (velocity - p[VEL])
                p[SPEED] += w * (speed - p[SPEED])

    def write_samples(self, out: np.ndarray) -> None:
        """The network's trajectory samples relative to the current root into `out` (B, 12,
        features.TRAJ_IN_WIDTH): the trajectory part of the network's input, written where it is read."""
        values = []  # per character and sample: position, direction, velocity, speed (its imaginary part 0)
        for past, points in zip(self.past, self.points):
            here, to_local = points[0][POS], to_local_factor(points[0][DIR])
            for p, d, v, s in [past[i] for i in _PAST_SAMPLES] + points:
                values += ((p - here) * to_local, d * to_local, v * to_local, s)
        # The speeds' imaginary parts land on the first style, written after them.
        out[..., :SAMPLE_STYLES.start + 1] = np.array(values, dtype=np.complex128).view(np.float64).reshape(
            len(out), len(out[0]), SAMPLE_STYLES.start + 1)
        k = STYLE_PAD + self.step
        out[:, :ROOT_SAMPLE, SAMPLE_STYLES] = self.styles[:, k - BUFFER_ROOT:k:SAMPLE_STRIDE, 0]
        out[:, ROOT_SAMPLE:, SAMPLE_STYLES] = self.styles[:, k]

    def advance(self, y: np.ndarray, correction: list[float]) -> None:
        """Apply one network step (its output y, (B, 367) float32), correcting the future by
        `correction` (rho) per character.

        y's root motion is dx, dyaw, dz per second in the current root frame; its trajectory block
        the 6 samples (the new root, +1/6 .. +5/6 s; position, direction, velocity) in the new root
        frame, of which the kept future points are samples 1 .. 5.
        """
        n = len(y)
        predicted = y[:, OUTPUT.traj].view(np.complex64).reshape(n, -1, 3).tolist()
        after = STYLE_PAD + self.step  # the styles' state after this step's blend
        for b, (motion, samples, past, points, correction) in enumerate(zip(
                y[:, OUTPUT.root].tolist(), predicted, self.past, self.points, correction)):
            root = points[0]
            gate = max(self.gates[b][after], self.travel[b])
            past.append(tuple(root))  # the past shifts by a frame (the oldest drops out)
            sideways, yaw, forward = (m * (gate / FPS) for m in motion)
            step = complex(sideways, forward)
            turned = complex(math.cos(yaw), -math.sin(yaw))  # a ground vector times this: turned by the yaw
            moved = step * to_world_factor(root[DIR])
            root[POS] += moved
            root[DIR] = _unit(root[DIR] * turned)
            root[VEL] = moved * FPS
            # The future moves and turns with the root (the step seen from the new root frame),
            # then is corrected toward the network's prediction, brought into the world.
            to_world = to_world_factor(root[DIR])
            shift = step * to_world
            g = correction * gate
            for p, (position, direction, velocity) in zip(points[1:], samples[1:]):
                position, direction, velocity = position * to_world, direction * to_world, velocity * to_world
                moved_position = p[POS] + shift
                # The predicted position, smoothed against the point's own moved one plus the velocity.
                smoothed = 0.5 * (moved_position + velocity / FPS) + 0.5 * (position + root[POS])
                p[POS] = moved_position + g * (smoothed - moved_position)
                turned_direction = p[DIR] * turned
                p[DIR] = _unit(turned_direction + g * (_unit(direction) - turned_direction))
                moved_velocity = p[VEL] + shift * FPS
                p[VEL] = moved_velocity + g * (velocity - moved_velocity)
        self.step += 1

    def snapshot(self) -> tuple:
        """The buffer's state, for `restore` (on a buffer of the same authored styles up to here)."""
        return ([[list(p) for p in points] for points in self.points],
                [deque(past, maxlen=BUFFER_ROOT) for past in self.past], list(self.travel), self.step)

    def restore(self, snapshot: tuple) -> None:
        points, past, travel, self.step = snapshot
        self.points = [[list(p) for p in rows] for rows in points]
        self.past = [deque(rows, maxlen=BUFFER_ROOT) for rows in past]
        self.travel = list(travel)


def _unit(v: complex) -> complex:
    """One ground direction at unit length; a zero vector stays zero."""
    return v / max(abs(v), 1e-9)


def _velocity_follow(speed: float) -> float:
    """How much of the authored velocity the future follows: 1 up to the first of FAST_SPEEDS,
    falling linearly to FAST_VELOCITY_FOLLOW at the second."""
    low, high = FAST_SPEEDS
    return 1.0 + (FAST_VELOCITY_FOLLOW - 1.0) * min(max((speed - low) / (high - low), 0.0), 1.0)


def _complex_points(xz: np.ndarray) -> list[complex]:
    """(B, 2) ground points (x, z) as Python complex numbers x + iz."""
    return np.ascontiguousarray(xz, dtype=np.float64).view(np.complex128)[:, 0].tolist()


KEPT_OFFSETS = np.array([0, *SAMPLED_FUTURE])  # the root and the kept future points
STYLE_PAD = BUFFER_ROOT + 1  # `AuthoredSignal.blended_styles`' index of the state after step 0
SPEED = 3  # a point's speed, after its POS, DIR, VEL vectors
_PAST_SAMPLES = SAMPLE_BUFFER_INDICES[:ROOT_SAMPLE].tolist()  # the network's past samples: buffer indices 0, 10, .. 50
