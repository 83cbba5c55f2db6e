"""Reading the scene: which object is the character, its control points, its authored path,
its placement and size, and whether it can be changed at all.

Every function takes what it reads as arguments (no `bpy.context` here).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .core.errors import MannError, PathError
from .core.features import NUM_STYLES
from .core.io import PathSpec


NO_CHARACTER = "Select a wolf armature or one of its control points first (add one with Add > Armature > MANN Wolf)."


class SceneError(MannError):
    """The scene cannot be used as it is (one sentence for the user)."""


def is_character(obj) -> bool:
    return obj is not None and obj.type == "ARMATURE" and (obj.mann.is_character or obj.mann.path is not None)


def point_owner(scene, empty):
    """The character of `scene` whose path holds `empty`, or None."""
    for candidate in scene.objects:
        if is_character(candidate) and any(ref.object == empty for ref in candidate.mann.points):
            return candidate
    return None


def active_character(context):
    """The active character: the active armature, or the character whose path holds the active empty."""
    obj = context.active_object
    if obj is None:
        return None
    if is_character(obj):
        return obj
    return point_owner(context.scene, obj) if obj.type == "EMPTY" else None


def control_points(wolf) -> list:
    """The character's control-point empties in path order (entries whose empty was deleted, or
    is in no collection any more, are left out)."""
    return [ref.object for ref in wolf.mann.points if ref.object is not None and ref.object.users_collection]


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def editing_problem(obj) -> str | None:
    """Why `obj` cannot be changed by the add-on (a sentence), or None."""
    if obj.library is not None:
        return (f"'{obj.name}' is linked from the library '{obj.library.name}'; make a library override "
                "first (Object > Library Override > Make) and use that.")
    if obj.override_library is not None and not obj.is_editable:
        return (f"'{obj.name}' is a library override that cannot be edited; make it editable first "
                "(Outliner > right-click > Library Override > Make Editable).")
    return None


def baking_problem(wolf) -> str | None:
    """Why the character cannot be baked (or its bake cleared) now, or None."""
    problem = editing_problem(wolf)
    if problem:
        return problem
    animation = wolf.animation_data
    if animation is not None and animation.use_tweak_mode:
        return (f"'{wolf.name}' is in NLA tweak mode; leave it (Tab in the NLA editor) and try again.")
    return None


@dataclass(frozen=True)
class CharacterSpace:
    """The character's size and where it stands: the engine works on a wolf of the built-in size,
    so the path is read scaled about the character's origin, and the motion scaled back."""
    origin: np.ndarray  # (3,) world position of the armature object
    scale: float

    @classmethod
    def of(cls, obj, rig_size: float = 1.0) -> "CharacterSpace":
        """The space of `obj` for a rig `rig_size` times the MANN dog's size (see core.retarget)."""
        matrix = np.array(obj.matrix_world)
        axes = matrix[:3, :3]
        sizes = np.linalg.norm(axes, axis=0)
        if not np.all(np.isfinite(matrix)) or sizes.min() < 1e-6:
            raise SceneError(f"'{obj.name}' has a zero or invalid scale; give it a positive scale.")
        if np.linalg.det(axes) < 0:
            raise SceneError(f"'{obj.name}' has a negative scale (it is mirrored); give it a positive scale.")
        if sizes.max() - sizes.min() > 1e-4 * sizes.max():
            raise SceneError(f"'{obj.name}' is scaled unevenly ({', '.join(f'{s:.3g}' for s in sizes)}); "
                             "give it the same scale on every axis.")
        return cls(matrix[:3, 3].copy(), float(sizes.mean()) * rig_size)

    def to_engine(self, positions: np.ndarray) -> np.ndarray:
        return self.origin + (np.asarray(positions, dtype=np.float64) - self.origin) / self.scale

    def to_world(self, positions: np.ndarray) -> np.ndarray:
        return self.origin + (np.asarray(positions, dtype=np.float64) - self.origin) * self.scale

    def motion_to_world(self, motion):
        """A core Motion synthesised in this space, at the character's size."""
        if self.scale == 1.0:
            return motion
        return replace(motion, positions=self.to_world(motion.positions),
                       root_position=self.to_world(motion.root_position))

    def engine_ground(self, world_height):
        """A world ground height function h(x, y) as seen in the engine's (unscaled) space."""
        if world_height is None:
            return None
        ox, oy, oz = self.origin
        s = self.scale

        def height(x, y):
            return oz + (world_height(ox + (np.asarray(x) - ox) * s, oy + (np.asarray(y) - oy) * s) - oz) / s
        return height


def path_spec(wolf, space: CharacterSpace | None = None) -> PathSpec:
    """The character's authored path as the core sees it: world coordinates, or the character's
    engine space when `space` is given (positions as they are evaluated now)."""
    points = control_points(wolf)
    if len(points) < 2:
        raise PathError(f"'{wolf.name}' needs at least 2 control points to bake; it has {len(points)}.")
    positions = np.array([tuple(o.matrix_world.translation) for o in points], dtype=np.float64)
    bad = [o.name for o, p in zip(points, positions) if not np.all(np.isfinite(p))]
    if bad:
        raise PathError(f"Control point '{bad[0]}' has a location that is not a finite number.")
    if space is not None:
        positions = space.to_engine(positions)
    styles = np.array([tuple(o.mann_point.styles) for o in points], dtype=np.float64).reshape(-1, NUM_STYLES)
    motion = np.array([o.mann_point.motion_time for o in points], dtype=np.float64)
    s = wolf.mann
    return PathSpec(positions, styles, motion, cyclic=s.cyclic, time_interval=s.time_interval,
                    names=[o.name for o in points])


def characters(scene) -> list:
    return [o for o in scene.objects if is_character(o)]
