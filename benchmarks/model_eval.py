"""Cost of building the leg model and of evaluating its forward dynamics and their Jacobian.

Every MPC step evaluates d qdd / d(q, qd, tau) at every stage of the horizon,
so these numbers decide the speed of everything later. Each formulation of
``LowerLimb`` (articulated-body recursion, or D qdd = tau - h solved by LDL,
QR or a numeric linear solver; h = C qd + g by RNEA or the Lagrangian) is
timed three ways:

- ``python``: one call from Python with numpy arrays (includes CasADi's call
  overhead, tens of microseconds: what a Python loop pays);
- ``vm``: CasADi's SX virtual machine, per evaluation, amortised over a
  ``map`` of 1000 evaluations (what an NLP built from the Function pays);
- ``c``: the same Functions generated as C, compiled with ``-O2`` and loaded
  back (what generated code pays), when a C compiler is found.

Distributions (min, median, p90, p99, max) over repetitions, warm-up excluded.
Writes ``benchmarks/results/model_eval.json`` and ``model_eval.md``.

    python benchmarks/model_eval.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
from _common import machine_info

from emsmpc.codegen import c_compiler
from emsmpc.models import LowerLimb, Subject

RESULTS = Path(__file__).resolve().parent / "results"
VARIANTS = [  # (solve_method, bias_method); the first is LowerLimb's default
    ("aba", "rnea"),
    ("ldl", "rnea"),
    ("ldl", "lagrange"),
    ("qr", "rnea"),
    ("linsol", "rnea"),
]


def stats_us(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {
        "min": float(a.min()),
        "median": float(np.median(a)),
        "p90": float(np.percentile(a, 90)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": int(a.size),
    }


def time_python(f: ca.Function, args: list[np.ndarray], reps: int, warmup: int = 20) -> dict:
    for _ in range(warmup):
        f(*args)
    samples = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f(*args)
        samples.append(time.perf_counter() - t0)
    return stats_us(samples)


def time_vm(f: ca.Function, args: list[np.ndarray], reps: int, batch: int = 1000) -> dict:
    F = f.map(batch, "serial")
    X = [np.tile(np.reshape(a, (-1, 1)), (1, batch)) for a in args]
    F(*X)  # warm-up
    samples = []
    for _ in range(reps):
        t0 = time.perf_counter()
        F(*X)
        samples.append((time.perf_counter() - t0) / batch)
    return stats_us(samples)


def compile_c(fs: list[ca.Function], workdir: Path) -> list[ca.Function] | None:
    """Generate C for ``fs``, compile with -O2 and load; None without a C compiler."""
    cc = c_compiler()
    if cc is None:
        return None
    gen = ca.CodeGenerator("leg_eval.c", {"with_header": False})
    for f in fs:
        gen.add(f)
    gen.generate(str(workdir) + "/")
    lib = workdir / "leg_eval.so"
    subprocess.run(
        [cc, "-O2", "-fPIC", "-shared", str(workdir / "leg_eval.c"), "-o", str(lib), "-lm"],
        check=True,
        capture_output=True,
    )
    return [ca.external(f.name(), str(lib)) for f in fs]


def jacobian_function(fd: ca.Function) -> ca.Function:
    """(q, qd, tau) -> d qdd / d[q; qd; tau], (n, 3n), built the way an NLP builder would."""
    n = fd.size1_in(0)
    mx = fd.is_a("MXFunction")
    sym = ca.MX.sym if mx else ca.SX.sym
    q, qd, tau = sym("q", n), sym("qd", n), sym("tau", n)
    qdd = fd(q, qd, tau)
    J = ca.jacobian(qdd, ca.vertcat(q, qd, tau))
    if not mx:
        J = ca.cse(J)
    return ca.Function("fd_jac", [q, qd, tau], [J], ["q", "qd", "tau"], ["J"])


def run(quick: bool) -> dict:
    reps = 30 if quick else 300
    builds = 2 if quick else 7
    subject = Subject()
    rng = np.random.default_rng(0)
    leg0 = LowerLimb(subject)
    q = rng.uniform(leg0.q_min, leg0.q_max)
    qd, tau = rng.normal(0, 1, 5), rng.normal(0, 10, 5)
    args = [q, qd, tau]
    results = []
    for solve, bias in VARIANTS:
        build_s = []
        for _ in range(builds):
            t0 = time.perf_counter()
            leg = LowerLimb(subject, solve_method=solve, bias_method=bias)
            build_s.append(time.perf_counter() - t0)
        fd = leg.forward_dynamics
        t0 = time.perf_counter()
        jac = jacobian_function(fd)
        jac_build_s = time.perf_counter() - t0
        row = {
            "solve_method": solve,
            "bias_method": bias,
            "build_model_ms": float(np.median(build_s) * 1e3),
            "build_jacobian_ms": jac_build_s * 1e3,
            "instructions": {"fd": fd.n_instructions(), "jacobian": jac.n_instructions()},
            "fd_us": {"python": time_python(fd, args, reps), "vm": time_vm(fd, args, reps // 3)},
            "jacobian_us": {
                "python": time_python(jac, args, reps),
                "vm": time_vm(jac, args, reps // 3),
            },
        }
        # quick mode compiles only the default variant: gcc -O2 on the 41k-node Lagrangian
        # Jacobian alone takes tens of seconds
        if not fd.is_a("MXFunction") and (not quick or not results):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                compiled = compile_c([fd, jac], Path(tmp))
                if compiled is not None:
                    row["compile_c_s"] = time.perf_counter() - t0
                    row["fd_us"]["c"] = time_vm(compiled[0], args, reps // 3)
                    row["jacobian_us"]["c"] = time_vm(compiled[1], args, reps // 3)
        results.append(row)
        print(
            f"{solve:>6s}+{bias:<8s} build {row['build_model_ms']:6.1f} ms | "
            f"fd {row['fd_us']['vm']['median']:7.2f} us (vm) "
            f"{row['fd_us'].get('c', {}).get('median', float('nan')):6.2f} us (C) | "
            f"jac {row['jacobian_us']['vm']['median']:7.2f} us (vm) "
            f"{row['jacobian_us'].get('c', {}).get('median', float('nan')):6.2f} us (C)",
            flush=True,
        )
    # Implicit dynamics (inverse dynamics residual): what a collocation NLP could use instead.
    qs, qds, qdds = (ca.SX.sym(s, 5) for s in ("q", "qd", "qdd"))
    tau_id = leg0.inverse_dynamics(qs, qds, qdds)
    id_jac = ca.Function("id_jac", [qs, qds, qdds],
                         [ca.cse(ca.jacobian(tau_id, ca.vertcat(qs, qds, qdds)))])
    implicit = {
        "instructions": {"id": leg0.inverse_dynamics.n_instructions(),
                         "jacobian": id_jac.n_instructions()},
        "id_us": {"vm": time_vm(leg0.inverse_dynamics, [q, qd, tau], reps // 3)},
        "jacobian_us": {"vm": time_vm(id_jac, [q, qd, tau], reps // 3)},
    }
    return {
        "benchmark": "model_eval",
        "problem": "leg5 (5 joints), reference subject 75 kg 1.75 m male, seated",
        "quick": quick,
        "machine": machine_info(),
        "units": "times in microseconds per evaluation unless the key says ms or s",
        "variants": results,
        "implicit_dynamics": implicit,
    }


def write_markdown(res: dict, path: Path) -> None:
    lines = [
        "# Leg model: build and evaluation cost",
        "",
        f"{res['machine']['platform']}, casadi {res['machine']['casadi']}"
        + (" (quick mode: few repetitions)" if res["quick"] else ""),
        "",
        "Median per evaluation; `vm` = CasADi SX virtual machine (amortised over a map of 1000), "
        "`C` = generated C compiled -O2, `py` = one Python call.",
        "",
        "| solve | bias | build ms | fd instr | fd vm us | fd C us | fd py us "
        "| jac instr | jac vm us | jac C us | jac py us |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    nan = {"median": float("nan")}
    for r in res["variants"]:
        lines.append(
            f"| {r['solve_method']} | {r['bias_method']} | {r['build_model_ms']:.0f} "
            f"| {r['instructions']['fd']} | {r['fd_us']['vm']['median']:.2f} "
            f"| {r['fd_us'].get('c', nan)['median']:.2f} | {r['fd_us']['python']['median']:.1f} "
            f"| {r['instructions']['jacobian']} | {r['jacobian_us']['vm']['median']:.2f} "
            f"| {r['jacobian_us'].get('c', nan)['median']:.2f} "
            f"| {r['jacobian_us']['python']['median']:.1f} |"
        )
    im = res["implicit_dynamics"]
    lines += [
        "",
        f"Implicit form (inverse dynamics by RNEA, for collocation): "
        f"{im['instructions']['id']} instructions, {im['id_us']['vm']['median']:.2f} us; "
        f"its Jacobian {im['instructions']['jacobian']} instructions, "
        f"{im['jacobian_us']['vm']['median']:.2f} us (vm).",
        "",
    ]
    path.write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repetitions (CI smoke run)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args()
    res = run(args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    name = "model_eval_quick" if args.quick else "model_eval"
    (args.out / f"{name}.json").write_text(json.dumps(res, indent=2))
    write_markdown(res, args.out / f"{name}.md")
    print(f"wrote {args.out / (name + '.json')} and .md")


if __name__ == "__main__":
    main()
