"""`python -m trainer labels|prepare|train|export|evaluate|quality|reproduce ...`.

Bad input ends with one sentence on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# The quality suite runs the engine the way the core command line does, with one BLAS thread
# (blender_addon/core/__main__.py says why); training keeps numpy's default. Set before numpy loads.
if sys.argv[1:2] == ["quality"]:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from blender_addon.core.engine import BACKENDS, WEIGHTS, load_engine  # noqa: E402
from blender_addon.core.errors import run_command  # noqa: E402
from blender_addon.core.features import FPS  # noqa: E402
from blender_addon.core.model_files import DEFAULT_WEIGHTS  # noqa: E402
from blender_addon.core.timeline import TIME_INTERVAL_MIN  # noqa: E402
from .clip import ROOT_SMOOTHING  # noqa: E402
from .config import ROLLOUT_FEEDBACK  # noqa: E402
from .dataset import FUTURE_DIRECTIONS, FeatureOptions  # noqa: E402
from .quality import LOOP_PATH_EVERY, loop_footfalls  # noqa: E402

MAX_ROOT_SMOOTHING = 60.0  # frames: a second's sigma already smooths a turn away
LOOP_EVERY_MIN = round(TIME_INTERVAL_MIN * FPS)  # frames: the shortest time between a timeline's points
MAX_LOOP_EVERY = 600        # frames: ten seconds between points no longer follows a clip's path

TRAINED_ON = ("the MANN dog motion-capture data (Zhang, Starke, Komura, Saito, SIGGRAPH 2018; University of "
              "Edinburgh): real clips with automatic style labels, IK-synthesised sneak/eat/hydrate, mirrored")
LICENSE = ("Research and education use only: the training data is published by the University of Edinburgh "
           "for research and education and is not licensed for redistribution or commercial use.")
DEFAULT_MOCAP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mann_dog_mocap"


def default_bvh_dir() -> str:
    return os.environ.get("MANN_MOCAP_DIR", str(DEFAULT_MOCAP))


def _threads(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {text}")
    return value


def _root_smoothing(text: str) -> float:
    value = float(text)
    if not 0 <= value <= MAX_ROOT_SMOOTHING:
        raise argparse.ArgumentTypeError(f"must be between 0 and {MAX_ROOT_SMOOTHING:g} frames, not {text}")
    return value


def _loop_every(text: str) -> int:
    value = int(text)
    if not (value == 0 or LOOP_EVERY_MIN <= value <= MAX_LOOP_EVERY):
        raise argparse.ArgumentTypeError(f"must be 0 (none) or between {LOOP_EVERY_MIN} and {MAX_LOOP_EVERY} frames, "
                                         f"not {text}")
    return value


def _feature_arguments(parser: argparse.ArgumentParser, note: str = "") -> None:
    """The dataset's feature options (dataset.FeatureOptions), for prepare and evaluate."""
    parser.add_argument("--root-smoothing", type=_root_smoothing, default=ROOT_SMOOTHING, metavar="FRAMES",
                        help="smooth the root (the hips on the ground) over this many frames (Gaussian sigma; "
                             f"default {ROOT_SMOOTHING:g}, which keeps the hips' sway with the gait; more keeps the bends){note}")
    parser.add_argument("--future-smoothing", type=_root_smoothing, default=0.0, metavar="FRAMES",
                        help="take the trajectory's future samples from the root smoothed over this many frames, "
                             "keeping its bends, as an authored path's future has bends but no gait sway "
                             f"(default 0: the root's own){note}")
    parser.add_argument("--future-directions", choices=FUTURE_DIRECTIONS, default="facing",
                        help="the future samples' directions: the root's facing (default) or its direction of "
                             f"travel, as an authored path's tangent{note}")


def _feature_options(args) -> FeatureOptions:
    return FeatureOptions(root_smoothing=args.root_smoothing, future_smoothing=args.future_smoothing,
                          future_directions=args.future_directions)


