"""The PyTorch trainer: model parity with the engines, training, resume, export, evaluation."""
from __future__ import annotations

import json
import math
import os
import socket

import numpy as np
import pytest

torch = pytest.importorskip("torch")
F = torch.nn.functional

from blender_addon.core.engine import NumpyEngine, load_engine  # noqa: E402
from blender_addon.core.errors import MannError  # noqa: E402
from blender_addon.core.features import (BONE_WIDTH, CONTACT_HEIGHT_INPUTS, CONTACT_VELOCITY_INPUTS, FPS,  # noqa: E402
                                         GATING_INPUTS, INPUT, INPUT_DIM, NUM_BONES, NUM_SAMPLES, NUM_STYLES, OUTPUT, OUTPUT_DIM,
                                         ROOT_SAMPLE, STYLE_NAMES, TRAJ_IN_WIDTH, carry_forward_matrix,
                                         SAMPLE_OFFSETS, STATIC_STYLES, input_names, output_quantities)
from blender_addon.core.timeline import HOLD_STYLE_LEAD  # noqa: E402
from blender_addon.core.mann_model import (MannWeights, random_mann_weights, standard_metadata,  # noqa: E402
                                           write_mann_onnx)
from blender_addon.core.onnx_format import read_model, write_model  # noqa: E402
from blender_addon.core import rollout as core_rollout  # noqa: E402
from blender_addon.core.skeleton import BONE_INDEX, CONTACT_SITES  # noqa: E402
from trainer import export as export_module  # noqa: E402
from trainer.dataset import Dataset, DatasetError, clip_features, rollout_starts  # noqa: E402
from trainer.config import (PRECISIONS, PRESETS, ROLLOUT_FEEDBACK, CheckpointError, ConfigError, ExportError,  # noqa: E402
                            TrainConfig, load_config, replace_settings)
from trainer.bvh import read_bvh  # noqa: E402
from trainer.footfalls import pose_step  # noqa: E402
from trainer.evaluate import baseline_prediction, evaluate, rollout_footfalls  # noqa: E402
from trainer.quality import mocap_directory  # noqa: E402
from trainer.export import export  # noqa: E402
from trainer.model import MANN, from_mann_weights, to_mann_weights  # noqa: E402
from trainer.motion_metrics import PLANTED_SPEED, SPEED_BINS  # noqa: E402
from trainer.train import (ROOT_SPEED_INPUT, STANCE_POSITION_UNIT, arrival_motion, carry_matrix, fed_back_input,  # noqa: E402
                           load_checkpoint, model_from_checkpoint, normalisation, slide_error, stance_error,
                           stance_targets, train, trajectory_offset, window_weights, with_hold_approach,
                           hold_approach_plan, _FUTURE_FOLLOWS, _STYLE_INPUTS)
from test_dataset import walking_in_a_circle  # noqa: E402

GROUPS = 6


def write_dataset(path, rows=600, groups=GROUPS, seed=0, **replace):
    """A learnable synthetic dataset in the `prepare` format (Y a smooth function of X)."""
    rng = np.random.default_rng(seed)
    X = (rng.normal(0, 1, (rows, INPUT_DIM)) * rng.uniform(0.1, 3, INPUT_DIM) + 2).astype(np.float32)
    A = rng.normal(0, 1 / np.sqrt(INPUT_DIM), (INPUT_DIM, OUTPUT_DIM))
    Y = (np.tanh((X - 2) @ A) * 3 + 1).astype(np.float32)
    arrays = dict(X=X, Y=Y, styles=np.eye(NUM_STYLES, dtype=np.float32)[rng.integers(0, NUM_STYLES, rows)],
                  group=(np.arange(rows) * groups // max(rows, 1)).astype(np.int32),
                  group_names=np.array([f"clip{g}" for g in range(groups)]),
                  source=np.zeros(rows, np.int8), source_names=np.array(["mocap"]))
    arrays.update(replace)
    np.savez(path, **arrays)
    return path


def tiny_config(**changes) -> TrainConfig:
    settings = dict(experts=2, hidden=32, epochs=3, batch_size=32, learning_rate=1e-3,
                    validation_fraction=0.34, progress=False, seed=7)
    return TrainConfig.from_dict({**settings, **changes})


def one_sentence(exc: BaseException) -> bool:
    text = str(exc)
    return isinstance(exc, MannError) and "\n" not in text and text.endswith(".") and "Traceback" not in text


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("data") / "synthetic.npz")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, dataset):
    """A tiny model trained for 3 epochs, learning the change from the carried-forward input: (out dir, summary)."""
    out = tmp_path_factory.mktemp("run")
    return out, train(tiny_config(carry_forward=1.0), dataset, out, resume=False)


def expressive_weights(seed=3, experts=3, hidden=48) -> MannWeights:
    """Random weights scaled up so outputs and expert blends vary strongly between samples."""
    rng = np.random.default_rng(seed)
    stats = {"x_mean": rng.normal(0, 1, INPUT_DIM), "x_std": rng.uniform(0.5, 2, INPUT_DIM),
             "y_mean": rng.normal(0, 1, OUTPUT_DIM), "y_std": rng.uniform(0.5, 2, OUTPUT_DIM)}
    w = random_mann_weights(seed, experts, hidden, **stats)
    for l in range(3):
        setattr(w, f"expert{l}_w", getattr(w, f"expert{l}_w") * np.float32(6))
        setattr(w, f"expert{l}_b", rng.normal(0, 0.3, getattr(w, f"expert{l}_b").shape).astype(np.float32))
        setattr(w, f"gate{l}_w", getattr(w, f"gate{l}_w") * np.float32(3))
    w.carry_w = carry_forward_matrix()
    w.contact_w = rng.normal(0, 1, w.contact_w.shape).astype(np.float32)
    return w


# --------------------------------------------------------------------------- model

def test_torch_forward_equals_the_engines_on_the_same_weights(tmp_path):
    weights = expressive_weights()
    path = tmp_path / "m.onnx"
    write_mann_onnx(path, weights, standard_metadata(3, 48, "test", "test", stand_in=True))
    model = from_mann_weights(weights).eval()
    rng = np.random.default_rng(0)
    x = (weights.x_mean + weights.x_std * rng.normal(0, 1, (64, INPUT_DIM))).astype(np.float32)
    x[::2, CONTACT_HEIGHT_INPUTS] = rng.uniform(-0.01, 0.04, (32, 4))  # paws near the ground, some slow
    x[::2, CONTACT_VELOCITY_INPUTS] = rng.uniform(-0.9, 0.9, (32, 4, 3))
    with torch.no_grad():
        y_torch = model.forward_raw(torch.from_numpy(x)).numpy()
        blend = model.blend_weights(model.normalise(torch.from_numpy(x))).numpy()
    assert blend.max() > 0.6 and y_torch.std(axis=0).mean() > 0.1  # not a trivial, constant model
    # float32 sums come out in another order on another BLAS kernel: 2e-6 apart here, but CI once
    # measured 2.7e-4 on some rows. A mistake in the layout or a formula costs far more (checked below).
    tolerance = 1e-3
    np.testing.assert_allclose(y_torch, NumpyEngine(path).run(x), atol=tolerance, rtol=0)
    np.testing.assert_allclose(y_torch, load_engine(path, backend="onnxruntime").run(x), atol=tolerance, rtol=0)
    for mistake in ("experts swapped", "contacts of other paws"):
        wrong = expressive_weights()
        if mistake == "experts swapped":
            wrong.expert1_b = wrong.expert1_b[::-1].copy()
        else:
            wrong.contact_w = wrong.contact_w[::-1].copy()
        write_mann_onnx(path, wrong, standard_metadata(3, 48, "test", "test", stand_in=True))
        assert np.abs(y_torch - NumpyEngine(path).run(x)).max() > 100 * tolerance, mistake


