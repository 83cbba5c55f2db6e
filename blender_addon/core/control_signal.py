"""The control signal: a 111-point trajectory buffer blended toward the authored timeline.

Everything here takes and gives arrays batched over characters (leading axis B;
the buffer steps them one by one inside) and lives in the network's ground plane: 2D vectors are (x, z) of the network frame (`axes`).
A root frame is a ground position plus a unit facing direction; its local +X is
the character's left, +Z its forward.

One step (REFERENCE_IMPL.md §3.5, §3.9, with its flaws fixed):
1. `blend_toward`: pull the future half of the buffer toward the authored
   timeline (re-timed from where the character is: `AuthoredSignal.window_rows`),
   by `control` (tau) times the style gate;
2. `network_samples`: sample 12 points relative to the current root;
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
from .features import (BUFFER_POINTS, BUFFER_ROOT, FPS, NUM_FUTURE_SAMPLES, NUM_STYLES, ROOT_SAMPLE,
                       SAMPLE_BUFFER_INDICES, SAMPLE_DIR, SAMPLE_POS, SAMPLE_SPEED, SAMPLE_STRIDE, SAMPLE_STYLES,
                       SAMPLE_VEL, STATIC_STYLES, STYLE_INDEX, TRAJ_IN_WIDTH)
from .rotations import normalize

DEFAULT_CONTROL = 0.6     # tau: how strongly the authored path steers the future trajectory
DEFAULT_CORRECTION = 0.6  # rho: how strongly the network's own prediction replaces the future
STYLE_BLEND = 0.95        # styles follow the authored timeline almost at once
TRAVEL_SPEED = 0.5        # m/s: authored travel at least this fast is never gated by style
# From a trot to a canter the authored velocities are followed less and less (positions and
# directions as ever): at speed the network's own sense of its gait steers through a bend better
# than the spline's velocities do (measured: canter figure eight 16.5 -> 7.8 cm mean deviation,
# 4 m/s circles of 6 and 10 m radius 19.9 -> 7.7 and 12.8 -> 5.1 cm; walking paths unchanged).
FAST_SPEEDS = (2.0, 4.0)  # m/s: full velocity follow at the first, FAST_VELOCITY_FOLLOW from the second
FAST_VELOCITY_FOLLOW = 0.4
FUTURE_FRAMES = BUFFER_POINTS - BUFFER_ROOT - 1  # 50
WINDOW_OFFSETS = tuple(range(FUTURE_FRAMES + 1))  # the authored window's points: buffer indices 60 + these
# The future points the network reads (buffer indices 70, 80, .. 110), as frames after the root;
# they are the predicted samples 1 .. 5 exactly (`TrajectoryBuffer`).
SAMPLED_FUTURE = tuple(range(SAMPLE_STRIDE, NUM_FUTURE_SAMPLES * SAMPLE_STRIDE, SAMPLE_STRIDE))
PROGRESS_BEHIND = 60      # frames: how late a character may run and still find its place on the path
PROGRESS_AHEAD = 30       # ... and how early
PROGRESS_TIE_BREAK = 1e-3  # m per frame: among equally near path points, prefer the clock's
_IDLE = STYLE_INDEX["idle"]
_STATIC = tuple(STYLE_INDEX[s] for s in STATIC_STYLES)
_MOVE = np.eye(NUM_STYLES)[STYLE_INDEX["move"]]  # all-zero styles mean "move"


def style_gate(styles) -> float:
    """How much the character may travel, from one style vector (9 floats): 1 while moving,
    toward 0 when idle or performing a static style (sit, stand, lie, eat, hydrate). The bases
    are clamped so a style sum a little above 1 can never produce NaN."""
    not_idle = min(max(1.0 - styles[_IDLE], 0.0), 1.0)
    not_static = min(max(1.0 - sum(styles[i] for i in _STATIC), 0.0), 1.0)
    return min(math.sqrt(math.sqrt(not_idle)), math.sqrt(not_static))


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


def _unit(x: float, z: float) -> tuple[float, float]:
    """One ground direction at unit length; a zero vector stays zero."""
    length = max(math.sqrt(x * x + z * z), 1e-9)
    return x / length, z / length


def _velocity_follow(speed: float) -> float:
    """How much of the authored velocity the future follows: 1 up to the first of FAST_SPEEDS,
    falling linearly to FAST_VELOCITY_FOLLOW at the second."""
    low, high = FAST_SPEEDS
    return 1.0 + (FAST_VELOCITY_FOLLOW - 1.0) * min(max((speed - low) / (high - low), 0.0), 1.0)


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
        """`window_packed` of all 51 points as a signal of its own (B, 51 frames)."""
        packed = self.window_packed(frame, root)
        b, n = packed.shape[:2]
        return AuthoredSignal(packed[..., :6].reshape(b, n, 3, 2), packed[..., SAMPLE_SPEED],
                              packed[..., SAMPLE_STYLES], self.height[:, frame:frame + n], self.frames)

    def window_packed(self, frame: int, root: np.ndarray | None = None,
                      offsets: tuple[int, ...] = WINDOW_OFFSETS) -> np.ndarray:
        """`window_rows` as an array (B, len(offsets), TRAJ_IN_WIDTH)."""
        return np.array(self.window_rows(frame, root, offsets))

    def window_rows(self, frame: int, root: np.ndarray | None = None,
                    offsets: tuple[int, ...] = WINDOW_OFFSETS) -> list[list[list[float]]]:
        """Per character, the authored points for buffer indices 60 + offsets (offsets in 0..50)
        at reference frame `frame`, each a row of TRAJ_IN_WIDTH floats packed as the network's
        trajectory samples (`features.SAMPLE_POS` ...): for the per-character Python loop.

        Without `root`: the timeline's frames `frame + offsets`. With the characters'
        root positions `root` (B, 2): the path from where each character is (`progress`) to where
        the timeline will be at `frame + 50`, re-timed evenly over the 50 frames, velocities and
        speeds scaled to match. A character running late then sees the path start under its feet
        and a trajectory that asks it to hurry, instead of a path starting a metre ahead that it
        can only reach by cutting the bend (the canter figure eight cut 28 cm inside that way).
        Styles stay on the clock."""
        if root is None:
            return [[table[frame + o] for o in offsets] for table in self._table]
        out = []
        for start, table in zip(self.progress(frame, root).tolist(), self._table):
            last = len(table) - 1
            rate = (frame + FUTURE_FRAMES - start) / FUTURE_FRAMES
            rows = []
            for o in offsets:
                at = start + rate * o
                i = int(at)  # at >= 0: truncation is floor
                f = at - i
                row = [a + f * (b - a) for a, b in zip(table[i][:SAMPLE_STYLES.start], table[min(i + 1, last)])]
                row[2], row[3] = _unit(row[2], row[3])
                row[4] *= rate  # the velocity and speed that catch up
                row[5] *= rate
                row[6] *= rate
                rows.append(row + table[frame + o][SAMPLE_STYLES])
            out.append(rows)
        return out

    @cached_property
    def packed(self) -> np.ndarray:
        """(B, L, TRAJ_IN_WIDTH) every frame packed as a trajectory sample."""
        b, length = self.speed.shape
        return np.concatenate([self.track.reshape(b, length, 6), self.speed[..., None], self.styles], axis=-1)

    @cached_property
    def _table(self) -> list[list[list[float]]]:
        """`packed` as nested lists (B, L, TRAJ_IN_WIDTH floats), for `window_rows`."""
        return self.packed.tolist()

    @cached_property
    def _segments(self) -> tuple[np.ndarray, ...]:
        """(B, L) each frame's path position x and z, (B, L - 1) the step from it to the next frame
        in x and z and 1 / its squared length, and (L,) the frame numbers: contiguous rows for
        `progress`."""
        x, z = (np.ascontiguousarray(self.track[:, :, POS, axis]) for axis in (0, 1))
        step_x, step_z = np.diff(x, axis=1), np.diff(z, axis=1)
        inverse = 1.0 / np.maximum(step_x * step_x + step_z * step_z, 1e-12)
        return x, z, step_x, step_z, inverse, np.arange(x.shape[1], dtype=np.float64)

    def progress(self, frame: int, root: np.ndarray) -> np.ndarray:
        """(B,) the fractional 60 Hz frame of each timeline's path nearest to `root` (B, 2), searched
        from PROGRESS_BEHIND frames before `frame` to PROGRESS_AHEAD after (so a path that crosses
        itself is never confused with its other pass). Ties (a held point: many frames, one place)
        go to the frame nearest `frame`."""
        lo, hi = max(0, frame - PROGRESS_BEHIND), min(self.track.shape[1] - 1, frame + PROGRESS_AHEAD)
        if hi == lo:
            return np.full(len(root), float(lo))
        x, z, step_x, step_z, inverse, frames = (a[..., lo:hi] for a in self._segments)
        away_x, away_z = root[:, :1] - x, root[:, 1:] - z
        t = (away_x * step_x + away_z * step_z) * inverse
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        gap_x, gap_z = away_x - t * step_x, away_z - t * step_z
        at = t + frames
        late = PROGRESS_TIE_BREAK * (at - frame)
        cost = gap_x * gap_x + gap_z * gap_z + late * late
        return at[np.arange(len(root)), cost.argmin(axis=1)]


# --- the trajectory buffer --------------------------------------------------------------------

class TrajectoryBuffer:
    """REFERENCE_IMPL.md's 111 points per character (60 past frames, the current root at index 60,
    50 future frames), keeping the ones that matter: every future point evolves on its own (it is
    blended toward the authored point at its offset, moves and turns with the root, and is
    corrected toward the prediction at its offset), and the network reads only every tenth, so the
    45 future points between those never feed back and are not kept; the past is the roots of the
    last 60 steps. Each point is a row of TRAJ_IN_WIDTH floats packed as a trajectory sample of the
    network's input (`features.SAMPLE_POS` ...).

    Characters are stepped one by one in Python floats: a step is a few hundred float operations
    per character, which cost less than numpy's overhead per call on such small arrays."""

    def __init__(self, authored: AuthoredSignal):
        start = [[row.copy() for row in rows] for rows in authored.window_rows(0, offsets=KEPT_OFFSETS)]
        self.points = []   # per character: the root and the kept future points (+10 .. +50 frames)
        self.past = []     # per character: the roots of the last BUFFER_ROOT steps, oldest first
        for rows in start:
            root = rows[0]
            # The past stands still at the first point; the future starts as the authored future.
            still = root[:SAMPLE_VEL.start] + [0.0] * (SAMPLE_SPEED + 1 - SAMPLE_VEL.start) + root[SAMPLE_STYLES]
            self.past.append(deque([still] * BUFFER_ROOT, maxlen=BUFFER_ROOT))
            root[SAMPLE_VEL] = [0.0, 0.0]
            self.points.append(rows)
        self.travel = [0.0] * len(start)

    def roots(self) -> tuple[np.ndarray, np.ndarray]:
        """(B, 2) each root's position and (B, 2) its facing."""
        rows = np.array([points[0][:SAMPLE_VEL.start] for points in self.points])
        return rows[:, SAMPLE_POS], rows[:, SAMPLE_DIR]

    def previous_roots(self) -> tuple[np.ndarray, np.ndarray]:
        """`roots` one step ago (buffer index 59)."""
        rows = np.array([past[-1][:SAMPLE_VEL.start] for past in self.past])
        return rows[:, SAMPLE_POS], rows[:, SAMPLE_DIR]

    def blend_toward(self, authored: list, control: list[float]) -> None:
        """Pull the root's speed and styles and the future toward this frame's authored window at
        the kept points (`AuthoredSignal.window_rows` at KEPT_OFFSETS), by `control` (tau) per
        character."""
        for b, (points, target, control) in enumerate(zip(self.points, authored, control)):
            root, now = points[0], target[0]
            speed = math.sqrt(now[4] * now[4] + now[5] * now[5])
            self.travel[b] = min(speed / TRAVEL_SPEED, 1.0)
            w = control * max(style_gate(root[SAMPLE_STYLES]), self.travel[b])
            w_vel = w * _velocity_follow(speed)
            root[6] += w * (now[6] - root[6])  # the root itself moves only by the network's root motion
            _blend_styles(root, now)
            for p, a in zip(points[1:], target[1:]):
                p[0] += w * (a[0] - p[0])
                p[1] += w * (a[1] - p[1])
                p[2], p[3] = _unit(p[2] + w * (a[2] - p[2]), p[3] + w * (a[3] - p[3]))
                p[4] += w_vel * (a[4] - p[4])
                p[5] += w_vel * (a[5] - p[5])
                p[6] += w * (a[6] - p[6])
                _blend_styles(p, a)

    def network_samples(self) -> np.ndarray:
        """(B, 12, TRAJ_IN_WIDTH) the network's trajectory samples relative to the current root."""
        out = []
        for past, points in zip(self.past, self.points):
            px, pz, fx, fz = points[0][:4]
            rows = []
            for r in [past[i] for i in _PAST_SAMPLES] + points:
                x, z = r[0] - px, r[1] - pz  # v @ frame_matrix(facing): into the root's frame
                rows.append([x * fz - z * fx, x * fx + z * fz, r[2] * fz - r[3] * fx, r[2] * fx + r[3] * fz,
                             r[4] * fz - r[5] * fx, r[4] * fx + r[5] * fz, *r[6:]])
            out.append(rows)
        return np.array(out)

    def advance(self, root_motion: np.ndarray, predicted: np.ndarray, correction: list[float]) -> None:
        """Apply one network step, correcting the future by `correction` (rho) per character.

        root_motion: (B, 3) dx, dyaw, dz per second in the current root frame.
        predicted: (B, 36) the network's 6 samples (the new root, +1/6 .. +5/6 s; position,
        direction, velocity) in the new root frame: the output's trajectory block as it is. The
        kept future points are its samples 1 .. 5.
        """
        for b, (motion, pred, past, points, correction) in enumerate(zip(
                root_motion.tolist(), predicted.tolist(), self.past, self.points, correction)):
            root = points[0]
            gate = max(style_gate(root[SAMPLE_STYLES]), self.travel[b])
            past.append(root.copy())  # the past shifts by a frame (the oldest drops out)
            sx, yaw, sz = (m * (gate / FPS) for m in motion)
            c, s = math.cos(yaw), math.sin(yaw)
            fx, fz = root[2], root[3]
            dx, dz = sx * fz + sz * fx, sz * fz - sx * fx  # the step into the world
            nx, nz = _unit(c * fx + s * fz, c * fz - s * fx)  # the new facing
            root[0] += dx
            root[1] += dz
            root[2:6] = nx, nz, dx * FPS, dz * FPS
            # The future moves and turns with the root (the step seen from the new root frame),
            # then is corrected toward the network's prediction; the new frame to the world:
            # v -> (v0 nz + v1 nx, v1 nz - v0 nx).
            ex, ez = sx * nz + sz * nx, sz * nz - sx * nx
            g = correction * gate
            for j, p in enumerate(points[1:], start=1):
                p[0] += ex
                p[1] += ez
                p[2], p[3] = c * p[2] + s * p[3], c * p[3] - s * p[2]
                p[4] += ex * FPS
                p[5] += ez * FPS
                q0, q1, q2, q3, q4, q5 = pred[6 * j:6 * j + 6]
                vx, vz = q4 * nz + q5 * nx, q5 * nz - q4 * nx
                ux, uz = _unit(q2 * nz + q3 * nx, q3 * nz - q2 * nx)
                # The predicted position, smoothed against the point's own moved one plus the velocity.
                qx = 0.5 * (p[0] + vx / FPS) + 0.5 * (q0 * nz + q1 * nx + root[0])
                qz = 0.5 * (p[1] + vz / FPS) + 0.5 * (q1 * nz - q0 * nx + root[1])
                p[0] += g * (qx - p[0])
                p[1] += g * (qz - p[1])
                p[2], p[3] = _unit(p[2] + g * (ux - p[2]), p[3] + g * (uz - p[3]))
                p[4] += g * (vx - p[4])
                p[5] += g * (vz - p[5])

    def snapshot(self) -> tuple:
        """The buffer's state, for `restore`."""
        return ([[row.copy() for row in points] for points in self.points], [deque(past, maxlen=BUFFER_ROOT)
                                                                            for past in self.past], list(self.travel))

    def restore(self, snapshot: tuple) -> None:
        points, past, travel = snapshot
        self.points = [[row.copy() for row in rows] for rows in points]
        self.past = [deque(rows, maxlen=BUFFER_ROOT) for rows in past]
        self.travel = list(travel)


def _blend_styles(point: list, authored: list) -> None:
    """Styles follow the clock almost at once. A blend of normalised style vectors stays normalised."""
    for i in range(SAMPLE_STYLES.start, TRAJ_IN_WIDTH):
        point[i] += STYLE_BLEND * (authored[i] - point[i])


KEPT_OFFSETS = (0, *SAMPLED_FUTURE)  # the root and the kept future points
_PAST_SAMPLES = SAMPLE_BUFFER_INDICES[:ROOT_SAMPLE].tolist()  # the network's past samples: buffer indices 0, 10, .. 50
