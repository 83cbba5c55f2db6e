"""The motion-quality suite: fixed authored paths, rolled out and measured against DESIGN.md "Quality".

`run_suite(engine)` rolls every case out once with the default settings (the network's frames
are the same with and without post-processing, so the rollout runs once and `postprocess` is
applied to it afterwards), measures it with `motion_metrics`, sweeps control tau x correction rho on
two paths (thesis Fig. 5.1) and, unless `quick`, rolls a 10-minute random path for stability.
`write_report(results, out)` writes `index.md`, `results.json` and PNG plots (matplotlib, a
train dependency, imported only there). `python -m trainer quality` does both.

Every DESIGN target becomes a `Check` with the measured figure, pass/fail and the margin; the
slow tests (tests/test_quality.py) assert them with the bundled model.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from blender_addon.core import axes, skeleton
from blender_addon.core.control_signal import DEFAULT_CONTROL, DEFAULT_CORRECTION, yaw_between
from blender_addon.core.errors import MannError, ModelError
from blender_addon.core.features import (BONE_WIDTH, FPS, INPUT, NUM_SAMPLES, NUM_STYLES, ROOT_SAMPLE, STYLE_INDEX,
                                         TRAJ_IN_WIDTH)
from blender_addon.core.postprocess import post_process_motion
from blender_addon.core.rollout import synthesize
from blender_addon.core.rotations import matrix_from_quat
from blender_addon.core.timeline import Timeline

from . import motion_metrics
from .clip import root_trajectory
from .config import MIN_STD
from .dataset import read_grounded

# DESIGN.md "Quality" targets.
PATH_DEVIATION_TARGET = 0.09   # m, mean on curved paths (the thesis's figure) ...
PATH_DEVIATION_AIM = 0.05      # ... aiming for this
TIMING_TARGET = 0.5            # s at every control point
MOCAP_SLIDING = 0.15           # m/s: the mocap's own level (DESIGN.md, shared/data/README.md): the target
GRID_VALUES = (0.2, 0.4, 0.6, 0.8)   # tau and rho (4 x 4, thesis Fig. 5.1), 0.6 the default
QUICK_GRID_VALUES = (0.4, 0.6)
GRID_CASES = ("s_curve", "circle")
STABILITY_SECONDS = 600.0
STABILITY_MAX_DEVIATION = 1.5  # m: farther from the path than this, the long rollout has lost it
QUICK_STABILITY_SECONDS = 0.0
SETTLE = TIMING_TARGET + 0.5  # s rolled out past each path's end, so a late arrival at its last point is seen
MOCAP_DIR_ENV = "MANN_MOCAP_DIR"
DEFAULT_MOCAP_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mann_dog_mocap"
MATPLOTLIB_MISSING = ("The quality command draws its plots with matplotlib, which is not installed: "
                      "pip install matplotlib (it comes with the project's [train] extra).")


class QualityError(MannError):
    """The quality suite cannot run as asked."""


# --- the suite ---------------------------------------------------------------------------------

@dataclass
class Case:
    """One authored path of the suite (Blender coordinates)."""
    name: str
    title: str
    timeline: Timeline
    curved: bool = False            # counts toward the path-deviation target
    style: str | None = None        # the style the case asks for (checked for fidelity)
    ground_height: object = None    # h(x, y) -> z of the terrain, None on flat ground

    @property
    def flat(self) -> bool:
        return self.ground_height is None


def _timeline(points, styles=None, holds=None, interval: float = 1.0, cyclic: bool = False) -> Timeline:
    """points (N, 2 or 3); styles: None or per point a dict of style weights; holds: per point seconds."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    weights = np.zeros((len(points), NUM_STYLES))
    for i, spec in enumerate(styles or [{}] * len(points)):
        for name, value in (spec or {"move": 1.0}).items():
            weights[i, STYLE_INDEX[name]] = value
    return Timeline(points, weights, holds, cyclic=cyclic, time_interval=interval)


def _arc_length(xy: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=-1).sum())


def figure_eight(size: float, speed: float, interval: float = 1.0) -> np.ndarray:
    """Control points of a Gerono lemniscate (x = size sin s, y = size sin s cos s), one lap from
    the crossing, spaced so the wolf travels about `speed` m/s."""
    s = np.linspace(0, 2 * np.pi, 2001)
    dense = np.column_stack([size * np.sin(s), -size * np.sin(s) * np.cos(s)])
    n = max(8, int(round(_arc_length(dense) / (speed * interval))))
    s = np.linspace(0, 2 * np.pi, n + 1)
    return np.column_stack([size * np.sin(s), -size * np.sin(s) * np.cos(s)])


