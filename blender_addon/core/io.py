"""File formats: `path.json` (version 1) and `poses.npz`.

path.json, in Blender world coordinates (metres, Z up):
    {"version": 1, "cyclic": false, "time_interval": 1.0,
     "control_points": [{"position": [x, y, z], "styles": {"move": 1.0}, "motion_time": 0.0}, ...]}
Missing styles are 0; a point whose styles are all 0 means "move". Every
problem is reported as a PathError with one sentence; writes are atomic, so a
failed write never leaves a half-written file.
"""
from __future__ import annotations

import io as _io
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MannError, PathError
from .features import NUM_STYLES, STYLE_INDEX, STYLE_NAMES
from .timeline import TIME_INTERVAL_MAX, TIME_INTERVAL_MIN, Timeline, time_interval_range

PATH_VERSION = 1


@dataclass
class PathSpec:
    """An authored path: what path.json holds and what the add-on edits."""
    positions: np.ndarray                     # (N, 3) Blender world coordinates
    styles: np.ndarray                        # (N, 9) in [0, 1]
    motion_times: np.ndarray                  # (N,) seconds >= 0
    cyclic: bool = False
    time_interval: float = 1.0
    names: list[str] = field(default_factory=list)  # optional labels (the add-on's empty names)

    def timeline(self) -> Timeline:
        """The authored timeline of this path (validates it)."""
        return Timeline(self.positions, self.styles, self.motion_times,
                        cyclic=self.cyclic, time_interval=self.time_interval)


def _shown(value) -> str:
    """A decoded JSON value in a few words: containers and long text are never spelt out, so a
    hostile file cannot make a sentence of megabytes (or recurse while printing one)."""
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, int):
        digits = len(str(abs(value)))
        return str(value) if digits <= 20 else f"an integer of {digits} digits"
    if isinstance(value, float):
        return json.dumps(value)
    if isinstance(value, str):
        return json.dumps(value) if len(value) <= 40 else "a string"
    return "a list" if isinstance(value, list) else "an object"


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PathError(f"{what} must be a finite number, not {_shown(value)}.")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the float range
        number = math.inf
    if not math.isfinite(number):
        raise PathError(f"{what} must be a finite number, not {_shown(value)}.")
    return number


def parse_path(data, source: str = "the path") -> PathSpec:
    """Validate decoded path.json content."""
    if not isinstance(data, dict):
        raise PathError(f"{source} must hold a JSON object with 'version' and 'control_points'.")
    if data.get("version") != PATH_VERSION:
        raise PathError(f"{source} has version {json.dumps(data.get('version'))}; this tool reads version {PATH_VERSION}.")
    cyclic = data.get("cyclic", False)
    if not isinstance(cyclic, bool):
        raise PathError(f"{source}: 'cyclic' must be true or false.")
    time_interval = _number(data.get("time_interval", 1.0), f"{source}: 'time_interval'")
    if not TIME_INTERVAL_MIN <= time_interval <= TIME_INTERVAL_MAX:
        raise PathError(f"{source}: 'time_interval' must be {time_interval_range()}, not {time_interval:g}.")
    points = data.get("control_points")
    if not isinstance(points, list):
        raise PathError(f"{source} has no 'control_points' list.")
    if len(points) < 2:
        raise PathError(f"{source} needs at least 2 control points; it has {len(points)}.")

    positions = np.zeros((len(points), 3))
    styles = np.zeros((len(points), NUM_STYLES))
    motion_times = np.zeros(len(points))
    names = []
    for i, point in enumerate(points):
        where = f"Control point {i + 1} of {source}"
        if not isinstance(point, dict):
            raise PathError(f"{where} must be a JSON object.")
        pos = point.get("position")
        if not isinstance(pos, list) or len(pos) != 3:
            raise PathError(f"{where} needs a 'position' of three numbers [x, y, z].")
        positions[i] = [_number(v, f"{where}: each position coordinate") for v in pos]
        point_styles = point.get("styles", {})
        if not isinstance(point_styles, dict):
            raise PathError(f"{where}: 'styles' must be an object such as {{\"move\": 1.0}}.")
        for name, value in point_styles.items():
            if name not in STYLE_INDEX:
                raise PathError(f"{where} has an unknown style '{name}'; the styles are {', '.join(STYLE_NAMES)}.")
            value = _number(value, f"{where}: style '{name}'")
            if not 0.0 <= value <= 1.0:
                raise PathError(f"{where}: style '{name}' must be between 0 and 1, not {value:g}.")
            styles[i, STYLE_INDEX[name]] = value
        motion_times[i] = _number(point.get("motion_time", 0.0), f"{where}: 'motion_time'")
        if motion_times[i] < 0:
            raise PathError(f"{where} has a negative motion_time ({motion_times[i]:g} s).")
        name = point.get("name", f"Point {i}")
        if not isinstance(name, str):
            raise PathError(f"{where}: 'name' must be a string, not {_shown(name)}.")
        names.append(name)
    return PathSpec(positions, styles, motion_times, cyclic, time_interval, names)


def read_path(path: str | os.PathLike) -> PathSpec:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: a byte order mark (Notepad writes one) is skipped
    except FileNotFoundError:
        raise PathError(f"Path file '{path}' does not exist.") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PathError(f"Path file '{path}' cannot be read ({exc.__class__.__name__}).") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PathError(f"Path file '{path}' is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}).") from None
    except RecursionError:
        raise PathError(f"Path file '{path}' nests its lists or objects too deeply to be a path file.") from None
    except ValueError:  # Python refuses to convert integers of more than sys.get_int_max_str_digits() digits
        raise PathError(f"Path file '{path}' holds a number too long to read.") from None
    return parse_path(data, f"path file '{path}'")


def path_to_json(spec: PathSpec) -> dict:
    points = []
    for i in range(len(spec.positions)):
        styles = {name: float(spec.styles[i, k]) for k, name in enumerate(STYLE_NAMES) if spec.styles[i, k] > 0}
        point = {"position": [float(v) for v in spec.positions[i]], "styles": styles,
                 "motion_time": float(spec.motion_times[i])}
        if i < len(spec.names):
            point["name"] = spec.names[i]
        points.append(point)
    return {"version": PATH_VERSION, "cyclic": bool(spec.cyclic), "time_interval": float(spec.time_interval),
            "control_points": points}


def write_path(path: str | os.PathLike, spec: PathSpec) -> None:
    parse_path(path_to_json(spec), "the path to write")  # never write a file we would refuse to read
    _atomic_write(Path(path), json.dumps(path_to_json(spec), indent=2).encode("utf-8"))


def write_poses(path: str | os.PathLike, motion) -> None:
    """Write a rollout.Motion as poses.npz (see DESIGN.md "Contracts")."""
    buffer = _io.BytesIO()
    np.savez(buffer, positions=motion.positions.astype(np.float32), rotations=motion.rotations.astype(np.float32),
             contacts=motion.contacts.astype(np.float32), times=motion.times, fps=np.float64(motion.fps),
             bone_names=np.array(motion.bone_names), root_position=motion.root_position.astype(np.float32),
             root_rotation=motion.root_rotation.astype(np.float32))
    _atomic_write(Path(path), buffer.getvalue())


def _atomic_write(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError as exc:
        raise MannError(f"Cannot write '{path}' ({exc.strerror or exc.__class__.__name__}).") from None
