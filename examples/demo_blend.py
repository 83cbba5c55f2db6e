"""The Blender half of `make demo`: bake the demo path on a wolf in real Blender, save
out/demo.blend and render a contact sheet of the baked motion.

Run with a Python that has the bpy module (or `blender -b --python examples/demo_blend.py`).
"""
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mann_demo_"))
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import blender_addon  # noqa: E402

OUT = ROOT / "out"
SHEET_FRAMES = 8
TILE = (480, 300)


def build_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    blender_addon.register()
    scene = bpy.context.scene
    scene.render.fps = 30
    bpy.ops.mann.add_wolf()
    wolf = bpy.context.active_object
    result = bpy.ops.mann.import_path(filepath=str(ROOT / "examples" / "demo_path.json"))
    assert result == {"FINISHED"}, result
    bpy.context.view_layer.objects.active = wolf
    assert bpy.ops.mann.bake() == {"FINISHED"}

    bpy.ops.mesh.primitive_plane_add(size=14, location=(2.5, -1.5, 0))
    ground = bpy.context.active_object
    ground.name = "Ground"
    wolf.mann.ground = ground
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.rotation_euler = (0.7, 0.2, 0.5)
    scene.collection.objects.link(sun)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    bpy.context.view_layer.objects.active = wolf
    return scene, wolf, camera


def render_contact_sheet(scene, wolf, camera, path: Path) -> None:
    """Render frames spread over the bake with a camera following the wolf, tiled in one PNG."""
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.render.resolution_x, scene.render.resolution_y = TILE
    scene.render.resolution_percentage = 100
    first, last = wolf.animation_data.action.frame_range  # the bake (the scene range may be longer)
    frames = np.linspace(first, last, SHEET_FRAMES).round().astype(int)
    tiles = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, frame in enumerate(frames):
            scene.frame_set(int(frame))
            hips = wolf.matrix_world @ wolf.pose.bones["Hips"].head
            hips.z = 0.3
            camera.location = (hips.x + 2.2, hips.y - 2.2, 1.3)
            direction = hips - camera.location
            camera.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
            scene.render.filepath = os.path.join(tmp, f"tile{k}.png")
            bpy.ops.render.render(write_still=True)
            image = bpy.data.images.load(scene.render.filepath)
            tiles.append(np.array(image.pixels[:], dtype=np.float32).reshape(TILE[1], TILE[0], 4))
            bpy.data.images.remove(image)
    rows = [np.concatenate(tiles[i:i + 4], axis=1) for i in range(0, len(tiles), 4)]
    sheet = np.concatenate(rows[::-1], axis=0)  # Blender images start at the bottom row
    image = bpy.data.images.new("contact_sheet", sheet.shape[1], sheet.shape[0], alpha=True)
    image.pixels = sheet.ravel()
    image.filepath_raw = str(path)
    image.file_format = "PNG"
    image.save()


def main():
    OUT.mkdir(exist_ok=True)
    scene, wolf, camera = build_scene()
    action = wolf.animation_data.action
    bpy.ops.wm.save_as_mainfile(filepath=str(OUT / "demo.blend"))
    render_contact_sheet(scene, wolf, camera, OUT / "demo_contact_sheet.png")
    first, last = (int(f) for f in action.frame_range)
    print(f"Wrote {OUT / 'demo.blend'} (action '{action.name}', frames {first}-{last}) "
          f"and {OUT / 'demo_contact_sheet.png'}.")


if __name__ == "__main__":
    main()
