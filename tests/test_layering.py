"""Data flows one way: models -> ocp -> sensing -> controllers -> embedded -> sim / devices ->
runtime -> io / studies / cli / benchmarks (embedded: a controller's step generated as C).

Parses every module's imports and fails on one that points up the chain, and checks that
each kind of code lives in its layer: the closed-loop scenario in sim, the QP of a
receding-horizon step in ocp, file readers in io.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "emsmpc"
LAYERS = [
    "errors", "checks", "codegen", "models", "ocp", "sensing", "controllers", "embedded", "sim",
    "devices", "runtime", "io", "studies", "cli",
]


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
        for word in ("nlpsol", "qpsol", "ipopt", "osqp", "daqp"):
            assert word not in text.lower(), f"{path.name} mentions {word}"


def _defined_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in tree.body if isinstance(n, (ast.ClassDef, ast.FunctionDef))}


def _code_names(path: Path) -> set[str]:
    """Every identifier the code uses (names, attributes, arguments, keywords), not the
    words of its docstrings and comments."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Name):
            out.add(node.id)
        elif isinstance(node, ast.Attribute):
            out.add(node.attr)
        elif isinstance(node, ast.arg):
            out.add(node.arg)
        elif isinstance(node, ast.keyword) and node.arg:
            out.add(node.arg)
    return out


def _modules_of(layer: str) -> list[Path]:
    return sorted((PACKAGE / layer).rglob("*.py"))


def test_the_closed_loop_scenario_lives_in_sim():
    """Problem is the optimal-control problem only: plant mismatch, sensor noise and the
    run's length are sim's (sim/scenario.py)."""
    for path in MODULES:
        names = _defined_names(path)
        for name in ("NoiseCase", "ClosedLoopSettings", "closed_loop", "Plant"):
            if name in names:
                assert path.relative_to(PACKAGE).parts[0] == "sim", (name, path)
    used = _code_names(PACKAGE / "ocp" / "problems.py")
    assert not {n for n in used if "noise" in n.lower() or "closed_loop" in n}, used


QP_BUILDING = {"conic", "qpsol", "jacobian", "hessian", "StageCondenser", "OSQP", "solve_qp",
               "ControlCondenser", "DaqpDense"}


def test_the_qp_of_a_step_lives_in_ocp_and_controllers_build_none():
    """Controllers orchestrate: no QP solver, no derivatives, no condensing in them."""
    for path in _modules_of("controllers"):
        rel = path.relative_to(PACKAGE)
        for name in imports(path):
            top = name.split(".")[0]
            assert top not in ("osqp", "daqp", "qpsolvers", "scipy"), f"{rel} imports {name}"
        if path.name != "estimation.py":  # the EKF's own transition Jacobian
            assert not (_code_names(path) & QP_BUILDING), (rel, _code_names(path) & QP_BUILDING)
    qp = PACKAGE / "ocp" / "qp"
    assert {"RtiQp", "StageCondenser", "StageLinearisation", "OsqpBackend", "ControlCondenser",
            "DaqpDense"} <= set().union(
        *(_defined_names(p) for p in qp.glob("*.py")))


FILE_READING = {"open", "read_text", "read_bytes", "loadtxt", "genfromtxt", "tomllib",
                "tomli", "csv", "write_text"}


def test_file_readers_live_in_io():
    """Models, problems, sensing, controllers and the simulated bench read and write no files: io
    does (codegen's compile cache aside, a layer of its own)."""
    for layer in ("models", "ocp", "sensing", "controllers", "sim"):
        for path in _modules_of(layer):
            names = _code_names(path) | set(imports(path))
            found = names & FILE_READING
            assert not found, f"{path.relative_to(PACKAGE)} reads or writes files: {found}"


def test_sensing_uses_the_model_never_a_controller():
    """IMU inverse kinematics works from the model's forward kinematics; the Measurement
    it produces lives in sensing (controllers re-export it)."""
    assert _modules_of("sensing"), "the sensing layer is empty"
    for path in _modules_of("sensing"):
        for name in imports(path):
            assert not name.startswith(("emsmpc.controllers", "emsmpc.sim")), (path.name, name)
