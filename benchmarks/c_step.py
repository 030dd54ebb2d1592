"""The RTI step as generated C (emsmpc.embedded) against the Python step, same samples.

For each reference problem the default RTI controller (DAQP) runs the closed loop of
docs/problems.md (plant 20 % weaker, nominal noise, seed 0, relaxed deadline) in Python,
its per-sample inputs recorded; the compiled C harness then replays them through the C
step, no Python. The C step is built twice where the tuned libraries are installed: once
against the casadi wheel's HPIPM/BLASFEO and OpenBLAS (generic builds), once against the
tuned ones (acados's HPIPM/BLASFEO for AVX2, scipy-openblas32's OpenBLAS); the harness
replays the samples through each, alternating. Reported per problem and build (all
samples after the first):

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
from emsmpc.embedded.libraries import Libraries, libraries
from emsmpc.embedded.replay import PHASES, Recorder, run_harness
from emsmpc.embedded.step_functions import StepFunctions
from emsmpc.ocp import problems
from emsmpc.sim.closed_loop import closed_loop

RELAXED_S = 10.0


#: How each QP route solves the feedback's QP.
QP_NAMES = {"daqp": "DAQP on the fully condensed QP (active set prepared at the predicted "
                    "state)",
            "hpipm": "HPIPM's Riccati IPM on the QP partially condensed onto 8 blocks "
                     "(phases after 'condensing' do not apply)"}

#: Harness passes per build, alternating between the builds (the machine's speed drifts
#: between runs: alternating shares the drift).
PASSES = 2


def builds() -> list[tuple[str, Libraries, str]]:
    """(label, libraries, QP solver) of every C build measured: the casadi wheel's
    libraries and the tuned ones where installed and different, each with DAQP and with
    HPIPM's IPM."""
    sets = [("casadi", libraries("casadi", "casadi"))]
    tuned = libraries()
    if (tuned.hpipm, tuned.lapack) != ("casadi", "casadi"):
        sets.append(("tuned", tuned))
    else:
        print("no tuned libraries installed (pip install -e '.[tuned]', and the acados "
              "extra for HPIPM/BLASFEO): the C step with the casadi wheel's only")
    return [(f"{name} {qp}", libs, qp) for name, libs in sets for qp in ("daqp", "hpipm")]


def c_results(runs: list[dict], trace_u: np.ndarray) -> dict:
    """One build's harness passes pooled: timings, phases, iterations, agreement."""
    cat = {k: np.concatenate([r[k][1:] for r in runs]) for k in ("prep_s", "feedback_s",
                                                                 "iterations")}
    phases = np.vstack([r["phases_s"][1:] for r in runs])
    diff = np.max(np.abs(runs[0]["u"] - trace_u), axis=1)[1:]
    return {
        "prep_ms": quantiles_ms(cat["prep_s"]), "feedback_ms": quantiles_ms(cat["feedback_s"]),
        "prep_phases_ms": {name: float(1e3 * np.median(phases[:, i]))
                           for i, name in enumerate(PHASES)},
        "iterations_median": float(np.median(cat["iterations"])),
        "status_ok": int(np.sum(runs[0]["status"] == 0)),
        "same_u_every_pass": bool(all(np.array_equal(r["u"], runs[0]["u"]) for r in runs)),
        "u_diff_max": float(diff.max()) if diff.size else 0.0,
        "u_diff_p99": float(np.percentile(diff, 99)) if diff.size else 0.0,
        "u_diff_median": float(np.median(diff)) if diff.size else 0.0,
        "_times": {"prep": cat["prep_s"].tolist(), "feedback": cat["feedback_s"].tolist()},
    }


def measure(name: str, duration: float) -> dict:
    problem = getattr(problems, name.lower())()
    ctrl = RtiController(problem, deadline_s=RELAXED_S)
    fns = StepFunctions(ctrl)
    built = {}
    for label, libs, qp in builds():
        print(f"{name}: building the C step ({qp}) against {libs.label} ...", flush=True)
        built[label] = build(fns, libs=libs, qp=qp)
    rec = Recorder(ctrl)
    print(f"{name}: Python closed loop, {duration:g} s ...", flush=True)
    trace = closed_loop(problem, ctrl, duration=duration, seed=0)
    runs: dict[str, list[dict]] = {label: [] for label in built}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(PASSES):
            for label, b in built.items():
                print(f"{name}: harness pass {k + 1}/{PASSES}, {label} ...", flush=True)
                runs[label].append(run_harness(b.harness, rec, Path(tmp)))
    any_build = next(iter(built.values()))
    src = sum(p.stat().st_size for p in any_build.folder.glob("*.[ch]"))
    return {
        "problem": name, "duration_s": duration, "samples": int(trace.u.shape[0]),
        "dims": {k: int(v) for k, v in vars(fns.dims).items()}, "source_kb": src / 1e3,
        "python_prep_ms": quantiles_ms(trace.prep_time_s[1:]),
        "python_feedback_ms": quantiles_ms(trace.feedback_time_s[1:]),
        "builds": [{"build": label, "libraries": b.libraries.label, "qp": b.qp,
                    "compile_time_s": b.compile_time_s, **c_results(runs[label], trace.u)}
                   for label, b in built.items()],
        "_times": {"python_prep": trace.prep_time_s[1:].tolist(),
                   "python_feedback": trace.feedback_time_s[1:].tolist()},
    }


