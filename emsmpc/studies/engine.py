"""Running a study: sequentially in this process, or on Dask distributed; resume; progress.

    from emsmpc.studies import load_study, run_study
    run = run_study(load_study("examples/studies/reachability.toml"), "emsmpc-out/study")
    run.counts, run.table                        # {"ok": ..}, the results file

Engines: ``"sequential"`` runs the cells one after another in this process (no Dask
needed: small studies, tests); ``"dask"`` submits one task per cell to a Dask
distributed cluster: a ``LocalCluster`` of ``workers`` processes (one thread each) by
default, or the running scheduler at ``scheduler`` (``tcp://host:8786``), or a given
``client``. The same code runs on a laptop and on a cluster; on a cluster the study's
files and ``out`` must be at the same paths on every worker (a shared filesystem), since
each worker writes its cells' files and rows there itself.

Resume: a cell whose ``out/cells/<key>/row.json`` exists is not run again (its key is
the hash of its inputs, :func:`~emsmpc.studies.description.cell_key`); a cell whose
worker died mid-run has no row and is run by the next run of the study. A Dask task
that fails for a reason outside the cell (its worker killed more often than the
scheduler's ``distributed.scheduler.allowed-failures``) is reported as lost, not
written: ``run.counts["lost"]``; re-run to complete it.

Each worker keeps what its cells build (:mod:`~emsmpc.studies.cells`); the cells that
build the same thing (one subject's seeds, say) are sent to the same worker, loosely
(``allow_other_workers``), so that the thing is built once per study rather than once
per worker.

Progress: one line, updated in place on a terminal (cells ok / failed / running / total,
elapsed, time left estimated from the cells finished in this run), plain lines every
few seconds otherwise. "running" under Dask is the cells submitted and not finished,
at most the cluster's threads.
"""

from __future__ import annotations

import json
import os
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from emsmpc.errors import ConfigError
from emsmpc.io.study_plots import plot_summary
from emsmpc.studies.cells import ROW_NAME, build_group, input_columns, read_row, run_cell
from emsmpc.studies.description import Cell, Study
from emsmpc.studies.results import TABLE_NAMES, columns, write_table

ENGINES: tuple[str, ...] = ("dask", "sequential")


@dataclass
class StudyRun:
    """What a run of a study did.

    Attributes:
        rows: one row per cell, in the study's order (status "missing" for a cell with
            no row yet).
        table: the results file; plot: the summary PNG (None if not written).
        counts: cells "ok", "failed", "error", "missing", "lost" (this run's engine
            failures), "skipped" (done by an earlier run) and "computed" (this run).
        elapsed_s: s, wall time of the run (cells and engine, not the table).
        engine: "sequential" or "dask"; workers: the engine's processes.
    """

    rows: list[dict[str, Any]]
    table: Path
    plot: Path | None
    counts: dict[str, int]
    elapsed_s: float
    engine: str
    workers: int
    lost: list[tuple[str, str]] = field(default_factory=list)  # (cell key, why)

    @property
    def complete(self) -> bool:
        """Every cell of the study has a row."""
        return self.counts["missing"] == 0


