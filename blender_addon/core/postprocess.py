"""Post-processing of a rolled-out motion: paws locked while in contact, the body on the terrain.

Runs after the rollout on the recorded poses only; nothing here feeds back into the network
state (DESIGN.md "Run-time loop"). Batched over frames, in the network frame (Y up, metres,
`axes`); the ground is given in Blender's terms, as a height function h(x, y) -> z on Blender
world coordinates, and converted here through `axes` alone.

1. Terrain (only with a height function). The network knows flat ground only: the rollout lifts
   it onto the authored path's height. Here the whole skeleton is lifted by the terrain under the
   hips instead, the pelvis and the spine pitch (half each, as the reference's 0.5 slerps) so the
   neck keeps its height above the ground under it, and every paw keeps its height above the
   ground under itself (swinging paws clear bumps, planted ones stand on the slope).
2. Foot locking (`lock_paws`). Each paw's contact (the predicted one, or 1 while the paw is
   within `touch_height` of the ground: the network's paws skid along the ground faster than
   its contact rule allows, and those are the paws that must hold still) is smoothed (a short centred moving
   average) and thresholded with hysteresis. While it is high the paw end site is locked, on the
   ground height there (keeping its touch-down clearance up to `lock_clearance`). The bake is
   offline, so the locking looks ahead: a paw starts landing `land_before` before its contact
   rises, following its animated path while it decelerates evenly to a stop (the lock is where
   that stop ends) and its height eases down onto the lock: the network's paws tend to skid in
   low and fast, and this sets them down instead. When the contact falls the paw blends back to
   the animation over `release` (smoothstep), lifting over the gap; when the animated paw runs
   `max_drift` away from a lock or the leg would overstretch while the contact is still high,
   the paw steps (an arc) to where the animated paw will be and locks again there. Every
   transition keeps the paw's position and velocity continuous.
3. The legs reach their targets with the analytic IK of `ik.solve_leg` (the paw keeps its
   animated rotation). Joints only turn, so the skeleton stays rigid: the result is rebuilt by
   forward kinematics with `skeleton.OFFSETS`, exactly reproducible by a rig.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import axes, ik, skeleton
from .rotations import make_continuous, matrix_from_quat, quat_from_matrix
from .smoothing import gaussian_smooth

NECK = skeleton.BONE_INDEX["Neck"]
SPINE = skeleton.BONE_INDEX["Spine"]
UP = np.array([0.0, 1.0, 0.0])
SITES = skeleton.CONTACT_SITES
SITE_INDICES = skeleton.CONTACT_INDICES


# Per leg: its first joint (the shoulder blade's pivot, the thigh), the paw joint, and the reach
# between them along the bones (a front leg's shoulder blade swings to lend its length).
LEG_UPPER = np.array([ik.LEG_CHAINS[s][0] for s in SITES])
LEG_PAW = np.array([ik.LEG_CHAINS[s][-2] for s in SITES])
LEG_REACH = np.array([float(sum(np.linalg.norm(skeleton.OFFSETS[j]) for j in ik.LEG_CHAINS[s][1:-1]))
                      for s in SITES])


@dataclass(frozen=True)
class Settings:
    """Post-processing parameters (seconds, metres)."""
    contact_on: float = 0.5          # smoothed contact above this locks a paw ...
    contact_off: float = 0.3         # ... and below this releases it (hysteresis)
    contact_smoothing: float = 5 / 60  # centred moving-average window of the contact signal
    land_before: float = 10 / 60     # a landing paw starts to settle this long before its contact rises ...
    lock_in: float = 1 / 60          # ... and comes to rest on its lock this long after
    release: float = 18 / 60         # a lock releases (or steps on) over this long, lifting over the gap:
    step_rise: float = 0.5           # the step's height per metre of gap ...
    step_height: float = 0.05        # ... up to this
    max_drift: float = 0.2           # a locked paw steps on when the animated one is this far away (horizontally)
    max_stretch: float = 0.88        # ... or when its leg would stretch beyond this share of its reach
    step_min_extension: float = 0.6  # no step arc for a leg folded tighter than this share (sitting, lying)
    lock_clearance: float = 0.025    # a locked paw keeps its touch-down height above ground up to this
    # A paw this low (fully below touch_height - touch_ramp) touches the ground whatever the
    # predicted contact says: the network's paws skid along the ground, too fast for its contact rule.
    touch_height: float = 0.03
    touch_ramp: float = 0.01
    terrain_smoothing: float = 3 / 60  # Gaussian sigma (s) of the body's lift and pitch over time
    pelvis_share: float = 0.5        # share of the terrain pitch the pelvis takes (the spine the rest)
    ik_softness: float = 0.05        # share of a leg's reach over which targets near full stretch ease in


DEFAULT_SETTINGS = Settings()


def lookahead_frames(fps: float = 60.0, settings: Settings = DEFAULT_SETTINGS) -> int:
    """How far ahead of a frame the pass reads its inputs: a frame's result depends on the input
    frames up to this many after it (and on those before it), and on nothing later. The paw locks
    read `release` ahead (where a step lands), the contact `land_before` plus the smoothing's half
    width ahead (a landing), the landing's stop half its length ahead; the terrain's two Gaussian
    passes (lift, then pitch) each reach their radius."""
    before = max(int(round(settings.land_before * fps)), 0)
    settle = max(int(round(settings.lock_in * fps)), 1)
    release = max(int(round(settings.release * fps)), 1)
    width = max(1, int(round(settings.contact_smoothing * fps)))
    lock = max(release, before + width - 1 - width // 2, int(np.ceil(0.5 * (settle + before))) + 1)
    sigma = settings.terrain_smoothing * fps
    radius = int(np.ceil(3 * sigma)) if sigma > 0 else 0
    return lock + 2 * radius


POST_LOOKAHEAD = lookahead_frames()  # 36 frames at 60 Hz (18 on flat ground)


@dataclass
class Result:
    """The processed pose (network frame) and what the locking did."""
    positions: np.ndarray      # (F, 27, 3)
    rotations: np.ndarray      # (F, 27, 3, 3)
    root_position: np.ndarray  # (F, 3): on the terrain under the root where a height function is given
    lock_weight: np.ndarray    # (F, 4): 1 = locked, 0 = as animated, between: easing in or out
    targets: np.ndarray        # (F, 4, 3): where each paw end site was sent
    ground: np.ndarray = field(default=None)  # (F, 4) ground height under each paw target
    reused: int = 0            # the first frames, taken from `post_process`'s `previous` as they were
    lock_states: dict = field(default_factory=dict)  # frame -> each paw's lock state entering it (`lock_paws`)


# --- ground ------------------------------------------------------------------------------------

def network_ground(ground_height):
    """The Blender height function h(x, y) -> z as a function of network ground points
    (..., 2) (x, z) -> network heights (...,); NaN where it has no ground."""
    if ground_height is None:
        return None

    def height(xz: np.ndarray) -> np.ndarray:
        xz = np.asarray(xz, dtype=np.float64)
        xy = axes.ground_to_blender(xz.reshape(-1, 2))
        z = np.asarray(ground_height(xy[:, 0], xy[:, 1]), dtype=np.float64).reshape(-1)
        return z.reshape(xz.shape[:-1])
    return height


def _fill(values: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(values), values, fallback)


def smooth_contacts(contacts: np.ndarray, fps: float, settings: Settings = DEFAULT_SETTINGS) -> np.ndarray:
    """(F, 4) the contact signal through a centred moving average (edges repeat)."""
    width = max(1, int(round(settings.contact_smoothing * fps)))
    if width <= 1:
        return np.asarray(contacts, dtype=np.float64)
    half = width // 2
    padded = np.concatenate([np.repeat(contacts[:1], half, 0), contacts, np.repeat(contacts[-1:], width - 1 - half, 0)])
    cum = np.cumsum(np.concatenate([np.zeros((1,) + contacts.shape[1:]), padded]), axis=0)
    return (cum[width:] - cum[:-width]) / width


def touching(sites: np.ndarray, ground: np.ndarray, settings: Settings = DEFAULT_SETTINGS) -> np.ndarray:
    """(F, 4) in [0, 1]: how surely each paw site (F, 4, 3) touches the ground (F, 4) by its
    height above it alone."""
    return np.clip((settings.touch_height - (sites[..., 1] - ground)) / settings.touch_ramp, 0.0, 1.0)


def _smoothstep(x: float) -> float:
    return x * x * (3.0 - 2.0 * x)


def _hysteresis(signal: np.ndarray, on: float, off: float) -> np.ndarray:
    """(F, K) bool: True from where `signal` rises above `on` until it falls below `off`."""
    state = np.zeros(signal.shape, dtype=bool)
    for k, column in enumerate(signal.T.tolist()):
        current, out = False, []
        for value in column:
            current = True if value > on else (False if value < off else current)
            out.append(current)
        state[:, k] = out
    return state


# --- terrain -----------------------------------------------------------------------------------

def _follow_terrain(positions, rotations, root_position, height, fps, settings):
    """Lift and pitch the body onto the terrain; returns the new pose, root and each paw site's
    target on the terrain (F, 4, 3) with the ground under it (F, 4)."""
    base = root_position[:, 1]
    hips_ground = _fill(height(positions[:, skeleton.ROOT, [0, 2]]), base)
    sigma = settings.terrain_smoothing * fps
    lift = gaussian_smooth(hips_ground - base, sigma)
    clearance = positions[:, SITE_INDICES, 1] - base[:, None]  # paw heights above the network's ground

    pos, rot = ik.translate(positions, rotations, lift[:, None] * UP)
    neck_ground = _fill(height(pos[:, NECK, [0, 2]]), hips_ground)
    rise = gaussian_smooth(neck_ground - hips_ground, sigma)
    hips = pos[:, skeleton.ROOT]
    goal = pos[:, NECK] - hips + rise[:, None] * UP  # the neck keeps its height above its own ground
    pos, rot = ik.rotate_joint(pos, rot, skeleton.ROOT, ik.swing(pos[:, NECK] - hips, goal, settings.pelvis_share))
    pos, rot = ik.rotate_joint(pos, rot, SPINE, ik.swing(pos[:, NECK] - hips, goal))

    sites = pos[:, SITE_INDICES].copy()
    ground = _fill(height(sites[..., [0, 2]]), (base + lift)[:, None])
    sites[..., 1] = ground + clearance
    root = root_position.copy()
    root[:, 1] = base + lift
    return pos, rot, root, sites, ground


# --- foot locking ------------------------------------------------------------------------------

FREE, LANDING, LOCKED, STEPPING, RELEASING = range(5)


LOCK_STATE_EVERY = 30  # frames between the lock states a pass keeps, to resume from


def lock_paws(animated: np.ndarray, ground: np.ndarray, contacts: np.ndarray, upper: np.ndarray,
              paw_offset: np.ndarray, fps: float, settings: Settings = DEFAULT_SETTINGS,
              previous: Result | None = None, resume: int = 0) -> tuple[np.ndarray, np.ndarray, dict]:
    """Where each paw end site goes: (targets (F, 4, 3), lock weights (F, 4): 1 locked, 0 as
    animated, between: landing, stepping or releasing; the lock states entering every
    LOCK_STATE_EVERY-th frame). previous, resume: a pass over inputs equal to these before frame
    `resume` + the look-ahead (`lookahead_frames`); the pass resumes from its last lock state at or
    before `resume`, the frames before it taken from it.

    animated (F, 4, 3): the paw sites as animated (after the terrain pass); ground (F, 4): the
    ground height under them; contacts (F, 4): the predicted contact; upper (F, 4, 3): each leg's
    first joint (shoulder, thigh) and paw_offset (F, 4, 3): site minus paw joint as animated, for
    the reach check. A sequential pass per paw (a few float operations per frame), looking ahead
    where the bake's being offline helps:

    - FREE -> LANDING a few frames before the contact rises (or when it does): the paw follows its
      animated path decelerating evenly to a stop, its height easing down onto the lock;
    - LANDING -> LOCKED: the paw stays on the lock;
    - LOCKED -> RELEASING when the contact falls: the paw blends back to the animation over
      `release`, lifting off as animated;
    - LOCKED -> STEPPING when the animated paw has run `max_drift` away or the leg would
      overstretch while the contact is still high: the paw steps (an arc) to where the animated
      paw will be at the end of the step and locks there.
    """
    frames = len(animated)
    smoothed = smooth_contacts(contacts, fps, settings)
    on_state = _hysteresis(smoothed, settings.contact_on, settings.contact_off)
    rising = (on_state & ~np.roll(on_state, 1, axis=0)).tolist()  # the frames each contact turns on
    on_state = on_state.tolist()
    before = max(int(round(settings.land_before * fps)), 0)
    settle = max(int(round(settings.lock_in * fps)), 1)
    release = max(int(round(settings.release * fps)), 1)
    targets = animated.copy()
    weights = np.zeros((frames, len(SITES)))
    first = 0
    if previous is not None:
        first = max((t for t in previous.lock_states if t <= min(resume, frames - 1)), default=0)
    states = {t: list(paws) for t, paws in (previous.lock_states.items() if first else ()) if t <= first}
    if first:
        targets[:first], weights[:first] = previous.targets[:first], previous.lock_weight[:first]
    anim = animated.tolist()
    clear = (np.clip(animated[..., 1] - ground, 0.0, settings.lock_clearance) + ground).tolist()
    paw_goal = (upper + paw_offset).tolist()  # lock - paw_goal = paw joint target - upper joint
    extension = (np.linalg.norm(animated - paw_offset - upper, axis=-1) / LEG_REACH).tolist()
    drift2 = settings.max_drift ** 2

    def at(t: float, k: int, table) -> tuple:
        """table[t][k] at a fractional frame t (linear), clamped to the motion."""
        t = min(max(t, 0.0), frames - 1.0)
        i0 = int(t)
        f = t - i0
        a, b = table[i0][k], table[min(i0 + 1, frames - 1)][k]
        return tuple(x * (1 - f) + y * f for x, y in zip(a, b)) if isinstance(a, list) else a * (1 - f) + b * f

    for k in range(len(SITES)):
        reach2 = (settings.max_stretch * LEG_REACH[k]) ** 2
        state, since = FREE, 0       # the phase and the frame it began
        lock = start = (0.0, 0.0, 0.0)
        y_from = y_rate = arc = 0.0
        land, follow = settle, True
        vx = vz = 0.0
        if first:
            state, since, lock, start, y_from, y_rate, arc, land, follow, vx, vz = states[first][k]
        out_t, out_w = targets[:, k], weights[:, k]
        for t in range(first, frames):
            if t % LOCK_STATE_EVERY == 0:
                states.setdefault(t, [None] * len(SITES))[k] = (state, since, lock, start, y_from, y_rate, arc,
                                                                land, follow, vx, vz)
            on = on_state[t][k]
            ax, ay, az = anim[t][k]
            soon = before and t + before < frames and rising[t + before][k]
            if (state == FREE and (on or soon)) or (state == RELEASING and (soon or rising[t][k])):
                # A free paw whose contact is already high has landed: it only settles.
                land = settle if state == FREE and on and not soon else settle + before
                # Offline the future is known: the lock lies where the paw, decelerating evenly along
                # its animated path, comes to rest (half the landing time further along it).
                follow = state == FREE  # mid-release, the paw lands from where it is, as it moves
                if not follow:
                    ax, ay, az = out_t[t - 1].tolist()
                    vx, _, vz = out_t[t - 1] - out_t[t - 2] if t > 1 else (0.0, 0.0, 0.0)
                ahead = t + 0.5 * land
                lx, _, lz = at(ahead, k, anim)
                # Its height: the animated paw's above the ground where the contact rises (the
                # network's touch-down), up to `lock_clearance`.
                touch = min(t + (before if soon else 0), frames - 1)
                lock, start = (lx, clear[touch][k], lz), (ax, ay, az)
                y_from, y_rate = ay, min(ay - anim[max(t - 1, 0)][k][1], 0.0)
                if not follow and t > 1:
                    y_rate = float(out_t[t - 1, 1] - out_t[t - 2, 1])
                state, since = LANDING, t
            elif state == LANDING and t - since >= land:
                state, since = LOCKED, t
            elif state == STEPPING and t - since >= release:
                state, since = LOCKED, t
            if state == LOCKED:
                lx, ly, lz = lock
                rx, ry, rz = paw_goal[t][k]
                far = (ax - lx) ** 2 + (az - lz) ** 2 > drift2
                out_of_reach = (rx - lx) ** 2 + (ry - ly) ** 2 + (rz - lz) ** 2 > reach2
                if not on:
                    state, since = RELEASING, t
                    arc = 0.0
                elif far or out_of_reach:  # step to where the animated paw will be, and lock there
                    end = min(t + release, frames - 1)
                    start, lock = lock, (anim[end][k][0], clear[end][k], anim[end][k][2])
                    arc = min(settings.step_height, settings.step_rise * ((lock[0] - start[0]) ** 2
                                                                          + (lock[2] - start[2]) ** 2) ** 0.5)
                    state, since = STEPPING, t
            elif state == RELEASING and t - since >= release:
                state = FREE

            if state == LANDING:
                # Along the animated path, decelerating evenly to a stop on the lock, while the
                # height eases from the animated one (and its rate) down onto the lock's: the paw
                # comes down onto its lock instead of skidding in low.
                u = t - since
                if follow:
                    span, r = land, u / land
                    px, _, pz = at(since + u - u * u / (2.0 * land), k, anim)
                else:  # a cubic from the paw's place and velocity (the frame before) to rest on the lock
                    span, r = land + 1, (u + 1) / (land + 1)
                h0, h1, h2 = 2 * r ** 3 - 3 * r * r + 1, (r ** 3 - 2 * r * r + r) * span, 3 * r * r - 2 * r ** 3
                if not follow:
                    px, pz = h0 * start[0] + h1 * vx + h2 * lock[0], h0 * start[2] + h1 * vz + h2 * lock[2]
                y = h0 * y_from + h1 * y_rate + h2 * lock[1]
                out_t[t] = (px, max(y, lock[1]), pz)
                out_w[t] = _smoothstep(r)
            elif state == LOCKED:
                out_t[t] = lock
                out_w[t] = 1.0
            elif state == STEPPING:
                r = (t - since) / release
                e = _smoothstep(r)
                out_t[t] = tuple(a + e * (b - a) for a, b in zip(start, lock))
                out_t[t, 1] += arc * 4.0 * r * (1.0 - r)
                out_w[t] = 1.0 - 0.5 * 4.0 * r * (1.0 - r)
            elif state == RELEASING:
                e = _smoothstep(1.0 - (t - since) / release)  # 1 -> 0
                lx, ly, lz = lock
                y = ay + e * e * (ly - ay)  # the height rejoins the animation sooner than the place
                # Lift off, stepping over the gap (not for a leg folded under a sitting or lying body).
                fold = min(max((extension[t][k] - settings.step_min_extension) / 0.1 + 0.5, 0.0), 1.0)
                if fold > 0.0:
                    gap = ((ax - lx) ** 2 + (az - lz) ** 2) ** 0.5
                    y += fold * min(settings.step_height, settings.step_rise * gap) * 4.0 * e * (1.0 - e)
                out_t[t] = (ax + e * (lx - ax), y, az + e * (lz - az))
                out_w[t] = e
    return targets, weights, states


# --- the whole pass ----------------------------------------------------------------------------

def post_process(positions: np.ndarray, rotations: np.ndarray, contacts: np.ndarray, root_position: np.ndarray,
                 fps: float = 60.0, ground_height=None, settings: Settings = DEFAULT_SETTINGS,
                 previous: Result | None = None, first_changed: int = 0) -> Result:
    """Post-process one character's motion in the network frame.

    positions (F, 27, 3), rotations (F, 27, 3, 3): an FK-consistent pose per frame; contacts
    (F, 4) in [0, 1] (order skeleton.CONTACT_SITES); root_position (F, 3): the root on the
    ground (its y is the ground height the rollout used); ground_height: None (the ground is the
    root's height) or a Blender height function h(x, y) -> z, vectorised over arrays, NaN where
    there is no ground (then the root's height stands in).

    previous: this pass's result on a motion equal to this one (and the same ground) before frame
    `first_changed`: the paws' locks look ahead at most `lookahead_frames`, so the frames before
    first_changed - lookahead come out as in `previous`, and their legs are taken from it rather
    than solved again (the live preview's refresh after an edit late in a long path).
    """
    positions = np.asarray(positions, dtype=np.float64)
    rotations = np.asarray(rotations, dtype=np.float64)
    root_position = np.asarray(root_position, dtype=np.float64)
    height = network_ground(ground_height)
    if height is not None:
        pos, rot, root, animated, ground = _follow_terrain(positions, rotations, root_position, height, fps, settings)
    else:
        pos, rot, root = positions.copy(), rotations.copy(), root_position.copy()
        animated = pos[:, SITE_INDICES].copy()
        ground = np.repeat(root[:, 1:2], len(SITES), axis=1)
    contacts = np.maximum(np.asarray(contacts, dtype=np.float64), touching(animated, ground, settings))
    kept = 0 if previous is None else min(max(first_changed - lookahead_frames(fps, settings), 0), len(pos))
    targets, weights, lock_states = lock_paws(animated, ground, contacts, pos[:, LEG_UPPER],
                                              pos[:, SITE_INDICES] - pos[:, LEG_PAW], fps, settings, previous, kept)
    for k, site in enumerate(SITES):
        # Flat ground: only frames with a lock move; on terrain every paw follows the ground.
        moved = (weights[kept:, k] > 0) | np.any(targets[kept:, k] != animated[kept:, k], axis=-1)
        frames = kept + (np.flatnonzero(moved) if height is None else np.arange(len(moved)))
        if not len(frames):
            continue
        p, r = ik.solve_leg(pos[frames], rot[frames], site, targets[frames, k], softness=settings.ik_softness)
        pos[frames], rot[frames] = p, r
    # Rebuild the joints from the rotations: exactly rigid with the skeleton's offsets.
    pos, rot = skeleton.rigid_pose(pos[kept:, skeleton.ROOT], rot[kept:])
    if kept:
        pos, rot = np.concatenate([previous.positions[:kept], pos]), np.concatenate([previous.rotations[:kept], rot])
    return Result(pos, rot, root, weights, targets, ground, kept, lock_states)


def post_process_motion(motion, ground_height=None, settings: Settings = DEFAULT_SETTINGS):
    """`post_process` on a rollout's `Motion` (Blender coordinates); returns a new Motion
    (contacts, times and the root's facing unchanged). Use it on motion synthesised with
    post_process=False; at 60 fps it gives what synthesize(post_process=True) gives."""
    result = post_process(axes.to_network(motion.positions), axes.rotations_to_network(matrix_from_quat(motion.rotations)),
                          motion.contacts, axes.to_network(motion.root_position), motion.fps, ground_height, settings)
    return replace(motion, positions=axes.to_blender(result.positions),
                   rotations=make_continuous(quat_from_matrix(axes.rotations_to_blender(result.rotations))),
                   root_position=axes.to_blender(result.root_position))
