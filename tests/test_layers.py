"""The house rules of the import graph, checked on the source (an AST walk of our own files).

The folders are layers (docs/design.md, "Layout"): the world (``sim/``) below the decisions
(``agents/``) below the runtime, and inside ``runtime/`` the config, the bus, telemetry, the
episode runners, the role processes, the lab, the operator's tools, the mode dispatcher and
the CLI on top. An import is an arrow whether it stands at the top of a module or inside a
function (a lazy import is still a dependency); an import under ``if TYPE_CHECKING:`` is not
(it never runs), which is how ``agents`` names the run config's type without importing it.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"sim": "swarmrt.sim", "agents": "swarmrt.agents", "runtime": "swarmrt.runtime"}

LAYERS = [
    "swarmrt.sim",
    "swarmrt.agents",
    "swarmrt.runtime.files",
    "swarmrt.runtime.bus",
    "swarmrt.runtime.config",
    "swarmrt.runtime.progress",
    "swarmrt.runtime.interrupt",
    "swarmrt.runtime.telemetry",
    "swarmrt.runtime.episode",
    "swarmrt.runtime.roles",
    "swarmrt.runtime.lab",
    "swarmrt.runtime.learn",
    "swarmrt.runtime.ops",
    "swarmrt.runtime.run",
    "swarmrt.runtime.cli",
]
"""Lowest first. A module may import its own layer and the layers below it, never above."""

ONLY_IMPORTED_BY = {
    "zenoh": ("swarmrt.runtime.bus",),
    "rerun": ("swarmrt.runtime.telemetry",),
    "rerun_cli": ("swarmrt.runtime.telemetry",),
    "torch": ("swarmrt.runtime.learn",),
}
"""Third-party packages that only one part of the tree may import."""


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    parts[0] = FOLDERS[parts[0]]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports(path: Path) -> list[tuple[str, int]]:
    """(imported module, line) of every import that runs, absolute or resolved from relative."""
    tree = ast.parse(path.read_text(), str(path))
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((target, node.lineno))
            for alias in node.names:  # `from pkg import module` is an arrow to the module
                found.append((f"{target}.{alias.name}", node.lineno))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def source_files() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py"))


@pytest.fixture(scope="module")
def graph() -> dict[str, dict[str, int]]:
    """Our module -> {our module it imports: line}."""
    ours = {module_name(p): p for p in source_files()}
    edges: dict[str, dict[str, int]] = {}
    for name, path in ours.items():
        edges[name] = {t: line for t, line in imports(path) if t in ours and t != name}
    return edges


def layer_of(module: str) -> int:
    for i, layer in enumerate(LAYERS):
        if module == layer or module.startswith(layer + "."):
            return i
    raise AssertionError(f"{module} belongs to no layer: add it to LAYERS in {__file__}")


def test_every_module_belongs_to_a_layer(graph):
    for module in graph:
        if module != "swarmrt.runtime":
            layer_of(module)


def test_no_import_reaches_up_a_layer(graph):
    wrong = [f"{a} imports {b} (line {line})"
             for a, targets in graph.items() if a != "swarmrt.runtime"
             for b, line in targets.items()
             if b != "swarmrt.runtime" and layer_of(b) > layer_of(a)]
    assert not wrong, "imports against the layers:\n" + "\n".join(wrong)


def test_no_import_cycle(graph):
    """No circle of modules importing each other, however long (lazy imports included)."""
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def dfs(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in graph.get(node, {}):
            if state.get(nxt) == 1:
                cycles.append([*stack[stack.index(nxt):], nxt])
            elif nxt not in state:
                dfs(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            dfs(node)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_nothing_imports_the_cli(graph):
    users = [a for a, targets in graph.items() if not a.startswith("swarmrt.runtime.cli")
             and any(t.startswith("swarmrt.runtime.cli") for t in targets)]
    assert not users, f"the CLI is the top of the tree, but {users} import it"


@pytest.mark.parametrize("package", sorted(ONLY_IMPORTED_BY))
def test_third_party_packages_stay_in_their_room(package):
    allowed = ONLY_IMPORTED_BY[package]
    wrong = []
    for path in source_files():
        me = module_name(path)
        for target, line in imports(path):
            if (target == package or target.startswith(package + ".")) \
                    and not me.startswith(allowed):
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
    assert not wrong, f"only {', '.join(allowed)} may import {package}:\n" + "\n".join(wrong)


@pytest.mark.parametrize("folder", ["sim", "agents", "runtime", "tests", "bench"])
def test_no_bare_top_level_names(folder):
    """Everything is imported as swarmrt.*: a bare ``import runtime`` would pick up whatever
    folder of that name the current directory has."""
    wrong = [f"{p.relative_to(ROOT)}:{line} imports {t}"
             for p in sorted((ROOT / folder).rglob("*.py"))
             for t, line in imports_any(p) if t.split(".")[0] in FOLDERS]
    assert not wrong, "\n".join(wrong)


def imports_any(path: Path) -> list[tuple[str, int]]:
    """Absolute imports of any file (tests and benchmarks are outside the namespace)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.append((node.module, node.lineno))
    return out


def test_the_layer_rules_are_seen_by_this_test(graph):
    """The walk itself: it must see known arrows, lazy and type-only alike."""
    assert "swarmrt.runtime.bus.transport" in graph["swarmrt.runtime.bus.node"]
    assert "swarmrt.runtime.roles.launcher" in graph["swarmrt.runtime.run"]  # a lazy import
    assert "swarmrt.runtime.config" not in graph["swarmrt.agents.roles"]  # type-only
    assert "swarmrt.agents.params" in graph["swarmrt.runtime.config"]


def test_every_package_is_listed_for_the_wheel():
    """setuptools cannot discover mapped subpackages: pyproject.toml lists them, and the
    data-only folders whose files are package data (setuptools warns at every install about
    an importable folder it was not told of)."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(setuptools["packages"])
    code = {module_name(p) for p in source_files() if p.name == "__init__.py"}
    data_only = listed - code
    assert code <= listed, f"missing from pyproject.toml: {sorted(code - listed)}"
    unexplained = data_only - set(setuptools["package-data"])
    assert not unexplained, f"listed but neither code nor package data: {sorted(unexplained)}"
    for name in data_only:
        parent, leaf = name.rsplit(".", 1)
        folder = ROOT / setuptools["package-dir"][parent] / leaf
        assert folder.is_dir() and not list(folder.glob("*.py")), f"{name}: {folder}"
