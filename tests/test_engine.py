"""The model file contract (onnx_format, mann_model) and both inference engines."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from blender_addon.core import engine as engine_module
from blender_addon.core import mann_model
from blender_addon.core.engine import WEIGHTS, load_engine, onnxruntime_available
from blender_addon.core.errors import ModelError
from blender_addon.core.features import (AXIS_GROUPS, AXIS_OTHER, CONTACT_HEIGHT_INPUTS, CONTACT_VELOCITY_INPUTS,
                                         GATING_INDICES, GATING_INPUTS, INPUT_DIM, OUTPUT, OUTPUT_DIM, SAMPLE_OFFSETS,
                                         carry_forward_matrix, contact_carry_matrix)
from blender_addon.core.mann_model import (ACTIVATION_LEVELS, INT8_LEVELS, STAND_IN_TRAINED_ON, MannWeights,
                                           dequantise_int8, quantise_int8, random_mann_weights, read_mann_weights,
                                           standard_metadata, validate_metadata, write_mann_onnx)
from blender_addon.core.onnx_format import (FLOAT, Node, OnnxFormatError, ValueInfo, decode_model, encode_model,
                                            read_model, write_model)
from blender_addon.core.skeleton import BONE_NAMES

BACKENDS = ["onnxruntime", "numpy"]
needs_onnxruntime = pytest.mark.skipif(not onnxruntime_available(), reason="onnxruntime is not installed")


def backend_params():
    return [pytest.param("onnxruntime", marks=needs_onnxruntime), "numpy"]


def random_statistics(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"x_mean": rng.normal(0, 1, INPUT_DIM), "x_std": rng.uniform(0.5, 2, INPUT_DIM),
            "y_mean": rng.normal(0, 1, OUTPUT_DIM), "y_std": rng.uniform(0.5, 2, OUTPUT_DIM)}


def loud_weights(seed: int, experts: int = 4, hidden: int = 64, gating_indices=GATING_INDICES) -> MannWeights:
    """Random weights scaled so every layer keeps unit variance and biases are non-zero.

    A stand-in's MANN init makes outputs ~1e-4 y_std, which would let a wrong
    blend pass a tolerance test; these weights make every term matter.
    """
    rng = np.random.default_rng(seed)
    w = random_mann_weights(seed, experts, hidden, **random_statistics(seed), gating_indices=gating_indices)
    changes = {}
    for l, (stacked, biases) in enumerate(w.expert_layers()):
        changes[f"expert{l}_w"] = stacked * np.float32(np.sqrt(biases.shape[1] * experts / 2))
        changes[f"expert{l}_b"] = rng.normal(0, 0.3, biases.shape).astype(np.float32)
    for l in range(3):
        changes[f"gate{l}_b"] = rng.normal(0, 0.3, getattr(w, f"gate{l}_b").shape).astype(np.float32)
    changes["carry_w"] = carry_forward_matrix()  # the skips of a model that learns the change
    changes["contact_w"] = (contact_carry_matrix() + rng.normal(0, 0.1, w.contact_w.shape)).astype(np.float32)
    return dataclasses.replace(w, **changes)


def inputs_near_mean(weights: MannWeights, n: int, seed: int = 0) -> np.ndarray:
    """Random inputs; in every other row the paw sites are near the ground, some slow, some fast."""
    rng = np.random.default_rng(seed)
    x = weights.x_mean + weights.x_std * rng.standard_normal((n, INPUT_DIM))
    x[::2, CONTACT_HEIGHT_INPUTS] = rng.uniform(-0.01, 0.04, (len(x[::2]), 4))
    x[::2, CONTACT_VELOCITY_INPUTS] = rng.uniform(-0.9, 0.9, (len(x[::2]), 4, 3))
    return x.astype(np.float32)


def per_sample_mann(w: MannWeights, x: np.ndarray) -> np.ndarray:
    """The literal MANN formula, one sample at a time in float64: W_l = sum_e omega_e alpha_{l,e}."""
    def elu(v):
        return np.where(v > 0, v, np.expm1(np.minimum(v, 0)))

    rows = []
    for row in x.astype(np.float64):
        xn = (row - w.x_mean) / w.x_std
        g = elu(w.gate0_w.T @ xn[w.gating_indices] + w.gate0_b)
        g = elu(w.gate1_w.T @ g + w.gate1_b)
        logits = w.gate2_w.T @ g + w.gate2_b
        omega = np.exp(logits - logits.max())
        omega /= omega.sum()
        h = xn
        for l, (stacked, biases) in enumerate(w.expert_layers()):
            n_out = biases.shape[1]
            # alpha_{l,e} as MANN stores it, (out, in): columns e*out .. e*out+out-1 of expert{l}_w.
            alphas = [stacked[:, e * n_out:(e + 1) * n_out].T for e in range(w.experts)]
            blended_w = sum(omega[e] * alphas[e] for e in range(w.experts))
            blended_b = sum(omega[e] * biases[e] for e in range(w.experts))
            h = blended_w @ h + blended_b
            if l < 2:
                h = elu(h)
        contacts = [float(row[CONTACT_HEIGHT_INPUTS[k]] < 0.025 and np.linalg.norm(row[CONTACT_VELOCITY_INPUTS[k]]) < 1.0)
                    for k in range(4)]
        y = h * w.y_std + w.y_mean + row @ w.carry_w + np.array(contacts) @ w.contact_w
        for bone in range(27):  # each bone's forward and up vector scaled to length 1
            for offset in (3, 6):
                axis = slice(OUTPUT.bones.start + 12 * bone + offset, OUTPUT.bones.start + 12 * bone + offset + 3)
                y[axis] /= np.linalg.norm(y[axis])
        rows.append(y)
    return np.array(rows)


@pytest.fixture(scope="module")
def loud_model(tmp_path_factory):
    weights = loud_weights(seed=3)
    path = tmp_path_factory.mktemp("loud") / "loud_stand_in.onnx"
    write_mann_onnx(path, weights, standard_metadata(weights.experts, weights.hidden,
                                                     STAND_IN_TRAINED_ON, "none", stand_in=True))
    return path, weights


def write_with_metadata(path, **changes: str | None):
    """A small stand-in whose metadata differs from the standard by `changes` (None deletes a key).

    write_mann_onnx refuses inconsistent metadata, so the file is re-encoded from what
    read_model returns (which also checks that reading and writing round-trip a model).
    """
    weights = random_mann_weights(seed=5, experts=2, hidden=16)
    write_mann_onnx(path, weights, standard_metadata(2, 16, STAND_IN_TRAINED_ON, "none", stand_in=True))
    initializers, metadata, info = read_model(path)
    for key, value in changes.items():
        key = "mann." + key
        if value is None:
            del metadata[key]
        else:
            metadata[key] = value
    write_model(path, info.nodes, initializers, info.inputs, info.outputs, metadata)
    return path


def assert_one_sentence(message: str):
    assert "\n" not in message and message.endswith(".") and message[0].isupper()


# --------------------------------------------------------------------------- the file format

def test_written_model_passes_onnx_checker(stand_in_model):
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(stand_in_model))
    onnx.checker.check_model(model, full_check=True)
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 17)]
    (x,), (y,) = model.graph.input, model.graph.output
    assert (x.name, y.name) == ("x", "y")
    for info, width in ((x, INPUT_DIM), (y, OUTPUT_DIM)):
        assert info.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
        assert [(d.dim_param, d.dim_value) for d in info.type.tensor_type.shape.dim] == [("N", 0), ("", width)]
    assert {p.key: p.value for p in model.metadata_props} == standard_metadata(
        4, 64, STAND_IN_TRAINED_ON, "none needed: a stand-in with random weights, trained on no data", True)


def test_onnx_reads_the_initializers_we_wrote(stand_in_model):
    onnx = pytest.importorskip("onnx")
    from onnx import numpy_helper
    ours, _, _ = read_model(stand_in_model)
    theirs = {t.name: numpy_helper.to_array(t) for t in onnx.load(str(stand_in_model)).graph.initializer}
    assert ours.keys() == theirs.keys()
    for name, array in theirs.items():
        assert ours[name].dtype == array.dtype and np.array_equal(ours[name], array), name


def test_reads_a_model_written_by_onnx(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper
    halves = np.array([1.5, -2.0, 65504.0], np.float16)
    initializers = [
        helper.make_tensor("listed", TensorProto.FLOAT, [2, 3], [1, 2, 3, 4, 5, 6]),  # float_data
        helper.make_tensor("ints", TensorProto.INT64, [3], [-1, 0, 2**40]),            # int64_data
        helper.make_tensor("raw", TensorProto.FLOAT, [2], np.array([7, 8], np.float32).tobytes(), raw=True),
        helper.make_tensor("half_bits", TensorProto.FLOAT16, [3], halves.tolist()),  # int32_data bits
        helper.make_tensor("half_raw", TensorProto.FLOAT16, [3], halves.tobytes(), raw=True),
        helper.make_tensor("scalar", TensorProto.FLOAT, [], [0.25]),
    ]
    node = helper.make_node("Gather", ["x", "ints"], ["y"], name="g", axis=1, alpha=0.5, mode="fast",
                            perm=[2, 0, 1], doc_string="skipped")
    graph = helper.make_graph([node], "theirs", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 4])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 3])],
                              initializer=initializers, doc_string="a doc string to skip")
    model = helper.make_model(graph, producer_name="onnx-test", opset_imports=[helper.make_opsetid("", 17)])
    helper.set_model_props(model, {"a": "1", "b": "two"})
    onnx.save(model, str(tmp_path / "theirs.onnx"))

    arrays, metadata, info = read_model(tmp_path / "theirs.onnx")
    assert np.array_equal(arrays["listed"], np.arange(1, 7, dtype=np.float32).reshape(2, 3))
    assert arrays["ints"].dtype == np.int64 and arrays["ints"].tolist() == [-1, 0, 2**40]
    assert arrays["raw"].tolist() == [7.0, 8.0]
    assert np.array_equal(arrays["half_bits"], halves) and np.array_equal(arrays["half_raw"], halves)
    assert arrays["scalar"].shape == () and arrays["scalar"] == 0.25
    assert metadata == {"a": "1", "b": "two"}
    assert (info.name, info.producer_name, info.opset_imports) == ("theirs", "onnx-test", {"": 17})
    assert info.ir_version == model.ir_version
    (parsed,) = info.nodes
    assert (parsed.op_type, parsed.name, parsed.inputs, parsed.outputs) == ("Gather", "g", ["x", "ints"], ["y"])
    assert parsed.attributes == {"axis": 1, "alpha": 0.5, "mode": "fast", "perm": [2, 0, 1]}
    assert [(v.name, v.elem_type, v.shape) for v in info.inputs] == [("x", 1, ("N", 4))]
    assert [(v.name, v.shape) for v in info.outputs] == [("y", ("N", 3))]


@settings(max_examples=60, deadline=None)
@given(shape=st.lists(st.integers(0, 5), max_size=4),
       dtype=st.sampled_from([np.float32, np.float16, np.int64, np.int32, np.float64]),
       metadata=st.dictionaries(st.text(max_size=8), st.text(max_size=20), max_size=3),
       attributes=st.dictionaries(st.text("abcdef", min_size=1, max_size=5),
                                  st.one_of(st.integers(-2**63, 2**63 - 1), st.text(max_size=10),
                                            st.lists(st.integers(-2**40, 2**40), max_size=4)), max_size=3))
def test_round_trip(shape, dtype, metadata, attributes):
    array = (np.arange(int(np.prod(shape)), dtype=np.int64) - 7).astype(dtype).reshape(shape)
    nodes = [Node("Identity", ["x"], ["y"], "n", attributes)]
    data = encode_model(nodes, {"t": array}, [ValueInfo("x", 1, ("N", 3, None))], [ValueInfo("y", 7, ())],
                        metadata)
    arrays, meta, info = decode_model(data)
    assert arrays["t"].dtype == array.dtype and np.array_equal(arrays["t"], array)
    assert meta == metadata
    assert info.nodes[0].attributes == attributes
    assert (info.inputs[0].shape, info.outputs[0].elem_type) == (("N", 3, None), 7)


def test_decoding_damaged_bytes_raises_format_error(stand_in_model):
    data = stand_in_model.read_bytes()
    with pytest.raises(OnnxFormatError, match="truncated"):
        decode_model(data[:len(data) // 2])
    with pytest.raises(OnnxFormatError):
        decode_model(b"\x0f" * 16)  # wire type 7 does not exist
    with pytest.raises(OnnxFormatError, match="no graph"):
        decode_model(b"")


# --------------------------------------------------------------------------- the MANN contract

def test_weights_round_trip(loud_model):
    path, weights = loud_model
    read, metadata = read_mann_weights(path)
    for name, array in weights.arrays().items():
        assert np.array_equal(getattr(read, name), array), name
    assert (read.experts, read.hidden, metadata["mann.experts"]) == (4, 64, "4")


def test_stacked_layout_matches_expert_matrices(loud_model):
    _, w = loud_model
    alphas = w.expert_matrices(1)  # (E, in, out)
    e, o = 2, 5
    assert np.array_equal(alphas[e][:, o], w.expert1_w[:, e * w.hidden + o])


def test_write_refuses_weights_that_do_not_fit(tmp_path):
    w = random_mann_weights(0, experts=2, hidden=8)
    with pytest.raises(ValueError, match="expert1_w"):
        write_mann_onnx(tmp_path / "bad.onnx", dataclasses.replace(w, expert1_w=w.expert1_w[:4]), {})
    with pytest.raises(ValueError, match="mann.experts"):
        write_mann_onnx(tmp_path / "bad.onnx", w, standard_metadata(3, 8, "", "", True))


def test_standard_metadata_validates():
    metadata = standard_metadata(8, 512, "dogs", "CC-BY", stand_in=False)
    validate_metadata(metadata, "m.onnx")
    assert metadata["mann.trajectory_offsets"].split(",")[:2] == ["-1.000000", "-0.833333"]
    assert metadata["mann.stand_in"] == "false"
    # Offsets are compared with a tolerance, so rounding in another exporter is fine.
    nudged = ",".join(f"{t + 5e-5:.7f}" for t in SAMPLE_OFFSETS)
    validate_metadata({**metadata, "mann.trajectory_offsets": nudged}, "m.onnx")


STYLES_6 = "idle,move,jump,sit,stand,lie"
MISMATCHES = {
    "styles count": ({"styles": STYLES_6}, "was built for 6 styles (idle, move, jump, sit, stand, lie), "
                                           "but this add-on uses 9 (idle, move, jump, sit, stand, lie, sneak, "
                                           "eat, hydrate)."),
    "styles order": ({"styles": "idle,move,jump,lie,stand,sit,sneak,eat,hydrate"},
                     "its styles do not match: expected 'sit' at position 3, found 'lie'."),
    "bones": ({"bones": ",".join(BONE_NAMES[:-1] + ("Tail2",))},
              "its bones do not match: expected 'Tail1Site' at position 26, found 'Tail2'."),
    "bone count": ({"bones": ",".join(BONE_NAMES[:20])}, "was built for 20 bones, but this add-on uses 27."),
    "layout version": ({"layout_version": "2"}, "uses feature layout version 2, but this add-on uses version 1."),
    "input dim": ({"input_dim": "480"}, "takes 480 inputs, but this add-on provides 516."),
    "output dim": ({"output_dim": "360"}, "gives 360 outputs, but this add-on expects 367."),
    "fps": ({"fps": "30"}, "runs at 30 frames per second, but this add-on runs at 60."),
    "offsets": ({"trajectory_offsets": ",".join(f"{t:.6f}" for t in np.r_[SAMPLE_OFFSETS[:7], 0.2,
                                                                          SAMPLE_OFFSETS[8:]])},
                "expected +0.166667 s at sample 7, found +0.200000 s."),
    "offset count": ({"trajectory_offsets": "0.0,0.5"}, "uses 2 trajectory samples, but this add-on uses 12."),
    "gating": ({"gating_indices": ",".join(map(str, np.r_[320, GATING_INDICES[1:]]))},
               "expected input 321 at position 0, found input 320."),
    "gating count": ({"gating_indices": ",".join(map(str, GATING_INDICES[:-1]))},
                     "was built for 21 gating inputs, but this add-on uses 22 or 26."),
    "gating of the weights": ({"gating_indices": ",".join(map(str, GATING_INPUTS["paw velocities and heights"]))},
                              "states other gating inputs in its metadata than its weights use."),
    "experts missing": ({"experts": None}, "lacks the metadata key 'mann.experts'"),
    "experts unreadable": ({"experts": "eight"}, "has an unreadable 'mann.experts' value: 'eight'."),
}


@pytest.mark.parametrize("backend", backend_params())
@pytest.mark.parametrize("case", MISMATCHES)
def test_metadata_mismatch_is_refused_naming_it(tmp_path, backend, case):
    changes, expected = MISMATCHES[case]
    path = write_with_metadata(tmp_path / "other.onnx", **changes)
    with pytest.raises(ModelError) as caught:
        load_engine(path, backend=backend)
    message = str(caught.value)
    assert message.startswith("Model 'other.onnx' ") and expected in message
    assert_one_sentence(message)


# --------------------------------------------------------------------------- weights that do not fit

def _small_model_parts():
    """A small MANN file's graph, initializers and metadata (4 experts, 16 hidden), to damage."""
    weights = random_mann_weights(seed=6, experts=4, hidden=16)
    metadata = standard_metadata(4, 16, STAND_IN_TRAINED_ON, "none", stand_in=True)
    nodes, initializers = mann_model._mann_graph(weights)
    return nodes, initializers, metadata


