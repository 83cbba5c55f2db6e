"""The MANN model file: its ONNX graph, initializer names and metadata contract.

This module is the single definition of what a model file holds. The trainer
exports through `write_mann_onnx`, the numpy engine reads through
`read_mann_weights`, and both engines refuse a file that `validate_metadata`
rejects, so the three cannot drift apart.

Forward pass (REFERENCE_IMPL.md §3.7, §4.1), with x the raw (N, 516) input:
    xn = (x - x_mean) / x_std
    g  = elu(xn[:, gating_indices] @ gate0_w + gate0_b)      (N, 32)
    g  = elu(g @ gate1_w + gate1_b)                          (N, 32)
    w  = softmax(g @ gate2_w + gate2_b)                      (N, E)
    h  = sum_e w[:, e] * (h @ A_l[e]) + w @ expert{l}_b      for l = 0, 1, 2, ELU after 0 and 1
    y  = h * y_std + y_mean + x @ carry_w                    (N, 367)
         + features.input_contacts(x) @ contact_w
    y  = features.unit_axes(y)                               every bone's forward, up: length 1
(carry_w and contact_w are zero unless the model learns the change from its input.)
This equals MANN's per-sample blended weights W_l = sum_e w_e A_l[e]. All experts
of a layer are stored side by side as expert{l}_w, shape (in, E * out), column
e * out + o being expert e's output o, so the graph runs one GEMM per layer.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace

import numpy as np

from .errors import ModelError
from .features import (AXIS_GROUPS, AXIS_MIN_NORM, AXIS_OTHER, CONTACT_HEIGHT, CONTACT_HEIGHT_INPUTS, CONTACT_SPEED,
                       CONTACT_VELOCITY_INPUTS, FPS, GATING_INDICES, GATING_INPUTS, INPUT_DIM, LAYOUT_VERSION, OUTPUT_DIM,
                       SAMPLE_OFFSETS, STYLE_NAMES)
from .onnx_format import FLOAT, Node, OnnxFormatError, ValueInfo, encode_model, read_model, write_model
from .skeleton import BONE_NAMES, CONTACT_SITES

OPSET = 17
GATING_HIDDEN = 32
DEFAULT_EXPERTS = 8
DEFAULT_HIDDEN = 512
NUM_LAYERS = 3
OFFSET_TOLERANCE = 1e-4
STAND_IN_TRAINED_ON = "nothing: random weights (stand-in for tests)"
STAND_IN_LICENSE = "none needed: a stand-in with random weights, trained on no data"

# 8-bit expert weights (`mann_onnx_bytes(..., int8_experts=True)`): each column of an expert matrix
# keeps one float scale and integer codes within +-INT8_LEVELS; each layer's input is rounded per
# row to +-ACTIVATION_LEVELS of its largest magnitude, and onnxruntime sums the products in int32.
# The codes stop at 63, not 127: x86's AVX2 kernel adds pairs of uint8 x int8 products in int16,
# which saturates past 2 x 255 x 63 (measured with 127: errors of 5 where 63 gives 1e-6).
INT8_LEVELS = 63
ACTIVATION_LEVELS = 127
ACTIVATION_ZERO = 128  # the uint8 zero point of the rounded layer inputs

# Metadata keys a file must carry, in the order they are checked.
REQUIRED_KEYS = ("mann.layout_version", "mann.input_dim", "mann.output_dim", "mann.styles",
                 "mann.bones", "mann.fps", "mann.trajectory_offsets", "mann.gating_indices",
                 "mann.experts")


@dataclass
class MannWeights:
    """All parameters of a MANN, float32, laid out as the ONNX initializers of the same names."""
    x_mean: np.ndarray     # (516,)
    x_std: np.ndarray      # (516,)
    y_mean: np.ndarray     # (367,)
    y_std: np.ndarray      # (367,)
    gate0_w: np.ndarray    # (G, 32): G gating inputs
    gate0_b: np.ndarray    # (32,)
    gate1_w: np.ndarray    # (32, 32)
    gate1_b: np.ndarray    # (32,)
    gate2_w: np.ndarray    # (32, E)
    gate2_b: np.ndarray    # (E,)
    expert0_w: np.ndarray  # (516, E * H)
    expert0_b: np.ndarray  # (E, H)
    expert1_w: np.ndarray  # (H, E * H)
    expert1_b: np.ndarray  # (E, H)
    expert2_w: np.ndarray  # (H, E * 367)
    expert2_b: np.ndarray  # (E, 367)
    gating_indices: np.ndarray = field(default_factory=lambda: GATING_INDICES.copy())  # (G,) int64: GATING_INPUTS
    # (516, 367): a fixed linear skip added to the output (features.carry_forward_matrix for a
    # model that learns the change from the carried-forward input; zero for none).
    carry_w: np.ndarray = field(default_factory=lambda: np.zeros((INPUT_DIM, OUTPUT_DIM), np.float32))
    # (4, 367): the input's contact state (features.input_contacts, 0 or 1 per paw) through this
    # matrix is added too (features.contact_carry_matrix for a model that learns contact changes).
    contact_w: np.ndarray = field(default_factory=lambda: np.zeros((len(CONTACT_SITES), OUTPUT_DIM), np.float32))

    @property
    def experts(self) -> int:
        return self.gate2_b.shape[0]

    @property
    def hidden(self) -> int:
        return self.expert0_b.shape[1]

    def expert_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(expert{l}_w, expert{l}_b) for l = 0, 1, 2."""
        return [(getattr(self, f"expert{l}_w"), getattr(self, f"expert{l}_b")) for l in range(NUM_LAYERS)]

    def expert_matrices(self, layer: int) -> np.ndarray:
        """Layer `layer`'s experts as (E, in, out): a view of expert{layer}_w."""
        stacked = getattr(self, f"expert{layer}_w")
        return stacked.reshape(stacked.shape[0], self.experts, -1).transpose(1, 0, 2)

    def arrays(self) -> dict[str, np.ndarray]:
        """The initializers of the model file, by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def expected_shapes(self) -> dict[str, tuple[int, ...]]:
        e, h = self.experts, self.hidden
        return {"x_mean": (INPUT_DIM,), "x_std": (INPUT_DIM,), "y_mean": (OUTPUT_DIM,),
                "y_std": (OUTPUT_DIM,), "gate0_w": (len(self.gating_indices), GATING_HIDDEN),
                "gate0_b": (GATING_HIDDEN,), "gate1_w": (GATING_HIDDEN, GATING_HIDDEN),
                "gate1_b": (GATING_HIDDEN,), "gate2_w": (GATING_HIDDEN, e), "gate2_b": (e,),
                "expert0_w": (INPUT_DIM, e * h), "expert0_b": (e, h),
                "expert1_w": (h, e * h), "expert1_b": (e, h),
                "expert2_w": (h, e * OUTPUT_DIM), "expert2_b": (e, OUTPUT_DIM),
                "gating_indices": (len(self.gating_indices),), "carry_w": (INPUT_DIM, OUTPUT_DIM),
                "contact_w": (len(CONTACT_SITES), OUTPUT_DIM)}

    def shape_problem(self) -> str | None:
        """The first array whose shape does not fit the others, as a phrase, or None."""
        for name, shape in self.expected_shapes().items():
            actual = np.shape(getattr(self, name))
            if actual != shape:
                return f"'{name}' has shape {actual}, expected {shape}"
        return None


def stack_expert_matrices(alphas: np.ndarray) -> np.ndarray:
    """(E, in, out) expert weight matrices -> the stored (in, E * out) layout."""
    e, n_in, n_out = alphas.shape
    return np.ascontiguousarray(np.transpose(alphas, (1, 0, 2)).reshape(n_in, e * n_out), dtype=np.float32)


# --------------------------------------------------------------------------- metadata

def standard_metadata(experts: int, hidden: int, trained_on: str, license: str,
                      stand_in: bool, gating_indices: np.ndarray = GATING_INDICES) -> dict[str, str]:
    """The metadata_props of a model built for this add-on's feature layout (and gated by
    `gating_indices`, one of GATING_INPUTS)."""
    return {
        "mann.layout_version": LAYOUT_VERSION,
        "mann.input_dim": str(INPUT_DIM),
        "mann.output_dim": str(OUTPUT_DIM),
        "mann.styles": ",".join(STYLE_NAMES),
        "mann.bones": ",".join(BONE_NAMES),
        "mann.fps": str(FPS),
        "mann.trajectory_offsets": ",".join(f"{t:.6f}" for t in SAMPLE_OFFSETS),
        "mann.gating_indices": _index_text(gating_indices),
        "mann.experts": str(int(experts)),
        "mann.hidden": str(int(hidden)),
        "mann.trained_on": trained_on,
        "mann.license": license,
        "mann.stand_in": "true" if stand_in else "false",
    }


def _index_text(indices) -> str:
    """Input indices as the metadata writes them: '321,322,...'."""
    return ",".join(str(int(i)) for i in indices)


def _display_name(path: str | os.PathLike) -> str:
    return os.path.basename(os.fspath(path)) or os.fspath(path)


def _parse(metadata: dict[str, str], key: str, model: str, convert):
    try:
        return convert(metadata[key])
    except (ValueError, TypeError):
        raise ModelError(f"Model '{model}' has an unreadable '{key}' value: '{metadata[key]}'.") from None


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",")] if text.strip() else []


def _ints(text: str) -> list[int]:
    return [int(v) for v in _names(text)]


def _floats(text: str) -> list[float]:
    values = [float(v) for v in _names(text)]
    if not all(math.isfinite(v) for v in values):
        raise ValueError(text)
    return values


def _compare_lists(model: str, what: str, found: list, expected: list,
                   item=lambda v: f"'{v}'", list_counts: bool = False) -> None:
    """Raise naming the first difference between the model's list and this add-on's."""
    if len(found) != len(expected):
        def listed(values):  # short lists (styles) are spelt out, long ones (bones) only counted
            return f" ({', '.join(map(str, values))})" if list_counts else ""
        raise ModelError(f"Model '{model}' was built for {len(found)} {what}{listed(found)}, "
                         f"but this add-on uses {len(expected)}{listed(expected)}.")
    for i, (a, b) in enumerate(zip(found, expected)):
        if a != b:
            raise ModelError(f"Model '{model}' does not fit this add-on, as its {what} do not match: "
                             f"expected {item(b)} at position {i}, found {item(a)}.")


def validate_metadata(metadata: dict[str, str], path: str | os.PathLike) -> None:
    """Raise ModelError naming the first way `metadata` does not fit this add-on's layout."""
    model = _display_name(path)
    for key in REQUIRED_KEYS:
        if key not in metadata:
            raise ModelError(f"Model '{model}' lacks the metadata key '{key}', "
                             "so it was not exported for this add-on.")

    version = metadata["mann.layout_version"].strip()
    if version != LAYOUT_VERSION:
        raise ModelError(f"Model '{model}' uses feature layout version {version}, "
                         f"but this add-on uses version {LAYOUT_VERSION}.")
    input_dim = _parse(metadata, "mann.input_dim", model, int)
    if input_dim != INPUT_DIM:
        raise ModelError(f"Model '{model}' takes {input_dim} inputs, but this add-on provides {INPUT_DIM}.")
    output_dim = _parse(metadata, "mann.output_dim", model, int)
    if output_dim != OUTPUT_DIM:
        raise ModelError(f"Model '{model}' gives {output_dim} outputs, but this add-on expects {OUTPUT_DIM}.")

    _compare_lists(model, "styles", _names(metadata["mann.styles"]), list(STYLE_NAMES), list_counts=True)
    _compare_lists(model, "bones", _names(metadata["mann.bones"]), list(BONE_NAMES))

    fps = _parse(metadata, "mann.fps", model, float)
    if fps != FPS:
        raise ModelError(f"Model '{model}' runs at {fps:g} frames per second, but this add-on runs at {FPS}.")

    offsets = _parse(metadata, "mann.trajectory_offsets", model, _floats)
    if len(offsets) != len(SAMPLE_OFFSETS):
        raise ModelError(f"Model '{model}' uses {len(offsets)} trajectory samples, "
                         f"but this add-on uses {len(SAMPLE_OFFSETS)}.")
    for i, (found, expected) in enumerate(zip(offsets, SAMPLE_OFFSETS)):
        if abs(found - expected) > OFFSET_TOLERANCE:
            raise ModelError(f"Model '{model}' samples its trajectory at other times: expected "
                             f"{expected:+.6f} s at sample {i}, found {found:+.6f} s.")

    gating = _parse(metadata, "mann.gating_indices", model, _ints)
    known = next((indices.tolist() for indices in GATING_INPUTS.values() if len(indices) == len(gating)), None)
    if known is None:
        counts = " or ".join(str(len(indices)) for indices in GATING_INPUTS.values())
        raise ModelError(f"Model '{model}' was built for {len(gating)} gating inputs, but this add-on uses {counts}.")
    _compare_lists(model, "gating inputs", gating, known, item=lambda i: f"input {i}")

    experts = _parse(metadata, "mann.experts", model, int)
    if experts < 1:
        raise ModelError(f"Model '{model}' has an unreadable 'mann.experts' value: '{metadata['mann.experts']}'.")


