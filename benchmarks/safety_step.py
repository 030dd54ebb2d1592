"""Cost of the safety layer per sample: measurement check, limiter, RoM guard, command.

Every command a controller sends passes through
:class:`~emsmpc.controllers.safety.SafetyLayer` once per 20 ms sample, so its cost sits
on top of every solver's. For K1 (2 groups) and L5 (10 groups), with random requests in
[0, 1] and a measurement in the middle of the range of motion, each repetition runs the
four calls of a step (``check_measurement``, ``rom_guard``, ``limit``, ``command``) and
is timed on its own; the distribution over repetitions (warm-up excluded) is reported,
with the share of the 20 ms sample it takes.

Writes ``benchmarks/results/safety_step.json`` and ``safety_step.md``; ``--quick`` (200
repetitions) writes ``safety_step_quick.*``.

    python benchmarks/safety_step.py [--quick]
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

from emsmpc.controllers.base import Measurement, Status
from emsmpc.controllers.safety import SafetyLayer
from emsmpc.ocp import problems


def time_steps(problem: problems.Problem, reps: int, seed: int = 0) -> dict:
    """Per-step wall times (s) of the safety layer of ``problem``'s model."""
    m = problem.model
    safety = SafetyLayer.for_problem(problem)
    rng = np.random.default_rng(seed)
    q = 0.5 * (problem.q_min + problem.q_max)
    meas = Measurement(0.0, q, np.zeros(m.nq))
    reqs = rng.uniform(0.0, 1.0, (reps + 20, m.nu))
    u = np.zeros(m.nu)
    times = []
    for req in reqs:
        t0 = time.perf_counter()
        safety.check_measurement(meas, 0.01)
        u_req, stopped = safety.rom_guard(q, req)
        u, limited = safety.limit(u_req, u)
        safety.command(u, Status.OK, limited=limited | stopped)
        times.append(time.perf_counter() - t0)
    return {"groups": m.nu, "step_ms": quantiles_ms(times[20:]),
            "share_of_sample_median": float(np.median(times[20:]) / problem.dt)}


def markdown(res: dict, path: Path) -> None:
    lines = ["# Safety layer per sample", "",
             f"{res['reps']} steps per problem (after 20 warm-up), {res['machine']['platform']}",
             "", "| problem | groups | median ms | p99 ms | max ms | share of the 20 ms sample |",
             "|---|---|---|---|---|---|"]
    for name, r in res["problems"].items():
        s = r["step_ms"]
        lines.append(f"| {name} | {r['groups']} | {s['median']:.4f} | {s['p99']:.4f} | "
                     f"{s['max']:.4f} | {100 * r['share_of_sample_median']:.2f} % |")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    args = script_parser(__doc__).parse_args()
    reps = 200 if args.quick else 5000
    res = {"machine": machine_info(), "quick": args.quick, "reps": reps,
           "problems": {name: time_steps(f(), reps) for name, f in problems.PROBLEMS.items()}}
    args.out.mkdir(parents=True, exist_ok=True)
    write_results(res, args.out, "safety_step", args.quick, markdown)


if __name__ == "__main__":
    main()
