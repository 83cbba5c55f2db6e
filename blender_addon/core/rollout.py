"""The autoregressive loop: authored timelines in, per-frame poses out.

The network runs at 60 Hz; every step is one batched call for all characters
(a pack of wolves costs one network call per frame), or, with `workers` > 1, for
each of a few groups of at least two characters, rolled out in threads of their
own (onnxruntime runs without Python's lock, so one group's network call runs
while another group's Python steps its control signal). The 60 Hz states are
then resampled to the scene's frame rate, so the authored timing holds at 24,
25, 30, 50 or 60 fps. The loop is deterministic: the same inputs give the same
poses, bit for bit, on one machine.
"""
from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass, replace

import numpy as np

from . import axes, postprocess, skeleton
from .control_signal import (DEFAULT_CONTROL, DEFAULT_CORRECTION, FUTURE_FRAMES, KEPT_OFFSETS, AuthoredSignal,
                             TrajectoryBuffer, ground3, root_matrix)
from .errors import ModelError
from .features import BONE_WIDTH, FPS, INPUT, INPUT_DIM, NUM_SAMPLES, OUTPUT, TRAJ_IN_WIDTH
from .rotations import make_continuous, matrix_from_axes, matrix_from_quat, normalize, quat_from_matrix, slerp


@dataclass
class Motion:
    """One character's baked motion in Blender coordinates (metres, Z up)."""
    fps: float
    times: np.ndarray           # (F,) seconds from the start of the path
    root_position: np.ndarray   # (F, 3) the root on the ground under the hips
    root_rotation: np.ndarray   # (F, 4) quaternion (w, x, y, z): yaw of the root
    positions: np.ndarray       # (F, 27, 3) world joint positions
    rotations: np.ndarray       # (F, 27, 4) world joint rotations (w, x, y, z), identity = BVH rest frame
    contacts: np.ndarray        # (F, 4) paw contact in [0, 1], order skeleton.CONTACT_SITES
    bone_names: tuple = skeleton.BONE_NAMES

    @property
    def frames(self) -> int:
        return len(self.times)

    def frames_from(self, first: int) -> "Motion":
        """The motion from frame `first` on."""
        return Motion(self.fps, self.times[first:], self.root_position[first:], self.root_rotation[first:],
                      self.positions[first:], self.rotations[first:], self.contacts[first:], self.bone_names)


@dataclass
class _NetworkMotion:
    """The same in the network frame, with rotation matrices, before conversion."""
    duration: float             # seconds of the authored timeline (and any settling after it)
    times: np.ndarray
    root_position: np.ndarray   # (F, 3)
    root_facing: np.ndarray     # (F, 2)
    positions: np.ndarray       # (F, 27, 3)
    rotations: np.ndarray       # (F, 27, 3, 3)
    contacts: np.ndarray        # (F, 4)


def contact_smoothstep(x: np.ndarray) -> np.ndarray:
    """Soft contact from the raw network output (REFERENCE_IMPL.md §3.9: power 2,
    threshold 0.25, so a raw 1 - sqrt(1/2) = 0.293 maps to 0.5)."""
    x = 1.0 - (1.0 - np.minimum(np.maximum(x, 0.0), 1.0)) ** 2
    return np.where(x < 0.5, 0.5 * (2 * x) ** 2, 1.0 - 0.5 * (2 - 2 * x) ** 2)


def synthesize(engine, timelines, fps: float = FPS, control: float = DEFAULT_CONTROL,
               correction: float = DEFAULT_CORRECTION, post_process: bool = True,
               ground_height=None, settle: float = 0.0, workers: int = 1) -> list[Motion]:
    """Roll the network out along each timeline (one batched call per 60 Hz frame) and
    return each character's motion sampled at `fps`, in Blender coordinates.

    control, correction: numbers, or arrays (B,) of one per timeline. post_process: lock paws in
    contact and follow the ground (`postprocess`), applied to the 60 Hz poses after the rollout,
    never fed back into the network. ground_height: None (flat ground at the path's height) or a
    Blender height function h(x, y) -> z on arrays. Both may also be lists of one per timeline. settle:
    seconds to roll on past the end of the timelines (one number or one per timeline): on an open
    path the character stands at the last point (the quality suite sees a late arrival there; a
    bake ends where its timeline does), a cyclic one goes on round (for `loop`'s seamless clips).
    workers: threads to roll a pack out on (`pack_groups`); each character's motion is bit for bit
    that of a rollout of its group alone."""
    return _to_the_end(synthesize_steps(engine, timelines, fps, control, correction, post_process=post_process,
                                        ground_height=ground_height, settle=settle, workers=workers))


