"""Benchmark: Bake All on a pack of wolves against baking each wolf on its own, in the same run,
inside Blender.

    python tests/addon/bench_pack.py [--wolves 8] [--seconds 30] [--fps 30] [--repeats 2]

Each repeat bakes the pack as mann.bake_all does (in groups on one thread per core:
core.rollout.pack_groups), in one batched rollout on one thread (one network call per frame for
the pack), and wolf by wolf (what mann.bake runs for each), alternating; the medians and their
ratios are printed. The model is the bundled one.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

if "bpy" not in sys.modules and not os.environ.get("BLENDER_USER_RESOURCES"):
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="mann-blender-user-")
HERE = Path(__file__).resolve().parent
for path in (HERE.parents[1], HERE):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import bpy  # noqa: E402

from addon_helpers import enable_addon, factory_reset  # noqa: E402
from bench_rig import give_path  # noqa: E402
from blender_addon.bake import BakeJob  # noqa: E402
from blender_addon.core.model_files import BUNDLED_MODEL  # noqa: E402
from blender_addon.core.rollout import available_workers, pack_groups  # noqa: E402
from blender_addon.preferences import EngineSettings, engine_for, preferences  # noqa: E402


def _arguments():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--wolves", type=int, default=8, help="wolves in the pack (default 8)")
    parser.add_argument("--seconds", type=float, default=30.0, help="path duration (default 30)")
    parser.add_argument("--fps", type=int, default=30, help="scene frame rate (default 30)")
    parser.add_argument("--repeats", type=int, default=2, help="bakes of each kind (default 2)")
    parser.add_argument("--threads", type=int, default=None,
                        help="the preference's inference threads (default: as the preference has it)")
    return parser.parse_args(sys.argv[1:])


def _bake(wolves, workers: int | None = None) -> float:
    start = time.perf_counter()
    job = BakeJob(bpy.context, wolves, workers=workers)
    job.run()
    job.finish(bpy.context.view_layer)
    return time.perf_counter() - start


def main() -> int:
    args = _arguments()
    factory_reset()
    enable_addon()
    preferences(bpy.context).model_path = str(BUNDLED_MODEL)
    if args.threads:
        preferences(bpy.context).threads = args.threads
    bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = args.fps, 1.0
    engine_for(EngineSettings.from_context(bpy.context))  # load the model outside the timings
    wolves = []
    for k in range(args.wolves):
        bpy.context.scene.cursor.location = (3.0 * k, 0.0, 0.0)
        assert bpy.ops.mann.add_wolf() == {"FINISHED"}
        wolves.append(bpy.context.active_object)
        give_path(wolves[-1], args.seconds * (1.0 - 0.02 * k), 3.0 * k)  # paths of differing lengths

    threads = len(pack_groups(args.wolves, available_workers(preferences(bpy.context).threads)))
    pack, one_thread, single = [], [], []
    for _ in range(args.repeats):
        pack.append(_bake(wolves))
        one_thread.append(_bake(wolves, workers=1))
        single.append(sum(_bake(wolf) for wolf in wolves))
    times = {name: statistics.median(t) for name, t in (("pack", pack), ("one", one_thread), ("single", single))}
    print(f"{args.wolves} wolves, paths of up to {args.seconds:g} s at {args.fps} fps, median of {args.repeats}:")
    for label, name, runs in ((f"Bake All ({threads} thread(s), what it runs)", "pack", pack),
                              ("Bake All in one batched rollout", "one", one_thread),
                              (f"{args.wolves} single bakes", "single", single)):
        print(f"  {label:42s}{times[name]:6.2f} s  ({', '.join(f'{v:.2f}' for v in runs)})")
    print(f"  speed-up over single bakes: {times['single'] / times['pack']:.2f}x "
          f"(one batched rollout: {times['single'] / times['one']:.2f}x)")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # the bpy module: skip its atexit teardown
