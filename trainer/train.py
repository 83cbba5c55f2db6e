"""Train a MANN on a prepared dataset (.npz from `python -m trainer prepare`).

    python -m trainer train data/wolf.npz --out out/train [--preset fast] [--epochs 10 ...]
    torchrun --nproc_per_node 4 -m trainer train ...      (DistributedDataParallel)

The split is by clip (`group`), so a clip, its mirror image and its IK-style
variants never sit on both sides. The normalisation comes from the training
rows only. The whole dataset lives on the device as two tensors and batches
are gathered by index: no DataLoader. Every epoch the order is reshuffled, the
learning rate follows a cosine with warm restarts stepped every batch, and
<out>/last.pt, best.pt, metrics.csv and loss.png are rewritten (rank 0 only).

Randomness is re-derived from (seed, epoch, rank) at the start of every epoch
(shuffle and dropout masks), so resuming from last.pt continues bit for bit
without saving generator states, on any number of processes.
"""
from __future__ import annotations

import csv
import math
import os
import shutil
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch
import torch.distributed as torch_dist
import torch.nn.functional as F
from tqdm import tqdm

from blender_addon.core.errors import MannError
from blender_addon.core.features import (BONE_WIDTH, FPS, GATING_INPUTS, INPUT, INPUT_DIM, NUM_BONES, NUM_SAMPLES,
                                         NUM_STYLES, OUTPUT, OUTPUT_DIM, ROOT_SAMPLE, STYLE_NAMES, TRAJ_IN_WIDTH,
                                         carry_forward_matrix, contact_carry_matrix, input_contacts,
                                         SAMPLE_OFFSETS, STATIC_STYLES, input_names, output_quantities)
from blender_addon.core.mann_model import NUM_LAYERS, read_mann_weights
from blender_addon.core.timeline import HOLD_STYLE_LEAD
from .config import MIN_STD, RUN_SETTINGS, CheckpointError, ConfigError, TrainConfig, load_config
from .dataset import Dataset, DatasetError, rollout_starts
from .footfalls import PAW_INPUT_COLUMNS, PAW_OUTPUT_COLUMNS, arrival_motion, ground_step, pose_step, stance_targets
from .model import MANN, from_mann_weights
from .motion_metrics import PLANTED_SPEED, SPEED_BINS

CHECKPOINT_FORMAT = "mann-trainer-checkpoint"
CHECKPOINT_VERSION = 1


# --------------------------------------------------------------------------- data

def split_groups(data: Dataset, config: TrainConfig) -> list[str]:
    """The names of the validation clips: as listed, or a seeded fraction of the clips present."""
    present = sorted({str(name) for name in data.group_names[np.unique(data.group)]})
    if config.validation_groups:
        unknown = [g for g in config.validation_groups if g not in present]
        if unknown:
            raise DatasetError(f"The validation clips {', '.join(unknown)} are not in the dataset.")
        return sorted(set(config.validation_groups))
    if config.validation_fraction == 0 or len(present) < 2:
        return []
    count = min(max(1, round(config.validation_fraction * len(present))), len(present) - 1)
    rng = np.random.default_rng(config.seed)
    return sorted(present[i] for i in rng.choice(len(present), count, replace=False))


def safe_std(values: np.ndarray) -> np.ndarray:
    """Per-column population std (as the thesis), with flat columns set to 1."""
    std = np.asarray(values, np.float64).std(axis=0)
    return np.where(std < MIN_STD, 1.0, std)


def normalisation(X: np.ndarray, Y: np.ndarray) -> dict[str, np.ndarray]:
    stats = {"x_mean": X.mean(axis=0, dtype=np.float64), "x_std": safe_std(X),
             "y_mean": Y.mean(axis=0, dtype=np.float64), "y_std": safe_std(Y)}
    return {k: v.astype(np.float32) for k, v in stats.items()}


# --------------------------------------------------------------------------- devices

class Distributed:
    """The torchrun environment (WORLD_SIZE, RANK, LOCAL_RANK); a no-op in a single process."""

    def __init__(self):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.active = self.world > 1
        self._owned = False

    def start(self, device: torch.device) -> None:
        if self.active and not torch_dist.is_initialized():
            torch_dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
            self._owned = True

    def sum(self, tensor: torch.Tensor) -> torch.Tensor:
        if self.active:
            torch_dist.all_reduce(tensor)
        return tensor

    def close(self, wait_for_all: bool = True) -> None:
        if self._owned:
            if wait_for_all:  # a rank tearing gloo down while rank 0 still writes checkpoints can abort
                torch_dist.barrier()
            torch_dist.destroy_process_group()
            self._owned = False


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError("device cuda was asked for, but torch sees no CUDA GPU; use device cpu or auto.")
        device = torch.device(name if ":" in name else f"cuda:{local_rank}")
        torch.cuda.set_device(device)
        return device
    return torch.device(name)