def test_mann_weights_round_trip_and_blending_is_per_sample_weight_blending():
    weights = expressive_weights(seed=5, experts=2, hidden=16)
    back = to_mann_weights(from_mann_weights(weights))
    for name, value in weights.arrays().items():
        np.testing.assert_array_equal(getattr(back, name), value, err_msg=name)
    # The one-GEMM form equals MANN's definition: W = sum_e w_e A_e, b = sum_e w_e B_e per sample.
    model = from_mann_weights(weights).eval()
    xn = torch.randn(5, INPUT_DIM)
    with torch.no_grad():
        blend = model.blend_weights(xn)
        h = xn
        for l in range(3):
            alphas = torch.from_numpy(weights.expert_matrices(l).copy())              # (E, in, out)
            W = torch.einsum("ne,eio->nio", blend, alphas)
            b = blend @ model.get_parameter(f"expert{l}_b")
            h = torch.einsum("ni,nio->no", h, W) + b
            h = torch.nn.functional.elu(h) if l < 2 else h
        torch.testing.assert_close(model(xn), h, atol=1e-5, rtol=1e-5)


def test_init_follows_mann_and_dropout_only_trains():
    model = MANN(experts=4, hidden=64, seed=1)
    shapes = MannWeights.expected_shapes(to_mann_weights(model))
    assert {k: tuple(v.shape) for k, v in model.state_dict().items()} == shapes
    for l, (n_in, n_out) in enumerate([(INPUT_DIM, 64), (64, 64), (64, OUTPUT_DIM)]):
        w = model.get_parameter(f"expert{l}_w")
        assert w.abs().max() <= math.sqrt(6 / (n_in * n_out)) and w.abs().max() > 0.9 * math.sqrt(6 / (n_in * n_out))
        assert not model.get_parameter(f"expert{l}_b").any() and not model.get_parameter(f"gate{l}_b").any()
    assert model.gate0_w.abs().max() <= math.sqrt(6 / (22 + 32))
    torch.testing.assert_close(MANN(4, 64, seed=1).expert1_w, model.expert1_w)  # seeded
    x = torch.randn(8, INPUT_DIM)
    model.eval()
    torch.testing.assert_close(model(x), model(x))
    model.train()
    assert not torch.equal(model(x), model(x))


# --------------------------------------------------------------------------- training

