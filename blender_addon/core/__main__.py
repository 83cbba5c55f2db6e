"""Command line: `python -m blender_addon.core synthesize|bench ...` (the motion-quality suite is
the trainer's: `python -m trainer quality`).

Bad input ends with one sentence on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time

# One BLAS thread: on small machines numpy's threaded BLAS makes the numpy engine's
# small matrix products several times slower (must be set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from .engine import onnxruntime_available  # noqa: E402
from .errors import run_command  # noqa: E402
from .mann_model import mann_onnx_bytes, read_mann_weights  # noqa: E402


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1, not {text}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def _threads(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {text}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m blender_addon.core",
                                     description="MANN quadruped animation engine (no Blender needed).")
    sub = parser.add_subparsers(dest="command", required=True)

    from .engine import WEIGHTS
    from .model_files import DEFAULT_WEIGHTS

    def model_options(p):
        p.add_argument("--model", help="model .onnx (default: the bundled model)")
        p.add_argument("--threads", type=_threads, default=1, help="inference threads (default 1)")
        p.add_argument("--engine", choices=("auto", "onnxruntime", "numpy"), default="auto",
                       help="inference engine (default: onnxruntime when installed, else numpy)")
        p.add_argument("--weights", choices=WEIGHTS, default=DEFAULT_WEIGHTS,
                       help=f"expert weights as 8-bit codes (int8) or as the file stores them (default {DEFAULT_WEIGHTS})")

    syn = sub.add_parser("synthesize", help="roll the network out along a path.json and write poses.npz")
    syn.add_argument("path", help="path.json (version 1, Blender coordinates)")
    syn.add_argument("--out", required=True, help="output poses .npz")
    syn.add_argument("--fps", type=_positive, default=60.0, help="frame rate of the written poses (default 60)")
    syn.add_argument("--control", type=_fraction, default=0.6, help="path control tau in [0, 1] (default 0.6)")
    syn.add_argument("--correction", type=_fraction, default=0.6,
                     help="prediction correction rho in [0, 1] (default 0.6)")
    syn.add_argument("--no-post-process", action="store_true",
                     help="leave out the post-processing (paw locking) the bake applies by default")
    model_options(syn)

    bench = sub.add_parser("bench", help="measure network time per frame and rollout frames per second")
    bench.add_argument("--seconds", type=_positive, default=10.0, help="length of the benchmark path (default 10 s)")
    bench.add_argument("--wolves", type=_threads, default=8, help="characters in the batched run (default 8)")
    model_options(bench)

    return parser


def _synthesize(args) -> None:
    from .io import read_path, write_poses
    from .model_files import open_model
    from .rollout import synthesize

    timeline = read_path(args.path).timeline()
    engine, notice = open_model(args.model, threads=args.threads, backend=args.engine, weights=args.weights)
    if notice:
        print(f"note: {notice}")
    start = time.perf_counter()
    (motion,) = synthesize(engine, [timeline], fps=args.fps, control=args.control, correction=args.correction,
                           post_process=not args.no_post_process)
    elapsed = time.perf_counter() - start
    write_poses(args.out, motion)
    network_frames = int(np.ceil(timeline.duration * 60 - 1e-9)) + 1
    print(f"Wrote {args.out}: {motion.frames} frames at {args.fps:g} fps ({timeline.duration:.2f} s of motion), "
          f"model {os.path.basename(engine.path)} ({'STAND-IN, ' if engine.is_stand_in else ''}{engine.backend}, "
          f"{engine.weights_format} weights), "
          f"{network_frames / elapsed:.0f} network frames/s.")


def _bench_path(seconds: float, seed: int):
    """A random wandering walk, one control point per second."""
    from .timeline import Timeline
    rng = np.random.default_rng(seed)
    n = max(2, int(math.ceil(seconds)) + 1)
    heading = np.cumsum(rng.normal(scale=0.6, size=n))
    steps = np.stack([np.cos(heading), np.sin(heading), np.zeros(n)], -1) * rng.uniform(0.6, 2.0, size=(n, 1))
    positions = np.cumsum(steps, axis=0) - steps[0]
    styles = np.zeros((n, 9))
    styles[:, 1] = 1.0
    return Timeline(positions, styles, np.zeros(n))


def _path_frames(timelines) -> int:
    """The 60 Hz frames of the timelines' rollouts together, both ends included."""
    return sum(int(np.ceil(t.duration * 60 - 1e-9)) + 1 for t in timelines)


def _timed(fn) -> float:
    """Seconds one call takes."""
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _time_calls(fn, repeats: int) -> float:
    """Median seconds per call."""
    fn()  # warm up
    return float(np.median([_timed(fn) for _ in range(repeats)]))


