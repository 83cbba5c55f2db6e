"""Operators: add a wolf and its control points, bake, clear, and edit the point list.

Every failure is one sentence in an operator report and leaves the scene as it was.
"""
from __future__ import annotations

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatVectorProperty, IntProperty, StringProperty

from . import bake, rig
from .core.errors import MannError


def sentence(exc: MannError) -> str:
    """The error's one sentence for a report, starting with a capital letter (core messages may
    start with a file's description: "path file '...' has ...")."""
    text = str(exc).strip()
    return text[:1].upper() + text[1:]


def active_wolf(context):
    """The active wolf: the active armature, or the wolf whose path holds the active empty."""
    obj = context.active_object
    if obj is not None and obj.type == "ARMATURE":
        return obj
    if obj is not None and obj.type == "EMPTY":
        for candidate in context.scene.objects:
            if candidate.type == "ARMATURE" and candidate.mann.path and obj.name in candidate.mann.path.objects:
                return candidate
    return None


def require_wolf(context):
    """The active wolf with its path collection, else a BakeError for the report."""
    wolf = active_wolf(context)
    if wolf is None or wolf.mann.path is None:
        raise bake.BakeError("Select a wolf first (add one with Add > MANN Wolf).")
    return wolf


def reports_errors(execute):
    """Turn a MannError raised by an operator's execute() into one ERROR report."""
    def wrapped(self, context):
        try:
            return execute(self, context)
        except MannError as exc:
            self.report({"ERROR"}, sentence(exc))
            return {"CANCELLED"}
    wrapped.__doc__ = execute.__doc__
    return wrapped


class MANN_OT_add_wolf(bpy.types.Operator):
    """Add a wolf armature (the 27-bone MANN dog) at the 3D cursor"""
    bl_idname = "mann.add_wolf"
    bl_label = "MANN Wolf"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        if context.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        rig.add_wolf(context, context.scene.cursor.location.copy())
        return {"FINISHED"}


class MANN_OT_add_control_point(bpy.types.Operator):
    """Add a control point to the end of the active wolf's path"""
    bl_idname = "mann.add_control_point"
    bl_label = "Add Control Point"
    bl_options = {"REGISTER", "UNDO"}

    location: FloatVectorProperty(name="Location", size=3, subtype="TRANSLATION",
                                  description="Where to put the point (default: the 3D cursor)")

    def invoke(self, context, event):
        return self.execute(context)

    @reports_errors
    def execute(self, context):
        wolf = require_wolf(context)
        location = self.location if self.properties.is_property_set("location") else context.scene.cursor.location
        if not np.all(np.isfinite(tuple(location))):
            self.report({"ERROR"}, "The control point's location must be finite numbers.")
            return {"CANCELLED"}
        points = bake.control_points(wolf)
        empty = bpy.data.objects.new(f"{wolf.name} Point", None)
        empty.empty_display_type = "SPHERE"
        empty.empty_display_size = 0.12
        empty.location = location
        if points:  # new points continue the style of the last one
            empty.mann_point.styles = points[-1].mann_point.styles
        wolf.mann.path.objects.link(empty)
        wolf.mann.active_point = len(points)
        return {"FINISHED"}


