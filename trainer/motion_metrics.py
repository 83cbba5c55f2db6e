"""Motion-quality metrics on a rollout's `Motion` (Blender coordinates: metres, Z up).

Each function takes plain arrays or a Motion and its authored `Timeline` and returns numbers,
so the quality suite (trainer.quality), the tests and anyone else measure the same thing:

- `path_deviation`: the hips' ground projection against the authored path (nearest point of the
  densely sampled path, and the authored position at the same time);
- `timing`: when the hips pass each control point against its authored arrival (and, for a
  hold, whether they stay);
- `foot_sliding`: the thesis's metric (REFERENCE_IMPL.md §7), per paw and summed, over
  locomotion frames, and `sliding_by_turning` bins it by turning speed (thesis Fig. 5.2);
- `style_checks`: DESIGN.md "Quality": each requested style is visibly performed;
- `planted_by_speed`: the share of frames each paw stands, by the root's speed (the network's
  own footfalls against the real dog's);
- `jitter`: mean squared joint acceleration; `bone_length_error`: rigidity of the skeleton.

Heights are above the ground: a height function h(x, y) -> z where given, else the root's own
height (the rollout's ground: the authored path's height).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from blender_addon.core import skeleton
from blender_addon.core.features import STYLE_INDEX
from blender_addon.core.rotations import matrix_from_quat

SLIDING_HEIGHT = 0.025    # m: the thesis's H; a paw this high or higher does not slide
LOCOMOTION_SPEED = 0.3    # m/s: frames where the root moves faster count as locomotion
TURN_BINS = (0.0, 15.0, 30.0, 60.0, 90.0, 135.0, np.inf)  # deg/s
TURN_SMOOTHING = 0.1      # s (Gaussian sigma) before the facing is differentiated
PATH_SAMPLES_PER_SECOND = 240
TIMING_WINDOW = 2.0       # s: a point's passage is searched this long around its authored times
REACHED_RADIUS = 0.5      # m: the hips must come at least this close to a point to have reached it
HOLD_RADIUS = 0.25        # m: a hold's point is reached when the hips come this close (or within
ARRIVAL_SLACK = 0.1       # m: this of the closest they come, if that is farther)
STAY_RADIUS = 0.3         # m: during a hold the hips stay this close to the point ...
STAY_SHARE = 0.8          # ... for this share of the hold
STYLE_WINDOW = 0.5        # authored weight at which a style is "asked for"
FORWARD = np.array([0.0, -1.0, 0.0])  # the root's forward in Blender (the network's +Z, `axes`)

HIPS, CHEST, HEAD_SITE = (skeleton.BONE_INDEX[n] for n in ("Hips", "Spine1", "HeadSite"))
FRONT_SITES = [skeleton.BONE_INDEX[n] for n in ("LeftHandSite", "RightHandSite")]
HIND_SITES = [skeleton.BONE_INDEX[n] for n in ("LeftFootSite", "RightFootSite")]
PAW_SITES = skeleton.CONTACT_INDICES


# --- helpers -----------------------------------------------------------------------------------

def _smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (edges repeat)."""
    if sigma <= 0 or len(values) < 2:
        return np.asarray(values, dtype=np.float64)
    radius = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    k /= k.sum()
    pad = [(radius, radius)] + [(0, 0)] * (values.ndim - 1)
    padded = np.pad(np.asarray(values, dtype=np.float64), pad, mode="edge")
    out = np.zeros(values.shape)
    for i, w in enumerate(k):
        out += w * padded[i:i + len(values)]
    return out


def heights_above_ground(points: np.ndarray, root_position: np.ndarray, ground_height=None) -> np.ndarray:
    """Height (F, J) of points (F, J, 3) above the ground: h(x, y) where a height function
    is given (NaN there: the root's height), else the root's own height (F, 3)."""
    base = np.broadcast_to(root_position[:, None, 2], points.shape[:-1])
    if ground_height is None:
        return points[..., 2] - base
    flat = points.reshape(-1, 3)
    ground = np.asarray(ground_height(flat[:, 0], flat[:, 1]), dtype=np.float64).reshape(points.shape[:-1])
    return points[..., 2] - np.where(np.isfinite(ground), ground, base)