# train and reproduce pass the options they do not know to TrainConfig (config.parse_overrides).
SETTINGS_EPILOG = ("Any training setting (TrainConfig in trainer/config.py) may be given as --name value, with dashes "
                   "or underscores, e.g. --epochs 150 --slide-loss 0.1; it wins over --config and --preset.")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m trainer", description="Train the MANN wolf from dog mocap.")
    sub = p.add_subparsers(dest="command", required=True)

    lab = sub.add_parser("labels", help="label every clip, write editable label files, print the style breakdown")
    lab.add_argument("bvh", nargs="?", default=None, help="folder of BVH clips (default: $MANN_MOCAP_DIR)")
    lab.add_argument("--labels", default="data/labels", help="folder of per-clip label files (default data/labels)")
    lab.add_argument("--png", help="also draw a style timeline PNG per clip into this folder")

    prep = sub.add_parser("prepare", help="build the training dataset (X 516, Y 367) from BVH clips")
    prep.add_argument("--bvh", default=None, help="folder of BVH clips (default: $MANN_MOCAP_DIR)")
    prep.add_argument("--out", required=True, help="dataset .npz to write")
    prep.add_argument("--labels", default="data/labels", help="folder of per-clip label files (default data/labels)")
    prep.add_argument("--no-mirror", action="store_true", help="do not add mirrored copies")
    prep.add_argument("--no-ik-styles", action="store_true", help="do not synthesise sneak/eat/hydrate")
    prep.add_argument("--workers", type=int, default=None, help="processes (default: one per CPU)")
    prep.add_argument("--seed", type=int, default=0)
    _feature_arguments(prep)

    tr = sub.add_parser("train", help="train (or resume training) a MANN on a dataset", epilog=SETTINGS_EPILOG)
    tr.add_argument("dataset")
    tr.add_argument("--out", help="run folder (checkpoints, metrics.csv, loss.png)")
    tr.add_argument("--config", help="JSON/TOML file of TrainConfig overrides")
    tr.add_argument("--preset", help="a named preset of trainer/config.py")
    tr.add_argument("--no-resume", action="store_true", help="start afresh even if the run folder has a checkpoint")

    ex = sub.add_parser("export", help="export a checkpoint to the add-on's .onnx (checked against onnxruntime)")
    ex.add_argument("checkpoint")
    ex.add_argument("--out", required=True)
    ex.add_argument("--dataset", help="check parity on rows of this dataset (default: random inputs)")
    ex.add_argument("--trained-on", default=TRAINED_ON)
    ex.add_argument("--license", default=LICENSE)

    ev = sub.add_parser("evaluate", help="one-step error of a model on BVH clips next to a no-learning baseline")
    ev.add_argument("--model", required=True)
    ev.add_argument("--bvh", required=True, help="folder of BVH clips to score")
    ev.add_argument("--json", required=True, help="where to write the scores")
    ev.add_argument("--labels", default="data/labels", help="folder of per-clip label files")
    ev.add_argument("--synthetic", action="store_true",
                    help="also score the IK styles (sneak, eat, hydrate) and mirror images, as in training")
    _feature_arguments(ev, " (evaluate: as the model's dataset was prepared)")
    ev.add_argument("--rollout-steps", type=int, default=0, metavar="N",
                    help="also count the paws the model plants in rollouts of N frames from the clips' own "
                         "inputs, against the clips' (e.g. 120; default: none)")
    ev.add_argument("--rollout-feedback", choices=ROLLOUT_FEEDBACK, default="pose_step",
                    help="the pose those rollouts feed back: as the run-time pose step moves the bones "
                         "(pose_step, the default) or the model's prediction as it is")
    ev.add_argument("--loop-every", type=_loop_every, default=0, metavar="FRAMES",
                    help="also count the paws the model plants in the run-time loop along each clip's own path "
                         "(a control point every FRAMES frames, the clip's styles), against the clips', and how "
                         f"far the loop's inputs lie from the clips' (e.g. {LOOP_PATH_EVERY}; default: none)")

    qual = sub.add_parser("quality", help="run the motion-quality suite against DESIGN.md's targets and write a "
                                          "report with plots (needs matplotlib)")
    qual.add_argument("--out", default="out/report", help="report folder (default out/report)")
    qual.add_argument("--quick", action="store_true",
                      help="a 2 x 2 control x correction grid and no 10-minute stability run")
    qual.add_argument("--strict", action="store_true", help="exit with status 1 when a check fails")
    qual.add_argument("--model", help="model .onnx (default: the bundled model)")
    qual.add_argument("--threads", type=_threads, default=1, help="inference threads (default 1)")
    qual.add_argument("--engine", choices=BACKENDS, default="auto",
                      help="inference engine (default: onnxruntime when installed, else numpy)")
    qual.add_argument("--weights", choices=WEIGHTS, default=DEFAULT_WEIGHTS,
                      help=f"expert weights as 8-bit codes (int8) or as the file stores them (default {DEFAULT_WEIGHTS})")

    rep = sub.add_parser("reproduce", help="prepare, train, export and evaluate the shipped model in one go",
                         epilog=SETTINGS_EPILOG)
    rep.add_argument("--bvh", default=None, help="folder of BVH clips (default: $MANN_MOCAP_DIR)")
    rep.add_argument("--work", default="data/run", help="working folder (dataset, checkpoints, reports)")
    rep.add_argument("--out", default="blender_addon/models/mann_wolf.onnx")
    rep.add_argument("--config", help="JSON/TOML file of TrainConfig overrides")
    rep.add_argument("--preset", default="wolf",
                     help="training preset (default wolf, the shipped model's)")
    return p


