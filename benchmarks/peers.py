"""emsmpc against acados, do-mpc and a hand-written CasADi Opti NMPC, same problems, same run.

Four controllers (acados optional), each a
:class:`~emsmpc.controllers.receding.RecedingHorizonController`, so that the
state/disturbance estimator (EKF), the fallbacks, the RoM guard and the safety limiter
are the same code and only the optimiser differs:

- "emsmpc RTI": ``RtiController(problem, deadline_s=10)`` as shipped (one Gauss-Newton
  QP per sample, DAQP; K1 multiple shooting with 1 RK4 step, L5 Radau collocation of
  degree 2 with the collocation states condensed out);
- "emsmpc RTI, C step": the same controller with its QP in the compiled C step
  (``use_c_step``: linearisation, condensing and QP in C, the processor-tuned libraries
  where installed); not a peer: its figures are columns of the headline rows;
- "do-mpc": do-mpc's ``MPC`` with its defaults (orthogonal collocation, Radau degree 2,
  Ipopt + MUMPS) on emsmpc's planning problem;
- "Opti MS + Ipopt": ``casadi.Opti``, multiple shooting with RK4
  (``default_substeps``: K1 1, L5 30 substeps per interval), Ipopt, parameters for x0,
  the reference window, u_prev and p, primal warm start from the shifted solution;
- "acados RTI" (when the extra is installed: ``pip install -e .[acados]``, else skipped
  with a message): acados's SQP_RTI, Gauss-Newton, PARTIAL_CONDENSING_HPIPM, the
  previous control as extra states for the rate term; K1 the same RK4 step as emsmpc
  (DISCRETE dynamics), L5 acados's IRK with Gauss-Radau IIA, 2 stages, 1 step per
  interval, i.e. emsmpc's Radau collocation of degree 2. Its generated code is cached
  (built once, ~5 s with gcc and make). Besides the step time it reports acados's own
  timers per step (``time_tot``, ``time_lin``, ``time_sim``, ``time_qp``) and the QP
  iterations.

How each peer maps the problem (controls = recruited fraction r, the model ODE with the
estimated disturbance in p, N = 25, dt = 20 ms, the tracking cost's weights, RoM and
activation bounds, r bounds): see ``_peer_controllers.py``. In short, every term is
expressed exactly: do-mpc's own rate term is taken at k = 0 against its ``_u_prev``
parameter, which is set from ``mpc.u0`` (we set it to the applied control before every
step); do-mpc's ``bounds`` leave the last interval (x_N and its collocation points)
unbounded, so ``use_terminal_bounds`` and the public ``lb_opt_x``/``ub_opt_x`` add them.
What differs on purpose: the discretisation (K1: emsmpc RTI and Opti shoot with RK4,
do-mpc collocates; L5: emsmpc RTI and do-mpc collocate with Radau degree 2, Opti shoots
with 30 RK4 substeps), the solution method (one QP vs Ipopt to convergence), warm starts
(emsmpc: shifted primal; do-mpc: its own, the unshifted previous solution; Opti: the
shifted primal), and the RTI QP drops the RoM bounds on q (the safety layer's RoM guard
and the reference check stand in; see rti.py). Opti on L5 is not expanded to SX: the
expansion of 25 x 30 RK4 substeps ran out of an 8 GB limit after 2 min (measured).
Agreement check: after each peer's loop, the peer solves the horizon problem at the start
state (t = 0, p nominal, u_prev = 0) from a cold guess and its plan is compared with
emsmpc's own NLP (:func:`~emsmpc.ocp.transcription.transcribe` + Ipopt) on the peer's
discretisation where emsmpc has it (do-mpc: Radau degree 2; Opti: multiple shooting, K1
only; L5 with 30 substeps is too slow to solve here).

Both peers' Ipopt gets ``max_wall_time`` = the deadline (10 s): a slower solve is
discarded by the base class anyway (deadline fallback), so this only bounds the run time;
a step that hits it is reported with that status (its time is censored at ~10 s).

The closed loop is ``benchmarks/mpc_step.py``'s: the reference closed loop of
docs/problems.md (plant 20 % weaker, piecewise recruitment, the nominal noise case,
seed 0), deadline relaxed to 10 s so every sample is planned. Per case: build time (s),
the first step (warm-up, ms) on its own, then per-step time (ms: min, median, p90, p99,
max), the steps above the 20 ms sample (count, median and max factor over 20 ms), the
peers' own Ipopt wall time and iterations per step, fallbacks by reason and the
solver messages that came with them, tracking RMSE per joint (deg) on the 1 kHz plant
grid, worst joint, peak error, total stimulation (integral of sum u, s). Headline per
problem: peer median step / emsmpc RTI median step, with both RMSEs (the RTI's also over
the peer's shorter window).

Durations (simulated s): K1 5 s for every controller; L5 emsmpc and acados 5 s, do-mpc
1 s (50 steps, ~0.5-1 s each), Opti 0.1 s (5 steps: each hits the 10 s limit, and the
first also builds the derivatives, ~25 s). About 3 minutes on 2 cores (165 s measured
without acados, which adds ~20 s, ~30 s when it generates its code).
``--quick``: K1 0.2 s, L5 0.1 s (no Opti on L5: its build alone takes ~30 s), K1
agreement only; writes ``peers_quick.*`` (not tracked).

    OMP_NUM_THREADS=1 python benchmarks/peers.py [--quick] [--out DIR]
"""