def epoch_seed(seed: int, epoch: int, rank: int = 0) -> int:
    return int(np.random.SeedSequence([seed, epoch, rank]).generate_state(1)[0])


# --------------------------------------------------------------------------- checkpoints

def save_checkpoint(state: dict, path: Path) -> None:
    temp = path.with_name(path.name + ".partial")
    torch.save(state, temp)
    os.replace(temp, path)  # never half a checkpoint, even when killed mid-write


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """A trainer checkpoint, checked against this layout; problems are one-sentence CheckpointErrors."""
    shown = os.fspath(path)
    name = os.path.basename(shown)
    if not os.path.isfile(shown):
        raise CheckpointError(f"Checkpoint '{shown}' does not exist.")
    try:
        ckpt = torch.load(shown, map_location=map_location, weights_only=True)
    except Exception:  # not a torch file, truncated, or holding objects other than tensors and plain data
        raise CheckpointError(f"'{shown}' is not a checkpoint written by this trainer (torch cannot load it).") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"'{name}' is not a checkpoint written by this trainer.")
    missing = [k for k in ("version", "input_dim", "output_dim", "config", "epoch", "model") if k not in ckpt]
    if missing:
        raise CheckpointError(f"Checkpoint '{name}' lacks {', '.join(missing)}, so it cannot be used.")
    if (ckpt["input_dim"], ckpt["output_dim"]) != (INPUT_DIM, OUTPUT_DIM):
        raise CheckpointError(f"Checkpoint '{name}' maps {ckpt['input_dim']} inputs to {ckpt['output_dim']} "
                              f"outputs, but this add-on's layout maps {INPUT_DIM} to {OUTPUT_DIM}.")
    model_from_checkpoint(ckpt, name)  # the weights must fit the stated experts and hidden size
    return ckpt


def model_from_checkpoint(ckpt: dict, name: str = "checkpoint") -> MANN:
    """The checkpoint's MANN (on the CPU, dropout as trained; call .eval() for inference)."""
    try:
        config = TrainConfig.from_dict(ckpt["config"])
    except ConfigError as exc:
        raise CheckpointError(f"Checkpoint '{name}' has unusable settings: {exc}") from None
    model = MANN(config.experts, config.hidden, config.dropout, config.dropout_inputs,
                 gating_indices=GATING_INPUTS[config.gating_inputs])
    try:
        model.load_checkpoint_state(ckpt["model"])
    except (RuntimeError, KeyError, TypeError) as exc:
        first = str(exc).strip().splitlines()
        detail = next((l.strip() for l in first[1:] if l.strip()), first[0] if first else "")[:160]
        raise CheckpointError(f"Checkpoint '{name}' holds weights of another layout ({detail}).") from None
    return model


def _resumed_config(saved: dict, given: TrainConfig, path: Path) -> TrainConfig:
    """The checkpoint's settings with the given run settings; other differences are refused."""
    config = TrainConfig.from_dict(saved)
    changed = [f"{f.name} {getattr(config, f.name)!r}, not {getattr(given, f.name)!r}" for f in fields(TrainConfig)
               if f.name not in RUN_SETTINGS and getattr(config, f.name) != getattr(given, f.name)]
    if changed:
        raise ConfigError(f"'{path}' was trained with other settings ({'; '.join(changed)}); repeat them, "
                          "train into another folder, or start afresh without resuming.")
    for name in RUN_SETTINGS:
        setattr(config, name, getattr(given, name))
    return config


# --------------------------------------------------------------------------- reports

def metric_columns() -> list[str]:
    return (["epoch", "train_loss", "val_loss", "learning_rate", "samples_per_s", "seconds"]
            + [f"val_loss_{s}" for s in STYLE_NAMES])


