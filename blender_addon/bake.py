"""One bake of a character, start to end, for both the synchronous and the modal operator.

Creating a `BakeJob` (of one character, or of a pack rolled out together) validates everything
and reads the scene at each bake's first frame (the path, the character's placement and size,
the ground), so the result never depends on the current frame; `step()` advances the rollout;
`finish()` writes the takes and the scene range.
Nothing in the scene changes before `finish()`, so a job abandoned midway (Esc) leaves the scene
exactly as it was.
"""
from __future__ import annotations

import math

import numpy as np

from . import action_writer, character_rig
from .core.errors import MannError
from .core.loop import loop_clip, loop_laps, loop_settle
from .core.rollout import RolloutCache, available_workers, frame_count, synthesize_cached, synthesize_steps
from .ground import ground_height_function
from .preferences import EngineSettings, engine_for, fallback_notice
from .properties import MAX_FRAME, is_registered
from .scene import NO_CHARACTER, CharacterSpace, SceneError, baking_problem, is_character, path_spec, scene_fps


def check_character(wolf) -> None:
    if not is_character(wolf):
        raise SceneError(NO_CHARACTER)
    bone_map = character_rig.stored_map(wolf)
    problem = (character_rig.map_problem(wolf, bone_map) or character_rig.root_motion_problem(wolf, bone_map)
               or baking_problem(wolf))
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


class CharacterBake:
    """One character's part of a bake, read from the scene at its first frame: see the module
    docstring. Validates everything (SceneError with one sentence)."""

    def __init__(self, context, wolf, fps: float, read_frame: int | None = None):
        check_character(wolf)
        scene = context.scene
        settings = wolf.mann
        self.frame_start = settings.frame_start
        self.bone_map = character_rig.stored_map(wolf)
        self.output = action_writer.Output.of(wolf)
        with _FirstFrame(scene, self.frame_start if read_frame is None else read_frame):
            self.target = character_rig.target_rig(context.view_layer, wolf, self.bone_map)
            self.space = CharacterSpace.of(wolf, self.target.size)
            self.wolf_matrix = np.array(wolf.matrix_world)
            self.timeline = path_spec(wolf, self.space).timeline()
            world_ground = ground_height_function(context.evaluated_depsgraph_get(), settings.ground)
        # A cyclic path bakes a seamless clip of whole laps, cut from a longer synthesis (core.loop).
        self.laps = loop_laps(self.timeline) if self.timeline.cyclic else 0
        self.settle = loop_settle(self.timeline, self.laps) if self.laps else 0.0
        self.loop = None
        self.frames = round(self.laps * self.timeline.duration * fps) + 1 if self.laps else frame_count(
            self.timeline.duration, fps)
        last = self.frame_start + self.frames - 1
        if last > MAX_FRAME:
            raise SceneError(f"A bake of '{wolf.name}' from frame {self.frame_start} would end at frame {last}, "
                             f"after Blender's last frame {MAX_FRAME}; start it earlier.")
        self.wolf, self.wolf_name = wolf, wolf.name
        self.duration = self.timeline.duration
        self.control, self.correction, self.post_process = settings.control, settings.correction, settings.post_process
        self.ground = self.space.engine_ground(world_ground) if settings.post_process else None

    def deleted(self) -> bool:
        try:
            self.wolf.name  # noqa: B018  (raises ReferenceError once the object is deleted)
        except ReferenceError:
            return True
        return False

    def clip(self, motion):
        """The motion the take keys, from the rolled-out one (engine space): the seamless clip of a
        cyclic path (kept in `loop`), else the motion itself."""
        if not self.laps:
            return motion
        self.loop = loop_clip(motion, self.timeline.duration, self.laps)
        return self.loop.motion

    def finish(self, view_layer, scene, motion) -> None:
        """Write the character's take (`motion`: the clip, world coordinates) and grow the scene
        range (over one repetition of a loop: its last key repeats its first frame)."""
        action_writer.write_bake(view_layer, self.wolf, self.wolf_matrix, motion, self.frame_start, self.target,
                                 self.bone_map.settings, self.output)
        if self.wolf.mann.grow_scene_range:
            shown = motion.frames - 1 if self.laps else motion.frames
            grow_scene_range(scene, self.frame_start, self.frame_start + shown - 1)