from __future__ import annotations

import os
import subprocess
import time
import traceback
from collections import Counter
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import _acados
import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results
from _peer_controllers import (
    COLD_ITERATIONS,
    AcadosController,
    DoMpcController,
    OptiMsController,
)

from emsmpc.controllers.receding import planning_problem
from emsmpc.controllers.rti import RtiController
from emsmpc.embedded.qp_backend import use_c_step
from emsmpc.ocp import problems
from emsmpc.ocp.solvers import IpoptOptions, NlpSolver
from emsmpc.ocp.transcription import Scheme, TranscriptionOptions, transcribe
from emsmpc.sim.closed_loop import closed_loop

ROOT = Path(__file__).resolve().parents[1]
RELAXED_S = 10.0  # s, deadline: every sample is planned
RTI, DOMPC, OPTI, ACADOS = "emsmpc RTI", "do-mpc", "Opti MS + Ipopt", "acados RTI"
#: emsmpc's RTI controller with the compiled C step as its QP (emsmpc.embedded.qp_backend).
RTI_C = "emsmpc RTI, C step"
CONTROLLERS = (RTI, DOMPC, OPTI)
#: emsmpc's own controllers (not peers: no agreement check, no headline row of their own).
EMSMPC = (RTI, RTI_C)
#: Every peer, in the order of the tables (acados only when installed).
PEERS = (ACADOS, DOMPC, OPTI)
#: Opti's ``expand``: on K1 SX is twice as fast per step (measured, 23 vs 43 ms); on L5
#: expanding 25 x 30 RK4 substeps exceeded 8 GB of memory after 2 min (measured).
OPTI_EXPAND = {"K1": True, "L5": False}


@dataclass(frozen=True)
class Case:
    """One closed-loop run: problem name, controller label, simulated duration (s)."""

    problem: str
    controller: str
    duration_s: float


def cases(quick: bool, acados: bool = False) -> list[Case]:
    """The runs of a full or a quick benchmark, in order (RTI first per problem, then
    acados when ``acados``)."""
    if quick:
        durations = {"K1": {RTI: 0.2, RTI_C: 0.2, ACADOS: 0.2, DOMPC: 0.2, OPTI: 0.2},
                     "L5": {RTI: 0.1, RTI_C: 0.1, ACADOS: 0.1, DOMPC: 0.1}}  # Opti's L5: ~30 s
    else:
        durations = {"K1": {RTI: 5.0, RTI_C: 5.0, ACADOS: 5.0, DOMPC: 5.0, OPTI: 5.0},
                     "L5": {RTI: 5.0, RTI_C: 5.0, ACADOS: 5.0, DOMPC: 1.0, OPTI: 0.1}}
    return [Case(p, c, d) for p, per in durations.items() for c, d in per.items()
            if acados or c != ACADOS]


def build(problem: problems.Problem, label: str) -> Any:
    """The controller ``label`` for ``problem``, deadline relaxed to :data:`RELAXED_S`."""
    if label in EMSMPC:
        ctrl = RtiController(problem, deadline_s=RELAXED_S)
        if label == RTI_C:
            use_c_step(ctrl)  # compiled once per machine (cached)
        return ctrl
    if label == DOMPC:
        return DoMpcController(problem, deadline_s=RELAXED_S)
    if label == ACADOS:
        return AcadosController(problem, deadline_s=RELAXED_S)
    return OptiMsController(problem, deadline_s=RELAXED_S, expand=OPTI_EXPAND[problem.name])


def windowed_rmse_deg(trace: Any, t_end: float) -> dict[str, float]:
    """Tracking RMSE per joint (deg) of a trace over t <= t_end (s), on its 1 kHz grid."""
    keep = trace.t <= t_end + 1e-9
    err = trace.q[keep] - trace.q_ref[keep]
    rmse = np.degrees(np.sqrt(np.mean(err**2, axis=0)))
    return {j: float(v) for j, v in zip(trace.joint_names, rmse, strict=True)}


