"""Synthetic sneak, eat and hydrate motion: IK style poses laid over mocap segments.

The dog mocap has no sneaking, eating or leg-raising, so the thesis (REFERENCE_IMPL.md
§6.5) made them with IK on top of walking and idle frames. We follow its poses,
with its flaws fixed:
- the style fades in and out (intensity ramps 0 -> 1 -> 0 over 0.3-0.5 s) and the
  labels ramp with it, so the network sees transitions; the reference applied
  the pose only on frames labelled exactly 1 and left the transitions raw;
- only positions/rotations are written, consistently with forward kinematics and
  unchanged bone lengths; velocities are differentiated later from the positions,
  so they are no longer the raw mocap's;
- tilts turn about anatomical axes of the root frame (lateral for a nod, up for a
  turn), not about whichever local axis a bone happened to have in Unity; the
  reference's "pitch" of the hydrate hips is about the body's long axis, i.e. a
  roll onto the standing legs, and is made one;
- the floor is the one under the dog's paws (some clips stand it on a platform),
  and a segment whose kept paws IK cannot hold, or that would push a joint
  through the floor, is left out instead of teaching sliding or sinking.

Each `*_pose` works on arrays (F, 27, 3)/(F, 27, 3, 3) with a per-frame intensity;
`style_segment` cuts a clip segment and applies one; `synthesize_styles` picks
segments from a clip's soft labels and returns the new clips.
"""
from __future__ import annotations

import numpy as np

from blender_addon.core import ik
from blender_addon.core.features import FPS, STYLE_INDEX, STYLE_NAMES
from blender_addon.core.rotations import axis_angle_matrix, matrix_from_quat, quat_from_matrix, slerp
from blender_addon.core.skeleton import BONE_INDEX, CONTACT_INDICES, ROOT

from .clip import Clip, root_trajectory, smooth

SYNTHETIC_STYLES = ("sneak", "eat", "hydrate")
# The mocap styles each synthetic style is laid over.
SOURCE_STYLES = {"sneak": ("move", "idle"), "eat": ("idle",), "hydrate": ("idle",)}

UP = np.array([0.0, 1.0, 0.0])
TAIL, TAIL_SITE, SPINE = (BONE_INDEX[n] for n in ("Tail", "Tail1Site", "Spine"))
FRONT_PAWS = ("LeftHandSite", "RightHandSite")
HIND_PAWS = ("LeftFootSite", "RightFootSite")
ALL_PAWS = FRONT_PAWS + HIND_PAWS
# The paws each style keeps where the mocap had them (planted or swinging).
KEPT_PAWS = {"sneak": ALL_PAWS, "eat": ALL_PAWS, "hydrate": FRONT_PAWS + ("RightFootSite",)}

# Sneak (the reference: hips down intensity/8 m, Neck +20, Head +10, Tail +25 degrees).
SNEAK_DEPTH = 0.125            # m the body is lowered
SNEAK_MIN_HIPS = 0.07          # m: the reference skips frames whose lowered hips would come closer to the floor
SNEAK_MAX_SPEED = 2.0          # m/s: a stalking dog walks; sneaking at a canter would teach nonsense
SNEAK_TILTS = {"Neck": 20.0, "Head": 10.0}  # degrees about the root's lateral axis, + = nose down
# The tail is aimed rather than tilted: walking mocap carries it high and idle mocap lets it
# hang, so no one tilt (the reference's +25) gives both a stalking dog's low, straight tail.
SNEAK_TAIL_DROOP = 30.0        # degrees below the horizontal, straight back
SNEAK_NOSE_CLEARANCE = 0.05    # m the lowered, tilted head keeps above the floor

# Eat (the reference: HeadSite to the ground 0.55 m ahead of the root; the front paws keep their pose).
EAT_DISTANCE = 0.55
EAT_LEAN = (0.08, 0.02)        # m the hips move forward and down (hind paws planted)
EAT_SHARES = (0.05, 0.15, 0.6, 1.0)  # how much Spine, Spine1, Neck and Head turn (ik.reach)
EAT_OFF_AXIS = (0.02, 0.05, 1.0, 1.0)  # the spine nods about the lateral axis; neck and head turn freely
EAT_ITERATIONS = 16
EAT_TOLERANCE = 0.02           # m: a head target missed by more is reported as out of reach

