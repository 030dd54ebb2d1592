"""An optimal-control :class:`~emsmpc.ocp.solution.Solution` as files.

    paths = write_solution(solution, "out/")      # {"npz": .../solution.npz, "summary": ...}
    arrays = read_solution_npz(paths["npz"])      # name -> array

``solution.npz`` holds every array of the Solution under its field name (``t``, ``x``,
``u``, ``q``, ``qd``, ``a``, ``fit`` when fatigue is modelled, ``q_ref``, ``qd_ref``,
``tau_muscle``, ``tau_passive``, ``tau_seat``, ``tau_gravity`` (gravity's torque -g(q);
absent when the Solution has none, as in files written before it), ``q_min``,
``q_max``, ``w``, ``lam_g``, ``lam_w``), the labels ``joint_names``, ``group_names`` and
``x_names`` (the columns of x), and ``units``: a JSON string mapping each array name to
its unit (rad, rad/s, N m, s, 1). Shapes: node arrays (N+1, ...), ``u`` (N, nu), held
on [t_k, t_{k+1}). Everything is plain numeric or unicode data: ``np.load`` needs no
``allow_pickle``.

``summary.json`` is :meth:`Solution.summary` plus ``units``, ``description`` (the
problem's one line) and any extra entries the caller passes (the CLI adds the subject
and the exercise file). Non-finite numbers (a failed solve's objective) are written as
null, so the file is strict JSON.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.ocp.solution import Solution

#: The Solution's array fields, in the order written.
SOLUTION_ARRAYS: tuple[str, ...] = (
    "t", "x", "u", "q", "qd", "a", "fit", "q_ref", "qd_ref", "tau_muscle", "tau_passive",
    "tau_seat", "tau_gravity", "q_min", "q_max", "w", "lam_g", "lam_w",
)
#: Arrays left out of the file when they are empty (an old Solution without them).
_OPTIONAL_ARRAYS: tuple[str, ...] = ("fit", "tau_gravity")
#: Unit of each array ("1" dimensionless; "mixed" columns have their own units, see x_names).
SOLUTION_UNITS: dict[str, str] = {
    "t": "s",
    "x": "mixed: q rad, qd rad/s, a 1, fit 1 (columns named by x_names)",
    "u": "1",
    "q": "rad",
    "qd": "rad/s",
    "a": "1",
    "fit": "1",
    "q_ref": "rad",
    "qd_ref": "rad/s",
    "tau_muscle": "N m",
    "tau_passive": "N m",
    "tau_seat": "N m",
    "tau_gravity": "N m",
    "q_min": "rad",
    "q_max": "rad",
    "w": "mixed: the NLP's decision vector (solver order)",
    "lam_g": "mixed: constraint multipliers",
    "lam_w": "mixed: bound multipliers",
    "joint_names": "label",
    "group_names": "label",
    "x_names": "label",
}
NPZ_NAME = "solution.npz"
SUMMARY_NAME = "summary.json"


def state_names(solution: Solution) -> tuple[str, ...]:
    """Labels of the columns of ``solution.x``: q, qd, a (and fit) blocks."""
    names = [*solution.joint_names, *(f"{j}_rate" for j in solution.joint_names)]
    names += [f"a_{g}" for g in solution.group_names]
    if solution.fit is not None:
        names += [f"fit_{g}" for g in solution.group_names]
    return tuple(names)


def solution_arrays(solution: Solution) -> dict[str, np.ndarray]:
    """Every array of ``solution`` by name, the labels, and ``units`` (a JSON string)."""
    out: dict[str, np.ndarray] = {}
    for name in SOLUTION_ARRAYS:
        if _present(solution, name):
            out[name] = np.asarray(getattr(solution, name), dtype=float)
    out["joint_names"] = np.array(solution.joint_names, dtype=str)
    out["group_names"] = np.array(solution.group_names, dtype=str)
    out["x_names"] = np.array(state_names(solution), dtype=str)
    units = {k: SOLUTION_UNITS[k] for k in out}
    out["units"] = np.array(json.dumps(units))
    return out


def _present(solution: Solution, name: str) -> bool:
    """Whether the array ``name`` is written for ``solution`` (optional ones when set)."""
    value = getattr(solution, name, None)
    return value is not None and not (name in _OPTIONAL_ARRAYS and np.size(value) == 0)


def _strict(value: Any) -> Any:
    """``value`` with NaN/inf replaced by None and numpy scalars made plain (strict JSON)."""
    if isinstance(value, Mapping):
        return {str(k): _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def solution_summary(
    solution: Solution, description: str = "", extra: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """:meth:`Solution.summary` with ``units``, ``description`` and ``extra``; strict JSON."""
    d: dict[str, Any] = dict(solution.summary())
    d["description"] = description
    d["joint_names"] = list(solution.joint_names)
    d["group_names"] = list(solution.group_names)
    d["units"] = {
        "arrays": {k: v for k, v in SOLUTION_UNITS.items()
                   if k in SOLUTION_ARRAYS and _present(solution, k)},
        "summary": "in the key names: _deg deg, _s s; cost_terms and objective "
                   "dimensionless (angles in rad inside the cost)",
    }
    if extra:
        d.update(extra)
    return _strict(d)


def write_solution(
    solution: Solution,
    out_dir: str | Path,
    *,
    description: str = "",
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Write ``solution.npz`` and ``summary.json`` into ``out_dir`` (created).

    Args:
        solution: the solve's result (complete whether it succeeded or not).
        out_dir: the directory.
        description: the problem's one-line description, for summary.json.
        extra: further JSON-ready entries for summary.json (e.g. the subject).

    Returns:
        {"npz": path, "summary": path}.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    npz = out / NPZ_NAME
    write_npz(npz, solution_arrays(solution))
    summary = out / SUMMARY_NAME
    summary.write_text(
        json.dumps(solution_summary(solution, description, extra), indent=1, allow_nan=False)
        + "\n"
    )
    return {"npz": npz, "summary": summary}


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Compressed ``.npz`` at exactly ``path`` (np.savez appends ".npz" to a str name)."""
    with path.open("wb") as fh:
        np.savez_compressed(fh, **arrays)


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of an emsmpc ``.npz`` (solution or trace) by name; ``units`` stays a
    0-d JSON string."""
    with np.load(Path(path), allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


read_solution_npz = read_npz


__all__ = [
    "NPZ_NAME",
    "SOLUTION_ARRAYS",
    "SOLUTION_UNITS",
    "SUMMARY_NAME",
    "read_npz",
    "read_solution_npz",
    "solution_arrays",
    "solution_summary",
    "state_names",
    "write_npz",
    "write_solution",
]
