"""Where an RTI step's time goes, phase by phase, and what each speed-up bought.

For K1 and L5 (docs/problems.md), each phase is timed on its own, repeated, with
the warm-up calls excluded (and reported), as distributions (min, median, p90, p99, max):

1. build: problem and model, transcription, RTI controller (total), the C compile of
   the stage Jacobian (cold, into an empty cache, and cached);
2. one interval: the stage Jacobian (value and d(x_end, residuals)/d(x, u, z)), in the
   VM and in C, per call from Python;
3. linearising the horizon, before and after (the speed-up chain): the Jacobian of the
   whole constraint vector as MX, the same expanded to SX (the previous default), the
   stage Function mapped over the horizon in the VM, and in C; plus the condensing;
4. the QP, replayed on the sequence of QPs a closed loop produced (so every solver sees
   the same QPs): OSQP warm (factorisation reused, one update per sample) against a
   cold set-up per QP, termination checks every 25 against every 5 iterations, and the
   full uncondensed collocation QP (L5) against the condensed one; HPIPM on K1;
5. the full RTI step in the closed loop (solve, preparation, feedback), and one
   offline solve (K1 over one reference period, Ipopt; L5's takes minutes to build and
   is in ``offline_solve.py``).

Converged NMPC steps and every controller's closed loop are in ``mpc_step.py``, the
offline solver comparison in ``offline_solve.py``.

    OMP_NUM_THREADS=1 python benchmarks/phases.py [--quick] [--out DIR]

``--quick`` (K1 and L5 with N = 3, few repetitions, no cold compile, 0.2 s loops)
writes ``phases_quick.*``.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

from emsmpc.controllers.rti import RtiController
from emsmpc.ocp import problems
from emsmpc.ocp.offline import OfflineOptimizer
from emsmpc.ocp.qp import StageLinearisation
from emsmpc.ocp.qp.backends import OSQP_SETTINGS, OsqpBackend
from emsmpc.sim.closed_loop import closed_loop

RELAXED_S = 10.0


def timed(fn: Callable[[], object], reps: int, warmup: int = 3) -> dict:
    """ms distribution of ``reps`` calls after ``warmup`` calls (whose times are kept)."""
    warm = []
    for _ in range(warmup):
        t0 = time.perf_counter()
        fn()
        warm.append(time.perf_counter() - t0)
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return {**quantiles_ms(out), "warmup_ms": [w * 1e3 for w in warm]}


def build_phase(name: str, N: int | None, cold_compile: bool) -> tuple[dict, RtiController]:
    kw = {} if N is None else {"N": N}
    t0 = time.perf_counter()
    problem = problems.PROBLEMS[name](**kw)
    t_problem = time.perf_counter() - t0
    out = {"problem_s": t_problem, "model_build_s": problem.model.build_time_s}
    if cold_compile:
        # An empty cache: what the first run on a new machine pays, once.
        with tempfile.TemporaryDirectory() as tmp:
            old = os.environ.get("EMSMPC_CACHE_DIR")
            os.environ["EMSMPC_CACHE_DIR"] = tmp
            try:
                t0 = time.perf_counter()
                cold = RtiController(problem, deadline_s=RELAXED_S)
                out["rti_cold_s"] = time.perf_counter() - t0
                out["compile_cold_s"] = cold.qp_problem.compile_time_s
            finally:
                if old is None:
                    del os.environ["EMSMPC_CACHE_DIR"]
                else:
                    os.environ["EMSMPC_CACHE_DIR"] = old
    t0 = time.perf_counter()
    ctrl = RtiController(problem, deadline_s=RELAXED_S)
    out["rti_cached_s"] = time.perf_counter() - t0
    out["transcription_s"] = ctrl.transcription.build_time_s
    out["compile_status"] = ctrl.qp_problem.linearisation_status
    t0 = time.perf_counter()
    RtiController(problem, deadline_s=RELAXED_S, linearisation="horizon")
    out["rti_horizon_sx_s"] = time.perf_counter() - t0
    return out, ctrl


def interval_phase(ctrl: RtiController, reps: int) -> dict:
    """One interval's Jacobian: per interval inside the map (VM, C), and one Python call."""
    tr = ctrl.transcription
    dyn = tr.stage_dynamics
    w, P = ctrl._w.copy(), tr_P(ctrl)
    res: dict = {}
    for mode in ("vm", "compiled"):
        lin = StageLinearisation(tr, mode)
        d = timed(lambda lin=lin: lin(w, P), reps)
        res[mode] = {"status": lin.status, "per_interval_us_in_map": d["median"] * 1e3 / tr.N}
    x_s, u_s, z_s, p_s = (ca.SX.sym(n, dyn.size1_in(i)) for i, n in enumerate("xuzp"))
    xe, r = dyn(x_s, u_s, z_s, p_s)
    jac = ca.Function("stage_jac", [x_s, u_s, z_s, p_s],
                      [xe, r, ca.jacobian(ca.vertcat(xe, r), ca.vertcat(x_s, u_s, z_s))])
    args = [w[tr.x_idx[:, 0]], w[tr.u_idx[:, 0]],
            w[tr.xc_idx[:, 0]] if tr.xc_idx is not None else np.zeros(0),
            P[tr.p_layout["p"]]]
    res["python_call_vm"] = timed(lambda: jac(*args), reps)
    res["jacobian_nnz"] = int(jac.nnz_out(2))
    res["jacobian_shape"] = list(jac.size_out(2))
    return res