def _labels(args, extra) -> None:
    from .labels import labels_command
    print(labels_command(args.bvh or default_bvh_dir(), args.labels, args.png))


def _prepare(args, extra) -> None:
    from .bvh import list_bvh
    from .dataset import build_dataset
    start = time.perf_counter()
    data = build_dataset(list_bvh(args.bvh or default_bvh_dir()), labels_dir=args.labels, mirror=not args.no_mirror,
                         ik_styles=not args.no_ik_styles, seed=args.seed, workers=args.workers,
                         options=_feature_options(args))
    data.save(args.out)
    sources = {str(n): int((data.source == i).sum()) for i, n in enumerate(data.source_names)}
    print(f"Wrote {args.out}: {len(data.X)} samples from {len(data.group_names)} clips in "
          f"{time.perf_counter() - start:.1f} s; rows by source: {sources}")


def _train(args, extra) -> None:
    from .train import train_command
    result = train_command(args.dataset, args.out, args.config, extra, args.preset, resume=not args.no_resume)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, one summary
        print(json.dumps(result, indent=2))


def _export(args, extra) -> None:
    from .export import export_command
    print(json.dumps(export_command(args.checkpoint, args.out, args.trained_on, args.license, dataset=args.dataset),
                     indent=2))


def _evaluate(args, extra) -> None:
    from .bvh import list_bvh
    from .dataset import build_dataset, load_clip
    from .evaluate import evaluate, rollout_footfalls
    data = build_dataset(list_bvh(args.bvh), labels_dir=args.labels, mirror=args.synthetic,
                         ik_styles=args.synthetic, progress=False, options=_feature_options(args))
    scores = evaluate(args.model, data.X, data.Y, data.styles)
    if args.rollout_steps or args.loop_every:
        engine = load_engine(args.model)
    if args.rollout_steps:
        scores["rollout_footfalls"] = rollout_footfalls(engine.run, data.X, data.Y, data.continues(),
                                                        args.rollout_steps, feedback=args.rollout_feedback)
    if args.loop_every:
        clips = [load_clip(p, args.labels) for p in list_bvh(args.bvh)]
        mocap = data.source == list(data.source_names).index("mocap")
        rows = [data.X[mocap & (data.group == g)] for g in range(len(clips))]
        scores["loop_footfalls"] = loop_footfalls(engine, clips, rows, every=args.loop_every)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(scores, indent=2))
    o = scores["overall"]
    print(f"{o['frames']} frames: model nMSE {o['model_nmse']:.4f}, baseline {o['baseline_nmse']:.4f} -> {args.json}")
    if args.rollout_steps:
        feet = scores["rollout_footfalls"]
        _print_footfalls(f"rollouts of {feet['steps']} frames ({feet['feedback']} fed back)", feet)
    if args.loop_every:
        feet = scores["loop_footfalls"]
        _print_footfalls(f"the loop along the clips' paths (a point every {feet['every']} frames)", feet)
        print(f"the loop's root from the clips': {feet['root_gap_m']:.2f} m, facing {feet['facing_gap_deg']:.0f} deg "
              "(means where the clips move); by their speed: " + ", ".join(
                  f"{_speed_bin(lo, hi)} m/s {gap:.2f} m, {turn:.0f} deg"
                  for lo, hi, gap, turn in zip(feet["speed_bins"], feet["speed_bins"][1:] + [None],
                                               feet["root_gap_by_speed_m"], feet["facing_gap_by_speed_deg"])
                  if gap is not None))
        if "input_gap" in feet:
            print("the loop's inputs from the clips' at walk and trot speeds (RMS in stds): " +
                  ", ".join(f"{name} {gap:.2f}" for name, gap in feet["input_gap"].items()))