def _to_the_end(steps):
    """Run a `..._steps` generator to its end; returns what it returns."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def synthesize_steps(engine, timelines, fps: float = FPS, control: float = DEFAULT_CONTROL,
                     correction: float = DEFAULT_CORRECTION, report_every: int = 60,
                     post_process: bool = True, ground_height=None, settle: float = 0.0, workers: int = 1):
    """`synthesize` as a generator: yields the fraction done every `report_every` network
    frames (for progress bars and cancelling; in threads, about every PROGRESS_SECONDS) and
    returns the motions. Closing it stops the rollout."""
    motions = yield from _rollout(engine, timelines, control, correction, report_every, settle, workers)
    posts, grounds = _per_timeline(post_process, len(motions)), _per_timeline(ground_height, len(motions))
    motions = [_post_processed(m, ground)[0] if post else m for m, post, ground in zip(motions, posts, grounds)]
    return [_to_blender(_resample(m, fps), fps) for m in motions]


def _per_timeline(value, n: int) -> list:
    """A per-character option given once for all characters, or as a list of one per character."""
    return list(value) if isinstance(value, (list, tuple)) else [value] * n


def _post_processed(m: _NetworkMotion, ground_height, previous=None, first_changed: int = 0):
    """(the motion post-processed, the pass's `postprocess.Result`); previous, first_changed: as
    `post_process` takes them."""
    done = postprocess.post_process(m.positions, m.rotations, m.contacts, m.root_position, FPS, ground_height,
                                    previous=previous, first_changed=first_changed)
    return replace(m, positions=done.positions, rotations=done.rotations, root_position=done.root_position), done


class _Records:
    """The 60 Hz states of a rollout (B characters, F frames), before the skeleton fit."""

    def __init__(self, n: int, frames: int):
        self.path = np.empty((n, frames, 2), np.complex128)  # the root's position and facing, x + iz
        # Position, forward and up of each bone (9 numbers), relative to the root of the frame
        # before (the first frame's: its own), as the loop keeps them.
        self.bones = np.empty((n, frames, skeleton.NUM_BONES, 9))
        self.contacts = np.zeros((n, frames, len(skeleton.CONTACT_SITES)))  # raw: contact_smoothstep later

    @property
    def root(self) -> np.ndarray:
        """(B, F, 2) the root's ground position (x, z)."""
        return self.path.view(np.float64)[..., :2]

    @property
    def facing(self) -> np.ndarray:
        """(B, F, 2) the root's facing (x, z)."""
        return self.path.view(np.float64)[..., 2:]

    def copy_from(self, other: "_Records", frames: int) -> None:
        """Take over `other`'s first `frames` frames."""
        for name in ("path", "bones", "contacts"):
            getattr(self, name)[:, :frames] = getattr(other, name)[:, :frames]


# The bone state the loop carries, (B, 27, STATE_WIDTH) per bone: a 1, then what the network reads
# (position, forward, up, velocity relative to the root a step before the current one, the buffer's
# index 59), then the network's predicted position, so that one product (`_Smoothing`) smooths it.
STATE_WIDTH = 1 + BONE_WIDTH + 3
_READ = slice(1, 1 + BONE_WIDTH)  # what the network reads; in it:
_POSITION, _POSE, _VELOCITY = slice(1, 4), slice(1, 10), slice(10, 13)  # position; with forward and up; velocity
_PREDICTION = slice(13, 16)
_PREDICTED = slice(4, STATE_WIDTH)  # forward, up, velocity and the prediction, ...
# ... as they stand in each bone's block of the network's output (position, forward, up, velocity).
_PREDICTED_COLUMNS = np.array([OUTPUT.bones.start + BONE_WIDTH * bone + c for bone in range(skeleton.NUM_BONES)
                               for c in (*range(3, BONE_WIDTH), 0, 1, 2)])


def _start(authored: AuthoredSignal) -> tuple[TrajectoryBuffer, np.ndarray]:
    """The trajectory buffer and the bone state before the first step: standing at the first
    point, facing along the path."""
    buffer = TrajectoryBuffer(authored)
    stand_pos, stand_rot = skeleton.standing_pose()
    state = np.zeros((len(authored.frames), skeleton.NUM_BONES, STATE_WIDTH))
    state[..., 0] = 1.0
    state[..., _POSE] = np.concatenate([stand_pos, stand_rot[..., :, 2], stand_rot[..., :, 1]], axis=-1)
    return buffer, state


# The pose step's share of a bone's last position (moved into the current root frame, plus the
# predicted velocity over a frame) in its new one; the network's predicted position has the rest.
POSE_STEP_KEEP = 0.5


class _Smoothing:
    """The pose step as one product per character: a bone's new position (relative to the current
    root) is POSE_STEP_KEEP x (its last one moved into the current root frame + its predicted
    velocity over a frame) + the rest x the network's prediction, state @ matrix (B, STATE_WIDTH, 3)."""

    def __init__(self, n: int):
        self.matrix = np.zeros((n, STATE_WIDTH, 3))
        self.matrix[:, _VELOCITY] = (POSE_STEP_KEEP / FPS) * np.eye(3)
        self.matrix[:, _PREDICTION] = (1.0 - POSE_STEP_KEEP) * np.eye(3)

    def set_moves(self, moves: list[tuple[complex, complex]]) -> None:
        """The last step's (turn, shift) of each character (`TrajectoryBuffer.last_step_moves`): a
        network-frame point (x, y, z) moves to (x c - z s, y, x s + z c) + (shift, 0), turn = c + is."""
        rows, keep = [], POSE_STEP_KEEP  # of the 1 and of the last position (state columns 0 .. 3)
        for turn, shift in moves:
            c, s = keep * turn.real, keep * turn.imag
            rows += (keep * shift.real, 0.0, keep * shift.imag, c, 0.0, s, 0.0, keep, 0.0, -s, 0.0, c)
        self.matrix[:, :_POSITION.stop] = np.array(rows).reshape(len(moves), _POSITION.stop, 3)


def _roll(engine, authored: AuthoredSignal, buffer: TrajectoryBuffer, state: np.ndarray, records: _Records,
          first: int, frames: int, control, correction, report_every: int, snapshots: dict | None = None):
    """Steps `first` .. frames - 2 of the loop, the state (buffer, bone state: `_start`) entering step `first`
    given and records 0 .. first already filled in. Yields the fraction done every `report_every`
    frames. snapshots: filled with the state entering every SNAPSHOT_EVERY-th step (`_Snapshot`)."""
    n = len(state)
    control, correction = (np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).tolist() for v in (control, correction))
    # The network's input, written in place each step: a step is a few numpy calls, each of which
    # costs several times its warm time after the network's call has pushed the rest out of the caches.
    x = np.empty((n, INPUT_DIM), np.float32)
    samples, x_bones = (x[:, INPUT.traj].reshape(n, NUM_SAMPLES, TRAJ_IN_WIDTH),
                        x[:, INPUT.bones].reshape(n, skeleton.NUM_BONES, BONE_WIDTH))
    smoothing = _Smoothing(n)
    positions = [position for position, _ in buffer.root_points()]
    for k in range(first, frames - 1):
        if snapshots is not None and k % SNAPSHOT_EVERY == 0 and k not in snapshots:
            snapshots[k] = _Snapshot.take(buffer, state)
        buffer.blend_toward(authored.window_parts(k, positions, KEPT_OFFSETS), control)
        buffer.write_samples(samples)
        x_bones[...] = state[..., _READ]
        y = engine.run(x)
        if not math.isfinite(y.sum()):  # an unstable model: stop before the state turns to NaNs
            raise ModelError(f"The model's output stopped being finite {k / FPS:.1f} s into the path: "
                             "the model is unstable, so nothing was synthesised.")
        smoothing.set_moves(buffer.last_step_moves())
        buffer.advance(y, correction)
        roots = buffer.root_points()
        positions = [position for position, _ in roots]

        # Pose: predicted relative to the root before this step's move (its axes unit vectors, as
        # every engine's features.unit_axes makes them), which is what the next step reads;
        # positions smoothed against their velocity-integrated previous values.
        state[..., _PREDICTED] = y[:, _PREDICTED_COLUMNS].reshape(n, skeleton.NUM_BONES, BONE_WIDTH)
        state[..., _POSITION] = state @ smoothing.matrix
        records.path[:, k + 1] = roots
        records.bones[:, k + 1] = state[..., _POSE]
        records.contacts[:, k + 1] = y[:, OUTPUT.contacts]
        if (k + 1) % report_every == 0:
            yield (k + 1) / frames
    if snapshots is not None and (frames - 1) % SNAPSHOT_EVERY == 0 and frames - 1 not in snapshots:
        snapshots[frames - 1] = _Snapshot.take(buffer, state)