def hill(x, y, height: float = 0.5, centre=(0.3, -4.0), sigma: float = 1.5):
    """A Gaussian hill (Blender z) at `centre`: the terrain of the "hill" case."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return height * np.exp(-((x - centre[0]) ** 2 + (y - centre[1]) ** 2) / (2 * sigma ** 2))


def _hold_path(style: str, hold: float, approach: float = 1.3) -> Timeline:
    """Walk two segments to a point, perform `style` there for `hold` s, walk on two segments."""
    pts = [(0, 0), (0, -approach), (0.3, -2 * approach), (0.3 + approach, -2 * approach - 0.4),
           (0.3 + 2 * approach, -2 * approach - 0.4)]
    styles = [None, None, {style: 1.0}, None, None]
    return _timeline(pts, styles, [0, 0, hold, 0, 0])


def suite() -> list[Case]:
    """The fixed evaluation paths."""
    cases = []
    k = np.arange(16)  # 1.25 laps of a 2.5 m circle, 12 points per lap (about 1.3 m/s)
    angle = 2 * np.pi * k / 12
    circle = np.column_stack([2.5 * np.sin(angle), 2.5 * np.cos(angle) - 2.5])
    cases.append(Case("circle", "Circle (r 2.5 m, ~1.3 m/s)", _timeline(circle), curved=True))
    x = np.arange(10) * 1.5
    cases.append(Case("s_curve", "S-curve (~1.8 m/s)", _timeline(np.column_stack([x, 1.5 * np.sin(x * np.pi / 4.5)])),
                      curved=True))
    square = [(0, 0), (0, -2), (0, -4), (2, -4), (4, -4), (4, -2), (4, 0), (2, 0), (0, 0)]
    cases.append(Case("corners", "90-degree corners (4 m square, 2 m/s)", _timeline(square), curved=True))
    cases.append(Case("figure_eight_walk", "Figure eight at walk (~1.2 m/s)",
                      _timeline(figure_eight(2.5, 1.2)), curved=True))
    cases.append(Case("figure_eight_canter", "Figure eight at canter (~4 m/s)",
                      _timeline(figure_eight(6.0, 4.0, 0.5), interval=0.5), curved=True))
    cases.append(Case("stop_and_sit", "Stop and sit (3 s)", _hold_path("sit", 3.0), style="sit"))
    cases.append(Case("lie_and_get_up", "Lie down and get up (4 s)", _hold_path("lie", 4.0), style="lie"))
    cases.append(Case("stand_up", "Stand up on the hind legs (2.5 s)", _hold_path("stand", 2.5), style="stand"))
    cases.append(Case("eat", "Eat (3 s)", _hold_path("eat", 3.0), style="eat"))
    cases.append(Case("hydrate", "Hydrate: raised hind leg (3 s)", _hold_path("hydrate", 3.0), style="hydrate"))
    jump = [(0, 0), (0, -2.5), (0, -5.0), (0, -7.5), (0, -10.0)]
    cases.append(Case("jump", "Jump at a trot (2.5 m/s)",
                      _timeline(jump, [None, None, {"jump": 1.0}, None, None]), style="jump"))
    sneak = [(0, 0), (0, -1.3), (0, -2.6), (0.2, -3.4), (0.4, -4.2), (0.6, -5.0), (0.6, -6.3), (0.6, -7.6)]
    cases.append(Case("sneak", "Sneak (0.8 m/s between walks)",
                      _timeline(sneak, [None, None, {"sneak": 1.0}, {"sneak": 1.0}, {"sneak": 1.0}, {"sneak": 1.0},
                                        None, None]), style="sneak"))
    y = -np.arange(8) * 1.2
    hill_points = np.column_stack([np.zeros(8), y, hill(np.zeros(8), y)])
    cases.append(Case("hill", "Over a 0.5 m Gaussian hill (~1.2 m/s)", _timeline(hill_points), ground_height=hill))
    return cases


def random_path(seconds: float, seed: int = 11) -> Timeline:
    """A wandering path of about `seconds` s with random styles and holds (the stability case)."""
    n = max(3, int(seconds / 2.0))
    timeline = _random_path(n, seed)
    n = max(3, int(np.ceil(n * seconds / timeline.duration)))
    while (timeline := _random_path(n, seed)).duration < seconds:
        n += 2
    return timeline


def _random_path(n: int, seed: int) -> Timeline:
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(scale=0.6, size=n))
    steps = np.stack([np.cos(heading), np.sin(heading)], -1) * rng.uniform(0.5, 2.5, size=(n, 1))
    points = np.cumsum(steps, axis=0) - steps[0]
    kinds = rng.choice(["move"] * 6 + ["idle", "sit", "lie", "stand", "eat", "hydrate", "sneak", "jump"], size=n)
    styles = [{str(s): 1.0} for s in kinds]
    holds = np.where(np.isin(kinds, ["idle", "sit", "lie", "stand", "eat", "hydrate"]), rng.uniform(1, 4, n), 0.0)
    return _timeline(points, styles, holds)


# --- checks and results ------------------------------------------------------------------------

@dataclass
class Check:
    """One DESIGN target on one case (or the whole suite)."""
    id: str
    target: str         # the target in words
    measured: float
    threshold: float
    unit: str
    upper: bool         # True: measured must be <= threshold; False: >=
    detail: str = ""

    @property
    def passed(self) -> bool:
        return bool(self.measured <= self.threshold if self.upper else self.measured >= self.threshold)

    @property
    def margin(self) -> float:
        """How far inside the target (positive) or outside it (negative)."""
        return float(self.threshold - self.measured if self.upper else self.measured - self.threshold)


@dataclass
class CaseResult:
    case: Case
    raw: object                     # Motion without post-processing
    processed: object               # Motion with post-processing (the default)
    deviation: motion_metrics.PathDeviation
    timing: list
    sliding_raw: motion_metrics.FootSliding
    sliding: motion_metrics.FootSliding
    turning: np.ndarray             # (F,) the root's turning speed, deg/s
    styles: list
    jitter_raw: float
    jitter: float
    bone_error: float
    penetration_raw: float          # m: mean depth of paws below the ground, over frames and paws
    penetration: float
    planted_raw: motion_metrics.PlantedShare  # the paws' planted share by speed, the network alone
    planted: motion_metrics.PlantedShare      # ... and with post-processing
    jitter_frames: np.ndarray       # (B,) frames by motion_metrics.JITTER_SPEED_BINS of the root speed


@dataclass
class Results:
    model: str
    stand_in: bool
    quick: bool
    cases: list
    grid_values: tuple
    grid: np.ndarray                # (tau, rho) mean path deviation on GRID_CASES (m)
    mocap: dict | None
    stability: dict | None
    checks: list
    seconds: dict = field(default_factory=dict)

    def check(self, check_id: str) -> Check:
        for c in self.checks:
            if c.id == check_id:
                return c
        raise KeyError(check_id)


def check_ids(quick: bool = False) -> list[str]:
    """The ids of the checks `run_suite` makes (fixed by the suite, so tests can list them)."""
    ids = []
    for case in suite():
        if case.curved:
            ids.append(f"path_deviation:{case.name}")
        ids.append(f"timing:{case.name}")
        if np.any(case.timeline.motion_time > 0):
            ids.append(f"hold:{case.name}")
        if case.style:
            ids.append(f"style:{case.name}")
    ids.append("foot_sliding")
    if not quick:
        ids.append("stability")
    return ids


def _penetration(motion, ground_height) -> float:
    sites = motion.positions[:, motion_metrics.PAW_SITES]
    h = motion_metrics.heights_above_ground(sites, motion.root_position, ground_height)
    return float(np.maximum(-h, 0.0).mean())


def measure_case(case: Case, raw) -> CaseResult:
    processed = post_process_motion(raw, case.ground_height)
    sliding_raw = motion_metrics.foot_sliding(raw, case.ground_height)
    sliding = motion_metrics.foot_sliding(processed, case.ground_height)
    return CaseResult(case=case, raw=raw, processed=processed,
                      deviation=motion_metrics.path_deviation(processed, case.timeline),
                      timing=motion_metrics.timing(processed, case.timeline), sliding_raw=sliding_raw, sliding=sliding,
                      turning=motion_metrics.root_turning_speed(processed),
                      styles=motion_metrics.style_checks(processed, case.timeline, case.ground_height,
                                                  styles=(case.style,)) if case.style else [],
                      jitter_raw=motion_metrics.jitter(raw.positions, raw.fps), jitter=motion_metrics.jitter(processed.positions, processed.fps),
                      bone_error=motion_metrics.bone_length_error(processed.positions),
                      penetration_raw=_penetration(raw, case.ground_height),
                      penetration=_penetration(processed, case.ground_height),
                      planted_raw=motion_metrics.motion_planted_by_speed(raw, case.ground_height),
                      planted=motion_metrics.motion_planted_by_speed(processed, case.ground_height),
                      jitter_frames=motion_metrics.jitter_by_speed(processed.positions, processed.fps,
                                                                   motion_metrics.root_speed(processed))[0])


def run_suite(engine, quick: bool = False, mocap: dict | None | str = "auto", progress=None) -> Results:
    """Roll the suite out with `engine` and measure it. mocap: the mocap reference (see
    `mocap_reference`), None for none, "auto" to compute or load it when the BVH files are there."""
    say = progress or (lambda text: None)
    seconds = {}
    cases = suite()
    start = time.perf_counter()
    say(f"rolling out {len(cases)} paths ...")
    raws = synthesize(engine, [c.timeline for c in cases], fps=FPS, post_process=False, settle=SETTLE)
    seconds["rollout"] = time.perf_counter() - start
    start = time.perf_counter()
    results = [measure_case(c, m) for c, m in zip(cases, raws)]
    seconds["post-process and metrics"] = time.perf_counter() - start

    values = QUICK_GRID_VALUES if quick else GRID_VALUES
    grid_cases = [c for c in cases if c.name in GRID_CASES]
    grid = np.zeros((len(values), len(values)))
    start = time.perf_counter()
    say(f"sweeping control x correction ({len(values)} x {len(values)}) ...")
    for i, tau in enumerate(values):
        for j, rho in enumerate(values):
            motions = synthesize(engine, [c.timeline for c in grid_cases], fps=FPS, control=tau, correction=rho,
                                 post_process=False)
            grid[i, j] = np.mean([motion_metrics.path_deviation(m, c.timeline).mean for c, m in zip(grid_cases, motions)])
    seconds["tau x rho grid"] = time.perf_counter() - start

    stability = None
    if not quick:
        start = time.perf_counter()
        say(f"rolling out a {STABILITY_SECONDS / 60:.0f}-minute random path ...")
        stability = stability_run(engine, STABILITY_SECONDS)
        seconds["stability"] = time.perf_counter() - start

    if mocap == "auto":
        say("mocap reference ...")
        mocap = mocap_reference()
    checks = _checks(results, mocap, stability)
    return Results(model=os.path.basename(engine.path), stand_in=engine.is_stand_in, quick=quick, cases=results,
                   grid_values=values, grid=grid, mocap=mocap, stability=stability, checks=checks, seconds=seconds)


def stability_run(engine, seconds: float = STABILITY_SECONDS) -> dict:
    """Roll a long random path out (post-processing on) and say whether it stays plausible:
    finite, rigid, the hips over the root, every joint near the ground, the hips never farther
    than STABILITY_MAX_DEVIATION from the authored path."""
    timeline = random_path(seconds)
    try:
        (motion,) = synthesize(engine, [timeline], fps=FPS)
    except ModelError:  # its output stopped being finite
        motion = None
    if motion is None or not (np.all(np.isfinite(motion.positions)) and np.all(np.isfinite(motion.rotations))):
        return {"seconds": timeline.duration, "finite": False, "plausible": False}
    heights = motion_metrics.heights_above_ground(motion.positions, motion.root_position)
    hips_to_root = np.linalg.norm(motion.positions[:, 0, :2] - motion.root_position[:, :2], axis=-1)
    deviation = motion_metrics.path_deviation(motion, timeline, samples_per_second=20)
    figures = {"seconds": float(timeline.duration), "finite": True,
               "bone_error_m": motion_metrics.bone_length_error(motion.positions),
               "max_hips_to_root_m": float(hips_to_root.max()),
               "min_joint_height_m": float(heights.min()), "max_joint_height_m": float(heights.max()),
               "max_path_deviation_m": deviation.max, "mean_path_deviation_m": deviation.mean,
               "mean_same_time_deviation_m": deviation.mean_same_time}
    figures["plausible"] = bool(figures["bone_error_m"] < 1e-3 and figures["max_hips_to_root_m"] < 1.0
                                and -0.3 < figures["min_joint_height_m"] and figures["max_joint_height_m"] < 2.0
                                and figures["max_path_deviation_m"] < STABILITY_MAX_DEVIATION)
    return figures


def flat_sliding(results: list[CaseResult], processed: bool) -> tuple[float, int]:
    """Foot sliding over the flat paths' locomotion frames (m/s, four paws) with post-processing or
    the network alone, and how many frames that is."""
    flat = [r.sliding if processed else r.sliding_raw for r in results if r.case.flat]
    frames = sum(int(s.locomotion.sum()) for s in flat)
    return sum(float(s.summed[s.locomotion].sum()) for s in flat) / max(frames, 1), frames


def _checks(results: list[CaseResult], mocap: dict | None, stability: dict | None) -> list[Check]:
    checks = []
    for r in results:
        name = r.case.name
        if r.case.curved:
            checks.append(Check(f"path_deviation:{name}", f"mean path deviation under {PATH_DEVIATION_TARGET * 100:.0f} cm "
                                f"(aim {PATH_DEVIATION_AIM * 100:.0f} cm)", r.deviation.mean, PATH_DEVIATION_TARGET, "m",
                                True, f"max {r.deviation.max * 100:.1f} cm"))
        worst = max(r.timing, key=lambda p: abs(p.error) if p.reached else math.inf)
        errors = [abs(p.error) if p.reached else math.inf for p in r.timing]
        checks.append(Check(f"timing:{name}", f"arrival within {TIMING_TARGET} s at every control point", max(errors),
                            TIMING_TARGET, "s", True, f"worst at point {worst.index + 1}: {worst.error:+.2f} s, "
                            f"closest {worst.closest * 100:.0f} cm"))
        holds = [p for p in r.timing if p.hold]
        if holds:
            least = min(holds, key=lambda p: p.stay)
            checks.append(Check(f"hold:{name}", f"the hips stay within {motion_metrics.STAY_RADIUS * 100:.0f} cm of a hold's "
                                f"point for {motion_metrics.STAY_SHARE:.0%} of it", least.stay, motion_metrics.STAY_SHARE, "", False,
                                f"point {least.index + 1}"))
        for s in r.styles:
            checks.append(Check(f"style:{name}", f"{s.style}: {s.criterion} "
                                f"{'under' if s.style == 'sneak' else 'at least'} {s.required:g}",
                                s.measured, s.required, "s" if s.style == "jump" else ("m" if s.style == "sneak" else ""),
                                s.style == "sneak", f"{s.start:.1f}-{s.end:.1f} s"))
    (total, frames), (raw, _) = flat_sliding(results, True), flat_sliding(results, False)
    # The threshold is DESIGN's quoted figure everywhere (the same pass/fail with or without the
    # BVH files); the mocap's measured level, where available, is reported next to it.
    checks.append(Check("foot_sliding", f"foot sliding during locomotion (flat ground, post-processing on) at most "
                        f"the mocap's ~{MOCAP_SLIDING} m/s", total, MOCAP_SLIDING, "m/s", True,
                        f"{frames} locomotion frames; without post-processing {raw:.3f} m/s"
                        + (f"; the mocap measures {mocap['foot_sliding']:.3f} m/s here" if mocap else "")))
    if stability is not None:
        checks.append(Check("stability", f"a {stability['seconds'] / 60:.0f}-minute random path stays finite and "
                            "plausible", 1.0 if stability["plausible"] else 0.0, 1.0, "", False,
                            ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                      for k, v in stability.items() if k not in ("plausible",))))
    return checks


# --- the mocap's own figures -------------------------------------------------------------------

def mocap_directory() -> Path:
    return Path(os.environ.get(MOCAP_DIR_ENV, str(DEFAULT_MOCAP_DIR)))


def mocap_reference(directory: str | os.PathLike | None = None, cache_dir: str | os.PathLike | None = None) -> dict | None:
    """The real mocap's foot sliding (summed over the paws, locomotion frames), jitter and sliding
    by turning speed, computed once from the BVH files and cached as a
    few scalars in the temp folder (never in the repository). None when the files are absent."""
    directory = Path(directory) if directory else mocap_directory()
    files = sorted(directory.glob("*.bvh")) if directory.is_dir() else []
    if not files:
        return None
    key = hashlib.sha1(json.dumps([[f.name, f.stat().st_size, int(f.stat().st_mtime)] for f in files]
                                  + [motion_metrics.TURN_BINS[:-1], motion_metrics.SLIDING_HEIGHT, 3,
                                     motion_metrics.SPEED_BINS[:-1], motion_metrics.PLANTED_SPEED,
                                     motion_metrics.PLANTED_HEIGHT, motion_metrics.JITTER_SPEED_BINS[:-1]]
                                  ).encode()).hexdigest()[:16]
    cache = Path(cache_dir or Path(tempfile.gettempdir()) / "mann_authoring") / f"mocap_reference_{key}.json"
    if cache.exists():
        return json.loads(cache.read_text())
    frames = sliding_sum = 0.0
    parts, planted, jitter_counts, jitter_sums = [], [], 0, 0.0
    for f in files:
        positions, _, facing_b, speed = clip_in_blender(read_grounded(f))
        sites = positions[:, motion_metrics.PAW_SITES]
        summed = motion_metrics.sliding(sites, FPS, sites[..., 2]).sum(axis=1)
        moving = speed > motion_metrics.LOCOMOTION_SPEED
        frames += moving.sum()
        sliding_sum += summed[moving].sum()
        counts, means = motion_metrics.jitter_by_speed(positions, FPS, speed)
        jitter_counts, jitter_sums = jitter_counts + counts, jitter_sums + np.nan_to_num(means) * counts
        turning = motion_metrics._turning(motion_metrics._smooth(facing_b, motion_metrics.TURN_SMOOTHING * FPS), FPS)
        parts.append(motion_metrics.sliding_by_turning(summed, turning, moving))
        planted.append(motion_metrics.planted_by_speed(motion_metrics.planted(sites, FPS, sites[..., 2]), speed))
    binned = motion_metrics.merge_bins(parts)
    standing = motion_metrics.merge_planted(planted)
    reference = {"clips": len(files), "locomotion_frames": int(frames),
                 "foot_sliding": float(sliding_sum / max(frames, 1)),
                 "jitter": float(jitter_sums.sum() / max(jitter_counts.sum(), 1)),
                 "turn_bins": [float(e) for e in binned.edges[:-1]],
                 "sliding_by_turning": motion_metrics.json_numbers(binned.mean),
                 "frames_by_turning": [int(c) for c in binned.counts],
                 "speed_bins": [float(e) for e in standing.edges[:-1]], "planted_frames": [int(c) for c in standing.counts],
                 "planted_share": motion_metrics.json_numbers(standing.share),
                 "jitter_speed_bins": [float(e) for e in motion_metrics.JITTER_SPEED_BINS[:-1]],
                 "jitter_frames": [int(c) for c in jitter_counts],
                 "jitter_by_speed": motion_metrics.json_numbers(
                     np.where(jitter_counts > 0, jitter_sums / np.maximum(jitter_counts, 1), np.nan))}
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(reference))
    return reference


def clip_in_blender(clip) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A clip's joint positions (F, 27, 3), root (F, 2) and facing (F, 2) in Blender
    coordinates, and its root's speed (F,) in m/s (backward differences, frame 0 copies frame 1)."""
    root, facing = root_trajectory(clip)
    root_b = axes.ground_to_blender(root)
    speed = np.linalg.norm(np.diff(root_b, axis=0), axis=-1) * FPS
    return axes.to_blender(clip.positions), root_b, axes.ground_to_blender(facing), np.concatenate([speed[:1], speed])