def root_speed(motion) -> np.ndarray:
    """(F,) horizontal speed of the root (m/s), backward differences (frame 0 copies frame 1)."""
    v = np.linalg.norm(np.diff(motion.root_position[:, :2], axis=0), axis=-1) * motion.fps
    return np.concatenate([v[:1], v]) if len(v) else np.zeros(1)


def _turning(direction_xy: np.ndarray, fps: float) -> np.ndarray:
    yaw = np.unwrap(np.arctan2(direction_xy[:, 1], direction_xy[:, 0]))
    rate = np.abs(np.gradient(yaw)) * fps if len(yaw) > 1 else np.zeros(len(yaw))
    return np.degrees(rate)


def root_facing(motion) -> np.ndarray:
    """(F, 2) the root's forward direction on the ground (Blender x, y)."""
    return (matrix_from_quat(motion.root_rotation) @ FORWARD)[:, :2]


def root_turning_speed(motion, smoothing: float = TURN_SMOOTHING) -> np.ndarray:
    """(F,) how fast the root turns (deg/s), from its facing smoothed over `smoothing` s."""
    return _turning(_smooth(root_facing(motion), smoothing * motion.fps), motion.fps)


def authored_turning_speed(timeline, times: np.ndarray, fps: float, smoothing: float = TURN_SMOOTHING) -> np.ndarray:
    """(T,) how fast the authored path's direction turns at `times` (deg/s)."""
    direction = timeline.sample(times).direction[:, :2]
    return _turning(_smooth(direction, smoothing * fps), fps)


# --- path following ----------------------------------------------------------------------------

@dataclass
class PathDeviation:
    nearest: np.ndarray      # (F,) m: hips' ground projection to the nearest point of the authored path
    same_time: np.ndarray    # (F,) m: ... to the authored position at the same time
    mean: float
    max: float
    mean_same_time: float
    max_same_time: float


def authored_path(timeline, samples_per_second: float = PATH_SAMPLES_PER_SECOND) -> tuple[np.ndarray, np.ndarray]:
    """The authored path densely sampled in time: (times (N,), ground positions (N, 2))."""
    count = max(2, int(np.ceil(timeline.duration * samples_per_second)) + 1)
    times = np.linspace(0.0, timeline.duration, count)
    return times, timeline.sample(times).position[:, :2]


def _distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(P,) distance of each point (P, 2) to the polyline (N, 2)."""
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=-1)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-18)
    ap = points[:, None, :] - a[None]
    u = np.clip(np.sum(ap * ab[None], axis=-1) / length2, 0.0, 1.0)
    closest = a[None] + u[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=-1), axis=1)


def path_deviation(motion, timeline, window: float = 10.0,
                   samples_per_second: float = PATH_SAMPLES_PER_SECOND) -> PathDeviation:
    """Distances of the hips' ground projection from the authored path, every frame.

    The nearest point is searched on the part of the path authored within `window` seconds of
    the frame's time (so a long path costs linear time; a character that far behind is off
    anyway); a cyclic path's laps wrap."""
    hips = motion.positions[:, HIPS, :2]
    times, path = authored_path(timeline, samples_per_second)
    step = times[1] - times[0] if len(times) > 1 else 1.0
    local = timeline.local_time(motion.times)
    nearest = np.empty(len(hips))
    chunk = 64
    for start in range(0, len(hips), chunk):
        stop = min(start + chunk, len(hips))
        lo_t, hi_t = local[start:stop].min() - window, local[start:stop].max() + window
        lo, hi = int(max(0, np.floor(lo_t / step))), int(min(len(path), np.ceil(hi_t / step) + 1))
        piece = path[lo:hi]
        if timeline.cyclic and (lo_t < 0 or hi_t > timeline.duration):
            piece = path  # near the wrap: the whole lap
        nearest[start:stop] = _distance_to_polyline(hips[start:stop], piece)
    same_time = np.linalg.norm(hips - timeline.sample(motion.times).position[:, :2], axis=-1)
    return PathDeviation(nearest, same_time, float(nearest.mean()), float(nearest.max()),
                         float(same_time.mean()), float(same_time.max()))