def _bench(args) -> None:
    from .model_files import open_model
    from .postprocess import post_process_motion
    from .rollout import synthesize

    engine, notice = open_model(args.model, threads=args.threads, backend=args.engine, weights=args.weights)
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"numpy {np.__version__}")
    print(f"model: {os.path.basename(engine.path)}, {engine.experts} experts, hidden {engine.metadata.get('mann.hidden')}, "
          f"engine {engine.backend}, {engine.weights_format} weights, {args.threads} thread(s)")
    if notice:
        print(f"note: {notice} (speed does not depend on the weights)")
    rng = np.random.default_rng(0)
    other_format = "float32" if engine.weights_format == "int8" else "int8"
    other, _ = open_model(args.model, threads=args.threads, backend=args.engine, weights=other_format)
    network_ms, other_ms = {}, {}
    for batch in (1, args.wolves):
        x = rng.normal(size=(batch, 516)).astype(np.float32)
        ms = _time_calls(lambda: engine.run(x), 200) * 1e3
        network_ms[batch] = ms / batch
        other_ms[batch] = _time_calls(lambda: other.run(x), 200) * 1e3 / batch
        print(f"network, {batch} character(s) per call: {ms:.3f} ms per call, {ms / batch:.3f} ms per character-frame "
              f"(thesis: 2 ms per frame; {other_format} weights: {other_ms[batch]:.3f} ms, "
              f"{other_ms[batch] / network_ms[batch]:.2f}x this)")
    throughput = {}
    for wolves in (1, args.wolves):
        timelines = [_bench_path(args.seconds, seed) for seed in range(wolves)]
        frames = _path_frames(timelines)
        # At 60 fps, post-processing the rolled-out motions afterwards is exactly what
        # synthesize(post_process=True) does; timing the two parts apart tells their shares.
        start = time.perf_counter()
        motions = synthesize(engine, timelines, fps=60, post_process=False)
        rollout = time.perf_counter() - start
        start = time.perf_counter()
        for motion in motions:
            post_process_motion(motion)
        elapsed = rollout + time.perf_counter() - start
        throughput[wolves] = frames / elapsed
        print(f"rollout, {wolves} character(s), {args.seconds:g} s paths: {frames / elapsed:.0f} character-frames/s "
              f"({frames / elapsed / 60:.1f} s of animation per second: features, inference and post-processing; "
              f"post-processing is {(elapsed - rollout) / elapsed:.0%} of the time)")
    print(f"ratios in this run: network {THESIS_NETWORK_MS / network_ms[1]:.1f}x faster than the thesis's "
          f"{THESIS_NETWORK_MS:g} ms per frame; the engine's part of a bake at {throughput[1]:.0f} frames/s is "
          f"{throughput[1] / 60:.1f}x real time at 60 fps (DESIGN target: 1000 frames/s, "
          f"{throughput[1] / 1000:.2f}x of it); {args.wolves} wolves batched give {throughput[args.wolves] / throughput[1]:.1f}x "
          f"the character-frames/s of 1 wolf")
    _bench_engine(engine, args)
    print("keyframe writing (the fast key writer against keyframe_insert) is measured inside Blender: "
          "python tests/run_in_blender.py --bench")


THESIS_NETWORK_MS = 2.0


class _TimedEngine:
    """An engine that adds up the time of its calls."""

    def __init__(self, inner):
        self.inner, self.seconds = inner, 0.0

    def run(self, x):
        start = time.perf_counter()
        try:
            return self.inner.run(x)
        finally:
            self.seconds += time.perf_counter() - start


def _stage_costs(engine, timeline) -> dict[str, float]:
    """ms per frame of each stage of a one-wolf rollout, timed by wrapping the stages' functions."""
    from . import control_signal, rollout
    spent = {"network": 0.0, "control signal": 0.0}
    originals = []

    def wrap(owner, name, stage):
        original = getattr(owner, name)
        originals.append((owner, name, original))

        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return original(*a, **k)
            finally:
                spent[stage] += time.perf_counter() - t
        setattr(owner, name, timed)

    for name in ("blend_toward", "advance", "write_samples"):
        wrap(control_signal.TrajectoryBuffer, name, "control signal")
    wrap(control_signal.AuthoredSignal, "window_parts", "control signal")
    try:
        start = time.perf_counter()
        network = _TimedEngine(engine)
        steps = rollout._rollout(network, [timeline], 0.6, 0.6, 1 << 30)
        try:
            while True:
                next(steps)
        except StopIteration:
            pass
        total = time.perf_counter() - start
        spent["network"] = network.seconds
    finally:
        for owner, name, original in originals:
            setattr(owner, name, original)
    frames = int(np.ceil(timeline.duration * 60 - 1e-9))
    out = {k: v / frames * 1e3 for k, v in spent.items()}
    out["pose and loop (the input's bones, bone transforms, skeleton fit, records)"] = total / frames * 1e3 - sum(out.values())
    return out


