"""Running studies: sequential and Dask give the same table, the figures are the library's
own for each cell, failed cells are rows with their error, a killed worker loses no
finished cell and the resumed run completes the rest."""

from __future__ import annotations

import pytest
from study_helpers import ONE_SUBJECT, study_file

from emsmpc.ocp.offline import OfflineOptimizer
from emsmpc.ocp.problems import k1, l5
from emsmpc.ocp.reachability import check_reachability
from emsmpc.studies import (
    clear_cache,
    read_csv_table,
    run_study,
)
from emsmpc.studies.cells import build_subject


def test_check_cells_give_the_margins_of_the_library(check_study, check_sequential):
    rows = check_sequential.rows
    assert len(rows) == 8 and check_sequential.complete
    factories = {"K1": k1, "L5": l5}
    for cell, row in zip(check_study.cells, rows, strict=True):
        subject = build_subject(cell.subject)
        report = check_reachability(factories[cell.exercise.problem](subject),
                                    strength_scale=cell.settings["strength_scale"])
        assert row["margin_min"] == pytest.approx(min(j.worst_margin for j in report.joints),
                                                  rel=1e-12)
        for j in report.joints:
            assert row[f"margin_{j.joint}"] == pytest.approx(j.worst_margin, rel=1e-12)
        assert row["reachable"] is report.reachable
        assert row["status"] == ("ok" if report.reachable else "failed")
        assert row["body_mass_kg"] == subject.mass
    failed = [r for r in rows if r["status"] == "failed"]
    assert failed and all(r["error"].startswith("not reachable at strength x0.2") for r in failed)
    # the table on disk: one row per cell, in the study's order
    table = read_csv_table(check_sequential.table)
    assert [t["cell"] for t in table] == [c.key for c in check_study.cells]
    assert [float(t["margin_min"]) for t in table] == [r["margin_min"] for r in rows]


def test_a_bad_keyword_is_a_row_with_its_error(tmp_path):
    text = ONE_SUBJECT + """
[exercises]
problems = ["K1", "L5"]
[settings]
knee_target_deg = [35.0]
"""
    study = study_file(tmp_path, text)
    run = run_study(study, tmp_path / "out", engine="sequential")
    k1_row, l5_row = run.rows
    assert k1_row["status"] == "ok" and k1_row["setting.knee_target_deg"] == 35.0
    ref = check_reachability(k1(build_subject(study.cells[0].subject), knee_target_deg=35.0))
    assert k1_row["margin_min"] == pytest.approx(ref.joints[0].worst_margin, rel=1e-12)
    assert l5_row["status"] == "error" and l5_row["margin_min"] is None
    assert "L5 takes no setting 'knee_target_deg'" in l5_row["error"]
    assert (tmp_path / "out" / "cells" / l5_row["cell"] / "error.txt").exists()
    assert run.counts == {"ok": 1, "failed": 0, "error": 1, "missing": 0, "lost": 0,
                          "skipped": 0, "computed": 2}
    assert run.plot is not None and run.plot.stat().st_size > 10_000


def test_optimize_and_simulate_cells_give_the_library_figures_and_reuse_the_build(tmp_path):
    from emsmpc.controllers.rti import RtiController
    from emsmpc.sim.closed_loop import closed_loop
    from emsmpc.sim.scenario import NOMINAL_NOISE, ClosedLoopSettings

    text = ONE_SUBJECT + """
[study]
run = ["optimize", "simulate"]
seeds = [0, 1]
[exercises]
problems = ["K1"]
[settings]
duration = 0.5
deadline_s = 1.0
"""
    study = study_file(tmp_path, text)
    assert [c.action for c in study.cells] == ["optimize", "simulate", "simulate"]
    clear_cache()
    run = run_study(study, tmp_path / "out", engine="sequential")
    opt, sim0, sim1 = run.rows
    problem = k1(build_subject(study.cells[0].subject))
    sol = OfflineOptimizer(problem, 0.5).solve()
    assert opt["status"] == "ok" and opt["iterations"] == sol.iterations
    assert opt["rmse_deg_knee_flexion"] == pytest.approx(sol.rmse_deg()["knee_flexion"],
                                                         rel=1e-6)
    assert opt["charge_uC"] > 0
    ctrl = RtiController(problem, sensor_std=(NOMINAL_NOISE.q_std, NOMINAL_NOISE.qd_std),
                         delay_s=0.0, deadline_s=1.0)
    trace = closed_loop(problem, ctrl, ClosedLoopSettings(duration=0.5), seed=1)
    assert sim1["rmse_deg_knee_flexion"] == pytest.approx(
        trace.metrics["rmse_deg"]["knee_flexion"], rel=1e-9)
    minutes = (trace.t[-1] - trace.t[0]) / 60
    assert sim1["charge_uC"] == pytest.approx(
        trace.metrics["charge_uc_per_min_total"] * minutes, rel=1e-9)
    assert sim0["rmse_deg_knee_flexion"] != sim1["rmse_deg_knee_flexion"]  # seeds differ
    # the second closed loop reused the first one's controller (same problem, settings)
    assert not sim0["cache_hit"] and sim1["cache_hit"]
    assert sim1["build_time_s"] < 0.01 < sim0["build_time_s"]
    files = set(sim1["files"].split(";"))
    assert {"trace.npz", "metrics.json"} <= files
    assert all((tmp_path / "out" / "cells" / sim1["cell"] / f).exists() for f in files)


def test_a_parquet_table_or_csv_with_a_warning_without_pyarrow(tmp_path, capsys):
    import importlib.util

    study = study_file(tmp_path, ONE_SUBJECT + """
[exercises]
problems = ["K1"]
[outputs]
table = "parquet"
summary_plot = false
""")
    run = run_study(study, tmp_path / "out", engine="sequential")
    if importlib.util.find_spec("pyarrow") is None:
        assert run.table.name == "results.csv"
        assert "needs pyarrow" in capsys.readouterr().err
        rows = read_csv_table(run.table)
        assert float(rows[0]["margin_min"]) == run.rows[0]["margin_min"]
    else:
        import pandas as pd

        frame = pd.read_parquet(run.table)
        assert list(frame["cell"]) == [c.key for c in study.cells]
        assert frame["margin_min"].iloc[0] == run.rows[0]["margin_min"]


def test_a_cell_with_a_row_is_not_run_again(check_study, tmp_path):
    """Dask recomputes a finished task whose result died with its worker: the cell keeps
    its first row, not rewritten."""
    from emsmpc.studies import run_cell
    from emsmpc.studies.cells import ROW_NAME

    cell = check_study.cells[0]
    first = run_cell(cell, tmp_path)
    path = tmp_path / "cells" / cell.key / ROW_NAME
    stamp = path.stat().st_mtime_ns
    again = run_cell(cell, tmp_path)
    assert again == first and path.stat().st_mtime_ns == stamp
    assert run_cell(cell, None)["margin_min"] == first["margin_min"]  # no out: just runs
