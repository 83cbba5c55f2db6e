"""Training hyper-parameters, and the trainer's error types.

Defaults are the thesis's (REFERENCE_IMPL.md §4.3), with its bugs fixed: weight
decay is really applied, a validation split is held out, the learning rate is
not capped above zero. A setting comes from, in rising priority: the defaults,
a preset, a JSON/TOML file, `--key value` overrides.

The error types live here, in a module without torch, so that every trainer
module (evaluate needs no torch) raises the same one-sentence MannErrors.
"""
from __future__ import annotations

import json
import os
import tomllib
import typing
from dataclasses import asdict, dataclass, field, fields

from blender_addon.core.errors import MannError
from blender_addon.core.features import CARRIED_QUANTITIES, GATING_INPUTS, output_quantities
from blender_addon.core.mann_model import GATING_HIDDEN


# A column this flat (constant up to float noise) is normalised with std 1, in training and evaluation.
MIN_STD = 1e-6
SLIDE_PAWS = ("data", "contact")  # TrainConfig.slide_paws
ROLLOUT_FEEDBACK = ("prediction", "pose_step")  # TrainConfig.rollout_feedback, evaluate --rollout-feedback
PRECISIONS = ("float32", "bfloat16")  # TrainConfig.precision


class ConfigError(MannError, ValueError):
    """A training setting is unknown or has an unusable value."""


class CheckpointError(MannError):
    """The checkpoint is missing, not a trainer checkpoint, or of another layout."""


class ExportError(MannError):
    """The exported model would not compute what the checkpoint computes."""