ENGINE_RUNS = 3
# What `make bench` printed on this project's 2-core machine when "Live preview" was filed
# (2026-12-18; a shared machine, so compare ratios in one run, not with these), printed beside
# today's figures as the issue asks.
FILED = {"1 wolf": "1,027 wolf-frames/s", "pack": "1,921 wolf-frames/s (8 wolves)",
         "per frame": "network 0.25 ms, the numpy work around it 0.55 ms",
         "end": "15-16%", "middle": "61-68%"}
# The unit of a ratio the machine's load mostly cancels from: a call of the model file's own graph
# (float32, one wolf, one thread), the network as 2026-12-18's float32 engine ran it, a workload no
# change to the engine touches, timed just before and after each rollout. On 2026-12-12 and -18 it
# took 0.91 ms beside the 0.25 ms 4-bit call the issue quotes, so that day's frames (0.8 ms for one
# wolf, 4.16 ms for a pack of 8) and the targets' (0.4 and 1 ms) were, in such calls:
FILED_CALLS = {"1 wolf": (0.88, 0.44), "pack": (4.6, 1.1)}
PROBE_CALLS = 100


def _reference_call(path: str):
    """A function timing one call of the model file's graph (as `write_mann_onnx` writes it, float32,
    built from the file's weights: the median of PROBE_CALLS), or None without onnxruntime."""
    if not onnxruntime_available():
        return None
    import onnxruntime
    weights, metadata = read_mann_weights(path)
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = 1, 1
    session = onnxruntime.InferenceSession(mann_onnx_bytes(weights, metadata, in_memory=False), sess_options=options,
                                           providers=["CPUExecutionProvider"])
    x = weights.x_mean[None].astype(np.float32)
    return lambda: _time_calls(lambda: session.run(None, {"x": x}), PROBE_CALLS)


def _bench_engine(engine, args) -> None:
    """The engine alone (the rollout, without post-processing), per stage, and the live preview's
    refresh after an edit."""
    from .rollout import available_workers, pack_groups, synthesize, synthesize_cached
    from .timeline import Timeline
    threads = available_workers(args.threads)
    runs = [(1, 1), (args.wolves, 1)] + ([(args.wolves, threads)] if len(pack_groups(args.wolves, threads)) > 1 else [])
    reference_call = _reference_call(engine.path)
    for wolves, workers in runs:
        timelines = [_bench_path(args.seconds, seed) for seed in range(wolves)]
        frames = _path_frames(timelines)
        # The fastest of a few runs: on a shared machine it is the one least disturbed.
        fastest = None
        for _ in range(ENGINE_RUNS):
            before = reference_call() if reference_call else 0.0
            seconds = _timed(lambda: synthesize(engine, timelines, fps=60, post_process=False, workers=workers))
            if fastest is None or seconds < fastest[0]:
                fastest = seconds, (before + reference_call()) / 2 if reference_call else None
        seconds, unit = fastest
        groups = len(pack_groups(wolves, workers))
        which = "1 wolf" if wolves == 1 else "pack"
        calls = (f"; a frame of the {'wolf' if wolves == 1 else 'pack'} costs {seconds / frames * wolves / unit:.2f} "
                 f"calls of the file's float32 graph for one wolf (2026-12-18: {FILED_CALLS[which][0]}; the "
                 f"target: {FILED_CALLS[which][1]})" if unit else "")
        print(f"engine (rollout without post-processing), {wolves} wolf/wolves"
              f"{f' in {groups} groups on {groups} threads' if groups > 1 else ''}: {frames / seconds:.0f} wolf-frames/s, "
              f"fastest of {ENGINE_RUNS} runs (target: {2500 if wolves == 1 else 8000}; 2026-12-18: {FILED[which]})"
              + calls)
    costs = _stage_costs(engine, _bench_path(args.seconds, 0))
    print("per frame, one wolf: " + ", ".join(f"{name} {ms:.3f} ms" for name, ms in costs.items())
          + f" (2026-12-18: {FILED['per frame']})")
    positions = _bench_path(60, 0).positions
    styles = np.zeros((len(positions), 9))
    styles[:, 1] = 1.0
    start = time.perf_counter()
    _, cache, _ = synthesize_cached(engine, Timeline(positions, styles))
    first = time.perf_counter() - start
    for where, index in (("end", len(positions) - 1), ("middle", len(positions) // 2)):
        moved = positions.copy()
        moved[index] += [0.5, 0.3, 0.0]
        start = time.perf_counter()
        _, _, restart = synthesize_cached(engine, Timeline(moved, styles), cache=cache)
        refresh = time.perf_counter() - start
        print(f"live preview, one-minute path (first synthesis {first:.2f} s with post-processing): refresh after "
              f"moving the point at the {where} {refresh:.3f} s ({refresh / first:.0%}; 2026-12-18: {FILED[where]}), "
              f"resumed from 60 Hz frame {restart}")


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    return run_command({"synthesize": _synthesize, "bench": _bench}[args.command], args)


if __name__ == "__main__":
    sys.exit(main())
