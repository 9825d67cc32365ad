"""What the package is made of: every module it imports is a declared dependency (and only
the tests' are test dependencies), modules use each other's public names only, and the
built-in plants are one list."""

from __future__ import annotations

import ast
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
    # dask.distributed is the batch extra's, imported only where --scheduler asks for it
    assert needed - runtime == {"distributed"} and "dask" in extras["batch"]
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


def test_the_built_in_plants_are_one_list():
    assert build.BUILTIN_MODELS is builtin.MODELS and tuple(builtin.PROFILES) == builtin.MODELS
    for model in builtin.MODELS:
        assert (build.model_dir(model) / "model.c").is_file()
