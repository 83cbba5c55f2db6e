"""MANN Authoring: neural quadruped animation authoring for Blender.

The engine lives in `core` (no bpy). The Blender layer (operators, panels,
rig, bake) is registered by `register()` once it exists; importing this
package never imports bpy, so `blender_addon.core` works outside Blender.
"""
