"""The one place that converts between Blender's frame and the network's.

Blender: right-handed, Z up; a character facing -Y has its left at +X.
Network (the MANN dog BVH files): right-handed, Y up; the root faces +Z with its left at +X.

Both are right-handed, so the change is a proper rotation (-90 degrees about X):
network (x, y, z) -> Blender (x, -z, y). The network's forward +Z becomes
Blender's -Y, matching the wolf's rest orientation in Blender. Nothing else in
the project swaps axes.
"""
from __future__ import annotations

import numpy as np

# Columns: the network axes expressed in Blender coordinates.
NETWORK_TO_BLENDER = np.array([[1.0, 0.0, 0.0],
                               [0.0, 0.0, -1.0],
                               [0.0, 1.0, 0.0]])
BLENDER_TO_NETWORK = NETWORK_TO_BLENDER.T


def _signed_permutation(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An axis matrix m (a signed permutation: axis i of the result is sign[i] x axis[i] of the
    input) as (axis, the signs' outer product), so that m @ r @ m.T = r[..., axis, axis] x signs:
    a stack of rotation matrices turns by indexing (numpy's matmul on thousands of 3 x 3 matrices
    is slow)."""
    axis = np.abs(m).argmax(axis=1)
    sign = m[np.arange(3), axis]
    return axis, np.outer(sign, sign)


_TO_BLENDER = _signed_permutation(NETWORK_TO_BLENDER)
_TO_NETWORK = _signed_permutation(BLENDER_TO_NETWORK)


def _permuted(r: np.ndarray, permutation: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    axis, signs = permutation
    return np.asarray(r, dtype=np.float64)[..., axis[:, None], axis] * signs


def to_blender(v: np.ndarray) -> np.ndarray:
    """Positions or directions (..., 3) from the network frame to Blender's."""
    return np.asarray(v, dtype=np.float64) @ BLENDER_TO_NETWORK


def to_network(v: np.ndarray) -> np.ndarray:
    """Positions or directions (..., 3) from Blender's frame to the network's."""
    return np.asarray(v, dtype=np.float64) @ NETWORK_TO_BLENDER


def rotations_to_blender(r: np.ndarray) -> np.ndarray:
    """World rotation matrices (..., 3, 3) from the network frame to Blender's.

    A joint frame keeps its own local axes; only the world it lives in turns, so
    the local offsets of the skeleton convert with `to_blender` as well.
    """
    return _permuted(r, _TO_BLENDER)


def rotations_to_network(r: np.ndarray) -> np.ndarray:
    """World rotation matrices (..., 3, 3) from Blender's frame to the network's."""
    return _permuted(r, _TO_NETWORK)


def ground_to_network(xy: np.ndarray) -> np.ndarray:
    """Blender ground-plane (x, y) to the network's ground-plane (x, z)."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([xy[..., 0], -xy[..., 1]], axis=-1)


def ground_to_blender(xz: np.ndarray) -> np.ndarray:
    """Network ground-plane (x, z) to Blender's ground-plane (x, y)."""
    xz = np.asarray(xz, dtype=np.float64)
    return np.stack([xz[..., 0], -xz[..., 1]], axis=-1)