@dataclass
class TrainConfig:
    # model (the thesis: 8 experts, 512 hidden, gating 22-32-32-8)
    experts: int = 8
    hidden: int = 512
    gating_hidden: int = GATING_HIDDEN   # fixed by the model file format
    dropout: float = 0.3                 # the thesis's keep_prob 0.7
    dropout_inputs: bool = True          # the thesis also drops network and gating inputs
    gating_inputs: str = "paw velocities"  # features.GATING_INPUTS: MANN's, or with the paw heights
    # Learn the change from the input carried forward instead of the raw next frame: at 60 Hz
    # the next frame is nearly the input, which a network reproduces poorly. The skip adds
    # carry_forward x (the pose and future trajectory: features.carry_forward_matrix) and
    # the input's contact state. Below 1 the carried copy leaks, so a rollout's own errors
    # fade (by 1 - carry_forward a frame) instead of piling up: with the full copy (tried
    # 2026-12-12) the wolf's hips sank into the ground within seconds, and under rollout
    # training too its bone positions drift off the body. The root motion is
    # learned whole unless carry_quantities says otherwise: its input velocity is the previous
    # step's motion, a loop of gain one at run time. 0: no skip (the thesis).
    carry_forward: float = 0.0
    # Per output quantity (features.output_quantities), a carry factor in place of carry_forward,
    # e.g. {"bone_fwd": 1.0, "bone_up": 1.0}: the trajectory and the bones' axes can be carried
    # whole and stay stable, the positions cannot. root_move carries the root sample's velocity.
    carry_quantities: dict[str, float] = field(default_factory=dict)
    # Gaussian noise (in units of each input's std) added to the training inputs, skip
    # included: a model that carries its input forward then learns to pull a drifted
    # state back instead of copying it, as its own rollouts never see clean inputs.
    input_noise: float = 0.0
    # Gaussian noise (in units of each input's std) on the trajectory inputs of every rollout
    # step, drawn once per rollout window: a lasting offset such as an authored path's from the
    # dog's own, so that the pose, not the trajectory's fine detail, carries the gait. The
    # predicted future follows the offset future (as the loop's follows the authored path); the
    # pose's targets stay the data's.
    trajectory_noise: float = 0.0
    # Train on short rollouts of this many consecutive frames of a clip: after the first, each
    # step's input pose is the network's own prediction (not the mocap's), and the loss
    # back-propagates through the steps, so the model learns to correct its own drift, as it
    # must at run time. 1 = one step ahead from the mocap (teacher forcing, the thesis).
    rollout_steps: int = 1
    # The pose a rollout step feeds back: "prediction" (the network's, as it is) or "pose_step"
    # (as the run-time loop moves the bones: its predicted positions averaged with the last ones
    # moved by the root motion it predicted a step before, plus its velocity; footfalls.pose_step).
    rollout_feedback: str = "prediction"
    # Draw a training window in proportion to (share of its style in the training rows) ** -x:
    # 0 draws every window alike; 0.5 draws standing on the hind legs (under 2 % of the data)
    # about 5x as often as its share. Epochs keep their length.
    style_balance: float = 0.0
    # The same for the root's speed (the root sample's speed input, in motion_metrics.SPEED_BINS
    # and one bin below their first edge), on top of style_balance: walking and trotting are
    # about 3 % of the rows, and 0.5 draws them about 5x as often.
    speed_balance: float = 0.0
    # Share of the rollout windows whose root moves (train.APPROACH_SPEED) that get a held style's
    # approach in their trajectory samples' styles, as an authored path feeds it: a static style
    # blending in over the HOLD_STYLE_LEAD before an arrival drawn 0-1.43 s ahead (the future
    # samples see it that far), the targets the data's (the dog walks on). The dog in the mocap
    # enters a stand or a lie from rest, so without it the network first meets a walk into one at
    # run time. 0: none.
    hold_approach: float = 0.0
    # A factor on each named output quantity's share of the loss (default 1 each).
    loss_weights: dict[str, float] = field(default_factory=dict)
    # Weight of the stance loss (train.stance_error) at every rollout step: paws the data has
    # standing must stand still at their height in the prediction too. 0: none.
    stance_loss: float = 0.0
    # Weight of the slide loss (train.slide_error) at every rollout step: a paw the data has
    # standing must not move over the ground from the input's pose to the predicted one. 0: none.
    slide_loss: float = 0.0
    # Which paws the slide loss holds: "data" (those the data has standing) or "contact" (those
    # the network's own contact output says are down, weighted by it, so it holds its own footfalls).
    slide_paws: str = "data"
    # Start from this checkpoint's weights (fine-tuning; a fresh optimiser and schedule). It must
    # have been trained on the same dataset and split; its skip may differ. Empty: MANN's init.
    init_from: str = ""
    # optimisation
    epochs: int = 150                    # = 10 + 20 + 40 + 80: ends at the bottom of the 4th cosine cycle
    batch_size: int = 32                 # global: split across DDP processes
    learning_rate: float = 1e-4
    weight_decay: float = 2.5e-3
    # True: `weight_decay` is the normalised decay of Loshchilov & Hutter (as the thesis
    # meant it): per step the weights shrink by lr_factor * weight_decay / sqrt(batches
    # per epoch * restart_epochs). False: torch AdamW's plain coefficient (shrink by
    # lr * weight_decay, i.e. 2.5e-7 per step at the defaults: next to nothing).
    weight_decay_normalised: bool = True
    restart_epochs: int = 10             # cosine annealing with warm restarts: T_0 ...
    restart_mult: int = 2                # ... and T_mult (cycles of 10, 20, 40, 80 epochs)
    min_learning_rate: float = 0.0
    # data split (by clip: a clip, its mirror and its IK variants stay together)
    validation_fraction: float = 0.1     # of the clips, drawn with `seed`
    validation_groups: list[str] = field(default_factory=list)  # explicit clip names; overrides the fraction
    seed: int = 23456                    # the thesis's seed
    # running
    device: str = "auto"                 # auto (cuda if available) | cpu | cuda | cuda:N
    threads: int = 0                     # CPU intra-op threads, 0 = torch's default; batching needs no workers
    # The training step's matrix products: float32, or bfloat16 (torch.autocast; the weights, the
    # optimiser, the losses and the validation stay float32). On a CPU with AVX512-BF16 or AMX, or
    # a recent GPU, bfloat16 products run several times as fast (a wolf preset epoch on this
    # 2-core EPYC: about 2.5x).
    precision: str = "float32"
    eval_batch_size: int = 8192
    checkpoint_every: int = 1            # epochs between last.pt writes (best.pt whenever it improves)
    out_dir: str = "out/train"
    progress: bool = True                # tqdm bar

    def validate(self) -> "TrainConfig":
        def need(ok: bool, sentence: str):
            if not ok:
                raise ConfigError(sentence)
        need(self.experts >= 1, f"experts must be at least 1, not {self.experts}.")
        need(self.hidden >= 1, f"hidden must be at least 1, not {self.hidden}.")
        need(self.gating_hidden == GATING_HIDDEN,
             f"gating_hidden must be {GATING_HIDDEN}, as the model file format fixes it, not {self.gating_hidden}.")
        need(0 <= self.dropout < 1, f"dropout must be in [0, 1), not {self.dropout}.")
        need(self.gating_inputs in GATING_INPUTS,
             f"gating_inputs must be one of {', '.join(map(repr, GATING_INPUTS))}, not '{self.gating_inputs}'.")
        need(0 <= self.carry_forward <= 1, f"carry_forward must be in [0, 1], not {self.carry_forward}.")
        quantities = set(output_quantities().tolist())
        for name, value in self.carry_quantities.items():
            need(name in CARRIED_QUANTITIES, f"carry_quantities can name only {', '.join(CARRIED_QUANTITIES)}, "
                                               f"not '{name}'.")
            need(0 <= value <= 1, f"carry_quantities {name} must be in [0, 1], not {value}.")
        for name, value in self.loss_weights.items():
            need(name in quantities, f"loss_weights can name only {', '.join(sorted(quantities))}, not '{name}'.")
            need(value >= 0, f"loss_weights {name} must not be negative, not {value}.")
        need(self.input_noise >= 0, f"input_noise must not be negative, not {self.input_noise}.")
        need(self.trajectory_noise >= 0, f"trajectory_noise must not be negative, not {self.trajectory_noise}.")
        need(1 <= self.rollout_steps <= self.batch_size,
             f"rollout_steps must be between 1 and batch_size ({self.batch_size}), not {self.rollout_steps}.")
        need(self.rollout_feedback in ROLLOUT_FEEDBACK,
             f"rollout_feedback must be one of {', '.join(ROLLOUT_FEEDBACK)}, not '{self.rollout_feedback}'.")
        need(self.style_balance >= 0, f"style_balance must not be negative, not {self.style_balance}.")
        need(self.speed_balance >= 0, f"speed_balance must not be negative, not {self.speed_balance}.")
        need(0 <= self.hold_approach <= 1, f"hold_approach must be in [0, 1], not {self.hold_approach}.")
        need(self.stance_loss >= 0, f"stance_loss must not be negative, not {self.stance_loss}.")
        need(self.slide_loss >= 0, f"slide_loss must not be negative, not {self.slide_loss}.")
        need(self.slide_paws in SLIDE_PAWS,
             f"slide_paws must be one of {', '.join(SLIDE_PAWS)}, not '{self.slide_paws}'.")
        need(self.epochs >= 1, f"epochs must be at least 1, not {self.epochs}.")
        need(self.batch_size >= 1, f"batch_size must be at least 1, not {self.batch_size}.")
        need(self.learning_rate > 0, f"learning_rate must be positive, not {self.learning_rate}.")
        need(self.weight_decay >= 0, f"weight_decay must not be negative, not {self.weight_decay}.")
        need(self.restart_epochs >= 1 and self.restart_mult >= 1,
             "restart_epochs and restart_mult must be at least 1.")
        need(0 <= self.validation_fraction < 1,
             f"validation_fraction must be in [0, 1), not {self.validation_fraction}.")
        need(self.checkpoint_every >= 1, f"checkpoint_every must be at least 1, not {self.checkpoint_every}.")
        need(self.eval_batch_size >= 1, f"eval_batch_size must be at least 1, not {self.eval_batch_size}.")
        need(self.threads >= 0, f"threads must not be negative, not {self.threads}.")
        need(self.precision in PRECISIONS, f"precision must be one of {', '.join(PRECISIONS)}, not '{self.precision}'.")
        need(self.device == "auto" or self.device.split(":")[0] in ("cpu", "cuda"),
             f"device must be auto, cpu, cuda or cuda:N, not '{self.device}'.")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "TrainConfig":
        return replace_settings(cls(), values)


