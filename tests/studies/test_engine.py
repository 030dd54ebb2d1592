"""Running studies: sequential and Dask give the same table, the figures are the library's
own for each cell, failed cells are rows with their error, a killed worker loses no
finished cell and the resumed run completes the rest."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from emsmpc.ocp.offline import OfflineOptimizer
from emsmpc.ocp.problems import k1, l5
from emsmpc.ocp.reachability import check_reachability
from emsmpc.studies import (
    clear_cache,
    load_study,
    pending_cells,
    read_csv_table,
    run_study,
    without_timings,
)
from emsmpc.studies.cells import build_subject

POPULATION = """
[subjects.generated]
seed = 11
[subjects.generated.female]
count = 1
body_mass_kg = [50.0, 60.0]
height_m = [1.55, 1.65]
[subjects.generated.male]
count = 1
body_mass_kg = [90.0, 100.0]
height_m = [1.80, 1.90]
"""
#: The population's woman alone.
ONE_SUBJECT = POPULATION.split("[subjects.generated.male]")[0]

#: 2 subjects x 2 exercises x 2 strengths: at 0.4 of the model's strength L5 is out of reach
CHECK_2X2X2 = POPULATION + """
[study]
run = ["check"]
[exercises]
problems = ["K1", "L5"]
[settings]
strength_scale = [0.8, 0.4]
[outputs]
summary_plot = false
"""

#: K1 closed loops of 1.5 s, 2 subjects x 3 seeds (deadline far: no run depends on timing)
SIMULATE = POPULATION + """
[study]
run = ["simulate"]
seeds = [0, 1, 2]
[exercises]
problems = ["K1"]
[settings]
duration = 1.5
deadline_s = 1.0
[outputs]
summary_plot = false
"""


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 worker processes (1 thread each) for the module. A task whose
    worker dies is not retried (allowed-failures 0), so a killed worker's cell is lost
    to this run and left for the resumed one."""
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        c = Client(cluster)
        yield c
        c.close()
        cluster.close()


def study_file(tmp_path, text, name="study.toml"):
    path = tmp_path / name
    path.write_text(text)
    return load_study(path)


@pytest.fixture(scope="module")
def check_study(tmp_path_factory):
    return study_file(tmp_path_factory.mktemp("check"), CHECK_2X2X2)


@pytest.fixture(scope="module")
def check_sequential(check_study, tmp_path_factory):
    return run_study(check_study, tmp_path_factory.mktemp("seq"), engine="sequential")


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
    assert failed and all(r["error"].startswith("not reachable at strength x0.4") for r in failed)
    # the table on disk: one row per cell, in the study's order
    table = read_csv_table(check_sequential.table)
    assert [t["cell"] for t in table] == [c.key for c in check_study.cells]
    assert [float(t["margin_min"]) for t in table] == [r["margin_min"] for r in rows]


def test_dask_gives_the_sequential_table(check_study, check_sequential, client, tmp_path):
    run = run_study(check_study, tmp_path, engine="dask", client=client)
    assert run.engine == "dask" and run.workers == 2 and run.counts["computed"] == 8
    assert without_timings(run.rows) == without_timings(check_sequential.rows)
    seq_table = read_csv_table(check_sequential.table)
    dask_table = read_csv_table(run.table)
    timing = {"cache_hit", "build_time_s", "solve_time_s", "cell_time_s", "worker"}
    assert [{k: v for k, v in r.items() if k not in timing} for r in dask_table] == [
        {k: v for k, v in r.items() if k not in timing} for r in seq_table]
    assert len({r["worker"] for r in run.rows}) == 2  # both workers ran cells
    again = run_study(check_study, tmp_path, engine="dask", client=client)
    assert again.counts["computed"] == 0 and again.counts["skipped"] == 8
    assert again.rows == run.rows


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
duration = 1.0
deadline_s = 1.0
"""
    study = study_file(tmp_path, text)
    assert [c.action for c in study.cells] == ["optimize", "simulate", "simulate"]
    clear_cache()
    run = run_study(study, tmp_path / "out", engine="sequential")
    opt, sim0, sim1 = run.rows
    problem = k1(build_subject(study.cells[0].subject))
    sol = OfflineOptimizer(problem, 1.0).solve()
    assert opt["status"] == "ok" and opt["iterations"] == sol.iterations
    assert opt["rmse_deg_knee_flexion"] == pytest.approx(sol.rmse_deg()["knee_flexion"],
                                                         rel=1e-6)
    assert opt["charge_uC"] > 0
    ctrl = RtiController(problem, sensor_std=(NOMINAL_NOISE.q_std, NOMINAL_NOISE.qd_std),
                         delay_s=0.0, deadline_s=1.0)
    trace = closed_loop(problem, ctrl, ClosedLoopSettings(duration=1.0), seed=1)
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


@pytest.mark.slow
def test_a_killed_worker_loses_no_finished_cell_and_the_rerun_completes(client, tmp_path):
    study = study_file(tmp_path, SIMULATE)
    assert len(study.cells) == 6
    seq = run_study(study, tmp_path / "seq", engine="sequential")
    assert seq.complete and all(r["status"] == "ok" for r in seq.rows)
    out = tmp_path / "dask"
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(
        run=run_study(study, out, engine="dask", client=client)))
    thread.start()
    rows = out / "cells"
    deadline = time.monotonic() + 120
    while not list(rows.glob("*/row.json")):
        assert time.monotonic() < deadline, "no cell finished"
        time.sleep(0.02)
    # a worker that is running a cell right now
    busy = []
    while not busy:
        busy = [w for w, keys in client.processing().items() if keys]
        assert time.monotonic() < deadline and thread.is_alive()
    pids = client.run(os.getpid)
    finished = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in rows.glob("*/row.json")}
    os.kill(pids[busy[0]], signal.SIGKILL)
    thread.join(timeout=120)
    first = result["run"]
    assert first.counts["lost"] >= 1 and not first.complete
    assert first.counts["missing"] == first.counts["lost"]
    for p, (data, mtime) in finished.items():  # not lost, not rewritten
        assert p.read_bytes() == data and p.stat().st_mtime_ns == mtime
    missing = pending_cells(study, out)
    assert len(missing) == first.counts["missing"]
    resumed = run_study(study, out, engine="dask", client=client)
    assert resumed.complete and resumed.counts["computed"] == len(missing)
    assert resumed.counts["skipped"] == 6 - len(missing)
    assert without_timings(resumed.rows) == without_timings(seq.rows)
    rmse = np.array([r["rmse_deg_knee_flexion"] for r in resumed.rows])
    assert np.all(np.isfinite(rmse)) and np.all(rmse < 5.0)