# --------------------------------------------------------------------------- graph

def quantise_int8(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, N) float weights as codes (K, N) int8 within +-INT8_LEVELS and one float32 scale per
    column (N,), the largest magnitude of the column at the top code (a zero column: scale 0)."""
    scales = (np.abs(w).max(axis=0) / INT8_LEVELS).astype(np.float32)
    safe = np.where(scales > 0, scales, 1.0)
    return np.clip(np.rint(w / safe), -INT8_LEVELS, INT8_LEVELS).astype(np.int8), scales


def dequantise_int8(codes: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """The (K, N) float32 weights that `quantise_int8`'s codes and scales stand for."""
    return codes.astype(np.float32) * scales


def int8_expert_weights(weights: MannWeights) -> MannWeights:
    """`weights` with every expert matrix rounded to the 8-bit codes the int8 graph stores
    (what that graph computes with, up to its rounding of each layer's input)."""
    rounded = {f"expert{l}_w": dequantise_int8(*quantise_int8(stacked))
               for l, (stacked, _) in enumerate(weights.expert_layers())}
    return replace(weights, **rounded)


def _mann_graph(weights: MannWeights, in_memory: bool = False,
                int8_experts: bool = False) -> tuple[list[Node], dict[str, np.ndarray]]:
    """The ONNX nodes and initializers computing the forward pass in the module docstring: a
    model file's, whose initializers are the weights by name, or (in_memory) an onnxruntime
    session's, built from the weights: the output statistics folded into the last layer
    (`_output_statistics_folded`), the carried-forward input gathered where carry_w allows
    (`_carry_forward`), and with int8_experts the expert layers in 8-bit integer
    arithmetic (`_int8_layer`; onnxruntime's contrib operators)."""
    if in_memory:
        weights = _output_statistics_folded(weights)
    constants = {"blend_axis": np.array([1], np.int64),   # (N, E) -> (N, 1, E)
                 "last_axis": np.array([-1], np.int64),
                 "flat": np.array([-1], np.int64),
                 "contact_height_inputs": CONTACT_HEIGHT_INPUTS.astype(np.int64),
                 "contact_velocity_inputs": CONTACT_VELOCITY_INPUTS.astype(np.int64),
                 "contact_height": np.array([CONTACT_HEIGHT], np.float32),
                 "contact_speed_sq": np.array([CONTACT_SPEED ** 2], np.float32),
                 "axis_groups": AXIS_GROUPS, "axis_groups_t": np.ascontiguousarray(AXIS_GROUPS.T),
                 "axis_other": AXIS_OTHER, "axis_min_norm_sq": np.array([AXIS_MIN_NORM ** 2], np.float32)}
    nodes = [
        Node("Sub", ["x", "x_mean"], ["x_centred"], "normalise_sub"),
        Node("Div", ["x_centred", "x_std"], ["xn"], "normalise_div"),
        Node("Gather", ["xn", "gating_indices"], ["gate_in"], "gating_inputs", {"axis": 1}),
    ]
    gate = "gate_in"
    for l in range(3):
        nodes += [Node("MatMul", [gate, f"gate{l}_w"], [f"gate{l}_mm"], f"gate{l}_matmul"),
                  Node("Add", [f"gate{l}_mm", f"gate{l}_b"], [f"gate{l}_pre"], f"gate{l}_add")]
        gate = f"gate{l}_pre"
        if l < 2:
            nodes.append(Node("Elu", [gate], [f"gate{l}_out"], f"gate{l}_elu", {"alpha": 1.0}))
            gate = f"gate{l}_out"
    nodes += [Node("Softmax", [gate], ["blend"], "gate_softmax", {"axis": -1}),
              Node("Unsqueeze", ["blend", "blend_axis"], ["blend_row"], "blend_unsqueeze")]

    h = "xn"
    for l, (stacked, biases) in enumerate(weights.expert_layers()):
        constants[f"expert{l}_shape"] = np.array([-1, weights.experts, biases.shape[1]], np.int64)
        # Every expert's output with its bias at once (sum_e w_e (h A_e + b_e) = sum_e w_e h A_e
        # + w @ b), then the blend-weighted sum over experts.
        nodes.append(Node("Reshape", [f"expert{l}_b", "flat"], [f"expert{l}_b_flat"], f"layer{l}_bias_flat"))
        if int8_experts:
            nodes += _int8_layer(h, stacked, l, constants)
        else:
            nodes += [Node("MatMul", [h, f"expert{l}_w"], [f"layer{l}_products"], f"layer{l}_matmul"),
                      Node("Add", [f"layer{l}_products", f"expert{l}_b_flat"], [f"layer{l}_all"], f"layer{l}_bias")]
        nodes += [
            Node("Reshape", [f"layer{l}_all", f"expert{l}_shape"], [f"layer{l}_split"], f"layer{l}_reshape"),
            Node("MatMul", ["blend_row", f"layer{l}_split"], [f"layer{l}_pre"], f"layer{l}_blend"),
        ]
        h = f"layer{l}_pre"
        if l < 2:
            nodes.append(Node("Elu", [h], [f"layer{l}_out"], f"layer{l}_elu", {"alpha": 1.0}))
            h = f"layer{l}_out"
    constants["output_rows"] = np.array([-1, OUTPUT_DIM], np.int64)
    # (N, 1, 367) -> (N, 367); in memory the statistics are in the last layer already.
    nodes.append(Node("Reshape", [h, "output_rows"], ["y_change" if in_memory else "y_normalised"], "output_rows"))
    if not in_memory:
        nodes += [Node("Mul", ["y_normalised", "y_std"], ["y_scaled"], "denormalise_mul"),
                  Node("Add", ["y_scaled", "y_mean"], ["y_change"], "denormalise_add")]
    nodes += [# features.input_contacts: a paw site low and slow in the input touches the ground.
              Node("Gather", ["x", "contact_height_inputs"], ["site_height"], "site_height", {"axis": 1}),
              Node("Less", ["site_height", "contact_height"], ["site_low"], "site_low"),
              Node("Gather", ["x", "contact_velocity_inputs"], ["site_velocity"], "site_velocity", {"axis": 1}),
              Node("Mul", ["site_velocity", "site_velocity"], ["site_velocity_sq"], "site_velocity_sq"),
              Node("ReduceSum", ["site_velocity_sq", "last_axis"], ["site_speed_sq"], "site_speed_sq",
                   {"keepdims": 0}),
              Node("Less", ["site_speed_sq", "contact_speed_sq"], ["site_slow"], "site_slow"),
              Node("And", ["site_low", "site_slow"], ["site_contact"], "site_contact"),
              Node("Cast", ["site_contact"], ["input_contacts"], "input_contacts", {"to": FLOAT}),
              Node("MatMul", ["input_contacts", "contact_w"], ["y_contacts"], "carry_contacts"),
              *_carry_forward(weights.carry_w, in_memory, constants),
              Node("Add", ["y_change", "y_carried"], ["y_moved"], "add_carried"),
              Node("Add", ["y_moved", "y_contacts"], ["y_free"], "add_contacts"),
              # features.unit_axes: every bone's forward and up vector scaled to length 1.
              Node("Mul", ["y_free", "y_free"], ["y_sq"], "axes_sq"),
              Node("MatMul", ["y_sq", "axis_groups"], ["axis_norm_sq"], "axis_norm_sq"),
              Node("Max", ["axis_norm_sq", "axis_min_norm_sq"], ["axis_norm_sq_safe"], "axis_norm_floor"),
              Node("Sqrt", ["axis_norm_sq_safe"], ["axis_norm"], "axis_norm"),
              Node("Reciprocal", ["axis_norm"], ["axis_inverse"], "axis_inverse"),
              Node("MatMul", ["axis_inverse", "axis_groups_t"], ["axis_scale_on"], "axis_scale_spread"),
              Node("Add", ["axis_scale_on", "axis_other"], ["axis_scale"], "axis_scale"),
              Node("Mul", ["y_free", "axis_scale"], ["y"], "unit_axes")]
    in_nodes = {name for node in nodes for name in node.inputs}
    arrays = {name: np.asarray(v, np.int64 if name == "gating_indices" else np.float32)
              for name, v in weights.arrays().items() if name in in_nodes}
    return nodes, {**arrays, **constants}


