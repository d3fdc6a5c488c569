"""The code a stage runs, found from its imports, and its version for the fingerprint.

A stage's code is its entry function, every toolkit module that function imports (at the top of
its module or inside the function, and inside the module's functions it calls), and, from each
of those modules, everything they import in turn, lazily or not. Only toolkit packages are
followed (`TOOLKIT_PACKAGES`); third-party code is versioned by the stage's `packages`.

So an edit to a module a stage runs makes a new run of it, and an edit anywhere else (say, to
the evaluation report) keeps a trained model. Nothing is imported to find the closure: sources
are parsed, which also sees imports inside functions that a run might only reach later.
"""

from __future__ import annotations

import ast
import importlib.metadata
import importlib.util
from dataclasses import dataclass
from pathlib import Path

from common.files import file_sha256
from pipelines.errors import StageError

DIST_NAME = "push-to-see"
# The packages whose modules a fingerprint follows. `pipelines` is the stage framework: only the
# entry module of a stage that lives there counts, not the runner, cache and config machinery.
TOOLKIT_PACKAGES = ("common", "datagen", "maskrg", "pushdqn")


@dataclass(frozen=True)
class _Parsed:
    # What one source file imports: its module level, each top-level function, and which
    # top-level functions each function calls by name.
    module_imports: frozenset[str]
    function_imports: dict[str, frozenset[str]]
    function_calls: dict[str, frozenset[str]]


# path -> ((mtime_ns, size), parsed): re-parsed when the file changes, so a long-lived process
# (a test session, a notebook) sees edits.
_PARSED: dict[Path, tuple[tuple[int, int], _Parsed]] = {}


def _package_root(top: str) -> Path | None:
    # find_spec of a top-level name locates it without importing it (a dotted name would import
    # its parents, torch included: parsing must stay cheap).
    spec = importlib.util.find_spec(top)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def _source_of(module: str) -> Path | None:
    top, *rest = module.split(".")
    root = _package_root(top)
    if root is None:
        return None
    base = root.joinpath(*rest)
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


def module_path(module: str) -> Path:
    """The source file of a toolkit module (a package's __init__.py for a package)."""
    path = _source_of(module)
    if path is None:
        raise StageError(f"module '{module}' cannot be found; is the toolkit installed?")
    return path


def _is_module(name: str) -> bool:
    return _source_of(name) is not None


def _imported_modules(node: ast.Import | ast.ImportFrom, package: str) -> set[str]:
    """The toolkit modules one import statement loads."""
    if isinstance(node, ast.Import):
        names = {alias.name for alias in node.names}
    else:
        base = node.module or ""
        if node.level:  # relative: resolve against the importing module's package
            parts = package.split(".")[: len(package.split(".")) - node.level + 1]
            base = ".".join([*parts, *([base] if base else [])])
        # `from maskrg import cocoeval` loads a module; `from maskrg.model import build` a name.
        names = {base} | {f"{base}.{alias.name}" for alias in node.names}
    followed = {n for n in names if n.split(".")[0] in TOOLKIT_PACKAGES}
    return {n for n in followed if _is_module(n)}


def _imports_in(node: ast.AST, package: str) -> frozenset[str]:
    found: set[str] = set()
    for child in ast.walk(node):
        if isinstance(child, ast.Import | ast.ImportFrom):
            found |= _imported_modules(child, package)
    return frozenset(found)


def _parse(path: Path, package: str) -> _Parsed:
    stat = path.stat()
    key = (stat.st_mtime_ns, stat.st_size)
    cached = _PARSED.get(path)
    if cached is not None and cached[0] == key:
        return cached[1]
    tree = ast.parse(path.read_text("utf-8"), filename=str(path))
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    module_level: set[str] = set()
    for statement in tree.body:
        if not isinstance(statement, ast.FunctionDef):  # classes' methods count as module code
            module_level |= _imports_in(statement, package)
    calls = {
        name: frozenset(
            c.func.id
            for c in ast.walk(fn)
            if isinstance(c, ast.Call) and isinstance(c.func, ast.Name) and c.func.id in functions
        )
        for name, fn in functions.items()
    }
    parsed = _Parsed(
        frozenset(module_level),
        {name: _imports_in(fn, package) for name, fn in functions.items()},
        calls,
    )
    _PARSED[path] = (key, parsed)
    return parsed


def _package_of(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _all_imports(module: str) -> frozenset[str]:
    path = module_path(module)
    parsed = _parse(path, _package_of(module, path))
    return parsed.module_imports.union(*parsed.function_imports.values())


def _entry_imports(module: str, function: str) -> frozenset[str]:
    """What an entry function can import: its module's top level, the function, and the
    module's functions it calls (transitively)."""
    path = module_path(module)
    parsed = _parse(path, _package_of(module, path))
    if function not in parsed.function_imports:
        raise StageError(f"entry '{module}:{function}' names no top-level function of {path}")
    found, todo, seen = set(parsed.module_imports), [function], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        found |= parsed.function_imports[name]
        todo.extend(parsed.function_calls[name])
    return frozenset(found)


def _with_parents(module: str) -> set[str]:
    # Importing a.b.c runs a/__init__.py and a/b/__init__.py first.
    parts = module.split(".")
    return {".".join(parts[: i + 1]) for i in range(len(parts))}


def entry_closure(entry: str) -> list[str]:
    """Every toolkit module the stage entry "module:function" runs, sorted."""
    module, _, function = entry.partition(":")
    seen = _with_parents(module)
    todo = list(_entry_imports(module, function))
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen |= _with_parents(name)
        todo.extend(_all_imports(name))
    # Parent packages of the entry module count, the framework around it does not.
    return sorted(m for m in seen if m.split(".")[0] in TOOLKIT_PACKAGES or m == module)


def toolkit_version() -> str:
    try:
        return importlib.metadata.version(DIST_NAME)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def code_version(entry: str) -> dict[str, str]:
    """{module: sha256 of its source} for every module the entry runs, plus the toolkit's
    version: what a stage's fingerprint and lock record as its code."""
    versions = {"toolkit": toolkit_version()}
    for module in entry_closure(entry):
        versions[module] = file_sha256(module_path(module))
    return versions