# --- the run-time loop along the clips' own paths ------------------------------------------------

LOOP_PATH_EVERY = 30  # frames between the control points of a clip's path: an animator's spacing, not the gait's
LOOP_SKIP = FPS       # frames left out at the start, while the loop leaves its standing pose
# m/s of the clip's root: the walk and trot bins of the goals, where the loop's inputs are compared.
GAIT_SPEEDS = (motion_metrics.SPEED_BINS[min(motion_metrics.GAIT_BINS.values())],
               motion_metrics.SPEED_BINS[max(motion_metrics.GAIT_BINS.values()) + 1])


def clip_timeline(clip, every: int = LOOP_PATH_EVERY) -> Timeline:
    """A (grounded, labelled) clip's root path as an authored timeline: a control point every
    `every` frames on the ground with the clip's styles there, reached when the clip reaches it."""
    frames = np.arange(0, clip.frames, every)
    root = clip_in_blender(clip)[1][frames]
    return Timeline(np.column_stack([root, np.zeros(len(frames))]), styles=clip.styles[frames],
                    time_interval=every / FPS)


class _RecordingEngine:
    """An engine whose `run` also keeps the inputs that `wanted` (steps, characters) marks: the
    loop's, step by step, in the order of np.nonzero(wanted)."""

    def __init__(self, engine, wanted: np.ndarray):
        self.engine, self.wanted, self.kept = engine, wanted, []

    def run(self, x: np.ndarray) -> np.ndarray:
        if len(self.kept) < len(self.wanted):
            self.kept.append(x[self.wanted[len(self.kept)]])
        return self.engine.run(x)


