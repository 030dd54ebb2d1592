"""How well and how bearably the closed loop tracks: delays and stimulation comfort.

Not a timing: the tracking, switching, co-contraction and charge of the reference closed
loop (plant 20 % weaker, nominal noise, RTI-OSQP, seed 0, the deadline relaxed so that a
loaded machine cannot change a run) for

- ``delays``: K1 and L5 over 10 s with the plant's stimulation delay at 0, 50 and 100
  ms, the controller told nothing, the truth, 20 % less or 20 % more, and (K1, 100 ms)
  estimating the delay online from 20 % off;
- ``comfort``: K1 over 10 s and L5 over 6 s with each mechanism of
  :mod:`emsmpc.controllers.comfort` on and off: the smooth response curve (the old
  output map), the piecewise one, the threshold hold, reciprocal inhibition, an L1
  (charge) cost, the co-activation cost.

Writes ``benchmarks/results/loop_quality.json`` and ``loop_quality.md``; ``--quick``
(1 s runs, K1 only) writes ``loop_quality_quick.*``.

    python benchmarks/loop_quality.py [--quick] [--only delays|comfort]
"""

from __future__ import annotations

import json
import sys
import time

from _common import machine_info, script_parser, write_results

from emsmpc.controllers import ComfortSettings, RtiController
from emsmpc.ocp import problems
from emsmpc.sim import ClosedLoopSettings, closed_loop

#: s, the controllers' deadline here: far above any step time, so runs are repeatable.
RELAXED_DEADLINE_S = 1.0

#: (label, controller keywords, problem keywords) of the comfort table.
COMFORT_CASES = [
    ("smooth curve, no hold (the old output map)", {"recruitment": "smooth"}, {}),
    ("piecewise curve, no hold", {"comfort": None}, {}),
    ("piecewise + hold 2 s, onset 0", {"comfort": ComfortSettings(onset=0.0)}, {}),
    ("piecewise + hold 2 s, onset 5 % (default)", {}, {}),
    ("+ reciprocal inhibition", {"comfort": ComfortSettings(reciprocal=True)}, {}),
    ("+ L1 = 1 (charge cost)", {}, {"L1": 1.0}),
    ("+ reciprocal + L1 = 1", {"comfort": ComfortSettings(reciprocal=True)}, {"L1": 1.0}),
    ("+ co-activation cost 300", {"comfort": ComfortSettings(coactivation=300.0)}, {}),
    ("+ reciprocal + co-activation cost 300",
     {"comfort": ComfortSettings(reciprocal=True, coactivation=300.0)}, {}),
    ("+ reciprocal + co-activation cost 1000",
     {"comfort": ComfortSettings(reciprocal=True, coactivation=1000.0)}, {}),
]


def _run(name: str, duration: float, plant_delay: float = 0.0, ctrl: dict | None = None,
         prob: dict | None = None) -> dict:
    problem = getattr(problems, name.lower())(**(prob or {}))
    t0 = time.perf_counter()
    # A relaxed deadline: this measures quality, not timing (a late step on a loaded
    # machine would fall back and change the run; benchmarks/runtime_loop.py times it).
    controller = RtiController(problem, **{"deadline_s": RELAXED_DEADLINE_S, **(ctrl or {})})
    trace = closed_loop(problem, controller,
                        ClosedLoopSettings(duration=duration, plant_delay_s=plant_delay))
    m = trace.metrics
    rmse = m["rmse_deg"]
    worst = max(rmse, key=rmse.get)
    return {"problem": name, "duration_s": duration, "plant_delay_s": plant_delay,
            "worst_joint": worst, "worst_rmse_deg": rmse[worst], "rmse_deg": rmse,
            "switches_per_s_max": m["switches_per_s_max"],
            "co_contraction": m["co_contraction"],
            "co_contraction_mean": m["co_contraction_mean"],
            "co_contraction_pooled": m["co_contraction_pooled"],
            "charge_uc_per_min_total": m["charge_uc_per_min_total"],
            "delay_estimate_s": m["delay_estimate_s"], "fallbacks": m["fallbacks"],
            "wall_s": time.perf_counter() - t0}


