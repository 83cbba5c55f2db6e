"""Run pytest inside Blender's Python (the add-on suite needs real Blender).

Two ways, the same script:

    blender -b --factory-startup --python-exit-code 1 --python tests/run_in_blender.py -- [pytest args]
    python tests/run_in_blender.py [pytest args]      # a Python with the bpy module (pip install bpy)

Without test paths among the pytest arguments it runs tests/addon. `--bench [args]` runs tests/addon/bench_bake.py
instead. The exit code is pytest's, except that "no tests collected" (5) is a failure. Run as a
Python script, BLENDER_USER_RESOURCES is pointed at a fresh temporary folder (unless it is already
set) before bpy is imported, so nothing touches the user's Blender configuration; a Blender binary
has chosen its folders before this script runs: use --factory-startup there.
"""
from __future__ import annotations

import os
import runpy
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DEFAULT_ARGS = [str(REPO / "tests" / "addon")]
NO_TESTS_COLLECTED = 5


def main() -> int:
    # A Blender binary has imported bpy before it runs --python scripts; its own options precede `--`.
    inside_blender_binary = "bpy" in sys.modules
    if inside_blender_binary:
        args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    else:
        args = sys.argv[1:]
        if not os.environ.get("BLENDER_USER_RESOURCES"):
            os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="mann-blender-user-")
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))

    try:
        import bpy  # noqa: F401  (after BLENDER_USER_RESOURCES is set)
    except ImportError as exc:
        print(f"error: this Python cannot import bpy ({exc}); install it with 'pip install bpy==5.0.1' "
              "or run this script inside Blender.", file=sys.stderr)
        return 1

    if args[:1] == ["--bench"]:
        sys.argv = [str(REPO / "tests" / "addon" / "bench_bake.py")] + args[1:]
        runpy.run_path(sys.argv[0], run_name="__main__")
        return 0

    try:
        import pytest
    except ImportError:
        print("error: pytest is not importable in this Python. Inside a Blender binary either install it "
              "into Blender's Python (blender -b --python-expr \"import ensurepip, subprocess, sys; "
              "ensurepip.bootstrap(); subprocess.check_call([sys.executable, '-m', 'pip', 'install', "
              "'pytest==9.2.0'])\") or add a site-packages that has it: PYTHONPATH=... blender "
              "--python-use-system-env -b ...", file=sys.stderr)
        return 1

    if not any(Path(a.split("::")[0]).exists() for a in args if not a.startswith("-")):
        args = args + DEFAULT_ARGS  # options only: still run the add-on suite, not pyproject's testpaths
    code = int(pytest.main(args))
    if code == NO_TESTS_COLLECTED:
        print("error: pytest collected no tests; that is a failure here.", file=sys.stderr)
        return 1
    return code


if __name__ == "__main__":
    as_script = "bpy" not in sys.modules  # the bpy module, not a Blender binary running this script
    status = main()
    if as_script:
        # The bpy module's exit teardown can deadlock (bpy 4.5: its delayed file-close thread still
        # waits on the condition variable its global state destroys); pytest is done, so skip it.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)