# Settings that only say how to run, so a resumed run may change them.
RUN_SETTINGS = ("epochs", "device", "threads", "precision", "eval_batch_size", "checkpoint_every", "out_dir",
                "progress")

# Larger batches for speed. Adam's step size should grow about with the square root of
# the batch, so the learning rate does; the normalised weight decay adapts to the number
# of batches by itself. Training samples/s at the thesis size on 2 CPU threads (fused
# AdamW, best of several runs on a shared machine): batch 32 ~3,000, 256 ~6,500,
# 1024 ~7,400. Neither preset has been checked against the thesis setting on real data.
PRESETS = {
    "thesis": {},
    "fast": {"batch_size": 256, "learning_rate": 3e-4},   # CPU: ~2x the samples/s of batch 32
    "gpu": {"batch_size": 1024, "learning_rate": 5e-4},   # a GPU is idle at batch 32 (launch-bound)
    # The shipped model: learns the change from a leaky copy of its input, on 8-frame rollouts
    # (128 of them per batch), two cosine cycles.
    "wolf": {"batch_size": 1024, "learning_rate": 5e-4, "carry_forward": 0.9, "rollout_steps": 8, "epochs": 30},
}

# A second stage for the wolf run (--init-from its best.pt): 8 epochs (one cosine cycle)
# carrying the future trajectory and the bones' forward and up vectors whole (positions and
# velocities still leak at 0.9; carried whole they drift off the body). Better one frame
# ahead (overall 0.610 of the baseline against 0.624; sit 0.86, stand 1.006) and in foot
# sliding, mixed in rollouts (README "Known limits"), so not shipped.
PRESETS["wolf-tune"] = {**PRESETS["wolf"], "epochs": 8, "restart_epochs": 8, "learning_rate": 3e-4,
                        "carry_quantities": {"traj_pos": 1.0, "traj_dir": 1.0, "traj_vel": 1.0,
                                             "bone_fwd": 1.0, "bone_up": 1.0}}