def _output_statistics_folded(weights: MannWeights) -> MannWeights:
    """The same network with y = h * y_std + y_mean computed by its last layer: the blend weights
    sum to 1, so sum_e w_e (h A_e + b_e) * s + m = sum_e w_e (h A_e s + b_e s + m)."""
    stacked, biases = weights.expert_layers()[-1]
    return replace(weights, expert2_w=stacked * np.tile(weights.y_std, weights.experts),
                   expert2_b=biases * weights.y_std + weights.y_mean,
                   y_std=np.ones_like(weights.y_std), y_mean=np.zeros_like(weights.y_mean))


def _carry_forward(carry_w: np.ndarray, in_memory: bool, constants: dict[str, np.ndarray]) -> list[Node]:
    """y_carried = x @ carry_w: a file's MatMul, or in memory, where every column of carry_w has at
    most one nonzero (features.carry_forward_matrix, or none), those entries gathered from x and
    scaled, the same products without reading a (516, 367) matrix of zeros (measured at one wolf a
    call: a quarter of the network's time with 8-bit experts, a fifth with float32 ones)."""
    nonzero = carry_w != 0
    if not in_memory or nonzero.sum(axis=0).max() > 1:
        return [Node("MatMul", ["x", "carry_w"], ["y_carried"], "carry_forward")]
    rows = nonzero.argmax(axis=0)  # a zero column gathers row 0 and scales it by 0
    constants["carry_rows"] = rows.astype(np.int64)
    constants["carry_scales"] = carry_w[rows, np.arange(carry_w.shape[1])].astype(np.float32)
    return [Node("Gather", ["x", "carry_rows"], ["carry_gathered"], "carry_gather", {"axis": 1}),
            Node("Mul", ["carry_gathered", "carry_scales"], ["y_carried"], "carry_forward")]


