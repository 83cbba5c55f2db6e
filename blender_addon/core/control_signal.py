"""The control signal: a 111-point trajectory buffer blended toward the authored timeline.

Everything here is batched over characters (leading axis B) and lives in the
network's ground plane: 2D vectors are (x, z) of the network frame (`axes`).
A root frame is a ground position plus a unit facing direction; its local +X is
the character's left, +Z its forward.

One step (REFERENCE_IMPL.md §3.5, §3.9, with its flaws fixed):
1. `blend_toward`: pull the future half of the buffer toward the authored
   timeline, by `control` (tau) times the style gate;
2. `network_input`: sample 12 points relative to the current root;
3. `advance`: shift the past, move the root by the network's root motion
   (scaled by the style gate), and correct the future by the network's
   prediction, by `correction` (rho) times the style gate.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import axes
from .features import (BUFFER_POINTS, BUFFER_ROOT, FPS, NUM_FUTURE_SAMPLES, NUM_STYLES,
                       SAMPLE_BUFFER_INDICES, SAMPLE_STRIDE, STATIC_STYLES, STYLE_INDEX, Trajectory)
from .rotations import normalize

DEFAULT_CONTROL = 0.6     # tau: how strongly the authored path steers the future trajectory
DEFAULT_CORRECTION = 0.6  # rho: how strongly the network's own prediction replaces the future
STYLE_BLEND = 0.95        # styles follow the authored timeline almost at once
FUTURE = slice(BUFFER_ROOT + 1, BUFFER_POINTS)
_STATIC = [STYLE_INDEX[s] for s in STATIC_STYLES]


def style_gate(styles: np.ndarray) -> np.ndarray:
    """How much the character may travel: 1 while moving, toward 0 when idle or
    performing a static style (sit, stand, lie, eat, hydrate). The bases are
    clamped so a style sum a little above 1 can never produce NaN."""
    idle = np.clip(1.0 - styles[..., STYLE_INDEX["idle"]], 0.0, 1.0)
    static = np.clip(1.0 - styles[..., _STATIC].sum(-1), 0.0, 1.0)
    return np.minimum(idle ** 0.25, static ** 0.5)


def normalise_styles(styles: np.ndarray) -> np.ndarray:
    """Clamp to [0, 1] and make each style vector sum to 1 (all zero: move)."""
    styles = np.clip(styles, 0.0, 1.0)
    total = styles.sum(-1, keepdims=True)
    move = np.zeros(NUM_STYLES)
    move[STYLE_INDEX["move"]] = 1.0
    return np.where(total > 1e-9, styles / np.maximum(total, 1e-9), move)


# --- root frames on the ground --------------------------------------------------------------

def to_local(v: np.ndarray, facing: np.ndarray) -> np.ndarray:
    """World ground vectors (..., 2) into the frame of `facing` (..., 2); broadcasts."""
    fx, fz = facing[..., 0], facing[..., 1]
    return np.stack([v[..., 0] * fz - v[..., 1] * fx, v[..., 0] * fx + v[..., 1] * fz], axis=-1)


def to_world(v: np.ndarray, facing: np.ndarray) -> np.ndarray:
    """Inverse of `to_local`."""
    fx, fz = facing[..., 0], facing[..., 1]
    return np.stack([v[..., 0] * fz + v[..., 1] * fx, -v[..., 0] * fx + v[..., 1] * fz], axis=-1)


def turn(facing: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate ground directions by `angle` radians about up (positive turns +Z toward +X)."""
    c, s = np.cos(angle), np.sin(angle)
    fx, fz = facing[..., 0], facing[..., 1]
    return np.stack([c * fx + s * fz, -s * fx + c * fz], axis=-1)


