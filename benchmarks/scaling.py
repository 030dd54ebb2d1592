"""Per-step time of RTI against horizon length and model size, in the reference closed loop.

Question: how does the real-time iteration's cost per sample grow with the horizon N and
with the number of free joints, and where does it cross the 20 ms sample period?

Every case runs ``RtiController(problem, qp="osqp", deadline_s=10.0)`` (OSQP, the former
default; default transcription) in the closed loop of docs/problems.md exactly as
``benchmarks/mpc_step.py`` does (``closed_loop``: plant 20 % weaker, piecewise
recruitment, nominal noise, seed 0); the relaxed deadline makes every sample planned, so
the distribution is the solver's, not the fallbacks'. Series:

- horizon: N in {10, 25, 50, 100} on K1 (5 s: one period, 250 steps) and on L5 (4.5 s:
  the rotation out, hold and back, 225 steps), N passed as a problem keyword;
- model size: ``problems.chain(SCALING_CHAIN[n - 1])`` for n = 1 ... 5 free joints at the
  default N = 25, over 8.5 s (425 steps): the chains follow L5's timeline, in which
  knee, ankle and abduction only move from 4.5 s to 8.5 s, so a shorter run would time
  the 1- to 4-joint chains holding still while L5 moves.

Each case runs in its own Python process with its own empty ``EMSMPC_CACHE_DIR``
(nothing cached in memory or compiled on disk is shared between cases; the process start
is not timed). Reported per case: problem and controller build
times, the setup inside ``closed_loop`` (controller reset with its initial Ipopt solve,
plant construction), the first step on its own (warm-up) and, over the remaining steps,
solve / preparation / feedback time (min, median, p90, p99, max; ms), steps above 20 ms,
tracking RMSE per joint (deg), nx, nu, NLP and QP sizes. Per horizon series, a
least-squares line median(N) = intercept + slope N (ms, ms per stage) for solve, prep
and feedback, and the ratio t(N_max) / t(N_min) against N_max / N_min (10 = linear);
per size series a power-law exponent of median solve time against nx.

``--quick``: N in {5, 10} on K1 plus the 2-joint chain, 0.1 s each; writes
``scaling_quick.*`` (not tracked).

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/scaling.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine_info, script_parser

RELAXED_S = 10.0  # s, controller deadline: every sample is planned
SAMPLE_S = 0.02  # s, the reference problems' sample period (the real deadline)
SEED = 0
CASE_LIMIT_S = 900.0  # s, wall-clock limit of one case's process
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
QUANTILES = ("min", "median", "p90", "p99", "max")


# ---------------------------------------------------------------------------------------
# Cases


def cases(quick: bool) -> list[dict[str, Any]]:
    """The cases, in run order: dicts with series, problem, free_joints (chains), N, duration_s."""
    from emsmpc.ocp.problems import SCALING_CHAIN

    def chain_case(n: int, duration: float) -> dict[str, Any]:
        return {"series": "size", "problem": f"L{n}", "free_joints": list(SCALING_CHAIN[n - 1]),
                "N": None, "duration_s": duration}

    if quick:
        out = [{"series": "horizon", "problem": "K1", "free_joints": None, "N": n,
                "duration_s": 0.1} for n in (5, 10)]
        return [*out, chain_case(2, 0.1)]
    out = [{"series": "horizon", "problem": "K1", "free_joints": None, "N": n,
            "duration_s": 5.0} for n in (10, 25, 50, 100)]
    out += [{"series": "horizon", "problem": "L5", "free_joints": None, "N": n,
             "duration_s": 4.5} for n in (10, 25, 50, 100)]
    out += [chain_case(n, 8.5) for n in range(1, 6)]
    return out


def label(case: dict[str, Any]) -> str:
    n = case["N"] if case["N"] is not None else "default"
    return f"{case['series']} {case['problem']} N={n} over {case['duration_s']:g} s"


# ---------------------------------------------------------------------------------------
# One case (child process)


def dist_ms(x_s: np.ndarray) -> dict[str, float]:
    """min, median, p90, p99, max (ms) of a vector of durations in s (NaN if empty)."""
    x = np.asarray(x_s, float) * 1e3
    if x.size == 0:
        return {k: float("nan") for k in QUANTILES}
    return {"min": float(x.min()), "median": float(np.median(x)),
            "p90": float(np.percentile(x, 90)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max())}


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """Build the problem and the RTI controller, run the closed loop; the case's record."""
    import emsmpc
    from emsmpc.controllers.rti import RtiController
    from emsmpc.ocp import problems
    from emsmpc.sim.closed_loop import closed_loop

    kw = {} if case["N"] is None else {"N": int(case["N"])}
    t0 = time.perf_counter()
    if case["free_joints"] is not None:
        problem = problems.chain(tuple(case["free_joints"]), **kw)
    else:
        problem = problems.PROBLEMS[case["problem"]](**kw)
    problem_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctrl = RtiController(problem, qp="osqp", deadline_s=RELAXED_S)
    build_s = time.perf_counter() - t0
    tag = f"{problem.name} N={problem.N}"

    def progress(k: int, K: int, cmd) -> None:
        if k % 50 == 0 or k == K - 1:
            print(f"    {tag}: step {k + 1}/{K}, {cmd.solve_time_s * 1e3:.2f} ms", flush=True)

    t0 = time.perf_counter()
    trace = closed_loop(problem, ctrl, duration=case["duration_s"], seed=SEED,
                        progress=progress)
    loop_s = time.perf_counter() - t0
    m = trace.metrics
    solve = trace.solve_time_s[1:]
    worst = max(m["rmse_deg"], key=m["rmse_deg"].get)
    model = problem.model
    stage_lin = getattr(ctrl, "_stage_lin", None)
    return {
        **case,
        "problem": problem.name,
        "N": problem.N,
        "horizon_s": problem.N * problem.dt,
        "dt_s": problem.dt,
        "free_joints": list(model.free_joints),
        "n_free_joints": model.nq,
        "nx": model.nx,
        "nu": model.nu,
        "package_path": str(Path(emsmpc.__file__).resolve().parent),
        "controller": ctrl.name,
        "controller_options": {k: getattr(ctrl, k) for k in ("qp", "linearisation", "drive")
                               if isinstance(getattr(ctrl, k, None), str)},
        # How the controller's stage linearisation runs (C compiled now / cached / VM) and
        # its compile time, where the controller has one (private attributes; else None).
        "linearisation_status": _str_or_none(getattr(stage_lin, "status", None)),
        "compile_s": _float_or_none(getattr(stage_lin, "compile_time_s", None)),
        "transcription": ctrl.transcription.options.scheme.value,
        "condensed": bool(getattr(ctrl, "condensed", False)),
        "nlp_variables": int(ctrl.transcription.n_w),
        # The controller keeps its QP size in private attributes; None if it stops doing so.
        "qp_variables": _int_or_none(getattr(ctrl, "_n_v", None)),
        "qp_constraints": _int_or_none(getattr(ctrl, "_n_g", None)),
        "steps": len(trace.status),
        "problem_build_s": problem_s,
        "controller_build_s": build_s,
        "loop_setup_s": loop_s - trace.wall_time_s,
        "loop_wall_s": trace.wall_time_s,
        "wall_per_step_ms": trace.wall_time_s / max(1, len(trace.status)) * 1e3,
        "warmup_step_ms": {"solve": float(trace.solve_time_s[0] * 1e3),
                           "prep": float(trace.prep_time_s[0] * 1e3),
                           "feedback": float(trace.feedback_time_s[0] * 1e3)},
        "solve_ms": dist_ms(solve),
        "prep_ms": dist_ms(trace.prep_time_s[1:]),
        "feedback_ms": dist_ms(trace.feedback_time_s[1:]),
        "steps_over_20ms": int(np.sum(solve > SAMPLE_S)),
        "rmse_deg": m["rmse_deg"],
        "rmse_worst_joint": worst,
        "rmse_worst_deg": m["rmse_deg"][worst],
        "peak_error_deg": m["peak_error_deg"],
        "total_stimulation_s": m["total_stimulation_s"],
        "statuses": m["statuses"],
        "fallbacks": m["fallbacks"],
    }