class MANN_OT_bake(bpy.types.Operator):
    """Bake the active wolf's path to keyframes with the neural controller"""
    bl_idname = "mann.bake"
    bl_label = "Bake Wolf"
    bl_options = {"REGISTER", "UNDO"}

    _job = None
    _timer = None

    def _start(self, context) -> bool:
        try:
            self._job = bake.BakeJob(context, active_wolf(context))
        except MannError as exc:
            self.report({"ERROR"}, sentence(exc))
            return False
        for notice in (self._job.notice, self._job.fallback_notice):
            if notice:
                self.report({"WARNING"}, notice)
        return True

    def _finish(self) -> set:
        job, self._job = self._job, None
        try:
            self.report({"INFO"}, job.finish())
        except MannError as exc:
            self.report({"ERROR"}, sentence(exc))
            return {"CANCELLED"}
        return {"FINISHED"}

    def execute(self, context):
        if not self._start(context):
            return {"CANCELLED"}
        try:
            self._job.run()
        except MannError as exc:
            self.report({"ERROR"}, sentence(exc))
            return {"CANCELLED"}
        return self._finish()

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.0, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._end(context)
            self._job = None  # nothing was written yet: the scene is as it was
            self.report({"INFO"}, "Bake cancelled; nothing was changed.")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            done = self._job.step()
        except MannError as exc:
            self._end(context)
            self.report({"ERROR"}, sentence(exc))
            return {"CANCELLED"}
        if done:
            self._end(context)
            return self._finish()
        fraction = self._job.fraction
        context.window_manager.progress_update(int(100 * fraction))
        context.workspace.status_text_set(f"Baking '{self._job.wolf_name}': {100 * fraction:.0f}%  (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)


class MANN_OT_clear_bake(bpy.types.Operator):
    """Remove the active wolf's baked action"""
    bl_idname = "mann.clear_bake"
    bl_label = "Clear Bake"
    bl_options = {"REGISTER", "UNDO"}

    @reports_errors
    def execute(self, context):
        wolf = require_wolf(context)
        if not bake.clear_action(wolf):
            self.report({"INFO"}, f"'{wolf.name}' has no baked action.")
            return {"CANCELLED"}
        return {"FINISHED"}


class MANN_OT_point_action(bpy.types.Operator):
    """Move, remove or select a control point of the active wolf's path"""
    bl_idname = "mann.point_action"
    bl_label = "Control Point"
    bl_options = {"REGISTER", "UNDO"}

    action: EnumProperty(items=[("UP", "Up", "Move the point earlier in the path"),
                                ("DOWN", "Down", "Move the point later in the path"),
                                ("REMOVE", "Remove", "Delete the point"),
                                ("SELECT", "Select", "Select the point in the viewport")])
    index: IntProperty(default=-1, description="Which point (default: the list's active one)")

    def execute(self, context):
        wolf = active_wolf(context)
        points = bake.control_points(wolf) if wolf else []
        index = self.index if self.index >= 0 else (wolf.mann.active_point if wolf else -1)
        if not 0 <= index < len(points):
            self.report({"ERROR"}, "There is no such control point.")
            return {"CANCELLED"}
        path = wolf.mann.path
        if self.action == "REMOVE":
            bpy.data.objects.remove(points[index])
            wolf.mann.active_point = max(0, min(index, len(points) - 2))
        elif self.action == "SELECT":
            for obj in context.view_layer.objects:
                obj.select_set(False)
            points[index].select_set(True)
            wolf.mann.active_point = index
        else:
            target = index - 1 if self.action == "UP" else index + 1
            if not 0 <= target < len(points):
                return {"CANCELLED"}
            points[index], points[target] = points[target], points[index]
            reorder(path, points)
            wolf.mann.active_point = target
        return {"FINISHED"}


def reorder(collection, objects) -> None:
    """Make `objects` the collection's order (its order is link order)."""
    for obj in objects:
        collection.objects.unlink(obj)
    for obj in objects:
        collection.objects.link(obj)


class MANN_OT_snap_to_ground(bpy.types.Operator):
    """Move the selected control points (or all of the wolf's) onto the ground"""
    bl_idname = "mann.snap_to_ground"
    bl_label = "Snap Points to Ground"
    bl_options = {"REGISTER", "UNDO"}

    @reports_errors
    def execute(self, context):
        wolf = require_wolf(context)
        points = bake.control_points(wolf)
        chosen = [p for p in points if p.select_get()] or points
        ground = wolf.mann.ground
        from .ground import ground_height
        for point in chosen:
            x, y, z = point.matrix_world.translation
            height = ground_height(context, ground, x, y)
            point.matrix_world.translation.z = 0.0 if height is None else height
        return {"FINISHED"}


class MANN_OT_export_path(bpy.types.Operator):
    """Write the active wolf's control points to a path.json file"""
    bl_idname = "mann.export_path"
    bl_label = "Export Path"
    filepath: StringProperty(subtype="FILE_PATH")
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    @reports_errors
    def execute(self, context):
        from .core.io import write_path
        write_path(bpy.path.abspath(self.filepath), bake.path_spec(require_wolf(context)))
        return {"FINISHED"}


class MANN_OT_import_path(bpy.types.Operator):
    """Replace the active wolf's control points with those of a path.json file"""
    bl_idname = "mann.import_path"
    bl_label = "Import Path"
    bl_options = {"REGISTER", "UNDO"}
    filepath: StringProperty(subtype="FILE_PATH")
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    @reports_errors
    def execute(self, context):
        from .core.io import read_path
        wolf = require_wolf(context)
        spec = read_path(bpy.path.abspath(self.filepath))
        for old in bake.control_points(wolf):
            bpy.data.objects.remove(old)
        for i, position in enumerate(spec.positions):
            empty = bpy.data.objects.new(spec.names[i] if i < len(spec.names) else f"{wolf.name} Point", None)
            empty.empty_display_type = "SPHERE"
            empty.empty_display_size = 0.12
            empty.location = position
            empty.mann_point.styles = spec.styles[i]
            empty.mann_point.motion_time = spec.motion_times[i]
            wolf.mann.path.objects.link(empty)
        wolf.mann.cyclic = spec.cyclic
        wolf.mann.time_interval = spec.time_interval
        wolf.mann.active_point = 0
        return {"FINISHED"}


CLASSES = (MANN_OT_add_wolf, MANN_OT_add_control_point, MANN_OT_bake, MANN_OT_clear_bake, MANN_OT_point_action,
           MANN_OT_snap_to_ground, MANN_OT_export_path, MANN_OT_import_path)


def _add_menu(self, context):
    self.layout.operator(MANN_OT_add_wolf.bl_idname, icon="OUTLINER_OB_ARMATURE")


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_add.append(_add_menu)


def unregister():
    bpy.types.VIEW3D_MT_add.remove(_add_menu)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
