"""The installable extension (issue 5): build_addon.py's zips, Blender's validator and installer,
a bake from the installed copy with its bundled onnxruntime, and the numpy fallback.

The install-and-bake checks run in a separate Blender process (extension_helpers.py) whose Python
cannot import the test environment's onnxruntime, so an onnxruntime that imports there can only
come from the extension's bundled wheel. The linux-x64 zip bundles a small stand-in model (the
trained model does not exist yet), and the wheels come from the shared cache .cache/wheels
(downloaded on the first run only).
"""
from __future__ import annotations

import hashlib
import re
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import extension_helpers as ext  # noqa: E402

build_addon = ext.load_build_module()

PLATFORM = "linux-x64"  # the platform these tests install on
if build_addon.PLATFORMS.get(PLATFORM) is None or not sys.platform.startswith("linux"):
    pytest.skip("the install tests need a linux-x64 machine", allow_module_level=True)
ZIP_NAME = "mann_authoring-0.1.0-linux_x64.zip"
PIN = build_addon.onnxruntime_pin()
SENTENCE = re.compile(r"^['\"A-Z][^\n]*[.!?]$")


def one_sentence_error(result) -> str:
    """build_addon.py's failure: exit status 2 and one line 'error: <one sentence>' on stderr."""
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    message = lines[0][len("error: "):]
    assert SENTENCE.match(message), message
    assert "Traceback" not in result.stderr and not re.search(r"[.!?] +[A-Z]", message), message
    return message


@pytest.fixture(scope="module")
def bundled_model(tmp_path_factory):
    """A small STAND-IN model (random weights, 4 experts, 64 hidden) to bundle as mann_wolf.onnx."""
    from blender_addon.core import model_files
    from blender_addon.core.mann_model import write_stand_in_model
    path = tmp_path_factory.mktemp("model") / "small_stand_in.onnx"
    write_stand_in_model(path, seed=5, experts=4, hidden=64, **model_files._stand_in_statistics())
    return path


@pytest.fixture(scope="module")
def built(tmp_path_factory, bundled_model):
    """The linux-x64 zip, built twice into two folders (the reproducibility check)."""
    builds = []
    for name in ("first", "second"):
        out = tmp_path_factory.mktemp(f"dist-{name}")
        result = ext.run_build("--platform", PLATFORM, "--model", bundled_model, "--out", out,
                               "--cache", ext.WHEEL_CACHE)
        assert result.returncode == 0, result.stderr
        builds.append((out / ZIP_NAME, result))
    return builds


@pytest.fixture(scope="module")
def onnxruntime_bake(built, tmp_path_factory):
    zip_path = built[0][0]
    work = tmp_path_factory.mktemp("install-ort")
    result, proc = ext.run_in_blender({"zip": str(zip_path), "poses": str(work / "poses.npz"), "bakes": 2}, work)
    return result, np.load(work / "poses.npz"), proc


@pytest.fixture(scope="module")
def numpy_bake(built, tmp_path_factory):
    zip_path = built[0][0]
    work = tmp_path_factory.mktemp("install-numpy")
    result, proc = ext.run_in_blender({"zip": str(zip_path), "poses": str(work / "poses.npz"), "bakes": 2,
                                       "hide_onnxruntime": True}, work)
    return result, np.load(work / "poses.npz"), proc


def archive_text(zip_path, name: str) -> str:
    with zipfile.ZipFile(zip_path) as archive:
        return archive.read(name).decode("utf-8")


def validate(path) -> int:
    from bl_pkg.bl_extension_cli import cli_extension_handler
    return cli_extension_handler(["validate", str(path)])


# --------------------------------------------------------------------------- manifest and zip

def test_source_manifest_passes_blenders_validator():
    assert validate(ext.REPO / "blender_addon") == 0


def test_platform_tags_map_to_blenders_platform_names():
    from bl_pkg.cli.blender_ext import blender_platforms_from_wheel_platform
    for name, platform in build_addon.PLATFORMS.items():
        for tag in platform.pip_platforms:
            assert name in blender_platforms_from_wheel_platform(tag), (name, tag)
    assert set(build_addon.PYTHON_VERSIONS) == {"3.11", "3.13"}


def test_generated_manifest_keeps_the_source_and_adds_platform_and_wheels():
    source = (ext.REPO / "blender_addon" / "blender_manifest.toml").read_bytes()
    wheels = ["./wheels/onnxruntime-1.32.0-cp311-cp311-win_amd64.whl",
              "./wheels/onnxruntime-1.32.0-cp313-cp313-win_amd64.whl"]
    text = build_addon.platform_manifest(source, "windows-x64", wheels, Path("m.toml"))
    assert tomllib.loads(text.decode()) == {**tomllib.loads(source.decode()), "platforms": ["windows-x64"],
                                            "wheels": wheels}