@dataclass
class PointTiming:
    index: int
    arrival: float           # authored arrival (s)
    departure: float         # authored departure (s)
    passed: float            # when the hips passed (closest approach) or reached (a stop) the point
    error: float             # s late (negative: early): passed - arrival, or for a stop against
                             # when the authored path itself came as near
    closest: float           # m: the closest the hips came
    stay: float | None       # for a hold: share of it the hips stayed within STAY_RADIUS; else None

    @property
    def hold(self) -> bool:
        return self.departure > self.arrival

    @property
    def reached(self) -> bool:
        return self.closest <= REACHED_RADIUS


def timing(motion, timeline, window: float = TIMING_WINDOW) -> list[PointTiming]:
    """Each control point: when the hips pass closest to it, against its authored arrival; a stop
    (a hold, or an open path's end): when they first come within HOLD_RADIUS (or ARRIVAL_SLACK of
    their closest), against when the authored path first comes as near. Searched from `window` s
    before the arrival to `window` s after the departure."""
    hips = motion.positions[:, HIPS, :2]
    t = motion.times
    results = []
    schedule = timeline.schedule
    for point in schedule:
        where = timeline.positions[point.index, :2]
        mask = (t >= point.arrival - window) & (t <= point.departure + window)
        if not np.any(mask):
            mask = np.abs(t - point.arrival) == np.abs(t - point.arrival).min()
        frames = np.flatnonzero(mask)
        distance = np.linalg.norm(hips[frames] - where, axis=-1)
        closest = float(distance.min())
        hold = point.departure > point.arrival
        # An open path's last point is a stop too: a wolf standing there creeps ever closer,
        # so its closest approach says nothing about when it arrived.
        if hold or (not timeline.cyclic and point is schedule[-1]):
            near = max(HOLD_RADIUS, closest + ARRIVAL_SLACK)
            passed = float(t[frames[np.argmax(distance <= near)]])
            # The authored path, slowing into the stop, comes that near before its arrival too:
            # the error is against that instant, so following the path exactly scores zero.
            authored = np.linalg.norm(timeline.sample(t[frames]).position[:, :2] - where, axis=-1)
            error = passed - float(t[frames[np.argmax(authored <= near)]])
        else:
            passed = float(t[frames[np.argmin(distance)]])
            error = passed - point.arrival
        stay = None
        if hold:
            during = (t >= point.arrival) & (t <= point.departure)
            stay = float(np.mean(np.linalg.norm(hips[during] - where, axis=-1) <= STAY_RADIUS)) if np.any(during) else 0.0
        results.append(PointTiming(point.index, point.arrival, point.departure, passed, error, closest, stay))
    return results


# --- foot sliding ------------------------------------------------------------------------------

@dataclass
class FootSliding:
    per_frame: np.ndarray    # (F, 4) m/s per paw site (frame 0 copies frame 1), order skeleton.CONTACT_SITES
    locomotion: np.ndarray   # (F,) bool: the root moves faster than LOCOMOTION_SPEED
    per_paw: np.ndarray      # (4,) mean over locomotion frames
    total: float             # sum over the paws of the means: the thesis's figure (m/s)

    @property
    def summed(self) -> np.ndarray:
        return self.per_frame.sum(axis=1)


def sliding(sites: np.ndarray, fps: float, heights: np.ndarray, height: float = SLIDING_HEIGHT) -> np.ndarray:
    """(F, S) the thesis's sliding per site: |v_horizontal| * (2 - 2^clamp(h / H, 0, 1)).

    sites (F, S, 3) Blender positions (horizontal = x, y); heights (F, S) above the ground.
    Velocities are backward differences; frame 0 copies frame 1."""
    s = ground_speed(sites, fps) * (2.0 - 2.0 ** np.clip(heights / height, 0.0, 1.0))
    if len(s) > 1:
        s[0] = s[1]  # frame 0 copies frame 1's sliding, its height included
    return s


def ground_speed(sites: np.ndarray, fps: float) -> np.ndarray:
    """(F, S) horizontal speed of sites (F, S, 3, Blender positions): backward differences, frame
    0 copies frame 1."""
    v = np.linalg.norm(np.diff(sites[..., :2], axis=0), axis=-1) * fps
    return np.concatenate([v[:1], v]) if len(v) else np.zeros(sites.shape[:-1])


