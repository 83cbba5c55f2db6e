"""Height of the ground under a point: the wolf's ground object, else the plane z = 0."""
from __future__ import annotations

from mathutils import Vector


def ground_height(context, ground, x: float, y: float) -> float | None:
    """The highest surface of `ground` under (x, y), or 0 without a ground object;
    None when a ground object is set but nothing of it lies under the point."""
    if ground is None or ground.type != "MESH":
        return 0.0
    evaluated = ground.evaluated_get(context.evaluated_depsgraph_get())
    inverse = evaluated.matrix_world.inverted()
    # Start just above the ground's bounding box: a far start (z = 1e5) costs float32 precision
    # (ray_cast's hit was 8 mm off).
    top = max((evaluated.matrix_world @ Vector(corner)).z for corner in evaluated.bound_box) + 1.0
    origin = inverse @ Vector((x, y, top))
    direction = (inverse.to_3x3() @ Vector((0.0, 0.0, -1.0))).normalized()
    hit, location, _normal, _index = evaluated.ray_cast(origin, direction)
    return (evaluated.matrix_world @ location).z if hit else None
