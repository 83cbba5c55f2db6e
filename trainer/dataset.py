"""Clips to network samples: X (516) and Y (367) per frame, with the layout of
`blender_addon.core.features` and the root-frame conventions of
`blender_addon.core.control_signal`, so training and run time agree exactly.

For frame t of a clip (60 Hz):
- X(t): 12 trajectory samples at t - 1 s ... t + 5/6 s relative to the root of
  t (positions, facings, velocities, speed = path length over the next
  second, styles), and the pose of t relative to the root of t - 1;
- Y(t): samples 0 ... +5/6 s of t + 1 relative to the root of t + 1, the pose of
  t + 1 relative to the root of t, the root motion from t to t + 1 (per
  second) and the paw contacts of t + 1.
Beyond the clip's ends the trajectory is point-reflected in time.
"""
from __future__ import annotations

import os
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from blender_addon.core.control_signal import ground3, root_matrix, to_local, yaw_between
from blender_addon.core.errors import MannError
from blender_addon.core.features import (BoneState, FPS, NUM_FUTURE_SAMPLES, NUM_SAMPLES, NUM_STYLES, Output,
                                         ROOT_SAMPLE, SAMPLE_BUFFER_INDICES, BUFFER_ROOT, Trajectory,
                                         encode_input, encode_output, CONTACT_HEIGHT, CONTACT_SPEED, INPUT,
                                         INPUT_DIM, OUTPUT, OUTPUT_DIM)
from blender_addon.core.rotations import normalize
from blender_addon.core.skeleton import CONTACT_INDICES

from . import bvh, labels
from .clip import ROOT_SMOOTHING, Clip, mirror_clip, root_trajectory, root_velocity
from .ik_styles import synthesize_styles

PAD = BUFFER_ROOT       # frames of reflected trajectory beyond each end


class DatasetError(MannError):
    """A dataset cannot be built or read."""


FUTURE_DIRECTIONS = ("facing", "travel")  # FeatureOptions.future_directions
TRAVEL_DIRECTION_SPEED = 0.5  # m/s: slower, a "travel" direction leans back toward the facing


@dataclass(frozen=True)
class FeatureOptions:
    """How a clip's root and trajectory samples are made (`prepare`'s options, kept in the dataset)."""
    # Frames (Gaussian sigma) of the root's smoothing (clip.root_trajectory); above the default it
    # keeps the bends, as future_smoothing does (the default's own pull, under a millimetre at a
    # walk, is left as it was, so the shipped recipe's dataset is unchanged).
    root_smoothing: float = ROOT_SMOOTHING
    # The future samples (input and output) from the root smoothed over this many frames instead,
    # keeping its bends, as an authored path's future has bends but no gait sway (0: the root's own).
    future_smoothing: float = 0.0
    # The future samples' directions: the root's facing, or its direction of travel (as an
    # authored path's tangent; under TRAVEL_DIRECTION_SPEED blended toward the facing).
    future_directions: str = "facing"

    @property
    def root_keeps_bends(self) -> bool:
        return self.root_smoothing > ROOT_SMOOTHING


