"""Helpers for test_extension.py: run build_addon.py, and install + bake a built zip in a separate
Blender process whose Python cannot import the test environment's onnxruntime.

The parent side (imported by the tests) needs no bpy. The child side is this file run as a script:

    python -S extension_helpers.py REQUEST.json

with BLENDER_USER_RESOURCES set to a fresh folder. `-S` keeps the test environment's
site-packages off sys.path; the child puts back a copy of it that lacks onnxruntime (symlinks to
every other entry), so the only onnxruntime it can import is the one the extension bundles.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BUILD_SCRIPT = REPO / "build_addon.py"
# Shared with `python build_addon.py` (git-ignored): the wheels are downloaded once per machine.
WHEEL_CACHE = REPO / ".cache" / "wheels"
REPO_ID = "user_default"
EXTENSION_ID = "mann_authoring"
MODULE = f"bl_ext.{REPO_ID}.{EXTENSION_ID}"
HIDDEN = ("onnxruntime",)

# A short path: 3 control points, 2 segments of 1 s.
POINTS = ((0.0, 0.0, 0.0), (0.0, -2.0, 0.0), (1.2, -3.6, 0.0))


# --------------------------------------------------------------------------- parent side

def load_build_module():
    """build_addon.py as a module (it lives at the repository root, not in a package)."""
    import importlib.util
    if "build_addon" in sys.modules:
        return sys.modules["build_addon"]
    spec = importlib.util.spec_from_file_location("build_addon", BUILD_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["build_addon"] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


def folder_state(folder: Path) -> dict:
    """Every file under `folder` (hidden ones too) with its size and modification time."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def no_network_env() -> dict:
    """An environment in which pip has no configuration and only an index that refuses connections."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_")}
    env.update(PIP_CONFIG_FILE=os.devnull, PIP_INDEX_URL="http://127.0.0.1:9/simple/", PIP_RETRIES="0",
               PIP_TIMEOUT="5")
    return env


def run_build(*args, env=None, timeout=900) -> subprocess.CompletedProcess:
    """build_addon.py with this Python, output captured."""
    return subprocess.run([sys.executable, str(BUILD_SCRIPT), *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def site_without_onnxruntime(folder: Path) -> Path:
    """A folder of symlinks to every entry of this environment's site-packages except onnxruntime."""
    site = Path(sysconfig.get_paths()["purelib"])
    folder.mkdir(parents=True, exist_ok=True)
    for entry in sorted(site.iterdir()):
        name = entry.name.lower()
        if name.startswith(HIDDEN) or name.endswith(".pth"):
            continue
        (folder / entry.name).symlink_to(entry)
    return folder


def child_command(request_file: Path) -> list[str]:
    """How to start the child: this Python with -S (the bpy module), or, when the tests run inside
    a Blender binary, that binary in background mode (its Python never sees the test environment)."""
    script = str(Path(__file__).resolve())
    binary = ""
    if "bpy" in sys.modules:
        binary = sys.modules["bpy"].app.binary_path
    if binary:
        return [binary, "-b", "--factory-startup", "--python-exit-code", "1", "--python", script,
                "--", str(request_file)]
    return [sys.executable, "-S", script, str(request_file)]


def run_in_blender(request: dict, work: Path, timeout=600) -> tuple[dict, subprocess.CompletedProcess]:
    """Run the child side with `request` in a fresh Blender user folder under `work`; returns its
    JSON result and the finished process (whose stdout holds Blender's printed reports)."""
    work.mkdir(parents=True, exist_ok=True)
    request = {**request, "site": str(site_without_onnxruntime(work / "site")),
               "result": str(work / "result.json")}
    request_file = work / "request.json"
    request_file.write_text(json.dumps(request))
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["BLENDER_USER_RESOURCES"] = str(work / "blender-user")
    env["OPENBLAS_NUM_THREADS"] = "1"  # a small machine: one BLAS thread is faster and polite
    proc = subprocess.run(child_command(request_file), cwd=work, env=env, capture_output=True, text=True,
                          timeout=timeout)
    result_file = work / "result.json"
    if proc.returncode != 0 or not result_file.exists():
        raise AssertionError(f"the Blender child failed (exit {proc.returncode}):\n"
                             f"--- stdout\n{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-6000:]}")
    result = json.loads(result_file.read_text())
    result["reports"] = bake_reports(proc.stdout)
    return result, proc


BAKE_MARK = "=== mann bake "


