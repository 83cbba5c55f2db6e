"""Automatic style labels for the dog mocap, and per-clip label files a person can edit.

The MANN dog clips carry no style labels, so idle, move, jump, sit, stand and lie
are derived per frame from the pose (heights above the ground, paw clearance)
and the root speed. Sneak, eat and hydrate are never labelled here; they come
from the IK synthesis of the reference (§6.5).

Pipeline: per-frame rule masks -> majority filter -> priority (jump, stand, lie,
sit, move, idle) -> runs shorter than a style's minimum merge into a neighbour
-> segments -> soft labels with linear ramps between consecutive segments.

Thresholds were chosen from the feature distributions of the 42 real clips
(see `describe_features`): standing hips ~0.47 m; sitting hips 0.04-0.16 m with
the mid spine (Spine1) at 0.16-0.28 m; lying chest 0.04-0.16 m; begging (sitting
up, front paws raised) has hips ~0.07 m and both front paws 0.3-0.8 m high.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from blender_addon.core.errors import MannError
from blender_addon.core.features import FPS, NUM_STYLES, STYLE_INDEX, STYLE_NAMES
from blender_addon.core.skeleton import BONE_INDEX, CONTACT_INDICES

from .clip import Clip, root_trajectory, root_velocity, smooth

STYLE_COLOURS = {"idle": "#C3C603", "move": "#4DA800", "jump": "#F2840B", "sit": "#F4FE37", "stand": "#0005FF",
                 "lie": "#AD01BC", "sneak": "#FF0600", "eat": "#800080", "hydrate": "#00FFF9"}
# Rule order: an earlier style wins where several rules hold.
PRIORITY = ("jump", "stand", "lie", "sit", "move", "idle")

# Per-frame rules (metres above the ground, m/s).
SPEED_SMOOTHING_S = 0.1        # the hips sway at every step; speeds are of the smoothed root
MOVE_SPEED = 0.2
HIPS_LOW = 0.25                # sitting and lying hips stay below; standing hips are ~0.47
CHEST_LOW = 0.16               # Spine1 (mid spine): lying 0.04-0.16, sitting 0.16-0.28
FRONT_PAWS_HIGH = 0.25         # both front paw sites above this: standing up / begging
UPRIGHT = 0.08                 # chest this far above the hips: the body is raised at the front
HIND_PAWS_DOWN = 0.12          # standing up keeps a hind paw near the ground
STATIONARY_PAW_SPEED = 0.5     # paws this slow carry weight: they tell where the ground is
GROUND_SNAP = 0.1              # ground estimates closer to y = 0 than this are the floor
# A paw this low and this slow carries the dog. The reference's contact rule (2.5 cm, §6.6)
# misses 23% of the paws of a dog standing still in this data (their sites rest at 0.4-3.6 cm).
PLANTED_HEIGHT, PLANTED_SPEED = 0.05, 1.0
JUMP_PEAK_CLEARANCE = 0.12     # a gallop's suspension phase stays lower (<= 0.08 m) ...
JUMP_MIN_AIR_S = 1 / 6         # ... and shorter (<= 9 frames) than a jump's flight
JUMP_MARGIN_S = 0.2            # take-off and landing, before and after the flight
JUMP_MIN_SPEED = 0.5           # mean root speed over a jump ("mostly moving")

# Clean-up.
MAJORITY_WINDOW_S = 0.25
MIN_SECONDS = {"idle": 0.3, "move": 0.3, "jump": 0.3, "sit": 0.5, "stand": 0.3, "lie": 0.5,
               "sneak": 0.3, "eat": 0.3, "hydrate": 0.3}
TRANSITION_FRAMES = 15         # 0.25 s linear ramp centred on every segment boundary


class LabelError(MannError):
    """A label file cannot be used."""


@dataclass(frozen=True)
class Segment:
    """Frames [start, end) of one style; source "manual" marks a person's edit."""
    style: str
    start: int
    end: int
    source: str = "auto"


@dataclass
class StyleFeatures:
    """Per-frame quantities the rules look at (heights are above the estimated ground)."""
    speed: np.ndarray          # (F,) root speed, m/s
    ground: np.ndarray         # (F,) ground height under the dog (0 on the floor, >0 on a table)
    hips: np.ndarray           # (F,)
    chest: np.ndarray          # (F,) Spine1
    head: np.ndarray           # (F,)
    paw_heights: np.ndarray    # (F, 4) in CONTACT_SITES order
    paw_speeds: np.ndarray     # (F, 4)

    @property
    def frames(self) -> int:
        return len(self.speed)