def _int8_layer(h: str, stacked: np.ndarray, layer: int, constants: dict[str, np.ndarray]) -> list[Node]:
    """layer{layer}_all = h @ expert{layer}_w + the biases in 8-bit integers: each row of h rounded
    to +-ACTIVATION_LEVELS of its largest magnitude (a row's codes depend on that row alone, so a
    character's output does not depend on the batch it is in), the weights as `quantise_int8`'s
    codes; adds the codes and scales to `constants`."""
    codes, scales = quantise_int8(stacked)
    name = f"layer{layer}_"
    constants[name + "codes"], constants[name + "scales"] = codes, scales
    constants.update(activation_levels=np.array([ACTIVATION_LEVELS], np.float32),
                     peak_floor=np.array([1e-30], np.float32), unit_scale=np.array(1.0, np.float32),
                     activation_zero=np.array(ACTIVATION_ZERO, np.uint8))
    return [Node("Abs", [h], [name + "abs"], name + "abs"),
            Node("ReduceMax", [name + "abs"], [name + "peak_raw"], name + "peak", {"axes": [-1], "keepdims": 1}),
            Node("Max", [name + "peak_raw", "peak_floor"], [name + "peak"], name + "peak_floor"),
            Node("Div", [name + "peak", "activation_levels"], [name + "step"], name + "step"),
            Node("Div", [h, name + "step"], [name + "scaled"], name + "scale_input"),
            Node("QuantizeLinear", [name + "scaled", "unit_scale", "activation_zero"], [name + "input_codes"],
                 name + "round_input"),
            Node("MatMulIntegerToFloat", [name + "input_codes", name + "codes", "unit_scale", name + "scales",
                                          "activation_zero"], [name + "coded"], name + "matmul", domain="com.microsoft"),
            Node("Mul", [name + "coded", name + "step"], [name + "products"], name + "unscale"),
            Node("Add", [name + "products", f"expert{layer}_b_flat"], [f"layer{layer}_all"], name + "bias")]