def foot_sliding(motion, ground_height=None, speed: float = LOCOMOTION_SPEED) -> FootSliding:
    """The thesis's foot-sliding metric over the four paw end sites of a Motion."""
    sites = motion.positions[:, PAW_SITES]
    per_frame = sliding(sites, motion.fps, heights_above_ground(sites, motion.root_position, ground_height))
    locomotion = root_speed(motion) > speed
    per_paw = per_frame[locomotion].mean(axis=0) if np.any(locomotion) else np.zeros(len(PAW_SITES))
    return FootSliding(per_frame, locomotion, per_paw, float(per_paw.sum()))


@dataclass
class BinnedSliding:
    edges: tuple             # deg/s bin edges
    counts: np.ndarray       # (B,) frames per bin
    mean: np.ndarray         # (B,) mean summed sliding per bin (NaN where empty)


def sliding_by_turning(summed: np.ndarray, turning: np.ndarray, mask: np.ndarray, edges=TURN_BINS) -> BinnedSliding:
    """Mean summed sliding (F,) over `mask`ed frames, binned by turning speed (F,) in deg/s."""
    edges = tuple(edges)
    which = np.digitize(turning, edges[1:-1])
    counts = np.array([np.sum(mask & (which == b)) for b in range(len(edges) - 1)])
    mean = np.array([summed[mask & (which == b)].mean() if c else np.nan for b, c in enumerate(counts)])
    return BinnedSliding(edges, counts, mean)


def merge_bins(parts: list[BinnedSliding]) -> BinnedSliding:
    """Frame-weighted merge of binned sliding from several motions (same edges)."""
    counts = np.sum([p.counts for p in parts], axis=0)
    sums = np.sum([np.nan_to_num(p.mean) * p.counts for p in parts], axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return BinnedSliding(parts[0].edges, counts, mean)


# --- planted paws ------------------------------------------------------------------------------

PLANTED_SPEED = 0.25   # m/s: a paw end site slower than this over the ground ...
PLANTED_HEIGHT = 0.05  # m: ... and lower than this above it stands (the mocap's standing paw sites: 95 % under 4.1 cm)
SPEED_BINS = (0.3, 1.2, 2.0, 2.8, 4.0, np.inf)  # m/s of the root: slow walk, walk, trot, fast trot, canter
GAIT_BINS = {"walk": 1, "trot": 2}  # the bins of SPEED_BINS the goals name


def planted(sites: np.ndarray, fps: float, heights: np.ndarray) -> np.ndarray:
    """(F, S) bool: the paw end sites (F, S, 3, Blender positions; heights (F, S) above the
    ground) that stand: slower than PLANTED_SPEED over the ground (backward differences, frame 0
    copies frame 1) and lower than PLANTED_HEIGHT. A paw hovering a few centimetres up does not."""
    return (ground_speed(sites, fps) < PLANTED_SPEED) & (heights < PLANTED_HEIGHT)


@dataclass
class PlantedShare:
    edges: tuple             # m/s root speed bin edges
    counts: np.ndarray       # (B,) frames per bin
    share: np.ndarray        # (B, 4) share of the bin's frames each paw stands (NaN where empty)

    def ratio(self, reference: "PlantedShare") -> np.ndarray:
        """(B, 4) each paw's planted share per bin over the reference's."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.share / reference.share


def means_by_speed(values: np.ndarray, speed: np.ndarray, edges=SPEED_BINS) -> tuple[np.ndarray, np.ndarray]:
    """(B,) frames per root speed bin and (B, K) the mean of `values` (F, K) over them (NaN where
    a bin is empty), binned by the root speed (F,) in m/s; frames slower than the first edge are
    left out."""
    which = np.digitize(speed, edges) - 1  # -1: below the first edge
    counts = np.array([np.sum(which == b) for b in range(len(edges) - 1)])
    means = np.array([values[which == b].mean(axis=0) if c else np.full(values.shape[1], np.nan)
                      for b, c in enumerate(counts)])
    return counts, means


def planted_by_speed(standing: np.ndarray, speed: np.ndarray, edges=SPEED_BINS) -> PlantedShare:
    """Share of frames each paw stands (`planted`, (F, 4)), binned by root speed (`means_by_speed`)."""
    edges = tuple(edges)
    return PlantedShare(edges, *means_by_speed(standing, speed, edges))


def motion_planted_by_speed(motion, ground_height=None) -> PlantedShare:
    """`planted_by_speed` of a Motion's four paws by its root's speed."""
    sites = motion.positions[:, PAW_SITES]
    return planted_by_speed(planted(sites, motion.fps, heights_above_ground(sites, motion.root_position, ground_height)),
                            root_speed(motion))


def json_numbers(values: np.ndarray) -> list:
    """An array as nested JSON lists of floats, None where it is not finite (an empty bin)."""
    return [json_numbers(v) for v in values] if np.ndim(values) > 1 else \
        [None if not np.isfinite(v) else float(v) for v in values]


def merge_planted(parts: list[PlantedShare]) -> PlantedShare:
    """Frame-weighted merge of several motions' planted shares (same edges)."""
    counts = np.sum([p.counts for p in parts], axis=0)
    sums = np.sum([np.nan_to_num(p.share) * p.counts[:, None] for p in parts], axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], np.nan)
    return PlantedShare(parts[0].edges, counts, share)


