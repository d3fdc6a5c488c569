"""The layout the README's Architecture section promises: arrows one way, no import circle,
files of one job. Read from the sources (pipelines.code's parser), lazy imports included."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pipelines import code

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "datagen", "maskrg", "pushdqn", "pipelines")
MAX_LINES = 450
# What each package may import of the toolkit (pipelines: everything).
MAY_IMPORT = {
    "common": set(),
    "datagen": {"common"},
    "maskrg": {"common"},
    "pushdqn": {"common", "datagen", "maskrg"},
    "pipelines": {"common", "datagen", "maskrg", "pushdqn"},
}
# Third-party packages a package must not import: datagen knows no torch, maskrg no MuJoCo.
MUST_NOT_IMPORT = {
    "common": {"mujoco"},
    "datagen": {"torch", "torchvision"},
    "maskrg": {"mujoco"},
}


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imported_names(path: Path) -> set[str]:
    """Every module name an import statement of the file names (absolute imports)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("package", PACKAGES)
def test_arrows_point_one_way(package):
    for module, path in modules().items():
        if module.split(".")[0] != package:
            continue
        tops = {name.split(".")[0] for name in imported_names(path)}
        toolkit = tops & set(PACKAGES) - {package}
        assert toolkit <= MAY_IMPORT[package], f"{module} imports {toolkit - MAY_IMPORT[package]}"
        forbidden = tops & MUST_NOT_IMPORT.get(package, set())
        assert not forbidden, f"{module} imports {forbidden}"


def test_no_import_circle():
    # Module -> the toolkit modules it imports anywhere in its source; a package's __init__
    # counts as imported by its modules only through explicit imports.
    graph = {m: set(code._all_imports(m)) & set(modules()) for m in modules() if "." in m}
    state: dict[str, str] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for other in sorted(graph.get(module, ())):
            if state.get(other) == "open":
                circle = path[path.index(other) :] + [other] if other in path else [module, other]
                pytest.fail(f"import circle: {' -> '.join(circle)}")
            if other not in state:
                visit(other, [*path, other])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])


def test_files_have_one_job():
    long = {
        str(path.relative_to(ROOT)): n
        for path in modules().values()
        if (n := len(path.read_text("utf-8").splitlines())) > MAX_LINES
    }
    assert not long, f"split these along their seams (at most {MAX_LINES} lines): {long}"