def _first_records(buffer: TrajectoryBuffer, state: np.ndarray, records: _Records) -> None:
    records.path[:, 0] = buffer.root_points()
    records.bones[:, 0] = state[..., _POSE]
    records.contacts[:, 0] = 1.0  # standing on all fours (contact_smoothstep keeps 1)


def _network_motion(authored: AuthoredSignal, records: _Records, b: int, duration: float,
                    reuse: _NetworkMotion | None = None, first: int = 0) -> _NetworkMotion:
    """Character b's recorded states as a motion: on the path's height, fitted to the skeleton
    (frame by frame, so frames before `first` may come from `reuse`, a motion of the same records)."""
    f = int(authored.frames[b])
    height = authored.height[b, :f]
    # Frame j's bones are relative to the root of frame j - 1 (the first frame's to its own).
    frame_of = np.maximum(np.arange(first, f) - 1, 0)
    local = records.bones[b, first:f].reshape(f - first, skeleton.NUM_BONES, 3, 3)
    world = (local.reshape(len(local), -1, 3) @ np.swapaxes(root_matrix(records.facing[b, frame_of]), -1, -2)
             ).reshape(local.shape)
    positions = world[:, :, 0] + ground3(records.root[b, frame_of])[:, None]
    positions[..., 1] += height[first:, None]  # flat-ground network, lifted onto the path's height
    positions, rotations = skeleton.conform(positions, matrix_from_axes(world[:, :, 1], world[:, :, 2]))
    if first:
        positions = np.concatenate([reuse.positions[:first], positions])
        rotations = np.concatenate([reuse.rotations[:first], rotations])
    return _NetworkMotion(duration=duration, times=np.arange(f) / FPS, root_position=ground3(records.root[b, :f], height),
                          root_facing=records.facing[b, :f], positions=positions, rotations=rotations,
                          contacts=contact_smoothstep(records.contacts[b, :f]))