def delays(quick: bool) -> list[dict]:
    rows = []
    T = 1.0 if quick else 10.0
    for name in ("K1",) if quick else ("K1", "L5"):
        for d in (0.0, 0.05, 0.1):
            told = [0.0] if d == 0 else [0.0, d, 0.8 * d, 1.2 * d]
            for c in told:
                r = _run(name, T, d, {"delay_s": c})
                rows.append({**r, "controller_delay_s": c, "estimation": False})
                print(f"delays {name} plant {d:g} told {c:g}: {r['worst_rmse_deg']:.2f} deg",
                      flush=True)
    for c in (0.08, 0.12):
        r = _run("K1", T, 0.1, {"delay_s": c, "delay_estimation": True})
        rows.append({**r, "controller_delay_s": c, "estimation": True})
        print(f"delays K1 plant 0.1 told {c:g}, estimating: {r['worst_rmse_deg']:.2f} deg",
              flush=True)
    return rows


def comfort(quick: bool) -> list[dict]:
    rows = []
    for label, ctrl, prob in COMFORT_CASES:
        for name, T in (("K1", 10.0),) if quick else (("K1", 10.0), ("L5", 6.0)):
            r = _run(name, 1.0 if quick else T, 0.0, ctrl, prob)
            rows.append({**r, "case": label})
            print(f"comfort {name} {label}: {r['worst_rmse_deg']:.2f} deg, "
                  f"{r['switches_per_s_max']:.2f}/s, CCI {r['co_contraction_mean']:.3f}",
                  flush=True)
    return rows


def markdown(res: dict, path) -> None:
    out = ["# Closed-loop quality: delays and comfort", "",
           "Reference closed loop (plant 20 % weaker, nominal noise, RTI-OSQP, seed 0; "
           f"deadline relaxed to {RELAXED_DEADLINE_S:g} s so that load cannot change a "
           "run). "
           "Worst-joint RMSE (deg); switches: the worst channel's recruitment-threshold "
           "crossings per second; CCI: co-contraction index, mean over antagonist pairs; "
           "charge: uC per minute, all channels.", ""]
    if res.get("delays"):
        out += ["## Delays (10 s)", "",
                "| problem | plant delay (ms) | controller told (ms) | estimated online | "
                "worst RMSE (deg) | estimate at the end (ms) | CCI |",
                "|---|---|---|---|---|---|---|"]
        for r in res["delays"]:
            est = r["delay_estimate_s"]
            est_ms = "" if not est else f"{1e3 * est['final']:.0f}"
            out.append(
                f"| {r['problem']} | {1e3 * r['plant_delay_s']:.0f} | "
                f"{1e3 * r['controller_delay_s']:.0f} | {'yes' if r['estimation'] else 'no'} | "
                f"{r['worst_rmse_deg']:.2f} ({r['worst_joint']}) | "
                f"{est_ms} | "
                f"{r['co_contraction_mean']:.3f} |")
        out.append("")
    if res.get("comfort"):
        out += ["## Comfort (K1 10 s, L5 6 s, no delay)", "",
                "| case | problem | worst RMSE (deg) | switches (1/s) | CCI mean | "
                "CCI pooled | charge (uC/min) | CCI per pair |",
                "|---|---|---|---|---|---|---|---|"]
        for r in res["comfort"]:
            pairs = ", ".join(f"{j} {v:.3f}" for j, v in r["co_contraction"].items())
            out.append(f"| {r['case']} | {r['problem']} | {r['worst_rmse_deg']:.2f} | "
                       f"{r['switches_per_s_max']:.2f} | {r['co_contraction_mean']:.3f} | "
                       f"{r['co_contraction_pooled']:.3f} | "
                       f"{r['charge_uc_per_min_total']:.0f} | {pairs} |")
        out.append("")
    path.write_text("\n".join(out))


def main() -> int:
    parser = script_parser(__doc__)
    parser.add_argument("--only", choices=["delays", "comfort"])
    args = parser.parse_args()
    # --only re-measures one table and keeps the other from the last run's file.
    stem = "loop_quality_quick" if args.quick else "loop_quality"
    old_file = args.out / f"{stem}.json"
    old = json.loads(old_file.read_text()) if args.only and old_file.exists() else {}
    res = {"machine": machine_info(), "quick": args.quick,
           "delays": old.get("delays") if args.only == "comfort" else delays(args.quick),
           "comfort": old.get("comfort") if args.only == "delays" else comfort(args.quick)}
    write_results(res, args.out, "loop_quality", args.quick, markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