@dataclass
class Dataset:
    X: np.ndarray            # (N, 516) float32
    Y: np.ndarray            # (N, 367) float32
    styles: np.ndarray       # (N, 9) float32, the root styles of each input frame
    group: np.ndarray        # (N,) int32 into group_names: the BVH clip a row comes from
    group_names: np.ndarray  # (C,) str
    source: np.ndarray       # (N,) int8 into source_names
    source_names: np.ndarray
    features: FeatureOptions = field(default_factory=FeatureOptions)  # what it was built with

    def save(self, path: str | os.PathLike) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".partial")
        arrays = {name: value for name, value in self.__dict__.items() if name != "features"}
        with open(tmp, "wb") as f:
            np.savez(f, **arrays, **asdict(self.features))
        os.replace(tmp, path)

    @property
    def rows(self) -> int:
        return len(self.X)

    def continues(self) -> np.ndarray:
        """(N,) bool: row i + 1 is the next frame of row i's clip variant, i.e. its input pose
        is row i's target pose (a clip's variants are stored one after another)."""
        same = np.zeros(self.rows, bool)
        same[:-1] = (self.group[1:] == self.group[:-1]) & np.all(
            np.abs(self.X[1:, INPUT.bones] - self.Y[:-1, OUTPUT.bones]) < 1e-5, axis=1)
        return same

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Dataset":
        """Read and check a dataset file; every problem is a one-sentence DatasetError."""
        shown = os.fspath(path)
        if not os.path.isfile(shown):
            raise DatasetError(f"Dataset file '{shown}' does not exist; build it with 'python -m trainer prepare'.")
        try:
            with np.load(shown, allow_pickle=False) as npz:
                missing = [k for k in ("X", "Y", "styles", "group", "group_names") if k not in npz.files]
                if missing:
                    raise DatasetError(f"Dataset file '{shown}' lacks the arrays {', '.join(missing)}, "
                                       "so it was not written by 'python -m trainer prepare'.")
                n = len(npz["X"])
                data = cls(X=np.asarray(npz["X"], np.float32), Y=np.asarray(npz["Y"], np.float32),
                           styles=np.asarray(npz["styles"], np.float32), group=np.asarray(npz["group"]),
                           group_names=np.asarray(npz["group_names"]).astype(str),
                           source=np.asarray(npz["source"]) if "source" in npz.files else np.zeros(n, np.int8),
                           source_names=(np.asarray(npz["source_names"]).astype(str) if "source_names" in npz.files
                                         else np.array(["mocap"])),
                           features=FeatureOptions(**{f.name: type(f.default)(npz[f.name].item())
                                                      for f in fields(FeatureOptions) if f.name in npz.files}))
        except DatasetError:
            raise
        except Exception as exc:  # not a zip, a truncated file, an object array, ...
            raise DatasetError(f"Dataset file '{shown}' could not be read ({exc}).") from None

        n = len(data.X)
        for name, array, width in (("X", data.X, INPUT_DIM), ("Y", data.Y, OUTPUT_DIM), ("styles", data.styles, NUM_STYLES)):
            if array.ndim != 2 or array.shape[1] != width:
                raise DatasetError(f"Dataset '{shown}' has {name} of shape {array.shape}, but the layout needs "
                                   f"(N, {width}).")
            if len(array) != n:
                raise DatasetError(f"Dataset '{shown}' has {n} input rows but {len(array)} rows of {name}.")
        if n == 0:
            raise DatasetError(f"Dataset '{shown}' has no rows.")
        if data.group.shape != (n,) or not np.issubdtype(data.group.dtype, np.integer):
            raise DatasetError(f"Dataset '{shown}' needs one integer clip index per row in 'group'.")
        if data.group.min() < 0 or data.group.max() >= len(data.group_names):
            raise DatasetError(f"Dataset '{shown}' has clip indices outside its {len(data.group_names)} clip names.")
        for name in ("X", "Y"):
            if not np.isfinite(getattr(data, name)).all():
                raise DatasetError(f"Dataset '{shown}' has NaN or infinite values in {name}.")
        return data


def _reflect_pad(values: np.ndarray, point: bool) -> np.ndarray:
    """Pad PAD frames at each end by reflection in time; `point` also mirrors values
    through the boundary value (positions), otherwise repeats the reflected ones."""
    f = len(values)
    before = values[np.minimum(np.arange(PAD, 0, -1), f - 1)]
    after = values[np.maximum(f - 1 - np.arange(1, PAD + 1), 0)]
    if point:
        before = 2 * values[0] - before
        after = 2 * values[-1] - after
    return np.concatenate([before, values, after])


def rollout_starts(continues: np.ndarray, steps: int) -> np.ndarray:
    """Rows i where rows i .. i + steps - 1 are consecutive frames (continues[i]: row i + 1
    is the frame after row i)."""
    runs = np.concatenate([[0], np.cumsum(continues[:len(continues) - 1], dtype=np.int64)])
    first = np.arange(max(len(continues) - steps + 1, 0))
    return first[runs[first + steps - 1] - runs[first] == steps - 1]


def _speed(root: np.ndarray) -> np.ndarray:
    """Ground path length over the next second (the authored timeline's definition);
    near the end, the average speed of what is left, scaled to one second."""
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(root, axis=0), axis=-1))])
    f = len(root)
    ahead = np.minimum(np.arange(f) + FPS, f - 1)
    span = np.maximum(ahead - np.arange(f), 1)
    return (travelled[ahead] - travelled) * FPS / span