# --- smoothness and rigidity -------------------------------------------------------------------

# The jitter's root speed bins: SPEED_BINS and one for standing, as the paths stop, sit and lie.
JITTER_SPEED_BINS = (0.0,) + SPEED_BINS


def acceleration_energy(positions: np.ndarray, fps: float) -> np.ndarray:
    """(F - 2,) squared joint acceleration (m^2/s^4) at frames 1 .. F - 2: |p[f+1] - 2 p[f] +
    p[f-1]|^2 fps^4, averaged over the joints of positions (F, J, 3)."""
    a = np.diff(positions, 2, axis=0) * fps * fps
    return np.sum(a * a, axis=-1).mean(axis=-1)


def jitter(positions: np.ndarray, fps: float, mask: np.ndarray | None = None) -> float:
    """Mean squared joint acceleration (m^2/s^4), `acceleration_energy` averaged over frames
    (frames where `mask` (F,) holds, if given)."""
    if len(positions) < 3:
        return 0.0
    energy = acceleration_energy(positions, fps)
    if mask is not None:
        energy = energy[np.asarray(mask)[1:-1]]
    return float(energy.mean()) if len(energy) else 0.0


def jitter_by_speed(positions: np.ndarray, fps: float, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B,) frames and (B,) mean `acceleration_energy` in each of JITTER_SPEED_BINS of the root
    speed (F,) in m/s (NaN where a bin is empty)."""
    if len(positions) < 3:
        return np.zeros(len(JITTER_SPEED_BINS) - 1, int), np.full(len(JITTER_SPEED_BINS) - 1, np.nan)
    counts, means = means_by_speed(acceleration_energy(positions, fps)[:, None], speed[1:-1], JITTER_SPEED_BINS)
    return counts, means[:, 0]


def jitter_at_speeds(reference: np.ndarray, counts: np.ndarray) -> float:
    """A reference's jitter (B,) by JITTER_SPEED_BINS (the real dog's) at the speeds of a motion
    with `counts` (B,) frames in those bins: its bins' jitter weighted by the motion's frames,
    over the bins the reference has. NaN when they share none."""
    reference, counts = np.asarray(reference, float), np.asarray(counts, float)
    known = np.isfinite(reference) & (counts > 0)
    return float(reference[known] @ counts[known] / counts[known].sum()) if known.any() else np.nan


def bone_length_error(positions: np.ndarray) -> float:
    """Largest deviation (m) of any bone's length in any frame from the skeleton's."""
    child = np.arange(1, skeleton.NUM_BONES)
    lengths = np.linalg.norm(positions[:, child] - positions[:, skeleton.PARENTS[child]], axis=-1)
    return float(np.abs(lengths - skeleton.bone_lengths()[child]).max())


# --- style fidelity ----------------------------------------------------------------------------

@dataclass
class StyleCheck:
    style: str
    start: float             # s: the interval checked (the holds in the window where the style is asked for)
    end: float
    passed: bool
    measured: float          # the figure the criterion compares (see `criterion`)
    required: float
    criterion: str


# Per style: what "performed" means (DESIGN.md "Quality"), as (description, threshold, kind).
STYLE_CRITERIA = {
    "sit": "share of the hold with the hips below 0.25 m",
    "lie": "share of the hold with the hips below 0.25 m and the chest below 0.20 m",
    "stand": "share of the hold with both front paws above 0.25 m",
    "jump": "longest time (s) with all four paws above 0.05 m",
    "eat": "share of the hold with the head below 0.15 m",
    "hydrate": "share of the hold with a hind paw above 0.15 m",
    "sneak": "median hips height (m) while moving",
}
STYLE_REQUIRED = {"sit": 0.6, "lie": 0.6, "stand": 0.3, "jump": 3 / 60, "eat": 0.4, "hydrate": 0.4, "sneak": 0.40}


def _style_intervals(timeline, times: np.ndarray, style: str) -> list[tuple[float, float, np.ndarray]]:
    """Where `style` is asked for: runs of frames with authored weight >= STYLE_WINDOW; each run
    narrows to the holds inside it when it has any. (start, end, frame mask) per interval."""
    weight = timeline.sample(times).styles[:, STYLE_INDEX[style]] >= STYLE_WINDOW
    edges = np.flatnonzero(np.diff(np.concatenate([[0], weight.astype(int), [0]])))
    intervals = []
    for a, b in zip(edges[0::2], edges[1::2]):
        t0, t1 = times[a], times[b - 1]
        holds = [(p.arrival, p.departure) for p in timeline.schedule
                 if p.departure > p.arrival and p.departure > t0 and p.arrival < t1]
        if holds:
            mask = np.zeros(len(times), bool)
            for h0, h1 in holds:
                mask |= (times >= h0) & (times <= h1)
            t0, t1 = min(h[0] for h in holds), max(h[1] for h in holds)
        else:
            mask = (times >= t0) & (times <= t1)
        intervals.append((float(t0), float(t1), mask))
    return intervals


def _longest_run(flags: np.ndarray) -> int:
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def style_measure(style: str, heights: np.ndarray, moving: np.ndarray, fps: float) -> float:
    """The figure `STYLE_CRITERIA[style]` describes, over the frames given: heights (F, 27)
    above the ground, moving (F,) bool."""
    if style == "sit":
        return float(np.mean(heights[:, HIPS] < 0.25))
    if style == "lie":
        return float(np.mean((heights[:, HIPS] < 0.25) & (heights[:, CHEST] < 0.20)))
    if style == "stand":
        return float(np.mean(np.all(heights[:, FRONT_SITES] > 0.25, axis=1)))
    if style == "jump":
        return _longest_run(np.all(heights[:, PAW_SITES] > 0.05, axis=1)) / fps
    if style == "eat":
        return float(np.mean(heights[:, HEAD_SITE] < 0.15))
    if style == "hydrate":
        return float(np.mean(np.any(heights[:, HIND_SITES] > 0.15, axis=1)))
    if style == "sneak":
        hips = heights[moving, HIPS] if np.any(moving) else heights[:, HIPS]
        return float(np.median(hips))
    raise ValueError(f"no fidelity check for style '{style}'")


def style_checks(motion, timeline, ground_height=None, styles=tuple(STYLE_CRITERIA)) -> list[StyleCheck]:
    """Every interval where the timeline asks for one of `styles`, checked (DESIGN.md "Quality")."""
    heights = heights_above_ground(motion.positions, motion.root_position, ground_height)
    moving = root_speed(motion) > 0.2
    checks = []
    for style in styles:
        for t0, t1, mask in _style_intervals(timeline, motion.times, style):
            if style == "jump":  # take-off and landing may fall just outside the authored peak
                mask = (motion.times >= t0 - 0.5) & (motion.times <= t1 + 0.5)
            measured = style_measure(style, heights[mask], moving[mask], motion.fps)
            required = STYLE_REQUIRED[style]
            passed = measured < required if style == "sneak" else measured >= required
            checks.append(StyleCheck(style, t0, t1, bool(passed), measured, required, STYLE_CRITERIA[style]))
    return checks
