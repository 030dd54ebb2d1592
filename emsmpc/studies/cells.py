"""Running one cell of a study, in whatever process it lands, with a per-process cache.

    row = run_cell(cell, out_dir, outputs)      # never raises for the cell's own failure

A cell is one action on one subject, exercise and settings (:class:`~emsmpc.studies.
description.Cell`): ``check`` (:func:`~emsmpc.ocp.reachability.check_reachability`),
``optimize`` (:class:`~emsmpc.ocp.offline.OfflineOptimizer`) or ``simulate``
(:func:`~emsmpc.sim.closed_loop.closed_loop` with an RTI or NMPC controller), as the
commands of the same names. Its row (:func:`run_cell`'s result) holds its inputs, a
status and its figures; it is written to ``out/cells/<key>/row.json`` atomically (a
temporary file renamed), after the cell's own files, so a cell whose process dies
leaves no row and is run again on resume.

Status: "ok" (reachable, the solver succeeded, the loop ran as designed); "failed" (the
job ran but did not succeed: not reachable, solver failure, a loop dominated by
fallbacks; ``error`` says why); "error" (the cell could not run: a keyword its problem
rejects, a subject whose range of motion the exercise leaves; ``error`` holds the
message). The same three outcomes as the commands' exit codes 0, 1 and 2.

The cache: what a cell builds (the problem, the offline optimizer with its NLP solver,
the controller with its compiled functions) is kept in a module-level dict of this
process, keyed by what defines it (exercise, subject and problem keywords; plus the
horizon and solver, or the controller's keywords), so a process (a Dask worker or the
sequential engine) that runs several cells of one problem builds it once. A compiled
``external`` is loaded by the process that uses it (the RTI controller's C library is
compiled once per machine and cached on disk, then loaded per process); nothing
CasADi-built crosses processes.
"""

from __future__ import annotations

import json
import math
import os
import socket
import tempfile
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.errors import ConfigError, EmsmpcError
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp.qp.backends import DEFAULT_QP
from emsmpc.studies.description import (
    ACTION_KEYWORDS,
    Cell,
    Exercise,
    Outputs,
    SubjectSpec,
    free_joints,
    problem_keywords,
    problem_value,
)

#: File name of a cell's row inside ``out/cells/<key>/``.
ROW_NAME = "row.json"
#: How many built objects a process keeps (least recently used dropped first); 0 turns
#: the cache off (every cell builds its own: benchmarks/study_rate.py measures the saving).
CACHE_SIZE = 16

_CACHE: OrderedDict[str, Any] = OrderedDict()
_STATS = {"hits": 0, "misses": 0}


def cache_stats() -> dict[str, int]:
    """This process's cache: hits, misses and entries so far."""
    return {**_STATS, "entries": len(_CACHE)}


def clear_cache() -> None:
    """Empty this process's cache (and its counters)."""
    _CACHE.clear()
    _STATS.update(hits=0, misses=0)


def _cached(key: str, build: Callable[[], Any]) -> tuple[Any, bool]:
    """(the object for ``key``, whether it came from the cache), building it once."""
    if CACHE_SIZE <= 0:
        _STATS["misses"] += 1
        return build(), False
    if key in _CACHE:
        _CACHE.move_to_end(key)
        _STATS["hits"] += 1
        return _CACHE[key], True
    obj = build()
    _STATS["misses"] += 1
    _CACHE[key] = obj
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return obj, False


def _key(*parts: object) -> str:
    return json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)


# ------------------------------------------------------------------------ building


def build_subject(spec: SubjectSpec):
    """The :class:`~emsmpc.models.subject.Subject` of an axis value (file or generated)."""
    if spec.file:
        from emsmpc.io.subject_files import load_subject

        return load_subject(spec.file)
    from emsmpc.studies.population import GeneratedSubject

    return GeneratedSubject(spec.name, spec.sex, spec.mass, spec.height,
                            spec.fes_fraction).subject()