def _int_or_none(v: object) -> int | None:
    return int(v) if isinstance(v, (int, np.integer)) else None


def _float_or_none(v: object) -> float | None:
    return float(v) if isinstance(v, (int, float, np.number)) else None


def _str_or_none(v: object) -> str | None:
    return v if isinstance(v, str) else None


# ---------------------------------------------------------------------------------------
# The parent: cases one after another, each in its own process


def snapshot_package(dest: Path) -> dict[str, Any]:
    """Copy ``emsmpc/`` (sources only) to ``dest/emsmpc`` so that every case imports the
    same code even if the working tree changes during the run; its SHA-256 and file count."""
    src = Path(__file__).resolve().parents[1] / "emsmpc"
    shutil.copytree(src, dest / "emsmpc", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    digest = hashlib.sha256()
    files = sorted(p for p in (dest / "emsmpc").rglob("*") if p.is_file())
    for f in files:
        digest.update(str(f.relative_to(dest)).encode() + b"\0" + f.read_bytes())
    return {"sha256": digest.hexdigest(), "files": len(files)}


def child_env(package_root: Path) -> dict[str, str]:
    """The environment of a case's process: one BLAS/OpenMP thread unless set, and the
    package snapshot in ``package_root`` first on the path."""
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(package_root), env.get("PYTHONPATH")) if p
    )
    return env