def describe(ctrl: Any, label: str) -> dict[str, Any]:
    """Formulation facts of a built controller: discretisation, NLP/QP size."""
    if label in EMSMPC:
        tr = ctrl.transcription
        scheme = tr.options.scheme.value
        disc = (f"multiple shooting, {tr.substeps} RK4 substep(s)" if scheme == "ms" else
                f"{tr.options.points} collocation, degree {tr.options.degree}, condensed")
        return {"method": f"RTI: one Gauss-Newton QP per sample ({ctrl.name})",
                "discretisation": disc, "n_w": tr.n_w, "n_g": int(tr.lbg.size)}
    if label == ACADOS:
        disc = {"IRK": f"IRK Gauss-Radau IIA, {ctrl.stages} stages, 1 step",
                "ERK": f"ERK RK4, {ctrl.substeps} steps",
                "DISCRETE": f"multiple shooting, {ctrl.substeps} RK4 substep(s) (DISCRETE)",
                }[ctrl.integrator]
        return {"method": f"acados SQP_RTI: one Gauss-Newton QP per sample ({ctrl.qp_solver}"
                          f", cond_N {ctrl.cond_n})",
                "discretisation": disc, "n_w": ctrl.n_w, "n_g": ctrl.n_g,
                "acados_codegen_build_s": ctrl.codegen_build_s,
                "acados_code_cached": ctrl.cached}
    if label == DOMPC:
        st = ctrl.mpc.settings
        return {"method": "Ipopt to convergence (do-mpc MPC, defaults)",
                "discretisation": f"{st.collocation_type} collocation, degree "
                                  f"{st.collocation_deg}, {st.collocation_ni} element(s)",
                "n_w": ctrl.n_w, "n_g": ctrl.n_g}
    return {"method": "Ipopt to convergence (casadi.Opti)",
            "discretisation": f"multiple shooting, {ctrl.substeps} RK4 substep(s)",
            "expand": ctrl.expand, "n_w": ctrl.n_w, "n_g": ctrl.n_g}