# Hydrate (the reference: hips down 1/24 m and tilted 25 degrees, three paws planted, the left hind
# paw raised beside the hips, neck and head turned -60/-30 degrees about up, tail +25).
HYDRATE_DROP = 1.0 / 24.0
HYDRATE_ROLL = 15.0            # degrees the pelvis rolls onto the right legs (left hip up)
HYDRATE_CHEST_ROLL = 0.3       # share of that roll the chest follows
HYDRATE_PAW = (0.28, 0.25, 0.0)  # raised left hind paw site: left, up, forward of the left hip (root frame)
HYDRATE_PAW_TURN = 50.0        # degrees the raised paw turns outward about the root's forward axis
HYDRATE_KNEE = (0.8, 0.6)      # the raised knee points this much left and forward
HYDRATE_TURNS = {"Neck": 35.0, "Head": 20.0}  # degrees about up, toward the raised leg (left)
HYDRATE_TAIL = 25.0

LATERAL_BEND = 0.0             # share of a re-planted leg's sideways knee/elbow direction that is kept
GROUND_SMOOTHING = 6.0         # frames (Gaussian sigma) for the floor under the dog
PLANT_TOLERANCE = 0.01         # m: a segment whose kept paws move more than this is dropped ...
FLOOR_TOLERANCE = 0.02         # m: ... and one that pushes a joint this far through the floor
RAMP_SECONDS = (0.3, 0.5)      # fade-in and fade-out lengths are drawn from this range
PAD_SECONDS = 0.5              # unmodified context kept before and after a segment
MIN_SECONDS = 1.5
MAX_SECONDS = 6.0
# Share of the suitable pieces each style keeps (drawn at random). With trainer.labels'
# auto labels the 42 clips have ~8 min of idle and ~9.5 of move; these shares give about
# 6 min of sneak and 4 each of eat and hydrate (before mirroring), next to sit's 4 and
# lie's 3, instead of synthetic data outweighing the mocap.
STYLE_SHARE = {"sneak": 0.35, "eat": 0.6, "hydrate": 0.6}
MIN_LABEL = 0.5                # a frame belongs to a segment when its dominant label is at least this


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def ramp(frames: int, start: int, stop: int, rise: int, fall: int) -> np.ndarray:
    """(frames,) intensity: 0 before `start`, smoothstep up to 1 over `rise` frames, 1,
    down to 0 at frame `stop` - 1 over `fall` frames, 0 after."""
    t = np.arange(frames, dtype=np.float64)
    up = smoothstep((t - start) / max(rise, 1))
    down = smoothstep((stop - 1 - t) / max(fall, 1))
    return np.minimum(up, down)


def ground_height(positions: np.ndarray) -> np.ndarray:
    """(F,) the floor under the dog: its lowest paw end site, smoothed over ~0.2 s.
    Some clips stand the dog on a platform, where y = 0 is far below its paws."""
    lowest = positions[:, CONTACT_INDICES, 1].min(axis=-1)
    if len(lowest) <= 6 * GROUND_SMOOTHING:  # too short for clip.smooth's kernel
        return np.full_like(lowest, np.median(lowest))
    return smooth(lowest, GROUND_SMOOTHING)