def _input_groups() -> list[tuple[str, np.ndarray]]:
    """The network input's quantities as (name, columns): each trajectory quantity of the past,
    root and future samples, then each bone quantity."""
    quantities = (("position", slice(0, 2)), ("direction", slice(2, 4)), ("velocity", slice(4, 6)),
                  ("speed", slice(6, 7)), ("styles", slice(7, TRAJ_IN_WIDTH)))
    parts = (("past", range(ROOT_SAMPLE)), ("root", [ROOT_SAMPLE]), ("future", range(ROOT_SAMPLE + 1, NUM_SAMPLES)))
    groups = [(f"{part} {name}", np.concatenate([INPUT.traj.start + s * TRAJ_IN_WIDTH + np.arange(TRAJ_IN_WIDTH)[q]
                                                  for s in samples]))
              for part, samples in parts for name, q in quantities]
    bone_columns = INPUT.bones.start + np.arange(skeleton.NUM_BONES)[:, None] * BONE_WIDTH
    return groups + [(f"bone {name}", (bone_columns + np.arange(first, first + 3)).ravel())
                     for name, first in (("positions", 0), ("forward", 3), ("up", 6), ("velocities", 9))]


def input_gap(loop: np.ndarray, data: np.ndarray) -> dict[str, float]:
    """How far inputs (N, 516) lie from the data's of the same frames, per input quantity
    (`_input_groups`): the root mean square of the difference over the frames and the quantity's
    columns, in units of its pooled std over `data` (0 where the data holds it constant)."""
    gaps = {}
    for name, columns in _input_groups():
        spread = float(np.sqrt(data[:, columns].var(axis=0).mean()))
        rms = float(np.sqrt(np.mean((loop[:, columns] - data[:, columns]) ** 2)))
        gaps[name] = rms / spread if spread > MIN_STD else 0.0 if rms <= MIN_STD else math.inf
    return gaps