def test_built_zip_passes_blenders_validator(built):
    assert validate(built[0][0]) == 0


def test_build_is_reproducible(built):
    (first, _), (second, _) = built
    assert hashlib.sha256(first.read_bytes()).hexdigest() == hashlib.sha256(second.read_bytes()).hexdigest()


def test_zip_holds_code_manifest_model_and_both_wheels(built, bundled_model):
    zip_path, result = built[0]
    with zipfile.ZipFile(zip_path) as archive:
        names = archive.namelist()
        infos = archive.infolist()
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
        model = archive.read("models/mann_wolf.onnx")
    wheels = [n for n in names if n.startswith("wheels/")]
    assert sorted(wheels) == [f"wheels/onnxruntime-{PIN}-cp311-cp311-manylinux_2_28_x86_64.whl",
                              f"wheels/onnxruntime-{PIN}-cp313-cp313-manylinux_2_28_x86_64.whl"]
    assert manifest["platforms"] == [PLATFORM]
    assert manifest["wheels"] == [f"./{w}" for w in wheels]
    assert manifest["id"] == "mann_authoring"
    assert model == bundled_model.read_bytes()
    for required in ("__init__.py", "bake.py", "operators.py", "core/engine.py", "core/model_files.py"):
        assert required in names
    # The code is the allow-list, nothing else; the model's terms lie beside it.
    code = [n for n in names if not n.startswith(("wheels/", "models/")) and n != "blender_manifest.toml"]
    assert code == sorted(build_addon.ADDON_FILES)
    assert archive_text(zip_path, "models/LICENCE.txt").strip() == build_addon.bundled_model_licence()
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc") or "/." in n or n.startswith(".")
                or n.startswith("tests/")]
    assert names == sorted(names)
    for info in infos:  # fixed time and permissions
        assert info.date_time == (1980, 1, 1, 0, 0, 0), info
        assert info.external_attr >> 16 == 0o100644, info
    # The summary: size, and what is inside.
    assert str(zip_path) in result.stdout and " MB" in result.stdout
    assert "model: models/mann_wolf.onnx" in result.stdout and "STAND-IN" in result.stdout
    assert result.stdout.count("wheel: onnxruntime-") == 2
    # Only the finished zip is left: no temporary files.
    assert [p.name for p in zip_path.parent.iterdir()] == [ZIP_NAME]


# --------------------------------------------------------------------------- install and bake

def test_installed_extension_bakes_with_its_bundled_onnxruntime(onnxruntime_bake):
    result, poses, _ = onnxruntime_bake
    assert not result["onnxruntime_in_test_env"], "the child could import the test environment's onnxruntime"
    assert result["validate_rc"] == 0 and result["install_rc"] == 0
    assert result["enabled"], f"{ext.MODULE} was not enabled"
    extension_dir = Path(result["extensions_dir"]) / ext.REPO_ID / ext.EXTENSION_ID
    assert Path(result["package_file"]) == extension_dir / "__init__.py"
    assert result["bakes"] == [["FINISHED"], ["FINISHED"]]
    assert result["action"] and result["keys"] > 0
    assert result["frames"][1] > result["frames"][0]
    # onnxruntime came from the extension's bundled wheel...
    site_packages = Path(result["site_packages"])
    assert result["onnxruntime_file"], "onnxruntime was never imported"
    assert Path(result["onnxruntime_file"]).is_relative_to(site_packages), result["onnxruntime_file"]
    assert site_packages.parts[-4:] == (".local", "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}",
                                        "site-packages")
    assert result["onnxruntime_version"] == PIN
    # ...and ran the model bundled in the zip.
    [engine] = result["engines"]
    assert engine["backend"] == "onnxruntime"
    assert Path(engine["path"]) == extension_dir / "models" / "mann_wolf.onnx"
    assert engine["stand_in"] and "STAND-IN" in (engine["notice"] or "")
    assert np.all(np.isfinite(poses["heads"]))


def test_without_onnxruntime_the_numpy_engine_bakes_the_same_poses(onnxruntime_bake, numpy_bake):
    ort_result, ort_poses, _ = onnxruntime_bake
    np_result, np_poses, _ = numpy_bake
    assert np_result["enabled"] and np_result["bakes"] == [["FINISHED"], ["FINISHED"]]
    assert np_result["onnxruntime_file"] is None
    assert [e["backend"] for e in np_result["engines"]] == ["numpy"]
    assert list(np_poses["names"]) == list(ort_poses["names"])
    for i in range(len(ort_poses["names"])):
        np.testing.assert_allclose(np_poses[f"curve{i}"], ort_poses[f"curve{i}"], atol=1e-4, rtol=0,
                                   err_msg=str(ort_poses["names"][i]))
    np.testing.assert_allclose(np_poses["heads"], ort_poses["heads"], atol=1e-4, rtol=0)


