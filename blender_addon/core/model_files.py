"""Which model file to run: the user's, the bundled one, or (until a trained model
is bundled) a clearly labelled stand-in with random weights."""
from __future__ import annotations

import os
import tempfile
import zlib
from pathlib import Path

import numpy as np

from . import skeleton
from .engine import Engine, load_engine
from .features import (BoneState, NUM_BONES, NUM_FUTURE_SAMPLES, NUM_SAMPLES, NUM_STYLES, Output, SAMPLE_OFFSETS,
                       STYLE_INDEX, Trajectory, encode_input, encode_output)
from .mann_model import write_stand_in_model

BUNDLED_MODEL = Path(__file__).resolve().parent.parent / "models" / "mann_wolf.onnx"
# The bundled model's terms, word for word in the add-on preferences, the zip's README and the README.
BUNDLED_MODEL_LICENCE = ("The bundled model was trained on the MANN dog motion capture of the University of "
                         "Edinburgh and is for research and education use only; the add-on's GPL licence "
                         "covers the code, not the model.")
STAND_IN_NOTICE = ("No trained model is bundled yet, so this uses a STAND-IN model with random weights: "
                   "the motion is a placeholder, not a trained wolf.")
_STAND_IN_SPEED = 1.0  # m/s: the stand-in's mean output walks straight ahead in the standing pose


def _stand_in_statistics() -> dict[str, np.ndarray]:
    """Normalisation statistics that centre a stand-in's outputs on a plausible state: the
    standing pose gliding forward. Random weights then add small noise around it."""
    pos, rot = skeleton.standing_pose()
    v = _STAND_IN_SPEED
    forward = np.array([0.0, 1.0])
    bones = BoneState(pos=pos, fwd=rot[:, :, 2], up=rot[:, :, 1], vel=np.tile([0.0, 0.0, v], (NUM_BONES, 1)))
    move = np.zeros(NUM_STYLES)
    move[STYLE_INDEX["move"]] = 1.0
    traj_in = Trajectory(pos=np.stack([np.zeros(NUM_SAMPLES), v * SAMPLE_OFFSETS], -1),
                         dir=np.tile(forward, (NUM_SAMPLES, 1)), vel=np.tile(forward * v, (NUM_SAMPLES, 1)),
                         speed=np.full(NUM_SAMPLES, v), styles=np.tile(move, (NUM_SAMPLES, 1)))
    future = SAMPLE_OFFSETS[-NUM_FUTURE_SAMPLES:]
    traj_out = Trajectory(pos=np.stack([np.zeros(NUM_FUTURE_SAMPLES), v * future], -1),
                          dir=np.tile(forward, (NUM_FUTURE_SAMPLES, 1)), vel=np.tile(forward * v, (NUM_FUTURE_SAMPLES, 1)))
    out = Output(traj=traj_out, bones=bones, root=np.array([0.0, 0.0, v]), contacts=np.ones(4))
    return {"x_mean": encode_input(traj_in, bones), "y_mean": encode_output(out)}


def stand_in_model_path(experts: int = 8, hidden: int = 512, seed: int = 0) -> Path:
    """A stand-in model file (random weights, thesis size by default), written once per machine."""
    path = Path(tempfile.gettempdir()) / "mann_authoring" / f"stand_in_e{experts}_h{hidden}_s{seed}.onnx"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".onnx")
        os.close(fd)
        try:
            write_stand_in_model(tmp, seed=seed, experts=experts, hidden=hidden, **_stand_in_statistics())
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return path


# What the add-on and the command line run by default: the expert weights in 8-bit codes,
# several times faster per frame than float32, and the motion-quality suite's checks pass the
# same (README "Speed").
DEFAULT_WEIGHTS = "int8"


def open_model(path: str | os.PathLike | None = None, threads: int = 1, backend: str = "auto",
               weights: str = DEFAULT_WEIGHTS) -> tuple[Engine, str | None]:
    """Load `path`, else the bundled model, else a stand-in. Returns the engine and a
    notice to show the user when the model is a stand-in (None otherwise)."""
    chosen = path
    if path is None:
        path = BUNDLED_MODEL if BUNDLED_MODEL.exists() else stand_in_model_path()
    engine = load_engine(path, threads=threads, backend=backend, weights=weights)
    if not engine.is_stand_in:
        return engine, None
    if chosen is None and Path(path) != BUNDLED_MODEL:
        return engine, STAND_IN_NOTICE
    return engine, f"'{Path(path).name}' is a STAND-IN model with random weights: the motion is a placeholder."


def model_fingerprint(path: str | os.PathLike) -> str | None:
    """What identifies a model file's content, for an engine cache: its size and the CRC-32 of
    its bytes (all of them: a file replaced in place with the same size and modification time
    gets a new fingerprint). CRC-32, not a cryptographic hash: it only has to notice a change,
    and it is several times faster (about 16 ms for the 24 MB bundled model on a slow core).
    None when the file cannot be read (opening it then says why)."""
    checksum, size = 0, 0
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                checksum = zlib.crc32(block, checksum)
                size += len(block)
    except OSError:
        return None
    return f"{size}:{checksum:08x}"