def bake_reports(stdout: str) -> list[list[str]]:
    """Blender's printed operator reports ("Warning: ...", "Info: ..."), one list per bake."""
    bakes = []
    for line in stdout.splitlines():
        if line.startswith(BAKE_MARK):
            bakes.append([])
        elif bakes and line.split(":", 1)[0] in ("Info", "Warning", "Error"):
            bakes[-1].append(line.strip())
    return bakes


# --------------------------------------------------------------------------- child side

class _HideModules:
    """A meta-path finder that makes `import onnxruntime` fail, as on a platform without the wheel."""

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in HIDDEN:
            raise ImportError(f"{name} is hidden by the test")
        return None


def _flush() -> None:
    """Flush Python's and C's stdout, so Blender's printed reports stay in order with ours."""
    sys.stdout.flush()
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def _child(request_path: str) -> None:
    request = json.loads(Path(request_path).read_text())
    inside_blender_binary = "bpy" in sys.modules
    if not inside_blender_binary:
        sys.path.append(request["site"])  # the test environment without onnxruntime
    import importlib.util
    result = {"onnxruntime_in_test_env": importlib.util.find_spec("onnxruntime") is not None}
    if request.get("hide_onnxruntime"):
        sys.meta_path.insert(0, _HideModules())

    import bpy  # noqa: E402  (after BLENDER_USER_RESOURCES and sys.path are set)
    from bl_pkg.bl_extension_cli import cli_extension_handler

    zip_path = request["zip"]
    result["validate_rc"] = cli_extension_handler(["validate", zip_path])
    result["install_rc"] = cli_extension_handler(["install-file", "-r", REPO_ID, "-e", zip_path])
    result["enabled"] = MODULE in bpy.context.preferences.addons
    package = sys.modules.get(MODULE)
    result["package_file"] = getattr(package, "__file__", None)
    extensions = Path(bpy.utils.user_resource("EXTENSIONS"))
    result["extensions_dir"] = str(extensions)
    result["site_packages"] = str(extensions / ".local" / "lib" / "python{}.{}".format(*sys.version_info[:2])
                                  / "site-packages")
    if not result["enabled"]:
        _write(request, result)
        return

    import numpy as np
    engine_cache = sys.modules[f"{MODULE}.preferences"]
    for obj in list(bpy.data.objects):  # the default cube, camera and light (factory settings would
        bpy.data.objects.remove(obj)     # also reset the preferences, disabling the extension)
    scene = bpy.context.scene
    assert bpy.ops.mann.add_wolf() == {"FINISHED"}
    wolf = bpy.context.active_object
    for location in request.get("points", POINTS):
        assert bpy.ops.mann.add_control_point(location=location) == {"FINISHED"}
    result["bakes"] = []
    for i in range(int(request.get("bakes", 1))):
        bpy.context.view_layer.objects.active = wolf
        _flush()
        print(f"{BAKE_MARK}{i + 1}")
        _flush()
        result["bakes"].append(sorted(bpy.ops.mann.bake()))
        _flush()

    ort = sys.modules.get("onnxruntime")
    result["onnxruntime_file"] = getattr(ort, "__file__", None)
    result["onnxruntime_version"] = getattr(ort, "__version__", None)
    engines = list(engine_cache._ENGINES.values())
    result["engines"] = [{"backend": e.backend, "path": e.path, "stand_in": e.is_stand_in, "notice": n}
                         for e, n in engines]

    from bpy_extras.anim_utils import action_get_channelbag_for_slot
    animation = wolf.animation_data
    action = animation.action if animation else None
    result["action"] = action.name if action else None
    curves = {}
    if action is not None:
        channelbag = action_get_channelbag_for_slot(action, animation.action_slot)
        for fc in channelbag.fcurves:
            co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            curves[f"{fc.data_path}[{fc.array_index}]"] = co.reshape(-1, 2)
    heads = []
    for frame in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(frame)
        heads.append([tuple(wolf.matrix_world @ b.head) for b in wolf.pose.bones])
    result["frames"] = [scene.frame_start, scene.frame_end]
    result["keys"] = int(sum(len(c) for c in curves.values()))
    np.savez(request["poses"], heads=np.array(heads, dtype=np.float64),
             **{f"curve{i}": c for i, c in enumerate(curves.values())}, names=np.array(list(curves)))
    _write(request, result)


def _write(request: dict, result: dict) -> None:
    Path(request["result"]).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    _child(sys.argv[sys.argv.index("--") + 1] if "--" in sys.argv else sys.argv[1])
    _flush()
    if "bpy" not in sys.modules or not sys.modules["bpy"].app.binary_path:
        os._exit(0)  # the bpy module: skip its atexit teardown (nothing to save, and it is slow)
