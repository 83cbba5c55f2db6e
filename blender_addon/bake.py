"""One bake of a character, start to end, for both the synchronous and the modal operator.

Creating a `BakeJob` validates everything and reads the scene at the bake's first frame (the
path, the character's placement and size, the ground), so the result never depends on the
current frame; `step()` advances the rollout; `finish()` writes the action and the scene range.
Nothing in the scene changes before `finish()`, so a job abandoned midway (Esc) leaves the scene
exactly as it was.
"""
from __future__ import annotations

import math

import numpy as np

from . import action_writer, character_rig
from .core.rollout import frame_count, synthesize_steps
from .ground import ground_height_function
from .preferences import EngineSettings, engine_for, fallback_notice
from .properties import MAX_FRAME, is_registered
from .scene import NO_CHARACTER, CharacterSpace, SceneError, baking_problem, is_character, path_spec, scene_fps


def check_character(wolf) -> None:
    if not is_character(wolf):
        raise SceneError(NO_CHARACTER)
    problem = character_rig.map_problem(wolf, character_rig.stored_map(wolf)) or baking_problem(wolf)
    if problem:
        raise SceneError(problem)


class _FirstFrame:
    """Evaluate the scene at `frame` for reading, then put the current frame back."""

    def __init__(self, scene, frame: int):
        self.scene, self.frame = scene, frame
        self.current = (scene.frame_current, scene.frame_subframe)

    def __enter__(self):
        if self.current != (self.frame, 0.0):
            self.scene.frame_set(self.frame)

    def __exit__(self, *exc):
        if self.current != (self.frame, 0.0):
            self.scene.frame_set(self.current[0], subframe=self.current[1])


class BakeJob:
    """One bake: see the module docstring."""

    def __init__(self, context, wolf):
        check_character(wolf)
        scene = context.scene
        settings = wolf.mann
        self.frame_start = settings.frame_start
        self.fps = scene_fps(scene)
        engine_settings = EngineSettings.from_context(context)
        self.engine, self.notice = engine_for(engine_settings)
        self.fallback_notice = fallback_notice(self.engine, engine_settings)
        self.bone_map = character_rig.stored_map(wolf)
        with _FirstFrame(scene, self.frame_start):
            self.target = character_rig.target_rig(context.view_layer, wolf, self.bone_map)
            self.space = CharacterSpace.of(wolf, self.target.size)
            self.wolf_matrix = np.array(wolf.matrix_world)
            timeline = path_spec(wolf, self.space).timeline()
            world_ground = ground_height_function(context.evaluated_depsgraph_get(), settings.ground)
        self.frames = frame_count(timeline.duration, self.fps)
        last = self.frame_start + self.frames - 1
        if last > MAX_FRAME:
            raise SceneError(f"A bake from frame {self.frame_start} would end at frame {last}, after Blender's "
                             f"last frame {MAX_FRAME}; start it earlier.")
        self.wolf, self.scene = wolf, scene
        self.wolf_name = wolf.name
        self.duration = timeline.duration
        self.fraction = 0.0
        self.motion = None
        ground = self.space.engine_ground(world_ground) if settings.post_process else None
        self._steps = synthesize_steps(self.engine, [timeline], fps=self.fps, control=settings.control,
                                       correction=settings.correction, post_process=settings.post_process,
                                       ground_height=ground)

    @property
    def done(self) -> bool:
        return self.motion is not None

    def interruption(self) -> str | None:
        """Why the bake cannot go on (a sentence), or None: checked between steps of a modal bake."""
        if not is_registered():
            return "The MANN add-on was disabled during the bake; nothing was baked."
        try:
            fps = scene_fps(self.scene)
            self.wolf.name  # noqa: B018  (raises ReferenceError once the object is deleted)
        except ReferenceError:
            return f"'{self.wolf_name}' was deleted during the bake; nothing was baked."
        if not math.isclose(fps, self.fps, rel_tol=1e-9):
            return (f"The scene's frame rate changed during the bake ({self.fps:g} to {fps:g} fps); "
                    "nothing was baked, so bake again.")
        return None

    def step(self) -> bool:
        """Run the next chunk of network frames; True once the whole rollout is done."""
        if self.motion is None:
            try:
                self.fraction = next(self._steps)
            except StopIteration as finished:
                self.motion, self.fraction, self._steps = finished.value[0], 1.0, None
        return self.motion is not None

    def run(self) -> None:
        while not self.step():
            pass

    def world_motion(self):
        """The rolled-out motion at the character's size, in world coordinates."""
        return self.space.motion_to_world(self.motion)

    def finish(self, view_layer) -> str:
        """Write the baked action and the scene's frame range; returns the message for the user."""
        if self.motion is None:
            raise RuntimeError("BakeJob.finish() before the rollout is done")
        problem = self.interruption()
        if problem:
            raise SceneError(problem)
        wolf, scene = self.wolf, self.scene
        motion = self.world_motion()
        action_writer.write_bake(view_layer, wolf, self.wolf_matrix, motion, self.frame_start, self.target,
                                 self.bone_map.settings)
        if wolf.mann.grow_scene_range:
            grow_scene_range(scene, self.frame_start, self.frame_start + motion.frames - 1)
        return f"Baked {motion.frames} frames ({self.duration:.1f} s) on '{wolf.name}'."


def grow_scene_range(scene, first: int, last: int) -> None:
    """Widen the scene's frame range to cover frames first..last; it never shrinks (the
    animator's shot range and other characters' bakes stay in it)."""
    scene.frame_start = min(scene.frame_start, first)
    scene.frame_end = max(scene.frame_end, last)
