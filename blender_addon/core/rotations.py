"""Rotation helpers on numpy arrays with leading batch dimensions.

Matrices act on column vectors (world = R @ local). Quaternions are (w, x, y, z).
"""
from __future__ import annotations

import numpy as np

_EPS = 1e-9


def normalize(v: np.ndarray, fallback=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Unit vectors along the last axis; near-zero vectors become `fallback`."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    fb = np.broadcast_to(np.asarray(fallback, dtype=np.float64)[: v.shape[-1]], v.shape)
    return np.where(n > _EPS, v / np.maximum(n, _EPS), fb)


def axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation by `angle` (radians) about unit `axis`."""
    axis = normalize(axis)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    return np.stack([
        np.stack([t * x * x + c, t * x * y - s * z, t * x * z + s * y], -1),
        np.stack([t * x * y + s * z, t * y * y + c, t * y * z - s * x], -1),
        np.stack([t * x * z - s * y, t * y * z + s * x, t * z * z + c], -1),
    ], -2)


def yaw_matrix(angle: np.ndarray) -> np.ndarray:
    """Rotation about +Y by `angle` radians; positive turns +Z toward +X."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def euler_zxy_matrix(degrees: np.ndarray) -> np.ndarray:
    """BVH channel order Zrotation Xrotation Yrotation: R = Rz @ Rx @ Ry."""
    z, x, y = np.moveaxis(np.radians(np.asarray(degrees, dtype=np.float64)), -1, 0)
    ex = np.broadcast_to([1.0, 0.0, 0.0], z.shape + (3,))
    ey = np.broadcast_to([0.0, 1.0, 0.0], z.shape + (3,))
    ez = np.broadcast_to([0.0, 0.0, 1.0], z.shape + (3,))
    return axis_angle_matrix(ez, z) @ axis_angle_matrix(ex, x) @ axis_angle_matrix(ey, y)


def matrix_from_axes(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The rotation whose local +Z is `forward` and local +Y is `up` orthogonalised against it."""
    z = normalize(forward)
    x = np.cross(up, z)
    # When up is (nearly) parallel to forward, any x orthogonal to z will do.
    spare = np.cross(_orthogonal_helper(z), z)
    x = np.where(np.linalg.norm(x, axis=-1, keepdims=True) > 1e-6, x, spare)
    x = normalize(x)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def _orthogonal_helper(v: np.ndarray) -> np.ndarray:
    """A unit axis that is never parallel to `v`."""
    return np.where(np.abs(v[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))


def swing_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation turning direction `a` onto direction `b`."""
    a, b = normalize(a), normalize(b)
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.sum(a * b, axis=-1)
    # Antiparallel: any axis orthogonal to a.
    ortho = np.cross(a, _orthogonal_helper(a))
    axis = np.where((sin < 1e-9)[..., None], ortho, axis)
    return axis_angle_matrix(axis, np.arctan2(sin, cos))


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """(w, x, y, z) with w >= 0, robust for every rotation (Shepperd's method)."""
    m = np.asarray(m, dtype=np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack([
        np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - tr, m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - tr], -1),
    ], -2)
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    q = normalize(np.asarray(q, dtype=np.float64), fallback=(1.0, 0.0, 0.0, 0.0))
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip quaternion signs along `axis` (time) so consecutive keys never jump to the far hemisphere."""
    q = np.moveaxis(np.array(q, dtype=np.float64), axis, 0)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.concatenate([np.ones((1,) + dots.shape[1:]), np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)])
    return np.moveaxis(q * flips[..., None], 0, axis)


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Shortest-arc spherical interpolation; t broadcasts against the leading dims."""
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(small, 1.0, sin))
    w1 = np.where(small, t, np.sin(t * theta) / np.where(small, 1.0, sin))
    return normalize(w0 * q0 + w1 * q1, fallback=(1.0, 0.0, 0.0, 0.0))