def write_metrics(out: Path, metrics: list[dict]) -> None:
    temp = out / "metrics.csv.partial"
    with open(temp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(metric_columns())
        for row in metrics:
            writer.writerow(["" if isinstance(row[c], float) and math.isnan(row[c]) else
                             f"{row[c]:.8g}" if isinstance(row[c], float) else row[c] for c in metric_columns()])
    os.replace(temp, out / "metrics.csv")


def plot_losses(out: Path, metrics: list[dict]) -> None:
    # The object-oriented Agg canvas: no pyplot, so no GUI backend and no global state.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4.5), tight_layout=True)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    epochs = [m["epoch"] for m in metrics]
    ax.plot(epochs, [m["train_loss"] for m in metrics], label="train", marker="." if len(epochs) < 30 else None)
    if not all(math.isnan(m["val_loss"]) for m in metrics):
        ax.plot(epochs, [m["val_loss"] for m in metrics], label="validation", marker="." if len(epochs) < 30 else None)
    ax.set(xlabel="epoch", ylabel="MSE of normalised outputs", yscale="log", title="MANN training")
    ax.grid(alpha=0.3)
    lr = ax.twinx()
    lr.plot(epochs, [m["learning_rate"] for m in metrics], color="grey", lw=0.8, ls="--", label="learning rate")
    lr.set_ylabel("learning rate (last batch of the epoch)")
    handles = ax.get_legend_handles_labels()[0] + lr.get_legend_handles_labels()[0]
    ax.legend(handles=handles, loc="upper right")
    fig.savefig(out / "loss.png.partial.png", dpi=100)
    os.replace(out / "loss.png.partial.png", out / "loss.png")


# --------------------------------------------------------------------------- rollouts

ROOT_SPEED_INPUT = input_names().index(f"traj{ROOT_SAMPLE}.speed")  # the path length over the next second


def _share_weights(kinds: np.ndarray, count: int, balance: float) -> np.ndarray:
    """(N,) float64: each row's kind's share of the rows to the power -balance."""
    share = np.bincount(kinds, minlength=count) / max(len(kinds), 1)
    return np.power(share[kinds], -balance)


def window_weights(speeds: np.ndarray, styles: np.ndarray, style_balance: float, speed_balance: float) -> np.ndarray:
    """(N,) float64 drawing weights of windows starting at rows with these (N,) root speeds
    (ROOT_SPEED_INPUT) and (N, 9) style weights: the (argmax) style's share of them to the power
    -style_balance, times the root speed bin's to the power -speed_balance."""
    speed_bin = np.digitize(speeds, SPEED_BINS[:-1])
    return (_share_weights(styles.argmax(axis=1), NUM_STYLES, style_balance)
            * _share_weights(speed_bin, len(SPEED_BINS), speed_balance))


def carry_matrix(config: TrainConfig) -> np.ndarray:
    """(516, 367) the skip the network learns the change from: carry_forward x the pose and
    future trajectory, and carry_quantities' factors for the quantities it names."""
    quantity = output_quantities()
    factor = config.carry_forward * carry_forward_matrix(("traj", "bones")).max(axis=0)
    for name, value in config.carry_quantities.items():
        factor[quantity == name] = value
    return carry_forward_matrix() * factor.astype(np.float32)


def loss_weights(config: TrainConfig) -> np.ndarray:
    """(367,) each output's factor in the loss."""
    quantity, weights = output_quantities(), np.ones(OUTPUT_DIM, np.float32)
    for name, value in config.loss_weights.items():
        weights[quantity == name] = value
    return weights


def initial_weights(model: MANN, path: str) -> None:
    """Load a checkpoint's network (or a model file's: .onnx, such as the shipped model) into a
    freshly built model. Its input layers are re-expressed for the model's input normalisation,
    so another dataset (another root smoothing, say) starts from the same function. The model
    keeps its own skip and output normalisation: with the same skip the output layer is
    re-expressed too, with another the network's normalised output carries over as it is.
    (Rescaling the output layer to keep the network's share of the raw output the same instead
    adds the checkpoint's share of a quantity to a skip that now carries it whole; measured
    worse, 2026-12-12.)"""
    source = _model_file_state(path) if path.lower().endswith(".onnx") else load_checkpoint(path)["model"]
    if not torch.equal(source["gating_indices"].cpu(), model.gating_indices.cpu()):
        raise CheckpointError(f"Cannot start from '{path}': its experts are gated by {len(source['gating_indices'])} "
                              f"inputs, this run's gating_inputs by {len(model.gating_indices)}.")
    source = {name: value.to(torch.float64) if value.is_floating_point() else value for name, value in source.items()}
    own = {name: getattr(model, name).detach().cpu().to(torch.float64)
           for name in ("x_mean", "x_std", "y_mean", "y_std", "carry_w", "contact_w")}
    state = {**source, **own}
    # (x - m) / s = (x - m') / s' * (s' / s) + (m' - m) / s: each input layer's rows scale, the shift
    # joins the biases (every expert's alike: the blend sums to 1).
    scale, shift = own["x_std"] / source["x_std"], (own["x_mean"] - source["x_mean"]) / source["x_std"]
    gated = model.gating_indices.cpu()
    state["expert0_w"] = source["expert0_w"] * scale[:, None]
    state["expert0_b"] = source["expert0_b"] + (shift @ source["expert0_w"]).view_as(source["expert0_b"])
    state["gate0_w"] = source["gate0_w"] * scale[gated, None]
    state["gate0_b"] = source["gate0_b"] + shift[gated] @ source["gate0_w"]
    same_skip = all(name in source and torch.equal(source[name].float(), own[name].float())
                    for name in ("carry_w", "contact_w"))
    if same_skip:  # h s + m = h' s' + m': the last layer's columns scale, the shift joins its biases
        last = f"expert{NUM_LAYERS - 1}"
        ratio = source["y_std"] / own["y_std"]
        state[f"{last}_w"] = source[f"{last}_w"] * ratio.repeat(model.experts)
        state[f"{last}_b"] = source[f"{last}_b"] * ratio + (source["y_mean"] - own["y_mean"]) / own["y_std"]
    model.load_checkpoint_state({name: value.float() if value.is_floating_point() else value
                                 for name, value in state.items()})


def _model_file_state(path: str) -> dict:
    """A model file's weights as a MANN state dict; problems are one-sentence CheckpointErrors."""
    try:
        weights, _ = read_mann_weights(path)
        return from_mann_weights(weights).state_dict()
    except (OSError, MannError, ValueError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).rstrip(".")
        raise CheckpointError(f"Cannot start from the model file '{path}' ({reason}).") from None


STANCE_POSITION_UNIT = 0.02  # m: the stance loss's unit of position error
_PAW_COLUMNS = torch.as_tensor(PAW_OUTPUT_COLUMNS)
_PAW_INPUT_COLUMNS = torch.as_tensor(PAW_INPUT_COLUMNS)


def stance_error(raw: torch.Tensor, standing: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """Mean over paws and rows of the standing paws' squared position error (in units of
    STANCE_POSITION_UNIT) and predicted ground speed (in units of PLANTED_SPEED): a standing paw
    stays where the data has it, at its height, and says it does not move. The mean squared error of
    all outputs weighs a paw's few centimetres so little that the network trades its footfalls for
    smooth arcs that sink and slide."""
    paws = raw[:, _PAW_COLUMNS[:, None] + torch.arange(BONE_WIDTH, device=raw.device)]
    error = (((paws[..., :3] - position) / STANCE_POSITION_UNIT).square().sum(dim=-1)
             + (paws[..., 9].square() + paws[..., 11].square()) / PLANTED_SPEED ** 2)
    return (error * standing).mean()


def slide_error(x_raw: torch.Tensor, raw: torch.Tensor, standing: torch.Tensor, motion: torch.Tensor) -> torch.Tensor:
    """Mean over paws and rows of the standing paws' squared move over the ground from the raw
    input's pose (the input frame, relative to the root before it) to the raw prediction (the
    next frame, relative to the input frame's root), carried into one frame by the root motion
    between those roots (`motion`, dx m/s, dyaw rad/s, dz m/s), plus their predicted velocity's
    ground speed, both in units of PLANTED_SPEED: what the quality report counts as sliding, as
    the run-time pose step moves a bone (half the prediction, half the last position plus the
    velocity). (The stance loss's unit, 2 cm, lets a paw wander a centimetre a frame, 0.6 m/s.)"""
    before = x_raw[:, _PAW_INPUT_COLUMNS[:, None] + torch.arange(3, device=raw.device)]
    paws = raw[:, _PAW_COLUMNS[:, None] + torch.arange(BONE_WIDTH, device=raw.device)]
    angle = motion[:, 1:2] / FPS
    dx, dz = ground_step(before, paws[..., :3], motion, torch.cos(angle), torch.sin(angle))
    error = (dx.square() + dz.square()) * FPS ** 2 + paws[..., 9].square() + paws[..., 11].square()
    return (error * standing).mean() / PLANTED_SPEED ** 2


def fed_back_input(model: MANN, x_next: torch.Tensor, x: torch.Tensor, prediction: torch.Tensor,
                   raw: torch.Tensor | None = None, motion: torch.Tensor | None = None) -> torch.Tensor:
    """The next normalised input of a rollout as the run-time loop builds it: the mocap's
    trajectory (x_next's; the authored control stands in for it) and the pose the network
    predicted (`prediction`, its normalised output for the normalised input x) as the model
    file outputs it (`raw`, where the caller has it). With `motion` (the root motion from x's
    input frame's root to the prediction's), its positions as the run-time pose step moves them
    (footfalls.pose_step: averaged with x's, moved by that motion, plus the predicted velocity)."""
    assert INPUT.bones.stop == INPUT_DIM  # the pose is the input's last block
    if raw is None:
        raw = model.raw_output(x * model.x_std + model.x_mean, prediction)
    mean, std = model.x_mean[INPUT.bones], model.x_std[INPUT.bones]
    pose = raw[:, OUTPUT.bones]
    if motion is not None:
        bones = pose.reshape(len(pose), NUM_BONES, BONE_WIDTH)
        shown = (x[:, INPUT.bones] * std + mean).reshape(len(x), NUM_BONES, BONE_WIDTH)[..., :3]
        angle = motion[:, 1:2] / FPS
        stepped = pose_step(shown, bones[..., :3], bones[..., 9:12], motion, torch.cos(angle), torch.sin(angle))
        pose = torch.cat([torch.stack(stepped, -1), bones[..., 3:]], -1).reshape(len(pose), -1)
    return torch.cat([x_next[:, :INPUT.bones.start], (pose - mean) / std], 1)


# --------------------------------------------------------------------------- training

# The trajectory samples' positions, directions, velocities and speeds (not their styles), but
# the root sample's position and direction: the root frame's own, 0 and straight ahead always.
_PATH_INPUTS = torch.from_numpy(np.setdiff1d(
    INPUT.traj.start + np.add.outer(np.arange(NUM_SAMPLES) * TRAJ_IN_WIDTH, np.arange(TRAJ_IN_WIDTH - NUM_STYLES)),
    INPUT.traj.start + ROOT_SAMPLE * TRAJ_IN_WIDTH + np.arange(4)))


def _future_follows() -> np.ndarray:
    """(516, 367) the input's future samples (+1/6 .. +5/6 s) onto the output's: the carry-forward
    copy of the trajectory without the root sample, which is the root frame's own in both."""
    follows = carry_forward_matrix(("traj",))
    follows[INPUT.traj.start + ROOT_SAMPLE * TRAJ_IN_WIDTH + np.arange(TRAJ_IN_WIDTH)] = 0.0
    return follows


_FUTURE_FOLLOWS = _future_follows()


def trajectory_offset(n: int, noise: float, device: torch.device) -> torch.Tensor:
    """(n, INPUT_DIM) normalised offsets for n rollout windows: Gaussian of std `noise` on the
    trajectory samples' positions, directions, velocities and speeds (`_PATH_INPUTS`), 0 on their
    styles, the root sample's position and direction, and the pose (TrainConfig.trajectory_noise)."""
    offset = torch.zeros(n, INPUT_DIM, device=device)
    offset[:, _PATH_INPUTS] = noise * torch.randn(n, len(_PATH_INPUTS), device=device)
    return offset


# A window "moves" (hold_approach) from this root speed on (m/s): the dog enters a stand from 0.07.
APPROACH_SPEED = 0.5
# The trajectory samples' style columns (12, 9), and the static styles a held point may ask for.
_STYLE_INPUTS = torch.from_numpy(INPUT.traj.start + np.add.outer(np.arange(NUM_SAMPLES) * TRAJ_IN_WIDTH,
                                                                 TRAJ_IN_WIDTH - NUM_STYLES + np.arange(NUM_STYLES)))
_STATIC_STYLES = torch.tensor([STYLE_NAMES.index(s) for s in STATIC_STYLES])


def hold_approach_plan(moving: torch.Tensor, share: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For rollout windows (moving: (n,) bool), which get a held style's approach (TrainConfig.
    hold_approach), its static style's one-hot (n, 9) and its arrival (n,), seconds after the
    window's first frame."""
    n = len(moving)
    chosen = moving & (torch.rand(n, device=moving.device) < share)
    style = F.one_hot(_STATIC_STYLES.to(moving.device)[torch.randint(len(_STATIC_STYLES), (n,), device=moving.device)],
                      NUM_STYLES).float()
    arrival = torch.rand(n, device=moving.device) * (HOLD_STYLE_LEAD + float(SAMPLE_OFFSETS[-1]))
    return chosen, style, arrival


def with_hold_approach(x: torch.Tensor, plan, step: int, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Normalised inputs x (n, 516) at rollout step `step` with the plan's static style blended into
    each trajectory sample's styles as the timeline blends a held point's in: smoothly over the
    HOLD_STYLE_LEAD before the arrival, fully from it on."""
    chosen, style, arrival = plan
    after = torch.as_tensor(SAMPLE_OFFSETS, dtype=x.dtype, device=x.device) - (arrival[:, None] - step / FPS)
    u = (after / HOLD_STYLE_LEAD + 1.0).clamp(0.0, 1.0)
    blend = (u * u * (3.0 - 2.0 * u) * chosen[:, None])[..., None]  # (n, 12, 1)
    columns = _STYLE_INPUTS.to(x.device)
    raw = x[:, columns] * std[columns] + mean[columns]
    out = x.clone()
    out[:, columns] = (raw + blend * (style[:, None] - raw) - mean[columns]) / std[columns]
    return out


def make_optimiser(model: MANN, config: TrainConfig, batches_per_epoch: int):
    decay = config.weight_decay
    if config.weight_decay_normalised:
        # torch's AdamW shrinks by lr_t * decay; Loshchilov & Hutter's normalised decay
        # shrinks by (lr_t / lr) * weight_decay / sqrt(batches per epoch * T_0).
        decay = config.weight_decay / (config.learning_rate * math.sqrt(batches_per_epoch * config.restart_epochs))
    # fused: one kernel over all parameters (CPU and CUDA); at batch 32 the optimiser step
    # costs about as much as the network, and fusing roughly halves it.
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, betas=(0.9, 0.999), eps=1e-8,
                                  weight_decay=decay, fused=True)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(
        optimiser, T_0=config.restart_epochs, T_mult=config.restart_mult, eta_min=config.min_learning_rate)
    return optimiser, scheduler


def scaled_mse(prediction: torch.Tensor, target: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return ((prediction - target) * scale).square().mean()


@torch.no_grad()
def validation_losses(model: MANN, x: torch.Tensor, y: torch.Tensor, style: torch.Tensor, batch: int,
                      dist: Distributed, scale: torch.Tensor) -> tuple[float, list[float]]:
    """Mean MSE over the validation rows, overall and per (argmax) style; NaN where no rows."""
    model.eval()
    sums = torch.zeros(2, NUM_STYLES, dtype=torch.float64, device=x.device)  # error sums, row counts
    for start in range(dist.rank * batch, len(x), batch * dist.world):  # DDP: each rank a share
        rows = slice(start, start + batch)
        err = ((model(x[rows]) - y[rows]) * scale).square().mean(dim=1).double()
        onehot = F.one_hot(style[rows], NUM_STYLES).double()
        sums[0] += err @ onehot
        sums[1] += onehot.sum(dim=0)
    sums = dist.sum(sums).cpu().numpy()
    total = float(sums[0].sum() / sums[1].sum()) if sums[1].sum() else math.nan
    return total, [float(s / c) if c else math.nan for s, c in zip(*sums)]


def train(config: TrainConfig, dataset_path: str | os.PathLike, out_dir: str | os.PathLike | None = None,
          resume: bool = True) -> dict:
    """Train (or continue from <out>/last.pt) and return a summary of the run."""
    config = config.validate()
    dist = Distributed()
    try:
        summary = _train(config, dataset_path, Path(out_dir or config.out_dir), resume, dist)
    except BaseException:
        dist.close(wait_for_all=False)  # the other ranks may never reach a barrier
        raise
    dist.close()
    return summary


def _train(config: TrainConfig, dataset_path, out: Path, resume: bool, dist: Distributed) -> dict:
    device = resolve_device(config.device, dist.local_rank)
    dist.start(device)
    if config.threads:
        torch.set_num_threads(config.threads)
    is_main = dist.rank == 0
    data = Dataset.load(dataset_path)
    last_path, best_path = out / "last.pt", out / "best.pt"
    ckpt = load_checkpoint(last_path) if resume and last_path.exists() else None
    if ckpt:
        config = _resumed_config(ckpt["config"], config, last_path)
        if ckpt["dataset"] != {"rows": data.rows, "groups": data.group_names.tolist()}:
            raise DatasetError(f"'{last_path}' was trained on another dataset than '{dataset_path}'; "
                               "train into another folder or without resuming.")
    if config.batch_size % dist.world:
        raise ConfigError(f"batch_size {config.batch_size} does not split evenly over {dist.world} processes.")

    val_groups = ckpt["split"]["validation_groups"] if ckpt else split_groups(data, config)
    is_val = np.isin(data.group_names[data.group], val_groups)
    train_rows, val_rows = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    if len(train_rows) == 0:
        raise DatasetError(f"The training split is empty: all {len(val_groups)} clips are held out for validation.")
    batches = len(train_rows) // config.batch_size  # the remainder (< one batch) is dropped, differently each epoch
    if batches == 0:
        raise DatasetError(f"The training split has {len(train_rows)} rows, fewer than one batch of "
                           f"{config.batch_size}; lower batch_size.")
    # A batch of rollouts holds batch_size frames: batch_size // rollout_steps windows.
    windows = config.batch_size // config.rollout_steps
    if windows % dist.world:
        raise ConfigError(f"batch_size // rollout_steps = {windows} rollouts per batch do not split evenly "
                          f"over {dist.world} processes.")
    starts = rollout_starts(data.continues()[train_rows], config.rollout_steps)
    first_rows = train_rows[starts]
    start_weights = torch.from_numpy(window_weights(data.X[first_rows, ROOT_SPEED_INPUT], data.styles[first_rows],
                                                    config.style_balance, config.speed_balance))
    if len(starts) < batches * windows:
        raise DatasetError(f"The training clips are too short for rollouts of {config.rollout_steps} frames; "
                           "lower rollout_steps.")

    if config.stance_loss or config.slide_loss:
        standing, stance_position = (torch.from_numpy(a[train_rows]).to(device) for a in stance_targets(data.Y))
    uses_motion = bool(config.slide_loss) or config.rollout_feedback == "pose_step"
    if uses_motion:
        motion, arrived = arrival_motion(data.Y, data.continues())
        arrival = torch.from_numpy(motion[train_rows]).to(device)
    if config.slide_loss:
        slide_valid = torch.from_numpy(arrived[train_rows, None]).to(device)
        slide_standing = standing * slide_valid
    carry = carry_matrix(config)
    contact_carry = contact_carry_matrix() * bool(carry.any())
    # What the network learns: the change from the carried-forward input.
    targets = data.Y - data.X @ carry - input_contacts(data.X) @ contact_carry
    stats = normalisation(data.X[train_rows], targets[train_rows])
    # The loss weighs each output's error by the spread of the output itself, not of the change
    # the network learns: the evaluation's yardstick. (Scaled by the change's much smaller
    # spread, a pose drifting a centimetre in a rollout would drown every other error.)
    # loss_weights then weigh quantities up or down.
    loss_scale = torch.from_numpy(stats["y_std"] / safe_std(data.Y[train_rows]).astype(np.float32)).to(device)
    train_loss_scale = loss_scale * torch.from_numpy(np.sqrt(loss_weights(config))).to(device)
    model = MANN(config.experts, config.hidden, config.dropout, config.dropout_inputs, seed=config.seed,
                 gating_indices=GATING_INPUTS[config.gating_inputs])
    model.set_carry_forward(carry, contact_carry)
    model.set_normalisation(**stats)
    model.to(device)
    optimiser, scheduler = make_optimiser(model, config, batches)
    metrics, best, start = [], {"epoch": 0, "loss": math.inf}, 0
    if config.init_from and not ckpt:
        initial_weights(model, config.init_from)
    if ckpt:
        model.load_checkpoint_state(ckpt["model"])
        optimiser.load_state_dict(ckpt["optimizer"])  # moves its state to the parameters' device
        scheduler.load_state_dict(ckpt["scheduler"])
        metrics, best, start = list(ckpt["metrics"]), dict(ckpt["best"]), ckpt["epoch"]
    net = model
    if dist.active:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device] if device.type == "cuda" else None)

    def normalised(array, rows, mean, std):  # one copy of the rows, normalised in place, on the device
        values = array[rows]
        values -= mean
        values /= std
        return torch.from_numpy(values).to(device)
    x_train, x_val = (normalised(data.X, rows, stats["x_mean"], stats["x_std"]) for rows in (train_rows, val_rows))
    y_train, y_val = (normalised(targets, rows, stats["y_mean"], stats["y_std"]) for rows in (train_rows, val_rows))
    val_style = torch.from_numpy(data.styles[val_rows].argmax(axis=1)).to(device)
    if config.hold_approach:
        moving = torch.from_numpy(data.X[train_rows, ROOT_SPEED_INPUT] > APPROACH_SPEED).to(device)
    # How normalised input noise moves the normalised target through the carry-forward skip.
    noise_to_target = torch.from_numpy(stats["x_std"][:, None] * carry / stats["y_std"][None, :]).to(device)

    # How a trajectory offset moves the normalised target: the future samples follow the input's,
    # as the loop's future follows the authored path (the pose's targets stay the data's).
    offset_to_target = torch.from_numpy(stats["x_std"][:, None] * _FUTURE_FOLLOWS / stats["y_std"][None, :]).to(device)

    def moved_target(rows, x, offset=None):
        """The data's target, moved through the carry-forward skip by how far x (noisy, or fed
        back) is from the data's input, and its future samples by the trajectory `offset`."""
        target = y_train[rows] - (x - x_train[rows]) @ noise_to_target
        return target if offset is None else target + offset @ offset_to_target
    dataset_info = {"rows": data.rows, "groups": data.group_names.tolist()}
    del data, targets  # the raw arrays are no longer needed

    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        if ckpt:
            print(f"resuming {last_path} after epoch {start} of {config.epochs}")
        else:
            print(f"training on {len(train_rows)} rows ({batches} batches of {config.batch_size}), validating on "
                  f"{len(val_rows)} rows of {len(val_groups)} clips, device {device}, {dist.world} process(es)")
    local_batch = config.batch_size // dist.world
    low_precision = config.precision == "bfloat16"

    def predict(x):
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=low_precision):
            return net(x).float()
    for epoch in range(start, config.epochs):
        torch.manual_seed(epoch_seed(config.seed, epoch, dist.rank))  # dropout masks
        shuffle = torch.Generator().manual_seed(epoch_seed(config.seed, epoch))
        balanced = config.style_balance or config.speed_balance
        order = (torch.multinomial(start_weights, batches * windows, replacement=True, generator=shuffle) if balanced
                 else torch.randperm(len(starts), generator=shuffle)[:batches * windows])
        # Every rank draws the same order and takes its own share of each global batch.
        order = torch.from_numpy(starts)[order].view(batches, windows)[:, dist.rank::dist.world]
        order = order.to(device)
        net.train()
        loss_sum = torch.zeros((), device=device)
        bar = tqdm(total=batches * config.batch_size, unit="sample", unit_scale=True, leave=False, dynamic_ncols=True,
                   desc=f"epoch {epoch + 1}/{config.epochs}",
                   disable=None if config.progress and is_main else True)  # None: only on a terminal
        began = time.perf_counter()
        for b in range(batches):
            rows = order[b]
            x = x_train[rows]
            if config.input_noise > 0:
                x = x + config.input_noise * torch.randn_like(x)
            offset = trajectory_offset(len(rows), config.trajectory_noise, device) if config.trajectory_noise else None
            if offset is not None:
                x = x + offset
            approach = hold_approach_plan(moving[rows], config.hold_approach) if config.hold_approach else None
            if approach is not None:
                x = with_hold_approach(x, approach, 0, model.x_mean, model.x_std)
            prediction = predict(x)
            target = (moved_target(rows, x, offset) if config.input_noise > 0 or offset is not None else
                      y_train[rows])
            loss = scaled_mse(prediction, target, train_loss_scale)
            for step in range(config.rollout_steps):
                # The root motion from the input's root to the prediction's: the data's at the first
                # step, then the one the network predicted a step before, which moves the root at run
                # time. Detached: trained through it, the root followed the paws off the paths.
                if step:
                    rows = rows + 1
                    x_next = x_train[rows] if offset is None else x_train[rows] + offset
                    if approach is not None:
                        x_next = with_hold_approach(x_next, approach, step, model.x_mean, model.x_std)
                    x = fed_back_input(model, x_next, x, prediction, raw,
                                       motion if config.rollout_feedback == "pose_step" else None)
                    motion = raw[:, OUTPUT.root].detach() if uses_motion else None
                    prediction = predict(x)
                    loss = loss + scaled_mse(prediction, moved_target(rows, x, offset), train_loss_scale)
                else:
                    motion = arrival[rows] if uses_motion else None
                x_raw = x * model.x_std + model.x_mean
                raw = model.raw_output(x_raw, prediction)
                if config.stance_loss:
                    loss = loss + config.stance_loss * stance_error(raw, standing[rows], stance_position[rows])
                if config.slide_loss:
                    # The network's own contacts are detached: saying "up" must not be a way out.
                    held = (slide_standing[rows] if config.slide_paws == "data" else
                            raw[:, OUTPUT.contacts].detach().clamp(0.0, 1.0) * slide_valid[rows])
                    loss = loss + config.slide_loss * slide_error(x_raw, raw, held, motion)
            loss = loss / config.rollout_steps
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            last_lr = optimiser.param_groups[0]["lr"]
            scheduler.step(epoch + (b + 1) / batches)  # fractional epochs: the cosine moves every batch
            loss_sum += loss.detach()
            bar.update(local_batch * dist.world)
            if b % 100 == 99:
                bar.set_postfix(loss=f"{loss_sum.item() / (b + 1):.4f}", refresh=False)
        bar.close()
        train_loss = float(dist.sum(loss_sum.double()).item() / (batches * dist.world))  # .item() syncs a GPU
        seconds = time.perf_counter() - began  # training only, not validation
        val_loss, per_style = validation_losses(model, x_val, y_val, val_style, config.eval_batch_size, dist,
                                                loss_scale)
        row = {"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss,
               "learning_rate": float(last_lr),  # of the epoch's last batch (the next may restart)
               "samples_per_s": batches * config.batch_size / seconds, "seconds": seconds,
               **{f"val_loss_{s}": v for s, v in zip(STYLE_NAMES, per_style)}}
        metrics.append(row)
        score = train_loss if math.isnan(val_loss) else val_loss  # no validation clips: the best train loss
        improved = score < best["loss"]
        if improved:
            best = {"epoch": epoch + 1, "loss": score}
        if not is_main:
            continue
        print(f"epoch {epoch + 1}/{config.epochs}: train {train_loss:.5f}, validation {val_loss:.5f}, "
              f"{row['samples_per_s']:,.0f} samples/s{' (best)' if improved else ''}", flush=True)
        save_last = (epoch + 1) % config.checkpoint_every == 0 or epoch + 1 == config.epochs
        if save_last or improved:
            state = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                     "input_dim": INPUT_DIM, "output_dim": OUTPUT_DIM, "config": config.to_dict(),
                     "epoch": epoch + 1, "model": model.state_dict(), "optimizer": optimiser.state_dict(),
                     "scheduler": scheduler.state_dict(), "train_loss": train_loss, "val_loss": val_loss,
                     "split": {"validation_groups": list(val_groups), "train_rows": len(train_rows),
                               "validation_rows": len(val_rows)},
                     "normalisation": {k: torch.from_numpy(v) for k, v in stats.items()},
                     "dataset": dataset_info, "metrics": metrics, "best": best}
            save_checkpoint(state, last_path if save_last else best_path)
            if save_last and improved:
                shutil.copyfile(last_path, best_path.with_name("best.pt.partial"))
                os.replace(best_path.with_name("best.pt.partial"), best_path)
        write_metrics(out, metrics)
        plot_losses(out, metrics)

    final = metrics[-1] if metrics else {}
    return {"out_dir": str(out), "epochs": config.epochs, "train_rows": len(train_rows),
            "validation_rows": len(val_rows), "validation_groups": list(val_groups),
            "train_loss": final.get("train_loss"), "val_loss": final.get("val_loss"),
            "best_epoch": best["epoch"], "best_loss": best["loss"],
            "last": str(last_path), "best": str(best_path)}


def train_command(dataset: str | os.PathLike, out: str | os.PathLike | None = None,
                  config_file: str | os.PathLike | None = None, overrides: list[str] | dict | None = None,
                  preset: str | None = None, resume: bool = True) -> dict:
    """`python -m trainer train DATASET [--out DIR] [--config FILE] [--preset NAME] [--no-resume] [--key value ...]`."""
    config = load_config(config_file, overrides, preset)
    return train(config, dataset, out or config.out_dir, resume=resume)

