"""Height of the ground under points: the character's ground mesh, else the plane z = 0.

One implementation for snapping control points and for the bake's post-processing: the
evaluated mesh (modifiers applied) goes into a BVH tree once, in world space.
"""
from __future__ import annotations

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree


def ground_height_function(depsgraph, ground):
    """The ground object as a height function h(x, y) -> z on numpy arrays (world coordinates;
    NaN where nothing of it lies under a point), or None without a mesh object (flat ground)."""
    if ground is None or ground.type != "MESH":
        return None
    evaluated = ground.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        matrix = evaluated.matrix_world
        vertices = [matrix @ v.co for v in mesh.vertices]
        tree = BVHTree.FromPolygons(vertices, [tuple(p.vertices) for p in mesh.polygons])
        # Rays start just above the mesh: a far start costs float precision (a hit 8 mm off from 1e5).
        top = max((v.z for v in vertices), default=0.0) + 1.0
    finally:
        evaluated.to_mesh_clear()
    down = Vector((0.0, 0.0, -1.0))

    def height(x, y):
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        out = np.full(x.shape, np.nan)
        flat = out.reshape(-1)
        for i, (px, py) in enumerate(zip(x.reshape(-1).tolist(), y.reshape(-1).tolist())):
            hit = tree.ray_cast(Vector((px, py, top)), down)[0]
            if hit is not None:
                flat[i] = hit.z
        return out
    return height


def snapped_heights(depsgraph, ground, xy: np.ndarray) -> np.ndarray:
    """The ground's height under each (x, y) row: 0 without a ground mesh, NaN off the mesh."""
    height = ground_height_function(depsgraph, ground)
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return np.zeros(len(xy)) if height is None else height(xy[:, 0], xy[:, 1])