def _write_parts(path, nodes, initializers, metadata):
    write_model(path, nodes, initializers, [ValueInfo("x", FLOAT, ("N", INPUT_DIM))],
                [ValueInfo("y", FLOAT, ("N", OUTPUT_DIM))], metadata)
    return path


def wrong_shaped_weights(path):
    nodes, initializers, metadata = _small_model_parts()
    initializers["expert1_w"] = initializers["expert1_w"][:, :-1].copy()  # one output column short
    return _write_parts(path, nodes, initializers, metadata)


def more_experts_stated_than_stored(path):
    nodes, initializers, metadata = _small_model_parts()
    return _write_parts(path, nodes, initializers, {**metadata, "mann.experts": "8"})


def other_hidden_size_stated(path):
    nodes, initializers, metadata = _small_model_parts()
    return _write_parts(path, nodes, initializers, {**metadata, "mann.hidden": "many"})


def identity_graph_with_mann_metadata(path):
    """A graph that passes the first 367 inputs through, no weights, and a MANN's metadata."""
    _, _, metadata = _small_model_parts()
    nodes = [Node("Gather", ["x", "first_outputs"], ["y"], "pass_through", {"axis": 1})]
    return _write_parts(path, nodes, {"first_outputs": np.arange(OUTPUT_DIM, dtype=np.int64)}, metadata)