def _fmt_s(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s // 60)}:{int(s % 60):02d}" if s >= 60 else f"{s:.0f} s"


class Progress:
    """The progress line (module docstring). ``stream``: where to write (None: nowhere)."""

    def __init__(self, name: str, total: int, skipped: int, stream: TextIO | None,
                 every_s: float = 2.0) -> None:
        self.name, self.total, self.skipped, self.stream = name, total, skipped, stream
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self._last = -1e9
        self._width = 0

    def line(self, ok: int, failed: int, running: int, lost: int = 0) -> str:
        """The progress text for these counts (this run's, plus the skipped cells)."""
        finished = ok + failed + lost
        done = self.skipped + finished
        elapsed = time.perf_counter() - self.t0
        todo = self.total - done
        left = (f"~{_fmt_s(elapsed / finished * todo)} left" if finished and todo
                else ("done" if not todo else "time left: after the first cell"))
        bar_n = 20
        filled = round(bar_n * done / self.total) if self.total else bar_n
        skipped = f", {self.skipped} already done" if self.skipped else ""
        lost_t = f", {lost} lost" if lost else ""
        return (f"study {self.name} [{'#' * filled}{'.' * (bar_n - filled)}] {done}/"
                f"{self.total} cells: {ok} ok, {failed} failed, {running} running{lost_t}"
                f"{skipped} | {_fmt_s(elapsed)} elapsed, {left}")

    def update(self, ok: int, failed: int, running: int, lost: int = 0,
               final: bool = False) -> None:
        if self.stream is None:
            return
        now = time.perf_counter()
        if not final and not self.tty and now - self._last < self.every_s:
            return
        if not final and self.tty and now - self._last < 0.1:
            return
        self._last = now
        text = self.line(ok, failed, running, lost)
        if self.tty:
            pad = " " * max(0, self._width - len(text))
            self.stream.write("\r" + text + pad + ("\n" if final else ""))
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _row_path(out: Path, cell: Cell) -> Path:
    return out / "cells" / cell.key / ROW_NAME


def pending_cells(study: Study, out: str | os.PathLike[str]) -> list[Cell]:
    """The cells of ``study`` with no row in ``out`` yet, in the study's order."""
    out = Path(out)
    return [c for c in study.cells if read_row(_row_path(out, c)) is None]


def _write_study_files(study: Study, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    if study.text:
        (out / "study.toml").write_text(study.text)
    cells = [{"index": c.index, "cell": c.key, **c.inputs()} for c in study.cells]
    tmp = out / ".study.json.tmp"
    tmp.write_text(json.dumps({"name": study.name, "source": study.source,
                               "cells": cells}, indent=1))
    tmp.replace(out / "study.json")


def _status_counts(rows: list[dict[str, Any]]) -> dict[str, int]:
    out = {"ok": 0, "failed": 0, "error": 0, "missing": 0}
    for r in rows:
        out[r["status"]] = out.get(r["status"], 0) + 1
    return out


def collect_rows(study: Study, out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """One row per cell in the study's order, from the rows on disk; a cell without a
    row gets its inputs and status "missing"."""
    out = Path(out)
    rows = []
    for c in study.cells:
        row = read_row(_row_path(out, c))
        if row is None:
            row = {**input_columns(c), "status": "missing"}
        row["index"] = c.index  # its place in this study (a grown study moves old cells)
        rows.append(row)
    return rows


def _finish(study: Study, out: Path, t0: float, engine: str, workers: int,
            computed: int, skipped: int, lost: list[tuple[str, str]],
            warn: Callable[[str], None]) -> StudyRun:
    elapsed = time.perf_counter() - t0
    rows = collect_rows(study, out)
    counts = _status_counts(rows)
    counts.update(lost=len(lost), skipped=skipped, computed=computed)
    cols = columns(study.setting_names)
    table = out / TABLE_NAMES[study.outputs.table]
    try:
        write_table(rows, cols, table, study.outputs.table)
    except ModuleNotFoundError as exc:  # parquet without pandas/pyarrow: CSV instead
        warn(f"{exc}; wrote CSV instead")
        table = write_table(rows, cols, out / TABLE_NAMES["csv"], "csv")
    plot = None
    if study.outputs.summary_plot:
        try:
            plot = plot_summary(rows, out / "summary.png", x=study.outputs.plot_x,
                                y=study.outputs.plot_y, title=f"study {study.name}: "
                                f"{len(rows)} cells")
        except ModuleNotFoundError as exc:  # matplotlib is an optional extra
            warn(f"summary.png not written: {exc}")
    return StudyRun(rows, table, plot, counts, elapsed, engine, workers, lost)


def run_study(
    study: Study,
    out: str | os.PathLike[str],
    *,
    engine: str = "dask",
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    progress: TextIO | None = None,
) -> StudyRun:
    """Run the study's cells that have no row in ``out`` yet; write the table and plot.

    Args:
        study: a loaded study (:func:`~emsmpc.studies.description.load_study`).
        out: the results folder (created): ``cells/<key>/``, ``results.csv``,
            ``summary.png``, ``study.json`` (the expanded cells), ``study.toml``.
        engine: "dask" or "sequential" (module docstring).
        workers: Dask: the LocalCluster's worker processes (default: the CPU count).
        scheduler: Dask: the address of a running scheduler instead of a LocalCluster.
        client: Dask: a ``distributed.Client`` to use (it is not closed).
        progress: a stream for the progress line (None: silent).

    Returns:
        A :class:`StudyRun`.
    """
    if engine not in ENGINES:
        raise ConfigError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
    out = Path(out)
    try:
        _write_study_files(study, out)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None

    def warn(msg: str) -> None:
        print(f"emsmpc study: warning: {msg}", file=sys.stderr)

    t0 = time.perf_counter()
    todo = pending_cells(study, out)
    skipped = len(study.cells) - len(todo)
    bar = Progress(study.name, len(study.cells), skipped, progress)
    if engine == "sequential":
        counts = {"ok": 0, "failed": 0}
        for cell in todo:
            bar.update(counts["ok"], counts["failed"], 1)
            row = run_cell(cell, out, study.outputs)
            counts["ok" if row["status"] == "ok" else "failed"] += 1
        bar.update(counts["ok"], counts["failed"], 0, final=True)
        return _finish(study, out, t0, "sequential", 1, len(todo), skipped, [], warn)
    return _run_dask(study, out, todo, skipped, bar, t0, workers, scheduler, client, warn)


def _run_dask(study: Study, out: Path, todo: list[Cell], skipped: int, bar: Progress,
              t0: float, workers: int | None, scheduler: str | None, client: Any,
              warn: Callable[[str], None]) -> StudyRun:
    try:
        from distributed import Client, LocalCluster, wait
    except ModuleNotFoundError as exc:
        raise ConfigError(f"the dask engine needs dask and distributed (pip install "
                          f"'emsmpc[study]'), or run sequentially (--workers 0): {exc}"
                          ) from None
    own_client = own_cluster = None
    if client is None:
        if scheduler:
            try:
                own_client = client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"--scheduler {scheduler!r}: no Dask scheduler answered "
                                  f"there: {exc}") from None
        else:
            n = workers or os.cpu_count() or 1
            own_cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
            own_client = client = Client(own_cluster)
    try:
        threads = max(1, sum(client.nthreads().values()))
        n_workers = len(client.nthreads())
        run_id = uuid.uuid4().hex[:8]
        # Cells that build the same thing go to the same worker (groups dealt round
        # robin), loosely: a busy or lost worker's cells may still run elsewhere.
        addresses = sorted(client.nthreads())
        groups: dict[str, int] = {}
        futures = {}
        for cell in todo:
            g = groups.setdefault(build_group(cell), len(groups))
            f = client.submit(run_cell, cell, str(out), study.outputs, pure=False,
                              key=f"emsmpc-cell-{cell.key}-{run_id}",
                              workers=[addresses[g % len(addresses)]],
                              allow_other_workers=True)
            futures[f] = cell
        counts = {"ok": 0, "failed": 0}
        lost: list[tuple[str, str]] = []
        pending = set(futures)
        while pending:
            try:
                done, pending = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for f in done:
                if f.status == "finished":
                    row = f.result()
                    counts["ok" if row["status"] == "ok" else "failed"] += 1
                else:
                    exc = f.exception()
                    lost.append((futures[f].key, f"{type(exc).__name__}: {exc}"))
                f.release()
            bar.update(counts["ok"], counts["failed"], min(len(pending), threads), len(lost))
        bar.update(counts["ok"], counts["failed"], 0, len(lost), final=True)
        for key, why in lost:
            warn(f"cell {key} lost ({why}); re-run the study to complete it")
        computed = counts["ok"] + counts["failed"]
        return _finish(study, out, t0, "dask", n_workers, computed, skipped, lost, warn)
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