def _field_types() -> dict[str, object]:
    hints = typing.get_type_hints(TrainConfig)
    return {f.name: hints[f.name] for f in fields(TrainConfig)}


def _coerce(name: str, kind, value):
    """`value` (from a file, or a CLI string) as the field's type."""
    text = isinstance(value, str)
    try:
        if kind is bool:
            if isinstance(value, bool):
                return value
            if text and value.strip().lower() in ("1", "true", "yes", "on"):
                return True
            if text and value.strip().lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if kind is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(value)
        if kind is float:
            if isinstance(value, bool):
                raise ValueError
            return float(value)
        if kind is str:
            return str(value)
        if typing.get_origin(kind) is list:
            items = [v.strip() for v in value.split(",")] if text else list(value)
            return [str(v) for v in items if str(v)]
        if typing.get_origin(kind) is dict:  # a table, or "name=value,name=value"
            pairs = [item.split("=") for item in value.split(",") if item.strip()] if text else list(value.items())
            if any(len(pair) != 2 for pair in pairs):
                raise ValueError
            return {str(k).strip(): _coerce(name, float, v) for k, v in pairs}
    except (ValueError, TypeError):
        pass
    shown = {list: "a list of names", dict: "a table of name = number"}.get(typing.get_origin(kind))
    raise ConfigError(f"Training setting '{name}' must be {shown or kind.__name__}, not {value!r}.")


def replace_settings(config: TrainConfig, values: dict) -> TrainConfig:
    """A copy of `config` with `values` (names may use - or _) applied and checked."""
    kinds = _field_types()
    out = TrainConfig(**config.to_dict())
    for key, value in values.items():
        name = key.replace("-", "_")
        if name not in kinds:
            raise ConfigError(f"Unknown training setting '{key}'; known settings: {', '.join(kinds)}.")
        setattr(out, name, _coerce(name, kinds[name], value))
    return out.validate()


def read_config_file(path: str | os.PathLike) -> dict:
    """The settings in a .json or .toml file."""
    shown = os.fspath(path)
    if not os.path.isfile(shown):
        raise ConfigError(f"Config file '{shown}' does not exist.")
    try:
        with open(shown, "rb") as f:
            values = tomllib.load(f) if shown.lower().endswith(".toml") else json.load(f)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"Config file '{shown}' is not valid {'TOML' if shown.endswith('.toml') else 'JSON'} "
                          f"({exc}).") from None
    if not isinstance(values, dict):
        raise ConfigError(f"Config file '{shown}' must hold a table of settings.")
    return values


def parse_overrides(args: list[str]) -> dict[str, str]:
    """['--epochs', '10', '--device=cuda'] -> {'epochs': '10', 'device': 'cuda'}."""
    values, i = {}, 0
    while i < len(args):
        arg = args[i]
        if not arg.startswith("--") or len(arg) == 2:
            raise ConfigError(f"Expected a '--setting value' pair, found '{arg}'.")
        if "=" in arg:
            key, value = arg[2:].split("=", 1)
            i += 1
        else:
            if i + 1 >= len(args):
                raise ConfigError(f"Setting '{arg}' lacks a value.")
            key, value = arg[2:], args[i + 1]
            i += 2
        values[key] = value
    return values


def load_config(config_file: str | os.PathLike | None = None, overrides: dict | list[str] | None = None,
                preset: str | None = None) -> TrainConfig:
    """Defaults < preset < config file < overrides. A file or override may also name `preset`."""
    from_file = read_config_file(config_file) if config_file else {}
    if isinstance(overrides, (list, tuple)):
        overrides = parse_overrides(list(overrides))
    overrides = dict(overrides or {})
    preset = overrides.pop("preset", None) or from_file.pop("preset", None) or preset or "thesis"
    from_file.pop("preset", None)
    if preset not in PRESETS:
        raise ConfigError(f"Unknown preset '{preset}'; known presets: {', '.join(PRESETS)}.")
    config = replace_settings(TrainConfig(), PRESETS[preset])
    return replace_settings(replace_settings(config, from_file), overrides)
