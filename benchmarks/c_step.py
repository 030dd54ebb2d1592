"""The RTI step as generated C (emsmpc.embedded) against the Python step, same samples.

For each reference problem the default RTI controller (DAQP) runs the closed loop of
docs/problems.md (plant 20 % weaker, nominal noise, seed 0, relaxed deadline) in Python,
its per-sample inputs recorded; the compiled C harness then replays them through the C
step (the CasADi-generated preparation and feedback around DAQP's C library, no Python,
no BLAS). Reported per problem (all samples after the first):

- the preparation and feedback phases' wall times of both, min/median/p90/p99/max (ms);
- the C step's agreement with the Python controller's stimulation (max and p99 of the
  per-sample largest difference, in normalised intensity) and its DAQP iterations;
- where the C preparation's time goes: the generated stage data (shift, linearisation),
  the stage QP (collocation elimination by LAPACK, HPIPM's stage blocks), HPIPM's
  condensing, the least-distance form (LAPACK), DAQP's update, the solve at the
  predicted state;
- the C step's compile time (0 when cached) and its source size.

Durations: K1 10 s, L5 5 s; ``--quick``: K1 0.2 s (writes ``c_step_quick.*``).

    OMP_NUM_THREADS=1 python benchmarks/c_step.py [--quick] [--out DIR]
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

from emsmpc.controllers.rti import RtiController
from emsmpc.embedded.c_step import build
from emsmpc.embedded.replay import PHASES, Recorder, run_harness
from emsmpc.embedded.step_functions import StepFunctions
from emsmpc.ocp import problems
from emsmpc.sim.closed_loop import closed_loop

RELAXED_S = 10.0


def measure(name: str, duration: float) -> dict:
    problem = getattr(problems, name.lower())()
    ctrl = RtiController(problem, deadline_s=RELAXED_S)
    fns = StepFunctions(ctrl)
    print(f"{name}: building the C step ...", flush=True)
    built = build(fns)
    rec = Recorder(ctrl)
    print(f"{name}: Python closed loop, {duration:g} s ...", flush=True)
    trace = closed_loop(problem, ctrl, duration=duration, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        c = run_harness(built.harness, rec, Path(tmp))
    diff = np.max(np.abs(c["u"] - trace.u), axis=1)[1:]
    src = sum(p.stat().st_size for p in built.folder.glob("*.[ch]"))
    return {
        "problem": name, "duration_s": duration, "samples": int(trace.u.shape[0]),
        "dims": {k: int(v) for k, v in vars(fns.dims).items()},
        "compile_time_s": built.compile_time_s, "source_kb": src / 1e3,
        "python_prep_ms": quantiles_ms(trace.prep_time_s[1:]),
        "python_feedback_ms": quantiles_ms(trace.feedback_time_s[1:]),
        "c_prep_ms": quantiles_ms(c["prep_s"][1:]),
        "c_feedback_ms": quantiles_ms(c["feedback_s"][1:]),
        "c_prep_phases_ms": {name: float(1e3 * np.median(c["phases_s"][1:, i]))
                             for i, name in enumerate(PHASES)},
        "c_iterations_median": float(np.median(c["iterations"][1:])),
        "c_status_ok": int(np.sum(c["status"] == 0)),
        "u_diff_max": float(diff.max()) if diff.size else 0.0,
        "u_diff_p99": float(np.percentile(diff, 99)) if diff.size else 0.0,
        "u_diff_median": float(np.median(diff)) if diff.size else 0.0,
        "_times": {"python_prep": trace.prep_time_s[1:].tolist(),
                   "python_feedback": trace.feedback_time_s[1:].tolist(),
                   "c_prep": c["prep_s"][1:].tolist(), "c_feedback": c["feedback_s"][1:].tolist()},
    }


def markdown(res: dict, path: Path) -> None:
    lines = ["# The RTI step as generated C against the Python step", "",
             f"Machine: {res['machine']['processor']}, casadi {res['machine']['casadi']}; one "
             "run, the same recorded samples for both (relaxed deadline).", "",
             "| problem | phase | Python median / p99 (ms) | C median / p99 (ms) |",
             "|---|---|---|---|"]
    for r in res["problems"]:
        for phase in ("prep", "feedback"):
            py, c = r[f"python_{phase}_ms"], r[f"c_{phase}_ms"]
            lines.append(f"| {r['problem']} | {phase} | {py['median']:.3f} / {py['p99']:.3f} | "
                         f"{c['median']:.3f} / {c['p99']:.3f} |")
    lines += ["", "| problem | samples | C solved | DAQP iterations (median) | "
              "stimulation difference median / p99 / max | compile (s) | source (kB) |",
              "|---|---|---|---|---|---|---|"]
    for r in res["problems"]:
        lines.append(f"| {r['problem']} | {r['samples']} | {r['c_status_ok']} | "
                     f"{r['c_iterations_median']:.0f} | {r['u_diff_median']:.1e} / "
                     f"{r['u_diff_p99']:.1e} / {r['u_diff_max']:.1e} | "
                     f"{r['compile_time_s']:.1f} | {r['source_kb']:.0f} |")
    lines += ["", "Stimulation differences are in normalised intensity (1 = the device's "
              "full scale, 130 mA on the RehaStim2 profile).", "",
              "The C preparation's phases (median, ms):", "",
              "| phase | " + " | ".join(r["problem"] for r in res["problems"]) + " |",
              "|---|" + "---|" * len(res["problems"])]
    for name in PHASES:
        lines.append(f"| {name} | " + " | ".join(f"{r['c_prep_phases_ms'][name]:.3f}"
                                                for r in res["problems"]) + " |")
    path.write_text("\n".join(lines) + "\n")


def plot(res: dict, path: Path) -> None:
    try:
        import matplotlib
    except ImportError:
        print("matplotlib not installed: no plot (pip install -e '.[plots]')")
        return

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(res["problems"]), figsize=(5 * len(res["problems"]), 3.6),
                             squeeze=False)
    for ax, r in zip(axes[0], res["problems"], strict=True):
        t = r["_times"]
        data = [np.asarray(t[k]) * 1e3 for k in ("python_prep", "c_prep", "python_feedback",
                                                  "c_feedback")]
        ax.boxplot(data, showfliers=True, whis=(1, 99))
        ax.set_xticks([1, 2, 3, 4], ["Python\nprep", "C\nprep", "Python\nfeedback",
                                     "C\nfeedback"])
        ax.set_yscale("log")
        ax.set_ylabel("wall time per sample (ms)")
        ax.set_title(f"{r['problem']}: {r['samples']} samples")
        ax.grid(True, which="both", axis="y", alpha=0.3)
    fig.suptitle("RTI step phases, Python vs generated C (whiskers: p1-p99)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    args = script_parser(__doc__).parse_args()
    cases = [("K1", 0.2)] if args.quick else [("K1", 10.0), ("L5", 5.0)]
    res = {"machine": machine_info(), "quick": args.quick,
           "problems": [measure(name, d) for name, d in cases]}
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "c_step_quick" if args.quick else "c_step"
    plot(res, args.out / f"{stem}.png")
    for r in res["problems"]:
        r.pop("_times")
    write_results(res, args.out, "c_step", args.quick, markdown)


if __name__ == "__main__":
    main()
