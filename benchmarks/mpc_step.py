"""Per-step time and tracking of the MPC controllers in the reference closed loop.

For each case (problem, controller) the controller is built once (its build time is
reported) and run in the closed loop of docs/problems.md (plant 20 % weaker,
piecewise recruitment, fatigue, the nominal noise case, seed 0) with a relaxed deadline
(10 s), so that every sample is planned and the timing distribution is that of the
solver, not of the fallbacks. Reported per case, over all samples after the first
(warm-up, reported on its own):

- the solve time per step (the optimiser's wall time inside ``step``), and for RTI its
  preparation (linearisation, condensing) and feedback (QP) phases: min, median, p90,
  p99, max (ms);
- how many steps would have missed the 20 ms deadline (the sample period);
- tracking RMSE per joint (deg) on the 1 kHz plant grid, total stimulation (s), fallback
  counts.

Cases (every controller the toolbox offers, on the reference problems):

- RTI with each QP solver: DAQP (the default: the QP condensed onto the controls, set
  up in the preparation phase), OSQP (set up once and updated each sample), HPIPM (K1:
  multiple shooting; CasADi's interface refuses the condensed collocation QP, see
  ``rti.py``), and every other qpsolvers backend installed (``pip install -e
  ".[bench]"`` brings piqp, clarabel and proxsuite; qpsolvers keeps no state, so each
  sample is a cold solve);
- RTI with the compiled C step as its QP (``rti-c``, :mod:`emsmpc.embedded.qp_backend`:
  linearisation, condensing and QP in C, the processor-tuned libraries where installed,
  DAQP or HPIPM's interior point as ``qp="auto"`` picks; its name says which);
- converged NMPC with the Gauss-Newton SQP on the RTI QP (the default; also with each
  iteration a C step, ``nmpc-gn-c``), fatrop, Ipopt and sqpmethod (qrqp).

Durations: K1 RTI-DAQP, RTI-OSQP and NMPC-GN 10 s, the other K1 cases 2-5 s; L5
RTI-DAQP and RTI-OSQP 10 s, NMPC-GN 5 s, the qpsolvers backends 1 s, NMPC Ipopt 1 s
and fatrop 2 steps (its steps take ~20 s; sqpmethod on L5 is not run: its
exact-Hessian QPs are larger still); RTI with the C step 10 s on both, NMPC-GN with it
K1 10 s and L5 5 s. ``--quick`` (K1 RTI-DAQP, RTI-OSQP, HPIPM, the C step, NMPC fatrop,
GN and GN on the C step over 0.2 s, L5 RTI over 0.1 s) writes ``mpc_step_quick.*`` so CI
can run the script without timing anything of note.

    OMP_NUM_THREADS=1 python benchmarks/mpc_step.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

from emsmpc.controllers.nmpc import NmpcController
from emsmpc.controllers.rti import RtiController
from emsmpc.embedded.qp_backend import use_c_step
from emsmpc.ocp import problems
from emsmpc.ocp.qp.sqp import GaussNewtonOptions
from emsmpc.ocp.solvers import FatropOptions, IpoptOptions, SqpOptions
from emsmpc.sim.closed_loop import closed_loop

RELAXED_S = 10.0


def qpsolvers_backends() -> list[str]:
    """Installed qpsolvers backends other than DAQP and OSQP (which RTI drives natively)."""
    import qpsolvers

    return sorted(b for b in qpsolvers.available_solvers if b not in ("daqp", "osqp"))


def cases(quick: bool) -> list[tuple[str, str, float]]:
    if quick:
        return [("K1", "rti-daqp", 0.2), ("K1", "rti-osqp", 0.2), ("K1", "rti-hpipm", 0.2),
                ("K1", "rti-c", 0.2), ("K1", "nmpc-fatrop", 0.2), ("K1", "nmpc-gn", 0.2),
                ("K1", "nmpc-gn-c", 0.2), ("L5", "rti-daqp", 0.1)]
    extra = qpsolvers_backends()
    return [("K1", "rti-daqp", 10.0), ("K1", "rti-c", 10.0), ("K1", "rti-osqp", 10.0),
            ("K1", "rti-hpipm", 5.0),
            *[("K1", f"rti-{b}", 2.0) for b in extra],
            ("K1", "nmpc-gn", 10.0), ("K1", "nmpc-gn-c", 10.0), ("K1", "nmpc-fatrop", 5.0),
            ("K1", "nmpc-ipopt", 5.0),
            ("K1", "nmpc-sqp", 2.0),
            ("L5", "rti-daqp", 10.0), ("L5", "rti-c", 10.0), ("L5", "rti-osqp", 10.0),
            *[("L5", f"rti-{b}", 1.0) for b in extra],
            ("L5", "nmpc-gn", 5.0), ("L5", "nmpc-gn-c", 5.0), ("L5", "nmpc-ipopt", 1.0),
            ("L5", "nmpc-fatrop", 0.04)]


def build(problem, kind: str):
    family, solver = kind.split("-", 1)
    if kind in ("rti-c", "nmpc-gn-c"):
        ctrl = (RtiController if family == "rti" else NmpcController)(problem,
                                                                      deadline_s=RELAXED_S)
        use_c_step(ctrl)  # compiled once per machine (cached): counted in the build time
        return ctrl
    if family == "rti":
        return RtiController(problem, qp=solver, deadline_s=RELAXED_S)
    options = {"gn": GaussNewtonOptions(), "fatrop": FatropOptions(expand=True),
               "ipopt": IpoptOptions(expand=True), "sqp": SqpOptions()}[solver]
    return NmpcController(problem, solver=options, deadline_s=RELAXED_S)


def run_case(name: str, kind: str, duration: float) -> dict:
    problem = problems.PROBLEMS[name]()
    t0 = time.perf_counter()
    try:
        ctrl = build(problem, kind)
    except Exception as exc:  # a backend that cannot take this QP: say how, go on
        return {"problem": name, "controller": kind, "error": f"{type(exc).__name__}: {exc}"}
    build_s = time.perf_counter() - t0

    def progress(k: int, K: int, cmd) -> None:
        if k % 100 == 0:
            print(f"    {name} {kind}: step {k}/{K}, {cmd.solve_time_s * 1e3:.2f} ms",
                  flush=True)

    trace = closed_loop(problem, ctrl, duration=duration, seed=0, progress=progress)
    m = trace.metrics
    solve = trace.solve_time_s[1:]
    return {
        "problem": name, "controller": ctrl.name, "duration_s": duration,
        "steps": len(trace.status), "N": problem.N, "dt_s": problem.dt,
        "nx": problem.model.nx, "nu": problem.model.nu,
        "transcription": ctrl.transcription.options.scheme.value,
        "build_s": build_s,
        "warmup_step_ms": float(trace.solve_time_s[0] * 1e3),
        "solve_ms": quantiles_ms(solve),
        "prep_ms": quantiles_ms(trace.prep_time_s[1:]) if kind.startswith("rti") else None,
        "feedback_ms": quantiles_ms(trace.feedback_time_s[1:]) if kind.startswith("rti") else None,
        "would_miss_20ms": int(np.sum(solve > problem.dt)),
        "rmse_deg": m["rmse_deg"],
        "total_stimulation_s": m["total_stimulation_s"],
        "fallbacks": m["fallbacks"],
        "wall_s": trace.wall_time_s,
    }


def write_markdown(res: dict, path: Path) -> None:
    lines = ["# MPC step time and tracking (closed loop, nominal noise)", "",
             f"Machine: {res['machine']['processor']}, {res['machine']['platform']}; "
             f"casadi {res['machine']['casadi']}. Relaxed deadline {RELAXED_S} s so every "
             "sample is planned; 'misses' counts steps above the 20 ms sample.", "",
             "| problem | controller | steps | solve ms median / p99 / max | prep ms "
             "median / p99 | feedback ms median / p99 | misses > 20 ms | fallbacks | RMSE "
             "deg (worst joint) | total stimulation s | build s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in res["cases"]:
        if "error" in c:
            lines.append(f"| {c['problem']} | {c['controller']} | failed to build: "
                         f"{c['error'][:80]} | | | | | | | | |")
            continue
        s = c["solve_ms"]
        prep = (f"{c['prep_ms']['median']:.2f} / {c['prep_ms']['p99']:.2f}"
                if c["prep_ms"] else "-")
        fb = (f"{c['feedback_ms']['median']:.2f} / {c['feedback_ms']['p99']:.2f}"
              if c["feedback_ms"] else "-")
        worst = max(c["rmse_deg"], key=c["rmse_deg"].get)
        lines.append(
            f"| {c['problem']} | {c['controller']} | {c['steps']} | {s['median']:.2f} / "
            f"{s['p99']:.2f} / {s['max']:.2f} | {prep} | {fb} | {c['would_miss_20ms']} | "
            f"{sum(c['fallbacks'].values())} | {c['rmse_deg'][worst]:.2f} ({worst}) | "
            f"{c['total_stimulation_s']:.1f} | {c['build_s']:.1f} |"
        )
    lines += ["", "RMSE per joint (deg):", ""]
    for c in res["cases"]:
        if "error" in c:
            continue
        per = ", ".join(f"{j} {v:.2f}" for j, v in c["rmse_deg"].items())
        lines.append(f"- {c['problem']} {c['controller']}: {per}")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = script_parser(__doc__)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    res = {"machine": machine_info(), "quick": args.quick, "relaxed_deadline_s": RELAXED_S,
           "cases": []}
    for name, kind, duration in cases(args.quick):
        print(f"  {name} {kind} over {duration} s ...", flush=True)
        res["cases"].append(run_case(name, kind, duration))
    write_results(res, args.out, "mpc_step", args.quick, write_markdown)


if __name__ == "__main__":
    main()
