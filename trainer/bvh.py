"""BVH motion capture to a `Clip` in the network frame (Y up, metres, 60 Hz).

The MANN dog clips are Y-up centimetres with channels Zrotation Xrotation
Yrotation, so their only conversion is the unit; other channel orders are
handled per joint from each joint's own channel list. End Sites become joints
named parent + "Site", which is how `skeleton.BONE_NAMES` names them.

Conventions (the ones the MANN data needs, and Blender's importer shares):
position channels replace the matching components of a joint's OFFSET, so the
root's position channels are its world position and the root OFFSET (a rest
placement that the dog files set to arbitrary values) is not added.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from blender_addon.core.errors import MannError
from blender_addon.core.features import FPS
from blender_addon.core.rotations import make_continuous, matrix_from_quat, quat_from_matrix, slerp
from blender_addon.core.skeleton import BONE_NAMES, OFFSETS, PARENTS

from .clip import Clip

CM_TO_M = 0.01
_AXES = {"X": 0, "Y": 1, "Z": 2}
# A file whose frame time is this close to 1/60 s is taken as 60 Hz (the dog files say 0.0166667).
_FRAME_TIME_TOLERANCE = 1e-6
OFFSET_TOLERANCE_M = 1e-3


class BvhError(MannError):
    """A BVH file is missing, malformed or does not fit the MANN skeleton."""


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    site: bool = False      # an End Site: an OFFSET only
    channels: list[str] = field(default_factory=list)
    first_channel: int = 0  # column of its first channel in a motion row


def list_bvh(directory: str | Path) -> list[Path]:
    """The .bvh files of a folder, sorted by name."""
    directory = Path(directory)
    if not directory.is_dir():
        raise BvhError(f"The BVH folder '{directory}' does not exist.")
    paths = sorted(p for p in directory.iterdir() if p.suffix.lower() == ".bvh" and p.is_file())
    if not paths:
        raise BvhError(f"The folder '{directory}' holds no .bvh files.")
    return paths


def read_bvh(path: str | Path, name_map: dict[str, str] | None = None, scale: float = CM_TO_M) -> Clip:
    """Read a BVH file into a 60 Hz `Clip` with world positions and rotations in `BONE_NAMES` order.

    `name_map` maps the file's joint names to `BONE_NAMES` (for rigs named otherwise);
    `scale` converts the file's units to metres.
    """
    path = Path(path)
    if not path.is_file():
        raise BvhError(f"The BVH file '{path}' does not exist.")
    text = path.read_bytes().decode("utf-8", errors="replace")
    if not text.lstrip().startswith("HIERARCHY"):
        raise BvhError(f"'{path.name}' is not a BVH file (it does not start with HIERARCHY).")
    head, sep, motion = text.partition("MOTION")
    if not sep:
        raise BvhError(f"'{path.name}' has no MOTION section.")
    joints = _parse_hierarchy(path.name, head.split()[1:])
    values, frame_time = _parse_motion(path.name, motion, sum(len(j.channels) for j in joints))

    order = _bone_order(path.name, joints, name_map or {})
    translations, local_rotations = _local_transforms(joints, values, scale)
    if abs(frame_time - 1.0 / FPS) > _FRAME_TIME_TOLERANCE:
        translations, local_rotations = _resample(translations, local_rotations, frame_time)
    positions, rotations = _forward_kinematics(joints, translations, local_rotations)

    offset_error = _check_skeleton(path.name, joints, order, scale)
    meta = {"path": str(path), "frame_time": frame_time, "source_frames": len(values),
            "max_offset_error_m": offset_error}
    return Clip(path.stem, positions[:, order], rotations[:, order], source="mocap", meta=meta)


def _parse_hierarchy(file_name: str, tokens: list[str]) -> list[_Joint]:
    """Joints in file order (parents before children), End Sites named parent + "Site"."""
    joints: list[_Joint] = []
    stack: list[int] = []       # the joints whose braces are open
    pending: _Joint | None = None
    i = 0

    def malformed(why: str) -> BvhError:
        return BvhError(f"'{file_name}' has a malformed HIERARCHY: {why}.")

    try:
        while i < len(tokens):
            token = tokens[i]
            if token in ("ROOT", "JOINT", "End"):
                if token == "End" and tokens[i + 1] != "Site":
                    raise malformed(f"'End {tokens[i + 1]}' instead of 'End Site'")
                if (token == "ROOT") != (not stack) or (stack and joints[stack[-1]].site):
                    raise malformed(f"'{token} {tokens[i + 1]}' is at the wrong level")
                parent = stack[-1] if stack else -1
                name = joints[parent].name + "Site" if token == "End" else tokens[i + 1]
                pending = _Joint(name, parent, np.zeros(3), site=token == "End")
                i += 2
            elif token == "{":
                if pending is None:
                    raise malformed("a '{' without a joint")
                joints.append(pending)
                stack.append(len(joints) - 1)
                pending = None
                i += 1
            elif token == "}":
                if not stack:
                    raise malformed("an unmatched '}'")
                stack.pop()
                i += 1
            elif token == "OFFSET" and stack:
                joints[stack[-1]].offset = np.array(tokens[i + 1:i + 4], dtype=np.float64)
                i += 4
            elif token == "CHANNELS" and stack and not joints[stack[-1]].site:
                count = int(tokens[i + 1])
                channels = tokens[i + 2:i + 2 + count]
                bad = [c for c in channels if c[1:] not in ("position", "rotation") or c[0] not in _AXES]
                if bad or len(channels) != count:
                    raise malformed(f"joint {joints[stack[-1]].name} has unknown channels {bad or channels}")
                joints[stack[-1]].channels = channels
                i += 2 + count
            else:
                raise malformed(f"unexpected '{token}'")
    except (IndexError, ValueError):
        raise malformed(f"it ends early or has a bad number near token {i}") from None
    if stack or not joints:
        raise malformed("its braces do not close" if stack else "it has no joints")
    column = 0
    for joint in joints:
        joint.first_channel, column = column, column + len(joint.channels)
    return joints


def _parse_motion(file_name: str, motion: str, channels: int) -> tuple[np.ndarray, float]:
    """The motion block as (frames, channels) floats, and the frame time in seconds."""
    match = re.match(r"\s*Frames:\s*(\d+)\s*Frame Time:\s*(\S+)", motion)
    if not match:
        raise BvhError(f"'{file_name}' has no 'Frames:' and 'Frame Time:' lines after MOTION.")
    frames, frame_time = int(match.group(1)), float(match.group(2))
    if frames < 1 or not frame_time > 0:
        raise BvhError(f"'{file_name}' declares {frames} frames of {frame_time} s; it needs at least one frame and a positive frame time.")
    try:
        values = np.array(motion[match.end():].split(), dtype=np.float64)
    except ValueError:
        raise BvhError(f"'{file_name}' has a non-numeric value in its MOTION data.") from None
    if values.size != frames * channels:
        state = "is truncated" if values.size < frames * channels else "has extra values"
        raise BvhError(f"'{file_name}' {state}: {values.size} motion values where {frames} frames x {channels} channels need {frames * channels}.")
    return values.reshape(frames, channels), frame_time


def _bone_order(file_name: str, joints: list[_Joint], name_map: dict[str, str]) -> list[int]:
    """For every name in BONE_NAMES, the index of the file's joint that it maps from.
    An End Site not named in the map takes its mapped parent's name + "Site"."""
    mapped: list[str] = []
    for j in joints:
        default = mapped[j.parent] + "Site" if j.site else j.name
        mapped.append(name_map.get(j.name, default))
    ours = {name: i for i, name in enumerate(mapped)}
    absent = [n for n in BONE_NAMES if n not in ours]
    missing = [n for n in absent if not (n.endswith("Site") and n[:-4] in absent)]  # a site follows its parent
    if absent:
        what = f"joint '{missing[0]}'" if len(missing) == 1 else f"joints '{missing[0]}' and {len(missing) - 1} more"
        shown = ", ".join(j.name for j in joints[:12]) + (", ..." if len(joints) > 12 else "")
        hint = "fix the name map" if name_map else "pass a name map"
        raise BvhError(f"'{file_name}' has no {what} (its joints are {shown}); {hint}.")
    return [ours[n] for n in BONE_NAMES]


