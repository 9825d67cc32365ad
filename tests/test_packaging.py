"""What the package is made of: every module it imports is a declared dependency (and only
the tests' are test dependencies), modules use each other's public names only and import
each other in no cycle, and the built-in plants are one list."""

from __future__ import annotations

import ast
import importlib
import importlib.metadata
import sys
import tomllib
from pathlib import Path

from pilead_fmi import build, builtin

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pilead_fmi"


def _imports(path: Path) -> list[ast.ImportFrom | ast.Import]:
    return [n for n in ast.walk(ast.parse(path.read_text()))
            if isinstance(n, ast.Import | ast.ImportFrom)]


def _requirement_names(specs: list[str]) -> set[str]:
    names = set()
    for spec in specs:
        name = spec.split(";")[0].split("[")[0]
        for op in "<>=!~ ":
            name = name.split(op)[0]
        names.add(name.strip().lower().replace("_", "-"))
    return names


def test_every_third_party_import_is_declared():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    runtime = _requirement_names(project["dependencies"])
    extras = {k: _requirement_names(v) for k, v in project["optional-dependencies"].items()}
    dists = importlib.metadata.packages_distributions()
    imported = set()
    for path in PACKAGE.rglob("*.py"):
        for node in _imports(path):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if node.module and not node.level else [])
            imported |= {n.split(".")[0] for n in names}
    third_party = imported - set(sys.stdlib_module_names) - {"pilead_fmi"}
    needed = {dists[m][0].lower().replace("_", "-") for m in third_party}
    # dask.distributed is the batch extra's, imported only where --scheduler asks for it;
    # plotly the report extra's, imported only to draw report.html's interactive plots
    assert needed - runtime == {"distributed", "plotly"} and "dask" in extras["batch"]
    assert "plotly" in extras["report"]
    assert {"zstandard", "lz4"} <= needed & runtime  # record/ compresses chunks itself
    assert "mcap-ros1-support" not in runtime and "mcap-ros1-support" in extras["test"]


def test_modules_use_each_others_public_names_only():
    private = [f"{path.relative_to(ROOT)}: from {'.' * node.level}{node.module} import "
               f"{alias.name}"
               for path in PACKAGE.rglob("*.py") for node in _imports(path)
               if isinstance(node, ast.ImportFrom) and node.level
               for alias in node.names
               if alias.name.startswith("_") and not alias.name.startswith("__")]
    assert private == []


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(p): p for p in PACKAGE.rglob("*.py")}


def _run_time_imports(name: str) -> set[str]:
    """The package's modules that ``name`` imports when it runs: at its top and inside its
    functions (where a deferred import still closes a cycle once called), not under
    ``if TYPE_CHECKING:``. A name taken from a package with lazy exports (``from pilead_fmi
    import tune``) imports the module that holds it."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and getattr(child.test, "id", getattr(
                    child.test, "attr", None)) == "TYPE_CHECKING":
                child = ast.Module(body=child.orelse, type_ignores=[])
            elif isinstance(child, ast.Import):
                found.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = package.split(".")[:len(package.split(".")) - child.level + 1]
                    base = ".".join(up + ([child.module] if child.module else []))
                lazy = getattr(importlib.import_module(base), "_EXPORTS", {}) \
                    if base in MODULES and MODULES[base].name == "__init__.py" else {}
                for a in child.names:
                    sub = f"{base}.{a.name}"
                    found.add(sub if sub in MODULES else
                              f"{base}.{lazy[a.name]}" if a.name in lazy else base)
            visit(child)

    visit(ast.parse(path.read_text()))
    return {m for m in found if m in MODULES and m != name}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Depth first: a module met again on the current path closes a cycle."""
    cycles: list[list[str]] = []
    done: set[str] = set()

    def walk(m: str, path: list[str]) -> None:
        if m in path:
            cycles.append(path[path.index(m):] + [m])
        elif m not in done:
            for n in sorted(graph[m]):
                walk(n, [*path, m])
            done.add(m)

    for start in sorted(graph):
        walk(start, [])
    return cycles


def test_no_module_imports_another_in_a_cycle():
    """api -> runners -> replay -> api was one (runners imported replay in a function): each
    module can be read, and loaded, after the ones it uses."""
    graph = {m: _run_time_imports(m) for m in MODULES}
    assert "pilead_fmi.session" in graph["pilead_fmi.runners"]  # the walk sees imports
    assert "pilead_fmi.api" in graph["pilead_fmi.batch.scenario"]  # and lazy exports
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert _cycles(graph) == []


def test_the_built_in_plants_are_one_list():
    assert build.BUILTIN_MODELS is builtin.MODELS and tuple(builtin.PROFILES) == builtin.MODELS
    for model in builtin.MODELS:
        assert (build.model_dir(model) / "model.c").is_file()