# --------------------------------------------------------------------------- features

def _window(values: np.ndarray, width: int) -> np.ndarray:
    """(F, width) centred windows with edge padding."""
    half = width // 2
    return sliding_window_view(np.pad(values, (half, width - 1 - half), mode="edge"), width)


def _running_majority(mask: np.ndarray, width: int) -> np.ndarray:
    """A median filter for a boolean mask."""
    return _window(mask.astype(np.float64), width).mean(axis=-1) > 0.5


def _estimate_ground(paw_y: np.ndarray, paw_speeds: np.ndarray) -> np.ndarray:
    """Ground height per frame: the height of the lowest paw where it stands still,
    interpolated through the frames where it moves. Some clips have the dog on a table
    (0.76 m) or a step; a ballistic flight lies above the chord between take-off and
    landing, so paws stay above the interpolated ground. (A paw held still in the air
    while the lowest paws move must not count, hence only the lowest paw.)"""
    frames = len(paw_y)
    lowest = np.argmin(paw_y, axis=1)
    support = np.flatnonzero(paw_speeds[np.arange(frames), lowest] < STATIONARY_PAW_SPEED)
    if len(support) == 0:
        return np.zeros(frames)
    ground = np.interp(np.arange(frames), support, paw_y[support, lowest[support]])
    ground = np.median(_window(ground, 7), axis=-1)  # drop few-frame glitches, no more: a longer window would step early
    return np.where(np.abs(ground) < GROUND_SNAP, 0.0, ground)


def style_features(clip: Clip) -> StyleFeatures:
    """The per-frame quantities of a clip that the rules look at."""
    root, _ = root_trajectory(clip)
    speed = np.linalg.norm(smooth(root_velocity(root), SPEED_SMOOTHING_S * FPS), axis=-1)
    paws = clip.positions[:, CONTACT_INDICES]
    paw_speeds = np.linalg.norm(np.gradient(paws, axis=0), axis=-1) * FPS if clip.frames > 1 else np.zeros((clip.frames, 4))
    ground = _estimate_ground(paws[..., 1], paw_speeds)
    height = clip.positions[..., 1] - ground[:, None]
    return StyleFeatures(speed=speed, ground=ground, hips=height[:, 0], chest=height[:, BONE_INDEX["Spine1"]],
                         head=height[:, BONE_INDEX["Head"]], paw_heights=height[:, CONTACT_INDICES], paw_speeds=paw_speeds)


def _runs(mask: np.ndarray) -> np.ndarray:
    """(N, 2) [start, end) of the True runs."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.stack([np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)], axis=-1)


def _jump_mask(f: StyleFeatures) -> np.ndarray:
    """Flights widened by take-off and landing, where the dog is mostly moving. A flight
    is a run of frames with no paw planted (low and slow), long enough and with the
    lowest paw high enough above the lower of the levels around it (floor, table) not to
    be a gallop's suspension phase."""
    planted = (f.paw_heights < PLANTED_HEIGHT) & (f.paw_speeds < PLANTED_SPEED)
    lowest_paw = (f.paw_heights + f.ground[:, None]).min(axis=1)
    margin = round(JUMP_MARGIN_S * FPS)
    jump = np.zeros(f.frames, bool)
    for start, end in _runs(~planted.any(axis=1)):
        lo, hi = max(start - margin, 0), min(end + margin, f.frames)
        clearance = lowest_paw[start:end].max() - f.ground[lo:hi].min()
        if end - start >= JUMP_MIN_AIR_S * FPS and clearance >= JUMP_PEAK_CLEARANCE and f.speed[lo:hi].mean() >= JUMP_MIN_SPEED:
            jump[lo:hi] = True
    return jump


def rule_masks(f: StyleFeatures) -> dict[str, np.ndarray]:
    """Per style, the frames where its rule holds (before priority and clean-up)."""
    hips_low = f.hips < HIPS_LOW
    upright = f.chest - f.hips > UPRIGHT
    front_high = f.paw_heights[:, :2].min(axis=1) > FRONT_PAWS_HIGH
    hind_down = f.paw_heights[:, 2:].min(axis=1) < HIND_PAWS_DOWN
    return {
        "jump": _jump_mask(f),
        # Standing up on the hind legs, or sitting up and begging: both have the front
        # paws high and the body upright; in this data nearly all of it is begging.
        "stand": front_high & upright & hind_down,
        "lie": hips_low & (f.chest < CHEST_LOW),
        "sit": hips_low & (f.chest >= CHEST_LOW),
        "move": f.speed > MOVE_SPEED,
        "idle": np.ones(f.frames, bool),
    }