def _graph_and_io(weights: MannWeights, metadata: dict[str, str], in_memory: bool, int8_experts: bool) -> dict:
    problem = weights.shape_problem()
    if problem:
        raise ValueError(f"MANN weights do not fit together: {problem}")
    for key, value in (("mann.experts", weights.experts), ("mann.hidden", weights.hidden)):
        if key in metadata and int(metadata[key]) != value:
            raise ValueError(f"metadata {key}={metadata[key]} but the weights have {value}")
    nodes, initializers = _mann_graph(weights, in_memory, int8_experts)
    return dict(nodes=nodes, initializers=initializers, inputs=[ValueInfo("x", FLOAT, ("N", INPUT_DIM))],
                outputs=[ValueInfo("y", FLOAT, ("N", OUTPUT_DIM))], metadata=metadata, opset=OPSET,
                domain_opsets={"com.microsoft": 1} if int8_experts else None)


def write_mann_onnx(path: str | os.PathLike, weights: MannWeights, metadata: dict[str, str]) -> None:
    """Write `weights` as the MANN ONNX graph (input `x` [N, 516], output `y` [N, 367])."""
    write_model(path, **_graph_and_io(weights, metadata, in_memory=False, int8_experts=False))


def mann_onnx_bytes(weights: MannWeights, metadata: dict[str, str], int8_experts: bool = False,
                    in_memory: bool = True) -> bytes:
    """The MANN ONNX graph as bytes, for an onnxruntime session built in memory (`_mann_graph`;
    in_memory False: the graph `write_mann_onnx` writes)."""
    return encode_model(**_graph_and_io(weights, metadata, in_memory=in_memory, int8_experts=int8_experts))


