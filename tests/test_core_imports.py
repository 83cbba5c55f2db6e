"""blender_addon/core is the run time only: pure Python and numpy, shipped in the zip.

It must import neither the trainer (development tools, not shipped), matplotlib (not in
Blender), torch, nor bpy (the core runs without Blender), anywhere: module level or inside
functions, absolute or relative.
"""
from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "blender_addon" / "core"
FORBIDDEN = ("trainer", "matplotlib", "torch", "bpy")


def imported_modules(source: str, module_package: str) -> list[tuple[int, str]]:
    """Every module an import statement names, as an absolute dotted name, with its line."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolved against the importing module's package
                base = module_package.split(".")[:len(module_package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module
            found.append((node.lineno, name))
    return found


def forbidden_imports(directory: Path, package: str) -> list[str]:
    problems = []
    for path in sorted(directory.rglob("*.py")):
        module_package = ".".join([package, *path.relative_to(directory).parent.parts])
        for line, name in imported_modules(path.read_text(encoding="utf-8"), module_package):
            if name.split(".")[0] in FORBIDDEN:
                problems.append(f"{path.relative_to(directory.parent.parent)}:{line} imports {name}")
    return problems


def test_core_imports_nothing_beyond_the_run_time():
    assert forbidden_imports(CORE, "blender_addon.core") == []


def test_the_scan_sees_function_level_and_relative_imports(tmp_path):
    package = tmp_path / "blender_addon" / "core"
    package.mkdir(parents=True)
    (package / "fine.py").write_text("import numpy as np\nfrom . import features\nfrom .features import FPS\n")
    (package / "late.py").write_text("def plot():\n    import matplotlib.pyplot as plt\n")
    (package / "relative.py").write_text("def mocap():\n    from ...trainer import bvh\n")
    (package / "nested.py").write_text("class A:\n    def f(self):\n        from torch import nn\n")
    (package / "blender.py").write_text("if True:\n    import bpy.types\n")
    assert forbidden_imports(package, "blender_addon.core") == [
        "blender_addon/core/blender.py:2 imports bpy.types",
        "blender_addon/core/late.py:2 imports matplotlib.pyplot",
        "blender_addon/core/nested.py:3 imports torch",
        "blender_addon/core/relative.py:2 imports trainer",
    ]