BAD_WEIGHT_FILES = {
    "wrong-shaped weights": (wrong_shaped_weights, "has weights that do not fit together: 'expert1_w' has shape "
                                                   "(16, 63), expected (16, 64)."),
    "8 experts stated over 4": (more_experts_stated_than_stored, "states 8 experts in its metadata, "
                                                                 "but its weights hold 4."),
    "hidden size unreadable": (other_hidden_size_stated, "states many hidden units in its metadata, "
                                                         "but its weights hold 16."),
    "identity graph": (identity_graph_with_mann_metadata, "lacks the weight 'x_mean', "
                                                          "so it is not a MANN of this add-on."),
}


@pytest.mark.parametrize("weights", WEIGHTS)
@pytest.mark.parametrize("backend", backend_params())
@pytest.mark.parametrize("case", BAD_WEIGHT_FILES)
def test_weights_that_do_not_fit_are_refused_by_every_engine(tmp_path, case, backend, weights):
    write, expected = BAD_WEIGHT_FILES[case]
    path = write(tmp_path / "bad.onnx")
    with pytest.raises(ModelError) as caught:
        load_engine(path, backend=backend, weights=weights)
    message = str(caught.value)
    assert message == f"Model 'bad.onnx' {expected}"
    assert_one_sentence(message)