def _check_skeleton(file_name: str, joints: list[_Joint], order: list[int], scale: float) -> float:
    """Warn when the file's rig differs from the MANN skeleton (other parents, offsets off by > 1 mm);
    positions are still right (they use the file's own rig) but the model assumes MANN's bones."""
    offsets = np.array([joints[k].offset for k in order]) * scale
    error = np.linalg.norm(offsets[1:] - OFFSETS[1:], axis=-1)  # the root's OFFSET is only a placement
    position = {k: b for b, k in enumerate(order)}
    wrong_parent = [BONE_NAMES[b] for b, k in enumerate(order) if b and position.get(joints[k].parent) != PARENTS[b]]
    if error.max() > OFFSET_TOLERANCE_M or wrong_parent:
        worst = [BONE_NAMES[1 + i] for i in np.argsort(-error)[:3] if error[i] > OFFSET_TOLERANCE_M]
        problem = (f"bone offsets differ from the MANN skeleton by up to {error.max() * 1000:.1f} mm ({', '.join(worst)})"
                   if worst else f"joints {', '.join(wrong_parent[:3])} have other parents than in the MANN skeleton")
        warnings.warn(f"'{file_name}': {problem}; the trained model assumes MANN's skeleton.", stacklevel=3)
    return float(error.max())


