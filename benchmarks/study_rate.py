"""Study throughput: cells per minute, sequentially and on Dask with 1 and 2 workers, the
engine's per-cell overhead and what the per-process solver cache saves.

Two studies, each run ``--reps`` times into a fresh folder (no resume):

- ``check``: the shipped example ``examples/studies/reachability.toml`` (K1 and L5 over
  20 generated subjects: 40 static reachability checks, ~0.2 s each, most of it building
  the problem for the subject);
- ``simulate``: K1 closed loops of 2 s with RTI/OSQP, 2 generated subjects x 6 seeds (12
  cells; the controller of a subject is built once per process and reused by its seeds).

Engines: ``sequential`` (this process), ``dask-1`` and ``dask-2`` (a fresh LocalCluster
of 1 or 2 worker processes per repetition, as ``emsmpc study`` makes one; its start-up
is timed apart and not in the rate, the workers' first imports are).

Per-cell overhead of the engine: (a) per run, (run time x worker processes - the time
spent inside the cells, from the rows' ``cell_time_s``) / cells: what the engine (and
idle slots) cost per cell, measured within one run and so robust to the machine's load;
(b) (T_dask-1 - T_sequential) / cells on the check study (noisy on a shared machine);
(c) a warm worker's round trip of a no-op task through
``Client.submit`` and ``distributed.wait``, the engine's floor. Cache: the simulate
study sequentially with the cache off (``emsmpc.studies.cells.CACHE_SIZE = 0``: every
cell builds its controller) against on.

Writes ``benchmarks/results/study_rate.json`` and ``study_rate.md``; ``--quick`` (4 check
cells, 2 simulate cells, one repetition) writes ``study_rate_quick.*``.

    python benchmarks/study_rate.py [--quick] [--reps 3]
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import machine_info, script_parser, write_results

from emsmpc.studies import cells as cells_mod
from emsmpc.studies import load_study, run_study
from emsmpc.studies.description import study_from_mapping

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "studies" / "reachability.toml"


def simulate_study(subjects: int, seeds: int, duration: float):
    """The simulate benchmark study: K1 closed loops, generated subjects x seeds."""
    data = {
        "study": {"name": "simulate-rate", "run": ["simulate"], "seeds": list(range(seeds))},
        "subjects": {"generated": {"seed": 5, "female": {
            "count": subjects, "body_mass_kg": [55.0, 85.0], "height_m": [1.55, 1.80]}}},
        "exercises": {"problems": ["K1"]},
        "settings": {"duration": duration, "deadline_s": 1.0},
        "outputs": {"summary_plot": False},
    }
    return study_from_mapping(data, source="benchmarks/study_rate.py")


def check_study(quick: bool):
    study = load_study(EXAMPLE)
    if quick:
        from dataclasses import replace

        study = replace(study, cells=study.cells[:4], outputs=replace(study.outputs,
                                                                      summary_plot=False))
    else:
        from dataclasses import replace

        study = replace(study, outputs=replace(study.outputs, summary_plot=False))
    return study


def _noop(x: int) -> int:
    return x


def run_once(study, engine: str, workers: int) -> dict:
    """One run of ``study`` into a fresh folder: elapsed (s, cells only), start-up (s),
    cells per minute."""
    out = Path(tempfile.mkdtemp(prefix="study-rate-"))
    try:
        startup = 0.0
        if engine == "sequential":
            t0 = time.perf_counter()
            run = run_study(study, out, engine="sequential")
            elapsed = time.perf_counter() - t0
        else:
            from distributed import Client, LocalCluster

            t0 = time.perf_counter()
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
            startup = time.perf_counter() - t0
            try:
                t0 = time.perf_counter()
                run = run_study(study, out, engine="dask", client=client)
                elapsed = time.perf_counter() - t0
            finally:
                client.close()
                cluster.close()
        assert run.complete, run.counts
        n = len(study.cells)
        inside = sum(r["cell_time_s"] for r in run.rows)
        slots = 1 if engine == "sequential" else workers
        return {"elapsed_s": elapsed, "startup_s": startup, "cells": n,
                "cells_per_min": 60.0 * n / elapsed, "counts": run.counts,
                "cell_s": inside / n,
                # the time of the run's worker slots spent outside the cells, per cell
                "engine_ms_per_cell": 1e3 * (elapsed * slots - inside) / n}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def roundtrip_ms(n: int) -> dict:
    """A warm worker's no-op task round trip (ms per task, n tasks one after another and
    n at once)."""
    from distributed import Client, LocalCluster, wait

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    try:
        client.submit(_noop, -1).result()
        t0 = time.perf_counter()
        for i in range(n):
            client.submit(_noop, i, pure=False).result()
        serial = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        wait([client.submit(_noop, i, pure=False) for i in range(n)])
        batch = (time.perf_counter() - t0) / n
    finally:
        client.close()
        cluster.close()
    return {"one_at_a_time_ms": 1e3 * serial, "all_at_once_ms": 1e3 * batch, "tasks": n}


def _span(values: list[float]) -> dict:
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "values": [float(x) for x in v]}


def markdown(res: dict, path: Path) -> None:
    lines = [
        "# Study throughput (emsmpc study)",
        "",
        f"Machine: {res['machine']['platform']}, {res['cpus']} CPUs; {res['reps']} "
        "repetitions, median [min, max]. A fresh LocalCluster per Dask run (its start-up "
        "apart, the workers' first imports inside the run). Timings on this shared "
        "machine vary by 20-50 %. Load average (1 min) before the run "
        f"{res['load_average_before'][0]:.1f}, after {res['load_average_after'][0]:.1f}: "
        "above 1, other processes took cores from the workers (2 workers then cannot "
        "beat 1).",
        "",
        "| study | cells | engine | cells/min | run s | cluster start-up s | in a cell s | "
        "engine ms per cell |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, study in res["studies"].items():
        for engine, r in study["engines"].items():
            rate, el, st = r["cells_per_min"], r["elapsed_s"], r["startup_s"]
            lines.append(
                f"| {name} | {study['cells']} | {engine} | {rate['median']:.0f} "
                f"[{rate['min']:.0f}, {rate['max']:.0f}] | {el['median']:.1f} | "
                f"{st['median']:.1f} | {r['cell_s']['median']:.2f} | "
                f"{r['engine_ms_per_cell']['median']:.0f} "
                f"[{r['engine_ms_per_cell']['min']:.0f}, "
                f"{r['engine_ms_per_cell']['max']:.0f}] |")
    o = res["overhead"]
    lines += [
        "",
        "Per-cell overhead of the engine:",
        "",
        "- engine ms per cell (table): (run time x worker processes - the time spent "
        "inside the cells) / cells, from the same run: scheduling, transfers, the workers' "
        "first imports and idle slots at the end, per cell;",
        f"- dask-1 minus sequential on the check study: {o['dask1_minus_seq_ms']['median']:.0f} "
        f"ms per cell [{o['dask1_minus_seq_ms']['min']:.0f}, "
        f"{o['dask1_minus_seq_ms']['max']:.0f}] (the worker's imports spread over "
        f"{res['studies']['check']['cells']} cells included);",
        f"- a warm worker's no-op task: {o['roundtrip']['one_at_a_time_ms']:.1f} ms one at a "
        f"time, {o['roundtrip']['all_at_once_ms']:.2f} ms each when "
        f"{o['roundtrip']['tasks']} are submitted at once.",
        "",
        "Per-process cache (simulate study, sequential):",
        "",
    ]
    c = res["cache"]
    lines += [
        f"- cache on: {c['on_s']['median']:.1f} s, off: {c['off_s']['median']:.1f} s for "
        f"{res['studies']['simulate']['cells']} cells: saves "
        f"{c['saved_s_per_cell']:.2f} s per cell ({100 * c['saved_fraction']:.0f} %); a "
        f"controller build takes {c['build_s_median']:.2f} s, a cached one "
        f"{1e3 * c['hit_s_median']:.2f} ms.",
        "",
    ]
    path.write_text("\n".join(lines))


def main() -> None:
    parser = script_parser(__doc__)
    parser.add_argument("--reps", type=int, default=3, help="repetitions per engine")
    args = parser.parse_args()
    reps = 1 if args.quick else args.reps
    studies = {"check": check_study(args.quick),
               "simulate": simulate_study(1 if args.quick else 2, 2 if args.quick else 6,
                                          0.5 if args.quick else 2.0)}
    res: dict = {"machine": machine_info(), "cpus": os.cpu_count(), "reps": reps,
                 "quick": args.quick, "studies": {},
                 "load_average_before": list(os.getloadavg())}
    for name, study in studies.items():
        engines = {}
        for engine, workers in (("sequential", 1), ("dask-1", 1), ("dask-2", 2)):
            runs = []
            for _ in range(reps):
                cells_mod.clear_cache()
                runs.append(run_once(study, "sequential" if engine == "sequential"
                                     else "dask", workers))
                print(f"{name} {engine}: {runs[-1]['cells_per_min']:.0f} cells/min "
                      f"({runs[-1]['elapsed_s']:.1f} s)", flush=True)
            engines[engine] = {k: _span([r[k] for r in runs])
                               for k in ("cells_per_min", "elapsed_s", "startup_s", "cell_s",
                                         "engine_ms_per_cell")}
        res["studies"][name] = {"cells": len(study.cells), "engines": engines}
    chk = res["studies"]["check"]
    n = chk["cells"]
    diffs = [1e3 * (d - s) / n for d, s in zip(chk["engines"]["dask-1"]["elapsed_s"]["values"],
                                               chk["engines"]["sequential"]["elapsed_s"]["values"],
                                               strict=True)]
    res["overhead"] = {"dask1_minus_seq_ms": _span(diffs),
                       "roundtrip": roundtrip_ms(20 if args.quick else 200)}
    # the cache: the simulate study sequentially, off and on
    sim = studies["simulate"]
    on, off, builds, hits = [], [], [], []
    for _ in range(reps):
        for size, store in ((0, off), (16, on)):
            cells_mod.clear_cache()
            cells_mod.CACHE_SIZE = size
            out = Path(tempfile.mkdtemp(prefix="study-cache-"))
            t0 = time.perf_counter()
            run = run_study(sim, out, engine="sequential")
            store.append(time.perf_counter() - t0)
            if size:
                builds += [r["build_time_s"] for r in run.rows if not r["cache_hit"]]
                hits += [r["build_time_s"] for r in run.rows if r["cache_hit"]]
            shutil.rmtree(out, ignore_errors=True)
    cells_mod.CACHE_SIZE = 16
    saved = (np.median(off) - np.median(on)) / len(sim.cells)
    res["cache"] = {"on_s": _span(on), "off_s": _span(off), "saved_s_per_cell": float(saved),
                    "saved_fraction": float(1 - np.median(on) / np.median(off)),
                    "build_s_median": float(np.median(builds)),
                    "hit_s_median": float(np.median(hits)) if hits else float("nan")}
    res["load_average_after"] = list(os.getloadavg())
    write_results(res, args.out, "study_rate", args.quick, markdown)


if __name__ == "__main__":
    main()