# --------------------------------------------------------------------------- reading

def check_model_file(path: str | os.PathLike) -> str:
    """The path as a string, or a ModelError if there is no such file."""
    shown = os.fspath(path)
    if not os.path.exists(shown):
        raise ModelError(f"Model file '{shown}' does not exist.")
    if not os.path.isfile(shown):
        raise ModelError(f"Model file '{shown}' is not a file.")
    return shown


def read_mann_file(path: str | os.PathLike):
    """read_model(path), with every failure turned into a one-sentence ModelError."""
    shown = check_model_file(path)
    try:
        return read_model(shown)
    except OSError as exc:
        raise ModelError(f"Model file '{shown}' could not be read ({exc.strerror or exc}).") from None
    except OnnxFormatError as exc:
        raise ModelError(f"Model file '{shown}' is not a readable ONNX model ({exc}).") from None


def mann_weights_from_initializers(initializers: dict[str, np.ndarray], metadata: dict[str, str],
                                   path: str | os.PathLike) -> MannWeights:
    """Collect a model file's initializers into MannWeights, checking that they fit together."""
    model = _display_name(path)
    skips = ("carry_w", "contact_w")
    names = [f.name for f in fields(MannWeights) if f.name in initializers or f.name not in skips]
    for name in names:  # files written before the skips existed have none: they default to zero
        if name not in initializers:
            raise ModelError(f"Model '{model}' lacks the weight '{name}', so it is not a MANN of this add-on.")
    arrays = {n: initializers[n].astype(np.int64 if n == "gating_indices" else np.float32, copy=False)
              for n in names}
    weights = MannWeights(**arrays)
    if weights.gate2_b.ndim != 1 or weights.expert0_b.ndim != 2:
        raise ModelError(f"Model '{model}' has weights of unexpected rank.")
    problem = weights.shape_problem()
    if problem:
        raise ModelError(f"Model '{model}' has weights that do not fit together: {problem}.")
    for key, what, held in (("mann.experts", "experts", weights.experts),
                            ("mann.hidden", "hidden units", weights.hidden)):
        stated = metadata.get(key)
        if stated is not None and stated.strip() != str(held):
            raise ModelError(f"Model '{model}' states {stated} {what} in its metadata, "
                             f"but its weights hold {held}.")
    stated = metadata.get("mann.gating_indices")
    if stated is not None and stated.strip() != _index_text(weights.gating_indices):
        raise ModelError(f"Model '{model}' states other gating inputs in its metadata than its weights use.")
    return weights


