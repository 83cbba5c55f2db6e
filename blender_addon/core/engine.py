"""Run a MANN model file: with onnxruntime when it is importable, else in numpy.

Both engines read the file's weights through the same checks (`_validated_weights`: the
metadata fits this add-on's layout, the weights fit together and the metadata), so a file
is accepted or refused alike by every engine and weight format, and both compute the same
function: (N, 516) raw inputs -> (N, 367) raw outputs, float32. onnxruntime is imported lazily, so
this module imports (and the numpy engine works) without it.
"""
from __future__ import annotations

import os
import re
import threading

import numpy as np

from .errors import ModelError
from .features import INPUT_DIM, OUTPUT_DIM, input_contacts, unit_axes
from .mann_model import (MannWeights, int8_expert_weights, mann_onnx_bytes,
                         mann_weights_from_initializers, read_mann_file, validate_metadata)

BACKENDS = ("auto", "onnxruntime", "numpy")
# How the expert weights are run: as the file stores them, or rounded to 8-bit codes and
# multiplied in integers (mann_model.quantise_int8): a quarter of the bytes to read, and twice the
# products per instruction of float32.
WEIGHTS = ("float32", "int8")


def onnxruntime_available() -> bool:
    try:
        import onnxruntime  # noqa: F401
    except Exception:  # ImportError, or a broken binary wheel (OSError on DLL load)
        return False
    return True


