"""The Mode-Adaptive Neural Network in PyTorch, computing exactly what the ONNX graph computes.

Parameters and buffers carry the names of the model file's initializers
(`mann_model.MannWeights`): gate{l}_w (in, out), gate{l}_b, expert{l}_w
(in, E * out) with column e * out + o = expert e's output o, expert{l}_b (E, out),
and the normalisation x_mean, x_std, y_mean, y_std. So the state dict *is* the
model file, and `to_mann_weights` / `from_mann_weights` are plain copies.

`forward` maps normalised inputs to normalised outputs (what is trained: with
`carry_w` set, the change from the carried-forward input); `forward_raw` wraps it
in the normalisation and adds the skips, as the exported graph does.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from blender_addon.core.features import (AXIS_GROUPS, AXIS_MIN_NORM, CONTACT_HEIGHT, CONTACT_HEIGHT_INPUTS,
                                         CONTACT_SPEED, CONTACT_VELOCITY_INPUTS,
                                         GATING_INDICES, GATING_INPUTS, INPUT_DIM, OUTPUT_DIM)
from blender_addon.core.skeleton import CONTACT_SITES
from blender_addon.core.mann_model import GATING_HIDDEN, NUM_LAYERS, MannWeights

STATISTICS = ("x_mean", "x_std", "y_mean", "y_std")


class MANN(nn.Module):
    def __init__(self, experts: int = 8, hidden: int = 512, dropout: float = 0.3, dropout_inputs: bool = True,
                 gating_hidden: int = GATING_HIDDEN, seed: int | None = None,
                 gating_indices: np.ndarray = GATING_INDICES):
        super().__init__()
        self.experts, self.hidden = experts, hidden
        self.dropout, self.dropout_inputs = dropout, dropout_inputs
        self.gate_dims = (len(gating_indices), gating_hidden, gating_hidden, experts)
        self.main_dims = (INPUT_DIM, hidden, hidden, OUTPUT_DIM)
        for name, size in zip(STATISTICS, (INPUT_DIM, INPUT_DIM, OUTPUT_DIM, OUTPUT_DIM)):
            self.register_buffer(name, torch.zeros(size) if name.endswith("mean") else torch.ones(size))
        self.register_buffer("gating_indices", torch.as_tensor(gating_indices, dtype=torch.long))
        # A fixed skip added to the raw output (features.carry_forward_matrix when the network
        # learns only the change from the carried-forward input; zero otherwise).
        self.register_buffer("carry_w", torch.zeros(INPUT_DIM, OUTPUT_DIM))
        # ... and the input's contact state (features.input_contacts) through (4, 367) contact_w.
        self.register_buffer("contact_w", torch.zeros(len(CONTACT_SITES), OUTPUT_DIM))
        self.register_buffer("contact_height_inputs", torch.as_tensor(CONTACT_HEIGHT_INPUTS), persistent=False)
        self.register_buffer("contact_velocity_inputs", torch.as_tensor(CONTACT_VELOCITY_INPUTS), persistent=False)
        self.register_buffer("axis_groups", torch.as_tensor(AXIS_GROUPS), persistent=False)
        for l in range(NUM_LAYERS):
            g_in, g_out = self.gate_dims[l:l + 2]
            m_in, m_out = self.main_dims[l:l + 2]
            setattr(self, f"gate{l}_w", nn.Parameter(torch.empty(g_in, g_out)))
            setattr(self, f"gate{l}_b", nn.Parameter(torch.empty(g_out)))
            setattr(self, f"expert{l}_w", nn.Parameter(torch.empty(m_in, experts * m_out)))
            setattr(self, f"expert{l}_b", nn.Parameter(torch.empty(experts, m_out)))
        self.reset_parameters(seed)

    @torch.no_grad()
    def reset_parameters(self, seed: int | None = None) -> None:
        """MANN's init: experts uniform in +-sqrt(6 / (in * out)), gating Glorot, biases 0."""
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        for l in range(NUM_LAYERS):
            for name, (n_in, n_out), bound in (
                    (f"gate{l}_w", self.gate_dims[l:l + 2], math.sqrt(6 / sum(self.gate_dims[l:l + 2]))),
                    (f"expert{l}_w", self.main_dims[l:l + 2], math.sqrt(6 / math.prod(self.main_dims[l:l + 2])))):
                p = getattr(self, name)
                # Drawn on the CPU, so a seed gives the same model on every device.
                p.copy_(torch.rand(p.shape, generator=gen) * (2 * bound) - bound)
            getattr(self, f"gate{l}_b").zero_()
            getattr(self, f"expert{l}_b").zero_()

    @torch.no_grad()
    def set_carry_forward(self, matrix, contacts) -> None:
        self.carry_w.copy_(torch.as_tensor(np.asarray(matrix), dtype=torch.float32))
        self.contact_w.copy_(torch.as_tensor(np.asarray(contacts), dtype=torch.float32))

    @torch.no_grad()
    def set_normalisation(self, x_mean, x_std, y_mean, y_std) -> None:
        for name, value in zip(STATISTICS, (x_mean, x_std, y_mean, y_std)):
            getattr(self, name).copy_(torch.as_tensor(np.asarray(value), dtype=torch.float32))

    def load_checkpoint_state(self, state: dict) -> None:
        """load_state_dict, accepting checkpoints written before the skips existed (none)."""
        self.load_state_dict({"carry_w": torch.zeros_like(self.carry_w),
                              "contact_w": torch.zeros_like(self.contact_w), **state})

    def _drop(self, h: torch.Tensor, is_input: bool) -> torch.Tensor:
        p = self.dropout if (self.dropout_inputs or not is_input) else 0.0
        return F.dropout(h, p, self.training) if p > 0 else h

    def blend_weights(self, xn: torch.Tensor) -> torch.Tensor:
        """The gating network: (N, 516) normalised inputs -> (N, E) expert weights."""
        g = xn[:, self.gating_indices]
        for l in range(NUM_LAYERS):
            g = torch.addmm(getattr(self, f"gate{l}_b"), self._drop(g, l == 0), getattr(self, f"gate{l}_w"))
            g = F.elu(g) if l < NUM_LAYERS - 1 else g
        return torch.softmax(g, dim=-1)

    def forward(self, xn: torch.Tensor) -> torch.Tensor:
        """(N, 516) normalised inputs -> (N, 367) normalised outputs."""
        blend = self.blend_weights(xn)
        h = xn
        for l in range(NUM_LAYERS):
            w, b = getattr(self, f"expert{l}_w"), getattr(self, f"expert{l}_b")
            # One GEMM gives every expert's output; blending them with the gate equals
            # running the per-sample blended weights sum_e w_e A_e of MANN.
            every = (self._drop(h, l == 0) @ w).view(len(h), self.experts, -1)   # (N, E, out)
            h = torch.bmm(blend.unsqueeze(1), every).squeeze(1) + blend @ b
            h = F.elu(h) if l < NUM_LAYERS - 1 else h
        return h

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.x_mean) / self.x_std

    def input_contacts(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 4) features.input_contacts of raw inputs."""
        low = x[:, self.contact_height_inputs] < CONTACT_HEIGHT
        slow = x[:, self.contact_velocity_inputs].square().sum(dim=-1) < CONTACT_SPEED ** 2
        return (low & slow).to(x.dtype)

    def raw_output(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The raw outputs (N, 367) for raw inputs x (N, 516) whose normalised network output
        is h: denormalised, the skips added, the axis vectors of unit length."""
        y = h * self.y_std + self.y_mean + x @ self.carry_w + self.input_contacts(x) @ self.contact_w
        return unit_axes(y, self.axis_groups)

    def forward_raw(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 516) raw inputs -> (N, 367) raw outputs: the exported graph's function."""
        return self.raw_output(x, self(self.normalise(x)))


