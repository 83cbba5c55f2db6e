"""A motion clip in the network frame, and its root on the ground."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from blender_addon.core.features import FPS, NUM_STYLES
from blender_addon.core.rotations import normalize
from blender_addon.core.skeleton import mirror_pose
from blender_addon.core.smoothing import gaussian_smooth as smooth

# In the MANN dog BVH the hips' local -X axis points from the tail toward the head
# and local +Z to the dog's left.
HIPS_FORWARD_AXIS = np.array([-1.0, 0.0, 0.0])
HIPS_LEFT_AXIS = np.array([0.0, 0.0, 1.0])
UP = np.array([0.0, 1.0, 0.0])


@dataclass
class Clip:
    """World joint positions and rotations per frame (network frame: Y up, metres, 60 Hz)."""
    name: str
    positions: np.ndarray          # (F, 27, 3)
    rotations: np.ndarray          # (F, 27, 3, 3) world rotation of each joint frame
    styles: np.ndarray | None = None  # (F, 9) soft style labels, rows sum to 1
    mirrored: bool = False
    source: str = ""               # what produced it: "mocap", "ik:sneak", ...
    meta: dict = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.positions)

    def with_styles(self, styles: np.ndarray) -> "Clip":
        assert styles.shape == (self.frames, NUM_STYLES)
        return Clip(self.name, self.positions, self.rotations, styles, self.mirrored, self.source, dict(self.meta))


# The root's Gaussian smoothing (sigma, frames): the default keeps the hips' sway with the gait.
ROOT_SMOOTHING = 2.0


def root_trajectory(clip: Clip, smoothing_frames: float = ROOT_SMOOTHING,
                    keep_bends: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The root of every frame: the hips' ground projection (F, 2) as network (x, z),
    and the facing (F, 2) on the ground, both smoothed over `smoothing_frames` (sigma).
    keep_bends: the hips smoothed by 2 G(x) - G(G(x)) instead of G(x): a Gaussian pulls a bend's
    points toward its centre by about (speed x sigma)^2 / (2 radius) (3.7 cm on a 2.5 m circle at
    1.3 m/s and sigma 20, 30 cm on the canter's bends), which this leaves to the fourth order; the
    gait's sway goes as before.

    The facing blends two estimates, each weighted by how level its axis is: the
    hips' tail-to-head axis (vertical when the dog sits up or begs) and the
    forward implied by the hips' left axis (vertical when it lies on its side)."""
    hips = _smooth_path(clip.positions[:, 0], smoothing_frames)
    if keep_bends:
        hips = 2 * hips - _smooth_path(hips, smoothing_frames)
    along_spine = clip.rotations[:, 0] @ HIPS_FORWARD_AXIS
    from_side = np.cross(clip.rotations[:, 0] @ HIPS_LEFT_AXIS, UP)
    forward = smooth(along_spine + from_side, smoothing_frames)
    return hips[:, [0, 2]], normalize(forward[:, [0, 2]], fallback=(0.0, 1.0))


def _smooth_path(points: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing of points moving along a path, reflected through the end points (a dog
    walking on at either end, not turning back, which would pull the ends back by the speed x sigma)."""
    pad = min(int(np.ceil(3 * sigma_frames)), len(points) - 1)
    if pad < 1:
        return smooth(points, sigma_frames)
    padded = np.concatenate([2 * points[0] - points[pad:0:-1], points, 2 * points[-1] - points[-2:-pad - 2:-1]])
    return smooth(padded, sigma_frames)[pad:len(padded) - pad]


def root_velocity(root: np.ndarray) -> np.ndarray:
    """Backward difference (m/s); the first frame copies the second."""
    v = np.diff(root, axis=0, prepend=root[:1]) * FPS
    v[0] = v[1] if len(v) > 1 else 0.0
    return v


def mirror_clip(clip: Clip) -> Clip:
    """The left/right mirror image of a whole clip (world x -> -x), doubling the data."""
    positions, rotations = mirror_pose(clip.positions, clip.rotations)
    return Clip(clip.name + "~mirror", positions, rotations, clip.styles, not clip.mirrored, clip.source,
                dict(clip.meta))
