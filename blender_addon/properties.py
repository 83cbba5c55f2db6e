"""Settings stored in the .blend: per control point, per wolf, and the add-on preferences."""
from __future__ import annotations

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty, StringProperty)

from .core.features import NUM_STYLES, STYLE_NAMES
from .core.model_files import DEFAULT_WEIGHTS

# REFERENCE_IMPL.md §3.11: the thesis's authoring colours, one per style.
STYLE_COLOURS = ("#C3C603", "#4DA800", "#F2840B", "#F4FE37", "#0005FF", "#AD01BC", "#FF0600", "#800080", "#00FFF9")


def style_rgb(index: int) -> tuple[float, float, float]:
    h = STYLE_COLOURS[index].lstrip("#")
    return tuple(int(h[i:i + 2], 16) / 255 for i in (0, 2, 4))


def _tag_redraw(self, context):
    from . import overlay
    overlay.invalidate()


def _default_styles():
    styles = [0.0] * NUM_STYLES
    styles[STYLE_NAMES.index("move")] = 1.0
    return styles


class MANN_PG_point(bpy.types.PropertyGroup):
    """What a control point asks for: a style mix and how long to stay."""
    styles: FloatVectorProperty(
        name="Styles", size=NUM_STYLES, min=0.0, max=1.0, subtype="NONE", default=_default_styles(),
        description="Style weights at this point (" + ", ".join(STYLE_NAMES) + "); all zero means move",
        update=_tag_redraw)
    motion_time: FloatProperty(
        name="Motion Time", min=0.0, soft_max=20.0, default=0.0, unit="TIME_ABSOLUTE", step=10,
        description="Seconds the wolf stays at this point performing its style (0 = pass through)",
        update=_tag_redraw)


class MANN_PG_wolf(bpy.types.PropertyGroup):
    """A wolf's path and bake settings."""
    path: PointerProperty(name="Path", type=bpy.types.Collection,
                          description="The collection holding this wolf's control points, in path order")
    cyclic: BoolProperty(name="Cyclic", default=False, description="Close the path into a loop",
                         update=_tag_redraw)
    time_interval: FloatProperty(name="Time Interval", default=1.0, min=0.05, soft_max=5.0, unit="TIME_ABSOLUTE",
                                 description="Seconds per path segment: spacing the points sets the speed",
                                 update=_tag_redraw)
    control: FloatProperty(name="Control", default=0.6, min=0.0, max=1.0, subtype="FACTOR",
                           description="How strongly the path steers the wolf (tau)")
    correction: FloatProperty(name="Correction", default=0.6, min=0.0, max=1.0, subtype="FACTOR",
                              description="How strongly the network's own prediction shapes its future path (rho)")
    frame_start: IntProperty(name="Frame Start", default=1, min=0,  # the scene's frame range starts at 0 or later
                             description="Scene frame where the bake begins")
    post_process: BoolProperty(name="Post-processing", default=True,
                               description="Lock paws in contact and follow the ground (when available)")
    ground: PointerProperty(name="Ground", type=bpy.types.Object,
                            description="Ground mesh the wolf walks on (post-processing follows its height) and "
                                        "control points snap onto; default: the plane z = 0")
    active_point: IntProperty(name="Active Point", default=0, min=0)
    baked_action: PointerProperty(name="Baked Action", type=bpy.types.Action,
                                  description="The action the last bake wrote (replaced by the next bake)")


def _engine_items(self, context):
    # Blender keeps only pointers to these strings: the list must outlive the call (bpy.props docs).
    if not _ENGINE_ITEMS:
        from .core.engine import onnxruntime_available
        ort = "onnxruntime" if onnxruntime_available() else "onnxruntime (not installed)"
        _ENGINE_ITEMS.extend([("AUTO", "Automatic", "onnxruntime when it can be imported, else numpy"),
                              ("ONNXRUNTIME", ort, "Fast inference with the bundled onnxruntime"),
                              ("NUMPY", "numpy (fallback)",
                               "Slower pure-numpy inference; the same motion with full-precision weights")])
    return _ENGINE_ITEMS


_ENGINE_ITEMS: list = []


class MANN_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    model_path: StringProperty(name="Model File", subtype="FILE_PATH", default="",
                               description="A trained MANN .onnx to use instead of the bundled model")
    threads: IntProperty(name="Inference Threads", default=2, min=1, max=64,
                         description="CPU threads for onnxruntime")
    engine: EnumProperty(name="Engine", items=_engine_items, description="Which inference engine bakes")
    weights: EnumProperty(name="Network Weights", default=DEFAULT_WEIGHTS.upper(), items=[
        ("INT4", "4-bit (fast)", "The expert weights rounded to 4-bit blocks: about 3.5x faster per frame "
         "for one wolf, and the motion-quality checks pass the same"),
        ("FLOAT32", "Full precision", "The weights as the model file stores them (faster for large packs)")],
        description="How the network's expert weights are run")

    def draw(self, context):
        from .core.engine import onnxruntime_available
        from .core.model_files import BUNDLED_MODEL
        layout = self.layout
        layout.prop(self, "model_path")
        layout.prop(self, "threads")
        layout.prop(self, "engine")
        layout.prop(self, "weights")
        active = "onnxruntime" if onnxruntime_available() and self.engine != "NUMPY" else "numpy (slower fallback)"
        layout.label(text=f"Active engine: {active}", icon="INFO")
        if not self.model_path and not BUNDLED_MODEL.exists():
            layout.label(text="No trained model is bundled: bakes use a stand-in with random weights.", icon="ERROR")


def preferences(context=None):
    """The add-on preferences, or None when the add-on runs unregistered in a test."""
    context = context or bpy.context
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None


CLASSES = (MANN_PG_point, MANN_PG_wolf, MANN_AP_preferences)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.mann_point = PointerProperty(type=MANN_PG_point)
    bpy.types.Object.mann = PointerProperty(type=MANN_PG_wolf)


def unregister():
    del bpy.types.Object.mann
    del bpy.types.Object.mann_point
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
