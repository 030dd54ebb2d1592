"""Cost of evaluating the assembled leg ODE and its Jacobian for the reference problems.

The MPC evaluates ``leg_ode(x, u, p)`` and d xdot / d(x, u) at every stage of every
step, so this is the inner cost of K1 and L5 (and L5 with fatigue states). For each:

- build: wall time of the problem factory and ``model.build_time_s`` (the LegModel),
  the time to build the Jacobian Function, instruction and node counts;
- ``vm``: CasADi's SX virtual machine, per evaluation: a ``map`` over K random
  states evaluated in one call on DM arguments converted beforehand, divided by K (so
  Python's call overhead is paid once per K evaluations); states q uniform in
  [q_min, q_max], qd ~ N(0, 1) rad/s, a and fitness uniform in [0, 1], u uniform in
  [0, 1], p nominal;
- ``c``: the same two Functions generated as C, compiled with ``-O2`` and loaded
  back, mapped the same way, when a C compiler is found; their outputs are checked
  against the VM's on the same batch (1e-10 relative, norm-wise per evaluation);
- ``python_call``: one call ``model.ode(x0, u, p)`` from Python with numpy arrays
  (mostly CasADi's call overhead: what a Python loop pays, not the ODE's cost).

Distributions (min, median, p90, p99, max) over repetitions, warm-up excluded.
Writes ``benchmarks/results/ode_eval.json`` and ``ode_eval.md``; ``--quick`` (20
states, 3 repetitions, no C) writes ``ode_eval_quick.*``.

    python benchmarks/ode_eval.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np
from _common import machine_info
from model_eval import compile_c, stats_us, time_python

from emsmpc.codegen import c_compiler
from emsmpc.ocp import problems

RESULTS = Path(__file__).resolve().parent / "results"
REL_TOL = 1e-10  # compiled C against the VM
CASES: list[tuple[str, Callable[[], problems.Problem]]] = [
    ("K1", problems.k1),
    ("L5", problems.l5),
    ("L5 fatigue", lambda: problems.l5(fatigue=True)),
]


def jacobian_function(ode: ca.Function) -> ca.Function:
    """(x, u, p) -> d xdot / d[x; u], (nx, nx + nu), built the way an NLP builder would."""
    x, u, p = (ca.SX.sym(n, ode.sparsity_in(i)) for i, n in enumerate(("x", "u", "p")))
    J = ca.jacobian(ode(x, u, p), ca.vertcat(x, u))
    return ca.Function("leg_ode_jac", [x, u, p], [J], ["x", "u", "p"], ["J"])


def random_batch(m, K: int, rng: np.random.Generator) -> list[np.ndarray]:
    """(nx, K), (nu, K), (np, K): K random states and controls, nominal parameters."""
    sl = m.slices()
    X = np.empty((m.nx, K))
    X[sl["q"]] = rng.uniform(m.q_min[:, None], m.q_max[:, None], (m.nq, K))
    X[sl["qd"]] = rng.normal(0.0, 1.0, (m.nq, K))
    X[2 * m.nq :] = rng.uniform(0.0, 1.0, (m.nx - 2 * m.nq, K))  # activation (and fitness)
    U = rng.uniform(0.0, 1.0, (m.nu, K))
    P = np.tile(m.p_nominal[:, None], (1, K))
    return [X, U, P]


def time_batch(f: ca.Function, batch: list[np.ndarray], reps: int) -> tuple[dict, np.ndarray]:
    """Per-evaluation time of ``f`` mapped over the batch, and the mapped output (dense).

    The batch is converted to DM once, outside the timing: numpy -> DM conversion costs
    about 0.1 us per element, more than the whole K1 ODE per evaluation.
    """
    K = batch[0].shape[1]
    F = f.map(K, "serial")
    args = [ca.DM(a) for a in batch]
    out = F(*args)  # warm-up, and the values to compare
    samples = []
    for _ in range(reps):
        t0 = time.perf_counter()
        F(*args)
        samples.append((time.perf_counter() - t0) / K)
    return stats_us(samples), np.asarray(ca.DM(out).full())


def max_rel_err(got: np.ndarray, ref: np.ndarray, K: int) -> float:
    """Largest over the K evaluations of ||got - ref||_inf / ||ref||_inf."""
    g = got.reshape(got.shape[0], K, -1)  # the map stacks evaluations side by side
    r = ref.reshape(ref.shape[0], K, -1)
    num = np.abs(g - r).max(axis=(0, 2))
    den = np.maximum(np.abs(r).max(axis=(0, 2)), np.finfo(float).tiny)
    return float((num / den).max())


def compiler_version(cc: str | None) -> str | None:
    if cc is None:
        return None
    res = subprocess.run([cc, "--version"], capture_output=True, text=True)
    return (res.stdout.splitlines() or [cc])[0]


def run_case(label: str, factory, K: int, reps: int, builds: int, py_reps: int,
             with_c: bool, rng: np.random.Generator) -> dict:
    problem_ms, model_ms = [], []
    for _ in range(builds):
        t0 = time.perf_counter()
        pr = factory()
        problem_ms.append((time.perf_counter() - t0) * 1e3)
        model_ms.append(pr.model.build_time_s * 1e3)
    m = pr.model
    ode = m.ode
    t0 = time.perf_counter()
    jac = jacobian_function(ode)
    jac_build_ms = (time.perf_counter() - t0) * 1e3
    batch = random_batch(m, K, rng)
    ode_vm, ode_ref = time_batch(ode, batch, reps)
    jac_vm, jac_ref = time_batch(jac, batch, reps)
    u = np.full(m.nu, 0.5)
    row = {
        "problem": label,
        "description": pr.description,
        "nx": m.nx, "nu": m.nu, "np": m.np_, "fatigue": m.fatigue,
        "build_ms": {
            "problem_median": float(np.median(problem_ms)),
            "model_median": float(np.median(model_ms)),
            "problem_samples": problem_ms,
            "jacobian": jac_build_ms,
        },
        "instructions": {"ode": ode.n_instructions(), "jacobian": jac.n_instructions()},
        "nodes": {"ode": ode.n_nodes(), "jacobian": jac.n_nodes()},
        "jacobian_shape": [jac.size1_out(0), jac.size2_out(0)],
        "jacobian_nnz": jac.nnz_out(0),
        "ode_us": {"vm": ode_vm},
        "jacobian_us": {"vm": jac_vm},
        "python_call_us": {"ode": time_python(ode, [pr.x0, u, m.p_nominal], py_reps)},
        "c_vs_vm": {"rel_tol": REL_TOL, "max_rel_err": None, "agree": None},
    }
    if not with_c:
        row["c_status"] = "skipped (quick mode)"
    else:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            compiled = compile_c([ode, jac], Path(tmp))
            if compiled is None:
                row["c_status"] = "no C compiler"
            else:
                row["c_status"] = "compiled"
                row["compile_c_s"] = time.perf_counter() - t0
                row["ode_us"]["c"], ode_c = time_batch(compiled[0], batch, reps)
                row["jacobian_us"]["c"], jac_c = time_batch(compiled[1], batch, reps)
                errs = {"ode": max_rel_err(ode_c, ode_ref, K),
                        "jacobian": max_rel_err(jac_c, jac_ref, K)}
                row["c_vs_vm"] = {"rel_tol": REL_TOL, "max_rel_err": errs,
                                  "agree": bool(max(errs.values()) <= REL_TOL)}
    row["jacobian_over_ode"] = {
        k: row["jacobian_us"][k]["median"] / row["ode_us"][k]["median"] for k in row["ode_us"]
    }
    return row


def run(quick: bool) -> dict:
    K = 20 if quick else 1000
    reps = 3 if quick else 40
    builds = 1 if quick else 5
    py_reps = 30 if quick else 2000
    rng = np.random.default_rng(0)
    cc = c_compiler()
    rows = []
    for label, factory in CASES:
        t0 = time.perf_counter()
        row = run_case(label, factory, K, reps, builds, py_reps, not quick, rng)
        rows.append(row)
        c_ode = row["ode_us"].get("c", {}).get("median", float("nan"))
        c_jac = row["jacobian_us"].get("c", {}).get("median", float("nan"))
        print(
            f"{label:<10s} nx {row['nx']:2d} | build {row['build_ms']['problem_median']:5.0f} ms"
            f" | ode {row['ode_us']['vm']['median']:6.2f} us (vm) {c_ode:5.2f} us (C)"
            f" | jac {row['jacobian_us']['vm']['median']:7.2f} us (vm) {c_jac:6.2f} us (C)"
            f" | C {row['c_status']}, agree {row['c_vs_vm']['agree']}"
            f" | {time.perf_counter() - t0:.1f} s",
            flush=True,
        )
    return {
        "benchmark": "ode_eval",
        "problem": "the reference problems' leg ODE leg_ode(x, u, p) and d xdot / d(x, u), "
                   "reference subject 75 kg 1.75 m male, seated",
        "quick": quick,
        "machine": machine_info(),
        "settings": {
            "map_size_K": K,
            "repetitions": reps,
            "builds": builds,
            "python_call_repetitions": py_reps,
            "states": "q ~ U[q_min, q_max], qd ~ N(0, 1) rad/s, a and fitness ~ U[0, 1], "
                      "u ~ U[0, 1], p nominal (zeros); seed 0",
            "python_call_args": "x0 (the problem's start state), u = 0.5, p nominal",
            "c_compiler": compiler_version(cc) if not quick else None,
            "c_flags": "-O2 -fPIC -shared",
        },
        "units": "times in microseconds per evaluation unless the key says ms or s",
        "problems": rows,
    }


def _fmt(d: dict, key: str, stat: str = "median", digits: int = 2) -> str:
    v = d.get(key)
    return f"{v[stat]:.{digits}f}" if v else "-"


def write_markdown(res: dict, path: Path) -> None:
    s = res["settings"]
    lines = [
        "# Leg ODE of the reference problems: evaluation cost",
        "",
        f"{res['machine']['platform']}, casadi {res['machine']['casadi']}"
        + (f", {s['c_compiler']}" if s["c_compiler"] else "")
        + (" (quick mode: few states and repetitions, no C)" if res["quick"] else ""),
        "",
        f"Median us per evaluation; `vm` = CasADi SX virtual machine, `C` = generated C "
        f"compiled {s['c_flags']}, both as a map over K = {s['map_size_K']} random states "
        f"evaluated once and divided by K, {s['repetitions']} repetitions. `py call` = one "
        "`model.ode(x0, u, p)` from Python with numpy arguments (call overhead, not ODE "
        "cost). Jacobian = d xdot / d(x, u), no CSE.",
        "",
        "| problem | nx | nu | build ms | ode instr | jac instr | jac nnz "
        "| ode vm | ode C | jac vm | jac C | jac/ode vm | jac/ode C | py call |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["problems"]:
        ratio = {k: f"{v:.1f}" for k, v in r["jacobian_over_ode"].items()}
        shape = r["jacobian_shape"]
        lines.append(
            f"| {r['problem']} | {r['nx']} | {r['nu']} | {r['build_ms']['problem_median']:.0f} "
            f"| {r['instructions']['ode']} | {r['instructions']['jacobian']} "
            f"| {r['jacobian_nnz']}/{shape[0] * shape[1]} "
            f"| {_fmt(r['ode_us'], 'vm')} | {_fmt(r['ode_us'], 'c')} "
            f"| {_fmt(r['jacobian_us'], 'vm')} | {_fmt(r['jacobian_us'], 'c')} "
            f"| {ratio['vm']} | {ratio.get('c', '-')} "
            f"| {r['python_call_us']['ode']['median']:.1f} |"
        )
    lines += [
        "",
        "Distributions, us per evaluation (min / median / p90 / max):",
        "",
        "| problem | function | vm | C |",
        "|---|---|---|---|",
    ]
    for r in res["problems"]:
        for name, key in (("ode", "ode_us"), ("jacobian", "jacobian_us")):
            cells = [
                " / ".join(_fmt(r[key], k, st) for st in ("min", "median", "p90", "max"))
                if k in r[key] else "-"
                for k in ("vm", "c")
            ]
            lines.append(f"| {r['problem']} | {name} | {cells[0]} | {cells[1]} |")
    lines += ["", "Generated C against the VM (same batch; largest norm-wise relative error):", ""]
    for r in res["problems"]:
        cv = r["c_vs_vm"]
        if cv["max_rel_err"] is None:
            lines.append(f"- {r['problem']}: {r['c_status']}")
        else:
            e = cv["max_rel_err"]
            lines.append(
                f"- {r['problem']}: ode {e['ode']:.1e}, jacobian {e['jacobian']:.1e} "
                f"({'agree' if cv['agree'] else 'DISAGREE'} at {cv['rel_tol']:g}); "
                f"generated and compiled in {r['compile_c_s']:.1f} s"
            )
    lines += [
        "",
        "Build: problem factory wall time, median of "
        f"{s['builds']}; the Jacobian Function takes "
        + ", ".join(f"{r['problem']} {r['build_ms']['jacobian']:.1f} ms" for r in res["problems"])
        + " more.",
        "",
    ]
    path.write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="20 states, 3 repetitions, no C (CI smoke run)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args()
    res = run(args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    name = "ode_eval_quick" if args.quick else "ode_eval"
    (args.out / f"{name}.json").write_text(json.dumps(res, indent=2))
    write_markdown(res, args.out / f"{name}.md")
    print(f"wrote {args.out / (name + '.json')} and .md")


if __name__ == "__main__":
    main()