def _ground_frame(positions: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame the root on the floor under the dog, its facing and its left (all (F, 3)),
    with the root and facing as the dataset defines them."""
    # clip.smooth needs more frames than its kernel radius; a few frames go unsmoothed.
    root, facing = root_trajectory(Clip("", positions, rotations), 2.0 if len(positions) > 12 else 0.0)
    root3 = np.stack([root[:, 0], ground_height(positions), root[:, 1]], -1)
    forward = np.stack([facing[:, 0], np.zeros(len(facing)), facing[:, 1]], -1)
    return root3, forward, np.cross(UP, forward)


def _turn(positions, rotations, joint, axis, degrees):
    return ik.rotate_joint(positions, rotations, joint, axis_angle_matrix(axis, np.radians(degrees)))


def _keep_exact(positions, rotations, new_positions, new_rotations, intensity):
    """Frames of zero intensity are the input bit for bit."""
    return ik.blend(positions, rotations, new_positions, new_rotations, (intensity > 0).astype(np.float64))


def _plant(pos, rot, positions, rotations, sites, left, lateral_bend: float = LATERAL_BEND):
    """Put the paws `sites` back where they were in the input pose (position and rotation).
    Knees and elbows bend toward where they pointed, with the sideways part scaled by
    `lateral_bend`: a deeply bent dog leg folds fore and aft, it does not splay."""
    for site in sites:
        chain = ik.LEG_CHAINS[site]
        bend = ik.bend_direction(pos, chain)
        bend = bend - (1.0 - lateral_bend) * np.sum(bend * left, -1, keepdims=True) * left
        pos, rot = ik.solve_leg(pos, rot, chain, positions[:, chain[-1]], paw_rotation=rotations[:, chain[-2]],
                                bend_toward=bend)
    return pos, rot


def sneak_pose(positions: np.ndarray, rotations: np.ndarray, intensity: np.ndarray, depth: float = SNEAK_DEPTH,
               tilts: dict = SNEAK_TILTS) -> tuple[np.ndarray, np.ndarray]:
    """Body lowered by intensity * depth with all four paws where they were (planted or
    swinging), neck and head pitched down, the tail carried low and straight back."""
    _, forward, left = _ground_frame(positions, rotations)
    pos, rot = ik.translate(positions, rotations, -(intensity * depth)[:, None] * UP)
    pos, rot = _plant(pos, rot, positions, rotations, ALL_PAWS, left)
    for name, degrees in tilts.items():
        pos, rot = _turn(pos, rot, BONE_INDEX[name], left, intensity * degrees)
    # A nose already near the floor would go through it: lift it back to the clearance
    # (or to where it was, if it was lower still) with the neck and head.
    floor = ground_height(positions)
    nose = pos[:, ik.HEAD_SITE]
    lowest = np.minimum(floor + SNEAK_NOSE_CLEARANCE, positions[:, ik.HEAD_SITE, 1])
    lifted = np.concatenate([nose[:, :1], np.maximum(nose[:, 1:2], lowest[:, None]), nose[:, 2:]], -1)
    pos, rot = ik.reach(pos, rot, lifted, joints=ik.HEAD_CHAIN[2:], shares=(0.5, 1.0), iterations=6)
    droop = np.radians(SNEAK_TAIL_DROOP)
    tail_aim = -np.cos(droop) * forward - np.sin(droop) * UP
    pos, rot = ik.rotate_joint(pos, rot, TAIL, ik.swing(pos[:, TAIL_SITE] - pos[:, TAIL], tail_aim, intensity))
    return _keep_exact(positions, rotations, pos, rot, intensity)


def eat_pose(positions: np.ndarray, rotations: np.ndarray, intensity: np.ndarray,
             distance: float = EAT_DISTANCE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """HeadSite brought toward the floor point `distance` ahead of the root (reached at
    intensity 1; in between, the target slides there in a straight line): the body
    leans forward over the front legs, the spine nods, neck and head bend down; all
    four paws keep their position and rotation. Also returns the per-frame miss (m)
    of the head target (targets out of reach are clamped, not met)."""
    root3, forward, left = _ground_frame(positions, rotations)
    w = intensity[:, None]
    head = positions[:, ik.HEAD_SITE]
    target = head + w * (root3 + distance * forward - head)
    # This rig's neck and head (0.31 m) hang from 0.45 m: the chest must come down and
    # the body lean forward over the front legs, or the spine ends up straight as a ramp.
    lean_forward, lean_down = EAT_LEAN
    pos, rot = ik.translate(positions, rotations, w * (lean_forward * forward - lean_down * UP))
    pos, rot = _plant(pos, rot, positions, rotations, HIND_PAWS, left)
    # Neck and head first; the spine then nods only by what they cannot reach (solved
    # together, the spine's long lever would make it take the most and fold the chest
    # onto the front paws). Each spine joint nods about its own lateral axis (local Z
    # in this rig), so a chest turned away from the hips nods rather than rolls.
    pos, rot = ik.reach(pos, rot, target, joints=ik.HEAD_CHAIN[2:], shares=EAT_SHARES[2:],
                        iterations=EAT_ITERATIONS // 2)
    nod_axes = rot[:, list(ik.HEAD_CHAIN)][..., 2]
    pos, rot = ik.reach(pos, rot, target, shares=EAT_SHARES, axis=nod_axes, off_axis=EAT_OFF_AXIS,
                        iterations=EAT_ITERATIONS)
    pos, rot = _plant(pos, rot, positions, rotations, FRONT_PAWS, left)
    miss = np.linalg.norm(pos[:, ik.HEAD_SITE] - target, axis=-1)
    return (*_keep_exact(positions, rotations, pos, rot, intensity), miss)


def _slerp_matrix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return matrix_from_quat(slerp(quat_from_matrix(a), quat_from_matrix(b), t))


def hydrate_pose(positions: np.ndarray, rotations: np.ndarray, intensity: np.ndarray,
                 paw_offset=HYDRATE_PAW, roll: float = HYDRATE_ROLL, drop: float = HYDRATE_DROP,
                 turns: dict = HYDRATE_TURNS) -> tuple[np.ndarray, np.ndarray]:
    """The raised hind leg (the reference's "hydrate"): pelvis rolled onto the right
    legs and lowered, three paws planted, the left hind paw lifted sideways beside the
    hips and turned outward, neck and head turned toward it, tail raised."""
    root3, forward, left = _ground_frame(positions, rotations)
    w = intensity[:, None]
    chain = ik.LEG_CHAINS["LeftFootSite"]
    hip, paw, site = chain[0], chain[-2], chain[-1]
    # The raised paw's place in the root frame: beside the left hip joint (as it stood).
    hip_forward = np.sum((positions[:, hip] - root3) * forward, -1, keepdims=True)
    lateral, height, ahead = paw_offset
    raised = root3 + lateral * left + height * UP + (hip_forward + ahead) * forward
    raised_paw = axis_angle_matrix(forward, np.radians(HYDRATE_PAW_TURN)) @ rotations[:, paw]

    roll_turn = axis_angle_matrix(forward, np.radians(roll) * intensity)  # + lifts the left side
    pos, rot = ik.rotate_joint(positions, rotations, ROOT, roll_turn)
    pos, rot = ik.rotate_joint(pos, rot, SPINE, axis_angle_matrix(forward, -np.radians(roll) * intensity
                                                                  * (1 - HYDRATE_CHEST_ROLL)))
    pos, rot = ik.translate(pos, rot, -drop * w * UP)
    pos, rot = _plant(pos, rot, positions, rotations, FRONT_PAWS + ("RightFootSite",), left)
    target = positions[:, site] + w * (raised - positions[:, site])
    # The lifted knee swings out sideways (abduction) as well as forward.
    knee = ik.bend_direction(pos, chain)
    knee = knee + w * (HYDRATE_KNEE[0] * left + HYDRATE_KNEE[1] * forward - knee)
    paw_rotation = _slerp_matrix(rotations[:, paw], raised_paw, intensity)
    pos, rot = ik.solve_leg(pos, rot, chain, target, paw_rotation=paw_rotation, bend_toward=knee)
    for name, degrees in turns.items():
        pos, rot = _turn(pos, rot, BONE_INDEX[name], UP, intensity * degrees)
    pos, rot = _turn(pos, rot, TAIL, left, intensity * HYDRATE_TAIL)
    return _keep_exact(positions, rotations, pos, rot, intensity)


def style_segment(clip: Clip, style: str, start: int, stop: int, rng: np.random.Generator | None = None,
                  pad_seconds: float = PAD_SECONDS, jitter: bool = True) -> Clip:
    """A copy of frames [start - pad, stop + pad) of `clip` with `style` faded in over
    the segment [start, stop) and out again; the labels cross-fade the same way
    (the style's label = the intensity, the others scaled by 1 - intensity)."""
    rng = rng or np.random.default_rng(0)
    pad = int(round(pad_seconds * FPS))
    first, last = max(0, start - pad), min(clip.frames, stop + pad)
    rise, fall = (int(round(s * FPS)) for s in rng.uniform(*RAMP_SECONDS, size=2))
    if rise + fall > stop - start:  # a short segment fades straight in and out
        rise = fall = (stop - start) // 2
    intensity = ramp(last - first, start - first, stop - first, rise, fall)
    positions, rotations = clip.positions[first:last], clip.rotations[first:last]
    scale = rng.uniform(0.9, 1.1) if jitter else 1.0
    meta = dict(clip.meta, style=style, segment=(start, stop), frames=(first, last), scale=scale)
    if style == "sneak":
        positions, rotations = sneak_pose(positions, rotations, intensity, depth=SNEAK_DEPTH * scale)
    elif style == "eat":
        positions, rotations, miss = eat_pose(positions, rotations, intensity, distance=EAT_DISTANCE * scale)
        meta["head_miss_m"] = float(miss.max())
        meta["head_out_of_reach_frames"] = int(np.sum(miss > EAT_TOLERANCE))
    elif style == "hydrate":
        lateral, height, ahead = HYDRATE_PAW
        positions, rotations = hydrate_pose(positions, rotations, intensity, (lateral, height * scale, ahead))
    else:
        raise ValueError(f"'{style}' is not a synthetic style; use one of {', '.join(SYNTHETIC_STYLES)}.")
    kept = [BONE_INDEX[s] for s in KEPT_PAWS[style]]
    meta["paw_error_m"] = float(np.linalg.norm(positions[:, kept] - clip.positions[first:last, kept], axis=-1).max())
    floor = ground_height(clip.positions[first:last])[:, None]
    sunk = np.maximum(floor - positions[..., 1], 0) - np.maximum(floor - clip.positions[first:last, :, 1], 0)
    meta["floor_penetration_m"] = float(sunk.max())  # below the floor, beyond what the mocap already was
    labels = clip.styles[first:last] if clip.styles is not None else np.eye(len(STYLE_NAMES))[
        np.full(last - first, STYLE_INDEX["idle"])]
    labels = labels * (1 - intensity[:, None])
    labels[:, STYLE_INDEX[style]] += intensity
    return Clip(f"{clip.name}~{style}{start}", positions, rotations, labels, clip.mirrored, f"ik:{style}", meta)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _pieces(start: int, stop: int, rng: np.random.Generator, shortest: int, longest: int) -> list[tuple[int, int]]:
    """Cut a run into pieces of random length in [shortest, longest] (the last absorbs the rest)."""
    out = []
    while stop - start >= shortest:
        length = int(rng.integers(shortest, longest + 1))
        if stop - start - length < shortest:
            length = stop - start if stop - start <= longest else (stop - start) // 2
        out.append((start, start + length))
        start += length
    return out


def segments(styles: np.ndarray, positions: np.ndarray, rotations: np.ndarray, style: str,
             rng: np.random.Generator, min_seconds: float = MIN_SECONDS,
             max_seconds: float = MAX_SECONDS) -> list[tuple[int, int]]:
    """Frame ranges a synthetic style can be laid over: runs of its source styles
    (dominant label >= MIN_LABEL) at least `min_seconds` long, cut into pieces of at
    most `max_seconds`; sneak also needs walking speed and room to lower the hips."""
    dominant, value = np.argmax(styles, axis=-1), np.max(styles, axis=-1)
    mask = np.isin(dominant, [STYLE_INDEX[s] for s in SOURCE_STYLES[style]]) & (value >= MIN_LABEL)
    if style == "sneak":
        root, _ = root_trajectory(Clip("", positions, rotations), 2.0 if len(positions) > 12 else 0.0)
        step = np.linalg.norm(np.diff(root, axis=0, prepend=root[:1]), axis=-1) * FPS
        hips = positions[:, ROOT, 1] - ground_height(positions)
        mask &= (step <= SNEAK_MAX_SPEED) & (hips - 1.1 * SNEAK_DEPTH >= SNEAK_MIN_HIPS)
    shortest, longest = int(round(min_seconds * FPS)), int(round(max_seconds * FPS))
    return [p for a, b in _runs(mask) if b - a >= shortest for p in _pieces(a, b, rng, shortest, longest)]


def synthesize_styles(clip: Clip, styles: np.ndarray | None, rng: np.random.Generator | None = None,
                      kinds=SYNTHETIC_STYLES) -> list[Clip]:
    """New clips (source "ik:<style>") with the synthetic styles laid over the suitable
    segments of `clip`, chosen from its soft labels `styles` (F, 9): sneak over
    walking and idle, eat and hydrate over idle. Segments where a kept paw would move
    more than PLANT_TOLERANCE, or a joint sink more than FLOOR_TOLERANCE into the
    floor, are left out. No labels: no clips."""
    if styles is None or clip.frames == 0:
        return []
    rng = rng or np.random.default_rng(0)
    labelled = clip.with_styles(np.asarray(styles, dtype=np.float64))
    out = []
    for kind in kinds:
        pieces = segments(labelled.styles, clip.positions, clip.rotations, kind, rng)
        keep = rng.random(len(pieces)) < STYLE_SHARE.get(kind, 1.0)
        made = (style_segment(labelled, kind, a, b, rng) for (a, b), k in zip(pieces, keep) if k)
        # A paw that IK could not hold (the pose left no room) would teach sliding: drop those.
        # So would a joint pushed through the floor (a dog already crouched or stretching).
        out += [c for c in made
                if c.meta["paw_error_m"] <= PLANT_TOLERANCE and c.meta["floor_penetration_m"] <= FLOOR_TOLERANCE]
    return out