class BakeJob:
    """A bake of one character or a pack of them (one batched rollout, one network call per
    frame for all): see the module docstring."""

    def __init__(self, context, wolves, skip_problems: bool = False, read_frame: int | None = None,
                 workers: int | None = None):
        """wolves: one character or a list. skip_problems: leave out the characters that cannot be
        baked (their reasons in `skipped`) instead of refusing the whole bake. read_frame: read the
        scene at this frame instead of each bake's first (the same where nothing is animated).
        workers: threads a pack rolls out on (core.rollout.pack_groups; the same motion on any
        number), by default as many as the process's cores hold next to onnxruntime's own
        threads (the preference Threads) for each."""
        wolves = list(wolves) if isinstance(wolves, (list, tuple)) else [wolves]
        scene = context.scene
        self.fps = scene_fps(scene)
        engine_settings = EngineSettings.from_context(context)
        self.engine, self.notice = engine_for(engine_settings)
        self.fallback_notice = fallback_notice(self.engine, engine_settings)
        self.characters, self.skipped = [], []
        for wolf in wolves:
            try:
                self.characters.append(CharacterBake(context, wolf, self.fps, read_frame))
            except MannError as exc:
                if not skip_problems:
                    raise
                self.skipped.append(f"'{wolf.name}' was not baked: {exc}")
        if not self.characters:
            raise SceneError("No wolf of the scene can be baked. " + " ".join(self.skipped))
        self.scene = scene
        self.fraction = 0.0
        self.motions = None
        chars = self.characters
        self._steps = synthesize_steps(self.engine, [c.timeline for c in chars], fps=self.fps,
                                       control=np.array([c.control for c in chars]),
                                       correction=np.array([c.correction for c in chars]),
                                       post_process=[c.post_process for c in chars],
                                       ground_height=[c.ground for c in chars], settle=[c.settle for c in chars],
                                       workers=available_workers(engine_settings.threads) if workers is None else workers)

    @property
    def wolf_name(self) -> str:
        return ", ".join(c.wolf_name for c in self.characters)

    @property
    def done(self) -> bool:
        return self.motions is not None

    def interruption(self) -> str | None:
        """Why the bake cannot go on (a sentence), or None: checked between steps of a modal bake."""
        if not is_registered():
            return "The MANN add-on was disabled during the bake; nothing was baked."
        deleted = next((c.wolf_name for c in self.characters if c.deleted()), None)
        if deleted is not None:
            return f"'{deleted}' was deleted during the bake; nothing was baked."
        fps = scene_fps(self.scene)
        if not math.isclose(fps, self.fps, rel_tol=1e-9):
            return (f"The scene's frame rate changed during the bake ({self.fps:g} to {fps:g} fps); "
                    "nothing was baked, so bake again.")
        return None

    def step(self) -> bool:
        """Run the next chunk of network frames; True once the whole rollout is done."""
        if self.motions is None:
            try:
                self.fraction = next(self._steps)
            except StopIteration as finished:
                self.motions = [c.clip(m) for c, m in zip(self.characters, finished.value)]
                self.fraction, self._steps = 1.0, None
        return self.motions is not None

    def run(self) -> None:
        while not self.step():
            pass

    def run_cached(self, cache: RolloutCache | None = None) -> tuple[RolloutCache, int]:
        """`run` for one character, resuming the rollout from `cache` (the last run's) where the
        path did not change (core.rollout.synthesize_cached: the same motion, bit for bit);
        returns the new cache and the 60 Hz frame it resumed from."""
        character = self.characters[0]
        motion, cache, restart = synthesize_cached(self.engine, character.timeline, self.fps, character.control,
                                                   character.correction, character.post_process, character.ground,
                                                   character.settle, cache)
        self.motions, self.fraction, self._steps = [character.clip(motion)], 1.0, None
        return cache, restart

    def world_motion(self, index: int = 0):
        """A character's rolled-out motion at its size, in world coordinates."""
        return self.characters[index].space.motion_to_world(self.motions[index])

    def finish(self, view_layer) -> str:
        """Write every character's take and the scene's frame range; returns the message for the user."""
        if self.motions is None:
            raise RuntimeError("BakeJob.finish() before the rollout is done")
        problem = self.interruption()
        if problem:
            raise SceneError(problem)
        for index, character in enumerate(self.characters):
            character.finish(view_layer, self.scene, self.world_motion(index))
        if len(self.characters) == 1:
            character = self.characters[0]
            if character.laps:
                return (f"Baked a seamless loop of {character.laps} lap{'s' if character.laps > 1 else ''} "
                        f"({self.motions[0].frames - 1} frames) on '{self.wolf_name}'.")
            return f"Baked {self.motions[0].frames} frames ({character.duration:.1f} s) on '{self.wolf_name}'."
        return (f"Baked {len(self.characters)} wolves ({sum(m.frames for m in self.motions)} frames) "
                f"in one batched rollout.")


def grow_scene_range(scene, first: int, last: int) -> None:
    """Widen the scene's frame range to cover frames first..last; it never shrinks (the
    animator's shot range and other characters' bakes stay in it)."""
    scene.frame_start = min(scene.frame_start, first)
    scene.frame_end = max(scene.frame_end, last)
