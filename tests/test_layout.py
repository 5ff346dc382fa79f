"""The house plan is checked, not described: import contracts, no hidden imports, small modules.

1. The import-linter contracts of ``pyproject.toml`` (layers models -> inference -> tracking ->
   experiments -> commands -> cli; tracking's rooms mocap -> observe -> filters -> track /
   evaluate; tracking sees a fitted model only through ``inference.io``, ``inference.mappings``
   and ``models.types``; no cycles between siblings). ``lint-imports`` builds its graph by walking
   the folder of the root package, but our three design-card folders (``models/``,
   ``inference/``, ``tracking/``) are mapped into ``gcmfa`` by setuptools' ``package-dir``; so
   the check runs over a view of the package made of symbolic links, in a subprocess whose
   ``sys.path`` finds that view first.
2. No function-local import of the project's own modules (they hide the import graph from
   readers and from the contracts' intent), except one marked ``# lazy: <why>`` that keeps a heavy
   optional dependency off the import path.
3. No library module over 450 lines, unless the first line of its docstring says why it is longer
   ("longer than 450 lines because ...").
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = {  # the installed name -> its folder in the checkout (pyproject package-dir)
    "gcmfa": ROOT / "gcmfa",
    "gcmfa.models": ROOT / "models",
    "gcmfa.inference": ROOT / "inference",
    "gcmfa.tracking": ROOT / "tracking",
}
MAX_LINES = 450


def _library_files() -> list[Path]:
    return sorted(p for d in PACKAGE_DIRS.values() for p in d.rglob("*.py"))


def _package_view(dest: Path) -> Path:
    """``dest/gcmfa``: links to every entry of ``gcmfa/`` plus the three top-level folders."""
    pkg = dest / "gcmfa"
    pkg.mkdir(parents=True)
    for entry in PACKAGE_DIRS["gcmfa"].iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry)
    for name in ("models", "inference", "tracking"):
        (pkg / name).symlink_to(PACKAGE_DIRS[f"gcmfa.{name}"])
    return dest


def test_import_contracts_hold(tmp_path):
    view = _package_view(tmp_path / "view")
    env = {**os.environ, "PYTHONPATH": str(view)}
    cmd = [sys.executable, "-c", "from importlinter.cli import lint_imports_command; "
           "lint_imports_command()", str(ROOT / "pyproject.toml"), "--no-cache"]
    proc = subprocess.run(cmd, cwd=view, env=env, capture_output=True, text=True, timeout=300)
    assert "Contracts: " in proc.stdout, proc.stdout + proc.stderr
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert " broken" in proc.stdout and "0 broken" in proc.stdout


def test_the_view_is_the_installed_package(tmp_path):
    """The contracts see every module the installed package has (no folder left out)."""
    view = _package_view(tmp_path / "view")
    seen = [f for _, _, files in os.walk(view, followlinks=True) for f in files if f.endswith(".py")]
    assert len(seen) == len(_library_files())


def _project_module(node: ast.AST) -> str | None:
    if isinstance(node, ast.ImportFrom):
        if node.level:
            return "." * node.level + (node.module or "")
        return node.module if (node.module or "").split(".")[0] == "gcmfa" else None
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names if a.name.split(".")[0] == "gcmfa"]
        return names[0] if names else None
    return None


def _local_imports(path: Path) -> list[str]:
    source = path.read_text()
    lines = source.splitlines()
    found = []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            module = _project_module(node)
            if module and "# lazy:" not in lines[node.lineno - 1]:
                found.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {module}")
    return found


@pytest.mark.parametrize("folder", ["gcmfa", "models", "inference", "tracking", "bench"])
def test_no_function_local_imports_of_the_project(folder):
    bad = [hit for p in sorted((ROOT / folder).rglob("*.py")) for hit in _local_imports(p)]
    assert not bad, "\n".join(bad)


def test_modules_are_small():
    long = []
    for p in _library_files():
        n = len(p.read_text().splitlines())
        if n <= MAX_LINES:
            continue
        doc = ast.get_docstring(ast.parse(p.read_text())) or ""
        first = doc.splitlines()[0] if doc else ""
        if "longer than 450 lines because" not in first:
            long.append(f"{p.relative_to(ROOT)}: {n} lines")
    assert not long, "\n".join(long)