def loop_footfalls(engine, clips, rows: list[np.ndarray] | None = None, every: int = LOOP_PATH_EVERY,
                   control: float = DEFAULT_CONTROL, correction: float = DEFAULT_CORRECTION) -> dict:
    """How often the paws stand in the run-time loop (`synthesize`, no post-processing) along each
    clip's own path (`clip_timeline`), against the clip's own paws at the same frames, binned by
    the clip's root speed: the loop's footfalls on real paths at real speeds, next to the
    rollouts' (`evaluate.rollout_footfalls`) on the same clips. Also how far the loop's root
    stays from the clip's. rows: each clip's dataset inputs (`dataset.clip_features`, row i is
    frame i + 1); given, the result also says how far the loop's inputs lie from them at walk and
    trot speeds (GAIT_SPEEDS, `input_gap`). The root's gaps are means over the frames where the clip's
    root moves (faster than LOCOMOTION_SPEED), overall and in the footfalls' speed bins."""
    timelines = [clip_timeline(c, every) for c in clips]
    # The frames each character's loop has (after its path it stands, as the longest path goes on).
    frames = [min(round(t.duration * FPS) + 1, c.frames) for t, c in zip(timelines, clips)]
    views = [clip_in_blender(c) for c in clips]  # (positions, root, facing, speed) of each clip
    wanted = None
    if rows is not None:  # the loop's input entering step k against the clip's row of frame k
        wanted = np.zeros((max(frames), len(clips)), bool)
        for b, (f, (_, _, _, speed), x) in enumerate(zip(frames, views, rows)):
            k = np.arange(LOOP_SKIP, min(f - 1, len(x) + 1))  # the loop steps into frames 1 .. f - 1
            wanted[k, b] = (speed[k] >= GAIT_SPEEDS[0]) & (speed[k] < GAIT_SPEEDS[1])
        engine = _RecordingEngine(engine, wanted)
    motions = synthesize(engine, timelines, fps=FPS, control=control, correction=correction, post_process=False)
    loop, data, apart, apart_speed = [], [], [], []
    for motion, f, (positions, root, facing, speed) in zip(motions, frames, views):
        sites = motion.positions[:f, motion_metrics.PAW_SITES]
        heights = motion_metrics.heights_above_ground(sites, motion.root_position[:f])
        loop.append(motion_metrics.planted(sites, FPS, heights)[LOOP_SKIP:])
        clip_sites = positions[:f, motion_metrics.PAW_SITES]
        data.append(motion_metrics.planted(clip_sites, FPS, clip_sites[..., 2])[LOOP_SKIP:])
        # Where the clip moves: standing, an authored path says nothing of where to face.
        moving = LOOP_SKIP + np.flatnonzero(speed[LOOP_SKIP:f] > motion_metrics.LOCOMOTION_SPEED)
        turn = yaw_between(facing[moving], motion_metrics.root_facing(motion)[moving])
        apart.append(np.column_stack([np.linalg.norm(motion.root_position[moving, :2] - root[moving], axis=-1),
                                      np.degrees(np.abs(turn))]))
        apart_speed.append(speed[moving])
    speed = np.concatenate([view[3][LOOP_SKIP:f] for view, f in zip(views, frames)])
    model = motion_metrics.planted_by_speed(np.concatenate(loop), speed)
    clip_share = motion_metrics.planted_by_speed(np.concatenate(data), speed)
    apart, apart_speed = np.concatenate(apart), np.concatenate(apart_speed)
    root_gap, facing_gap = apart.mean(axis=0)
    # The same by the clip's speed: slow turning on the spot, where a path's facing means least,
    # dominates the mean.
    _, by_speed = motion_metrics.means_by_speed(apart, apart_speed, model.edges)
    result = {"every": every, "control": control, "correction": correction, "clips": len(clips),
              "root_gap_m": float(root_gap), "facing_gap_deg": float(facing_gap),
              "root_gap_by_speed_m": motion_metrics.json_numbers(by_speed[:, 0]),
              "facing_gap_by_speed_deg": motion_metrics.json_numbers(by_speed[:, 1]),
              "speed_bins": [float(e) for e in model.edges[:-1]], "frames": model.counts.tolist(),
              "model": motion_metrics.json_numbers(model.share), "data": motion_metrics.json_numbers(clip_share.share),
              "ratio": motion_metrics.json_numbers(model.ratio(clip_share))}
    if wanted is not None and wanted.any():
        k, b = np.nonzero(wanted)
        result["input_gap"] = input_gap(np.concatenate(engine.kept), np.stack([rows[i][j - 1] for j, i in zip(k, b)]))
    return result


# --- the report --------------------------------------------------------------------------------

