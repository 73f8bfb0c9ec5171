"""Dependencies point one way: fitting.app → fitting → diffrast (diffrast's public API only)."""

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _imports(folder: str):
    """`(file, imported module)` for every import statement under `folder`."""
    for path in sorted((ROOT / folder).rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    yield path, alias.name
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                yield path, node.module
                for alias in node.names:
                    yield path, f"{node.module}.{alias.name}"


def test_diffrast_never_imports_fitting():
    bad = [(p.relative_to(ROOT), m) for p, m in _imports("diffrast")
           if m == "fitting" or m.startswith("fitting.")]
    assert bad == []


def test_the_fitting_library_uses_diffrast_public_api_and_not_the_app():
    bad = []
    for p, m in _imports("fitting"):
        if "app" in p.relative_to(ROOT / "fitting").parts:
            continue
        if m.startswith("fitting.app") or any(part.startswith("_") for part in m.split(".")
                                               if m.startswith("diffrast")):
            bad.append((p.relative_to(ROOT), m))
        if m.startswith("diffrast.") and m.split(".")[1] in ("scene_file", "cli", "io"):
            bad.append((p.relative_to(ROOT), m))  # files and terminals: the app's business
    assert bad == []


def test_importing_the_library_loads_no_application_code():
    code = ("import sys, fitting; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib' "
            "or m.startswith(('fitting.app', 'diffrast.scene_file')) or m == 'diffrast.cli'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    assert out == "[]", out
