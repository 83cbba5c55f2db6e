"""A contact sheet of the built-in wolf's body in motion, to judge it by eye: short paths baked
with the bundled model (walk, trot, sit, lie, stand on the hind legs), each rendered from the
side at two moments, tiled into docs/report/wolf_body.png.

Run with a Python that has the bpy module (or `blender -b --python examples/wolf_body_sheet.py`).
"""
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mann_body_sheet_"))
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import blender_addon  # noqa: E402

SHEET = ROOT / "docs" / "report" / "wolf_body.png"
TILE = (320, 200)
CAMERA_PITCH = np.radians(8)  # down from level: enough to see the ground the paws stand on
BODY_COLOUR = (0.42, 0.36, 0.3, 1.0)
GROUND_COLOUR = (0.55, 0.6, 0.45, 1.0)
SKY_COLOUR = (0.75, 0.82, 0.9)


def gait(step: float) -> list:
    """Straight ahead (the wolf faces -Y) at `step` metres per second."""
    return [{"position": [0.0, -step * k, 0.0], "styles": {"move": 1.0}, "motion_time": 0.0} for k in range(5)]


def then_hold(style: str) -> list:
    """A few steps forward, then `style` held for three seconds."""
    return [{"position": [0.0, -0.8 * k, 0.0], "styles": {"move": 1.0}, "motion_time": 0.0} for k in range(3)] + [
        {"position": [0.0, -2.2, 0.0], "styles": {style: 1.0}, "motion_time": 3.0}]


# (label, control points, the two moments shown as fractions of the bake)
MOTIONS = (
    ("walk", gait(0.9), (0.5, 0.6)),
    ("trot", gait(2.2), (0.5, 0.58)),
    ("sit", then_hold("sit"), (0.8, 0.97)),
    ("lie", then_hold("lie"), (0.8, 0.97)),
    ("stand", then_hold("stand"), (0.8, 0.97)),
)


def baked_wolf(points: list, folder: str):
    """A fresh scene with a wolf baked along `points` (through the add-on's own operators)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    blender_addon.register()
    bpy.context.scene.render.fps = 30
    bpy.ops.mann.add_wolf()
    wolf = bpy.context.active_object
    path_file = os.path.join(folder, "path.json")
    with open(path_file, "w") as f:
        json.dump({"version": 1, "cyclic": False, "time_interval": 1.0, "control_points": points}, f)
    assert bpy.ops.mann.import_path(filepath=path_file) == {"FINISHED"}
    bpy.context.view_layer.objects.active = wolf
    assert bpy.ops.mann.bake() == {"FINISHED"}
    return wolf


def stage(scene) -> bpy.types.Object:
    """Ground, sun and an orthographic side camera; returns the camera."""
    # A strip of ground along the path, narrow enough for the sky to show behind it.
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(0, 0, 0))
    ground = bpy.context.active_object
    ground.scale = (2.4, 40.0, 1.0)
    ground.color = GROUND_COLOUR
    scene.world = bpy.data.worlds.new("Sky")
    scene.world.color = SKY_COLOUR
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.rotation_euler = (0.7, 0.2, 0.5)
    scene.collection.objects.link(sun)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 1.3
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.display.shading.show_shadows = False
    scene.render.resolution_x, scene.render.resolution_y = TILE
    scene.render.resolution_percentage = 100
    return camera


def render_tile(scene, wolf, camera, frame: int, folder: str) -> np.ndarray:
    """The wolf at `frame`, seen from its left (+X) side, centred on its joints."""
    scene.frame_set(frame)
    joints = np.array([tuple(wolf.matrix_world @ b.head) for b in wolf.pose.bones])
    centre = (joints.min(axis=0) + joints.max(axis=0)) / 2
    camera.location = (centre[0] + 3.0, centre[1], centre[2] + 3.0 * np.tan(CAMERA_PITCH))
    camera.rotation_euler = (np.pi / 2 - CAMERA_PITCH, 0.0, np.pi / 2)  # looking along -X, a little down
    scene.render.filepath = os.path.join(folder, "tile.png")
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(scene.render.filepath)
    pixels = np.array(image.pixels[:], dtype=np.float32).reshape(TILE[1], TILE[0], 4)
    bpy.data.images.remove(image)
    return pixels


def main():
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for label, points, moments in MOTIONS:
            wolf = baked_wolf(points, folder)
            scene = bpy.context.scene
            body = next(o for o in wolf.children if o.type == "MESH")
            body.color = BODY_COLOUR
            camera = stage(scene)
            first, last = wolf.animation_data.action.frame_range
            frames = [int(round(first + t * (last - first))) for t in moments]
            rows.append(np.concatenate([render_tile(scene, wolf, camera, f, folder) for f in frames], axis=1))
            print(f"{label}: frames {frames} of {int(first)}-{int(last)}")
    sheet = np.concatenate(rows[::-1], axis=0)  # Blender images start at the bottom row
    image = bpy.data.images.new("wolf_body", sheet.shape[1], sheet.shape[0], alpha=True)
    image.pixels = sheet.ravel()
    scene = bpy.context.scene
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"  # opaque tiles: no alpha channel to store
    scene.render.image_settings.compression = 100
    image.save_render(str(SHEET), scene=scene)
    print(f"Wrote {SHEET} ({', '.join(m[0] for m in MOTIONS)}, top to bottom).")


if __name__ == "__main__":
    main()