@pytest.mark.parametrize("weights", WEIGHTS)
@needs_onnxruntime
def test_onnxruntime_never_runs_the_file_s_own_graph(tmp_path, loud_model, weights):
    """A file whose graph ignores its (valid) weights still runs as the MANN of those weights."""
    path, model_weights = loud_model
    initializers, metadata, _ = read_model(path)
    nodes = [Node("Gather", ["x", "first_outputs"], ["y"], "pass_through", {"axis": 1})]
    initializers["first_outputs"] = np.arange(OUTPUT_DIM, dtype=np.int64)
    ignored = _write_parts(tmp_path / "ignores_its_weights.onnx", nodes, initializers, metadata)
    x = inputs_near_mean(model_weights, 8, seed=9)
    expected = load_engine(path, backend="onnxruntime", weights=weights).run(x)
    np.testing.assert_array_equal(load_engine(ignored, backend="onnxruntime", weights=weights).run(x), expected)


# --------------------------------------------------------------------------- the engines

@needs_onnxruntime
@pytest.mark.parametrize("batch", [1, 8])
@pytest.mark.parametrize("which", ["stand_in_model", "loud_model", "thesis_size_stand_in_model"])
def test_engines_agree(request, which, batch):
    fixture = request.getfixturevalue(which)
    path = fixture[0] if isinstance(fixture, tuple) else fixture
    fast, slow = load_engine(path, backend="onnxruntime"), load_engine(path, backend="numpy")
    x = inputs_near_mean(slow.weights, batch, seed=batch)
    y_fast, y_slow = fast.run(x), slow.run(x)
    assert y_fast.shape == y_slow.shape == (batch, OUTPUT_DIM)
    assert y_fast.dtype == y_slow.dtype == np.float32
    assert np.abs(y_fast - y_slow).max() <= 1e-5


