"""build_addon.py's allow-list: what goes into the zip and what never does (no Blender needed).

The zips' install-and-bake checks run inside Blender (tests/addon/test_extension.py); these build
from a cache of stand-in wheels, so they need neither the network nor bpy.
"""
from __future__ import annotations

import importlib.util
import shutil
import sys
import zipfile
from pathlib import Path

import pytest

from blender_addon.core.model_files import BUNDLED_MODEL_LICENCE

REPO = Path(__file__).resolve().parents[1]
PLATFORM = "linux-x64"


def load_build_module():
    if "build_addon" in sys.modules:
        return sys.modules["build_addon"]
    spec = importlib.util.spec_from_file_location("build_addon", REPO / "build_addon.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["build_addon"] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


build_addon = load_build_module()


@pytest.fixture
def wheel_cache(tmp_path):
    """Stand-in onnxruntime wheels (a zip with onnxruntime/__init__.py) for both Pythons, as the cache holds them."""
    cache = tmp_path / "wheels"
    (cache / PLATFORM).mkdir(parents=True)
    version = build_addon.onnxruntime_version(build_addon.PLATFORMS[PLATFORM], build_addon.onnxruntime_pin())
    for python in build_addon.PYTHON_VERSIONS:
        tag = "cp" + python.replace(".", "")
        with zipfile.ZipFile(cache / PLATFORM / f"onnxruntime-{version}-{tag}-{tag}-manylinux_2_28_x86_64.whl",
                             "w") as wheel:
            wheel.writestr("onnxruntime/__init__.py", "")
    return cache


def names_in_zip(path: Path) -> list[str]:
    with zipfile.ZipFile(path) as archive:
        return archive.namelist()


def test_the_zip_holds_exactly_the_allow_list_the_manifest_the_model_and_its_licence(tmp_path, wheel_cache,
                                                                                     stand_in_model):
    out = tmp_path / "dist"
    assert build_addon.main(["--platform", PLATFORM, "--offline", "--cache", str(wheel_cache), "--model",
                             str(stand_in_model), "--out", str(out), "--quiet"]) == 0
    (zip_path,) = out.iterdir()
    names = names_in_zip(zip_path)
    wheels = [n for n in names if n.startswith("wheels/")]
    assert len(wheels) == 2
    assert sorted(set(names) - set(wheels)) == sorted([*build_addon.ADDON_FILES, "blender_manifest.toml",
                                                      "models/mann_wolf.onnx", "models/LICENCE.txt"])
    with zipfile.ZipFile(zip_path) as archive:
        assert archive.read("models/LICENCE.txt").decode("utf-8") == BUNDLED_MODEL_LICENCE + "\n"


def test_the_allow_list_is_the_run_time_and_the_bpy_layer():
    files = set(build_addon.ADDON_FILES)
    assert "__init__.py" in files and "core/engine.py" in files and "core/io.py" in files
    for development_tool in ("core/evaluation.py", "core/metrics.py"):
        assert development_tool not in files
    # Every listed file exists and imports only listed ones (code_files refuses otherwise).
    code, left_out = build_addon.code_files()
    assert [name for name, _ in code] == sorted(files)
    assert left_out == []


def addon_copy(tmp_path) -> Path:
    copy = tmp_path / "blender_addon"
    shutil.copytree(REPO / "blender_addon", copy, ignore=shutil.ignore_patterns("__pycache__", "models"))
    return copy


def test_a_file_not_on_the_allow_list_stays_out(tmp_path, wheel_cache, stand_in_model):
    copy = addon_copy(tmp_path)
    (copy / "scratch.py").write_text("print('a stray script')\n")
    (copy / "core" / "debug_plots.py").write_text("import matplotlib\n")
    (copy / "notes.txt").write_text("dev notes\n")
    (copy / "core" / "__pycache__").mkdir()
    (copy / "core" / "__pycache__" / "engine.cpython-311.pyc").write_bytes(b"\0")
    (item,) = build_addon.plan([build_addon.PLATFORMS[PLATFORM]], stand_in_model, wheel_cache, offline=True,
                               addon_dir=copy, quiet=True)
    names = [arcname for arcname, _ in item.entries]
    for stray in ("scratch.py", "core/debug_plots.py", "notes.txt", "core/__pycache__/engine.cpython-311.pyc"):
        assert stray not in names
    assert item.skipped == ["core/debug_plots.py", "scratch.py"]  # named in the summary
    assert [n for n in names if not n.startswith(("wheels/", "models/")) and n != "blender_manifest.toml"] == \
        sorted(build_addon.ADDON_FILES)


def test_a_listed_module_importing_an_unlisted_one_is_refused(tmp_path):
    copy = addon_copy(tmp_path)
    (copy / "core" / "helpers.py").write_text("X = 1\n")
    with open(copy / "core" / "io.py", "a") as source:
        source.write("\n\ndef _late():\n    from .helpers import X\n    return X\n")
    with pytest.raises(build_addon.BuildError, match=r"^core/io\.py imports core/helpers\.py, which is not on "
                                                      r"build_addon\.py's ADDON_FILES, so the zip would not work; "
                                                      r"add it to the list\.$"):
        build_addon.code_files(copy)


def test_a_listed_file_that_is_missing_is_refused(tmp_path):
    copy = addon_copy(tmp_path)
    (copy / "core" / "ik.py").unlink()
    with pytest.raises(build_addon.BuildError, match="lacks core/ik.py, which build_addon.py's ADDON_FILES lists"):
        build_addon.code_files(copy)


def test_the_manifest_states_the_model_licence():
    text = (REPO / "blender_addon" / "blender_manifest.toml").read_text(encoding="utf-8")
    comments = " ".join(line.lstrip("# ").strip() for line in text.splitlines() if line.startswith("#"))
    assert BUNDLED_MODEL_LICENCE in comments