def unit_axes(y: torch.Tensor, groups: torch.Tensor) -> torch.Tensor:
    """features.unit_axes in torch: every bone's forward and up vector in y scaled to length 1."""
    norm = (y.square() @ groups).clamp_min(AXIS_MIN_NORM ** 2).sqrt()
    return y * ((1.0 / norm) @ groups.T + (1.0 - groups.sum(dim=1)))


def unwrap(model: nn.Module) -> MANN:
    """The MANN inside a DistributedDataParallel (or torch.compile) wrapper."""
    while not isinstance(model, MANN):
        model = getattr(model, "module", None) or getattr(model, "_orig_mod")
    return model


def to_mann_weights(model: nn.Module) -> MannWeights:
    """The model's parameters as model-file arrays (float32 on the CPU)."""
    state = unwrap(model).state_dict()
    arrays = {name: state[name].detach().cpu().numpy().astype(np.int64 if name == "gating_indices" else np.float32)
              for name in MannWeights.__dataclass_fields__}
    return MannWeights(**arrays)


def from_mann_weights(weights: MannWeights, dropout: float = 0.0, dropout_inputs: bool = True) -> MANN:
    """A MANN holding `weights` (the inverse of `to_mann_weights`)."""
    if not any(np.array_equal(weights.gating_indices, known) for known in GATING_INPUTS.values()):
        raise ValueError("the weights use gating inputs that this add-on's layout does not know")
    model = MANN(weights.experts, weights.hidden, dropout, dropout_inputs, gating_indices=weights.gating_indices)
    model.load_state_dict({name: torch.from_numpy(np.array(value)) for name, value in weights.arrays().items()})
    return model