def hard_styles(f: StyleFeatures) -> np.ndarray:
    """(F,) style index per frame: majority-filtered rules, the first in PRIORITY wins."""
    width = round(MAJORITY_WINDOW_S * FPS) | 1
    masks = rule_masks(f)
    # The jump mask is already made of whole flights; filtering it would trim take-offs.
    stacked = np.stack([masks[s] if s in ("jump", "idle") else _running_majority(masks[s], width) for s in PRIORITY])
    winner = np.argmax(stacked, axis=0)
    return np.array([STYLE_INDEX[s] for s in PRIORITY])[winner]


# --------------------------------------------------------------------------- segments

def merge_short_runs(hard: np.ndarray, min_seconds: dict[str, float] = MIN_SECONDS) -> np.ndarray:
    """Absorb runs shorter than their style's minimum into a neighbour, shortest first:
    into both neighbours' style when they agree, else into the longer neighbour."""
    starts = np.flatnonzero(np.diff(hard, prepend=-1) != 0)
    styles, lengths = hard[starts].tolist(), np.diff(np.append(starts, len(hard))).tolist()
    minimum = [min_seconds[STYLE_NAMES[s]] * FPS for s in range(NUM_STYLES)]
    while len(styles) > 1:
        short = [i for i in range(len(styles)) if lengths[i] < minimum[styles[i]]]
        if not short:
            break
        i = min(short, key=lambda k: lengths[k])
        left, right = i - 1, i + 1
        if left >= 0 and right < len(styles) and styles[left] == styles[right]:
            lengths[left] += lengths[i] + lengths[right]
            del styles[i:right + 1], lengths[i:right + 1]
            continue
        into = left if right >= len(styles) or (left >= 0 and lengths[left] >= lengths[right]) else right
        lengths[into] += lengths[i]
        del styles[i], lengths[i]
    return np.repeat(styles, lengths)


def segments_from_hard(hard: np.ndarray, manual: np.ndarray | None = None) -> list[Segment]:
    """Runs of equal style (and equal manual flag) as segments covering the frames."""
    manual = np.zeros(len(hard), bool) if manual is None else manual
    change = np.flatnonzero((np.diff(hard) != 0) | (np.diff(manual) != 0)) + 1
    starts, ends = np.concatenate([[0], change]), np.concatenate([change, [len(hard)]])
    return [Segment(STYLE_NAMES[hard[s]], int(s), int(e), "manual" if manual[s] else "auto") for s, e in zip(starts, ends)]


def hard_from_segments(segments: list[Segment | dict], frames: int, fill: str = "idle") -> np.ndarray:
    """(F,) style index per frame; later segments win, frames no segment covers get `fill`."""
    hard = np.full(frames, STYLE_INDEX[fill])
    for seg in segments:
        seg = Segment(**seg) if isinstance(seg, dict) else seg
        hard[seg.start:seg.end] = STYLE_INDEX[seg.style]
    return hard


def labels_from_segments(segments: list[Segment | dict], frames: int, ramp_frames: int = TRANSITION_FRAMES) -> np.ndarray:
    """Soft labels (F, 9): one-hot per segment, blended by a linear ramp of `ramp_frames`
    centred on every boundary (a box filter turns each step into a linear ramp and keeps
    rows summing to 1). Segments shorter than the ramp never reach 1."""
    one_hot = np.eye(NUM_STYLES)[hard_from_segments(segments, frames)]
    if ramp_frames <= 1 or frames == 0:
        return one_hot
    half = ramp_frames // 2
    padded = np.pad(one_hot, ((half, ramp_frames - 1 - half), (0, 0)), mode="edge")
    cumulative = np.concatenate([np.zeros((1, NUM_STYLES)), np.cumsum(padded, axis=0)])
    return (cumulative[ramp_frames:] - cumulative[:-ramp_frames]) / ramp_frames


def auto_segments(clip: Clip) -> list[Segment]:
    """The automatic labels of a clip as segments covering it."""
    return segments_from_hard(merge_short_runs(hard_styles(style_features(clip))))


def auto_label(clip: Clip) -> np.ndarray:
    """Soft style labels (F, 9) from the pose and root speed alone."""
    return labels_from_segments(auto_segments(clip), clip.frames)


# --------------------------------------------------------------------------- label files