def run_case(case: Case) -> tuple[dict[str, Any], Any, Any]:
    """Build and run one case; (result, controller or None, trace or None). Any exception
    is recorded in the result with the phase it happened in."""
    out: dict[str, Any] = {"problem": case.problem, "controller": case.controller,
                           "duration_s": case.duration_s,
                           "load_avg_1min_at_start": os.getloadavg()[0]}
    problem = problems.PROBLEMS[case.problem]()
    phase = "build"
    try:
        t0 = time.perf_counter()
        ctrl = build(problem, case.controller)
        out["build_s"] = time.perf_counter() - t0
        out.update(describe(ctrl, case.controller))
        phase = "closed loop"
        messages: Counter[str] = Counter()
        t_last = [time.perf_counter()]

        def progress(k: int, K: int, cmd: Any) -> None:
            if cmd.status.value != "ok":
                reason = cmd.fallback_reason.value if cmd.fallback_reason else "-"
                messages[f"{cmd.status.value} / {reason} / {cmd.message}"] += 1
            now = time.perf_counter()
            if k % 50 == 0 or k == K - 1 or now - t_last[0] > 5.0:
                t_last[0] = now
                print(f"    {case.problem} {case.controller}: step {k + 1}/{K}, "
                      f"{cmd.solve_time_s * 1e3:.1f} ms, {cmd.status.value}", flush=True)

        trace = closed_loop(problem, ctrl, duration=case.duration_s, seed=0,
                            progress=progress)
    except Exception as exc:
        out["outcome"] = f"failed during {phase}"
        out["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
        out["traceback_tail"] = traceback.format_exc().splitlines()[-6:]
        print(f"    {case.problem} {case.controller}: {out['outcome']}: {out['error']}",
              flush=True)
        return out, None, None
    out["outcome"] = "completed"
    out.update(summarise(problem, ctrl, trace, case.controller, messages))
    return out, ctrl, trace


def summarise(problem: problems.Problem, ctrl: Any, trace: Any, label: str,
              messages: Counter[str]) -> dict[str, Any]:
    """The figures of one closed-loop trace (units in the key names)."""
    dt = problem.dt
    m = trace.metrics
    solve = trace.solve_time_s[1:]
    over = solve[solve > dt] / dt
    early = (np.zeros(solve.size, bool) if trace.prep_early is None
             else np.asarray(trace.prep_early[1:], bool))
    rmse = m["rmse_deg"]
    worst = max(rmse, key=rmse.get)
    res: dict[str, Any] = {
        "steps": len(trace.status), "steps_after_warmup": int(solve.size),
        "warmup_step_ms": float(trace.solve_time_s[0] * 1e3),
        "step_ms": quantiles_ms(solve),
        "steps_over_20ms": int(over.size),
        "fraction_over_20ms": float(over.size / solve.size) if solve.size else float("nan"),
        "overshoot_factor_median": float(np.median(over)) if over.size else None,
        "overshoot_factor_max": float(over.max()) if over.size else None,
        "statuses": m["statuses"], "fallbacks_by_reason": m["fallbacks"],
        "non_ok_messages": dict(messages),
        "rmse_deg": rmse, "rmse_deg_worst_joint": worst, "rmse_deg_worst": rmse[worst],
        "rmse_deg_overall": m["rmse_deg_overall"], "peak_error_deg": m["peak_error_deg"],
        "total_stimulation_s": m["total_stimulation_s"], "loop_wall_s": trace.wall_time_s,
        # The optimiser's whole work per sample: the step plus a preparation that ran
        # after the previous command (the RTI split; 0 for the Ipopt peers).
        "compute_per_sample_ms": quantiles_ms(solve + np.where(early, trace.prep_time_s[1:],
                                                               0.0)),
        "steps_prepared_early": int(early.sum()),
    }
    if label in (*EMSMPC, ACADOS):
        res["prep_ms"] = quantiles_ms(trace.prep_time_s[1:])
        res["feedback_ms"] = quantiles_ms(trace.feedback_time_s[1:])
    if label == ACADOS:
        log = ctrl.solver_log[1:]
        for key in ("time_tot", "time_lin", "time_sim", "time_qp"):
            res[f"acados_{key}_ms"] = quantiles_ms(np.array([e[f"{key}_s"] for e in log]))
        res["acados_in_step_ms"] = quantiles_ms(np.array([e["solver_wall_s"] for e in log]))
        res["outside_acados_ms"] = quantiles_ms(np.array(
            [e["call_wall_s"] - e["solver_wall_s"] for e in log]))
        its = np.array([e["qp_iterations"] for e in log], float)
        res["qp_iterations"] = ({"median": float(np.median(its)), "max": float(its.max())}
                                if its.size else None)
        res["acados_status_counts"] = dict(Counter(e["status"] for e in ctrl.solver_log))
    elif label not in EMSMPC:
        log = ctrl.solver_log[1:]
        res["ipopt_wall_ms"] = quantiles_ms(np.array([e["solver_wall_s"] for e in log]))
        res["outside_ipopt_ms"] = quantiles_ms(np.array(
            [e["call_wall_s"] - e["solver_wall_s"] for e in log]))
        its = np.array([e["iterations"] for e in log], float)
        res["ipopt_iterations"] = ({"median": float(np.median(its)), "max": float(its.max())}
                                   if its.size else None)
        res["ipopt_status_counts"] = dict(Counter(e["status"] for e in ctrl.solver_log))
    return res


_REFERENCE_NLP: dict[tuple[str, str], tuple[Any, Any]] = {}


def agreement(problem_name: str, label: str, ctrl: Any) -> dict[str, Any]:
    """The peer's plan at the start state (t = 0, p nominal, u_prev = 0, cold guess)
    against emsmpc's NLP on the same discretisation, both solved by Ipopt (tol 1e-8)."""
    problem = problems.PROBLEMS[problem_name]()
    pp = planning_problem(problem, "recruitment")
    if label == DOMPC:
        st = ctrl.mpc.settings
        opts = TranscriptionOptions(scheme=Scheme.COLLOCATION, degree=st.collocation_deg,
                                    points=st.collocation_type)
    elif label == ACADOS and ctrl.integrator == "IRK":
        opts = TranscriptionOptions(scheme=Scheme.COLLOCATION, degree=ctrl.stages,
                                    points="radau")
    else:
        opts = TranscriptionOptions(scheme=Scheme.MULTIPLE_SHOOTING, substeps=ctrl.substeps)
    key = (problem_name, f"{opts.scheme.value}-{opts.degree}-{opts.substeps}")
    if key not in _REFERENCE_NLP:
        tr = transcribe(pp, problem.N, opts)
        _REFERENCE_NLP[key] = (tr, NlpSolver(tr, IpoptOptions(expand=True)))
    tr, solver = _REFERENCE_NLP[key]
    m = pp.model
    x0, u0 = problem.x0, np.zeros(m.nu)
    q_ref, qd_ref = ctrl.reference_window(0.0)
    ref = solver.solve(tr.parameters(x0, q_ref, qd_ref, u0, m.p_nominal),
                       tr.reference_guess(x0, q_ref, qd_ref, u0))
    _, u_ref = tr.unpack(ref.w)
    ctrl.reset(problem.x0)
    plan = ctrl._plan(0.0, x0, m.p_nominal, u0)
    f_peer = ctrl.objective()
    return {
        "emsmpc_discretisation": f"{opts.scheme.value}"
        + (f" radau degree {opts.degree}" if opts.scheme is Scheme.COLLOCATION
           else f" {opts.substeps} RK4 substep(s)"),
        "emsmpc_status": ref.status, "peer_status": plan.message,
        "emsmpc_objective": ref.objective, "peer_objective": f_peer,
        "rel_objective_diff": (f_peer - ref.objective) / abs(ref.objective),
        "max_abs_plan_diff_r": float(np.max(np.abs(plan.u - u_ref))),
        "abs_first_control_diff_r": float(np.max(np.abs(plan.u[0] - u_ref[0]))),
    }


def headline(res: dict[str, Any], traces: dict[tuple[str, str], Any]) -> list[dict[str, Any]]:
    """Per problem and peer: median step ratio to emsmpc RTI and both RMSEs (deg)."""
    rows = []
    by = {(c["problem"], c["controller"]): c for c in res["cases"]}
    for name in ("K1", "L5"):
        rti = by.get((name, RTI))
        for peer in PEERS:
            c = by.get((name, peer))
            if c is None:
                continue
            row: dict[str, Any] = {"problem": name, "peer": peer,
                                   "peer_outcome": c["outcome"],
                                   "peer_duration_s": c["duration_s"],
                                   "peer_steps": c.get("steps")}
            if c["outcome"] == "completed" and rti and rti["outcome"] == "completed":
                rti_trace = traces[(name, RTI)]
                window = windowed_rmse_deg(rti_trace, c["duration_s"])
                worst = c["rmse_deg_worst_joint"]
                n_win = max(1, round(c["duration_s"] / res["settings"]["sample_s"]))
                rti_win = rti_trace.solve_time_s[1:n_win]
                censored = c.get("ipopt_status_counts", {}).get("Maximum_WallTime_Exceeded", 0)
                row.update({
                    "peer_steps_at_ipopt_wall_limit": censored,
                    "ratio_is_lower_bound": censored > 0,
                    "peer_median_step_ms": c["step_ms"]["median"],
                    "rti_median_step_ms": rti["step_ms"]["median"],
                    "ratio_median_step": c["step_ms"]["median"] / rti["step_ms"]["median"],
                    "rti_median_step_ms_same_window": quantiles_ms(rti_win)["median"],
                    "peer_median_per_sample_ms": c["compute_per_sample_ms"]["median"],
                    "rti_median_per_sample_ms": rti["compute_per_sample_ms"]["median"],
                    "peer_rmse_deg_worst": c["rmse_deg_worst"], "peer_worst_joint": worst,
                    "rti_rmse_deg_worst": rti["rmse_deg_worst"],
                    "rti_worst_joint": rti["rmse_deg_worst_joint"],
                    "rti_rmse_deg_same_window": window,
                    "rti_rmse_deg_same_window_worst": max(window.values()),
                    "peer_fallbacks": sum(c["fallbacks_by_reason"].values()),
                    "rti_fallbacks": sum(rti["fallbacks_by_reason"].values()),
                })
                c_rti = by.get((name, RTI_C))
                if c_rti and c_rti["outcome"] == "completed":
                    # The same controller with its QP in the compiled C step.
                    c_trace = traces[(name, RTI_C)]
                    c_win = c_trace.solve_time_s[1:n_win]
                    c_per = c_win + np.where(np.asarray(c_trace.prep_early[1:n_win], bool),
                                             c_trace.prep_time_s[1:n_win], 0.0)
                    row.update({
                        "c_step_controller": c_rti["method"],
                        "c_step_median_step_ms": c_rti["step_ms"]["median"],
                        "c_step_median_step_ms_same_window": quantiles_ms(c_win)["median"],
                        "c_step_median_per_sample_ms": c_rti["compute_per_sample_ms"]["median"],
                        "c_step_median_per_sample_ms_same_window": quantiles_ms(c_per)["median"],
                        "c_step_rmse_deg_same_window_worst": max(
                            windowed_rmse_deg(c_trace, c["duration_s"]).values()),
                        "ratio_median_step_c": c["step_ms"]["median"] / c_rti["step_ms"]["median"],
                    })
            rows.append(row)
    return rows


def versions() -> dict[str, str]:
    """Installed versions of the packages that decide the result."""
    out = {}
    for pkg in ("casadi", "do_mpc", "numpy", "scipy", "osqp", "emsmpc", _acados.DISTRIBUTION):
        try:
            out[pkg] = metadata.version(pkg.replace("_", "-"))
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def source_state() -> dict[str, Any]:
    """The commit measured and whether emsmpc/ differed from it (read-only git)."""
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""
    return {"commit": git("rev-parse", "HEAD")[:12] or "unknown",
            "emsmpc_modified": bool(git("status", "--porcelain", "--", "emsmpc"))}


def _f(v: Any, fmt: str = ".2f") -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def write_markdown(res: dict[str, Any], path: Path) -> None:
    """The tables of ``res`` as markdown."""
    mi, ver = res["machine"], res["versions"]
    lines = [
        "# emsmpc vs acados vs do-mpc vs hand-written Opti (closed loop, nominal noise, "
        "same run)", "",
        f"Machine: {mi['processor']}, {mi['platform']}, {res['cpu_count']} cores; "
        f"OMP_NUM_THREADS={res['environment']['OMP_NUM_THREADS']}; casadi {ver['casadi']}, "
        f"do-mpc {ver['do_mpc']}, acados ({_acados.DISTRIBUTION}) "
        f"{ver.get(_acados.DISTRIBUTION, '-')}, numpy {ver['numpy']}, osqp {ver['osqp']}; "
        f"emsmpc {res['source']['commit']}"
        + (" (emsmpc/ modified)" if res["source"]["emsmpc_modified"] else "") + "; load "
        f"average (1 min) at the start of each case: {_load_range(res)}.", "",
        f"Deadline relaxed to {RELAXED_S:g} s so every sample is planned; step = wall time "
        "of the optimiser inside `step` (the first step, warm-up, excluded and listed "
        "apart); 'over 20 ms' = steps above the sample period, factor = step / 20 ms "
        "(median, max over those steps). RMSE per joint on the 1 kHz plant grid. The two "
        "RTI controllers (emsmpc, acados) prepare the next QP (linearise, condense) after "
        "sending a command, as a real loop does: their step is the feedback phase, and "
        "'per sample' adds that preparation (the Ipopt peers do everything in the step).",
        "",
        *([f"{res['acados']['reason']}: skipped.", ""] if not res["acados"]["available"]
          else []),
        "## Headline", "",
        "| problem | peer | peer steps | peer median ms | RTI median ms | ratio | per sample "
        "ms peer / RTI (step + early prep) | peer RMSE deg (worst) | RTI RMSE deg (worst, "
        "full run) | RTI RMSE deg (worst, peer's window) | fallbacks peer / RTI |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for h in res["headline"]:
        if "ratio_median_step" not in h:
            lines.append(f"| {h['problem']} | {h['peer']} | {h['peer_steps'] or '-'} | "
                         f"{h['peer_outcome']} | | | | | | | |")
            continue
        lines.append(
            f"| {h['problem']} | {h['peer']} | {h['peer_steps']} | "
            f"{h['peer_median_step_ms']:{'.1f' if h['peer_median_step_ms'] >= 10 else '.2f'}}"
            f" | {h['rti_median_step_ms']:.2f} | "
            f"{'>= ' if h['ratio_is_lower_bound'] else ''}"
            f"{h['ratio_median_step']:{'.1f' if h['ratio_median_step'] >= 10 else '.2f'}} | "
            f"{_f(h['peer_median_per_sample_ms'])} / {_f(h['rti_median_per_sample_ms'])} | "
            f"{h['peer_rmse_deg_worst']:.2f} "
            f"({h['peer_worst_joint']}) | {h['rti_rmse_deg_worst']:.2f} ({h['rti_worst_joint']}) "
            f"| {h['rti_rmse_deg_same_window_worst']:.2f} | {h['peer_fallbacks']} / "
            f"{h['rti_fallbacks']} |")
    c_rows = [h for h in res["headline"] if "c_step_median_step_ms" in h]
    if c_rows:
        lines += ["", "emsmpc's RTI with its QP in the compiled C step, in the same run "
                  "(step and per sample over the peer's window):", "",
                  "| problem | peer | C step controller | C step median ms | ratio peer / C "
                  "step | per sample ms peer / C step | C step RMSE deg (worst, peer's "
                  "window) |", "|---|---|---|---|---|---|---|"]
        for h in c_rows:
            lines.append(
                f"| {h['problem']} | {h['peer']} | {h['c_step_controller']} | "
                f"{h['c_step_median_step_ms_same_window']:.2f} | "
                f"{'>= ' if h['ratio_is_lower_bound'] else ''}"
                f"{h['ratio_median_step_c']:{'.1f' if h['ratio_median_step_c'] >= 10 else '.2f'}}"
                f" | {_f(h['peer_median_per_sample_ms'])} / "
                f"{_f(h['c_step_median_per_sample_ms_same_window'])} | "
                f"{h['c_step_rmse_deg_same_window_worst']:.2f} |")
    if any(h.get("ratio_is_lower_bound") for h in res["headline"]):
        lines += ["", "'>=': some of the peer's steps stopped at Ipopt's wall-time limit "
                  f"({RELAXED_S:g} s, checked once per iteration) before converging; their "
                  "times are censored, a converged step would take longer. A peer over "
                  "a shorter window tracks a different part of the reference: compare its "
                  "RMSE with the RTI's over the same window."]
    lines += [
        "", "## Cases", "",
        "| problem | controller | discretisation | n_w | sim s | steps | build s | warm-up ms "
        "| step ms min / median / p90 / p99 / max | over 20 ms (factor median / max) | "
        "Ipopt ms median (iterations median) / acados | RMSE deg worst | stimulation s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in res["cases"]:
        if c["outcome"] != "completed":
            lines.append(f"| {c['problem']} | {c['controller']} | {c.get('discretisation', '-')} "
                         f"| | {c['duration_s']:g} | | {_f(c.get('build_s'), '.1f')} | | "
                         f"{c['outcome']}: {c['error']} | | | | |")
            continue
        s = c["step_ms"]
        ipopt = "-"
        if "ipopt_wall_ms" in c and c["ipopt_iterations"]:
            ipopt = (f"{_f(c['ipopt_wall_ms']['median'], '.1f')} "
                     f"({c['ipopt_iterations']['median']:.0f})")
        elif "acados_time_tot_ms" in c and c["qp_iterations"]:
            ipopt = (f"acados {_f(c['acados_time_tot_ms']['median'])} "
                     f"({c['qp_iterations']['median']:.0f} QP it.)")
        lines.append(
            f"| {c['problem']} | {c['controller']} | {c['discretisation']} | {c['n_w']} | "
            f"{c['duration_s']:g} | {c['steps']} | {c['build_s']:.1f} | "
            f"{c['warmup_step_ms']:.1f} | {_f(s['min'])} / {_f(s['median'])} / {_f(s['p90'])}"
            f" / {_f(s['p99'])} / {_f(s['max'])} | {c['steps_over_20ms']} "
            f"({_f(c['overshoot_factor_median'], '.1f')} / {_f(c['overshoot_factor_max'], '.1f')})"
            f" | {ipopt} | {c['rmse_deg_worst']:.2f} ({c['rmse_deg_worst_joint']}) | "
            f"{c['total_stimulation_s']:.3f} |")
    acados_cases = [c for c in res["cases"]
                    if c["controller"] == ACADOS and c["outcome"] == "completed"]
    if acados_cases:
        lines += ["", "## acados's own timers per step", "",
                  "ms, median / p99 over the steps after the first. acados's timers "
                  "cover the whole RTI iteration, both phases: `time_lin` includes "
                  "`time_sim` (the integrator and its sensitivities), `time_qp` the "
                  "condensing and the QP. step = the feedback phase (rti_phase 2) "
                  "inside `step`, prep = the preparation (rti_phase 1, references, p "
                  "and the shifted guess) after the previous command; 'outside' = the "
                  "step minus acados's time in it (x0, reading the plan: ctypes).", "",
                  "| problem | discretisation | method | step | prep | per sample | "
                  "time_tot | time_lin | time_sim | time_qp | outside | QP iterations "
                  "median / max |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for c in acados_cases:
            cols = [f"{_f(c[k]['median'])} / {_f(c[k]['p99'])}" for k in (
                "step_ms", "prep_ms", "compute_per_sample_ms", "acados_time_tot_ms",
                "acados_time_lin_ms", "acados_time_sim_ms", "acados_time_qp_ms",
                "outside_acados_ms")]
            its = c["qp_iterations"] or {"median": float("nan"), "max": float("nan")}
            lines.append(f"| {c['problem']} | {c['discretisation']} | {c['method']} | "
                         + " | ".join(cols) + f" | {its['median']:.0f} / {its['max']:.0f} |")
    lines += ["", "RMSE per joint (deg), fallbacks and messages:", ""]
    for c in res["cases"]:
        if c["outcome"] != "completed":
            continue
        per = ", ".join(f"{j} {v:.2f}" for j, v in c["rmse_deg"].items())
        fb = ", ".join(f"{k} {v}" for k, v in c["fallbacks_by_reason"].items()) or "none"
        lines.append(f"- {c['problem']} {c['controller']}: {per}; fallbacks: {fb}")
        for msg, n in c["non_ok_messages"].items():
            lines.append(f"  - {n} x `{msg}`")
    if res["agreement"]:
        lines += ["", "## Same problem? Peer plan vs emsmpc's NLP at the start state", "",
                  "t = 0, p nominal, u_prev = 0, both Ipopt (tol 1e-8), the peer from its cold "
                  "guess, emsmpc from its reference guess; acados: its cold start, "
                  f"{COLD_ITERATIONS} Gauss-Newton SQP_RTI iterations (status 'ok': each QP "
                  "solved).", "",
                  "| problem | peer | emsmpc NLP | status peer / emsmpc | objective rel. diff "
                  "| max abs plan diff (r) |", "|---|---|---|---|---|---|"]
        for a in res["agreement"]:
            if "error" in a:
                lines.append(f"| {a['problem']} | {a['peer']} | | {a['error']} | | |")
                continue
            lines.append(
                f"| {a['problem']} | {a['peer']} | {a['emsmpc_discretisation']} | "
                f"{a['peer_status']} / {a['emsmpc_status']} | {a['rel_objective_diff']:.1e} | "
                f"{a['max_abs_plan_diff_r']:.1e} |")
    lines += ["", f"Total wall time {res['total_wall_s']:.0f} s."]
    path.write_text("\n".join(lines) + "\n")


def _load_range(res: dict[str, Any]) -> str:
    loads = [c["load_avg_1min_at_start"] for c in res["cases"]]
    return f"{min(loads):.1f}-{max(loads):.1f}" if loads else "-"


def main() -> None:
    parser = script_parser(__doc__)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    if "OMP_NUM_THREADS" not in os.environ:
        print("  note: OMP_NUM_THREADS is not set; the timings assume 1", flush=True)
    res: dict[str, Any] = {
        "machine": machine_info(), "cpu_count": os.cpu_count(), "versions": versions(),
        "source": source_state(),
        "environment": {k: os.environ.get(k, "unset") for k in
                        ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
        "quick": args.quick,
        "settings": {"relaxed_deadline_s": RELAXED_S, "sample_s": None, "seed": 0,
                     "noise": "nominal", "opti_expand": OPTI_EXPAND,
                     "ipopt_max_wall_time_s": RELAXED_S, "drive": "recruitment"},
        "problems": {}, "cases": [], "agreement": [],
    }
    reason = _acados.missing_reason()
    res["acados"] = {"available": reason is None, "reason": reason or "",
                     "version": _acados.version()}
    if reason is not None:
        print(f"  {reason}: skipped", flush=True)
    for name in ("K1", "L5"):
        pr = problems.PROBLEMS[name]()
        res["problems"][name] = {"nx": pr.model.nx, "nu": pr.model.nu, "nq": pr.model.nq,
                                 "np": pr.model.np_, "N": pr.N, "dt_s": pr.dt,
                                 "horizon_s": pr.N * pr.dt,
                                 "weights": {k: getattr(pr.settings, k) for k in
                                             ("Wq", "Wv", "R", "S", "terminal_factor")}}
        res["settings"]["sample_s"] = pr.dt
    traces: dict[tuple[str, str], Any] = {}
    for case in cases(args.quick, acados=reason is None):
        print(f"  {case.problem} {case.controller} over {case.duration_s:g} s ...", flush=True)
        out, ctrl, trace = run_case(case)
        res["cases"].append(out)
        if trace is not None:
            traces[(case.problem, case.controller)] = trace
            print(f"    median step {out['step_ms']['median']:.2f} ms, RMSE worst "
                  f"{out['rmse_deg_worst']:.2f} deg ({out['rmse_deg_worst_joint']}), "
                  f"build {out['build_s']:.1f} s", flush=True)
        check = ctrl is not None and case.controller not in EMSMPC and not (
            case.controller == OPTI and case.problem == "L5") and not (
            args.quick and case.problem == "L5")
        if check:
            try:
                a = agreement(case.problem, case.controller, ctrl)
            except Exception as exc:
                a = {"error": f"{type(exc).__name__}: {exc}".splitlines()[0][:300]}
            res["agreement"].append({"problem": case.problem, "peer": case.controller, **a})
            print(f"    agreement with emsmpc's NLP: {a}", flush=True)
    res["headline"] = headline(res, traces)
    res["total_wall_s"] = time.perf_counter() - t_start
    write_results(res, args.out, "peers", args.quick, write_markdown)


if __name__ == "__main__":
    main()
