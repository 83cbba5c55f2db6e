"""Benchmark: bake a one-minute path at 60 fps with the thesis-size network, inside Blender.

    python tests/addon/bench_bake.py [--seconds 60] [--fps 60] [--insert-frames N] [--json OUT]
    python tests/run_in_blender.py --bench [same options]
    blender -b --factory-startup --python tests/run_in_blender.py -- --bench [same options]

Prints the whole bake (the mann.bake operator: features, inference, post-processing, keys) split
into the rollout and the keyframe writing, and the time to write the same keys through
`keyframe_insert`, as a ratio. keyframe_insert grows quadratically with the keys per curve, so with
--insert-frames smaller than the bake it times that many frames and the half of them, fits
a*n + b*n^2 per frame count and extrapolates to the whole bake (and says so).

The model is the default thesis-size STAND-IN (8 experts, 512 hidden, random weights) from
`blender_addon.core.model_files.stand_in_model_path()`: the speed is the same as a trained model's.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

if "bpy" not in sys.modules and not os.environ.get("BLENDER_USER_RESOURCES"):
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="mann-blender-user-")
REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from blender_addon.core.engine import WEIGHTS  # noqa: E402
from blender_addon.core.model_files import DEFAULT_WEIGHTS  # noqa: E402
from blender_addon.preferences import EngineSettings, engine_for  # noqa: E402

ADDON = "blender_addon"


def _arguments():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="path duration (default 60)")
    parser.add_argument("--fps", type=int, default=60, help="scene frame rate (default 60)")
    parser.add_argument("--insert-frames", type=int, default=0,
                        help="frames to key through keyframe_insert (default: all of the bake)")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime threads (default 1, as the add-on)")
    parser.add_argument("--weights", choices=WEIGHTS, default=DEFAULT_WEIGHTS,
                        help=f"the network's expert weights (default {DEFAULT_WEIGHTS}, as the add-on)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    return parser.parse_args(sys.argv[1:])


def _scene(seconds: float, fps: int):
    import addon_utils
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable(ADDON, default_set=True, handle_error=_raise)
    from blender_addon.core.model_files import stand_in_model_path
    from blender_addon.preferences import preferences
    model = stand_in_model_path()  # thesis size: 8 experts, 512 hidden
    preferences(bpy.context).model_path = str(model)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    bpy.ops.mann.add_wolf()
    wolf = bpy.context.active_object
    # A winding path: one point every 2 s, about 1.2 m apart.
    interval = 2.0
    count = int(math.ceil(seconds / interval)) + 1
    for i in range(count):
        bpy.ops.mann.add_control_point(location=(0.6 * math.sin(0.7 * i), -1.2 * i, 0.0))
    wolf.mann.time_interval = seconds / (count - 1)
    return wolf, model


def _raise(exc):
    raise exc


def _remove_action(wolf) -> None:
    bpy.context.view_layer.update()
    animation = wolf.animation_data
    if animation and animation.action:
        action = animation.action
        animation.action = None
        if action.users == 0:
            bpy.data.actions.remove(action)


def _keyframe_insert(wolf, target, keys, contacts, frames: int) -> float:
    """Key the first `frames` frames of the same channels one keyframe_insert at a time."""
    from blender_addon.core import skeleton
    _remove_action(wolf)
    bones = [wolf.pose.bones[b.name] for b in target.bones]
    located = [k for k, b in enumerate(target.bones) if b.keys_location]
    props = [f"mann_contact_{site}" for site in skeleton.CONTACT_SITES]
    for prop in props:
        wolf[prop] = 0.0
    start = time.perf_counter()
    for f in range(frames):
        frame = 1 + f
        for k, bone in enumerate(bones):
            bone.rotation_quaternion = keys.rotations[f, k]
            bone.keyframe_insert("rotation_quaternion", frame=frame)
        for k in located:
            bones[k].location = keys.locations[f, k]
            bones[k].keyframe_insert("location", frame=frame)
        for k, prop in enumerate(props):
            wolf[prop] = float(contacts[f, k])
            wolf.keyframe_insert(f'["{prop}"]', frame=frame)
    return time.perf_counter() - start


def main() -> int:
    args = _arguments()
    from blender_addon import action_writer, bake
    from blender_addon.preferences import preferences

    wolf, model = _scene(args.seconds, args.fps)
    preferences(bpy.context).threads = args.threads
    preferences(bpy.context).weights = args.weights.upper()
    engine_for(EngineSettings.from_context(bpy.context))  # load the model outside the timings (cached per model file)

    # 1. The operator, end to end: what the user waits for.
    start = time.perf_counter()
    assert bpy.ops.mann.bake() == {"FINISHED"}
    operator_seconds = time.perf_counter() - start

    # 2. The same bake in its parts (the job the operator runs).
    _remove_action(wolf)
    start = time.perf_counter()
    job = bake.BakeJob(bpy.context, wolf)
    job.run()
    rollout_seconds = time.perf_counter() - start
    start = time.perf_counter()
    job.finish(bpy.context.view_layer)
    write_seconds = time.perf_counter() - start
    start = time.perf_counter()
    keys = action_writer.bone_keys(job.characters[0].target, job.characters[0].wolf_matrix, job.world_motion())  # the conversion part of the writing
    convert_seconds = time.perf_counter() - start
    frames = job.motions[0].frames
    network_frames = int(round(job.characters[0].duration * 60)) + 1
    from bpy_extras.anim_utils import action_get_channelbag_for_slot
    curves = len(action_get_channelbag_for_slot(wolf.animation_data.action, wolf.animation_data.action_slot).fcurves)

    # 3. The same keys through keyframe_insert.
    insert_frames = min(args.insert_frames or frames, frames)
    contacts = job.motions[0].contacts
    if insert_frames >= frames:
        insert_seconds = _keyframe_insert(wolf, job.characters[0].target, keys, contacts, frames)
        insert_note = "measured on every frame"
    else:
        half = max(insert_frames // 2, 1)
        t_half = _keyframe_insert(wolf, job.characters[0].target, keys, contacts, half)
        t_full = _keyframe_insert(wolf, job.characters[0].target, keys, contacts, insert_frames)
        # t(n) = a n + b n^2 through both measurements, evaluated at the whole bake.
        n1, n2 = half, insert_frames
        b = (t_full / n2 - t_half / n1) / (n2 - n1)
        a = t_half / n1 - b * n1
        insert_seconds = max(a * frames + b * frames ** 2, t_full * frames / n2)
        insert_note = (f"EXTRAPOLATED from {n1} and {n2} of the {frames} frames "
                       f"({t_half:.2f} s and {t_full:.2f} s), fitting a*n + b*n^2")
    key_write_seconds = write_seconds - convert_seconds

    figures = {
        "blender": bpy.app.version_string, "model": os.path.basename(str(model)),
        "engine": engine_for(EngineSettings.from_context(bpy.context))[0].backend, "threads": args.threads, "weights": args.weights,
        "path_seconds": job.characters[0].duration, "scene_fps": args.fps, "frames": frames, "network_frames": network_frames,
        "fcurves": curves, "keys": curves * frames,
        "operator_seconds": operator_seconds, "rollout_seconds": rollout_seconds,
        "write_seconds": write_seconds, "pose_conversion_seconds": convert_seconds,
        "fast_key_seconds": key_write_seconds,
        "network_frames_per_second": network_frames / operator_seconds,
        "keyframe_insert_seconds": insert_seconds, "keyframe_insert_note": insert_note,
        "keyframe_insert_over_fast_keys": insert_seconds / key_write_seconds,
    }
    print(f"Blender {figures['blender']}, model {figures['model']} ({figures['engine']}, {args.weights} weights, {args.threads} thread(s))")
    print(f"path: {job.characters[0].duration:.1f} s at {args.fps} fps = {frames} frames, {network_frames} network frames, "
          f"{figures['keys']} keys on {curves} F-curves")
    print(f"mann.bake operator, total:    {operator_seconds:7.3f} s  "
          f"({figures['network_frames_per_second']:.0f} network frames/s)")
    print(f"  rollout (features+network): {rollout_seconds:7.3f} s")
    print(f"  keyframe writing:           {write_seconds:7.3f} s  (pose conversion {convert_seconds:.3f} s, "
          f"keys {key_write_seconds:.3f} s)")
    print(f"same keys via keyframe_insert: {insert_seconds:7.3f} s  ({insert_note})")
    print(f"keyframe_insert / fast keys:   {figures['keyframe_insert_over_fast_keys']:7.0f}x  "
          f"(whole bake through keyframe_insert would take {rollout_seconds + convert_seconds + insert_seconds:.1f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