def yaw_between(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Signed angle (radians) that `turn` needs to rotate direction `start` onto `end`."""
    cross = start[..., 1] * end[..., 0] - start[..., 0] * end[..., 1]
    return np.arctan2(cross, np.sum(start * end, axis=-1))


def root_matrix(facing: np.ndarray) -> np.ndarray:
    """3D rotation (..., 3, 3) of a root frame facing `facing` (x, z)."""
    fx, fz = facing[..., 0], facing[..., 1]
    zero, one = np.zeros_like(fx), np.ones_like(fx)
    left = np.stack([fz, zero, -fx], -1)
    up = np.stack([zero, one, zero], -1)
    forward = np.stack([fx, zero, fz], -1)
    return np.stack([left, up, forward], axis=-1)


def ground3(xz: np.ndarray, height: float | np.ndarray = 0.0) -> np.ndarray:
    """Lift ground (x, z) points to 3D network points at `height`."""
    return np.stack([xz[..., 0], np.broadcast_to(height, xz[..., 0].shape), xz[..., 1]], axis=-1)


# --- the authored signal ----------------------------------------------------------------------

@dataclass
class AuthoredSignal:
    """Timelines sampled at 60 Hz in the network ground frame, padded to a common length L."""
    pos: np.ndarray      # (B, L, 2)
    dir: np.ndarray      # (B, L, 2)
    vel: np.ndarray      # (B, L, 2)
    speed: np.ndarray    # (B, L)
    styles: np.ndarray   # (B, L, 9)
    height: np.ndarray   # (B, L) Blender z of the path
    frames: np.ndarray   # (B,) 60 Hz frames in each timeline, both ends included

    @classmethod
    def from_timelines(cls, timelines, lookahead: int = BUFFER_POINTS - BUFFER_ROOT) -> "AuthoredSignal":
        frames = np.array([int(np.ceil(t.duration * FPS - 1e-9)) + 1 for t in timelines])
        length = int(frames.max()) + lookahead
        parts = []
        for timeline in timelines:
            # Past the end the timeline clamps (open) or wraps (cyclic) by itself.
            s = timeline.sample(np.arange(length) / FPS)
            parts.append((axes.ground_to_network(s.position[:, :2]), axes.ground_to_network(s.direction[:, :2]),
                          axes.ground_to_network(s.velocity[:, :2]), s.speed, normalise_styles(s.styles),
                          s.position[:, 2]))
        pos, dirs, vel, speed, styles, height = (np.stack(a) for a in zip(*parts))
        return cls(pos, normalize(dirs, fallback=(0.0, 1.0)), vel, speed, styles, height, frames)

    def window(self, frame: int) -> "AuthoredSignal":
        """The authored points for buffer indices 60..110 at reference frame `frame`."""
        idx = frame + np.arange(BUFFER_POINTS - BUFFER_ROOT)
        return AuthoredSignal(self.pos[:, idx], self.dir[:, idx], self.vel[:, idx], self.speed[:, idx],
                              self.styles[:, idx], self.height[:, idx], self.frames)


# --- the trajectory buffer --------------------------------------------------------------------

class TrajectoryBuffer:
    """111 points per character: 60 past frames, the current root (index 60), 50 future frames."""

    def __init__(self, authored: AuthoredSignal):
        start = authored.window(0)
        b = start.pos.shape[0]
        self.pos = np.repeat(start.pos[:, :1], BUFFER_POINTS, axis=1).copy()
        self.dir = np.repeat(start.dir[:, :1], BUFFER_POINTS, axis=1).copy()
        self.vel = np.zeros((b, BUFFER_POINTS, 2))
        self.speed = np.zeros((b, BUFFER_POINTS))
        self.styles = np.repeat(start.styles[:, :1], BUFFER_POINTS, axis=1).copy()
        # The future starts as the authored future; the past as standing at the first point.
        self.pos[:, BUFFER_ROOT:] = start.pos
        self.dir[:, FUTURE] = start.dir[:, 1:]
        self.vel[:, FUTURE] = start.vel[:, 1:]
        self.speed[:, BUFFER_ROOT:] = start.speed
        self.styles[:, BUFFER_ROOT:] = start.styles
        self.pos[:, BUFFER_ROOT] = start.pos[:, 0]

    @property
    def root_pos(self) -> np.ndarray:
        return self.pos[:, BUFFER_ROOT]

    @property
    def root_dir(self) -> np.ndarray:
        return self.dir[:, BUFFER_ROOT]

    def gate(self) -> np.ndarray:
        return style_gate(self.styles[:, BUFFER_ROOT])

    def blend_toward(self, authored: AuthoredSignal, control: float) -> None:
        """Pull the future toward the authored window (points 60..110) of this frame."""
        w = (control * self.gate())[:, None, None]
        self.pos[:, FUTURE] += w * (authored.pos[:, 1:] - self.pos[:, FUTURE])
        self.dir[:, FUTURE] = normalize(self.dir[:, FUTURE] + w * (authored.dir[:, 1:] - self.dir[:, FUTURE]),
                                        fallback=(0.0, 1.0))
        self.vel[:, FUTURE] += w * (authored.vel[:, 1:] - self.vel[:, FUTURE])
        self.speed[:, BUFFER_ROOT:] += w[..., 0] * (authored.speed - self.speed[:, BUFFER_ROOT:])
        self.styles[:, BUFFER_ROOT:] = normalise_styles(
            self.styles[:, BUFFER_ROOT:] + STYLE_BLEND * (authored.styles - self.styles[:, BUFFER_ROOT:]))

    def network_samples(self) -> Trajectory:
        """The 12 network samples relative to the current root (arrays (B, 12, ...))."""
        idx = SAMPLE_BUFFER_INDICES
        facing = self.root_dir[:, None]
        return Trajectory(pos=to_local(self.pos[:, idx] - self.root_pos[:, None], facing),
                          dir=to_local(self.dir[:, idx], facing),
                          vel=to_local(self.vel[:, idx], facing),
                          speed=self.speed[:, idx], styles=self.styles[:, idx])

    def advance(self, root_motion: np.ndarray, predicted: Trajectory, correction: float) -> None:
        """Apply one network step.

        root_motion: (B, 3) dx, dyaw, dz per second in the current root frame.
        predicted: the network's 6 samples (the new root, +1/6 .. +5/6 s) in the new root frame.
        """
        gate = self.gate()
        # Shift the past by one frame; point 59 receives the current root.
        for a in (self.pos, self.dir, self.vel, self.speed, self.styles):
            a[:, :BUFFER_ROOT] = a[:, 1:BUFFER_ROOT + 1]

        step = gate[:, None] * root_motion / FPS
        old_facing = self.root_dir
        delta = to_world(step[:, [0, 2]], old_facing)
        new_facing = normalize(turn(old_facing, step[:, 1]), fallback=(0.0, 1.0))
        self.pos[:, BUFFER_ROOT] += delta
        self.dir[:, BUFFER_ROOT] = new_facing
        self.vel[:, BUFFER_ROOT] = delta * FPS

        # The future moves and turns with the root.
        future_delta = to_world(step[:, [0, 2]], new_facing)
        self.pos[:, FUTURE] += future_delta[:, None]
        self.dir[:, FUTURE] = turn(self.dir[:, FUTURE], step[:, 1:2])
        self.vel[:, FUTURE] += future_delta[:, None] * FPS

        # Correct the future toward the network's prediction, interpolating its 6 samples.
        pred_pos, pred_dir, pred_vel = _interpolate_samples(predicted)
        facing = new_facing[:, None]
        pred_pos = to_world(pred_pos, facing) + self.root_pos[:, None]
        pred_dir = to_world(pred_dir, facing)
        pred_vel = to_world(pred_vel, facing)
        pred_pos = 0.5 * (self.pos[:, FUTURE] + pred_vel / FPS) + 0.5 * pred_pos
        w = (correction * gate)[:, None, None]
        self.pos[:, FUTURE] += w * (pred_pos - self.pos[:, FUTURE])
        self.dir[:, FUTURE] = normalize(self.dir[:, FUTURE] + w * (pred_dir - self.dir[:, FUTURE]),
                                        fallback=(0.0, 1.0))
        self.vel[:, FUTURE] += w * (pred_vel - self.vel[:, FUTURE])


def _future_weights() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    j = np.arange(BUFFER_ROOT + 1, BUFFER_POINTS)
    a = j // SAMPLE_STRIDE - BUFFER_ROOT // SAMPLE_STRIDE
    b = np.minimum(a + (j % SAMPLE_STRIDE > 0), NUM_FUTURE_SAMPLES - 1)
    f = (j % SAMPLE_STRIDE) / SAMPLE_STRIDE
    return a, b, f[:, None]


_FUTURE_A, _FUTURE_B, _FUTURE_F = _future_weights()


def _interpolate_samples(predicted: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Buffer points 61..110 from the 6 predicted samples (linear in between)."""
    def lerp(v):
        return (1 - _FUTURE_F) * v[:, _FUTURE_A] + _FUTURE_F * v[:, _FUTURE_B]
    return (lerp(predicted.pos), normalize(lerp(normalize(predicted.dir, fallback=(0.0, 1.0))), fallback=(0.0, 1.0)),
            lerp(predicted.vel))