def _read_manual_segments(path: Path, frames: int) -> list[Segment]:
    """The manual segments of a label file, validated."""
    def bad(problem: str) -> LabelError:
        return LabelError(f"The label file '{path}' {problem}.")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise bad(f"cannot be read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise bad(f"is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("segments"), list):
        raise bad('is not an object with a "segments" list')
    if data.get("frames", frames) != frames:
        raise bad(f"was made for {data['frames']} frames but the clip has {frames}")
    manual = []
    for n, seg in enumerate(data["segments"], 1):
        if not isinstance(seg, dict):
            raise bad(f"has segment {n} that is not an object")
        style, start, end, source = seg.get("style"), seg.get("start"), seg.get("end"), seg.get("source", "auto")
        if style not in STYLE_INDEX:
            raise bad(f"has segment {n} with unknown style {style!r} (styles are {', '.join(STYLE_NAMES)})")
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in (start, end)) or not 0 <= start < end <= frames:
            raise bad(f"has segment {n} with bad frames {start!r}..{end!r} (need whole numbers 0 <= start < end <= {frames})")
        if source not in ("auto", "manual"):
            raise bad(f'has segment {n} with source {source!r} (use "auto" or "manual")')
        if source == "manual":
            manual.append(Segment(style, start, end, source))
    manual.sort(key=lambda s: s.start)
    for a, b in zip(manual, manual[1:]):
        if b.start < a.end:
            raise bad(f"has overlapping manual segments {a.style} {a.start}..{a.end} and {b.style} {b.start}..{b.end}")
    return manual


def write_label_file(path: Path, clip_name: str, frames: int, segments: list[Segment]) -> None:
    """Write atomically: a crash never leaves a half-written file a person edited."""
    data = {"clip": clip_name, "frames": frames, "fps": FPS, "segments": [asdict(s) for s in segments]}
    text = "{\n" + ",\n".join(f'  "{k}": {json.dumps(v)}' for k, v in data.items() if k != "segments")
    text += ',\n  "segments": [\n' + ",\n".join("    " + json.dumps(asdict(s)) for s in segments) + "\n  ]\n}\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as out:
            out.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a label file is an ordinary document
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def merged_segments(clip: Clip, labels_dir: str | Path) -> list[Segment]:
    """Fresh auto segments, overridden by the manual segments of an existing label file."""
    path = Path(labels_dir) / f"{clip.name}.json"
    hard = merge_short_runs(hard_styles(style_features(clip)))
    manual = np.zeros(clip.frames, bool)
    if path.exists():
        for seg in _read_manual_segments(path, clip.frames):
            hard[seg.start:seg.end] = STYLE_INDEX[seg.style]
            manual[seg.start:seg.end] = True
        # Auto runs cut short by a manual segment merge into a neighbour; manual frames stay.
        hard = np.where(manual, hard, merge_short_runs(hard))
    return segments_from_hard(hard, manual)


def load_or_create_labels(clip: Clip, labels_dir: str | Path) -> np.ndarray:
    """Soft labels (F, 9) for a clip: auto labels where no manual segment says otherwise.
    Writes the merged segments back to `<labels_dir>/<clip name>.json`."""
    segments = merged_segments(clip, labels_dir)
    write_label_file(Path(labels_dir) / f"{clip.name}.json", clip.name, clip.frames, segments)
    return labels_from_segments(segments, clip.frames)


# --------------------------------------------------------------------------- reports

def breakdown(clips_with_styles) -> list[dict]:
    """Per style: seconds, frames and share of the frames whose strongest style it is
    (the reference's Table 4.1), then a "total" row. Takes Clips with styles or (F, 9) arrays."""
    counts = np.zeros(NUM_STYLES, dtype=np.int64)
    for item in clips_with_styles:
        styles = item.styles if isinstance(item, Clip) else np.asarray(item)
        counts += np.bincount(np.argmax(styles, axis=1), minlength=NUM_STYLES)
    total = max(int(counts.sum()), 1)
    rows = [{"style": s, "seconds": c / FPS, "frames": int(c), "share": c / total} for s, c in zip(STYLE_NAMES, counts)]
    return rows + [{"style": "total", "seconds": counts.sum() / FPS, "frames": int(counts.sum()), "share": counts.sum() / total}]


def format_breakdown(rows: list[dict]) -> str:
    lines = [f"{'style':<8} {'seconds':>9} {'frames':>8} {'share':>7}"]
    for r in rows:
        if r["style"] == "total":
            lines.append("-" * len(lines[0]))
        lines.append(f"{r['style'].capitalize():<8} {r['seconds']:9.1f} {r['frames']:8d} {100 * r['share']:6.1f}%")
    return "\n".join(lines)


