"""Rotation helpers on numpy arrays with leading batch dimensions.

Matrices act on column vectors (world = R @ local). Quaternions are (w, x, y, z).
"""
from __future__ import annotations

import numpy as np

_EPS = 1e-9


def normalize(v: np.ndarray, fallback=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Unit vectors along the last axis; near-zero vectors become `fallback`."""
    v = np.asarray(v, dtype=np.float64)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    out = v / np.maximum(n, _EPS)
    short = n[..., 0] <= _EPS
    if short.any():
        out[short] = np.asarray(fallback, dtype=np.float64)[: v.shape[-1]]
    return out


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
    x = _cross(up, z)
    # When up is (nearly) parallel to forward, any x orthogonal to z will do.
    parallel = np.sum(x * x, axis=-1) <= 1e-12
    if parallel.any():
        x = np.where(parallel[..., None], _cross(_orthogonal_helper(z), z), x)
    x = normalize(x)
    return np.stack([x, _cross(z, x), z], axis=-1)


def _orthogonal_helper(v: np.ndarray) -> np.ndarray:
    """A unit axis that is never parallel to `v`."""
    return np.where(np.abs(v[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))


def swing_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation turning direction `a` onto direction `b`: with unit a, b,
    v = a x b and k = 1 / (1 + a . b), I + [v]x + k [v]x^2 (no angle needed; v = a x (a + b) and
    1 + a . b = |a + b|^2 / 2 stay accurate as b nears -a); a half turn, I + 2 [u]x^2, about an
    axis u orthogonal to `a` where they oppose."""
    a, b = normalize(a), normalize(b)
    both = a + b
    v = _cross(a, both)
    twice = np.sum(both * both, axis=-1)  # 2 (1 + a . b)
    opposed = twice < 1e-18
    axis = v  # of the [.]x^2 term
    if opposed.any():
        axis = np.where(opposed[..., None], normalize(_cross(a, _orthogonal_helper(a))), v)
        v = np.where(opposed[..., None], 0.0, v)
        twice = np.where(opposed, 1.0, twice)
    k = 2.0 / twice
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    kx, ky, kz = k * x, k * y, k * z
    m = np.empty(v.shape + (3,))
    m[..., 0, 0], m[..., 1, 1], m[..., 2, 2] = 1.0 - ky * y - kz * z, 1.0 - kx * x - kz * z, 1.0 - kx * x - ky * y
    m[..., 0, 1], m[..., 1, 0] = kx * y - v[..., 2], kx * y + v[..., 2]
    m[..., 0, 2], m[..., 2, 0] = kx * z + v[..., 1], kx * z - v[..., 1]
    m[..., 1, 2], m[..., 2, 1] = ky * z - v[..., 0], ky * z + v[..., 0]
    return m


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b along the last axis (np.cross, without its per-call overhead)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """(w, x, y, z) with w >= 0, robust for every rotation (Shepperd's method: each rotation's
    quaternion from the largest of 1 + trace and 1 + 2 m_ii - trace, computed only for the
    rotations it is the largest for)."""
    m = np.asarray(m, dtype=np.float64)
    diagonal = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    trace = diagonal.sum(-1)
    best = np.argmax(np.concatenate([trace[..., None], diagonal], -1), axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    for pivot in range(4):
        chosen = best == pivot
        if not chosen.any():
            continue
        r, t = m[chosen], trace[chosen]
        # The off-diagonal pairs' differences (4 w x, 4 w y, 4 w z) and sums (4 y z, 4 x z, 4 x y).
        wx, wy, wz = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
        yz, xz, xy = r[:, 1, 2] + r[:, 2, 1], r[:, 0, 2] + r[:, 2, 0], r[:, 0, 1] + r[:, 1, 0]
        if pivot == 0:
            scaled = (1.0 + t, wx, wy, wz)
        elif pivot == 1:
            scaled = (wx, 1.0 + 2.0 * r[:, 0, 0] - t, xy, xz)
        elif pivot == 2:
            scaled = (wy, xy, 1.0 + 2.0 * r[:, 1, 1] - t, yz)
        else:
            scaled = (wz, xz, yz, 1.0 + 2.0 * r[:, 2, 2] - t)
        part = np.stack(scaled, -1)
        part /= np.sqrt(np.einsum("ij,ij->i", part, part))[:, None]
        q[chosen] = part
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


# Blender's Euler orders. Angles are always stored (x, y, z); order "ABC" applies A first, so
# the matrix is R_C @ R_B @ R_A (column vectors): "XYZ" is Rz @ Ry @ Rx.
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def _euler_axes(order: str) -> tuple[int, int, int, float]:
    """The axes of `order` in the order they are applied, and the order's parity (+1 for
    XYZ, YZX, ZXY; -1 for the others), which flips the signs in the decomposition."""
    if order not in EULER_ORDERS:
        raise ValueError(f"order must be one of {EULER_ORDERS}, not {order!r}")
    i, j, k = ("XYZ".index(a) for a in order)
    return i, j, k, (1.0 if (j - i) % 3 == 1 else -1.0)


def _axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(np.shape(angle) + (3, 3))
    a, b = (axis + 1) % 3, (axis + 2) % 3
    m[..., axis, axis] = 1.0
    m[..., a, a], m[..., a, b], m[..., b, a], m[..., b, b] = c, -s, s, c
    return m


def matrix_from_euler(e: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """Blender's Euler angles (..., 3) radians, (x, y, z) in `order`, as rotation matrices."""
    e = np.asarray(e, dtype=np.float64)
    i, j, k, _ = _euler_axes(order)
    return _axis_rotation(k, e[..., k]) @ _axis_rotation(j, e[..., j]) @ _axis_rotation(i, e[..., i])


def euler_from_matrix(m: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """Euler angles (..., 3), (x, y, z) in `order`, of rotation matrices (..., 3, 3): the
    solution whose middle angle lies in [-pi/2, pi/2] (`continuous_euler` picks among the others).
    In gimbal lock the last axis's angle is 0, as Blender's."""
    m = np.asarray(m, dtype=np.float64)
    i, j, k, parity = _euler_axes(order)
    cos_middle = np.hypot(m[..., i, i], m[..., j, i])
    locked = cos_middle < 1e-7
    out = np.empty(m.shape[:-2] + (3,))
    out[..., i] = np.where(locked, np.arctan2(-parity * m[..., j, k], m[..., j, j]),
                           np.arctan2(parity * m[..., k, j], m[..., k, k]))
    out[..., j] = np.arctan2(-parity * m[..., k, i], cos_middle)
    out[..., k] = np.where(locked, 0.0, np.arctan2(parity * m[..., j, i], m[..., i, i]))
    return out


def _other_euler(e: np.ndarray, order: str) -> np.ndarray:
    """The other Euler solution of the same rotation: first and last angle + pi, middle pi - middle."""
    j = _euler_axes(order)[1]
    other = e + np.pi
    other[..., j] = np.pi - e[..., j]
    return other


def continuous_euler(e: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """Euler angles (F, ..., 3) in `order` made continuous along the first axis (time), as
    Blender's compatible Euler: each frame becomes the equivalent triple (the angles plus
    multiples of 2 pi, or the other solution: first and last angle + pi, middle pi - middle)
    nearest the previous frame's, so the curves have no 2 pi jumps."""
    e = np.asarray(e, dtype=np.float64)
    flipped = _other_euler(e, order)

    def wrapped(a):  # into (-pi, pi]: differences are compared modulo full turns
        return a - 2 * np.pi * np.round(a / (2 * np.pi))

    # Which solution each frame takes depends only on which the frame before took: a two-state
    # chain, walked frame by frame on booleans; the turns are then added by unwrapping.
    candidates = (e, flipped)
    step = [[np.abs(wrapped(candidates[b][1:] - candidates[a][:-1])).sum(-1) for b in (0, 1)] for a in (0, 1)]
    take_flipped = np.zeros(e.shape[:-1], dtype=bool)
    for f in range(1, len(e)):
        before = take_flipped[f - 1]
        to_plain = np.where(before, step[1][0][f - 1], step[0][0][f - 1])
        to_flipped = np.where(before, step[1][1][f - 1], step[0][1][f - 1])
        take_flipped[f] = to_flipped < to_plain
    chosen = np.where(take_flipped[..., None], flipped, e)
    return np.unwrap(chosen, axis=0)


def nearest_euler(e: np.ndarray, reference: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """Of the Euler triples equivalent to each of `e` (..., 3) in `order` (both solutions, plus
    multiples of 2 pi), the one nearest `reference` (..., 3): per frame, without a walk in time."""
    candidates = np.stack([e, _other_euler(e, order)])
    candidates = candidates + 2 * np.pi * np.round((reference - candidates) / (2 * np.pi))
    distance = np.abs(candidates - reference).sum(axis=-1)
    return np.where((distance[1] < distance[0])[..., None], candidates[1], candidates[0])
