"""The add-on preferences and the inference engine they choose (loaded once, cached by content)."""
from __future__ import annotations

import os
from dataclasses import dataclass

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

from .core.engine import onnxruntime_available
from .core.errors import MannError
from .core.model_files import BUNDLED_MODEL, BUNDLED_MODEL_LICENCE, DEFAULT_WEIGHTS, model_fingerprint, open_model

# File paths the user may type as `//...` (relative to the .blend): resolved by resolve_file_path.
BLEND_RELATIVE = {"PATH_SUPPORTS_BLEND_RELATIVE"} if bpy.app.version >= (4, 5, 0) else set()
BACKENDS = {"AUTO": "auto", "ONNXRUNTIME": "onnxruntime", "NUMPY": "numpy"}
FALLBACK_NOTICE = ("onnxruntime could not be loaded, so bakes use the slower numpy engine; "
                   "the motion is the same.")


def _engine_items(self, context):
    # Blender keeps only pointers to these strings: the list must outlive the call (bpy.props docs).
    if not _ENGINE_ITEMS:
        ort = "onnxruntime" if onnxruntime_available() else "onnxruntime (not installed)"
        _ENGINE_ITEMS.extend([("AUTO", "Automatic", "onnxruntime when it can be imported, else numpy"),
                              ("ONNXRUNTIME", ort, "Fast inference with the bundled onnxruntime"),
                              ("NUMPY", "numpy (fallback)",
                               "Slower pure-numpy inference; the same motion with full-precision weights")])
    return _ENGINE_ITEMS


_ENGINE_ITEMS: list = []


class MANN_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    model_path: StringProperty(name="Model File", subtype="FILE_PATH", default="", options=BLEND_RELATIVE,
                               description="A trained MANN .onnx to use instead of the bundled model")
    threads: IntProperty(name="Inference Threads", default=1, min=1, max=64,
                         description="CPU threads for each network call: 1 is fastest with the 8-bit weights "
                         "(a pack then bakes in groups on the other cores); more can help full-precision weights")
    engine: EnumProperty(name="Engine", items=_engine_items, description="Which inference engine bakes")
    weights: EnumProperty(name="Network Weights", default=DEFAULT_WEIGHTS.upper(), items=[
        ("INT8", "8-bit (fast)", "The expert weights rounded to 8-bit codes and multiplied in integers: about "
         "3x faster per frame, and the motion-quality checks pass the same"),
        ("FLOAT32", "Full precision", "The weights as the model file stores them: the same motion with and "
         "without onnxruntime")],
        description="How the network's expert weights are run")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "model_path")
        layout.prop(self, "threads")
        layout.prop(self, "engine")
        layout.prop(self, "weights")
        active = "onnxruntime" if onnxruntime_available() and self.engine != "NUMPY" else "numpy (slower fallback)"
        layout.label(text=f"Active engine: {active}", icon="INFO")
        if self.model_path:
            return
        if BUNDLED_MODEL.exists():
            column = layout.column(align=True)
            for line in _wrapped(BUNDLED_MODEL_LICENCE, 90):
                column.label(text=line)
        else:
            layout.label(text="No trained model is bundled: bakes use a stand-in with random weights.", icon="ERROR")


def _wrapped(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + [line] if line else lines


def preferences(context):
    """The add-on preferences, or None when the add-on runs unregistered in a test."""
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None


def resolve_file_path(path: str, what: str) -> str:
    """An absolute file path for `path` as the user typed it; a `//` path of an unsaved .blend
    would resolve against the working directory, so it is refused."""
    if not path.strip():
        raise MannError(f"No {what} was chosen.")
    if path.startswith("//") and not bpy.data.filepath:
        raise MannError(f"Save the .blend file first: the {what} '{path}' is relative to it.")
    return os.path.normpath(bpy.path.abspath(path))


@dataclass(frozen=True)
class EngineSettings:
    """What the preferences ask of the engine, read once from the context."""
    model_path: str | None
    threads: int
    backend: str
    weights: str
    engine_preference: str

    @classmethod
    def from_context(cls, context) -> "EngineSettings":
        prefs = preferences(context)
        if prefs is None:
            return cls(None, 1, "auto", DEFAULT_WEIGHTS, "AUTO")
        path = resolve_file_path(prefs.model_path, "model file") if prefs.model_path else None
        return cls(path, prefs.threads, BACKENDS[prefs.engine], prefs.weights.lower(), prefs.engine)


def engine_for(settings: EngineSettings):
    """The engine and its stand-in notice (or None), loaded once per model content and settings."""
    # The file's content, not its name or time, keys the cache: a model replaced in place is reloaded.
    key = (settings.model_path, model_fingerprint(settings.model_path) if settings.model_path else None,
           settings.threads, settings.backend, settings.weights)
    if key not in _ENGINES:
        _ENGINES.clear()
        _ENGINES[key] = open_model(settings.model_path, threads=settings.threads, backend=settings.backend,
                                   weights=settings.weights)
    return _ENGINES[key]


_ENGINES: dict = {}
if "_FALLBACK_TOLD" not in globals():  # survives importlib.reload: tell the user once per session
    _FALLBACK_TOLD: list = []


def fallback_notice(engine, settings: EngineSettings) -> str | None:
    """The one-time notice that the numpy fallback runs (None if it was asked for, or told)."""
    if engine.backend != "numpy" or settings.engine_preference == "NUMPY" or _FALLBACK_TOLD:
        return None
    _FALLBACK_TOLD.append(True)
    return FALLBACK_NOTICE


CLASSES = (MANN_AP_preferences,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