def _axis_rotation(axis: int, radians: np.ndarray) -> np.ndarray:
    """Rotations (F, 3, 3) about a coordinate axis."""
    c, s = np.cos(radians), np.sin(radians)
    m = np.zeros(radians.shape + (3, 3))
    a, b = [k for k in range(3) if k != axis]  # (y, z) for X, (x, z) for Y, (x, y) for Z
    m[:, axis, axis] = 1.0
    m[:, a, a] = m[:, b, b] = c
    sign = -1.0 if axis == 1 else 1.0  # about Y the sine terms swap signs (z x x = +y)
    m[:, a, b], m[:, b, a] = -sign * s, sign * s
    return m


def _local_transforms(joints: list[_Joint], values: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, each joint's translation from its parent (F, J, 3; metres) and rotation (F, J, 3, 3).

    Rotation channels compose in the order listed: "Z X Y" gives Rz @ Rx @ Ry.
    """
    frames = len(values)
    translations = np.broadcast_to(np.array([j.offset for j in joints]), (frames, len(joints), 3)).copy()
    rotations = np.broadcast_to(np.eye(3), (frames, len(joints), 3, 3)).copy()
    for k, joint in enumerate(joints):
        for c, channel in enumerate(joint.channels):
            column = values[:, joint.first_channel + c]
            axis = _AXES[channel[0]]
            if channel.endswith("position"):
                translations[:, k, axis] = column
            else:
                rotations[:, k] = rotations[:, k] @ _axis_rotation(axis, np.radians(column))
    return translations * scale, rotations


def _resample(translations: np.ndarray, rotations: np.ndarray, frame_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample local transforms to 60 Hz: translations lerp, rotations slerp."""
    frames = len(translations)
    source = np.arange(round((frames - 1) * frame_time * FPS) + 1) / (FPS * frame_time)  # in source frames
    source = np.minimum(source, frames - 1)
    lower = np.minimum(np.floor(source).astype(int), max(frames - 2, 0))
    upper = np.minimum(lower + 1, frames - 1)
    t = (source - lower)[:, None]
    translations = translations[lower] * (1 - t[..., None]) + translations[upper] * t[..., None]
    quats = make_continuous(quat_from_matrix(rotations), axis=0)
    rotations = matrix_from_quat(slerp(quats[lower], quats[upper], np.broadcast_to(t, quats[lower].shape[:-1])))
    return translations, rotations


def _forward_kinematics(joints: list[_Joint], translations: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (F, J, 3) and rotations (F, J, 3, 3) with the file's own offsets and hierarchy."""
    positions = np.empty_like(translations)
    world = np.empty_like(rotations)
    for k, joint in enumerate(joints):
        if joint.parent < 0:
            positions[:, k], world[:, k] = translations[:, k], rotations[:, k]
        else:
            parent_rotation = world[:, joint.parent]
            positions[:, k] = positions[:, joint.parent] + np.einsum("fij,fj->fi", parent_rotation, translations[:, k])
            world[:, k] = parent_rotation @ rotations[:, k]
    return positions, world