def describe_features(clips: list[Clip]) -> str:
    """Percentiles of the rule features over clips, to choose or check thresholds."""
    feats = [style_features(c) for c in clips]
    cat = {name: np.concatenate([getattr(f, name) if name != "front" else f.paw_heights[:, :2].min(1) for f in feats])
           for name in ("speed", "hips", "chest", "head", "front")}
    slow = cat["speed"] < MOVE_SPEED
    lines = [f"{'feature':<14}" + "".join(f"{f'p{p}':>7}" for p in (1, 5, 25, 50, 75, 95, 99))]
    for name, values in cat.items():
        for label, v in ((name, values), (name + " slow", values[slow])):
            lines.append(f"{label:<14}" + "".join(f"{x:7.3f}" for x in np.percentile(v, (1, 5, 25, 50, 75, 95, 99))))
    return "\n".join(lines)


def plot_timeline(clip: Clip, styles: np.ndarray, png_path: str | Path, seconds_per_row: float = 60.0) -> None:
    """Stacked soft labels over time above traces of hips height, root speed and front-paw
    heights, to check the labels by eye. Long clips wrap into rows of `seconds_per_row`."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = style_features(clip)
    t = np.arange(clip.frames) / FPS
    duration = max(clip.frames - 1, 1) / FPS
    rows = max(1, int(np.ceil(duration / seconds_per_row - 1e-9)))
    seconds_per_row = duration / rows  # rows of equal length that fill the width
    fig, axes = plt.subplots(2 * rows, 1, figsize=(16, 3.4 * rows), squeeze=False,
                             gridspec_kw={"height_ratios": [1, 2.5] * rows})
    top_y = max(0.9, float(np.percentile(f.hips, 99.5)) + 0.1)
    for row in range(rows):
        strip, traces = axes[2 * row, 0], axes[2 * row + 1, 0]
        span = (row * seconds_per_row, (row + 1) * seconds_per_row)
        shown = slice(int(span[0] * FPS), int(span[1] * FPS) + 1)
        strip.stackplot(t[shown], styles[shown].T, colors=[STYLE_COLOURS[s] for s in STYLE_NAMES],
                        labels=[s.capitalize() for s in STYLE_NAMES])
        strip.set(xlim=span, ylim=(0, 1), yticks=[], xticklabels=[])
        traces.plot(t[shown], f.hips[shown], color="black", lw=1.2, label="hips height (m)")
        traces.plot(t[shown], f.chest[shown], color="0.6", lw=0.9, label="chest (Spine1) height (m)")
        traces.plot(t[shown], f.paw_heights[shown, 0], color="tab:blue", lw=0.7, label="left front paw height (m)")
        traces.plot(t[shown], f.paw_heights[shown, 1], color="tab:red", lw=0.7, label="right front paw height (m)")
        traces.plot(t[shown], f.speed[shown] / 5, color="tab:green", lw=1.0, label="root speed / 5 (m/s)")
        if np.any(f.ground):
            traces.plot(t[shown], f.ground[shown], color="tab:brown", lw=0.8, ls="--", label="ground (m, absolute)")
        for y in (HIPS_LOW, CHEST_LOW, FRONT_PAWS_HIGH, MOVE_SPEED / 5):
            traces.axhline(y, color="0.75", lw=0.6, ls=":")
        traces.set(xlim=span, ylim=(-0.05, top_y), ylabel="m, m/s / 5")
        traces.grid(alpha=0.3)
        if row == 0:
            strip.set_title(f"{clip.name}: style labels ({clip.frames} frames, {clip.frames / FPS:.1f} s)", loc="left")
            strip.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=NUM_STYLES, fontsize=7, frameon=False)
            traces.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    axes[-1, 0].set_xlabel("seconds")
    fig.tight_layout()
    Path(png_path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=70)
    plt.close(fig)


def labels_command(bvh_dir: str | Path, labels_dir: str | Path, png_dir: str | Path | None = None) -> str:
    """`python -m trainer labels DIR`: label every clip, write label files (and timeline PNGs),
    return the breakdown table."""
    from .bvh import list_bvh, read_bvh

    labelled = []
    for path in list_bvh(bvh_dir):
        clip = read_bvh(path)
        styles = load_or_create_labels(clip, labels_dir)
        if png_dir is not None:
            plot_timeline(clip, styles, Path(png_dir) / f"{clip.name}.png")
        labelled.append(styles)
    return format_breakdown(breakdown(labelled))
