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
# The same change as a signed permutation, Blender axis i = _SIGN[i] x network axis _AXIS[i], so a
# stack of rotation matrices turns by indexing (numpy's matmul on thousands of 3 x 3 matrices is slow).
_AXIS = np.abs(NETWORK_TO_BLENDER).argmax(axis=1)
_SIGN = NETWORK_TO_BLENDER[np.arange(3), _AXIS]
_SIGNS = np.outer(_SIGN, _SIGN)
_INVERSE_AXIS = np.argsort(_AXIS)
_INVERSE_SIGNS = _SIGNS[_INVERSE_AXIS][:, _INVERSE_AXIS]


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
    return np.asarray(r, dtype=np.float64)[..., _AXIS[:, None], _AXIS] * _SIGNS


def rotations_to_network(r: np.ndarray) -> np.ndarray:
    """World rotation matrices (..., 3, 3) from Blender's frame to the network's."""
    return np.asarray(r, dtype=np.float64)[..., _INVERSE_AXIS[:, None], _INVERSE_AXIS] * _INVERSE_SIGNS


def ground_to_network(xy: np.ndarray) -> np.ndarray:
    """Blender ground-plane (x, y) to the network's ground-plane (x, z)."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([xy[..., 0], -xy[..., 1]], axis=-1)


def ground_to_blender(xz: np.ndarray) -> np.ndarray:
    """Network ground-plane (x, z) to Blender's ground-plane (x, y)."""
    xz = np.asarray(xz, dtype=np.float64)
    return np.stack([xz[..., 0], -xz[..., 1]], axis=-1)