def run_in_process(case: dict[str, Any], env: dict[str, str]) -> dict[str, Any]:
    """Run one case in a fresh Python process; its record, or one with ``error`` set."""
    with tempfile.TemporaryDirectory(prefix="scaling_") as tmp:
        out = Path(tmp) / "record.json"
        # A fresh, empty on-disk cache of compiled Functions (emsmpc.codegen) per case.
        env = {**env, "EMSMPC_CACHE_DIR": str(Path(tmp) / "cache")}
        cmd = [sys.executable, str(Path(__file__).resolve()), "--case", json.dumps(case),
               "--record", str(out)]
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, env=env, stderr=subprocess.PIPE, text=True,
                                  timeout=CASE_LIMIT_S)
            code, err = proc.returncode, proc.stderr
        except subprocess.TimeoutExpired as exc:
            code, err = None, f"stopped at the {CASE_LIMIT_S:g} s limit: {exc}"
        wall = time.perf_counter() - t0
        rec = json.loads(out.read_text()) if out.exists() else dict(case)
    rec["process_wall_s"] = wall
    rec["load_average_1min"] = {"before": load, "after": os.getloadavg()[0]}
    if code != 0 or "solve_ms" not in rec:
        rec["error"] = (err or "")[-2000:] or f"process exited with code {code}"
    return rec


def line_fit(x: list[float], y: list[float]) -> dict[str, float]:
    """Least-squares y = intercept + slope x; slope, intercept and R^2 (NaN if < 2 points)."""
    xa, ya = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    if xa.size < 2 or np.ptp(xa) == 0:
        return {"slope": float("nan"), "intercept": float("nan"), "r2": float("nan")}
    slope, intercept = np.polyfit(xa, ya, 1)
    res = ya - (intercept + slope * xa)
    ss = float(np.sum((ya - ya.mean()) ** 2))
    return {"slope": float(slope), "intercept": float(intercept),
            "r2": float(1.0 - np.sum(res**2) / ss) if ss > 0 else float("nan")}


def horizon_fits(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Per problem of the horizon series: linear fits of the medians against N, and the
    ratio of the median solve time at the largest N to that at the smallest."""
    out: dict[str, Any] = {}
    for name in dict.fromkeys(r["problem"] for r in records if r["series"] == "horizon"):
        rows = sorted((r for r in records if r["series"] == "horizon" and r["problem"] == name
                       and "error" not in r), key=lambda r: r["N"])
        if not rows:
            continue
        Ns = [r["N"] for r in rows]
        fit: dict[str, Any] = {"N": Ns}
        for key, phase, q in (("solve", "solve", "median"), ("prep", "prep", "median"),
                              ("feedback", "feedback", "median"), ("solve_p99", "solve", "p99")):
            f = line_fit(Ns, [r[f"{phase}_ms"][q] for r in rows])
            fit[key] = {"slope_ms_per_stage": f["slope"], "intercept_ms": f["intercept"],
                        "r2": f["r2"]}
        lo, hi = rows[0], rows[-1]
        fit["ratio"] = {
            "N_min": lo["N"], "N_max": hi["N"],
            "solve_median_ratio": hi["solve_ms"]["median"] / lo["solve_ms"]["median"],
            "prep_median_ratio": hi["prep_ms"]["median"] / lo["prep_ms"]["median"],
            "feedback_median_ratio": hi["feedback_ms"]["median"] / lo["feedback_ms"]["median"],
            "linear_ratio": hi["N"] / lo["N"],
        }
        out[name] = fit
    return out


def size_fit(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Power law median solve ms = c nx^k over the size series (least squares in logs)."""
    rows = sorted((r for r in records if r["series"] == "size" and "error" not in r),
                  key=lambda r: r["nx"])
    out: dict[str, Any] = {"nx": [r["nx"] for r in rows]}
    for phase in ("solve", "prep", "feedback"):
        f = line_fit([math.log(r["nx"]) for r in rows],
                     [math.log(r[f"{phase}_ms"]["median"]) for r in rows])
        out[phase] = {"exponent_vs_nx": f["slope"], "coefficient_ms": math.exp(f["intercept"])
                      if math.isfinite(f["intercept"]) else float("nan"), "r2_log": f["r2"]}
    if len(rows) >= 2:
        out["ratio_largest_over_smallest"] = {
            "nx": [rows[0]["nx"], rows[-1]["nx"]],
            "solve_median_ratio": rows[-1]["solve_ms"]["median"] / rows[0]["solve_ms"]["median"],
        }
    return out


def code_version() -> dict[str, Any]:
    """The commit measured, and whether ``emsmpc/`` or this script differ from it."""
    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        res = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)
        return res.stdout.rstrip() if res.returncode == 0 else ""

    changed = git("status", "--porcelain", "--", "emsmpc")
    return {"commit": git("rev-parse", "HEAD") or "unknown",
            "emsmpc_modified": bool(changed),
            "emsmpc_changed_files": [line[3:] for line in changed.splitlines()]}