def build_problem(exercise: Exercise, subject_spec: SubjectSpec,
                  keywords: Mapping[str, Any]):
    """The reference problem of ``exercise`` for the subject, with the problem keywords.

    An exercise file is read for the problem's free joints (its knee sign detected from
    the file when "auto") and passed to the factory as ``reference=``. ConfigError for
    a keyword the problem does not take, naming the allowed ones.
    """
    from emsmpc.ocp.problems import PROBLEMS

    allowed = problem_keywords(exercise.problem)
    for k in keywords:
        if k not in allowed:
            raise ConfigError(f"{exercise.problem} takes no setting {k!r}; allowed: "
                              f"{', '.join(allowed)}")
    kw = {k: problem_value(k, v) for k, v in keywords.items()}
    subject = build_subject(subject_spec)
    if exercise.file:
        from emsmpc.io.opensim import OPENSIM_SUFFIXES, detect_knee_sign, load_reference

        joints = free_joints(exercise.problem)
        rkw = {}
        if Path(exercise.file).suffix.lower() in OPENSIM_SUFFIXES and "knee_flexion" in joints:
            rkw["knee_sign"] = (detect_knee_sign(exercise.file)[0]
                                if exercise.knee_sign == "auto" else int(exercise.knee_sign))
        kw["reference"] = load_reference(exercise.file, joints, **rkw)
    return PROBLEMS[exercise.problem](subject, **kw)


def _split(cell: Cell) -> tuple[dict[str, Any], dict[str, Any]]:
    """(problem keywords, action keywords) of a cell's settings."""
    own = set(ACTION_KEYWORDS[cell.action])
    problem = {k: v for k, v in cell.settings.items() if k not in own}
    action = {k: v for k, v in cell.settings.items() if k in own}
    return problem, action


def build_group(cell: Cell) -> str:
    """What the cell builds, as a key: cells with the same one reuse one build in a
    process (the engine sends them to the same worker when it can). Check cells: the
    problem; optimize: the problem and the optimizer's keywords; simulate: the problem
    and the controller's keywords (not the duration or the seed)."""
    problem_kw, kw = _split(cell)
    own = {k: v for k, v in kw.items() if k != "duration" or cell.action == "optimize"}
    return _key(cell.action if cell.action != "check" else "problem",
                cell.exercise.identity(), cell.subject.identity(), problem_kw,
                own if cell.action != "check" else {})


def _problem(cell: Cell) -> tuple[Any, bool, str]:
    problem_kw, _ = _split(cell)
    key = _key("problem", cell.exercise.identity(), cell.subject.identity(), problem_kw)
    problem, hit = _cached(key, lambda: build_problem(cell.exercise, cell.subject, problem_kw))
    return problem, hit, key


def _controller(problem, kw: Mapping[str, Any], sensor_std, delay_s: float):
    """The closed-loop controller as ``emsmpc simulate`` builds it (rti: RtiController
    with ``qp``; nmpc: NmpcController with ``solver`` expanded to SX)."""
    name = kw.get("controller", "rti")
    extra: dict[str, Any] = {}
    if kw.get("delay_estimation"):
        extra["delay_estimation"] = True
    if "deadline_s" in kw:
        extra["deadline_s"] = float(kw["deadline_s"])
    if name == "rti":
        if "solver" in kw:
            raise ConfigError("solver is for controller = 'nmpc'; rti takes qp")
        from emsmpc.controllers.rti import RtiController

        if kw.get("reciprocal"):
            from emsmpc.controllers.comfort import ComfortSettings

            extra["comfort"] = ComfortSettings(reciprocal=True)
        return RtiController(problem, qp=kw.get("qp", DEFAULT_QP), sensor_std=sensor_std,
                             delay_s=delay_s, **extra)
    if kw.get("reciprocal"):
        raise ConfigError("reciprocal is for controller = 'rti'")
    if "qp" in kw:
        raise ConfigError("qp is for controller = 'rti'; nmpc takes solver")
    from emsmpc.controllers.nmpc import NmpcController

    if "solver" in kw:
        from emsmpc.ocp.solvers import solver_options

        extra["solver"] = solver_options(kw["solver"], expand=True)
    return NmpcController(problem, sensor_std=sensor_std, delay_s=delay_s, **extra)


# ------------------------------------------------------------------------ figures


def _finite(v: float | None) -> float | None:
    """A float, None for NaN (JSON and CSV read the same); infinities kept."""
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


def _empty_figures() -> dict[str, Any]:
    out: dict[str, Any] = {"reachable": None, "margin_min": None}
    out.update({f"margin_{j}": None for j in JOINT_NAMES})
    out["rmse_deg_max"] = None
    out.update({f"rmse_deg_{j}": None for j in JOINT_NAMES})
    out.update(charge_uC=None, objective=None, iterations=None, fallback_fraction=None)
    return out