def _mentions_numpy(reports: list[str]) -> list[str]:
    return [r for r in reports if "numpy" in r.lower()]


def test_with_onnxruntime_nothing_mentions_the_fallback(onnxruntime_bake):
    result, _, _ = onnxruntime_bake
    assert len(result["reports"]) == 2 and all(result["reports"]), result["reports"]
    assert not _mentions_numpy(sum(result["reports"], [])), result["reports"]


def test_the_numpy_fallback_is_announced_once(numpy_bake):
    result, _, _ = numpy_bake
    first, second = result["reports"]
    assert len(_mentions_numpy(first)) == 1 and _mentions_numpy(first)[0].startswith("Warning:"), first
    assert not _mentions_numpy(second), second


# --------------------------------------------------------------------------- bad input

@pytest.fixture
def dist(tmp_path):
    """An output folder holding an earlier zip, which a failed build must leave as it was."""
    out = tmp_path / "dist"
    out.mkdir()
    (out / "mann_authoring-0.0.9-linux_x64.zip").write_bytes(b"an earlier build")
    return out


def test_unknown_platform(dist, bundled_model):
    before = ext.folder_state(dist)
    message = one_sentence_error(ext.run_build("--platform", "linux-x65", "--model", bundled_model, "--out", dist))
    assert "linux-x65" in message and "linux-x64" in message
    assert ext.folder_state(dist) == before


def test_offline_with_an_empty_cache(dist, tmp_path, bundled_model):
    before = ext.folder_state(dist)
    message = one_sentence_error(ext.run_build("--platform", PLATFORM, "--offline", "--cache", tmp_path / "empty",
                                               "--model", bundled_model, "--out", dist))
    assert "--offline" in message and "cache" in message
    assert ext.folder_state(dist) == before


def test_no_network_for_a_wheel_that_is_not_cached(dist, tmp_path, bundled_model):
    before = ext.folder_state(dist)
    message = one_sentence_error(ext.run_build("--platform", PLATFORM, "--cache", tmp_path / "empty",
                                               "--model", bundled_model, "--out", dist, env=ext.no_network_env()))
    assert "could not be reached" in message, message
    assert ext.folder_state(dist) == before


def test_a_missing_model_file(dist, tmp_path):
    before = ext.folder_state(dist)
    missing = tmp_path / "no_such_model.onnx"
    message = one_sentence_error(ext.run_build("--platform", PLATFORM, "--model", missing, "--out", dist,
                                               "--cache", ext.WHEEL_CACHE))
    assert str(missing) in message and "--allow-no-model" in message
    assert ext.folder_state(dist) == before


def test_without_a_trained_model_the_default_build_refuses(tmp_path):
    if build_addon.DEFAULT_MODEL.exists():
        pytest.skip("a trained model is bundled now")
    out = tmp_path / "dist"
    message = one_sentence_error(ext.run_build("--platform", PLATFORM, "--out", out, "--offline"))
    assert "mann_wolf.onnx" in message
    assert not out.exists()


def test_a_file_that_is_not_a_model(dist, tmp_path):
    before = ext.folder_state(dist)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not an onnx file")
    message = one_sentence_error(ext.run_build("--platform", PLATFORM, "--model", junk, "--out", dist,
                                               "--cache", ext.WHEEL_CACHE))
    assert str(junk) in message
    assert ext.folder_state(dist) == before


def test_allow_no_model_bundles_none(built, tmp_path):
    out = tmp_path / "dist"
    result = ext.run_build("--platform", PLATFORM, "--model", tmp_path / "absent.onnx", "--allow-no-model",
                           "--out", out, "--cache", ext.WHEEL_CACHE, "--offline")
    assert result.returncode == 0, result.stderr
    with zipfile.ZipFile(out / ZIP_NAME) as archive:
        assert not [n for n in archive.namelist() if n.startswith("models/")]
    assert "model: none bundled" in result.stdout
    assert validate(out / ZIP_NAME) == 0


def test_one_failing_platform_writes_no_zip_at_all(built, dist, tmp_path, bundled_model):
    """linux-x64's wheels are cached, windows-x64's are not: offline, neither zip is written."""
    cache = tmp_path / "cache"
    (cache / PLATFORM).mkdir(parents=True)
    for wheel in (ext.WHEEL_CACHE / PLATFORM).glob(f"onnxruntime-{PIN}-*.whl"):
        (cache / PLATFORM / wheel.name).symlink_to(wheel)
    before = ext.folder_state(dist)
    message = one_sentence_error(ext.run_build("--platform", PLATFORM, "windows-x64", "--offline", "--cache", cache,
                                               "--model", bundled_model, "--out", dist))
    assert "windows-x64" in message
    assert ext.folder_state(dist) == before
