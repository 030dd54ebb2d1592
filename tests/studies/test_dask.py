"""Studies on Dask distributed: a LocalCluster gives the sequential table; a killed
worker loses no finished cell and the resumed run completes the rest.

The cluster (2 worker processes, 1 thread each) is made once for this file; both tests
are here so that the suite's parallel runners start it once.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
from helpers import cores_to_ourselves
from study_helpers import ONE_SUBJECT, SIMULATE, study_file

from emsmpc.studies import pending_cells, read_csv_table, run_study, without_timings


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """A LocalCluster of 2 worker processes (1 thread each) for the module. A task whose
    worker dies is not retried (allowed-failures 0), so a killed worker's cell is lost
    to this run and left for the resumed one. The cluster holds the suite's cores lock
    while it lives, so no real-time test runs beside it."""
    import dask
    from distributed import Client, LocalCluster

    with (cores_to_ourselves(tmp_path_factory),
          dask.config.set({"distributed.scheduler.allowed-failures": 0})):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        c = Client(cluster)
        yield c
        c.close()
        cluster.close()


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



@pytest.mark.slow
def test_a_killed_worker_loses_no_finished_cell_and_the_rerun_completes(client, tmp_path):
    study = study_file(tmp_path, SIMULATE)
    assert len(study.cells) == 4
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
        time.sleep(0.01)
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
    assert resumed.counts["skipped"] == 4 - len(missing)
    assert without_timings(resumed.rows) == without_timings(seq.rows)
    rmse = np.array([r["rmse_deg_knee_flexion"] for r in resumed.rows])
    assert np.all(np.isfinite(rmse)) and np.all(rmse < 5.0)


def test_a_running_scheduler_by_address(client, tmp_path, capsys):
    """``--scheduler ADDRESS``: the same cells on a cluster the study did not start, through
    the command line (its own client, closed at the end; the cluster keeps running)."""
    from emsmpc.cli import main

    path = tmp_path / "one.toml"
    path.write_text(ONE_SUBJECT + '[exercises]\nproblems = ["K1"]\n[settings]\n'
                    "strength_scale = [0.8, 1.0]\n[outputs]\nsummary_plot = false\n")
    address = client.scheduler.address
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--scheduler", address]) == 0
    assert f"on the Dask scheduler {address}" in capsys.readouterr().out
    rows = read_csv_table(out / "results.csv")
    assert [r["status"] for r in rows] == ["ok", "ok"]
    margins = [float(r["margin_min"]) for r in rows]
    assert margins[1] > margins[0] > 0  # more strength, more margin
    assert client.nthreads()  # the cluster is still there