def markdown(res: dict, path: Path) -> None:
    names = [b["build"] for b in res["problems"][0]["builds"]]
    lines = ["# The RTI step as generated C against the Python step", "",
             f"Machine: {res['machine']['processor']}, casadi {res['machine']['casadi']}; one "
             f"run, the same recorded samples for every route (relaxed deadline); each C "
             f"build replayed {PASSES} times, alternating, pooled.", "",
             "C builds:", ""]
    lines += [f"- **{b['build']}**: QP by {QP_NAMES[b['qp']]}; {b['libraries']}"
              for b in res["problems"][0]["builds"]]
    lines += ["", "| problem | phase | Python median / p99 (ms) | "
              + " | ".join(f"C, {n}: median / p99 (ms)" for n in names) + " |",
              "|---|---|---|" + "---|" * len(names)]
    for r in res["problems"]:
        for phase in ("prep", "feedback"):
            py = r[f"python_{phase}_ms"]
            cs = [b[f"{phase}_ms"] for b in r["builds"]]
            lines.append(f"| {r['problem']} | {phase} | {py['median']:.3f} / {py['p99']:.3f} | "
                         + " | ".join(f"{c['median']:.3f} / {c['p99']:.3f}" for c in cs) + " |")
    lines += ["", "| problem | C build | samples | solved | QP iterations (median) | "
              "stimulation difference median / p99 / max | compile (s; 0: cached) | source (kB) |",
              "|---|---|---|---|---|---|---|---|"]
    for r in res["problems"]:
        for b in r["builds"]:
            lines.append(f"| {r['problem']} | {b['build']} | {r['samples']} | {b['status_ok']} | "
                         f"{b['iterations_median']:.0f} | {b['u_diff_median']:.1e} / "
                         f"{b['u_diff_p99']:.1e} / {b['u_diff_max']:.1e} | "
                         f"{b['compile_time_s']:.1f} | {r['source_kb']:.0f} |")
    lines += ["", "Stimulation differences (against the Python controller's) are in "
              "normalised intensity (1 = the device's full scale, 130 mA on the RehaStim2 "
              "profile).", "", "The C preparation's phases (median, ms):", "",
              "| phase | " + " | ".join(f"{r['problem']} {n}" for r in res["problems"]
                                       for n in names) + " |",
              "|---|" + "---|" * (len(names) * len(res["problems"]))]
    for name in PHASES:
        lines.append(f"| {name} | " + " | ".join(f"{b['prep_phases_ms'][name]:.3f}"
                                                for r in res["problems"]
                                                for b in r["builds"]) + " |")
    path.write_text("\n".join(lines) + "\n")


def plot(res: dict, path: Path) -> None:
    try:
        import matplotlib
    except ImportError:
        print("matplotlib not installed: no plot (pip install -e '.[plots]')")
        return

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_box = 2 * (1 + len(res["problems"][0]["builds"]))
    fig, axes = plt.subplots(1, len(res["problems"]),
                             figsize=(0.75 * n_box * len(res["problems"]) + 1, 4.2),
                             squeeze=False)
    for ax, r in zip(axes[0], res["problems"], strict=True):
        data, labels = [], []
        for phase in ("prep", "feedback"):
            data.append(np.asarray(r["_times"][f"python_{phase}"]) * 1e3)
            labels.append("Python")
            for b in r["builds"]:
                data.append(np.asarray(b["_times"][phase]) * 1e3)
                libs, qp = b["build"].split()
                labels.append(f"C {libs}\n{qp.upper()}")
        ax.boxplot(data, showfliers=True, whis=(1, 99))
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        half = len(labels) // 2
        ax.axvline(half + 0.5, color="0.5", lw=0.8)
        for x, text in ((0.25, "preparation"), (0.75, "feedback")):
            ax.text(x, 1.01, text, transform=ax.transAxes, ha="center", va="bottom",
                    fontsize=9)
        ax.set_yscale("log")
        ax.set_ylabel("wall time per sample (ms)")
        ax.set_title(f"{r['problem']}: {r['samples']} samples", pad=16)
        ax.grid(True, which="both", axis="y", alpha=0.3)
    fig.suptitle("RTI step phases: Python, and C with DAQP or HPIPM's IPM against the casadi "
                 "wheel's or tuned libraries (whiskers: p1-p99)", fontsize=10)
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
        for b in r["builds"]:
            b.pop("_times")
    write_results(res, args.out, "c_step", args.quick, markdown)


if __name__ == "__main__":
    main()