def contact_labels(positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """(F, 4) 1 where a paw site is under 2.5 cm above the floor and slower than 1 m/s."""
    sites = CONTACT_INDICES
    low = positions[:, sites, 1] < CONTACT_HEIGHT
    slow = np.linalg.norm(velocities[:, sites], axis=-1) < CONTACT_SPEED
    return (low & slow).astype(np.float32)


def _travel_directions(root: np.ndarray, facing: np.ndarray) -> np.ndarray:
    """(F, 2) the root's direction of travel, leaning toward its facing below TRAVEL_DIRECTION_SPEED."""
    velocity = root_velocity(root)
    speed = np.linalg.norm(velocity, axis=-1, keepdims=True)
    moving = np.minimum(speed / TRAVEL_DIRECTION_SPEED, 1.0)
    return normalize((1.0 - moving) * facing + moving * velocity / np.maximum(speed, 1e-9), fallback=(0.0, 1.0))


def _padded_root(clip: Clip, smoothing: float, styles: np.ndarray, directions: str = "facing",
                 keep_bends: bool = False) -> tuple[np.ndarray, np.ndarray, dict]:
    """The clip's root and facing smoothed over `smoothing` frames (keep_bends: clip.root_trajectory),
    and its trajectory quantities (directions: FeatureOptions.future_directions) padded by PAD
    reflected frames at each end."""
    root, facing = root_trajectory(clip, smoothing, keep_bends)
    heading = facing if directions == "facing" else _travel_directions(root, facing)
    return root, facing, {"pos": _reflect_pad(root, True), "dir": _reflect_pad(heading, False),
                          "vel": _reflect_pad(root_velocity(root), False), "speed": _reflect_pad(_speed(root), False),
                          "styles": _reflect_pad(styles, False)}


def clip_features(clip: Clip, options: FeatureOptions = FeatureOptions()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X (T, 516), Y (T, 367) and root styles (T, 9) for frames 1 .. F-2 of a clip, made as
    `options` say (the root's smoothing; the future samples' root and directions)."""
    if clip.frames < 3:
        return np.zeros((0, INPUT_DIM), np.float32), np.zeros((0, OUTPUT_DIM), np.float32), np.zeros((0, NUM_STYLES))
    styles = clip.styles if clip.styles is not None else np.eye(NUM_STYLES)[np.ones(clip.frames, int)]
    root, facing, pad = _padded_root(clip, options.root_smoothing, styles, keep_bends=options.root_keeps_bends)
    future_pad = pad
    if options.future_smoothing or options.future_directions != "facing":
        future_pad = _padded_root(clip, options.future_smoothing or options.root_smoothing, styles,
                                  options.future_directions,
                                  keep_bends=bool(options.future_smoothing) or options.root_keeps_bends)[2]
    velocities = np.diff(clip.positions, axis=0, prepend=clip.positions[:1]) * FPS
    velocities[0] = velocities[1]

    def samples(frames: np.ndarray, count: int, first: int) -> Trajectory:
        """`count` trajectory samples from sample `first` on, relative to the root of `frames`."""
        offsets = SAMPLE_BUFFER_INDICES[first:first + count]
        idx = frames[:, None] + PAD + offsets - BUFFER_ROOT
        ahead = offsets > BUFFER_ROOT

        def values(name):
            now, later = pad[name][idx], future_pad[name][idx]
            return np.where(ahead.reshape((1, -1) + (1,) * (now.ndim - 2)), later, now)
        here = facing[frames][:, None]
        return Trajectory(pos=to_local(values("pos") - root[frames][:, None], here),
                          dir=to_local(values("dir"), here), vel=to_local(values("vel"), here),
                          speed=values("speed"), styles=values("styles"))

    def bones(frames: np.ndarray, root_frames: np.ndarray) -> BoneState:
        """The pose of `frames` relative to the root of `root_frames`."""
        r = root_matrix(facing[root_frames])[:, None]  # (T, 1, 3, 3); v @ r == r^T v
        origin = ground3(root[root_frames])[:, None]
        rot = clip.rotations[frames]
        return BoneState(pos=((clip.positions[frames] - origin)[..., None, :] @ r)[..., 0, :],
                         fwd=(rot[..., :, 2][..., None, :] @ r)[..., 0, :],
                         up=(rot[..., :, 1][..., None, :] @ r)[..., 0, :],
                         vel=(velocities[frames][..., None, :] @ r)[..., 0, :])

    t = np.arange(1, clip.frames - 1)
    x = encode_input(samples(t, NUM_SAMPLES, 0), bones(t, t - 1))

    future = samples(t + 1, NUM_FUTURE_SAMPLES, ROOT_SAMPLE)
    step = to_local(root[t + 1] - root[t], facing[t]) * FPS
    turn = yaw_between(facing[t], facing[t + 1]) * FPS
    out = Output(traj=Trajectory(pos=future.pos, dir=future.dir, vel=future.vel), bones=bones(t + 1, t),
                 root=np.stack([step[:, 0], turn, step[:, 1]], -1),
                 contacts=contact_labels(clip.positions, velocities)[t + 1])
    return x, encode_output(out), styles[t].astype(np.float32)


def read_grounded(path: str | os.PathLike) -> Clip:
    """A BVH clip with its heights above the ground under the dog: a few clips stand it on a
    table or a step, and the network only ever sees flat ground."""
    clip = bvh.read_bvh(path)
    clip.positions = clip.positions.copy()
    clip.positions[..., 1] -= labels.style_features(clip).ground[:, None]
    return clip


def load_clip(path: str | os.PathLike, labels_dir=None) -> Clip:
    """A BVH clip as training sees it (`read_grounded`), with its style labels (from
    `labels_dir`'s files, else the automatic ones)."""
    clip = read_grounded(path)
    clip = clip.with_styles(labels.load_or_create_labels(clip, labels_dir) if labels_dir else labels.auto_label(clip))
    clip.source = "mocap"
    return clip


def _clip_rows(args) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Every variant of one BVH clip: itself, IK styles, and the mirror images of both."""
    path, labels_dir, mirror, ik_styles, seed, options = args
    clip = load_clip(path, labels_dir)
    variants = [clip]
    if ik_styles:
        variants += synthesize_styles(clip, clip.styles, np.random.default_rng([seed, zlib.crc32(clip.name.encode())]))
    if mirror:
        variants += [mirror_clip(v) for v in variants]
    return [(("mirror:" if v.mirrored else "") + (v.source or "mocap"),
             *clip_features(v, options)) for v in variants]


def build_dataset(bvh_paths, labels_dir=None, mirror: bool = True, ik_styles: bool = True, seed: int = 0,
                  workers: int | None = None, progress: bool = True,
                  options: FeatureOptions = FeatureOptions()) -> Dataset:
    """Prepare X/Y for every clip (in parallel processes); rows keep their clip as `group`."""
    bvh_paths = [Path(p) for p in bvh_paths]
    if not bvh_paths:
        raise DatasetError("There are no BVH clips to build a dataset from.")
    jobs = [(p, labels_dir, mirror, ik_styles, seed, options) for p in bvh_paths]
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            results = _progress(pool.map(_clip_rows, jobs), len(jobs), progress)
            results = list(results)
    else:
        results = list(_progress(map(_clip_rows, jobs), len(jobs), progress))

    source_names = sorted({src for rows in results for src, *_ in rows})
    parts = {"X": [], "Y": [], "styles": [], "group": [], "source": []}
    for g, rows in enumerate(results):
        for src, x, y, s in rows:
            parts["X"].append(x)
            parts["Y"].append(y)
            parts["styles"].append(s.astype(np.float32))
            parts["group"].append(np.full(len(x), g, np.int32))
            parts["source"].append(np.full(len(x), source_names.index(src), np.int8))
    data = {k: np.concatenate(v) for k, v in parts.items()}
    if len(data["X"]) == 0:
        raise DatasetError("The clips are too short to give any training samples.")
    return Dataset(group_names=np.array([p.stem for p in bvh_paths]), source_names=np.array(source_names),
                   features=options, **data)


def _progress(iterable, total: int, enabled: bool):
    if not enabled:
        return iterable
    from tqdm import tqdm
    return tqdm(iterable, total=total, desc="clips", unit="clip", disable=None)  # no bar when not a terminal