def versions() -> dict[str, str]:
    """Versions of the libraries in the timed path."""
    import casadi
    import osqp
    import scipy

    return {"casadi": casadi.__version__, "osqp": osqp.__version__,
            "scipy": scipy.__version__, "numpy": np.__version__}


# ---------------------------------------------------------------------------------------
# Output


def write_markdown(res: dict[str, Any], path: Path) -> None:
    """The tables of ``res`` (see :func:`main`) as markdown."""
    mi = res["machine_info"]
    s = res["settings"]
    dirty = " (emsmpc/ modified)" if res["code"]["emsmpc_modified"] else ""
    lines = [
        "# RTI step time against horizon length and model size (closed loop, nominal noise)",
        "",
        f"Machine: {mi['processor']}, {mi['platform']}, {res['environment']['cpu_count']} "
        f"cores; casadi {res['versions']['casadi']}, osqp {res['versions']['osqp']}; "
        f"OMP_NUM_THREADS={res['environment']['OMP_NUM_THREADS']}. Commit "
        f"{res['code']['commit'][:10]}{dirty}, snapshot sha256 "
        f"{res['code']['snapshot']['sha256'][:12]}."
        f" RTI-OSQP, relaxed deadline {s['relaxed_deadline_s']} s, seed {s['seed']}, "
        f"{s['noise']} noise; each case in its own process. Times in ms over all steps but "
        "the first (warm-up, reported separately); '> 20 ms' counts steps above the sample.",
        "",
    ]
    header = ("| problem | N | nx | nu | QP vars | steps | build s (C compile, lin.) | "
              "warm-up ms | solve ms min / median / p90 / p99 / max | prep ms median / p99 | "
              "feedback ms median / p99 | "
              "> 20 ms | RMSE deg (worst joint) |")
    for series, title in (("horizon", "## Horizon length"),
                          ("size", "## Model size (free joints), default N")):
        rows = [r for r in res["cases"] if r["series"] == series]
        if not rows:
            continue
        lines += [title, "", header, "|" + "---|" * 13]
        for r in rows:
            if "error" in r:
                lines.append(f"| {r['problem']} | {r.get('N')} | | | | | | | failed: "
                             f"{r['error'].splitlines()[-1][:80] if r['error'] else ''} "
                             "| | | | |")
                continue
            sv, pv, fv = r["solve_ms"], r["prep_ms"], r["feedback_ms"]
            lines.append(
                f"| {r['problem']} | {r['N']} | {r['nx']} | {r['nu']} | "
                f"{r['qp_variables'] if r['qp_variables'] is not None else '-'} | "
                f"{r['steps']} | {r['controller_build_s']:.1f}"
                + (f" ({r['compile_s']:.1f} C, {r['linearisation_status']})"
                   if r.get("compile_s") is not None else "")
                + " | "
                f"{r['warmup_step_ms']['solve']:.1f} | "
                + " / ".join(f"{sv[q]:.2f}" for q in QUANTILES)
                + f" | {pv['median']:.2f} / {pv['p99']:.2f} | {fv['median']:.2f} / "
                f"{fv['p99']:.2f} | {r['steps_over_20ms']} | {r['rmse_worst_deg']:.2f} "
                f"({r['rmse_worst_joint']}) |"
            )
        lines.append("")
    if res["horizon_fits"]:
        lines += ["## Least-squares fit of the median against N", "",
                  "| problem | N | solve slope ms/stage | solve intercept ms | R^2 | prep slope "
                  "| feedback slope | t(N_max)/t(N_min) solve / prep / feedback | linear |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, f in res["horizon_fits"].items():
            ra = f["ratio"]
            lines.append(
                f"| {name} | {', '.join(map(str, f['N']))} | "
                f"{f['solve']['slope_ms_per_stage']:.4f} | {f['solve']['intercept_ms']:.3f} | "
                f"{f['solve']['r2']:.3f} | {f['prep']['slope_ms_per_stage']:.4f} | "
                f"{f['feedback']['slope_ms_per_stage']:.4f} | "
                f"{ra['solve_median_ratio']:.2f} / {ra['prep_median_ratio']:.2f} / "
                f"{ra['feedback_median_ratio']:.2f} | {ra['linear_ratio']:g} |"
            )
        lines.append("")
    sf = res["size_fit"]
    if len(sf.get("nx", [])) >= 2:
        lines += [
            f"Model size: median solve time ~ nx^k with k = {sf['solve']['exponent_vs_nx']:.2f}"
            f" (prep {sf['prep']['exponent_vs_nx']:.2f}, feedback "
            f"{sf['feedback']['exponent_vs_nx']:.2f}; least squares in logs over nx = "
            f"{', '.join(map(str, sf['nx']))}).", ""]
    lines += ["RMSE per joint (deg):", ""]
    for r in res["cases"]:
        if "error" not in r:
            per = ", ".join(f"{j} {v:.2f}" for j, v in r["rmse_deg"].items())
            lines.append(f"- {r['series']} {r['problem']} N={r['N']}: {per}")
    lines += ["", f"Total run time {res['run_wall_s']:.0f} s."]
    path.write_text("\n".join(lines) + "\n")


def write_plot(res: dict[str, Any], path: Path) -> None:
    """Two panels: median and p99 solve time against N (K1, L5) and against nx (chains)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in res["cases"] if "error" not in r]
    fig, (ax_n, ax_x) = plt.subplots(1, 2, figsize=(11, 4.4))
    for ax in (ax_n, ax_x):
        ax.set_xscale("log")
        ax.set_yscale("log")
    colors = {"K1": "tab:blue", "L5": "tab:red"}
    all_N: set[int] = set()
    for name in dict.fromkeys(r["problem"] for r in ok if r["series"] == "horizon"):
        rows = sorted((r for r in ok if r["series"] == "horizon" and r["problem"] == name),
                      key=lambda r: r["N"])
        N = [r["N"] for r in rows]
        all_N |= set(N)
        c = colors.get(name, None)
        ax_n.plot(N, [r["solve_ms"]["median"] for r in rows], "o-", color=c,
                  label=f"{name} (nx {rows[0]['nx']}) median")
        ax_n.plot(N, [r["solve_ms"]["p99"] for r in rows], "s--", color=c, mfc="none",
                  label=f"{name} (nx {rows[0]['nx']}) p99")
    ax_n.set_xlabel("horizon N (stages of 20 ms)")
    ax_n.set_title("RTI step time vs horizon")
    rows = sorted((r for r in ok if r["series"] == "size"), key=lambda r: r["nx"])
    if rows:
        nx = [r["nx"] for r in rows]
        ax_x.plot(nx, [r["solve_ms"]["median"] for r in rows], "o-", color="k", label="median")
        ax_x.plot(nx, [r["solve_ms"]["p99"] for r in rows], "s--", color="k", mfc="none",
                  label="p99")
        ax_x.set_title(f"RTI step time vs model size (N = {rows[0]['N']})")
    ax_x.set_xlabel("state dimension nx (L1 knee only ... L5 all five joints)")
    deadline_ms = SAMPLE_S * 1e3
    for ax in (ax_n, ax_x):
        ax.axhline(deadline_ms, color="tab:gray", lw=1.2, ls=":",
                   label="20 ms deadline (sample period)")
        ax.set_ylabel("solve time per step (ms)")
        ax.minorticks_off()
        lo, hi = ax.get_ylim()
        ax.set_ylim(min(lo, deadline_ms / 1.5), max(hi, deadline_ms * 1.5))
        lo, hi = ax.get_ylim()
        ticks = [v for v in (0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000)
                 if lo <= v <= hi]
        ax.set_yticks(ticks, [f"{v:g}" for v in ticks])
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=8)
    if all_N:
        ax_n.set_xticks(sorted(all_N), [str(n) for n in sorted(all_N)])
        ax_n.set_xlim(min(all_N) / 1.25, max(all_N) * 1.25)
    if rows:
        ax_x.set_xticks(nx, [f"{r['nx']}\n{r['problem']}" for r in rows])
        ax_x.set_xlim(min(nx) / 1.25, max(nx) * 1.25)
    for ax in (ax_n, ax_x):
        ax.minorticks_off()
    fig.suptitle("RTI-OSQP in the reference closed loop (first step excluded)"
                 + (" - quick run" if res["quick"] else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------


def _report(i: int, n: int, rec: dict[str, Any], t_start: float) -> None:
    """One progress line for a finished case."""
    if "error" in rec:
        print(f"[{i}/{n}] FAILED: {rec['error'][-400:]}", flush=True)
        return
    print(f"[{i}/{n}] {rec['problem']} N={rec['N']}: solve median "
          f"{rec['solve_ms']['median']:.2f} ms, p99 {rec['solve_ms']['p99']:.2f} ms, "
          f"RMSE {rec['rmse_worst_deg']:.2f} deg ({rec['rmse_worst_joint']}); "
          f"{rec['process_wall_s']:.1f} s (total {time.perf_counter() - t_start:.0f} s)",
          flush=True)


def main() -> None:
    parser = script_parser(__doc__)
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case
    parser.add_argument("--record", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        rec = run_case(json.loads(args.case))
        args.record.write_text(json.dumps(rec))
        return

    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    code = code_version()
    todo = cases(args.quick)
    records = []
    with tempfile.TemporaryDirectory(prefix="scaling_pkg_") as pkg:
        code["snapshot"] = snapshot_package(Path(pkg))
        env = child_env(Path(pkg))
        for i, case in enumerate(todo, 1):
            print(f"[{i}/{len(todo)}] {label(case)} ...", flush=True)
            rec = run_in_process(case, env)
            rec["imported_snapshot"] = rec.get("package_path") == str(
                (Path(pkg) / "emsmpc").resolve())
            records.append(rec)
            _report(i, len(todo), rec, t_start)
    code["at_end"] = code_version()
    res = {
        "benchmark": "scaling",
        "quick": args.quick,
        "machine_info": machine_info(),
        "versions": versions(),
        "code": code,
        "environment": {**{v: env.get(v) for v in THREAD_VARS}, "cpu_count": os.cpu_count()},
        "settings": {
            "controller": ("RtiController(problem, qp='osqp', deadline_s=10.0): OSQP, "
                           "default transcription"),
            "relaxed_deadline_s": RELAXED_S,
            "sample_period_s": SAMPLE_S,
            "seed": SEED,
            "noise": "nominal",
            "plant": "Plant.from_problem: T_max 20 % lower, piecewise recruitment, CVODES at "
                     "1 kHz output",
            "isolation": "each case in a fresh Python process with its own empty "
                         "EMSMPC_CACHE_DIR (no in-memory or on-disk cache shared between "
                         "cases); process start-up not timed; every case imports one "
                         "snapshot of emsmpc/ copied at the start (code.snapshot)",
            "warm_up": "the first step of each run is excluded from the distributions and "
                       "reported as warmup_step_ms",
            "units": "*_ms milliseconds, *_s seconds, *_deg degrees; nx, nu, N counts",
            "cases": [label(c) for c in todo],
        },
        "cases": records,
        "horizon_fits": horizon_fits(records),
        "size_fit": size_fit(records),
        "failed_cases": [label(r) for r in records if "error" in r],
    }
    res["run_wall_s"] = time.perf_counter() - t_start
    stem = "scaling_quick" if args.quick else "scaling"
    (args.out / f"{stem}.json").write_text(json.dumps(res, indent=2))
    write_markdown(res, args.out / f"{stem}.md")
    write_plot(res, args.out / f"{stem}.png")
    print((args.out / f"{stem}.md").read_text())
    print(f"wrote {args.out / stem}.json, .md, .png in {res['run_wall_s']:.0f} s", flush=True)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
