"""Per-step time and tracking of the MPC controllers in the reference closed loop.

For each case (problem, controller) the controller is built once (its build time is
reported) and run in the closed loop of reference-problems.md (plant 20 % weaker,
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

Cases: K1 RTI-OSQP 20 s, K1 NMPC fatrop and Ipopt 5 s, L5 RTI-OSQP 20 s, L5 NMPC
fatrop 0.4 s (20 steps; its steps take seconds). ``--quick`` (K1 RTI and NMPC fatrop
over 0.4 s, L5 RTI over 0.2 s) writes ``mpc_step_quick.*`` so CI can run the script
without timing anything of note.

    OMP_NUM_THREADS=1 python benchmarks/mpc_step.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _common import machine_info

from emsmpc.controllers.nmpc import NmpcController
from emsmpc.controllers.rti import RtiController
from emsmpc.ocp import problems
from emsmpc.ocp.solvers import FatropOptions, IpoptOptions
from emsmpc.sim.closed_loop import closed_loop

RESULTS = Path(__file__).resolve().parent / "results"
RELAXED_S = 10.0


def _dist(x: np.ndarray) -> dict[str, float]:
    """ms quantiles of a vector of seconds."""
    x = np.asarray(x, float) * 1e3
    if x.size == 0:
        return {k: float("nan") for k in ("min", "median", "p90", "p99", "max")}
    return {"min": float(x.min()), "median": float(np.median(x)),
            "p90": float(np.percentile(x, 90)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max())}


def cases(quick: bool) -> list[tuple[str, str, float]]:
    if quick:
        return [("K1", "rti", 0.4), ("K1", "nmpc-fatrop", 0.4), ("L5", "rti", 0.2)]
    return [("K1", "rti", 20.0), ("K1", "nmpc-fatrop", 5.0), ("K1", "nmpc-ipopt", 5.0),
            ("L5", "rti", 20.0), ("L5", "nmpc-fatrop", 0.4)]


def build(problem, kind: str):
    if kind == "rti":
        return RtiController(problem, deadline_s=RELAXED_S)
    solver = FatropOptions(expand=True) if kind == "nmpc-fatrop" else IpoptOptions(expand=True)
    return NmpcController(problem, solver=solver, deadline_s=RELAXED_S)


def run_case(name: str, kind: str, duration: float) -> dict:
    problem = problems.PROBLEMS[name]()
    t0 = time.perf_counter()
    ctrl = build(problem, kind)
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
        "solve_ms": _dist(solve),
        "prep_ms": _dist(trace.prep_time_s[1:]) if kind == "rti" else None,
        "feedback_ms": _dist(trace.feedback_time_s[1:]) if kind == "rti" else None,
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
             "median / p99 | feedback ms median / p99 | misses > 20 ms | RMSE deg "
             "(worst joint) | build s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in res["cases"]:
        s = c["solve_ms"]
        prep = (f"{c['prep_ms']['median']:.2f} / {c['prep_ms']['p99']:.2f}"
                if c["prep_ms"] else "-")
        fb = (f"{c['feedback_ms']['median']:.2f} / {c['feedback_ms']['p99']:.2f}"
              if c["feedback_ms"] else "-")
        worst = max(c["rmse_deg"], key=c["rmse_deg"].get)
        lines.append(
            f"| {c['problem']} | {c['controller']} | {c['steps']} | {s['median']:.2f} / "
            f"{s['p99']:.2f} / {s['max']:.2f} | {prep} | {fb} | {c['would_miss_20ms']} | "
            f"{c['rmse_deg'][worst]:.2f} ({worst}) | {c['build_s']:.1f} |"
        )
    lines += ["", "RMSE per joint (deg):", ""]
    for c in res["cases"]:
        per = ", ".join(f"{j} {v:.2f}" for j, v in c["rmse_deg"].items())
        lines.append(f"- {c['problem']} {c['controller']}: {per}")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny run for CI")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    res = {"machine": machine_info(), "quick": args.quick, "relaxed_deadline_s": RELAXED_S,
           "cases": []}
    for name, kind, duration in cases(args.quick):
        print(f"  {name} {kind} over {duration} s ...", flush=True)
        res["cases"].append(run_case(name, kind, duration))
    stem = "mpc_step_quick" if args.quick else "mpc_step"
    (args.out / f"{stem}.json").write_text(json.dumps(res, indent=2))
    write_markdown(res, args.out / f"{stem}.md")
    print((args.out / f"{stem}.md").read_text())
    sys.stdout.flush()


if __name__ == "__main__":
    main()
