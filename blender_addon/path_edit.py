"""Editing a character's path: adding, moving, removing and importing control points, and
giving a copied character (Shift-D, Alt-D, Object.copy) its own points.

The path is `character.mann.points`, an ordered list of pointers to empties; the path
collection (`mann.path`) is only where new empties are put. A copy of a character carries
the original's pointers, so the copy is recognised by its name differing from `mann.owner`
while the original still holds the same empties; it then gets copies of them, moved by the
transform between the two characters.
"""
from __future__ import annotations

import bpy

from .scene import SceneError, characters, control_points, editing_problem, is_character

POINT_DISPLAY_SIZE = 0.12


def _is_editable(collection) -> bool:
    return collection.library is None and collection.override_library is None


def _in_scene(scene, collection) -> bool:
    return collection == scene.collection or collection in scene.collection.children_recursive


def path_collection(scene, wolf):
    """The collection new control points of `wolf` go into: its path collection while that is in
    the scene and editable, else a new one (next to the character, or in the scene's own)."""
    path = wolf.mann.path
    if path is not None and _is_editable(path) and _in_scene(scene, path):
        return path
    path = bpy.data.collections.new(f"{wolf.name} Path")
    parents = [c for c in wolf.users_collection if _is_editable(c) and _in_scene(scene, c)]
    (parents[0] if parents else scene.collection).children.link(path)
    wolf.mann.path = path
    return path


def prune(wolf) -> None:
    """Drop entries whose empty was deleted or is in no collection any more."""
    points = wolf.mann.points
    for i in reversed(range(len(points))):
        obj = points[i].object
        if obj is None or not obj.users_collection:
            points.remove(i)
    wolf.mann.active_point = min(wolf.mann.active_point, max(0, len(points) - 1))


def _new_empty(name: str, location):
    empty = bpy.data.objects.new(name, None)
    empty.empty_display_type = "SPHERE"
    empty.empty_display_size = POINT_DISPLAY_SIZE
    empty.location = location
    return empty


def check_editable(wolf) -> None:
    problem = editing_problem(wolf)
    if problem:
        raise SceneError(problem)


def add_point(scene, wolf, location, styles=None, motion_time: float = 0.0, name: str | None = None):
    """Append a control point at `location` (world) to the end of `wolf`'s path."""
    check_editable(wolf)
    prune(wolf)
    points = control_points(wolf)
    empty = _new_empty(name or f"{wolf.name} Point", location)
    if styles is not None:
        empty.mann_point.styles = styles
    elif points:  # new points continue the style of the last one
        empty.mann_point.styles = points[-1].mann_point.styles
    empty.mann_point.motion_time = motion_time
    path_collection(scene, wolf).objects.link(empty)
    wolf.mann.points.add().object = empty
    wolf.mann.active_point = len(wolf.mann.points) - 1
    return empty


def library_points(wolf) -> int:
    """How many of the path's first entries come from the library (on a library override they
    cannot be moved or removed: only entries added on the override can)."""
    override = wolf.override_library
    reference = override.reference if override is not None else None
    return len(reference.mann.points) if reference is not None else 0


def _check_local(wolf, *indices: int) -> None:
    fixed = library_points(wolf)
    for index in indices:
        if index < fixed:
            raise SceneError(f"Control point {index + 1} of '{wolf.name}' comes from its library; reorder or "
                             "remove the library's points in the library file.")


def move_point(wolf, index: int, target: int) -> None:
    _check_local(wolf, index, target)
    wolf.mann.points.move(index, target)
    wolf.mann.active_point = target


def remove_point(wolf, index: int) -> None:
    _check_local(wolf, index)
    empty = wolf.mann.points[index].object
    wolf.mann.points.remove(index)
    if empty is not None:
        bpy.data.objects.remove(empty)
    wolf.mann.active_point = max(0, min(index, len(wolf.mann.points) - 1))