def test_numpy_forward_is_the_mann_formula(loud_model):
    path, weights = loud_model
    x = inputs_near_mean(weights, 8, seed=11)
    expected = per_sample_mann(weights, x)
    assert expected.std() > 0.5  # the network part is not negligible next to y_mean
    np.testing.assert_allclose(load_engine(path, backend="numpy").run(x), expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("backend", backend_params())
def test_a_model_gated_by_the_paw_heights_too(tmp_path, backend):
    gating = GATING_INPUTS["paw velocities and heights"]
    weights = loud_weights(seed=8, gating_indices=gating)
    path = tmp_path / "heights.onnx"
    write_mann_onnx(path, weights, standard_metadata(weights.experts, weights.hidden, STAND_IN_TRAINED_ON, "none",
                                                     stand_in=True, gating_indices=gating))
    engine = load_engine(path, backend=backend)
    x = inputs_near_mean(weights, 8, seed=12)
    expected = per_sample_mann(weights, x)
    np.testing.assert_allclose(engine.run(x), expected, rtol=1e-4, atol=1e-4)
    # ... where the heights' part of the gate matters: without it the output is another.
    without = dataclasses.replace(weights, gate0_w=weights.gate0_w.copy())
    without.gate0_w[len(GATING_INDICES):] = 0
    assert np.abs(per_sample_mann(without, x) - expected).max() > 1e-2


@pytest.mark.parametrize("backend", backend_params())
def test_batch_rows_equal_single_runs(loud_model, backend):
    path, weights = loud_model
    engine = load_engine(path, backend=backend)
    x = inputs_near_mean(weights, 8, seed=2)
    batched = engine.run(x)
    for i in range(8):
        np.testing.assert_allclose(engine.run(x[i:i + 1])[0], batched[i], rtol=0, atol=1e-5)


@pytest.mark.parametrize("backend", backend_params())
def test_calls_from_two_threads_keep_to_their_own_inputs(loud_model, backend):
    """Live Preview synthesises in a worker thread while the main thread may run the same engine;
    each call's output is its own (onnxruntime's bound buffers are per thread), and stays valid
    after later calls."""
    import threading
    path, weights = loud_model
    engine = load_engine(path, backend=backend)
    streams = [inputs_near_mean(weights, 40, seed=s) for s in (3, 4)]
    expected = [np.concatenate([engine.run(x[i:i + 1]) for i in range(len(x))]) for x in streams]
    got = [[], []]

    def run(k):
        for i in range(len(streams[k])):
            got[k].append(engine.run(streams[k][i:i + 1]))

    worker = threading.Thread(target=run, args=(1,))
    worker.start()
    run(0)
    worker.join()
    for k in (0, 1):
        np.testing.assert_array_equal(np.concatenate(got[k]), expected[k])


@pytest.mark.parametrize("backend", backend_params())
def test_engine_describes_its_model(stand_in_model, backend):
    engine = load_engine(stand_in_model, threads=2, backend=backend)
    assert engine.backend == backend and engine.path == str(stand_in_model)
    assert engine.is_stand_in and engine.experts == 4
    assert engine.metadata["mann.trained_on"] == STAND_IN_TRAINED_ON
    assert "stand-in" in repr(engine)
    # A stand-in's outputs stay near y_mean: it has learnt nothing, but it does not explode.
    weights, _ = read_mann_weights(stand_in_model)
    y = engine.run(inputs_near_mean(weights, 4).astype(np.float64))  # inputs are converted to float32
    assert y.dtype == np.float32
    off_axes = AXIS_OTHER == 1  # the forward and up vectors come out scaled to length 1
    assert np.all(np.abs(y - weights.y_mean)[:, off_axes] < 0.01 * weights.y_std[off_axes])
    np.testing.assert_allclose(np.sqrt(np.square(y) @ AXIS_GROUPS), 1.0, rtol=1e-5)
    with pytest.raises(ValueError):
        engine.run(np.zeros(INPUT_DIM, np.float32))


@pytest.mark.parametrize("backend", backend_params())
def test_unreadable_files_are_refused(tmp_path, stand_in_model, backend):
    data = stand_in_model.read_bytes()
    files = {"garbage.onnx": np.random.default_rng(0).bytes(4096), "truncated.onnx": data[:len(data) // 2],
             "empty.onnx": b""}
    for name, content in files.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ModelError) as caught:
            load_engine(tmp_path / name, backend=backend)
        assert_one_sentence(str(caught.value))
        assert str(caught.value).startswith(f"Model file '{tmp_path / name}' is not a readable ONNX model (")

    missing = tmp_path / "missing.onnx"
    with pytest.raises(ModelError, match="does not exist") as caught:
        load_engine(missing, backend=backend)
    assert str(caught.value) == f"Model file '{missing}' does not exist."
    with pytest.raises(ModelError, match="is not a file"):
        load_engine(tmp_path, backend=backend)


def test_auto_backend(stand_in_model, monkeypatch):
    if onnxruntime_available():
        assert load_engine(stand_in_model).backend == "onnxruntime"
    monkeypatch.setattr(engine_module, "onnxruntime_available", lambda: False)
    assert load_engine(stand_in_model).backend == "numpy"
    with pytest.raises(ModelError, match="onnxruntime cannot be imported"):
        load_engine(stand_in_model, backend="onnxruntime")
    with pytest.raises(ValueError):
        load_engine(stand_in_model, backend="torch")


# --------------------------------------------------------------------------- 8-bit expert weights

def test_int8_codes_round_trip_within_half_a_step():
    rng = np.random.default_rng(2)
    w = rng.normal(0, 0.05, (516, 24)).astype(np.float32)
    w[:, 3] = 0.0  # an all-zero column keeps a zero scale and decodes to zeros
    codes, scales = quantise_int8(w)
    assert codes.shape == w.shape and codes.dtype == np.int8 and scales.shape == (24,)
    assert np.abs(codes).max() == INT8_LEVELS  # within the codes AVX2's integer kernel sums exactly
    back = dequantise_int8(codes, scales)
    assert back.shape == w.shape and not back[:, 3].any()
    assert np.all(np.abs(back - w) <= scales / 2 + 1e-7)
    # The largest weight of each column is exact: it sets the scale at the top code.
    top = np.abs(w).argmax(axis=0)
    np.testing.assert_allclose(back[top, np.arange(24)], w[top, np.arange(24)], rtol=1e-6)


@needs_onnxruntime
def test_int8_onnxruntime_stays_within_a_percent_of_the_float_network(loud_model):
    """The whole 8-bit graph (its layers' layout is `test_int8_layers_sum_their_products_exactly`'s)
    against the numpy engine in float32 and on the same rounded weights: about as near to either
    as they are to each other, a hundredth of the outputs' spread."""
    path, weights = loud_model
    x = inputs_near_mean(weights, 64, seed=4)
    full = load_engine(path, backend="numpy").run(x)
    rounded = load_engine(path, backend="numpy", weights="int8").run(x)
    fast = load_engine(path, backend="onnxruntime", weights="int8")
    assert fast.weights_format == "int8" and "int8 weights" in repr(fast)
    y = fast.run(x)
    assert y.shape == (64, OUTPUT_DIM) and y.dtype == np.float32
    spread = full.std()
    assert 1e-5 * spread < np.abs(rounded - full).mean() < 0.01 * spread  # the option does round the weights
    assert np.abs(y - full).mean() < 0.01 * spread and np.abs(y - rounded).mean() < 0.01 * spread


@needs_onnxruntime
def test_int8_layers_sum_their_products_exactly(loud_model):
    """One expert layer of the 8-bit graph against the same codes multiplied in int64: the kernel
    sums every product exactly (codes of +-127 would saturate AVX2's int16 pair sums), and each
    row's input codes come from that row alone."""
    import onnxruntime
    path, weights = loud_model
    constants = {"flat": np.array([-1], np.int64)}
    stacked, biases = weights.expert_layers()[1]
    nodes = [Node("Reshape", ["expert1_b", "flat"], ["expert1_b_flat"], "bias_flat"),
             *mann_model._int8_layer("x", stacked, 1, constants)]
    nodes[-1].outputs = ["y"]
    source = encode_model(nodes, {**constants, "expert1_b": biases},
                          [ValueInfo("x", FLOAT, ("N", stacked.shape[0]))], [ValueInfo("y", FLOAT, ("N", stacked.shape[1]))],
                          {}, opset=mann_model.OPSET, domain_opsets={"com.microsoft": 1})
    session = onnxruntime.InferenceSession(source, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(8)
    h = rng.normal(0, 1.0, (6, stacked.shape[0])).astype(np.float32)
    h[:, :40] = 9.0  # many large inputs of one sign: the worst case for the pair sums
    h[3] *= 1e-3  # a quiet row beside loud ones keeps its own resolution
    peak = np.abs(h).max(axis=1, keepdims=True)
    input_codes = np.rint(h / (peak / ACTIVATION_LEVELS)).astype(np.int64)
    codes, scales = quantise_int8(stacked)
    exact = (input_codes @ codes.astype(np.int64)) * scales * (peak / ACTIVATION_LEVELS) + biases.reshape(-1)
    y = session.run(None, {"x": h})[0]
    np.testing.assert_allclose(y, exact, rtol=1e-5, atol=1e-5 * np.abs(exact).max())
    one_by_one = np.concatenate([session.run(None, {"x": h[i:i + 1]})[0] for i in range(len(h))])
    assert np.array_equal(one_by_one, y)


@needs_onnxruntime
def test_a_carry_matrix_that_is_not_a_selection_is_multiplied_in_full(tmp_path):
    """In memory the carried-forward input is a gather where each output carries at most one input;
    a model whose carry_w mixes inputs gets the full product, and both equal the numpy engine."""
    mixed = loud_weights(seed=12)
    mixed.carry_w[5, 7] = mixed.carry_w[6, 7] = 0.25  # output 7 mixes two inputs
    path = tmp_path / "mixed_carry.onnx"
    write_mann_onnx(path, mixed, standard_metadata(mixed.experts, mixed.hidden, STAND_IN_TRAINED_ON, "none",
                                                   stand_in=True))
    x = inputs_near_mean(mixed, 16, seed=2)
    np.testing.assert_allclose(load_engine(path, backend="onnxruntime").run(x), load_engine(path, backend="numpy").run(x),
                               atol=1e-4)
    carry_nodes = ("carry_gather", "carry_forward")
    nodes, _ = mann_model._mann_graph(mixed, in_memory=True)
    assert [n.op_type for n in nodes if n.name in carry_nodes] == ["MatMul"]
    nodes, _ = mann_model._mann_graph(loud_weights(seed=12), in_memory=True)
    assert [n.op_type for n in nodes if n.name in carry_nodes] == ["Gather", "Mul"]


def test_unknown_weights_format_is_refused(stand_in_model):
    with pytest.raises(ValueError, match="weights must be one of"):
        load_engine(stand_in_model, weights="int4")


@needs_onnxruntime
def test_an_onnxruntime_without_the_8bit_kernel_says_to_choose_full_precision(stand_in_model, monkeypatch):
    import onnxruntime

    def no_kernel(*args, **kwargs):
        raise RuntimeError("[ONNXRuntimeError] : 9 : NOT_IMPLEMENTED : Could not find an implementation for "
                           "MatMulIntegerToFloat(1) node with name 'layer0_matmul'")
    monkeypatch.setattr(onnxruntime, "InferenceSession", no_kernel)
    with pytest.raises(ModelError) as error:
        load_engine(stand_in_model, backend="onnxruntime", weights="int8")
    assert_one_sentence(str(error.value))
    assert "8-bit" in str(error.value) and "full-precision" in str(error.value)