def _fmt(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "not reached"
    if unit == "m":
        return f"{value * 100:.1f} cm"
    if unit == "":
        return f"{value:.2f}"
    return f"{value:.3f} {unit}" if unit == "m/s" else f"{value:.2f} {unit}"


def _margin(check: Check) -> str:
    m = check.margin
    if not math.isfinite(m):
        return "missed"
    text = _fmt(abs(m), check.unit)
    return f"{text} inside" if m >= 0 else f"{text} outside"


def results_json(results: Results) -> dict:
    """The figures of a run as plain JSON data."""
    cases = {}
    for r in results.cases:
        cases[r.case.name] = {
            "title": r.case.title, "duration_s": r.case.timeline.duration, "curved": r.case.curved,
            "path_deviation_mean_m": r.deviation.mean, "path_deviation_max_m": r.deviation.max,
            "same_time_deviation_mean_m": r.deviation.mean_same_time,
            "timing": [{"point": p.index + 1, "arrival_s": p.arrival, "passed_s": p.passed, "error_s": p.error,
                        "closest_m": p.closest, "stay": p.stay} for p in r.timing],
            "foot_sliding_raw": r.sliding_raw.total, "foot_sliding": r.sliding.total,
            "foot_sliding_per_paw": dict(zip(skeleton.CONTACT_SITES, r.sliding.per_paw.tolist())),
            "styles": [asdict(s) for s in r.styles], "jitter_raw": r.jitter_raw, "jitter": r.jitter,
            "jitter_mocap_at_speeds": mocap_jitter(results.mocap, r),
            "bone_length_error_m": r.bone_error, "penetration_raw_m": r.penetration_raw, "penetration_m": r.penetration}
    return {"model": results.model, "stand_in": results.stand_in, "quick": results.quick,
            "checks": [{**asdict(c), "passed": c.passed, "margin": c.margin} for c in results.checks],
            "cases": cases, "grid": {"values": list(results.grid_values), "mean_path_deviation_m": results.grid.tolist(),
                                     "cases": list(GRID_CASES)},
            "planted_by_speed": {"speed_bins": [float(e) for e in motion_metrics.SPEED_BINS[:-1]],
                                 **{name: {"frames": p.counts.tolist(),
                                           "share": motion_metrics.json_numbers(p.share)}
                                    for name, p in (("network", suite_planted(results, False)),
                                                    ("post_processed", suite_planted(results, True)))}},
            "mocap": results.mocap, "stability": results.stability, "seconds": results.seconds}


def suite_planted(results: Results, processed: bool) -> motion_metrics.PlantedShare:
    """The flat paths' planted shares by speed, merged: with post-processing or the network alone."""
    return motion_metrics.merge_planted([r.planted if processed else r.planted_raw for r in results.cases
                                         if r.case.flat])


def mocap_planted(mocap: dict | None) -> motion_metrics.PlantedShare | None:
    """The mocap reference's planted shares by speed, where it has them."""
    if not mocap or "planted_share" not in mocap:
        return None
    share = np.array(mocap["planted_share"], dtype=float)  # JSON's None (no frames in a bin) as NaN
    return motion_metrics.PlantedShare(tuple(mocap["speed_bins"]) + (np.inf,), np.array(mocap["planted_frames"]), share)


def mocap_jitter(mocap: dict | None, result: CaseResult) -> float | None:
    """The real dog's jitter at a path's root speeds (`motion_metrics.jitter_at_speeds`): the yardstick
    for the path's, where the mocap's mean over all its frames is mostly standing, sitting and lying."""
    if not mocap or "jitter_by_speed" not in mocap:
        return None
    value = motion_metrics.jitter_at_speeds(np.array(mocap["jitter_by_speed"], dtype=float), result.jitter_frames)
    return value if np.isfinite(value) else None


def _suite_sliding(results: Results, processed: bool) -> motion_metrics.BinnedSliding:
    parts = []
    for r in results.cases:
        if r.case.flat:
            s = r.sliding if processed else r.sliding_raw
            parts.append(motion_metrics.sliding_by_turning(s.summed, r.turning, s.locomotion))
    return motion_metrics.merge_bins(parts)


def _closing_notes(results: Results) -> list[str]:
    notes = []
    failed = {c.id.split(":")[0] for c in results.checks if not c.passed}
    if results.stand_in:
        notes.append("The model is a STAND-IN with random weights: every figure measures the machinery, not a wolf.")
    if "path_deviation" in failed:
        notes.append("Path deviation: more training (the gap closes as the one-step error falls), more turning "
                     "locomotion in the data (mirroring helps), or other control settings (see the grid; at speed a "
                     "higher tau makes a lagging wolf cut bends more, not less) close it.")
    if "timing" in failed:
        notes.append("Timing: the network lags or leads the authored speed; more training and labelled speeds help, and "
                     "the control signal already asks a late wolf to hurry along the path (control_signal.AuthoredSignal.window).")
    if "foot_sliding" in failed:
        notes.append("Foot sliding: better contact predictions (more training; the contact labels' 2.5 cm threshold misses "
                     "resting paws), a longer lock (Settings.max_drift) or a slower release (Settings.release) close it; "
                     "the animated paws themselves must slide less for the locks to hold without catching up.")
    if "style" in failed:
        notes.append("Styles: a style that is not performed needs more (or better labelled) data of it, a longer hold "
                     "on the authored point, or more training; the synthetic IK styles (sneak, eat, hydrate) need "
                     "enough segments in the dataset.")
    if "stability" in failed:
        notes.append("Stability: the long rollout drifted; more training, or a lower correction rho, keep it on the path.")
    if not failed:
        notes.append("Every DESIGN target is met.")
    return notes


def write_report(results: Results, out: str | os.PathLike) -> Path:
    """Write out/index.md, out/results.json and the PNG plots; returns the index path."""
    try:
        import matplotlib
    except ImportError:
        raise QualityError(MATPLOTLIB_MISSING) from None
    matplotlib.use("Agg")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results_json(results), indent=1))
    plots = {"grid": _plot_grid(results, out / "tau_rho_grid.png"),
             "sliding": _plot_sliding(results, out / "sliding_vs_turning.png"),
             "planted": _plot_planted(results, out / "planted_vs_speed.png"),
             "paths": _plot_paths(results, out / "top_view.png"),
             "sheet": _plot_contact_sheet(results, out / "contact_sheet.png"),
             "hill": _plot_hill(results, out / "hill.png")}
    index = out / "index.md"
    index.write_text(_markdown(results, {k: v.name for k, v in plots.items() if v}))
    return index