def _rollout(engine, timelines, control, correction, report_every: int, settle: float = 0.0, workers: int = 1):
    authored = AuthoredSignal.from_timelines(timelines, settle=settle)
    n = len(timelines)
    durations = [t.duration + s for t, s in zip(timelines, np.broadcast_to(np.asarray(settle, np.float64), (n,)))]
    control, correction = (np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)) for v in (control, correction))
    groups = pack_groups(n, workers)
    if len(groups) == 1:
        return (yield from _roll_motions(engine, authored, control, correction, durations, report_every))
    parts = [(authored.select(g), control[g], correction[g], [durations[b] for b in g]) for g in groups]
    done = yield from _roll_in_threads(engine, parts, report_every)
    motions = [None] * n
    for g, group_motions in zip(groups, done):
        for b, motion in zip(g, group_motions):
            motions[b] = motion
    return motions


def _roll_motions(engine, authored: AuthoredSignal, control, correction, durations: list[float],
                  report_every: int):
    """The rollout of every character of `authored` in one batch from the start: yields the
    fraction done every `report_every` frames and returns their motions (`_network_motion`)."""
    frames = int(authored.frames.max())
    buffer, state = _start(authored)
    records = _Records(len(authored.frames), frames)
    _first_records(buffer, state, records)
    yield from _roll(engine, authored, buffer, state, records, 0, frames, control, correction, report_every)
    return [_network_motion(authored, records, b, duration) for b, duration in enumerate(durations)]


# The network gives a character bit for bit the same output in a batch of any size from two up
# (onnxruntime's float and 8-bit kernels; one alone takes another path), so a pack split into
# groups of two or more moves as it does in one batch.
MIN_GROUP = 2
PROGRESS_SECONDS = 0.05  # how often a rollout in threads reports (and can be stopped)