def _check(cell: Cell, out_dir: Path | None, outputs: Outputs) -> tuple[dict, str | None,
                                                                       dict, list[str]]:
    from emsmpc.ocp.reachability import check_reachability

    problem, hit, _ = _problem(cell)
    _, kw = _split(cell)
    t0 = time.perf_counter()
    report = check_reachability(problem, strength_scale=kw.get("strength_scale"),
                                resolution=kw.get("resolution"))
    solve = time.perf_counter() - t0
    fig = _empty_figures()
    fig["reachable"] = report.reachable
    fig["margin_min"] = _finite(min(j.worst_margin for j in report.joints))
    for j in report.joints:
        fig[f"margin_{j.joint}"] = _finite(j.worst_margin)
    why = None
    if not report.reachable:
        worst = min(report.joints, key=lambda j: j.worst_margin)
        why = (f"not reachable at strength x{report.strength_scale:g}: {worst.joint} margin "
               f"{worst.worst_margin:.3f} at t = {worst.time:.2f} s")
        if report.thigh_into_seat:
            why += "; the exercise drives the thigh into the seat"
    files: list[str] = []
    if out_dir is not None and outputs.cell_files:
        from emsmpc.io.reachability_report import plot_reachability, write_reachability_json

        # the verdict per joint; the time series only with the plots (L5's: ~0.5 MB)
        files.append(write_reachability_json(report, out_dir / "reachability.json",
                                             series=outputs.cell_plots).name)
        if outputs.cell_plots:
            files.append(plot_reachability(report, out_dir / "reachability.png").name)
    return fig, why, {"cache_hit": hit, "solve_time_s": solve}, files


def _optimize(cell: Cell, out_dir: Path | None, outputs: Outputs):
    from emsmpc.models.muscle import charge_per_phase_uC
    from emsmpc.ocp.offline import OfflineOptimizer
    from emsmpc.ocp.solvers import solver_options
    from emsmpc.ocp.transcription import TranscriptionOptions

    problem, p_hit, p_key = _problem(cell)
    _, kw = _split(cell)

    def build():
        tr = (TranscriptionOptions(scheme=kw["transcription"]) if "transcription" in kw
              else None)
        solver = solver_options(kw.get("solver", "ipopt"))
        return OfflineOptimizer(problem, kw.get("duration"), tr, solver)

    t0 = time.perf_counter()
    opt, hit = _cached(_key("optimizer", p_key, kw), build)
    build_s = time.perf_counter() - t0
    sol = opt.solve()
    fig = _empty_figures()
    rmse = sol.rmse_deg()
    fig["rmse_deg_max"] = max(rmse.values())
    for j, v in rmse.items():
        fig[f"rmse_deg_{j}"] = v
    if sol.device is not None:
        q = np.asarray(charge_per_phase_uC(sol.u.reshape(-1), sol.device), float)
        fig["charge_uC"] = float(np.sum(q) * sol.device.frequency_hz * sol.dt)
    fig["objective"] = _finite(sol.objective)
    fig["iterations"] = int(sol.iterations)
    why = None if sol.success else f"solver did not succeed: {sol.status}"
    files: list[str] = []
    if out_dir is not None and outputs.cell_files:
        from emsmpc.io.solution_files import write_solution

        files += [p.name for p in write_solution(sol, out_dir,
                                                 description=problem.description).values()]
        if outputs.cell_plots:
            from emsmpc.io.solution_plots import plot_solution

            files += [p.name for p in plot_solution(sol, out_dir,
                                                    description=problem.description)]
    timing = {"cache_hit": hit and p_hit, "build_time_s": build_s,
              "solve_time_s": sol.solve_time_s}
    return fig, why, timing, files


