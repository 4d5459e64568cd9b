"""Every function of the lab (runtime/lab) and of Method C's training (runtime/learn) has
type hints: each parameter, and the return of each function (ruff's ANN001, ANN201 and
ANN202; special methods such as ``__init__`` and ``*args`` / ``**kwargs`` are not asked)."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = [ROOT / "runtime" / "lab", ROOT / "runtime" / "learn"]


def _missing(path: Path) -> list[str]:
    out = []
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        where = f"{path.relative_to(ROOT)}:{node.lineno} {node.name}"
        args = [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]
        for i, arg in enumerate(args):
            if i == 0 and arg.arg in ("self", "cls"):
                continue
            if arg.annotation is None:
                out.append(f"{where}: parameter {arg.arg}")
        dunder = node.name.startswith("__") and node.name.endswith("__")
        if node.returns is None and not dunder:
            out.append(f"{where}: return")
    return out


def test_every_function_has_type_hints() -> None:
    missing = [m for package in PACKAGES for path in sorted(package.glob("*.py"))
               for m in _missing(path)]
    assert not missing, "\n".join(missing)


def test_ruff_agrees() -> None:
    ruff = Path(sys.executable).parent / "ruff"
    if not ruff.exists():
        found = shutil.which("ruff")
        if found is None:
            pytest.skip("ruff is not installed")
        ruff = Path(found)
    done = subprocess.run([str(ruff), "check", "--no-cache", "--select",
                           "ANN001,ANN201,ANN202", *map(str, PACKAGES)],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
