"""The MANN feature layout: 516 network inputs, 367 outputs, 22 gating inputs (or 26).

This module is the single definition of the layout. The run-time engine builds
its input vectors with it and the trainer builds its dataset with it, so the
two cannot drift apart. Everything is in the network frame (Y up, metres,
60 Hz; see `axes`), expressed relative to a root transform on the ground.

Input (516):
    12 trajectory samples x 16  [pos x, pos z, dir x, dir z, vel x, vel z, speed, 9 styles]
    27 bones x 12               [position xyz, forward xyz, up xyz, velocity xyz]
Output (367):
    6 future samples x 6        [pos x, pos z, dir x, dir z, vel x, vel z]
    27 bones x 12               (as above)
    root update                 [dx m/s, dyaw rad/s, dz m/s]
    4 paw contacts              (order of `skeleton.CONTACT_SITES`)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .skeleton import BONE_NAMES, CONTACT_SITES

LAYOUT_VERSION = "1"

STYLE_NAMES = ("idle", "move", "jump", "sit", "stand", "lie", "sneak", "eat", "hydrate")
NUM_STYLES = len(STYLE_NAMES)
STYLE_INDEX = {name: i for i, name in enumerate(STYLE_NAMES)}
# Styles that hold the character in place (the root-motion gate of the reference).
STATIC_STYLES = ("sit", "stand", "lie", "eat", "hydrate")

NUM_BONES = len(BONE_NAMES)
FPS = 60

# Trajectory buffer: 60 past frames, the current root, 50 future frames.
BUFFER_POINTS = 111
BUFFER_ROOT = 60
SAMPLE_STRIDE = 10
NUM_SAMPLES = 12
ROOT_SAMPLE = BUFFER_ROOT // SAMPLE_STRIDE  # 6
NUM_FUTURE_SAMPLES = NUM_SAMPLES - ROOT_SAMPLE  # 6: the new root and +1/6 .. +5/6 s
SAMPLE_BUFFER_INDICES = np.arange(NUM_SAMPLES) * SAMPLE_STRIDE
# Seconds relative to now: -1, -5/6, ..., 0, ..., +5/6 (the same in training and at run time).
SAMPLE_OFFSETS = (SAMPLE_BUFFER_INDICES - BUFFER_ROOT) / FPS

TRAJ_IN_WIDTH = 7 + NUM_STYLES  # 16
TRAJ_OUT_WIDTH = 6
BONE_WIDTH = 12


def _consecutive_slices(**widths: int) -> dict[str, slice]:
    out, start = {}, 0
    for name, width in widths.items():
        out[name] = slice(start, start + width)
        start += width
    return out


class INPUT:
    """Named slices of the 516-wide input."""
    traj, bones = _consecutive_slices(traj=NUM_SAMPLES * TRAJ_IN_WIDTH, bones=NUM_BONES * BONE_WIDTH).values()
    size = bones.stop


class OUTPUT:
    """Named slices of the 367-wide output."""
    traj, bones, root, contacts = _consecutive_slices(
        traj=NUM_FUTURE_SAMPLES * TRAJ_OUT_WIDTH, bones=NUM_BONES * BONE_WIDTH, root=3,
        contacts=len(CONTACT_SITES)).values()
    size = contacts.stop


INPUT_DIM = INPUT.size    # 516
OUTPUT_DIM = OUTPUT.size  # 367
assert (INPUT_DIM, OUTPUT_DIM) == (516, 367)


def _gating_indices() -> np.ndarray:
    site_velocities = [INPUT.bones.start + BONE_WIDTH * BONE_NAMES.index(site) + 9 + axis
                       for site in CONTACT_SITES for axis in range(3)]
    root = INPUT.traj.start + ROOT_SAMPLE * TRAJ_IN_WIDTH
    return np.array(site_velocities + [root + 6] + [root + 7 + s for s in range(NUM_STYLES)], dtype=np.int64)


# Indices into the (normalised) input that feed the gating network: the four paw
# sites' velocities, the root sample's speed and its 9 styles.
GATING_INDICES = _gating_indices()
GATING_DIM = len(GATING_INDICES)  # 22
assert GATING_DIM == 22


@dataclass
class Trajectory:
    """Trajectory samples relative to a root; arrays have leading batch dims (..., samples)."""
    pos: np.ndarray             # (..., S, 2) x, z
    dir: np.ndarray             # (..., S, 2)
    vel: np.ndarray             # (..., S, 2)
    speed: np.ndarray | None = None   # (..., S)     inputs only
    styles: np.ndarray | None = None  # (..., S, 9)  inputs only


@dataclass
class BoneState:
    """Per-bone features relative to a root; arrays (..., 27, 3)."""
    pos: np.ndarray
    fwd: np.ndarray
    up: np.ndarray
    vel: np.ndarray


@dataclass
class Output:
    traj: Trajectory            # 6 samples: the new root, then +1/6 .. +5/6 s
    bones: BoneState
    root: np.ndarray            # (..., 3) dx m/s, dyaw rad/s, dz m/s
    contacts: np.ndarray        # (..., 4)


def _bones_to_flat(bones: BoneState) -> np.ndarray:
    stacked = np.concatenate([bones.pos, bones.fwd, bones.up, bones.vel], axis=-1)  # (..., 27, 12)
    return stacked.reshape(stacked.shape[:-2] + (NUM_BONES * BONE_WIDTH,))


def _bones_from_flat(flat: np.ndarray) -> BoneState:
    b = flat.reshape(flat.shape[:-1] + (NUM_BONES, BONE_WIDTH))
    return BoneState(pos=b[..., 0:3], fwd=b[..., 3:6], up=b[..., 6:9], vel=b[..., 9:12])


def encode_input(traj: Trajectory, bones: BoneState) -> np.ndarray:
    """Pack 12 trajectory samples and 27 bones into (..., 516) float32."""
    samples = np.concatenate([traj.pos, traj.dir, traj.vel, traj.speed[..., None], traj.styles], axis=-1)
    stacked = np.concatenate([bones.pos, bones.fwd, bones.up, bones.vel], axis=-1)
    lead = samples.shape[:-2]
    return np.concatenate([samples.reshape(lead + (NUM_SAMPLES * TRAJ_IN_WIDTH,)),
                           stacked.reshape(lead + (NUM_BONES * BONE_WIDTH,))], axis=-1, dtype=np.float32)


# The columns of one packed trajectory sample (TRAJ_IN_WIDTH wide), as the input lays them out.
SAMPLE_POS, SAMPLE_DIR, SAMPLE_VEL, SAMPLE_SPEED, SAMPLE_STYLES = (slice(0, 2), slice(2, 4), slice(4, 6), 6,
                                                                   slice(7, TRAJ_IN_WIDTH))


def decode_input(x: np.ndarray) -> tuple[Trajectory, BoneState]:
    s = x[..., INPUT.traj].reshape(x.shape[:-1] + (NUM_SAMPLES, TRAJ_IN_WIDTH))
    traj = Trajectory(pos=s[..., 0:2], dir=s[..., 2:4], vel=s[..., 4:6], speed=s[..., 6], styles=s[..., 7:])
    return traj, _bones_from_flat(x[..., INPUT.bones])


def encode_output(out: Output) -> np.ndarray:
    """Pack an Output into (..., 367) float32."""
    samples = np.concatenate([out.traj.pos, out.traj.dir, out.traj.vel], axis=-1)
    samples = samples.reshape(samples.shape[:-2] + (NUM_FUTURE_SAMPLES * TRAJ_OUT_WIDTH,))
    return np.concatenate([samples, _bones_to_flat(out.bones), out.root, out.contacts], axis=-1).astype(np.float32)


def decode_output(y: np.ndarray) -> Output:
    s = y[..., OUTPUT.traj].reshape(y.shape[:-1] + (NUM_FUTURE_SAMPLES, TRAJ_OUT_WIDTH))
    traj = Trajectory(pos=s[..., 0:2], dir=s[..., 2:4], vel=s[..., 4:6])
    return Output(traj=traj, bones=_bones_from_flat(y[..., OUTPUT.bones]),
                  root=y[..., OUTPUT.root], contacts=y[..., OUTPUT.contacts])


CARRIED_PARTS = ("traj", "bones", "root")


def _axis_groups() -> np.ndarray:
    """(367, 54) 0/1: column j of the output belongs to unit axis vector g (each bone's forward
    and up, in bone order)."""
    groups = np.zeros((OUTPUT_DIM, 2 * NUM_BONES), np.float32)
    for bone in range(NUM_BONES):
        for a, offset in enumerate((3, 6)):  # forward, up within the bone's 12
            start = OUTPUT.bones.start + BONE_WIDTH * bone + offset
            groups[start:start + 3, 2 * bone + a] = 1.0
    return groups


# The output's unit axis vectors: y * (1 / |axis| @ AXIS_GROUPS.T + AXIS_OTHER) scales each
# forward and up vector to length 1 and leaves every other column alone.
AXIS_GROUPS = _axis_groups()
AXIS_OTHER = (1.0 - AXIS_GROUPS.sum(axis=1)).astype(np.float32)  # (367,) 1 off the axis vectors
AXIS_MIN_NORM = 1e-6


def unit_axes(y: np.ndarray) -> np.ndarray:
    """(..., 367) outputs with every bone's forward and up vector scaled to length 1, as the
    model graph computes it (a predicted rotation is a pair of unit vectors)."""
    norm = np.sqrt(np.maximum(np.square(y) @ AXIS_GROUPS, AXIS_MIN_NORM ** 2))
    return (y * ((1.0 / norm) @ AXIS_GROUPS.T + AXIS_OTHER)).astype(y.dtype, copy=False)


# A paw touches the ground while its end site is below CONTACT_HEIGHT above the ground and
# slower than CONTACT_SPEED: the trainer's contact labels, and the contact state of an input.
CONTACT_HEIGHT = 0.025  # m
CONTACT_SPEED = 1.0     # m/s
_SITE_COLUMNS = INPUT.bones.start + BONE_WIDTH * np.array([BONE_NAMES.index(s) for s in CONTACT_SITES])
CONTACT_HEIGHT_INPUTS = _SITE_COLUMNS + 1                            # (4,) each site's height
CONTACT_VELOCITY_INPUTS = _SITE_COLUMNS[:, None] + 9 + np.arange(3)  # (4, 3) each site's velocity

# The gating inputs a model may be trained with, by name (a model file's `mann.gating_indices`
# says which it has): MANN's, or those and the paw sites' heights, so that the gate sees which
# paws stand and not only how fast they move.
GATING_INPUTS = {"paw velocities": GATING_INDICES,
                 "paw velocities and heights": np.concatenate([GATING_INDICES, CONTACT_HEIGHT_INPUTS])}


def input_contacts(x: np.ndarray) -> np.ndarray:
    """(..., 4) float32: 1 where a paw of the input pose touches the ground (the contact label
    of the input's frame, computed from its features)."""
    low = x[..., CONTACT_HEIGHT_INPUTS] < CONTACT_HEIGHT
    slow = np.square(x[..., CONTACT_VELOCITY_INPUTS]).sum(axis=-1) < CONTACT_SPEED ** 2
    return (low & slow).astype(np.float32)


def contact_carry_matrix() -> np.ndarray:
    """(4, 367) float32 P with `input_contacts(x) @ P` = the input's contact state carried over
    to the output's contacts (a model that adds it learns only where contacts change)."""
    matrix = np.zeros((len(CONTACT_SITES), OUTPUT_DIM), np.float32)
    matrix[np.arange(len(CONTACT_SITES)), OUTPUT.contacts.start + np.arange(len(CONTACT_SITES))] = 1.0
    return matrix


def _carry_forward_pairs(parts) -> tuple[np.ndarray, np.ndarray]:
    """(input index, output index) pairs of the carry-forward prediction of `parts`."""
    unknown = set(parts) - set(CARRIED_PARTS)
    if unknown:
        raise ValueError(f"cannot carry {sorted(unknown)} forward; the parts are {CARRIED_PARTS}")
    pairs = []
    if "traj" in parts:  # the future trajectory: input samples 6..11 as output samples 0..5
        for s in range(NUM_FUTURE_SAMPLES):
            pairs += [((ROOT_SAMPLE + s) * TRAJ_IN_WIDTH + f, s * TRAJ_OUT_WIDTH + f) for f in range(TRAJ_OUT_WIDTH)]
    if "bones" in parts:  # the pose
        pairs += [(INPUT.bones.start + k, OUTPUT.bones.start + k) for k in range(NUM_BONES * BONE_WIDTH)]
    if "root" in parts:  # the root's velocity (x, z) as its motion; no turn
        root_vel = ROOT_SAMPLE * TRAJ_IN_WIDTH + 4
        pairs += [(root_vel, OUTPUT.root.start), (root_vel + 1, OUTPUT.root.start + 2)]
    inputs, outputs = zip(*pairs) if pairs else ((), ())
    return np.array(inputs, np.int64), np.array(outputs, np.int64)


def carry_forward_matrix(parts=CARRIED_PARTS) -> np.ndarray:
    """(516, 367) float32 C with `x @ C` = the no-learning prediction that carries the input's
    future trajectory ("traj"), pose ("bones") and root velocity ("root") over to the next
    frame (contacts, not linear in the input, stay 0). Models add it to their output and
    learn only the change."""
    inputs, outputs = _carry_forward_pairs(parts)
    matrix = np.zeros((INPUT_DIM, OUTPUT_DIM), np.float32)
    matrix[inputs, outputs] = 1.0
    return matrix


# The output quantities that carry_forward_matrix copies from the input.
CARRIED_QUANTITIES = ("traj_pos", "traj_dir", "traj_vel", "bone_pos", "bone_fwd", "bone_up", "bone_vel", "root_move")


def output_quantities() -> np.ndarray:
    """(367,) the quantity each output column measures (one unit, one kind of thing): traj_pos,
    traj_dir, traj_vel, bone_pos, bone_fwd, bone_up, bone_vel, root_move, root_turn, contact."""
    traj = np.repeat(["traj_pos", "traj_dir", "traj_vel"], 2)
    bones = np.repeat(["bone_pos", "bone_fwd", "bone_up", "bone_vel"], 3)
    return np.concatenate([np.tile(traj, NUM_FUTURE_SAMPLES), np.tile(bones, NUM_BONES),
                           ["root_move", "root_turn", "root_move"], np.repeat("contact", len(CONTACT_SITES))])


def input_names() -> list[str]:
    """Human-readable name of every input column (for plots, statistics and debugging)."""
    names = [f"traj{k}.{f}" for k in range(NUM_SAMPLES)
             for f in ("pos_x", "pos_z", "dir_x", "dir_z", "vel_x", "vel_z", "speed", *STYLE_NAMES)]
    return names + _bone_names()


def output_names() -> list[str]:
    names = [f"traj{k + ROOT_SAMPLE}.{f}" for k in range(NUM_FUTURE_SAMPLES)
             for f in ("pos_x", "pos_z", "dir_x", "dir_z", "vel_x", "vel_z")]
    return names + _bone_names() + ["root.dx", "root.dyaw", "root.dz"] + [f"contact.{s}" for s in CONTACT_SITES]


def _bone_names() -> list[str]:
    return [f"{b}.{f}{a}" for b in BONE_NAMES for f in ("pos", "fwd", "up", "vel") for a in "xyz"]