def read_mann_weights(path: str | os.PathLike) -> tuple[MannWeights, dict[str, str]]:
    """The weights and metadata of a model file (the layout is not validated here)."""
    initializers, metadata, _ = read_mann_file(path)
    return mann_weights_from_initializers(initializers, metadata, path), metadata


# --------------------------------------------------------------------------- stand-ins

def random_mann_weights(seed: int, experts: int = DEFAULT_EXPERTS, hidden: int = DEFAULT_HIDDEN,
                        x_mean=None, x_std=None, y_mean=None, y_std=None,
                        gating_indices: np.ndarray = GATING_INDICES) -> MannWeights:
    """A STAND-IN MANN with random weights, for tests and benchmarks; it has learnt nothing.

    Initialised as MANN does (experts uniform in +-sqrt(6 / (in * out)), gating
    Glorot, biases 0). That init shrinks activations layer by layer (each layer
    scales the variance by about 2 / out), so no extra scaling is needed: the
    outputs stay within 1e-3 y_std of y_mean at the thesis size (4e-3 at 64
    hidden), and a rollout driven by a stand-in holds the mean pose instead of
    exploding. Statistics default to zero mean and unit std.
    """
    rng = np.random.default_rng(seed)

    def uniform(bound: float, shape) -> np.ndarray:
        return (rng.random(shape, dtype=np.float32) * 2 - 1) * np.float32(bound)

    def glorot(n_in: int, n_out: int) -> np.ndarray:
        return uniform(math.sqrt(6 / (n_in + n_out)), (n_in, n_out))

    def experts_of(n_in: int, n_out: int) -> np.ndarray:
        return uniform(math.sqrt(6 / (n_in * n_out)), (n_in, experts * n_out))

    def stat(value, size: int, default: float) -> np.ndarray:
        return np.full(size, default, np.float32) if value is None else np.asarray(value, np.float32).reshape(size)

    gates = (len(gating_indices), GATING_HIDDEN, GATING_HIDDEN, experts)
    dims = (INPUT_DIM, hidden, hidden, OUTPUT_DIM)
    arrays = {}
    for l in range(NUM_LAYERS):
        arrays[f"gate{l}_w"] = glorot(gates[l], gates[l + 1])
        arrays[f"gate{l}_b"] = np.zeros(gates[l + 1], np.float32)
        arrays[f"expert{l}_w"] = experts_of(dims[l], dims[l + 1])
        arrays[f"expert{l}_b"] = np.zeros((experts, dims[l + 1]), np.float32)
    return MannWeights(x_mean=stat(x_mean, INPUT_DIM, 0.0), x_std=stat(x_std, INPUT_DIM, 1.0),
                       y_mean=stat(y_mean, OUTPUT_DIM, 0.0), y_std=stat(y_std, OUTPUT_DIM, 1.0),
                       gating_indices=np.array(gating_indices, np.int64), **arrays)


def write_stand_in_model(path: str | os.PathLike, seed: int = 0, experts: int = DEFAULT_EXPERTS,
                         hidden: int = DEFAULT_HIDDEN, **stats) -> None:
    """Write a STAND-IN model (random weights, marked `mann.stand_in = true`) for tests and benchmarks."""
    weights = random_mann_weights(seed, experts, hidden, **stats)
    metadata = standard_metadata(experts, hidden, trained_on=STAND_IN_TRAINED_ON,
                                 license=STAND_IN_LICENSE, stand_in=True)
    write_mann_onnx(path, weights, metadata)