def _markdown(results: Results, plots: dict) -> str:
    passed = sum(c.passed for c in results.checks)
    lines = [f"# Motion-quality report: {results.model}", "",
             f"Model `{results.model}`{' (STAND-IN, random weights)' if results.stand_in else ''}; default settings "
             f"(control tau {DEFAULT_CONTROL}, correction rho {DEFAULT_CORRECTION}, post-processing on); "
             f"{'quick run' if results.quick else 'full run'}; produced by `python -m trainer quality`. "
             f"**{passed} of {len(results.checks)} checks pass.**", "",
             "## DESIGN.md targets", "", "| check | target | measured | result | margin | detail |",
             "|---|---|---|---|---|---|"]
    for c in results.checks:
        lines.append(f"| `{c.id}` | {c.target} | {_fmt(c.measured, c.unit)} | {'PASS' if c.passed else '**FAIL**'} | "
                     f"{_margin(c)} | {c.detail} |")
    lines += ["", "## Closing notes", ""] + [f"- {n}" for n in _closing_notes(results)]

    lines += ["", "## Path following and timing", "",
              "Hips' ground projection against the authored path (nearest point of the densely sampled path), and "
              "against the authored position at the same time.", "",
              "| path | duration | mean deviation | max deviation | same-time mean | worst timing error |",
              "|---|---|---|---|---|---|"]
    for r in results.cases:
        worst = max(r.timing, key=lambda p: abs(p.error))
        lines.append(f"| {r.case.title} | {r.case.timeline.duration:.1f} s | {r.deviation.mean * 100:.1f} cm | "
                     f"{r.deviation.max * 100:.1f} cm | {r.deviation.mean_same_time * 100:.1f} cm | "
                     f"{worst.error:+.2f} s (point {worst.index + 1}) |")
    if "paths" in plots:
        lines += ["", f"![top view]({plots['paths']})"]

    lines += ["", "## Control tau x correction rho (thesis Fig. 5.1)", "",
              f"Mean path deviation (cm) on {', '.join(GRID_CASES)}, without post-processing (it does not move the hips "
              "on flat ground).", "", "| tau \\ rho | " + " | ".join(f"{v:g}" for v in results.grid_values) + " |",
              "|---|" + "---|" * len(results.grid_values)]
    for i, tau in enumerate(results.grid_values):
        lines.append(f"| {tau:g} | " + " | ".join(f"{d * 100:.1f}" for d in results.grid[i]) + " |")
    if "grid" in plots:
        lines += ["", f"![tau rho grid]({plots['grid']})"]

    mocap = results.mocap
    lines += ["", "## Foot sliding (thesis metric, H = 2.5 cm; thesis Fig. 5.2)", "",
              "Summed over the four paw end sites, mean over locomotion frames (root faster than 0.3 m/s). "
              f"All flat paths: {flat_sliding(results.cases, False)[0]:.3f} m/s from the network alone, "
              f"{flat_sliding(results.cases, True)[0]:.3f} m/s with post-processing. "
              + (f"The real mocap ({mocap['clips']} clips, {mocap['locomotion_frames']} locomotion frames): "
                 f"{mocap['foot_sliding']:.3f} m/s." if mocap else
                 f"Mocap level {MOCAP_SLIDING} m/s as quoted (the BVH files are not here)."), "",
              "| path | without post-processing | with | LeftHand | RightHand | LeftFoot | RightFoot | paw penetration without / with |",
              "|---|---|---|---|---|---|---|---|"]
    for r in results.cases:
        paws = " | ".join(f"{v:.3f}" for v in r.sliding.per_paw)
        lines.append(f"| {r.case.title} | {r.sliding_raw.total:.3f} | {r.sliding.total:.3f} | {paws} | "
                     f"{r.penetration_raw * 1000:.1f} / {r.penetration * 1000:.1f} mm |")
    if "sliding" in plots:
        lines += ["", f"![sliding vs turning]({plots['sliding']})"]
    lines += _planted_lines(results, plots)
    if "hill" in plots:
        lines += ["", "The hill: the body follows the terrain under it with post-processing (the network knows flat "
                  "ground only; without post-processing the body rides at the path's height).", "",
                  f"![hill]({plots['hill']})"]

    lines += ["", "## Styles (DESIGN.md: styles happen)", "", "| path | style | criterion | measured | required | result |",
              "|---|---|---|---|---|---|"]
    for r in results.cases:
        for s in r.styles:
            lines.append(f"| {r.case.title} | {s.style} | {s.criterion} | {s.measured:.2f} | {s.required:g} | "
                         f"{'PASS' if s.passed else '**FAIL**'} |")
    if "sheet" in plots:
        lines += ["", "Skeleton poses through each style transition (side view in the root's frame, left legs blue, "
                  "right legs red; time under each pose):", "", f"![contact sheet]({plots['sheet']})"]

    lines += ["", "## Smoothness and rigidity", "",
              "Jitter: mean squared joint acceleration (m^2/s^4) over all joints and frames"
              + (f"; the real mocap: {mocap['jitter']:.1f} over all its frames, most of them standing, sitting "
                 "or lying, so each path is also set beside the real dog at the path's own root speeds (the "
                 "mocap's jitter in each speed bin, weighted by the path's frames in it)." if mocap else "."), "",
              "| path | jitter without post-processing | with | the real dog at the path's speeds | "
              "bone-length error |", "|---|---|---|---|---|"]
    for r in results.cases:
        dog = mocap_jitter(mocap, r)
        shown = "-" if dog is None else f"{dog:.1f} (with: {r.jitter / dog:.2f}x)"
        lines.append(f"| {r.case.title} | {r.jitter_raw:.1f} | {r.jitter:.1f} | {shown} | "
                     f"{r.bone_error * 1000:.4f} mm |")
    if results.stability:
        lines += ["", "## Stability", "", ", ".join(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}"
                                                    for k, v in results.stability.items())]
    lines += ["", "## Run time", "", ", ".join(f"{k} {v:.1f} s" for k, v in results.seconds.items()),
              "", "Speed figures (network ms per frame against the thesis's 2 ms, bake frames per second against real "
              "time, batched wolves) come from `python -m blender_addon.core bench`; the key writer against "
              "`keyframe_insert` from `tests/addon/bench_bake.py`.", ""]
    return "\n".join(lines)


# --- plots -------------------------------------------------------------------------------------


def _save(fig, path: Path, dpi: int) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path

def _plot_grid(results: Results, path: Path) -> Path:
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(4.8, 4))
    image = ax.imshow(results.grid * 100, origin="lower", cmap="viridis")
    ticks = range(len(results.grid_values))
    ax.set_xticks(ticks, [f"{v:g}" for v in results.grid_values])
    ax.set_yticks(ticks, [f"{v:g}" for v in results.grid_values])
    ax.set_xlabel("correction rho")
    ax.set_ylabel("control tau")
    for i in ticks:
        for j in ticks:
            ax.text(j, i, f"{results.grid[i, j] * 100:.1f}", ha="center", va="center", color="w", fontsize=9)
    fig.colorbar(image, ax=ax, label="mean path deviation (cm)")
    ax.set_title("Path deviation over tau x rho")
    return _save(fig, path, dpi=110)


def _plot_sliding(results: Results, path: Path) -> Path:
    import matplotlib.pyplot as plt
    raw, processed = _suite_sliding(results, False), _suite_sliding(results, True)
    edges = raw.edges
    labels = [f"{edges[i]:.0f}-{edges[i + 1]:.0f}" if np.isfinite(edges[i + 1]) else f">{edges[i]:.0f}"
              for i in range(len(edges) - 1)]
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ax.bar(x - 0.2, raw.mean, 0.4, label="network only", color="#bbbbbb")
    ax.bar(x + 0.2, processed.mean, 0.4, label="with post-processing", color="#3a7bd5")
    mocap = results.mocap
    if mocap and len(mocap.get("sliding_by_turning", [])) == len(labels):
        ax.plot(x, [np.nan if v is None else v for v in mocap["sliding_by_turning"]], "k.-", label="real mocap")
    level = mocap["foot_sliding"] if mocap else MOCAP_SLIDING
    ax.axhline(level, color="k", ls="--", lw=0.8, label=f"mocap mean {level:.2f} m/s")
    for i, c in enumerate(processed.counts):
        ax.text(i, 0, f"{c}", ha="center", va="bottom", fontsize=7, color="#555555")
    ax.set_xticks(x, labels)
    ax.set_xlabel("root turning speed (deg/s); frames per bin at the bottom")
    ax.set_ylabel("foot sliding (m/s, 4 paws)")
    ax.legend(fontsize=8)
    ax.set_title("Foot sliding during locomotion (flat paths)")
    return _save(fig, path, dpi=110)


def _speed_labels(edges) -> list[str]:
    return [f"{edges[i]:g}-{edges[i + 1]:g}" if np.isfinite(edges[i + 1]) else f">{edges[i]:g}"
            for i in range(len(edges) - 1)]