def tr_P(ctrl: RtiController) -> np.ndarray:
    tr, pb = ctrl.transcription, ctrl.problem
    return tr.parameters(pb.x0, *ctrl.reference_window(0.0), np.zeros(pb.model.nu),
                         pb.model.p_nominal)


def horizon_phase(ctrl: RtiController, reps: int) -> dict:
    """The linearisation of the whole horizon, each variant, with Python conversions."""
    tr = ctrl.transcription
    w, P = ctrl._w.copy(), tr_P(ctrl)
    qp = ctrl.qp_problem
    mx = qp._lin  # MX whole horizon (the compiled route keeps it for its checks)
    sx = mx.expand()
    cond = qp._condenser

    def whole(F):
        def run():
            g, J, grad = F(w, P)
            return np.asarray(g).ravel(), np.asarray(J.nonzeros()), np.asarray(grad).ravel()
        return run

    g, Jv, _ = whole(sx)()
    out = {
        "horizon_mx_vm": timed(whole(mx), max(5, reps // 10)),
        "horizon_sx_vm": timed(whole(sx), reps),
        "condense_from_horizon_J": timed(lambda: cond.condense(g, Jv), reps),
    }
    for mode in ("vm", "compiled"):
        lin = StageLinearisation(tr, mode)
        out[f"stages_{mode}"] = timed(lambda lin=lin: lin(w, P), reps)
        out[f"stages_{mode}_status"] = lin.status
    blocks = qp._stage_lin(w, P)
    out["condense_from_stages"] = timed(lambda: cond.condense_stages(w, P, *blocks), reps)
    out["gradient_affine"] = timed(
        lambda: qp._grad_H @ w + qp._grad_G @ P + qp._grad_c, reps)
    out["reference_window_table"] = timed(lambda: ctrl.reference_window(1.0), reps)
    table, ctrl._ref_table = ctrl._ref_table, None
    out["reference_window_direct"] = timed(lambda: ctrl.reference_window(1.0), reps)
    ctrl._ref_table = table
    out["n_w"], out["n_g"], out["jacobian_nnz"] = tr.n_w, int(tr.lbg.size), int(Jv.size)
    out["qp_variables"], out["qp_rows"] = qp.n_v, qp.n_g
    return out


class _Recorder:
    """Stands in for the QP's backend: keeps every QP it is given, then solves it."""

    def __init__(self, inner, qps: list) -> None:
        self.inner, self.qps = inner, qps

    def reset(self) -> None:
        self.inner.reset()

    def solve(self, q, J_values, lo, hi):
        self.qps.append((q.copy(), J_values.copy(), lo.copy(), hi.copy()))
        return self.inner.solve(q, J_values, lo, hi)


def record_qps(problem, duration: float, **kw) -> tuple[list, RtiController]:
    """The QPs an RTI-OSQP closed loop solves over ``duration`` s (reference loop)."""
    ctrl = RtiController(problem, qp="osqp", deadline_s=RELAXED_S, **kw)
    qps: list = []
    ctrl.qp_problem.backend = _Recorder(ctrl.qp_problem.backend, qps)
    ctrl.reset(problem.x0)
    closed_loop(problem, ctrl, duration=duration, seed=0)
    return qps, ctrl


def replay(ctrl: RtiController, qps: list, settings: dict, mode: str) -> dict:
    """OSQP on the recorded QPs: "warm" (one backend, update per QP, its previous
    solution as the start), "cold" (a new set-up per QP)."""
    structure = ctrl.qp_problem.structure
    s = {**OSQP_SETTINGS, **settings}
    times, iters, ok = [], [], 0
    backend = None
    for q, J_values, lo, hi in qps:
        t0 = time.perf_counter()
        if mode == "cold" or backend is None:
            backend = OsqpBackend(structure, s)
        sol = backend.solve(q, J_values, lo, hi)
        times.append(time.perf_counter() - t0)
        iters.append(sol.iterations)
        ok += sol.status in ("solved", "solved inaccurate")
    return {**quantiles_ms(times[1:]), "iterations_median": float(np.median(iters[1:])),
            "iterations_p90": float(np.percentile(iters[1:], 90)), "solved": ok,
            "qps": len(qps)}


def qp_phase(name: str, N: int | None, duration: float) -> dict:
    kw = {} if N is None else {"N": N}
    problem = problems.PROBLEMS[name](**kw)
    qps, ctrl = record_qps(problem, duration)
    out = {
        "condensed_warm_check5": replay(ctrl, qps, {}, "warm"),
        "condensed_warm_check25": replay(ctrl, qps, {"check_termination": 25}, "warm"),
        "condensed_cold": replay(ctrl, qps, {}, "cold"),
        "qp_variables": ctrl.qp_problem.n_v, "qp_rows": ctrl.qp_problem.n_g,
    }
    if ctrl.transcription.xc_idx is not None:
        full_qps, full = record_qps(problem, min(duration, 1.0), condense=False)
        out["full_warm_check5"] = replay(full, full_qps, {}, "warm")
        out["full_qp_variables"] = full.qp_problem.n_v
    return out


def loop_phase(name: str, N: int | None, duration: float, **kw) -> dict:
    nkw = {} if N is None else {"N": N}
    problem = problems.PROBLEMS[name](**nkw)
    ctrl = RtiController(problem, deadline_s=RELAXED_S, **kw)
    trace = closed_loop(problem, ctrl, duration=duration, seed=0)
    return {
        "controller": ctrl.name, "steps": len(trace.status),
        "warmup_step_ms": float(trace.solve_time_s[0] * 1e3),
        "solve_ms": quantiles_ms(trace.solve_time_s[1:]),
        "prep_ms": quantiles_ms(trace.prep_time_s[1:]),
        "feedback_ms": quantiles_ms(trace.feedback_time_s[1:]),
        "rmse_deg_worst": float(max(trace.metrics["rmse_deg"].values())),
        "fallbacks": trace.metrics["fallbacks"],
    }


def offline_phase(name: str, quick: bool) -> dict:
    problem = problems.PROBLEMS[name]()
    duration = 0.2 if quick else problem.reference.period  # one reference period
    t0 = time.perf_counter()
    opt = OfflineOptimizer(problem, duration=duration)
    build = time.perf_counter() - t0
    sol = opt.solve()
    return {"duration_s": duration or problem.reference.period, "build_s": build,
            "solve_s": sol.solve_time_s, "status": sol.status, "iterations": sol.iterations}


def run(quick: bool) -> dict:
    reps = 20 if quick else 300
    res: dict = {"machine": machine_info(), "quick": quick, "problems": {}}
    for name in ("K1", "L5"):
        N = 3 if quick else None
        print(f"  {name}: build ...", flush=True)
        build, ctrl = build_phase(name, N, cold_compile=not quick)
        print(f"  {name}: one interval, the horizon ...", flush=True)
        entry = {"N": ctrl.N, "nx": ctrl.problem.model.nx, "nu": ctrl.problem.model.nu,
                 "transcription": ctrl.transcription.options.scheme.value,
                 "build": build, "interval": interval_phase(ctrl, reps),
                 "horizon": horizon_phase(ctrl, reps)}
        print(f"  {name}: QPs ...", flush=True)
        entry["qp"] = qp_phase(name, N, 0.2 if quick else 2.0)
        if name == "K1":
            entry["loop_hpipm"] = loop_phase(name, N, 0.2 if quick else 2.0, qp="hpipm")
        print(f"  {name}: closed loop, offline ...", flush=True)
        entry["loop"] = loop_phase(name, N, 0.2 if quick else 4.0)
        if name == "K1":  # L5's offline problem takes minutes: offline_solve.py
            entry["offline"] = offline_phase(name, quick)
        res["problems"][name] = entry
    return res


def _row(label: str, d: dict, note: str = "") -> str:
    return (f"| {label} | {d['min']:.3f} | {d['median']:.3f} | {d['p90']:.3f} | "
            f"{d['p99']:.3f} | {d['max']:.3f} | {note} |")


def write_markdown(res: dict, path: Path) -> None:
    m = res["machine"]
    lines = ["# Phases of an RTI step, and what each speed-up bought", "",
             f"Machine: {m['processor']}, {m['platform']}; casadi {m['casadi']}. "
             "Times in ms (min / median / p90 / p99 / max), warm-up excluded.", ""]
    for name, e in res["problems"].items():
        b, h, q = e["build"], e["horizon"], e["qp"]
        lines += [f"## {name} (N {e['N']}, nx {e['nx']}, nu {e['nu']}, "
                  f"{e['transcription']}; QP {q['qp_variables']} variables, "
                  f"{q['qp_rows']} rows)", "",
                  f"Build: problem {b['problem_s']:.2f} s (model {b['model_build_s']:.2f} s), "
                  f"transcription {b['transcription_s']:.2f} s, RTI controller "
                  f"{b['rti_cached_s']:.2f} s with the stage library cached"
                  + (f", {b['rti_cold_s']:.1f} s on an empty cache (gcc "
                     f"{b['compile_cold_s']:.1f} s, once per machine)"
                     if "rti_cold_s" in b else "")
                  + f"; {b['rti_horizon_sx_s']:.2f} s with the whole-horizon SX Function. "
                  f"Stage library: {b['compile_status']}.", "",
                  "| phase | min | median | p90 | p99 | max | note |",
                  "|---|---|---|---|---|---|---|"]
        lines.append(_row("linearise: whole horizon, MX (VM)", h["horizon_mx_vm"],
                          f"J {h['jacobian_nnz']} nonzeros"))
        lines.append(_row("linearise: whole horizon, SX expanded (VM)", h["horizon_sx_vm"],
                          "previous default"))
        lines.append(_row("linearise: stage map (VM)", h["stages_vm"], "buffers, no DM"))
        lines.append(_row("linearise: stage map (C)", h["stages_compiled"],
                          h["stages_compiled_status"]))
        lines.append(_row("condense from the horizon J", h["condense_from_horizon_J"],
                          "scatter + batched solve"))
        lines.append(_row("condense from the stage blocks", h["condense_from_stages"],
                          "batched solve"))
        lines.append(_row("cost gradient H w + G P + c", h["gradient_affine"], ""))
        lines.append(_row("reference window: evaluated", h["reference_window_direct"], ""))
        lines.append(_row("reference window: tabulated", h["reference_window_table"], ""))
        for key, label in (("condensed_cold", "QP: OSQP cold set-up per sample"),
                           ("condensed_warm_check25", "QP: OSQP warm, check every 25"),
                           ("condensed_warm_check5", "QP: OSQP warm, check every 5"),
                           ("full_warm_check5", "QP: full collocation QP, OSQP warm")):
            if key in q:
                d = q[key]
                lines.append(_row(label, d, f"{d['iterations_median']:.0f} iterations "
                                            f"median, {d['solved']}/{d['qps']} solved"))
        for key, label in (("loop_hpipm", "RTI step, HPIPM (closed loop)"),
                           ("loop", "RTI step, OSQP (closed loop)")):
            if key in e:
                d = e[key]
                lines.append(_row(label, d["solve_ms"],
                                  f"prep {d['prep_ms']['median']:.3f}, feedback "
                                  f"{d['feedback_ms']['median']:.3f} median; RMSE "
                                  f"{d['rmse_deg_worst']:.2f} deg; {d['steps']} steps"))
        if "offline" in e:
            o = e["offline"]
            lines += ["", f"Offline solve (Ipopt, {o['duration_s']:g} s): build "
                      f"{o['build_s']:.2f} s, solve {o['solve_s']:.2f} s, {o['iterations']} "
                      f"iterations, {o['status']}."]
        lines += ["", f"One interval's Jacobian {e['interval']['jacobian_shape']} "
                  f"({e['interval']['jacobian_nnz']} nonzeros): "
                  f"{e['interval']['vm']['per_interval_us_in_map']:.1f} us in the VM, "
                  f"{e['interval']['compiled']['per_interval_us_in_map']:.1f} us in C per "
                  f"interval inside the map; one Python call in the VM "
                  f"{e['interval']['python_call_vm']['median'] * 1e3:.0f} us.", ""]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = script_parser(__doc__)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = run(args.quick)
    res["wall_s"] = time.perf_counter() - t0
    write_results(res, args.out, "phases", args.quick, write_markdown)


if __name__ == "__main__":
    main()