class Engine:
    """A loaded model: `run` maps (N, 516) float32 inputs to (N, 367) float32 outputs."""
    backend = ""

    def __init__(self, path: str | os.PathLike, metadata: dict[str, str], weights: str = "float32"):
        self.path = os.fspath(path)
        self.metadata = dict(metadata)
        self.weights_format = weights

    @property
    def is_stand_in(self) -> bool:
        return self.metadata.get("mann.stand_in", "").strip().lower() == "true"

    @property
    def experts(self) -> int:
        return int(self.metadata["mann.experts"])

    def run(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != INPUT_DIM:
            raise ValueError(f"expected inputs of shape (N, {INPUT_DIM}), got {x.shape}")
        return self._forward(x)

    def _forward(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __repr__(self) -> str:
        stand_in = ", stand-in" if self.is_stand_in else ""
        return (f"<{type(self).__name__} {os.path.basename(self.path)!r}, {self.experts} experts, "
                f"{self.weights_format} weights{stand_in}>")


def _short_reason(exc: Exception) -> str:
    """The gist of an onnxruntime error, without its '[ONNXRuntimeError] : 7 : CODE :' prefix."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    text = re.sub(r"^\[ONNXRuntimeError\]\s*:\s*\d+\s*:\s*\w+\s*:\s*", "", text)
    text = text.rsplit("failed:", 1)[-1].strip().rstrip(".")
    return text if len(text) <= 160 else text[:157] + "..."


def _validated_weights(path: str | os.PathLike) -> tuple[MannWeights, dict[str, str]]:
    """A model file's weights and metadata, the layout checked before the weights are."""
    initializers, metadata, _ = read_mann_file(path)
    validate_metadata(metadata, path)
    return mann_weights_from_initializers(initializers, metadata, path), metadata


class OnnxRuntimeEngine(Engine):
    """onnxruntime on the MANN graph built in memory from the file's validated weights (weights
    "int8": with the expert layers in 8-bit integer arithmetic). The file's own graph is
    never run, so a graph that does not compute a MANN of its weights cannot slip through."""
    backend = "onnxruntime"

    def __init__(self, path: str | os.PathLike, threads: int = 1, weights: str = "float32"):
        import onnxruntime as ort

        shown = os.fspath(path)
        model_weights, metadata = _validated_weights(shown)
        source = mann_onnx_bytes(model_weights, metadata, int8_experts=weights == "int8")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self._session = ort.InferenceSession(source, sess_options=options,
                                                 providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            if weights == "int8":  # the graph is our own and the file was read: the 8-bit kernel is missing
                raise ModelError(f"This onnxruntime cannot run the 8-bit weights ({_short_reason(exc)}); "
                                 "choose full-precision weights instead.") from None
            raise ModelError(f"This onnxruntime cannot run the model '{os.path.basename(shown)}' "
                             f"({_short_reason(exc)}).") from None
        super().__init__(shown, metadata, weights)
        self._local = threading.local()

    def _forward(self, x: np.ndarray) -> np.ndarray:
        # Through buffers bound once (one set per thread and batch size): a call then skips
        # converting its input and output, about 8% of the network's time at one wolf a frame.
        bound = self._local.__dict__.setdefault("bound", {})
        if len(x) not in bound:
            bound[len(x)] = self._bind(len(x))
        binding, inputs, outputs = bound[len(x)]
        inputs[...] = x
        self._session.run_with_iobinding(binding)
        return outputs.copy()

    def _bind(self, batch: int) -> tuple:
        import onnxruntime as ort

        inputs, outputs = np.empty((batch, INPUT_DIM), np.float32), np.empty((batch, OUTPUT_DIM), np.float32)
        binding = self._session.io_binding()
        binding.bind_ortvalue_input("x", ort.OrtValue.ortvalue_from_numpy(inputs))
        binding.bind_ortvalue_output("y", ort.OrtValue.ortvalue_from_numpy(outputs))
        return binding, inputs, outputs


def _elu(h: np.ndarray) -> np.ndarray:
    # expm1 only of the negative part, so large positive values cannot overflow.
    return np.where(h > 0, h, np.expm1(np.minimum(h, 0)))


def _softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


class NumpyEngine(Engine):
    """The MANN forward pass in numpy, reading the weights straight from the ONNX file
    (weights "int8": the expert matrices rounded to the 8-bit codes, in float arithmetic)."""
    backend = "numpy"

    def __init__(self, path: str | os.PathLike, weights: str = "float32"):
        model_weights, metadata = _validated_weights(path)
        super().__init__(path, metadata, weights)
        self.weights: MannWeights = model_weights
        if weights == "int8":
            self.weights = int8_expert_weights(self.weights)

    @property
    def experts(self) -> int:
        return self.weights.experts

    def _forward(self, x: np.ndarray) -> np.ndarray:
        w = self.weights
        xn = (x - w.x_mean) / w.x_std
        g = _elu(xn[:, w.gating_indices] @ w.gate0_w + w.gate0_b)
        g = _elu(g @ w.gate1_w + w.gate1_b)
        blend = _softmax(g @ w.gate2_w + w.gate2_b)  # (N, E)
        h = xn
        for layer, (stacked, biases) in enumerate(w.expert_layers()):
            every = (h @ stacked).reshape(len(h), w.experts, biases.shape[1])  # (N, E, out)
            h = np.matmul(blend[:, None, :], every)[:, 0, :]  # blend-weighted sum over experts
            h += blend @ biases
            if layer < 2:
                h = _elu(h)
        return unit_axes(h * w.y_std + w.y_mean + x @ w.carry_w + input_contacts(x) @ w.contact_w)


def load_engine(path: str | os.PathLike, threads: int = 1, backend: str = "auto",
                weights: str = "float32") -> Engine:
    """Load a model file; raises ModelError (one sentence) if it is missing, unreadable or does not fit.

    backend: "onnxruntime", "numpy", or "auto" (onnxruntime when importable).
    threads: onnxruntime's intra-op threads (the numpy engine uses numpy's BLAS as configured).
    weights: "float32" (the file's own) or "int8" (expert weights in 8-bit codes: WEIGHTS).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, not {backend!r}")
    if weights not in WEIGHTS:
        raise ValueError(f"weights must be one of {WEIGHTS}, not {weights!r}")
    if int(threads) < 1:
        raise ValueError(f"threads must be at least 1, not {threads}")
    if backend == "auto":
        backend = "onnxruntime" if onnxruntime_available() else "numpy"
    if backend == "numpy":
        return NumpyEngine(path, weights=weights)
    if not onnxruntime_available():
        raise ModelError("The onnxruntime backend was asked for, but onnxruntime cannot be imported; "
                         "use the numpy backend instead.")
    return OnnxRuntimeEngine(path, threads=int(threads), weights=weights)