def available_workers(inference_threads: int = 1) -> int:
    """The threads a pack's rollout is worth splitting over: as many as the CPU cores this process
    may run on hold with `inference_threads` of onnxruntime's own for each (so the two never
    oversubscribe the machine)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, cores // max(int(inference_threads), 1))


def pack_groups(n: int, workers: int) -> list[list[int]]:
    """The characters 0 .. n - 1 in up to `workers` groups of at least MIN_GROUP, dealt round
    (so long and short paths mix); one group of all of them where there is no split."""
    count = max(1, min(int(workers), n // MIN_GROUP))
    return [list(range(i, n, count)) for i in range(count)]


def _roll_in_threads(engine, parts: list[tuple], report_every: int):
    """`_roll_motions` of each (authored, control, correction, durations) part in a thread of its
    own (the skeleton fit too: numpy lets go of Python's lock on its large arrays): yields the
    fraction of all the frames done and returns each part's motions. Closing the generator stops
    the threads; an error in one stops the others and is raised here."""
    weights = np.array([float(part[0].frames.max()) for part in parts])
    weights /= weights.sum()
    fractions, results, errors = [0.0] * len(parts), [None] * len(parts), []
    stop = threading.Event()

    def work(i: int) -> None:
        try:
            steps = _roll_motions(engine, *parts[i], report_every)
            while not stop.is_set():
                try:
                    fractions[i] = next(steps)
                except StopIteration as finished:
                    results[i] = finished.value
                    return
        except BaseException as exc:  # raised in the caller's thread below
            errors.append(exc)
            stop.set()

    threads = [threading.Thread(target=work, args=(i,), name=f"mann-rollout-{i}", daemon=True)
               for i in range(len(parts))]
    for thread in threads:
        thread.start()
    try:
        for thread in threads:
            while thread.is_alive():
                thread.join(PROGRESS_SECONDS)
                yield float(np.dot(weights, fractions))
    finally:
        stop.set()
        for thread in threads:
            thread.join()
    if errors:
        raise errors[0]
    return results


# --- incremental re-synthesis (live preview) ---------------------------------------------------

SNAPSHOT_EVERY = 30  # 60 Hz frames between the rollout states a cache keeps
# Step k of the loop reads the authored frames max(0, k - PROGRESS_BEHIND) .. k + READ_AHEAD and no
# others: `progress` searches k - 60 .. k + 30, and `window` interpolates the path from there to
# k + 50, where the frame above the last (k + 51) is read too (its weight is 0 or a rounding
# error, but it is read); styles k .. k + 50; the first buffer (`TrajectoryBuffer`) frames 0 .. 50.
READ_AHEAD = FUTURE_FRAMES + 1


@dataclass
class _Snapshot:
    """The loop's whole state entering a step: the bone state (`_start`) and the trajectory buffer."""
    state: np.ndarray
    buffer: tuple  # TrajectoryBuffer.snapshot()

    @classmethod
    def take(cls, buffer: TrajectoryBuffer, state: np.ndarray) -> "_Snapshot":
        return cls(state.copy(), buffer.snapshot())

    def restore(self, buffer: TrajectoryBuffer) -> np.ndarray:
        """Put the buffer back into this state; returns (a copy of) the bone state."""
        buffer.restore(self.buffer)
        return self.state.copy()


@dataclass
class RolloutCache:
    """What `synthesize_cached` keeps between calls for one character."""
    engine: object              # the engine it ran (compared by identity)
    control: float
    correction: float
    authored: AuthoredSignal    # the authored signal it was rolled along (B = 1)
    records: _Records           # its 60 Hz states
    snapshots: dict             # 60 Hz frame k -> `_Snapshot` entering step k, every SNAPSHOT_EVERY frames
    network: _NetworkMotion     # the rolled-out motion before post-processing (60 Hz, network frame)
    post_processed: object = None  # postprocess.Result of the motion on flat ground, where it was post-processed
    motion: Motion | None = None   # what the call returned ...
    motion_options: tuple = ()     # ... at this frame rate, post-processing and ground (`_motion_options`)

    @property
    def frames(self) -> int:
        return int(self.authored.frames[0])


def first_difference(a: AuthoredSignal, b: AuthoredSignal) -> int:
    """The first 60 Hz frame at which two single-character authored signals differ in anything
    the loop reads (track, speed, styles, height), or the shorter one's length where one is the
    other's start."""
    length = min(a.speed.shape[1], b.speed.shape[1])
    first = length
    for name in ("track", "speed", "styles", "height"):
        x, y = getattr(a, name)[0, :length], getattr(b, name)[0, :length]
        differs = (x != y).reshape(length, -1).any(axis=1)
        hit = int(np.argmax(differs)) if differs.any() else length
        first = min(first, hit)
    return first


def restart_frame(cache: RolloutCache | None, engine, authored: AuthoredSignal, control: float,
                  correction: float) -> int:
    """The 60 Hz frame a rollout along `authored` can resume from with `cache`'s state: the last
    snapshot at or before the first step whose inputs may differ; 0: synthesise from the start."""
    if (cache is None or cache.engine is not engine or not _same_number(cache.control, control)
            or not _same_number(cache.correction, correction) or len(authored.frames) != 1):
        return 0
    changed = first_difference(cache.authored, authored)
    # Step k reads authored frames up to k + READ_AHEAD: steps before changed - READ_AHEAD are as before.
    first_step = min(changed - READ_AHEAD, int(authored.frames[0]) - 1, cache.frames - 1)
    if first_step <= 0:
        return 0
    frame = first_step // SNAPSHOT_EVERY * SNAPSHOT_EVERY
    while frame > 0 and frame not in cache.snapshots:
        frame -= SNAPSHOT_EVERY
    return max(frame, 0)


def _same_number(a, b) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and bool(np.array_equal(a, b))


def synthesize_cached(engine, timeline, fps: float = FPS, control: float = DEFAULT_CONTROL,
                      correction: float = DEFAULT_CORRECTION, post_process: bool = True, ground_height=None,
                      settle: float = 0.0, cache: RolloutCache | None = None) -> tuple[Motion, RolloutCache, int]:
    """`synthesize([timeline], ...)[0]` for one character, resuming from `cache` (what the last call
    returned, or None) where the authored signal has not changed: the rollout is causal, so the
    frames before the first edited authored frame (less how far the controller looks ahead) are
    reused and the loop resumes from the last state snapshot before it. Returns the motion (bit for
    bit what `synthesize` returns for the same inputs), the new cache (the old one is not changed)
    and the 60 Hz frame the rollout resumed from (0: it ran from the start)."""
    return _to_the_end(synthesize_cached_steps(engine, timeline, fps, control, correction, post_process=post_process,
                                               ground_height=ground_height, settle=settle, cache=cache))


def synthesize_cached_steps(engine, timeline, fps: float = FPS, control: float = DEFAULT_CONTROL,
                            correction: float = DEFAULT_CORRECTION, report_every: int = 60,
                            post_process: bool = True, ground_height=None, settle: float = 0.0,
                            cache: RolloutCache | None = None):
    """`synthesize_cached` as a generator (as `synthesize_steps` is to `synthesize`): yields the
    fraction of the rolled frames done every `report_every` network frames and returns
    (motion, cache, restart frame)."""
    control, correction = float(np.asarray(control).reshape(-1)[0]), float(np.asarray(correction).reshape(-1)[0])
    authored = AuthoredSignal.from_timelines([timeline], settle=settle)
    frames = int(authored.frames[0])
    restart = restart_frame(cache, engine, authored, control, correction)
    buffer, state = _start(authored)
    records = _Records(1, frames)
    snapshots: dict = {}
    if restart:
        records.copy_from(cache.records, restart + 1)
        snapshots = {k: v for k, v in cache.snapshots.items() if k <= restart}
        state = cache.snapshots[restart].restore(buffer)
    else:
        _first_records(buffer, state, records)
    yield from _roll(engine, authored, buffer, state, records, restart, frames, control, correction,
                     report_every, snapshots)
    network = _network_motion(authored, records, 0, timeline.duration + float(settle),
                              cache.network if restart else None, restart)
    # Post-processing is local in time (postprocess.POST_LOOKAHEAD): on flat ground the legs before
    # the edit's reach are taken from the last pass (a terrain function cannot be compared).
    done, unchanged = None, restart  # the 60 Hz frames known to come out as last time
    if post_process:
        previous = cache.post_processed if restart and ground_height is None else None
        motion, done = _post_processed(network, ground_height, previous, restart + 1)
        unchanged = done.reused
    else:
        motion = network
    options = _motion_options(fps, post_process, ground_height)
    before = cache.motion if restart and options and cache.motion_options == options else None
    result = _resampled_to_blender(motion, fps, before, unchanged)
    new_cache = RolloutCache(engine, control, correction, authored, records, snapshots, network,
                             done if ground_height is None else None, result, options)
    return result, new_cache, restart


def _motion_options(fps: float, post_process: bool, ground_height) -> tuple:
    """What the returned motion depends on besides the rollout: () where a call cannot tell whether
    it is as last time (a terrain function)."""
    return () if ground_height is not None and post_process else (float(fps), bool(post_process))


def _resampled_to_blender(m: _NetworkMotion, fps: float, before: Motion | None = None,
                          unchanged: int = 0) -> Motion:
    """`_to_blender(_resample(m, fps), fps)`; before: that of a motion whose first `unchanged`
    60 Hz frames are m's, whose frames sampled from those alone are taken from it as they were."""
    if before is None:
        return _to_blender(_resample(m, fps), fps)
    _, x = _sample_times(m, fps)
    last_read = np.minimum(np.floor(x) + (fps != FPS), len(m.times) - 1)  # the last 60 Hz frame each reads
    first = min(int(np.searchsorted(last_read, unchanged)), before.frames)
    return _to_blender(_resample(m, fps, first), fps, before, first)


def frame_count(duration: float, fps: float) -> int:
    """How many frames `duration` seconds of motion are sampled to at `fps` (both ends included)."""
    return int(np.floor(duration * fps + 1e-6)) + 1


def _sample_times(m: _NetworkMotion, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """The times of m's frames at `fps` and the fractional 60 Hz frames they are sampled at."""
    times = np.arange(frame_count(m.duration, fps)) / fps
    return times, np.minimum(times * FPS, len(m.times) - 1)


def _resample(m: _NetworkMotion, fps: float, first: int = 0) -> _NetworkMotion:
    """Sample the 60 Hz states at `fps` (the frames from `first` on): lerp positions, slerp
    rotations, then rebuild joint positions from them (`skeleton.rigid_pose`) so the skeleton stays rigid."""
    times, x = (a[first:] for a in _sample_times(m, fps))
    if fps == FPS:  # no interpolation: keep the network's frames bit for bit
        keep = slice(first, first + len(times))
        return _NetworkMotion(m.duration, times, m.root_position[keep], m.root_facing[keep], m.positions[keep],
                              m.rotations[keep], m.contacts[keep])
    i0 = np.floor(x).astype(int)
    i1 = np.minimum(i0 + 1, len(m.times) - 1)
    f = x - i0

    def lerp(a):
        w = f.reshape((-1,) + (1,) * (a.ndim - 1))
        return a[i0] * (1 - w) + a[i1] * w

    low = int(i0[0]) if len(i0) else 0  # the rotations read start here
    quats = quat_from_matrix(m.rotations[low:])
    rotations = matrix_from_quat(slerp(quats[i0 - low], quats[i1 - low], f[:, None]))
    hips = lerp(m.positions[:, skeleton.ROOT])
    positions, rotations = skeleton.rigid_pose(hips, rotations)
    return _NetworkMotion(duration=m.duration, times=times, root_position=lerp(m.root_position),
                          root_facing=normalize(lerp(m.root_facing), fallback=(0.0, 1.0)),
                          positions=positions, rotations=rotations, contacts=lerp(m.contacts))


def _to_blender(m: _NetworkMotion, fps: float, before: Motion | None = None, first: int = 0) -> Motion:
    """m in Blender coordinates, after the first `first` frames of `before` where `first` > 0 (the
    quaternions' signs carry on from its last one)."""
    motion = Motion(fps=float(fps), times=m.times, root_position=axes.to_blender(m.root_position),
                    root_rotation=quat_from_matrix(axes.rotations_to_blender(root_matrix(m.root_facing))),
                    positions=axes.to_blender(m.positions),
                    rotations=quat_from_matrix(axes.rotations_to_blender(m.rotations)), contacts=m.contacts)
    for name in ("times", "root_position", "root_rotation", "positions", "rotations", "contacts"):
        tail = getattr(motion, name)
        if name in ("root_rotation", "rotations"):
            tail = make_continuous(np.concatenate([getattr(before, name)[first - 1:first], tail]))[1:] if first \
                else make_continuous(tail)
        setattr(motion, name, np.concatenate([getattr(before, name)[:first], tail]) if first else tail)
    return motion