def _planted_lines(results: Results, plots: dict) -> list[str]:
    raw, processed, mocap = suite_planted(results, False), suite_planted(results, True), mocap_planted(results.mocap)
    lines = ["", "## Planted paws (the network's own footfalls)", "",
             f"Share of frames each paw stands (slower than {motion_metrics.PLANTED_SPEED} m/s over the ground and lower "
             f"than {motion_metrics.PLANTED_HEIGHT * 100:.0f} cm above it), by the root's speed, on the flat "
             "paths: the network alone, with post-processing, and the real mocap"
             + ("." if mocap else " (not here: the BVH files are absent)."), "",
             "| root speed (m/s) | frames | network alone: " + " / ".join(skeleton.CONTACT_SITES)
             + " | with post-processing | mocap |", "|---|---|---|---|---|"]

    def shares(p, b):
        return " / ".join("-" if not np.isfinite(v) else f"{v:.2f}" for v in p.share[b])
    for b, label in enumerate(_speed_labels(raw.edges)):
        lines.append(f"| {label} | {raw.counts[b]} | {shares(raw, b)} | {shares(processed, b)} | "
                     f"{shares(mocap, b) + f' ({mocap.counts[b]} frames)' if mocap else '-'} |")
    if mocap:
        ratios, post = raw.ratio(mocap), processed.ratio(mocap)
        for gait, b in motion_metrics.GAIT_BINS.items():
            lines += ["", f"At {gait} speeds ({_speed_labels(raw.edges)[b]} m/s) the network alone plants each paw "
                      + " / ".join(f"{v:.2f}" for v in ratios[b]) + " times as often as the real dog ("
                      + " / ".join(f"{v:.2f}" for v in post[b]) + " with post-processing)."]
    if "planted" in plots:
        lines += ["", f"![planted share vs speed]({plots['planted']})"]
    return lines


def _plot_planted(results: Results, path: Path) -> Path:
    import matplotlib.pyplot as plt
    raw, processed, mocap = suite_planted(results, False), suite_planted(results, True), mocap_planted(results.mocap)
    labels = _speed_labels(raw.edges)
    x = np.arange(len(labels))
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, (title, paws) in zip(axs, (("front paws", [0, 1]), ("hind paws", [2, 3]))):
        for p, style, label in ((raw, "o--", "network only"), (processed, "s:", "with post-processing"),
                                (mocap, "k.-", "real mocap")):
            if p is not None:
                ax.plot(x, p.share[:, paws].mean(axis=1), style, label=label)
        ax.set_xticks(x, labels)
        ax.set_xlabel("root speed (m/s)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("share of frames planted")
    axs[0].legend(fontsize=8)
    fig.suptitle("Planted paws by speed (flat paths)")
    return _save(fig, path, dpi=110)


def _plot_paths(results: Results, path: Path) -> Path:
    import matplotlib.pyplot as plt
    n = len(results.cases)
    cols = 5
    rows = int(np.ceil(n / cols))
    fig, axs = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows))
    for ax, r in zip(axs.ravel(), results.cases):
        _, dense = motion_metrics.authored_path(r.case.timeline, 60)
        ax.plot(dense[:, 0], dense[:, 1], color="#999999", lw=2.5, label="authored")
        ax.plot(*r.case.timeline.positions[:, :2].T, "o", color="#666666", ms=3)
        hips = r.processed.positions[:, 0, :2]
        ax.plot(hips[:, 0], hips[:, 1], color="#d1495b", lw=1, label="generated hips")
        ax.set_title(f"{r.case.name}: {r.deviation.mean * 100:.1f} cm", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    for ax in axs.ravel()[n:]:
        ax.axis("off")
    axs.ravel()[0].legend(fontsize=7)
    fig.suptitle("Top view: authored path (grey) and generated hips (red); mean deviation in the titles")
    return _save(fig, path, dpi=90)


def _side_view(motion, frame: int) -> np.ndarray:
    """(27, 2) joint positions in the root's frame: (forward, up), metres."""
    forward = matrix_from_quat(motion.root_rotation[frame]) @ motion_metrics.FORWARD
    forward = forward[:2] / max(np.linalg.norm(forward[:2]), 1e-9)
    rel = motion.positions[frame, :, :2] - motion.root_position[frame, :2]
    return np.column_stack([rel @ forward, motion.positions[frame, :, 2] - motion.root_position[frame, 2]])


def _plot_contact_sheet(results: Results, path: Path, columns: int = 8) -> Path | None:
    import matplotlib.pyplot as plt
    styled = [r for r in results.cases if r.case.style]
    if not styled:
        return None
    fig, axs = plt.subplots(len(styled), columns, figsize=(1.6 * columns, 1.5 * len(styled)), squeeze=False)
    left = {j for j, n in enumerate(skeleton.BONE_NAMES) if n.startswith("Left")}
    right = {j for j, n in enumerate(skeleton.BONE_NAMES) if n.startswith("Right")}
    for row, r in zip(axs, styled):
        checks = r.styles or motion_metrics.style_checks(r.processed, r.case.timeline, styles=(r.case.style,))
        t0 = min(c.start for c in checks) if checks else 0.0
        t1 = max(c.end for c in checks) if checks else r.case.timeline.duration
        times = np.linspace(max(0.0, t0 - 1.0), min(r.case.timeline.duration, t1 + 1.0), columns)
        for ax, t in zip(row, times):
            f = int(round(t * r.processed.fps))
            f = min(f, r.processed.frames - 1)
            pts = _side_view(r.processed, f)
            for j, p in enumerate(skeleton.PARENTS):
                if p < 0:
                    continue
                colour = "#3a7bd5" if j in left else ("#d1495b" if j in right else "#333333")
                ax.plot(pts[[p, j], 0], pts[[p, j], 1], color=colour, lw=1.2)
            ax.axhline(0, color="#aa8855", lw=0.8)
            ax.set_xlim(-0.6, 0.9)
            ax.set_ylim(-0.05, 1.0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_xlabel(f"{t:.1f} s", fontsize=7, labelpad=1)
        row[0].set_ylabel(r.case.style, fontsize=9)
    fig.suptitle("Style transitions (side view)", fontsize=10)
    return _save(fig, path, dpi=100)


def _plot_hill(results: Results, path: Path) -> Path | None:
    import matplotlib.pyplot as plt
    terrain = [r for r in results.cases if not r.case.flat]
    if not terrain:
        return None
    r = terrain[0]
    h = r.case.ground_height
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for motion, label, style in ((r.raw, "network only", ":"), (r.processed, "with post-processing", "-")):
        hips = motion.positions[:, 0]
        ax.plot(motion.times, hips[:, 2] - h(hips[:, 0], hips[:, 1]), style, color="#d1495b", label=f"hips above ground, {label}")
        sites = motion.positions[:, motion_metrics.PAW_SITES]
        lowest = (sites[..., 2] - h(sites[..., 0], sites[..., 1])).min(axis=1)
        ax.plot(motion.times, lowest, style, color="#3a7bd5", label=f"lowest paw above ground, {label}")
    hips = r.processed.positions[:, 0]
    ax.plot(r.processed.times, h(hips[:, 0], hips[:, 1]), color="#aa8855", label="terrain under the hips (absolute)")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("m")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Over the hill")
    return _save(fig, path, dpi=110)