def replace_points(scene, wolf, spec) -> None:
    """Make `spec` (a core PathSpec in world coordinates) the character's path and settings."""
    check_editable(wolf)
    if library_points(wolf):
        raise SceneError(f"'{wolf.name}' is a library override whose control points come from its library; "
                         "import the path in the library file.")
    for i in reversed(range(len(wolf.mann.points))):
        remove_point(wolf, i)
    for i, position in enumerate(spec.positions):
        add_point(scene, wolf, position, styles=spec.styles[i], motion_time=float(spec.motion_times[i]),
                  name=spec.names[i] if i < len(spec.names) else None)
    wolf.mann.cyclic = spec.cyclic
    wolf.mann.time_interval = spec.time_interval
    wolf.mann.active_point = 0


# --- copies of a character -----------------------------------------------------------------------

def claim_points(scene, wolf) -> None:
    """Make sure `wolf` owns its points.

    A character whose `owner` is another existing character that holds the same empties is a
    copy: it gets copies of those empties (moved by the copy's transform relative to the
    original) in a path collection of its own. A renamed character just takes the new name;
    one that never had an owner (saved before the point list existed) takes its collection's
    empties as its path."""
    settings = wolf.mann
    if settings.owner == wolf.name or editing_problem(wolf):
        return
    if not settings.owner and not settings.points and settings.path is not None:
        # A wolf saved by an add-on version before the point list: its path was the
        # collection's empties in link order.
        for obj in settings.path.objects:
            if obj.type == "EMPTY":
                settings.points.add().object = obj
    original = bpy.data.objects.get(settings.owner) if settings.owner else None
    shared = set(control_points(original)) & set(control_points(wolf)) if original is not None else set()
    if shared and original.mann.owner == original.name:
        _split_from(scene, wolf, original)
    elif original is not None and settings.path is not None and settings.path == original.mann.path:
        settings.path = None  # its own empties, but the original's collection: new points go to its own
        path_collection(scene, wolf)
    settings.owner = wolf.name


def _split_from(scene, wolf, original) -> None:
    moved = wolf.matrix_world @ original.matrix_world.inverted_safe()
    wolf.mann.path = None
    collection = path_collection(scene, wolf)
    for ref in wolf.mann.points:
        if ref.object is None:
            continue
        empty = ref.object.copy()
        empty.matrix_world = moved @ ref.object.matrix_world
        collection.objects.link(empty)
        ref.object = empty


def _transforming(window_manager) -> bool:
    """Whether a move/rotate/scale is being dragged (a copy is placed only when it ends)."""
    for window in window_manager.windows:
        for operator in getattr(window, "modal_operators", ()):
            if operator.bl_idname.upper().startswith("TRANSFORM"):
                return True
    return False


def unclaimed(scene) -> list:
    """The scene's characters whose points may still be another's (copies, renamed ones)."""
    return [wolf for wolf in characters(scene) if wolf.mann.owner != wolf.name]


def claim_all() -> float | None:
    """A timer: give every copied character its own points once the operator that copied it,
    and any move of the copy (Shift-D drags it), has ended; until then, look again shortly."""
    context = bpy.context  # a timer is an entry point: it gets no context argument
    if _transforming(context.window_manager):
        return 0.1
    for scene in bpy.data.scenes:
        for wolf in unclaimed(scene):
            claim_points(scene, wolf)
    return None


@bpy.app.handlers.persistent
def _on_depsgraph_update(scene, depsgraph=None) -> None:
    # Not here and now: this runs inside the operator that made the copy (Shift-D's duplicate,
    # before its move), so the copy's place is not known yet. Operators claim too, before they
    # use a character's points (background Blender runs no timers).
    if bpy.app.timers.is_registered(claim_all):
        return
    # Only what this update touched (a new copy, a renamed character): dragging in a large scene
    # must not scan every object on every update.
    touched = ([u.id.original for u in depsgraph.updates if isinstance(u.id, bpy.types.Object)]
               if depsgraph is not None else list(scene.objects))
    if any(is_character(obj) and obj.mann.owner != obj.name for obj in touched):
        bpy.app.timers.register(claim_all, first_interval=0.0)


def register():
    bpy.app.handlers.depsgraph_update_post.append(_on_depsgraph_update)


def unregister():
    if _on_depsgraph_update in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(_on_depsgraph_update)
    if bpy.app.timers.is_registered(claim_all):
        bpy.app.timers.unregister(claim_all)
