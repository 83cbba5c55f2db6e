"""The PyTorch trainer: real dog mocap to a shipped MANN model.

Imports the skeleton and the feature layout from `blender_addon.core`, so the
516/367 layout exists in exactly one place.
"""