def _speed_bin(lo: float, hi: float | None) -> str:
    return f"{lo:g}-{hi:g}" if hi else f"{lo:g}+"


def _print_footfalls(where: str, feet: dict) -> None:
    for lo, hi, frames, ratio in zip(feet["speed_bins"], feet["speed_bins"][1:] + [None], feet["frames"],
                                     feet["ratio"]):
        shown = " / ".join("-" if r is None else f"{r:.2f}" for r in ratio)
        print(f"{where}, root {_speed_bin(lo, hi)} m/s ({frames} frames): the model plants each paw "
              f"{shown} times as often as the clips")


def _quality(args, extra) -> None:
    from blender_addon.core.model_files import open_model
    from .quality import MATPLOTLIB_MISSING, QualityError, run_suite, write_report
    try:
        import matplotlib  # noqa: F401  (checked first: the report needs it, the suite takes a while)
    except ImportError:
        raise QualityError(MATPLOTLIB_MISSING) from None
    engine, notice = open_model(args.model, threads=args.threads, backend=args.engine, weights=args.weights)
    if notice:
        print(f"note: {notice}")
    results = run_suite(engine, quick=args.quick, progress=lambda text: print(text, flush=True))
    index = write_report(results, args.out)
    for check in results.checks:
        print(f"{'PASS' if check.passed else 'FAIL'}  {check.id}: {check.measured:.4g} {check.unit} "
              f"({'<=' if check.upper else '>='} {check.threshold:.4g})")
    failed = sum(not c.passed for c in results.checks)
    print(f"{len(results.checks) - failed} of {len(results.checks)} checks pass; report: {index}")
    if args.strict and failed:
        raise SystemExit(1)


def _reproduce(args, extra) -> None:
    from .bvh import list_bvh
    from .dataset import build_dataset
    from .export import export_command
    from .train import train_command
    work = Path(args.work)
    dataset = work / "dataset.npz"
    if not dataset.exists():
        build_dataset(list_bvh(args.bvh or default_bvh_dir()), labels_dir=work / "labels").save(dataset)
    result = train_command(dataset, work / "train", args.config, extra, args.preset, resume=True)
    print(json.dumps(export_command(result["best"], args.out, TRAINED_ON, LICENSE, dataset=dataset), indent=2))


def main(argv=None) -> int:
    args, extra = _parser().parse_known_args(argv)
    if extra and args.command not in ("train", "reproduce"):
        _parser().error(f"unrecognised arguments: {' '.join(extra)}")
    return run_command({"labels": _labels, "prepare": _prepare, "train": _train, "export": _export,
                        "evaluate": _evaluate, "quality": _quality, "reproduce": _reproduce}[args.command], args, extra)


if __name__ == "__main__":
    sys.exit(main())