def _simulate(cell: Cell, out_dir: Path | None, outputs: Outputs):
    from emsmpc.ocp.problems import check_delay
    from emsmpc.sim.closed_loop import closed_loop
    from emsmpc.sim.scenario import NOISE_CASES, ClosedLoopSettings

    problem, p_hit, p_key = _problem(cell)
    _, kw = _split(cell)
    case = NOISE_CASES[kw.get("noise", "nominal")]
    sensing = kw.get("sensing", "joint")
    delay = case.delay_s if "delay" not in kw else check_delay(kw["delay"], "delay")
    settings = ClosedLoopSettings(duration=float(kw.get("duration", 20.0)), noise=case,
                                  sensing=sensing, plant_delay_s=delay)
    sensor_std = (settings.imu.estimator_std if sensing == "imu"
                  else (case.q_std, case.qd_std))
    ctrl_kw = {k: v for k, v in kw.items() if k not in ("duration",)}
    t0 = time.perf_counter()
    controller, hit = _cached(_key("controller", p_key, ctrl_kw),
                              lambda: _controller(problem, ctrl_kw, sensor_std, delay))
    build_s = time.perf_counter() - t0
    trace = closed_loop(problem, controller, settings, seed=int(cell.seed or 0))
    m = trace.metrics
    fig = _empty_figures()
    fig["rmse_deg_max"] = max(m["rmse_deg"].values())
    for j, v in m["rmse_deg"].items():
        fig[f"rmse_deg_{j}"] = v
    total = m["charge_uc_per_min_total"]
    fig["charge_uC"] = _finite(total * (trace.t[-1] - trace.t[0]) / 60.0)
    fig["fallback_fraction"] = m["fallback_fraction"]
    why = None if m["verdict"] == "ok" else "; ".join(m["verdict_reasons"])
    files: list[str] = []
    if out_dir is not None and outputs.cell_files:
        from emsmpc.io.closed_loop_files import write_trace

        files += [p.name for p in write_trace(trace, out_dir).values()]
        if outputs.cell_plots:
            from emsmpc.io.closed_loop_plots import plot_trace

            files += [Path(p).name for p in plot_trace(trace, out_dir)]
    timing = {"cache_hit": hit and p_hit, "build_time_s": build_s,
              "solve_time_s": m["solve_time_s"]["median"]}
    return fig, why, timing, files


_ACTIONS = {"check": _check, "optimize": _optimize, "simulate": _simulate}


# ------------------------------------------------------------------------ one cell


def input_columns(cell: Cell) -> dict[str, Any]:
    """The cell's inputs as table columns (settings by their keyword)."""
    s, e = cell.subject, cell.exercise
    row: dict[str, Any] = {
        "cell": cell.key, "index": cell.index, "action": cell.action, "exercise": e.name,
        "problem": e.problem, "exercise_file": Path(e.file).name if e.file else None,
        "subject": s.name, "subject_file": Path(s.file).name if s.file else None,
        "sex": s.sex, "body_mass_kg": s.mass, "height_m": s.height,
        "fes_fraction": s.fes_fraction,
    }
    for k, v in cell.settings.items():
        row[f"setting.{k}"] = v
    row["seed"] = cell.seed
    return row


def run_cell(cell: Cell, out: str | os.PathLike[str] | None, outputs: Outputs | None = None
             ) -> dict[str, Any]:
    """Run one cell; its row (inputs, status, error, figures, timings, files).

    Writes the cell's files and then ``row.json`` (atomically) into
    ``out/cells/<cell.key>/`` when ``out`` is given; a cell whose row is there already
    is not run again (that row is returned). An exception of the cell's own
    (bad input, a solver that raised) becomes a row with status "error" and the
    message; nothing but the process dying loses a cell.
    """
    outputs = outputs or Outputs()
    t0 = time.perf_counter()
    out_dir = Path(out) / "cells" / cell.key if out is not None else None
    if out_dir is not None:
        # Done already (Dask recomputes a finished task whose result died with its worker
        # before the client fetched it; two runs of a study may overlap): keep that row.
        done = read_row(out_dir / ROW_NAME)
        if done is not None:
            return done
        out_dir.mkdir(parents=True, exist_ok=True)
    row = input_columns(cell)
    timing: dict[str, Any] = {"cache_hit": False, "build_time_s": None, "solve_time_s": None}
    files: list[str] = []
    try:
        fig, why, t, files = _ACTIONS[cell.action](cell, out_dir, outputs)
        timing.update(t)
        row.update(status="ok" if why is None else "failed", error=why, **fig)
    except (EmsmpcError, ValueError, TypeError, RuntimeError, KeyError, OSError) as exc:
        msg = str(exc).strip().splitlines()
        row.update(status="error", error=f"{type(exc).__name__}: {msg[0] if msg else ''}",
                   **_empty_figures())
        if out_dir is not None:
            (out_dir / "error.txt").write_text(traceback.format_exc())
            files = ["error.txt"]
    row["files"] = ";".join(files)
    row.update(timing)
    row["cell_time_s"] = time.perf_counter() - t0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    if out_dir is not None:
        write_row(out_dir / ROW_NAME, row)
    return row


def write_row(path: Path, row: Mapping[str, Any]) -> Path:
    """Write a row as JSON atomically: a temporary file in the same folder, renamed."""
    fd, tmp = tempfile.mkstemp(prefix=".row-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(row, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the row from the group
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_row(path: Path) -> dict[str, Any] | None:
    """A row written by :func:`write_row`, or None if there is none (or it is unreadable:
    such a cell is run again)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
