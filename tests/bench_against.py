"""Benchmark: the engine of this checkout against the engine of an earlier revision, in one process,
alternating (the ratio a shared machine's load cancels from; the figures themselves move with it).

    python tests/bench_against.py [REV] [--rounds 8] [--seconds 10] [--wolves 8]

REV (default 911da0a: the code when the issue "Live preview" was filed, 2026-12-18) is taken out
of this repository's history with `git archive` into a temporary folder and imported beside the
checkout's own. Each round runs both engines' rollouts (the engine alone: `synthesize` at 60 fps
without post-processing, one thread, each revision's default weights and the bundled model) on the
benchmark paths of `make bench`, one wolf and a pack (this checkout's pack also in groups on one
thread per core, as Bake All runs it); the fastest round of each is printed, with their ratio.
"""
from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from blender_addon.core import __main__ as bench  # noqa: E402
from blender_addon.core.model_files import open_model  # noqa: E402
from blender_addon.core.rollout import available_workers, pack_groups, synthesize  # noqa: E402

FILED_REVISION = "911da0a"
BASELINE_PACKAGE = "baseline_addon"


def _baseline(revision: str, folder: Path):
    """(open_model, synthesize, Timeline) of `revision`'s add-on core, imported as BASELINE_PACKAGE."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision, "blender_addon"], capture_output=True)
    if archive.returncode:
        raise SystemExit(f"git cannot take out revision {revision!r}: {archive.stderr.decode().strip()}")
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive.stdout, check=True)
    (folder / "blender_addon").rename(folder / BASELINE_PACKAGE)
    sys.path.insert(0, str(folder))
    files = importlib.import_module(f"{BASELINE_PACKAGE}.core.model_files")
    rollout = importlib.import_module(f"{BASELINE_PACKAGE}.core.rollout")
    timeline = importlib.import_module(f"{BASELINE_PACKAGE}.core.timeline")
    return files.open_model, rollout.synthesize, timeline.Timeline


def _fastest(runs: dict, rounds: int) -> dict[str, float]:
    """The fastest of `rounds` seconds of each run, the runs alternating within a round."""
    best = {name: float("inf") for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            best[name] = min(best[name], bench._timed(run))
    return best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("revision", nargs="?", default=FILED_REVISION)
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--wolves", type=int, default=8)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mann-baseline-") as folder:
        old_open, old_synthesize, OldTimeline = _baseline(args.revision, Path(folder))
        engine, _ = open_model(threads=1)
        old_engine, _ = old_open(threads=1)
        print(f"this checkout: {engine!r}; {args.revision}: {old_engine!r}; fastest of {args.rounds} rounds, "
              f"{args.seconds:g} s paths")
        workers = available_workers(1)
        for wolves in (1, args.wolves):
            timelines = [bench._bench_path(args.seconds, seed) for seed in range(wolves)]
            old_timelines = [OldTimeline(t.positions, t.styles, np.zeros(len(t.positions))) for t in timelines]
            frames = bench._path_frames(timelines)
            runs = {args.revision: lambda: old_synthesize(old_engine, old_timelines, fps=60, post_process=False),
                    "this checkout": lambda: synthesize(engine, timelines, fps=60, post_process=False)}
            groups = len(pack_groups(wolves, workers))
            if groups > 1:
                runs[f"this checkout, {groups} groups on {groups} threads"] = lambda: synthesize(
                    engine, timelines, fps=60, post_process=False, workers=workers)
            best = _fastest(runs, args.rounds)
            print(f"{wolves} wolf/wolves: " + ", ".join(
                f"{name} {frames / seconds:.0f} wolf-frames/s ({best[args.revision] / seconds:.2f}x)"
                for name, seconds in best.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
