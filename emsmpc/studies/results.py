"""The results table of a study, and its summary plot.

One row per cell, in the study's order, re-assembled from the cells' ``row.json`` files
(so a sequential and a distributed run give the same table). Columns, in this order:

- inputs: ``cell`` (its key), ``index``, ``action``, ``exercise``, ``problem``,
  ``exercise_file``, ``subject``, ``subject_file``, ``sex``, ``body_mass_kg`` (kg),
  ``height_m`` (m), ``fes_fraction``, one ``setting.<keyword>`` per settings axis,
  ``seed``;
- outcome: ``status`` ("ok", "failed", "error", or "missing": no row yet), ``error``;
- figures: ``reachable``, ``margin_min`` and ``margin_<joint>`` (check: 1 - need /
  capacity at the worst sample, < 0 unreachable), ``rmse_deg_max`` and
  ``rmse_deg_<joint>`` (deg, optimize and simulate), ``charge_uC`` (uC, one phase per
  pulse summed over the channels and the run), ``objective``, ``iterations``
  (optimize), ``fallback_fraction`` (simulate), ``files`` (the cell's files, in
  ``cells/<cell>/``);
- timings (:data:`TIMING_COLUMNS`, which differ from run to run): ``cache_hit``,
  ``build_time_s``, ``solve_time_s`` (optimize: the solve; simulate: the median step;
  check: the check), ``cell_time_s`` (s), ``worker`` (host:pid).

Written as CSV (no dependency; empty for None) or Parquet (``pandas`` and ``pyarrow``).
The summary plot of the rows is :func:`emsmpc.io.study_plots.plot_summary`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from emsmpc.models.subject import JOINT_NAMES

INPUT_HEAD: tuple[str, ...] = ("cell", "index", "action", "exercise", "problem",
                               "exercise_file", "subject", "subject_file", "sex",
                               "body_mass_kg", "height_m", "fes_fraction")
FIGURE_COLUMNS: tuple[str, ...] = (
    "reachable", "margin_min", *(f"margin_{j}" for j in JOINT_NAMES), "rmse_deg_max",
    *(f"rmse_deg_{j}" for j in JOINT_NAMES), "charge_uC", "objective", "iterations",
    "fallback_fraction", "files")
#: Columns that differ from run to run (timings, which process ran the cell).
TIMING_COLUMNS: tuple[str, ...] = ("cache_hit", "build_time_s", "solve_time_s", "cell_time_s",
                                   "worker")
#: Table name by format.
TABLE_NAMES = {"csv": "results.csv", "parquet": "results.parquet"}


def plottable_columns() -> tuple[str, ...]:
    """Columns a summary plot may put on an axis (numbers)."""
    return ("body_mass_kg", "height_m", "fes_fraction", "seed", "margin_min",
            *(f"margin_{j}" for j in JOINT_NAMES), "rmse_deg_max",
            *(f"rmse_deg_{j}" for j in JOINT_NAMES), "charge_uC", "objective",
            "iterations", "fallback_fraction", "build_time_s", "solve_time_s",
            "cell_time_s")


def columns(setting_names: Sequence[str]) -> list[str]:
    """The table's columns for a study with these settings axes."""
    return [*INPUT_HEAD, *(f"setting.{k}" for k in setting_names), "seed", "status", "error",
            *FIGURE_COLUMNS, *TIMING_COLUMNS]


def without_timings(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows without :data:`TIMING_COLUMNS`: what two runs of a study must share."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _cell_text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (list, tuple)):
        return repr(list(v))
    return str(v)


def write_table(rows: Sequence[Mapping[str, Any]], cols: Sequence[str], path: Path,
                fmt: str = "csv") -> Path:
    """Write the rows (every column of ``cols``, in order) as CSV or Parquet."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    if fmt == "parquet":
        try:
            import pandas as pd
        except ModuleNotFoundError as exc:
            raise ModuleNotFoundError(f"outputs.table = 'parquet' needs pandas and pyarrow "
                                      f"(pip install pandas pyarrow): {exc}") from None
        frame = pd.DataFrame([{c: r.get(c) for c in cols} for r in rows], columns=list(cols))
        for c in frame.columns:  # mixed settings (lists, strings) as text
            if frame[c].map(lambda v: isinstance(v, (list, tuple))).any():
                frame[c] = frame[c].map(_cell_text)
        try:
            frame.to_parquet(tmp, index=False)
        except ImportError as exc:  # pandas without pyarrow (or fastparquet)
            tmp.unlink(missing_ok=True)
            raise ModuleNotFoundError(f"outputs.table = 'parquet' needs pyarrow (pip "
                                      f"install pyarrow): {exc}") from None
    else:
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in rows:
                w.writerow([_cell_text(r.get(c)) for c in cols])
    tmp.replace(path)
    return path


def read_csv_table(path: str | Path) -> list[dict[str, str]]:
    """A results.csv as a list of dicts of strings (empty string for a missing value)."""
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


def summary_text(run: Any) -> str:
    """A few lines for the terminal: counts, then per action and exercise the cells ok /
    failed / error and the range of the headline figure (margin for check, worst-joint
    RMSE otherwise). ``run``: a :class:`~emsmpc.studies.engine.StudyRun`."""
    c = run.counts
    n = len(run.rows)
    rate = (f"; {60.0 * c['computed'] / run.elapsed_s:.1f} cells/min" if c["computed"]
            and run.elapsed_s > 0 else "")
    lost = f", {c['lost']} lost" if c.get("lost") else ""
    lines = [f"{n} cells: {c['ok']} ok, {c['failed']} failed, {c['error']} error, "
             f"{c['missing']} missing ({c['computed']} run now, {c['skipped']} already done"
             f"{lost}); {run.engine}, "
             f"{run.workers} worker{'s' if run.workers != 1 else ''}, "
             f"{run.elapsed_s:.1f} s{rate}"]
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in run.rows:
        groups.setdefault((str(r.get("action")), str(r.get("exercise"))), []).append(r)
    for (action, exercise), rs in groups.items():
        key = "margin_min" if action == "check" else "rmse_deg_max"
        vals = [r[key] for r in rs if isinstance(r.get(key), (int, float))
                and math.isfinite(r[key])]
        st = {s: sum(1 for r in rs if r.get("status") == s) for s in ("ok", "failed", "error")}
        span = (f"; {key} {min(vals):.3g} to {max(vals):.3g}" if vals else "")
        lines.append(f"  {action} {exercise}: {len(rs)} cells, {st['ok']} ok, "
                     f"{st['failed']} failed, {st['error']} error{span}")
        errs = [r for r in rs if r.get("status") == "error"]
        if errs:
            lines.append(f"    e.g. {errs[0].get('subject')}: {errs[0].get('error')}")
    return "\n".join(lines)
