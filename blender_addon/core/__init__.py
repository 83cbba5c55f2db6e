"""The Blender-free engine: pure Python and numpy, never imports bpy."""
