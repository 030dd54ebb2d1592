"""Data flows one way: models -> ocp -> controllers -> sim -> io / cli / benchmarks.

Parses every module's imports and fails on one that points up the chain.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "emsmpc"
LAYERS = ["errors", "codegen", "models", "ocp", "controllers", "sim", "io", "cli"]


def layer_of(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "emsmpc" or len(parts) < 2:
        return None
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else None


def imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def test_there_are_modules_to_check():
    assert len(MODULES) > 10


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_import_points_up_the_chain(path):
    rel = path.relative_to(PACKAGE)
    own = LAYERS.index(rel.parts[0].removesuffix(".py"))
    for name in imports(path):
        other = layer_of(name)
        if other is not None:
            assert other <= own, f"{rel} imports {name}, a layer above it"


def test_models_know_nothing_of_solvers():
    for path in (PACKAGE / "models").rglob("*.py"):
        text = path.read_text()
        for word in ("nlpsol", "qpsol", "ipopt", "osqp"):
            assert word not in text.lower(), f"{path.name} mentions {word}"