def test_training_lowers_the_loss_and_writes_its_reports(trained):
    out, summary = trained
    assert {p.name for p in out.iterdir()} >= {"last.pt", "best.pt", "metrics.csv", "loss.png"}
    assert not [p for p in out.iterdir() if p.name.endswith(".partial")]
    lines = (out / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["epoch", "train_loss", "val_loss"] and "val_loss_hydrate" in header
    assert len(lines) == 1 + 3
    ckpt = load_checkpoint(out / "last.pt")
    losses = [m["train_loss"] for m in ckpt["metrics"]]
    val = [m["val_loss"] for m in ckpt["metrics"]]
    assert losses[-1] < losses[0] and val[-1] < val[0]
    assert summary["best_epoch"] == 3 and ckpt["epoch"] == 3
    assert all(math.isfinite(ckpt["metrics"][-1][f"val_loss_{s}"]) for s in STYLE_NAMES)  # all styles drawn
    assert (out / "loss.png").read_bytes()[:4] == b"\x89PNG"


def test_split_is_by_clip_and_statistics_come_from_training_rows(trained, dataset):
    out, summary = trained
    ckpt = load_checkpoint(out / "last.pt")
    val_groups = ckpt["split"]["validation_groups"]
    assert len(val_groups) == 2 and summary["validation_rows"] == 200 and summary["train_rows"] == 400
    data = Dataset.load(dataset)
    train_rows = ~np.isin(data.group_names[data.group], val_groups)
    # The network learns the change from the carried-forward input, normalised over the training rows.
    carry = carry_forward_matrix(("traj", "bones"))  # carry_forward 1.0: the pose and future trajectory whole
    np.testing.assert_array_equal(carry_matrix(tiny_config(carry_forward=1.0)), carry)
    expected = normalisation(data.X[train_rows], data.Y[train_rows] - data.X[train_rows] @ carry)
    model = model_from_checkpoint(ckpt)
    for name, value in expected.items():
        np.testing.assert_allclose(getattr(model, name).numpy(), value, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(model.carry_w.numpy(), carry)
    assert not np.allclose(model.x_mean.numpy(), data.X.mean(axis=0), rtol=1e-4)


def test_resume_continues_exactly(tmp_path, dataset):
    straight = train(tiny_config(), dataset, tmp_path / "straight", resume=False)
    train(tiny_config(epochs=2), dataset, tmp_path / "resumed", resume=False)
    resumed = train(tiny_config(epochs=3), dataset, tmp_path / "resumed", resume=True)
    a, b = (load_checkpoint(tmp_path / d / "last.pt") for d in ("straight", "resumed"))
    for key in ("train_loss", "val_loss"):
        np.testing.assert_allclose([m[key] for m in b["metrics"]], [m[key] for m in a["metrics"]], atol=1e-6, rtol=0)
    for name, value in a["model"].items():
        torch.testing.assert_close(b["model"][name], value, atol=1e-6, rtol=0)
    assert resumed["train_loss"] == pytest.approx(straight["train_loss"], abs=1e-6)
    # A resumed run may not silently change what it trains.
    with pytest.raises(ConfigError, match="hidden"):
        train(tiny_config(epochs=4, hidden=16), dataset, tmp_path / "resumed")


def test_ddp_path_runs_in_a_single_process_world(tmp_path, dataset, monkeypatch):
    """WORLD_SIZE=1 from torchrun: the distributed code path must not be taken or break anything."""
    monkeypatch.setenv("WORLD_SIZE", "1")
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("LOCAL_RANK", "0")
    assert train(tiny_config(epochs=1), dataset, tmp_path / "single")["epochs"] == 1


def _ddp_worker(rank, world, port, dataset, out):
    os.environ.update(WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    train(tiny_config(epochs=2, dropout=0.0, device="cpu"), dataset, out, resume=False)


@pytest.mark.slow
def test_ddp_with_two_gloo_processes_matches_one_process(tmp_path, dataset):
    import torch.multiprocessing as mp
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, str(dataset), str(tmp_path / "ddp")), nprocs=2, join=True)
    # Without dropout, two halves of each batch with averaged gradients are one full batch.
    train(tiny_config(epochs=2, dropout=0.0), dataset, tmp_path / "one", resume=False)
    a, b = (load_checkpoint(tmp_path / d / "last.pt") for d in ("one", "ddp"))
    np.testing.assert_allclose([m["val_loss"] for m in b["metrics"]], [m["val_loss"] for m in a["metrics"]],
                               atol=1e-5)
    np.testing.assert_allclose([m["train_loss"] for m in b["metrics"]], [m["train_loss"] for m in a["metrics"]],
                               atol=1e-5)


def test_bad_datasets_fail_with_one_sentence(tmp_path):
    cases = {"missing": tmp_path / "nope.npz",
             "empty": write_dataset(tmp_path / "empty.npz", rows=0),
             "narrow": write_dataset(tmp_path / "narrow.npz", rows=10, X=np.zeros((10, 500), np.float32)),
             "nan": write_dataset(tmp_path / "nan.npz", rows=10, Y=np.full((10, OUTPUT_DIM), np.nan, np.float32)),
             "junk": tmp_path / "junk.npz"}
    cases["junk"].write_bytes(b"not a zip file")
    for name, path in cases.items():
        with pytest.raises(DatasetError) as info:
            train(tiny_config(), path, tmp_path / name)
        assert one_sentence(info.value), (name, str(info.value))
        assert not (tmp_path / name).exists()


def test_bad_splits_fail_with_one_sentence(tmp_path, dataset):
    names = [f"clip{g}" for g in range(GROUPS)]
    for config in (tiny_config(validation_groups=names), tiny_config(validation_groups=["walk_42"]),
                   tiny_config(batch_size=4096)):
        with pytest.raises(DatasetError) as info:
            train(config, dataset, tmp_path / "split")
        assert one_sentence(info.value), str(info.value)
    summary = train(tiny_config(epochs=1, validation_groups=["clip0"]), dataset, tmp_path / "named")
    assert summary["validation_groups"] == ["clip0"] and summary["validation_rows"] == 100


# --------------------------------------------------------------------------- config

def test_config_layers_defaults_preset_file_and_overrides(tmp_path):
    default = TrainConfig()
    assert (default.experts, default.hidden, default.batch_size, default.epochs, default.learning_rate,
            default.weight_decay, default.dropout) == (8, 512, 32, 150, 1e-4, 2.5e-3, 0.3)
    (tmp_path / "c.toml").write_text('preset = "fast"\nepochs = 20\nvalidation_groups = ["a", "b"]\n')
    (tmp_path / "c.json").write_text(json.dumps({"hidden": 256, "dropout_inputs": False}))
    config = load_config(tmp_path / "c.toml", ["--epochs", "30", "--device=cpu", "--weight-decay", "0"])
    assert config.batch_size == PRESETS["fast"]["batch_size"] and config.epochs == 30 and config.device == "cpu"
    for name in PRESETS:  # every preset is a valid setting
        assert load_config(preset=name).to_dict().items() >= PRESETS[name].items()
    assert config.validation_groups == ["a", "b"] and config.weight_decay == 0.0
    config = load_config(tmp_path / "c.json", {"validation_groups": "x, y"})
    assert config.hidden == 256 and not config.dropout_inputs and config.validation_groups == ["x", "y"]
    for bad in (["--epoch", "3"], ["--epochs", "three"], ["--dropout", "1.5"], ["--gating_hidden", "64"],
                ["--epochs"], ["epochs", "3"], ["--preset", "slow"]):
        with pytest.raises(ConfigError) as info:
            load_config(overrides=bad)
        assert one_sentence(info.value), (bad, str(info.value))
    with pytest.raises(ConfigError):
        load_config(tmp_path / "missing.toml")


# --------------------------------------------------------------------------- export

def test_export_matches_torch_and_records_the_run(trained, dataset, tmp_path):
    out, summary = trained
    path = tmp_path / "wolf.onnx"
    result = export(out / "best.pt", path, trained_on="synthetic rows", license="CC0", dataset=dataset)
    assert result["max_abs_diff"] < 1e-4 and result["samples"] == 600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["wolf.onnx"]
    engine = load_engine(path)
    meta = engine.metadata
    assert meta["mann.stand_in"] == "false" and meta["mann.trained_on"] == "synthetic rows"
    assert meta["mann.license"] == "CC0" and meta["mann.epochs"] == "3" and meta["mann.train_samples"] == "400"
    assert float(meta["mann.validation_loss"]) == pytest.approx(summary["best_loss"], rel=1e-5)
    model = model_from_checkpoint(load_checkpoint(out / "best.pt")).eval()
    x = Dataset.load(dataset).X[:50]
    with torch.no_grad():
        expected = model.forward_raw(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(NumpyEngine(path).run(x), expected, atol=1e-5, rtol=0)
    # Without a dataset the check draws inputs from the normalisation statistics.
    assert export(out / "last.pt", tmp_path / "b.onnx", "synthetic", "CC0")["checked_on"] == "random inputs"


def test_a_run_whose_gate_also_reads_the_paw_heights(trained, dataset, tmp_path):
    heights = "paw velocities and heights"
    train(tiny_config(carry_forward=1.0, epochs=1, gating_inputs=heights), dataset, tmp_path / "run", resume=False)
    path = tmp_path / "heights.onnx"
    export(tmp_path / "run" / "last.pt", path, trained_on="synthetic rows", license="CC0", dataset=dataset)
    model = model_from_checkpoint(load_checkpoint(tmp_path / "run" / "last.pt")).eval()
    assert model.gating_indices.tolist() == GATING_INPUTS[heights].tolist()
    engine = load_engine(path)
    assert engine.metadata["mann.gating_indices"] == ",".join(map(str, GATING_INPUTS[heights]))
    x = Dataset.load(dataset).X[:50]
    with torch.no_grad():
        expected = model.forward_raw(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(engine.run(x), expected, atol=1e-4, rtol=0)
    # A run with MANN's gate cannot start from it, nor it from MANN's; an unknown gate is refused.
    for start, gate in ((path, "paw velocities"), (trained[0] / "last.pt", heights)):
        with pytest.raises(CheckpointError) as other:
            train(tiny_config(carry_forward=1.0, epochs=1, gating_inputs=gate, init_from=str(start)), dataset,
                  tmp_path / "other", resume=False)
        assert one_sentence(other.value) and "gated by" in str(other.value)
    with pytest.raises(ConfigError, match="gating_inputs must be one of"):
        tiny_config(gating_inputs="paw phases")


def test_export_refuses_a_mismatch_and_leaves_no_file(trained, tmp_path, monkeypatch):
    out, _ = trained
    real = export_module.to_mann_weights

    def broken(model):  # e.g. a layout bug in the mapping: one expert bias off by 1e-3
        weights = real(model)
        weights.expert2_b = weights.expert2_b + np.float32(1e-3)
        return weights
    monkeypatch.setattr(export_module, "to_mann_weights", broken)
    with pytest.raises(ExportError) as info:
        export(out / "last.pt", tmp_path / "wolf.onnx", "synthetic", "CC0")
    assert one_sentence(info.value) and "not written" in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_export_refuses_a_file_whose_own_graph_differs(trained, tmp_path, monkeypatch):
    """The engine runs a graph built from the file's weights; other ONNX tools run the file's own."""
    out, _ = trained
    real = export_module.write_mann_onnx

    def wrong_graph(path, weights, metadata):  # right weights, the denormalisation's Add turned into a Sub
        real(path, weights, metadata)
        initializers, stored, info = read_model(path)
        for node in info.nodes:
            if node.name == "denormalise_add":
                node.op_type = "Sub"
        write_model(path, info.nodes, initializers, info.inputs, info.outputs, stored)
    monkeypatch.setattr(export_module, "write_mann_onnx", wrong_graph)
    with pytest.raises(ExportError) as info:
        export(out / "last.pt", tmp_path / "wolf.onnx", "synthetic", "CC0")
    assert one_sentence(info.value) and "not written" in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_bad_checkpoints_fail_with_one_sentence(trained, tmp_path):
    out, _ = trained
    good = torch.load(out / "last.pt", weights_only=True)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00garbage")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    torch.save({**good, "input_dim": 400}, tmp_path / "layout.pt")
    torch.save({k: v for k, v in good.items() if k != "model"}, tmp_path / "nomodel.pt")
    torch.save({**good, "config": {**good["config"], "hidden": 64}}, tmp_path / "shapes.pt")
    state = dict(good["model"])
    del state["expert1_b"]
    torch.save({**good, "model": state}, tmp_path / "missing_key.pt")
    for name in ("nothing.pt", "junk.pt", "foreign.pt", "layout.pt", "nomodel.pt", "shapes.pt", "missing_key.pt"):
        with pytest.raises(CheckpointError) as info:
            export(tmp_path / name, tmp_path / "m.onnx", "synthetic", "CC0")
        assert one_sentence(info.value), (name, str(info.value))
        assert not (tmp_path / "m.onnx").exists()


# --------------------------------------------------------------------------- evaluate

def test_evaluate_reports_model_and_baseline(stand_in_model, dataset):
    data = Dataset.load(dataset)
    keep = data.styles.argmax(axis=1) != STYLE_NAMES.index("hydrate")
    report = evaluate(stand_in_model, data.X[keep], data.Y[keep], data.styles[keep], batch_size=128)
    json.loads(json.dumps(report))
    overall = report["overall"]
    assert overall["frames"] == int(keep.sum()) and overall["model_nmse"] > 0 and overall["baseline_nmse"] > 0
    assert overall["ratio"] == pytest.approx(overall["model_nmse"] / overall["baseline_nmse"])
    assert set(report["per_style"]) == set(STYLE_NAMES) - {"hydrate"}
    for scores in report["per_style"].values():
        assert {"model_nmse", "baseline_nmse", "frames"} <= set(scores)
    assert sum(s["frames"] for s in report["per_style"].values()) == overall["frames"]
    assert set(report["per_output"]) == {"trajectory", "bones", "root", "contacts"}
    with pytest.raises(DatasetError):
        evaluate(stand_in_model, data.X[:0], data.Y[:0], data.styles[:0])
    with pytest.raises(DatasetError):
        evaluate(stand_in_model, data.X, data.Y[:, :300], data.styles)


def test_baseline_carries_the_input_forward():
    rng = np.random.default_rng(4)
    X = rng.normal(0, 1, (3, INPUT_DIM)).astype(np.float32)
    sample = lambda k: INPUT.traj.start + k * TRAJ_IN_WIDTH  # noqa: E731
    site_y = [INPUT.bones.start + 12 * BONE_INDEX[s] + 1 for s in CONTACT_SITES]
    X[:, site_y] = [[0.0, 0.02, 0.03, -0.1], [0.5, 0.5, 0.5, 0.5], [0.024, 0.026, 0.0, 0.0]]
    for site in CONTACT_SITES:  # slow paws (0.6 m/s) but the last one of the last row (1.2 m/s)
        X[:, INPUT.bones.start + 12 * BONE_INDEX[site] + 9:][:, :3] = [0.0, 0.6, 0.0]
    X[2, INPUT.bones.start + 12 * BONE_INDEX[CONTACT_SITES[3]] + 10] = 1.2
    Y = baseline_prediction(X)
    np.testing.assert_array_equal(Y[:, OUTPUT.bones], X[:, INPUT.bones])
    for k in range(6):  # future sample k = input sample 6 + k: pos, dir, vel
        np.testing.assert_array_equal(Y[:, 6 * k:6 * k + 6], X[:, sample(ROOT_SAMPLE + k):sample(ROOT_SAMPLE + k) + 6])
    root_vel = X[:, sample(ROOT_SAMPLE) + 4:sample(ROOT_SAMPLE) + 6]
    np.testing.assert_array_equal(Y[:, OUTPUT.root], np.stack([root_vel[:, 0], 0 * root_vel[:, 0], root_vel[:, 1]], 1))
    np.testing.assert_array_equal(Y[:, OUTPUT.contacts], [[1, 1, 0, 1], [0, 0, 0, 0], [1, 0, 1, 0]])


def test_evaluate_scores_a_perfect_baseline_as_zero(stand_in_model):
    rng = np.random.default_rng(2)
    X = rng.normal(0, 0.3, (40, INPUT_DIM)).astype(np.float32)
    styles = np.eye(NUM_STYLES, dtype=np.float32)[np.arange(40) % 2]  # idle and move only
    report = evaluate(stand_in_model, X, baseline_prediction(X), styles)
    assert report["overall"]["baseline_nmse"] == 0 and report["overall"]["ratio"] is None
    assert set(report["per_style"]) == {"idle", "move"} and report["per_style"]["idle"]["frames"] == 20


def test_schedule_restarts_at_10_30_70_and_weight_decay_is_really_applied():
    from trainer.train import make_optimiser
    config = TrainConfig(learning_rate=1e-3, weight_decay=2.5e-3)
    model = MANN(2, 8)
    optimiser, scheduler = make_optimiser(model, config, batches_per_epoch=100)
    # Normalised decay (Loshchilov & Hutter): per step lr_factor * 2.5e-3 / sqrt(100 * 10).
    assert optimiser.param_groups[0]["lr"] * optimiser.param_groups[0]["weight_decay"] == pytest.approx(
        2.5e-3 / math.sqrt(1000))
    lr_at = {}
    for t in (5, 9.99, 10, 20, 29.99, 30, 70, 149.99):
        scheduler.step(t)
        lr_at[t] = optimiser.param_groups[0]["lr"]
    assert lr_at[5] == pytest.approx(5e-4) and lr_at[20] == pytest.approx(5e-4)
    assert lr_at[10] == lr_at[30] == lr_at[70] == pytest.approx(1e-3)
    assert max(lr_at[9.99], lr_at[29.99], lr_at[149.99]) < 1e-6
    plain, _ = make_optimiser(model, TrainConfig(weight_decay_normalised=False), 100)
    assert plain.param_groups[0]["weight_decay"] == 2.5e-3


def test_input_noise_moves_the_carried_target_with_it(tmp_path, dataset):
    """With the skip fed the same noisy input, a model trained on noise still lowers its loss."""
    summary = train(tiny_config(carry_forward=1.0, input_noise=0.2, epochs=2), dataset, tmp_path / "noisy",
                    resume=False)
    metrics = load_checkpoint(tmp_path / "noisy" / "last.pt")["metrics"]
    assert metrics[-1]["train_loss"] < metrics[0]["train_loss"] and math.isfinite(summary["val_loss"])


def write_sequence_dataset(path, frames=120, groups=GROUPS, seed=0):
    """Clips as the `prepare` format stores them: row t + 1's input pose is row t's target pose.
    The pose follows a fixed smooth dynamics (unit forward/up vectors), so it is learnable."""
    rng = np.random.default_rng(seed)
    A = rng.normal(0, 0.8 / np.sqrt(INPUT.bones.stop - INPUT.bones.start), (INPUT.bones.stop - INPUT.bones.start,) * 2)

    def unit_axes(pose):
        b = pose.reshape(len(pose), -1, 4, 3).copy()
        b[:, :, 1:3] /= np.linalg.norm(b[:, :, 1:3], axis=-1, keepdims=True)
        return b.reshape(len(pose), -1)
    X, Y = [], []
    for g in range(groups):
        pose = unit_axes(rng.normal(0, 1, (1, A.shape[0])))
        poses = [pose]
        for _ in range(frames):
            poses.append(unit_axes(np.tanh(poses[-1] @ A) + 0.1))
        poses = np.concatenate(poses)
        x = np.concatenate([rng.normal(0, 1, (frames, INPUT.bones.start)), poses[:-1]], 1)
        y = np.concatenate([np.tanh(x[:, :OUTPUT.bones.start]), poses[1:],
                            np.tanh(x[:, :OUTPUT_DIM - OUTPUT.bones.stop])], 1)
        X.append(x)
        Y.append(y)
    rows = groups * frames
    np.savez(path, X=np.concatenate(X).astype(np.float32), Y=np.concatenate(Y).astype(np.float32),
             styles=np.eye(NUM_STYLES, dtype=np.float32)[rng.integers(0, NUM_STYLES, rows)],
             group=np.repeat(np.arange(groups), frames).astype(np.int32),
             group_names=np.array([f"clip{g}" for g in range(groups)]))
    return path


def test_rollout_windows_stay_inside_a_clip_variant(tmp_path):
    data = Dataset.load(write_sequence_dataset(tmp_path / "seq.npz", frames=10, groups=3))
    continues = data.continues()
    assert continues.sum() == 3 * 9 and not continues[[9, 19, 29]].any()
    starts = rollout_starts(continues, 4)
    assert starts.tolist() == [s + 10 * g for g in range(3) for s in range(7)]
    assert rollout_starts(continues, 1).tolist() == list(range(30))


def test_pose_feedback_of_a_perfect_prediction_is_the_next_input(tmp_path):
    data = Dataset.load(write_sequence_dataset(tmp_path / "seq.npz", frames=20, groups=1))
    carry = carry_forward_matrix()
    stats = normalisation(data.X, data.Y - data.X @ carry)
    norm_x = torch.from_numpy((data.X - stats["x_mean"]) / stats["x_std"])
    perfect = torch.from_numpy((data.Y - data.X @ carry - stats["y_mean"]) / stats["y_std"])
    model = MANN(experts=2, hidden=8)  # only its statistics and skip are used
    model.set_normalisation(**stats)
    model.set_carry_forward(carry, np.zeros((len(CONTACT_SITES), OUTPUT_DIM)))
    fed = fed_back_input(model, norm_x[1:], norm_x[:-1], perfect[:-1])
    assert torch.allclose(fed, norm_x[1:], atol=1e-4)
    moved = perfect[:-1].clone()
    moved[:, OUTPUT.bones.start] += 1.0  # the first bone's predicted x position, one std off
    fed = fed_back_input(model, norm_x[1:], norm_x[:-1], moved)
    changed = (fed - norm_x[1:]).abs().max(dim=0).values > 1e-4
    assert changed.nonzero().flatten().tolist() == [INPUT.bones.start]


def test_the_run_time_pose_step_of_a_clips_own_frames_is_its_next_frame():
    """footfalls.pose_step puts a clip's bones where its next frame has them (the dataset's velocity
    is the frame's move, in the frame its root motion defines), agrees with the run-time loop's
    product (core.rollout._Smoothing) for the same move, and rollout training's fed-back input
    with it is the clip's next input."""
    clip = walking_in_a_circle(frames=90, radius=1.5, speed=1.2)  # turning: a wrong turn shows
    x, y, _ = clip_features(clip)
    motion = arrival_motion(y, np.ones(len(y), bool))[0][1:]  # row 0 has none
    shown, nxt = (a.reshape(len(a), NUM_BONES, BONE_WIDTH) for a in (x[1:, INPUT.bones], y[1:, OUTPUT.bones]))
    angle = motion[:, 1:2] / FPS

    def stepped(turn_sign=1.0, predicted=nxt[..., :3]):
        return np.stack(pose_step(shown[..., :3], predicted, nxt[..., 9:12], motion, np.cos(angle),
                                  turn_sign * np.sin(angle)), -1)
    np.testing.assert_allclose(stepped(), nxt[..., :3], atol=1e-5)
    assert np.abs(stepped(-1.0) - nxt[..., :3]).max() > 5e-3
    # The prediction has 1 - POSE_STEP_KEEP of the say.
    offset = stepped(predicted=nxt[..., :3] + [0.1, 0.0, 0.0]) - nxt[..., :3]
    np.testing.assert_allclose(offset[..., 0], 0.1 * (1 - core_rollout.POSE_STEP_KEEP), atol=1e-5)

    # The run-time loop: a point p (x + iz) of the last root frame is p * turn + shift in the new one.
    turns = np.exp(1j * angle[:, 0])
    smoothing = core_rollout._Smoothing(len(motion))
    smoothing.set_moves(list(zip(turns, -(motion[:, 0] + 1j * motion[:, 2]) / FPS * turns)))
    state = np.zeros((len(motion), NUM_BONES, core_rollout.STATE_WIDTH))
    state[..., 0] = 1.0
    state[..., core_rollout._POSITION] = shown[..., :3]
    state[..., core_rollout._PREDICTED] = y[1:, core_rollout._PREDICTED_COLUMNS].reshape(len(motion), NUM_BONES, -1)
    np.testing.assert_allclose(state @ smoothing.matrix, nxt[..., :3], atol=1e-5)

    carry = carry_forward_matrix()
    stats = normalisation(x, y - x @ carry)
    norm_x = torch.from_numpy((x - stats["x_mean"]) / stats["x_std"])
    perfect = torch.from_numpy((y - x @ carry - stats["y_mean"]) / stats["y_std"])
    model = MANN(experts=2, hidden=8)  # only its statistics and skip are used
    model.set_normalisation(**stats)
    model.set_carry_forward(carry, np.zeros((len(CONTACT_SITES), OUTPUT_DIM)))
    fed = fed_back_input(model, norm_x[2:], norm_x[1:-1], perfect[1:-1], motion=torch.from_numpy(motion[:-1]))
    raw_error = (fed - norm_x[2:]) * torch.from_numpy(stats["x_std"])  # near-flat columns: std 4e-6
    assert raw_error.abs().max() < 1e-5


def test_rollout_training_lowers_the_loss(tmp_path):
    dataset = write_sequence_dataset(tmp_path / "seq.npz")
    summary = train(tiny_config(carry_forward=1.0, rollout_steps=4, epochs=6, learning_rate=3e-3), dataset, tmp_path / "run",
                    resume=False)
    metrics = load_checkpoint(tmp_path / "run" / "last.pt")["metrics"]
    assert metrics[-1]["train_loss"] < 0.9 * metrics[0]["train_loss"] and math.isfinite(summary["val_loss"])
    with pytest.raises(DatasetError) as too_long:
        train(tiny_config(rollout_steps=32), write_dataset(tmp_path / "random.npz"), tmp_path / "bad", resume=False)
    assert one_sentence(too_long.value) and not (tmp_path / "bad").exists()


def test_bfloat16_products_learn_as_float32_does(tmp_path):
    dataset = write_sequence_dataset(tmp_path / "seq.npz")
    settings = dict(carry_forward=1.0, rollout_steps=4, epochs=4, learning_rate=3e-3)
    runs = {p: train(tiny_config(precision=p, **settings), dataset, tmp_path / p, resume=False) for p in PRECISIONS}
    states = {p: load_checkpoint(tmp_path / p / "last.pt")["model"] for p in PRECISIONS}
    # The products were rounded (other weights), the weights kept in float32 ...
    assert not torch.allclose(states["float32"]["expert0_w"], states["bfloat16"]["expert0_w"], atol=1e-6)
    assert all(v.dtype != torch.bfloat16 for v in states["bfloat16"].values())
    # ... and the run learns as far.
    assert runs["bfloat16"]["val_loss"] == pytest.approx(runs["float32"]["val_loss"], rel=0.05)
    # How a run computes, not what: a resumed run may change it.
    more = train(tiny_config(precision="float32", **{**settings, "epochs": 5}), dataset, tmp_path / "bfloat16")
    assert load_checkpoint(tmp_path / "bfloat16" / "last.pt")["epoch"] == 5 and math.isfinite(more["val_loss"])
    with pytest.raises(ConfigError) as bad:
        tiny_config(precision="float16")
    assert one_sentence(bad.value) and "bfloat16" in str(bad.value)


def test_the_yardstick_floors_a_column_nearly_constant_on_the_evaluated_frames():
    from trainer.evaluate import FLOOR_SHARE, output_scale
    from blender_addon.core.features import output_quantities
    rng = np.random.default_rng(8)
    Y = rng.normal(0, 1, (500, OUTPUT_DIM))
    fwd = np.flatnonzero(output_quantities() == "bone_fwd")
    Y[:, fwd[0]] *= 1e-4  # one forward component barely moves on these clips
    Y[:, OUTPUT.contacts] = 0.0  # and the contacts never change
    scale = output_scale(Y)
    pooled = np.sqrt(np.mean(np.square(Y[:, fwd].std(axis=0))))
    assert scale[fwd[0]] == pytest.approx(FLOOR_SHARE * pooled)
    np.testing.assert_allclose(scale[fwd[1:]], Y[:, fwd[1:]].std(axis=0))
    assert np.all(scale[OUTPUT.contacts] == 1.0)


def test_style_balance_draws_rare_styles_more_often():
    styles = np.eye(NUM_STYLES, dtype=np.float32)[[1] * 90 + [4] * 10]  # 90 % move, 10 % stand
    speeds = np.zeros(100)
    assert np.all(window_weights(speeds, styles, 0.0, 0.0) == 1.0)
    w = window_weights(speeds, styles, 0.5, 0.0)
    stand_share = w[90:].sum() / w.sum()
    assert stand_share == pytest.approx(np.sqrt(0.1) / (np.sqrt(0.1) + np.sqrt(0.9)))  # 0.25 instead of 0.1


def test_speed_balance_draws_rare_speeds_more_often():
    styles = np.eye(NUM_STYLES, dtype=np.float32)[[1] * 100]
    speeds = np.r_[np.full(80, 0.1), np.full(15, 1.5), np.full(5, 2.4)]  # idle, walk, trot
    assert input_names()[ROOT_SPEED_INPUT] == "traj6.speed" and SPEED_BINS[1:3] == (1.2, 2.0)
    assert np.all(window_weights(speeds, styles, 0.0, 0.0) == 1.0)
    w = window_weights(speeds, styles, 0.0, 0.5)
    shares = np.array([w[:80].sum(), w[80:95].sum(), w[95:].sum()]) / w.sum()
    np.testing.assert_allclose(shares, np.sqrt([0.8, 0.15, 0.05]) / np.sqrt([0.8, 0.15, 0.05]).sum())
    # With both, a row's weight is the product of its style's and its speed's.
    stand = styles.copy()
    stand[:10] = np.eye(NUM_STYLES)[4]
    both = window_weights(speeds, stand, 0.5, 0.5)
    np.testing.assert_allclose(both, window_weights(speeds, stand, 0.5, 0.0) * w)


def test_fine_tuning_starts_from_a_checkpoints_function(trained, dataset, tmp_path):
    out, _ = trained
    source = load_checkpoint(out / "last.pt")
    summary = train(tiny_config(carry_forward=1.0, epochs=1, learning_rate=1e-9, weight_decay=0.0,
                                init_from=str(out / "last.pt")),
                    dataset, tmp_path / "tuned", resume=False)
    tuned = load_checkpoint(tmp_path / "tuned" / "last.pt")
    # With a vanishing learning rate the fine-tuned weights are the source's (MANN's init is not).
    for name in ("expert0_w", "gate2_w", "expert2_w", "expert2_b"):
        assert torch.allclose(tuned["model"][name], source["model"][name], atol=1e-5)
    assert summary["val_loss"] == pytest.approx(source["val_loss"], rel=1e-3)

    # Another skip: the model keeps its own skip and output statistics and takes the network.
    train(tiny_config(carry_forward=0.5, epochs=1, learning_rate=1e-9, weight_decay=0.0,
                      init_from=str(out / "last.pt")), dataset, tmp_path / "half", resume=False)
    half = load_checkpoint(tmp_path / "half" / "last.pt")["model"]
    np.testing.assert_allclose(half["carry_w"].numpy(), 0.5 * source["model"]["carry_w"].numpy())
    assert not torch.allclose(half["y_std"], source["model"]["y_std"])
    for name in ("expert0_w", "gate2_w", "expert2_w", "expert2_b"):
        assert torch.allclose(half[name], source["model"][name], atol=1e-5)

    # Another dataset (other input and output statistics): the model computes the source's
    # function, its input and output layers re-expressed for its own normalisation.
    other_data = write_dataset(tmp_path / "other.npz", seed=5)
    train(tiny_config(carry_forward=1.0, epochs=1, learning_rate=1e-9, weight_decay=0.0,
                      init_from=str(out / "last.pt")), other_data, tmp_path / "other", resume=False)
    other = load_checkpoint(tmp_path / "other" / "last.pt")
    assert not torch.allclose(other["model"]["x_mean"], source["model"]["x_mean"])
    assert not torch.allclose(other["model"]["y_std"], source["model"]["y_std"])
    x = torch.from_numpy(Dataset.load(other_data).X[:50])
    with torch.no_grad():
        before, after = (model_from_checkpoint(c).eval().forward_raw(x) for c in (source, other))
    assert torch.allclose(after, before, atol=1e-4 * float(before.abs().max()))
    with pytest.raises(CheckpointError):
        train(tiny_config(carry_forward=1.0, epochs=1, init_from=str(tmp_path / "none.pt")), dataset,
              tmp_path / "bad2", resume=False)


def test_per_quantity_carry_and_loss_weights(dataset, tmp_path):
    config = tiny_config(carry_forward=0.9, carry_quantities="bone_fwd=1, bone_up=1,root_move=0.5",
                         loss_weights={"root_move": 4})
    assert config.carry_quantities == {"bone_fwd": 1.0, "bone_up": 1.0, "root_move": 0.5}
    carry, quantity = carry_matrix(config), output_quantities()
    column = carry.max(axis=0)
    assert np.all(column[np.isin(quantity, ("bone_fwd", "bone_up"))] == 1.0)
    assert np.all(column[np.isin(quantity, ("bone_pos", "bone_vel", "traj_pos"))] == pytest.approx(0.9))
    assert np.all(column[quantity == "root_move"] == 0.5) and np.all(column[quantity == "root_turn"] == 0)
    weighted = train(replace_settings(config, {"epochs": 1}), dataset, tmp_path / "weighted", resume=False)
    plain = train(replace_settings(config, {"epochs": 1, "loss_weights": {}}), dataset, tmp_path / "plain",
                  resume=False)
    assert weighted["train_loss"] > plain["train_loss"]  # the root motion's error counts 4x
    assert weighted["val_loss"] != plain["val_loss"]      # validation is unweighted, but the training differed
    for bad in ({"carry_quantities": "contact=1"}, {"carry_quantities": "bone_pos=1.5"},
                {"carry_quantities": "bone_pos"}, {"loss_weights": "root_move=-1"}, {"loss_weights": "hips=2"}):
        with pytest.raises(ConfigError) as error:
            tiny_config(**bad)
        assert one_sentence(error.value)



def test_fine_tuning_can_start_from_a_model_file(trained, dataset, tmp_path):
    out, _ = trained
    model_file = tmp_path / "shipped.onnx"
    export(out / "last.pt", model_file, trained_on="synthetic test rows", license="test")
    source = load_checkpoint(out / "last.pt")["model"]
    train(tiny_config(carry_forward=1.0, epochs=1, learning_rate=1e-9, weight_decay=0.0, init_from=str(model_file)),
          dataset, tmp_path / "tuned", resume=False)
    tuned = load_checkpoint(tmp_path / "tuned" / "last.pt")["model"]
    for name in ("expert0_w", "gate2_w", "expert2_w", "expert2_b"):
        assert torch.allclose(tuned[name], source[name], atol=1e-5)
    (tmp_path / "broken.onnx").write_bytes(b"not a model")
    with pytest.raises(CheckpointError) as broken:
        train(tiny_config(carry_forward=1.0, epochs=1, init_from=str(tmp_path / "broken.onnx")), dataset,
              tmp_path / "bad", resume=False)
    assert one_sentence(broken.value) and "broken.onnx" in str(broken.value)


def _paws_at(rows: int, height: float, speed: float) -> np.ndarray:
    """Raw outputs (rows, 367) with every paw end site at `height`, moving at `speed` along x."""
    y = np.zeros((rows, OUTPUT_DIM), np.float32)
    for site in CONTACT_SITES:
        column = OUTPUT.bones.start + BONE_WIDTH * BONE_INDEX[site]
        y[:, column + 1], y[:, column + 9] = height, speed
    return y


def test_the_stance_loss_holds_standing_paws_still_where_the_data_has_them():
    data = np.concatenate([_paws_at(3, 0.02, 0.1), _paws_at(1, 0.02, 0.5), _paws_at(1, 0.08, 0.0)])
    standing, position = stance_targets(data)
    assert standing[:, 0].tolist() == [1, 1, 1, 0, 0]  # too fast, too high
    assert position.shape == (5, 4, 3)
    np.testing.assert_allclose(position[..., 1], np.broadcast_to([[0.02]] * 4 + [[0.08]], (5, 4)), rtol=1e-6)
    standing, position = torch.from_numpy(standing), torch.from_numpy(position)
    assert stance_error(torch.from_numpy(_paws_at(5, 0.02, 0.0)), standing, position).item() == pytest.approx(0.0, abs=1e-7)
    # Every standing paw (3 of 5 rows) predicted one unit too high and gliding at PLANTED_SPEED: 2 each.
    gliding = torch.from_numpy(_paws_at(5, 0.02 + STANCE_POSITION_UNIT, PLANTED_SPEED))
    assert stance_error(gliding, standing, position).item() == pytest.approx(2 * 3 / 5, rel=1e-5)
    # ... or one unit off sideways, standing still: 1 each.
    aside = _paws_at(5, 0.02, 0.0)
    aside[:, OUTPUT.bones.start:OUTPUT.bones.stop:BONE_WIDTH] += STANCE_POSITION_UNIT  # every bone's x
    assert stance_error(torch.from_numpy(aside), standing, position).item() == pytest.approx(3 / 5, rel=1e-5)


def test_the_slide_loss_is_the_standing_paws_move_over_the_ground():
    """On a clip's own features (the standing pose carried around a circle, so the paws glide with
    the root), the slide error is the paws' world displacement per frame and their velocity's
    ground speed, squared in units of PLANTED_SPEED: the root motion carries the prediction into
    the input's frame as the dataset defines it."""
    clip = walking_in_a_circle(frames=120, radius=2.0, speed=1.0)
    x, y, _ = clip_features(clip)
    motion, arrived = arrival_motion(y, np.ones(len(y), bool))
    assert arrived.tolist() == [0] + [1] * (len(y) - 1)
    np.testing.assert_array_equal(motion[1:], y[:-1, OUTPUT.root])
    standing = np.ones((len(y), len(CONTACT_SITES)), np.float32) * arrived[:, None]
    sites = [BONE_INDEX[s] for s in CONTACT_SITES]
    columns = OUTPUT.bones.start + BONE_WIDTH * np.array(sites)
    world_step = np.diff(clip.positions[2:, sites][:, :, [0, 2]], axis=0)  # rows 1 ..: frame r + 1 -> r + 2
    moved = np.square(world_step * FPS / PLANTED_SPEED).sum(axis=-1).sum() / standing.size
    velocity = np.square(y[1:, columns[:, None] + [9, 11]] / PLANTED_SPEED).sum(axis=-1).sum() / standing.size
    tensors = [torch.from_numpy(np.asarray(a, np.float32)) for a in (x, y, standing, motion)]
    assert slide_error(*tensors).item() == pytest.approx(moved + velocity, rel=1e-3)
    assert moved > 1 and velocity == pytest.approx(moved, rel=0.05)  # the paws glide at about the walking speed
    # Paws that stand still in the world and say so cost nothing, at any height; a paw the data
    # has moving costs nothing either.
    still = y.copy()
    for column, site in zip(columns, sites):
        before = x[:, INPUT.bones.start + BONE_WIDTH * site + np.arange(3)]
        angle = motion[:, 1] / FPS
        rel = before[:, [0, 2]] - motion[:, [0, 2]] / FPS
        still[:, column] = rel[:, 0] * np.cos(angle) - rel[:, 1] * np.sin(angle)
        still[:, column + 2] = rel[:, 0] * np.sin(angle) + rel[:, 1] * np.cos(angle)
        still[:, column + 1] += 0.3
        still[:, column + 9:column + 12] = 0.0
    assert slide_error(tensors[0], torch.from_numpy(still), *tensors[2:]).item() == pytest.approx(0.0, abs=1e-6)
    assert slide_error(tensors[0], tensors[1], torch.zeros_like(tensors[2]), tensors[3]).item() == 0.0


def test_training_with_the_stance_and_slide_losses(tmp_path):
    dataset = write_sequence_dataset(tmp_path / "seq.npz")
    runs = {}
    for name, losses in {"none": {}, "stance": {"stance_loss": 1.0}, "slide": {"slide_loss": 1.0},
                         "contact": {"slide_loss": 1.0, "slide_paws": "contact"},
                         "pose step": {"slide_loss": 1.0, "rollout_feedback": "pose_step"}}.items():
        train(tiny_config(carry_forward=1.0, rollout_steps=4, epochs=2, **losses), dataset, tmp_path / name,
              resume=False)
        runs[name] = load_checkpoint(tmp_path / name / "last.pt")["train_loss"]
    assert all(math.isfinite(loss) for loss in runs.values()) and len(set(runs.values())) == 5
    for bad in ({"stance_loss": -1.0}, {"slide_loss": -0.5}, {"slide_paws": "model"}, {"rollout_feedback": "raw"}):
        with pytest.raises(ConfigError) as error:
            tiny_config(**bad).validate()
        assert one_sentence(error.value)


@pytest.mark.parametrize("feedback", ROLLOUT_FEEDBACK)
def test_the_footfalls_of_rollouts_of_the_data_itself_are_the_datas(feedback):
    """A "model" that outputs a real clip's own next frames, fed back as rollout_footfalls feeds a
    model (as it is, or as the run-time pose step moves it), plants each paw as often as the data
    has it standing: the rollout carries its pose and root motion into one frame as the dataset
    defines them."""
    path = mocap_directory() / "D1_004_KAN01_001.bvh"
    if not path.is_file():
        pytest.skip(f"the MANN dog mocap is not at {path.parent}")
    x, y, _ = clip_features(read_bvh(path))
    continues = np.arange(len(y)) < len(y) - 1
    steps = 30
    starts = rollout_starts(continues, steps)[::7]
    calls = iter(range(steps))

    def clip_itself(inputs):
        step = next(calls)
        # Its fed-back pose is the clip's. (The clip's first row has no arrival motion, so the pose
        # step of a rollout from there moves the last pose by none: 0.1 mm here, halved every step.)
        np.testing.assert_allclose(inputs, x[starts + step], atol=2e-4)
        return y[starts + step]
    feet = rollout_footfalls(clip_itself, x, y, continues, steps, every=7, feedback=feedback)
    assert feet["steps"] == steps and feet["rollouts"] == len(starts) and feet["feedback"] == feedback
    busiest = int(np.argmax(feet["frames"]))
    model, data = (np.array(feet[key][busiest], dtype=float) for key in ("model", "data"))
    assert feet["frames"][busiest] >= 200 and data.min() > 0.05, (feet["frames"], data)
    np.testing.assert_allclose(model, data, atol=0.03)
    with pytest.raises(DatasetError) as error:
        rollout_footfalls(clip_itself, x, y, continues, len(y) + 1, feedback=feedback)
    assert one_sentence(error.value)


def test_a_hold_approach_blends_a_static_style_into_moving_windows_as_the_timeline_does(tmp_path):
    """hold_approach: the chosen moving windows' trajectory samples take a static style as an
    authored hold's do (none of it HOLD_STYLE_LEAD or more before the arrival, all of it from the
    arrival on, the ramp moving closer with each rollout step); nothing else changes."""
    rng = np.random.default_rng(1)
    mean, std = torch.from_numpy(rng.normal(0, 1, INPUT_DIM)).float(), torch.from_numpy(rng.uniform(0.5, 2, INPUT_DIM)).float()
    raw = rng.normal(0, 1, (3, INPUT_DIM)).astype(np.float32)
    raw[:, INPUT.traj.start:INPUT.traj.stop].reshape(3, NUM_SAMPLES, TRAJ_IN_WIDTH)[..., TRAJ_IN_WIDTH - NUM_STYLES:] = \
        np.eye(NUM_STYLES)[STYLE_NAMES.index("move")]
    x = (torch.from_numpy(raw) - mean) / std
    stand = F.one_hot(torch.tensor([STYLE_NAMES.index("stand")] * 3), NUM_STYLES).float()
    plan = (torch.tensor([True, True, False]), stand, torch.tensor([0.3, 0.3, 0.3]))

    def styles(step):
        out = (with_hold_approach(x, plan, step, mean, std) * std + mean).numpy()
        np.testing.assert_allclose(np.delete(out, _STYLE_INPUTS.numpy().ravel(), 1),
                                   np.delete(raw, _STYLE_INPUTS.numpy().ravel(), 1), atol=1e-5)
        return out[:, INPUT.traj].reshape(3, NUM_SAMPLES, TRAJ_IN_WIDTH)[..., TRAJ_IN_WIDTH - NUM_STYLES:]
    now = styles(0)
    stand_weight = now[0, :, STYLE_NAMES.index("stand")]
    after = SAMPLE_OFFSETS - 0.3
    np.testing.assert_allclose(stand_weight[after >= 0], 1.0, atol=1e-5)
    np.testing.assert_allclose(stand_weight[after <= -HOLD_STYLE_LEAD], 0.0, atol=1e-5)
    ramp = (after > -HOLD_STYLE_LEAD) & (after < 0)
    assert ramp.any() and np.all((stand_weight[ramp] > 0) & (stand_weight[ramp] < 1))
    np.testing.assert_allclose(now.sum(-1), 1.0, atol=1e-5)  # still a blend of styles
    np.testing.assert_allclose(now[2], np.eye(NUM_STYLES)[[STYLE_NAMES.index("move")] * NUM_SAMPLES], atol=1e-5)
    later = styles(30)[0, :, STYLE_NAMES.index("stand")]  # half a second on, the arrival is 0.2 s behind
    np.testing.assert_allclose(later[SAMPLE_OFFSETS >= -0.2], 1.0, atol=1e-5)
    assert np.all(later >= stand_weight - 1e-6)
    # Only moving windows, at about the share asked for; every style asked for is a static one.
    torch.manual_seed(0)
    moving = torch.arange(4000) % 2 == 0
    chosen, style, arrival = hold_approach_plan(moving, 0.5)
    assert not chosen[~moving].any() and chosen[moving].float().mean().item() == pytest.approx(0.5, abs=0.03)
    assert set(style.argmax(1).tolist()) == {STYLE_NAMES.index(s) for s in STATIC_STYLES}
    assert 0 <= arrival.min() and arrival.max() <= HOLD_STYLE_LEAD + SAMPLE_OFFSETS[-1]
    with pytest.raises(ConfigError, match="hold_approach must be in"):
        tiny_config(hold_approach=1.5)
    # In rollouts: it trains, and it is a different training from the one without.
    dataset = write_sequence_dataset(tmp_path / "seq.npz")
    runs = {share: train(tiny_config(rollout_steps=4, hold_approach=share, epochs=2, carry_forward=0.9), dataset,
                         tmp_path / f"approach{share}", resume=False) for share in (0.0, 1.0)}
    assert all(math.isfinite(r["val_loss"]) for r in runs.values())
    assert runs[1.0]["val_loss"] != runs[0.0]["val_loss"]


def test_trajectory_noise_offsets_only_the_paths_samples(tmp_path):
    torch.manual_seed(0)
    offset = trajectory_offset(4000, 0.5, torch.device("cpu")).numpy()
    samples = offset[:, INPUT.traj].reshape(len(offset), NUM_SAMPLES, TRAJ_IN_WIDTH)
    assert np.all(offset[:, INPUT.bones] == 0) and np.all(samples[..., TRAJ_IN_WIDTH - NUM_STYLES:] == 0)
    assert np.all(samples[:, ROOT_SAMPLE, :4] == 0)  # the root frame's own position and direction
    path = np.delete(samples[..., :TRAJ_IN_WIDTH - NUM_STYLES].reshape(len(offset), -1),
                     ROOT_SAMPLE * (TRAJ_IN_WIDTH - NUM_STYLES) + np.arange(4), axis=1)
    assert path.std() == pytest.approx(0.5, rel=0.02) and np.all(path != 0)
    assert not trajectory_offset(3, 0.0, torch.device("cpu")).any()
    # The predicted future follows the offset one: an input future sample's move is its output
    # sample's; the root sample (the root frame's own) and everything else stay.
    shift = np.zeros(INPUT_DIM, np.float32)
    shift[INPUT.traj.start + (ROOT_SAMPLE + 2) * TRAJ_IN_WIDTH + np.arange(6)] = [1, 2, 3, 4, 5, 6]
    shift[INPUT.traj.start + ROOT_SAMPLE * TRAJ_IN_WIDTH + 4] = 7.0  # the root sample's velocity
    moved = shift @ _FUTURE_FOLLOWS
    np.testing.assert_array_equal(moved[OUTPUT.traj.start + 2 * 6 + np.arange(6)], [1, 2, 3, 4, 5, 6])
    assert moved.sum() == 21.0
    with pytest.raises(ConfigError, match="trajectory_noise must not be negative"):
        tiny_config(trajectory_noise=-0.1)
    # In rollouts: it trains, and it is a different training from the one without.
    dataset = write_sequence_dataset(tmp_path / "seq.npz")
    runs = {noise: train(tiny_config(rollout_steps=4, trajectory_noise=noise, epochs=2, carry_forward=0.9), dataset,
                         tmp_path / f"noise{noise}", resume=False) for noise in (0.0, 0.3)}
    assert all(math.isfinite(r["val_loss"]) for r in runs.values())
    assert runs[0.3]["val_loss"] != runs[0.0]["val_loss"]
