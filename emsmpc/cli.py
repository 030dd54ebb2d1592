"""The ``emsmpc`` command line.

    emsmpc model [--subject FILE] [--posture seated|supine|standing]
                 [--q-deg Q1 Q2 Q3 Q4 Q5] [--hip-order isb|paper] [--urdf PATH]
                 [--figure PATH.png]
    emsmpc check --problem K1|L5 [--exercise FILE [--knee-sign auto|1|-1]]
                 [--subject FILE] [--out DIR]
    emsmpc optimize --problem K1|L5 [--exercise FILE [--knee-sign ...]] [--subject FILE]
                    [--transcription ms|collocation] [--solver ipopt|fatrop|sqp]
                    [--duration S] [--out DIR] [--quiet]
    emsmpc simulate [--problem K1|L5] [--controller rti|nmpc] [--qp daqp|osqp|NAME]
                    [--solver ipopt|fatrop|sqp] [--noise nominal|imu]
                    [--sensing joint|imu] [--delay S] [--controller-delay S]
                    [--latency S|measured] [--delay-estimation] [--reciprocal]
                    [--coactivation C]
                    [--volitional GROUP:LEVEL[:WHEN] ...] [--emg]
                    [--duration S] [--seed N]
                    [--exercise FILE [--knee-sign ...]] [--subject FILE]
                    [--out DIR] [--quiet]
    emsmpc ik --orientations FILE.sto [--calibration FILE.sto] [--side r|l]
              [--subject FILE] [--pose auto|seated|standing|supine]
              [--pose-deg A,B,C,D,E] [--weights LABEL=W,...] [--out DIR]
    emsmpc emg --file FILE --subject FILE [--pulses FILE.csv] [--out DIR]
    emsmpc demo [--out DIR] [--duration S] [--exercise FILE] [--subject FILE]
    emsmpc run [--problem K1|L5] [--source sim|replay FILE|udp PORT] [--device sim|rehastim2]
               [--port DEV] [--channels C1,C2,...] [--duration S] [--virtual-clock]
               [--max-misses N] [--max-sensor-age S] [--subject FILE] [--exercise FILE]
               [--out DIR] [--quiet]
    emsmpc replay LOG [--out DIR]
    emsmpc study STUDY.toml [--out DIR] [--scheduler ADDRESS] [--workers N]
    emsmpc bench [SCRIPT ...] [--quick] [--out DIR] [--list]

Exit codes: 0 success; 1 the job ran but did not succeed (solver failed, exercise not
reachable, a closed loop dominated by fallbacks, a study with cells lost to a worker); 2
bad input (one line on stderr).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from emsmpc.checks import integer, number
from emsmpc.embedded.c_step import QP_CHOICES
from emsmpc.embedded.libraries import HPIPM_CHOICES, LAPACK_CHOICES
from emsmpc.errors import ConfigError, EmsmpcError, ModelError
from emsmpc.models import LowerLimb, Posture
from emsmpc.ocp.qp.backends import DEFAULT_QP
from emsmpc.sensing.imu_setup import POSTURE_CHOICES


def _model(args: argparse.Namespace) -> int:
    from emsmpc.io.model_report import model_report
    from emsmpc.io.subject_files import load_subject

    subject = load_subject(args.subject) if args.subject else None
    if args.figure is not None and Path(args.figure).suffix.lower() != ".png":
        raise ConfigError(f"--figure must be a .png path, got {args.figure!r}")
    chain = None
    if args.hip_order == "paper":
        from emsmpc.models.chain import paper_leg5_chain
        from emsmpc.models.subject import Subject

        s = subject if subject is not None else Subject()
        chain = paper_leg5_chain(s.segments(), s.hip_half_width_m, s.range_of_motion)
    leg = LowerLimb(subject, posture=args.posture, chain=chain)
    if args.q_deg is None:
        q = leg.q_default
        if args.hip_order == "paper":  # the posture's pose, hip angles in the paper's order
            from emsmpc.models.subject import JOINT_NAMES

            q = leg.posture.default_q[[JOINT_NAMES.index(j) for j in leg.joint_names]]
    else:
        if len(args.q_deg) != leg.n:
            raise ModelError(
                f"--q-deg needs {leg.n} angles ({', '.join(leg.joint_names)}), "
                f"got {len(args.q_deg)}"
            )
        q = np.radians(args.q_deg)
        for name, v, lo, hi in zip(leg.joint_names, q, leg.q_min, leg.q_max, strict=True):
            if not lo <= v <= hi:
                raise ModelError(
                    f"--q-deg {name} must be within its range of motion "
                    f"[{np.degrees(lo):.1f}, {np.degrees(hi):.1f}] deg, got {np.degrees(v):.1f}"
                )
    print(model_report(leg, q))
    if args.urdf:
        from emsmpc.io.urdf_files import write_urdf

        print(f"URDF written to {write_urdf(leg, args.urdf)}")
    if args.figure is not None:
        from emsmpc.io.model_plots import plot_hip_coordinates

        try:
            path = plot_hip_coordinates(args.figure, subject)
        except ModuleNotFoundError as exc:
            raise ConfigError(f"--figure: {exc}") from None
        print(f"figure written to {path}")
    return 0


#: The free joints of each reference problem (the factories' models; checked by them).
_FREE_JOINTS: dict[str, tuple[str, ...]] = {
    "K1": ("knee_flexion",),
    "L5": ("hip_flexion", "hip_abduction", "hip_rotation", "knee_flexion",
           "ankle_dorsiflexion"),
}


def _build_problem(problem: str, subject_file: str | None, exercise_file: str | None,
                   knee_sign: str = "auto"):
    """The reference problem ``problem`` (K1, L5; any case) for the subject file (default
    subject if None), tracking the exercise file (the built-in exercise if None).

    The exercise is read for the problem's free joints (:func:`emsmpc.io.opensim.
    load_reference`; an OpenSim file's knee sign as ``knee_sign`` says, "auto": detected
    from the file, and the choice printed) and passed to the factory as ``reference=``;
    every error about it (missing file, missing column, outside the range of motion) is
    a ConfigError naming the problem.
    """
    from emsmpc.io.opensim import OPENSIM_SUFFIXES, detect_knee_sign, load_reference
    from emsmpc.io.subject_files import load_subject
    from emsmpc.ocp.problems import PROBLEMS

    name = problem.strip().upper()
    if name not in PROBLEMS:
        raise ConfigError(f"--problem must be one of {sorted(PROBLEMS)}, got {problem!r}")
    subject = load_subject(subject_file) if subject_file else None
    if not exercise_file:
        if knee_sign != "auto":
            raise ConfigError("--knee-sign is for an OpenSim --exercise file")
        return PROBLEMS[name](subject)
    # Known without building the problem: its built-in exercise need not fit a subject
    # whose range of motion only the file's exercise respects.
    joints = _FREE_JOINTS.get(name) or PROBLEMS[name](subject).model.free_joints
    opensim = Path(exercise_file).suffix.lower() in OPENSIM_SUFFIXES
    if not opensim and knee_sign != "auto":
        raise ConfigError(f"--knee-sign is for OpenSim .mot/.sto files; {exercise_file} is a "
                          "CSV file in our conventions (knee flexion positive)")
    try:
        kw = {}
        if opensim and "knee_flexion" in joints:
            if knee_sign == "auto":
                sign, why = detect_knee_sign(exercise_file)
                print(f"--exercise {exercise_file}: knee sign {sign:+d} ({why}); "
                      "--knee-sign overrides", flush=True)
            else:
                sign = int(knee_sign)
            kw["knee_sign"] = sign
        reference = load_reference(exercise_file, joints, **kw)
        with_file = PROBLEMS[name](subject, reference=reference)
    except ConfigError as exc:
        raise ConfigError(
            f"--exercise {exercise_file} for {name} (free joints {list(joints)}): {exc}"
        ) from None
    description = (
        f"{name}: exercise {Path(exercise_file).name} ({reference.period:g} s) for "
        f"{', '.join(joints)}; stimulated {', '.join(with_file.model.stimulated)}"
    )
    return replace(with_file, description=description)


def _flush_c_stdout() -> None:
    """Flush the C library's stdout (the solvers print through it) so their lines and
    ours keep their order when stdout is a pipe or a file."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to reach: nothing to flush
        pass


def _optimize(args: argparse.Namespace) -> int:
    """``emsmpc optimize``: one offline optimal-control solve of a reference problem.

    Writes solution.npz, summary.json and the plots to --out, prints the solution's
    summary and the paths; exit code 0 if the solver succeeded, 1 if not (files still
    written), 2 on bad input.
    """
    from emsmpc.io.solution_files import write_solution
    from emsmpc.io.solution_plots import plot_solution
    from emsmpc.ocp.offline import OfflineOptimizer, horizon_for, offline_defaults
    from emsmpc.ocp.solvers import SqpOptions, solver_options
    from emsmpc.ocp.transcription import TranscriptionOptions

    problem = _build_problem(args.problem, args.subject, args.exercise, args.knee_sign)
    name = problem.name
    defaults = offline_defaults(problem)
    scheme = args.transcription or defaults.transcription.scheme.value
    solver_name = args.solver or defaults.solver
    notes = []
    if args.duration is not None:
        duration = args.duration
    else:
        duration = defaults.duration
        if defaults.note:
            notes.append(f"note: {defaults.note.replace('(duration=', '(--duration ')}")
    N = horizon_for(problem, duration, "--duration")  # ConfigError for a bad one
    horizon = N * problem.dt
    if abs(horizon - duration) > 1e-9:
        notes.append(f"note: --duration {duration:g} s rounded to {N} samples = {horizon:g} s")
    end = getattr(problem.reference, "end_time", None)
    if getattr(problem.reference, "repeat", True) is False and end is not None and (
        horizon > end + 1e-9
    ):
        notes.append(
            f"note: the exercise ends at {end:g} s; its last pose is held over the rest "
            f"of the {horizon:g} s horizon"
        )
    transcription = TranscriptionOptions(scheme=scheme)
    if args.quiet:
        solver = solver_options(solver_name)
    elif solver_name == "sqp":
        solver = SqpOptions(raw={"print_header": True, "print_iteration": True,
                                 "print_status": True})
    else:  # ipopt and fatrop: the iteration table (objective, inf_pr, inf_du, ...)
        solver = solver_options(solver_name, print_level=5)
    out = Path(args.out or f"emsmpc-out/optimize-{name}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None

    print(problem.description)
    for note in notes:
        print(note)
    print(f"horizon {horizon:g} s: N = {N} intervals of {1e3 * problem.dt:g} ms; "
          f"transcription {scheme}, solver {solver_name}")
    print("building the NLP ...", flush=True)
    optimizer = OfflineOptimizer(problem, horizon, transcription, solver)
    substeps = optimizer.transcription.substeps
    detail = (f" ({substeps} RK4 substep{'s' if substeps > 1 else ''} per interval)"
              if substeps else "")
    print(f"built in {optimizer.build_time_s:.2f} s{detail}; solving ...", flush=True)
    solution = optimizer.solve()
    _flush_c_stdout()
    print()
    print(solution.text())
    extra = {
        "subject_file": args.subject,
        "exercise_file": args.exercise,
        "requested_duration_s": duration,
        "substeps": substeps,
    }
    paths = list(write_solution(solution, out, description=problem.description,
                                extra=extra).values())
    try:
        paths += plot_solution(solution, out, description=problem.description)
    except ModuleNotFoundError as exc:  # matplotlib is an optional extra
        print(f"emsmpc optimize: warning: plots not written: {exc}", file=sys.stderr)
    for path in paths:
        print(f"{path} written")
    if solution.success:
        print(f"{name}: solver succeeded ({solution.status}): exit code 0")
        return 0
    print(f"{name}: solver did NOT succeed ({solution.status}): exit code 1")
    return 1


def _check(args: argparse.Namespace) -> int:
    """``emsmpc check``: the static reachability check of a reference problem.

    Prints the table, writes reachability.json and reachability.png to --out; exit code
    0 if the exercise is reachable in the (20 %-weaker) plant, 1 if not, 2 on bad input.
    """
    from emsmpc.io.reachability_report import (
        plot_reachability,
        reachability_text,
        write_reachability_json,
    )
    from emsmpc.ocp.reachability import check_reachability

    problem = _build_problem(args.problem, args.subject, args.exercise, args.knee_sign)
    report = check_reachability(problem)
    out = Path(args.out or f"emsmpc-out/check-{problem.name}")
    try:
        out.mkdir(parents=True, exist_ok=True)
        json_path = write_reachability_json(report, out / "reachability.json")
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None
    print(reachability_text(report))
    print()
    print(f"{json_path} written")
    try:
        png_path = plot_reachability(report, out / "reachability.png")
        print(f"{png_path} written")
    except ModuleNotFoundError as exc:  # matplotlib is an optional extra
        print(f"emsmpc check: warning: reachability.png not written: {exc}", file=sys.stderr)
    if report.reachable:
        print(f"{report.problem} is reachable for this subject (strength "
              f"x{report.strength_scale:g}): exit code 0")
        return 0
    print(f"{report.problem} is NOT reachable for this subject (strength "
          f"x{report.strength_scale:g}): exit code 1")
    return 1


#: Defaults of ``emsmpc simulate`` (and the demo): problem, controller, QP, noise, s.
SIMULATE_DEFAULTS = {"problem": "K1", "controller": "rti", "qp": DEFAULT_QP, "solver": None,
                     "noise": "nominal", "duration": 20.0}  # solver None: nmpc.default_solver


def _build_controller(problem, controller: str, qp: str | None, solver: str | None,
                      sensor_std: tuple[float, float] | None = None,
                      delay_s: float | None = None, delay_estimation: bool = False,
                      reciprocal: bool = False, coactivation: float = 0.0,
                      c_step: bool = False):
    """The closed-loop controller by name: ``rti`` (RtiController with the QP solver
    ``qp``) or ``nmpc`` (NmpcController with the NLP solver ``solver``, expanded to SX),
    its estimator assuming ``sensor_std`` (rad, rad/s), compensating ``delay_s`` (s;
    None: the problem's), estimating it online (``delay_estimation``), with reciprocal
    inhibition and a co-activation cost of weight ``coactivation`` (rti), its QP solved
    by the compiled C step (``c_step``, rti). ConfigError for an unknown name or an
    option of the other controller."""
    extra: dict = {}
    if delay_estimation:
        extra["delay_estimation"] = True
    if controller == "rti":
        if solver is not None:
            raise ConfigError("--solver is for --controller nmpc; rti takes --qp")
        from emsmpc.controllers.comfort import ComfortSettings
        from emsmpc.controllers.rti import RtiController

        if reciprocal or coactivation:
            extra["comfort"] = ComfortSettings(reciprocal=reciprocal,
                                               coactivation=coactivation)
        ctrl = RtiController(problem, qp=qp or SIMULATE_DEFAULTS["qp"], sensor_std=sensor_std,
                             delay_s=delay_s, **extra)
        return _with_c_step(ctrl) if c_step else ctrl
    if reciprocal:
        raise ConfigError("--reciprocal is for --controller rti (it bounds the QP per stage)")
    if coactivation:
        raise ConfigError("--coactivation is for --controller rti (a per-step QP gradient)")
    if controller == "nmpc":
        if qp is not None:
            raise ConfigError("--qp is for --controller rti; nmpc takes --solver")
        from emsmpc.controllers.nmpc import NmpcController, solver_for

        name = solver or SIMULATE_DEFAULTS["solver"]
        if c_step and name not in (None, "gn"):
            raise ConfigError(f"--c-step is for rti or nmpc's gn solver, not --solver {name}")
        if name is None or name == "gn":  # Gauss-Newton SQP on the RTI QP (the default)
            ctrl = NmpcController(problem, sensor_std=sensor_std, delay_s=delay_s, **extra)
            return _with_c_step(ctrl) if c_step else ctrl
        return NmpcController(problem, solver=solver_for(name),
                              sensor_std=sensor_std, delay_s=delay_s, **extra)
    raise ConfigError(f"--controller must be one of ['nmpc', 'rti'], got {controller!r}")


def _with_c_step(ctrl):
    """``ctrl`` with its QP in the compiled C step (--c-step)."""
    from emsmpc.embedded.qp_backend import use_c_step

    try:
        use_c_step(ctrl)
    except RuntimeError as exc:  # no compiler, or the compile failed
        raise ConfigError(f"--c-step: {exc}") from None
    return ctrl


def _progress_printer(problem, every_s: float = 1.0):
    """A ``closed_loop`` progress callback: one line per ``every_s`` of simulated time
    (sim time, the sample's solve time, the largest so far, fallbacks so far, wall time)."""
    import time

    every = max(1, round(every_s / problem.dt))
    state = {"max": 0.0, "fallbacks": 0, "t0": time.perf_counter()}

    def progress(k: int, K: int, cmd) -> None:
        state["max"] = max(state["max"], cmd.solve_time_s)
        state["fallbacks"] += cmd.fallback_reason is not None
        if (k + 1) % every == 0 or k + 1 == K:
            print(f"  t = {(k + 1) * problem.dt:5.1f} / {K * problem.dt:g} s: solve "
                  f"{1e3 * cmd.solve_time_s:6.2f} ms (max so far {1e3 * state['max']:.2f}), "
                  f"{cmd.status.value}, fallbacks so far {state['fallbacks']}, wall "
                  f"{time.perf_counter() - state['t0']:.1f} s", flush=True)

    return progress


def _loop_delays(case, delay: float | None = None, latency: float | str = 0.0,
                 controller_delay: float | None = None) -> tuple[float, float]:
    """(plant_delay_s, controller_delay_s), s: the one description of the delays that
    ``simulate`` and ``run --source sim`` both build their plant and their controller
    from. The plant's is ``delay`` (--delay), default the noise case's (0 s nominal,
    0.025 s imu); the controller compensates ``controller_delay`` (--controller-delay),
    default the plant's delay plus a fixed compute ``latency`` (a "measured" latency is
    not known in advance and adds nothing)."""
    from emsmpc.ocp.problems import check_delay

    plant = case.delay_s if delay is None else check_delay(delay, "--delay")
    if controller_delay is not None:
        return plant, check_delay(controller_delay, "--controller-delay")
    extra = latency if isinstance(latency, float) else 0.0
    return plant, check_delay(plant + extra, "--delay + --latency")


def _run_closed_loop(args: argparse.Namespace, out: Path, command: str) -> int:
    """Build the problem and controller, run the closed loop, write files and plots,
    print the summary and the paths. Exit code 0 when the run's verdict is "ok", 1 when
    it failed (dominated by fallbacks: the controller did not run as designed)."""
    import time

    from emsmpc.io.closed_loop_files import trace_summary_text, write_trace
    from emsmpc.io.closed_loop_plots import plot_trace
    from emsmpc.ocp.problems import samples_for
    from emsmpc.sim.closed_loop import closed_loop
    from emsmpc.sim.scenario import (
        MAX_DURATION_S,
        MAX_DURATION_WHY,
        NOISE_CASES,
        ClosedLoopSettings,
    )

    if args.noise not in NOISE_CASES:
        raise ConfigError(f"--noise must be one of {list(NOISE_CASES)}, got {args.noise!r}")
    case = NOISE_CASES[args.noise]
    integer(args.seed, "--seed", low=0)  # numpy's generators take seeds >= 0
    problem = _build_problem(args.problem, args.subject, args.exercise,
                             getattr(args, "knee_sign", "auto"))
    K = samples_for(args.duration, problem.dt, "--duration", MAX_DURATION_S, MAX_DURATION_WHY)
    duration = K * problem.dt
    # The noise case is the test's: the plant's sensor and delay; the controller's
    # estimator assumes the same sensor noise (through IMUs: what the IK gives).
    sensing = getattr(args, "sensing", "joint")
    latency = _latency_option(getattr(args, "latency", "0"))
    plant_delay, ctrl_delay = _loop_delays(case, getattr(args, "delay", None), latency,
                                           getattr(args, "controller_delay", None))
    volitional = tuple(_volitional_option(v) for v in getattr(args, "volitional", None) or ())
    settings = ClosedLoopSettings(duration=duration, noise=case, sensing=sensing,
                                  plant_delay_s=plant_delay, compute_latency=latency,
                                  volitional=volitional, emg=getattr(args, "emg", False))
    sensor_std = (settings.imu.estimator_std if sensing == "imu"
                  else (case.q_std, case.qd_std))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None
    quiet = getattr(args, "quiet", False)
    if not quiet:
        print(problem.description)
        if abs(duration - args.duration) > 1e-9:
            print(f"note: --duration {args.duration:g} s rounded to {K} samples = "
                  f"{duration:g} s")
        print(f"building the {args.controller} controller ...", flush=True)
    t0 = time.perf_counter()
    controller = _build_controller(problem, args.controller, args.qp, args.solver,
                                   sensor_std, ctrl_delay,
                                   getattr(args, "delay_estimation", False),
                                   getattr(args, "reciprocal", False),
                                   getattr(args, "coactivation", 0.0),
                                   getattr(args, "c_step", False))
    if not quiet:
        how = ("IMUs -> calibration -> IMU inverse kinematics" if sensing == "imu"
               else "joint sensor")
        print(f"{controller.name} built in {time.perf_counter() - t0:.2f} s; running "
              f"{duration:g} s of closed loop (noise {case.name}, {how}, seed {args.seed}) "
              "...", flush=True)
    trace = closed_loop(problem, controller, settings, seed=args.seed,
                        progress=None if quiet else _progress_printer(problem))
    _flush_c_stdout()
    if not quiet:
        print()
    print(trace_summary_text(trace))
    rti = args.controller == "rti"
    extra = {"subject_file": args.subject, "exercise_file": args.exercise,
             "requested_duration_s": args.duration, "sensing": sensing,
             "description": problem.description,
             "qp": (args.qp or SIMULATE_DEFAULTS["qp"]) if rti else None,
             "solver": None if rti else controller.solver.name}
    paths = list(write_trace(trace, out, extra=extra).values())
    try:
        paths += plot_trace(trace, out)
    except ModuleNotFoundError as exc:  # matplotlib is an optional extra
        print(f"emsmpc {command}: warning: plots not written: {exc}", file=sys.stderr)
    for path in paths:
        print(f"{path} written")
    m = trace.metrics
    if m["verdict"] != "ok":
        why = "; ".join(m["verdict_reasons"])
        print(f"emsmpc {command}: FAILED RUN: {why}. The controller did not run as designed: "
              "its stimulation came from old plans or ramp-downs (see fallbacks above); "
              "exit code 1", file=sys.stderr)
        return 1
    return 0


def _latency_option(text: str) -> float | str:
    """--latency: "measured" or a number of seconds >= 0."""
    if text == "measured":
        return "measured"
    try:
        return number(float(text), "--latency", "s", low=0.0, low_open=False, high=1.0)
    except ValueError:
        raise ConfigError(f"--latency must be a number of seconds >= 0 or 'measured', got "
                          f"{text!r}") from None


def _volitional_option(text: str):
    """--volitional GROUP:LEVEL[:concentric|always] -> a VolitionalActivity."""
    from emsmpc.sim.volitional import VolitionalActivity

    parts = str(text).split(":")
    if len(parts) not in (2, 3):
        raise ConfigError(f"--volitional must be GROUP:LEVEL[:concentric|always], got "
                          f"{text!r}")
    try:
        level = float(parts[1])
    except ValueError:
        raise ConfigError(f"--volitional level must be a number in [0, 1], got "
                          f"{parts[1]!r}") from None
    return VolitionalActivity(parts[0], level, *parts[2:])


def _simulate(args: argparse.Namespace) -> int:
    """``emsmpc simulate``: one closed-loop run of a controller on the test plant."""
    name = args.problem.strip().upper()
    out = Path(args.out or f"emsmpc-out/simulate-{name}-{args.controller}")
    return _run_closed_loop(args, out, "simulate")


def _demo(args: argparse.Namespace) -> int:
    """``emsmpc demo``: K1 with RTI (default QP solver), nominal noise, the closed-loop
    test."""
    d = SIMULATE_DEFAULTS
    run = argparse.Namespace(problem=d["problem"], controller=d["controller"], qp=d["qp"],
                             solver=None, noise=d["noise"], duration=args.duration,
                             seed=0, subject=args.subject, exercise=args.exercise,
                             knee_sign=args.knee_sign, quiet=True)
    print(f"emsmpc demo: {d['problem']} (seated knee extension) in closed loop with RTI and "
          f"{d['qp'].upper()}, {d['noise']} sensor noise, {args.duration:g} s on the "
          f"mismatched plant (20 % weaker muscles); files to {args.out}", flush=True)
    return _run_closed_loop(run, Path(args.out), "demo")


def _session_source(tokens: Sequence[str], problem, settings, seed: int,
                    subject_file: str | None = None, calibration: str | None = None):
    """--source sim | replay FILE | udp PORT -> a runtime Source. A replay file is a
    trace.npz of ``emsmpc simulate`` (its measured t_s, q_meas, qd_meas), a session log
    (.jsonl) of ``emsmpc run``, or an IMU orientation file (.sto, OpenSense quaternions:
    IMU inverse kinematics of the subject's leg, calibrated on ``calibration`` or the
    file's first row); it must hold the problem's free joints."""
    from emsmpc.runtime import ReplaySource, SimulatedPlantSource, UdpSource

    kind = tokens[0] if tokens else ""
    nq = problem.model.nq
    if kind == "sim" and len(tokens) == 1:
        return SimulatedPlantSource(problem, settings, seed=seed)
    if kind == "replay" and len(tokens) == 2:
        path = Path(tokens[1])
        if path.suffix.lower() == ".sto":
            from emsmpc.io.imu_files import ik_from_files
            from emsmpc.io.subject_files import load_subject
            from emsmpc.models.subject import JOINT_NAMES

            limb = LowerLimb(load_subject(subject_file) if subject_file else None)
            run = ik_from_files(limb, path, calibration)
            cols = [JOINT_NAMES.index(j) for j in problem.model.free_joints]
            if run.qd.shape[1] != len(JOINT_NAMES):
                raise ConfigError(f"--source replay {path}: the IK gave rates of "
                                  f"{run.qd.shape[1]} joints, expected {len(JOINT_NAMES)}")
            print(f"--source replay {path}: IMU inverse kinematics of {run.t.size} frames "
                  f"({', '.join(run.labels)}), rates from the {run.velocity_source}",
                  flush=True)
            return ReplaySource(run.t, run.q[:, cols], run.qd[:, cols],
                                name=f"replay {path.name}")
        if calibration is not None:
            raise ConfigError("--calibration is for --source replay FILE.sto (IMU "
                              "orientations)")
        if path.suffix == ".jsonl":
            from emsmpc.io.session_log import read_session_log

            trace = read_session_log(path).trace
            t, q, qd, joints = trace.t_s, trace.q_meas, trace.qd_meas, trace.joint_names
        else:
            from emsmpc.io.closed_loop_files import read_trace_npz

            try:
                arrays = read_trace_npz(path)
            except (OSError, ValueError, KeyError) as exc:
                raise ConfigError(f"--source replay {path}: not a readable trace.npz: "
                                  f"{exc}") from None
            t, q, qd = arrays["t_s"], arrays["q_meas"], arrays["qd_meas"]
            joints = tuple(arrays["joint_names"].tolist())
        if tuple(joints) != tuple(problem.model.free_joints):
            raise ConfigError(f"--source replay {path} records joints {list(joints)}; "
                              f"{problem.name} needs {list(problem.model.free_joints)}")
        return ReplaySource(t, q, qd, name=f"replay {path.name}")
    if kind == "udp" and len(tokens) == 2:
        port = integer(_int_or_text(tokens[1]), "--source udp PORT", low=0, high=65535)
        return UdpSource(port, nq)
    raise ConfigError(f"--source must be 'sim', 'replay FILE' or 'udp PORT', got "
                      f"{' '.join(tokens)!r}")


def _source_delay(source) -> float | None:
    """s, the stimulation-to-torque delay of a simulated plant source (None for a
    source without a plant: a replay or a stream)."""
    plant = getattr(source, "plant", None)
    if plant is None:
        return None
    return float(plant.delay_steps * plant.output_dt)


def _int_or_text(text: str):
    try:
        return int(text)
    except ValueError:
        return text


def _stimulator(name: str, port: str | None, device, guardian: bool | None = None,
                guardian_log: Path | None = None):
    """--device sim (the recording SimulatedStimulator) or rehastim2 (RehaStim2 over
    ScienceMode2 on ``port``; needs the optional extra ``device``); with ``guardian``
    (default: for rehastim2) owned by a guardian process (GuardedStimulator)."""
    if name not in ("sim", "rehastim2"):
        raise ConfigError(f"--device must be one of ['rehastim2', 'sim'], got {name!r}")
    if name == "rehastim2" and not port:
        raise ConfigError("--device rehastim2 needs --port (e.g. /dev/ttyUSB0)")
    if guardian if guardian is not None else name == "rehastim2":
        from emsmpc.devices import GuardedStimulator, GuardianSpec

        spec = (GuardianSpec(backend="rehastim2", port=port, profile=device)
                if name == "rehastim2" else GuardianSpec(backend="simulated", profile=device))
        return GuardedStimulator(spec, log_path=guardian_log)
    if name == "sim":
        from emsmpc.devices import SimulatedStimulator

        return SimulatedStimulator(profile=device)
    if name == "rehastim2":
        from emsmpc.devices import RehaStim2

        if not port:
            raise ConfigError("--device rehastim2 needs --port (e.g. /dev/ttyUSB0)")
        return RehaStim2(port=port, profile=device)
    raise ConfigError(f"--device must be one of ['rehastim2', 'sim'], got {name!r}")


def _write_session(log_path: Path, out: Path, command: str, extra: dict | None = None
                   ) -> tuple[list[Path], object]:
    """Read a session log, write trace.npz, metrics.json, summary.txt and the plots to
    ``out``; print the summary and the session's stop reason. Returns (paths, log)."""
    from emsmpc.io.closed_loop_files import trace_summary_text, write_trace
    from emsmpc.io.closed_loop_plots import plot_trace
    from emsmpc.io.session_log import read_session_log, write_session_motion

    log = read_session_log(log_path)
    trace = log.trace
    sess = trace.metrics["session"]
    print(trace_summary_text(trace))
    off = sess["send_offset_s"]
    jitter = ("n/a" if off["median"] is None else
              f"median {1e3 * off['median']:.2f}, p99 {1e3 * off['p99']:.2f}, max "
              f"{1e3 * off['max']:.2f}")
    print(f"session: {sess['steps']} steps, {sess['lower_steps']} lowering and "
          f"{sess['ramp_steps']} ramp steps, "
          f"{sess['misses']} deadline misses; command sent after its deadline (ms): "
          f"{jitter}; stop: {sess['stop_reason'] or 'none recorded'} ({sess['message']})"
          + (f"; {log.dropped_lines} partial line dropped" if log.dropped_lines else ""))
    if sess["end_path"] is not None:
        speed = sess["end_peak_speed_rad_s"]
        print(f"end: {sess['end_path']} ({sess['end_note']}) in {sess['end_s']:.2f} s; peak "
              f"joint speed during it {speed:.2f} rad/s ({math.degrees(speed):.0f} deg/s)")
    paths = list(write_trace(trace, out, extra={"session_log": str(log_path),
                                                **(extra or {})}).values())
    if log.hip_angles_are_isb:
        paths.append(write_session_motion(out / "motion.mot", log))
    else:
        print(f"emsmpc {command}: warning: {log_path} predates the ISB / OpenSim hip "
              "angles (format version 1): its hip angles mean other motions away from the "
              "seated pose; no motion.mot written", file=sys.stderr)
    try:
        paths += plot_trace(trace, out)
    except ModuleNotFoundError as exc:  # matplotlib is an optional extra
        print(f"emsmpc {command}: warning: plots not written: {exc}", file=sys.stderr)
    return paths, log


def _run(args: argparse.Namespace) -> int:
    """``emsmpc run``: the real-time runner with a source, a stimulator and a clock."""
    import time

    from emsmpc.ocp.problems import samples_for
    from emsmpc.runtime import (
        LOG_NAME,
        MonotonicClock,
        ProgressPrinter,
        Runner,
        RunnerSettings,
        StartupError,
        StopReason,
        VirtualClock,
    )
    from emsmpc.sim.scenario import (
        MAX_DURATION_S,
        MAX_DURATION_WHY,
        NOISE_CASES,
        ClosedLoopSettings,
    )

    problem = _build_problem(args.problem, args.subject, args.exercise, args.knee_sign)
    K = samples_for(args.duration, problem.dt, "--duration", MAX_DURATION_S, MAX_DURATION_WHY)
    duration = K * problem.dt
    case = NOISE_CASES[args.noise]
    integer(args.seed, "--seed", low=0)
    electrodes = None
    if args.subject:
        from emsmpc.io.subject_files import load_subject

        electrodes = load_subject(args.subject).electrodes
    channels = None
    if args.channels:
        try:
            channels = tuple(int(c) for c in args.channels.split(","))
        except ValueError:
            raise ConfigError(f"--channels must be comma-separated integers, got "
                              f"{args.channels!r}") from None
    settings = RunnerSettings(duration_s=duration, max_sensor_age_s=args.max_sensor_age,
                              max_consecutive_misses=integer(args.max_misses, "--max-misses",
                                                             low=1))
    out = Path(args.out or f"emsmpc-out/run-{problem.name}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None
    # The plant of --source sim and the controller's compensation come from the same
    # description as simulate's (_loop_delays), so the two cannot differ.
    plant_delay, ctrl_delay = _loop_delays(case)
    source = _session_source(args.source, problem,
                             ClosedLoopSettings(noise=case, plant_delay_s=plant_delay),
                             args.seed, args.subject, args.calibration)
    stimulator = _stimulator(args.device, args.port, problem.model.device, args.guardian,
                             out / "guardian.jsonl")
    quiet = args.quiet
    if not quiet:
        print(problem.description)
        print(f"building the {args.controller} controller ...", flush=True)
    controller = _build_controller(problem, args.controller, args.qp, None,
                                   (case.q_std, case.qd_std), ctrl_delay, c_step=args.c_step)
    clock = VirtualClock() if args.virtual_clock else MonotonicClock()
    log_path = out / LOG_NAME
    progress = None if quiet else ProgressPrinter(problem.model.free_joints,
                                                  problem.model.stimulated, duration,
                                                  problem.dt)
    runner = Runner(problem, controller, stimulator, source, clock, log_path, settings,
                    electrodes=electrodes, channels=channels, progress=progress,
                    meta={"subject_file": args.subject, "exercise_file": args.exercise,
                          "virtual_clock": bool(args.virtual_clock),
                          "controller_info": dict(getattr(controller, "info", {})),
                          "plant_delay_s": _source_delay(source)})
    if not quiet:
        print(f"running {duration:g} s: source {source.name}, device {stimulator.name}, "
              f"{'virtual' if args.virtual_clock else 'real-time'} clock; log {log_path}; "
              "Ctrl-C lowers the leg to rest and stops (again: ramps out at once)", flush=True)
    t0 = time.perf_counter()
    try:
        result = runner.run()
    except StartupError as exc:
        print(f"emsmpc run: start-up check failed, no current flowed: {exc}", file=sys.stderr)
        return 1
    finally:
        source.close()
    _flush_c_stdout()
    if not quiet:
        print(f"session over after {time.perf_counter() - t0:.1f} s wall time")
    paths, _ = _write_session(log_path, out, "run")
    guardian_log = out / "guardian.jsonl"
    if getattr(stimulator, "log_path", None) == guardian_log and guardian_log.exists():
        paths.append(guardian_log)
    for path in [log_path, *paths]:
        print(f"{path} written")
    ok = (StopReason.COMPLETED, StopReason.INTERRUPTED, StopReason.SIGTERM,
          StopReason.OPERATOR, StopReason.SOURCE_ENDED)
    if result.stop_reason not in ok:
        print(f"emsmpc run: stopped early ({result.stop_reason.value}): {result.message}; "
              "exit code 1", file=sys.stderr)
        return 1
    return 0


def _replay(args: argparse.Namespace) -> int:
    """``emsmpc replay LOG``: a session log re-plotted with the trace tools."""
    log_path = Path(args.log)
    out = Path(args.out or log_path.parent / "replay")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None
    paths, _ = _write_session(log_path, out, "replay")
    for path in paths:
        print(f"{path} written")
    return 0


def _angles_deg(text: str, count: int, option: str) -> np.ndarray:
    """Comma-separated degrees -> rad, or ConfigError naming the option."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"{option} must be {count} comma-separated angles in deg, got "
                          f"{text!r}") from None
    if len(vals) != count or not all(np.isfinite(vals)):
        raise ConfigError(f"{option} must be {count} comma-separated finite angles in deg, "
                          f"got {text!r}")
    return np.radians(vals)


def _imu_weights(text: str) -> dict[str, float]:
    """``LABEL=W,LABEL=W`` -> {label: weight}, or ConfigError naming --weights."""
    out: dict[str, float] = {}
    for item in text.split(","):
        label, sep, value = item.partition("=")
        try:
            w = float(value)
        except ValueError:
            w = math.nan
        if not sep or not label.strip() or not (math.isfinite(w) and w >= 0):
            raise ConfigError(f"--weights must be LABEL=W pairs with W >= 0 (e.g. "
                              f"tibia_r_imu=0.1,calcn_r_imu=0.1), got {item!r}")
        out[label.strip()] = w
    return out


def _ik(args: argparse.Namespace) -> int:
    """``emsmpc ik``: IMU inverse kinematics of an orientation file."""
    from emsmpc.io.imu_files import ik_from_files, ik_summary_text, write_ik_motion
    from emsmpc.io.subject_files import load_subject

    limb = LowerLimb(load_subject(args.subject) if args.subject else None)
    pose = _angles_deg(args.pose_deg, 5, "--pose-deg") if args.pose_deg else None
    s2o = _angles_deg(args.sensor_to_opensim_deg, 3, "--sensor-to-opensim-deg")
    heading = None if args.heading_axis == "none" else args.heading_axis
    weights = _imu_weights(args.weights) if args.weights else None
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None
    print(f"emsmpc ik: {args.orientations} ({args.side} leg), calibration "
          f"{args.calibration or 'its first row'} ...", flush=True)
    run = ik_from_files(limb, args.orientations, args.calibration, side=args.side, pose=pose,
                        posture=args.pose, sensor_to_opensim=s2o, base_imu=args.base_imu,
                        base_heading_axis=heading, weights=weights,
                        progress=not args.quiet)
    text = ik_summary_text(run)
    print(text)
    paths = [write_ik_motion(out / "ik.mot", run)]
    (out / "summary.txt").write_text(text + "\n")
    paths.append(out / "summary.txt")
    try:
        from emsmpc.io.ik_plots import plot_ik

        paths.append(plot_ik(run, limb, out / "ik.png"))
    except ModuleNotFoundError as exc:  # matplotlib is an optional extra
        print(f"emsmpc ik: warning: plot not written: {exc}", file=sys.stderr)
    for path in paths:
        print(f"{path} written")
    return 0


def _emg(args: argparse.Namespace) -> int:
    """``emsmpc emg``: a recording -> excitations, activations, a plot and a summary."""
    from emsmpc.io.emg_files import (
        emg_summary_text,
        read_emg,
        read_pulses,
        write_emg_results,
    )
    from emsmpc.io.subject_files import load_subject
    from emsmpc.sensing.emg import process_emg

    subject = load_subject(args.subject)
    if not subject.emg:
        raise ConfigError(f"subject file {args.subject} has no [emg] table: it names the "
                          "recording's channels, their muscle groups and MVC values")
    recording = read_emg(args.file)
    samples = recording.select(subject.emg)
    pulses = read_pulses(args.pulses) if args.pulses else None
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable directory: {exc}") from None
    res = process_emg(recording.time, samples, subject.emg, pulses=pulses)
    text = emg_summary_text(res, str(args.file))
    print(text)
    paths = write_emg_results(out, res)
    (out / "summary.txt").write_text(text + "\n")
    paths.append(out / "summary.txt")
    try:
        from emsmpc.io.emg_plots import plot_emg

        paths.append(plot_emg(res, out / "emg.png", f"EMG {args.file}"))
    except ModuleNotFoundError as exc:  # matplotlib is an optional extra
        print(f"emsmpc emg: warning: plot not written: {exc}", file=sys.stderr)
    for path in paths:
        print(f"{path} written")
    return 0


#: What ``emsmpc bench`` runs by default, in this order (638 s measured on 2 cores); the
#: other scripts of benchmarks/ run when named (offline_solve alone took 498 s).
BENCH_DEFAULT = ("phases", "mpc_step", "scaling", "peers", "headline")


def _cstep(args: argparse.Namespace) -> int:
    """``emsmpc cstep``: the default RTI controller's step as C in --out: the sources, the
    first linearisation point (w_init.txt), a README.txt, and (unless --sources-only) the
    library and the timing harness compiled for this machine. Exit code 0, 1 if the
    compile failed, 2 on bad input."""
    import shlex

    import numpy as np

    from emsmpc.codegen import c_compiler
    from emsmpc.controllers.rti import RtiController
    from emsmpc.embedded import StepFunctions, build, write_sources
    from emsmpc.embedded.c_step import check_folder, compile_commands, qp_choice
    from emsmpc.embedded.libraries import libraries

    libs = libraries(args.hpipm, args.lapack)  # before the build: names what is missing

    problem = _build_problem(args.problem, args.subject, args.exercise, args.knee_sign)
    out = Path(args.out or f"emsmpc-out/cstep-{problem.name.lower()}")
    try:
        check_folder(out)  # before the controller's build: bad input costs nothing
    except FileExistsError as exc:
        raise ConfigError(f"--out: {exc}") from None
    print(f"{problem.name}: building the RTI controller and its converged first plan ...",
          flush=True)
    ctrl = RtiController(problem)
    fns = StepFunctions(ctrl)
    qp = qp_choice(args.qp, libs, fns.dims)
    try:
        if args.sources_only:
            write_sources(fns, out, qp)
        else:
            built = build(fns, out, libs=libs, qp=qp)
            print(f"compiled in {built.compile_time_s:.1f} s against {libs.label}: "
                  f"{built.library}, {built.harness}")
    except FileExistsError as exc:
        raise ConfigError(f"--out: {exc}") from None
    except RuntimeError as exc:
        print(f"emsmpc cstep: {exc}", file=sys.stderr)
        return 1
    w_init = ctrl.trajectory
    np.savetxt(out / "w_init.txt", w_init, fmt="%.17g")
    d = fns.dims
    cmds = compile_commands(c_compiler() or "cc", Path("."), libs=libs)
    (out / "README.txt").write_text("\n".join([
        f"emsmpc's RTI step for {problem.name}, generated as C (docs/embedded.md of emsmpc).",
        "",
        f"Sizes: N = {d.N} stages, nx = {d.nx} states, nu = {d.nu} muscle groups, nq = "
        f"{d.nq} joints, np = {d.np_} model parameters, n_w = {d.n_w} decision variables.",
        "API: emsmpc_rti.h (create with w_init.txt's values, then prepare and feedback "
        "every sample).",
        "w_init.txt: the first linearisation point, the controller's converged plan from "
        "its start state (one value per line).",
        "",
        f"QP solver: {qp} (emsmpc_dims.h: EMSMPC_QP_HPIPM {int(qp == 'hpipm')}).",
        f"Built here with (in this folder), against {libs.label}:",
        *("  " + shlex.join(c) for c in cmds), ""]))
    print(f"wrote the C step for {problem.name} to {out} (sizes: N {d.N}, nx {d.nx}, nu "
          f"{d.nu}, n_w {d.n_w}; see README.txt)")
    return 0


def _benchmarks_dir() -> Path:
    import emsmpc

    folder = Path(emsmpc.__file__).resolve().parent.parent / "benchmarks"
    if not (folder / "_common.py").exists():
        raise ConfigError(
            "emsmpc bench runs the scripts in benchmarks/ of a source checkout (next to "
            f"the emsmpc package); none at {folder}. Clone the repository and install it "
            "with pip install -e \".[bench]\""
        )
    return folder


def _bench(args: argparse.Namespace) -> int:
    """``emsmpc bench``: run benchmark scripts one after another, each in its own
    process with one BLAS/OpenMP thread, and report how long each took."""
    import subprocess
    import time

    folder = _benchmarks_dir()
    available = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))
    if args.list:
        for name in available:
            mark = " (default)" if name in BENCH_DEFAULT else ""
            print(f"{name}{mark}")
        return 0
    scripts = args.scripts or list(BENCH_DEFAULT)
    unknown = [s for s in scripts if s not in available]
    if unknown:
        raise ConfigError(f"unknown benchmark {unknown}; available: {available}")
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    env["PYTHONPATH"] = os.pathsep.join(
        [str(folder.parent), *filter(None, [os.environ.get("PYTHONPATH")])])
    extra = (["--quick"] if args.quick else []) + (["--out", args.out] if args.out else [])
    done: list[tuple[str, float, int]] = []
    t_all = time.perf_counter()
    for i, name in enumerate(scripts, 1):
        print(f"emsmpc bench [{i}/{len(scripts)}] {name}{' --quick' if args.quick else ''}"
              " ...", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run([sys.executable, str(folder / f"{name}.py"), *extra],
                            env=env).returncode
        done.append((name, time.perf_counter() - t0, rc))
        print(f"emsmpc bench: {name} {'done' if rc == 0 else f'FAILED ({rc})'} in "
              f"{done[-1][1]:.0f} s", flush=True)
    print(f"\nemsmpc bench: {len(done)} scripts in {time.perf_counter() - t_all:.0f} s; "
          f"results in {args.out or folder / 'results'}")
    for name, secs, rc in done:
        print(f"  {name:14s} {secs:7.0f} s  {'ok' if rc == 0 else f'exit {rc}'}")
    return 0 if all(rc == 0 for _, _, rc in done) else 1


def _study(args: argparse.Namespace) -> int:
    """``emsmpc study``: the cells of a study file on Dask (or sequentially with
    --workers 0), resumed where an earlier run stopped; the table and summary plot.
    Exit code 0 when every cell has a row (failed cells included: they are results),
    1 when cells are missing (a worker lost them: run again to resume), 2 bad input."""
    from emsmpc.studies import load_study, run_study
    from emsmpc.studies.results import summary_text

    study = load_study(args.study)
    if args.workers is not None:
        integer(args.workers, "--workers", low=0)
    if args.scheduler and args.workers is not None:
        raise ConfigError("--workers is for the local cluster; --scheduler uses the "
                          "workers of the running cluster")
    sequential = args.workers == 0 and not args.scheduler
    out = Path(args.out or f"emsmpc-out/study-{study.name}")
    engine = "sequential" if sequential else "dask"
    where = ("in this process" if sequential else f"on the Dask scheduler {args.scheduler}"
             if args.scheduler else f"on a local Dask cluster of {args.workers or os.cpu_count()} "
             "worker processes")
    print(f"study {study.name}: {len(study.cells)} cells ({', '.join(study.run)} x "
          f"{len(study.exercises)} exercises x {len(study.subjects)} subjects), {where}; "
          f"results in {out}", flush=True)
    run = run_study(study, out, engine=engine, workers=args.workers or None,
                    scheduler=args.scheduler, progress=sys.stderr)
    print(summary_text(run))
    for path in (run.table, run.plot):
        if path is not None:
            print(f"{path} written")
    if not run.complete:
        print(f"emsmpc study: {run.counts['missing']} cells have no result (lost with a "
              "worker): run the same command again to complete them; exit code 1",
              file=sys.stderr)
        return 1
    return 0


def _add_study_parser(sub) -> None:
    """The ``study`` subcommand's arguments."""
    st = sub.add_parser(
        "study",
        help="a study: many subjects, exercises and settings (check, optimize, simulate "
        "per cell) on Dask, one results table",
        description="Runs the cells of a study file (TOML: subjects, exercises, settings, "
        "seeds, what to run; docs/studies.md) on Dask distributed: a local cluster by "
        "default, a running scheduler with --scheduler, or sequentially in this process "
        "with --workers 0. Each cell's files and row go to --out/cells/<hash>/; "
        "results.csv (one row per cell) and summary.png to --out. Running it again skips "
        "the cells already done. Exit code 0 when every cell has a row (failed cells "
        "are rows with their error), 1 when some were lost (run again), 2 bad input.",
    )
    st.add_argument("study", metavar="STUDY.toml", help="the study file")
    st.add_argument("--out", metavar="DIR",
                    help="results folder (default: emsmpc-out/study-<name>)")
    st.add_argument("--scheduler", metavar="ADDRESS",
                    help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers "
                    "must see the study's files and --out at the same paths)")
    st.add_argument("--workers", type=int, metavar="N",
                    help="worker processes of the local Dask cluster (default: one per "
                    "core); 0 runs the cells sequentially in this process, without Dask")
    st.set_defaults(func=_study)


def _add_subject_and_exercise(parser: argparse.ArgumentParser) -> None:
    """--subject, --exercise and --knee-sign, the same on every command that takes them."""
    parser.add_argument(
        "--subject", metavar="FILE", help="subject TOML file (default: 75 kg, 1.75 m male)"
    )
    parser.add_argument(
        "--exercise", metavar="FILE",
        help="exercise reference file (.csv in our conventions, or OpenSim .mot/.sto) for "
        "the problem's free joints, instead of the problem's built-in exercise",
    )
    parser.add_argument(
        "--knee-sign", default="auto", choices=["auto", "1", "-1"],
        help="OpenSim files only: 1 if knee_angle is + in flexion (Rajagopal2015), -1 if "
        "- in flexion (gait2392 and models built on it); auto detects it from the file's "
        "knee column and says which it used (default: %(default)s)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="emsmpc", description="Optimal control and MPC of FES for the lower limb."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser(
        "model",
        help="print the leg model (segments, DH table, the motion of each coordinate, frame "
        "poses, mass matrix); write its URDF or a figure of the hip's coordinates",
    )
    m.add_argument(
        "--subject", metavar="FILE", help="subject TOML file (default: 75 kg, 1.75 m male)"
    )
    m.add_argument("--posture", default="seated", choices=[p.value for p in Posture])
    m.add_argument(
        "--q-deg", type=float, nargs="+", metavar="DEG",
        help="joint angles in deg (hip flexion, abduction, rotation, knee, ankle; with "
        "--hip-order paper: hip rotation, abduction, flexion, knee, ankle); default: the "
        "posture's pose",
    )
    m.add_argument(
        "--hip-order", default="isb", choices=["isb", "paper"],
        help="isb: the model's hip (ISB / OpenSim: flexion, then abduction, then rotation); "
        "paper: the source paper's Table 2 order (rotation, abduction, flexion), printed for "
        "comparison only (default: %(default)s)",
    )
    m.add_argument("--urdf", metavar="PATH", help="write the model as URDF to PATH")
    m.add_argument(
        "--figure", metavar="PATH.png",
        help="draw the leg at +20 deg of each hip coordinate, seated and standing (and the "
        "paper's order, standing) to PATH.png; needs matplotlib",
    )
    m.set_defaults(func=_model)

    c = sub.add_parser(
        "check",
        help="static reachability check: can the stimulated muscles hold the exercise at all "
        "(exit code 0 reachable, 1 not)",
    )
    c.add_argument("--problem", required=True, metavar="K1|L5", help="the reference problem")
    _add_subject_and_exercise(c)
    c.add_argument(
        "--out", metavar="DIR",
        help="directory for reachability.json and reachability.png (default: "
        "emsmpc-out/check-<problem>)",
    )
    c.set_defaults(func=_check)

    o = sub.add_parser(
        "optimize",
        help="offline optimal control: the stimulation that tracks the exercise best "
        "(exit code 0 solved, 1 solver failed)",
        description="Offline optimal control of a reference problem: one NLP over the "
        "horizon, solved once. Writes solution.npz (every trajectory, SI units), "
        "summary.json and angles/stimulation/activations/torques.png to --out. Defaults "
        "per problem: K1 multiple shooting with Ipopt over one reference period (5 s); "
        "L5 collocation with Ipopt over 2.5 s (its full 11.5 s period works but takes "
        "minutes: --duration 11.5). Exit code 0 if the solver succeeded, 1 if it did not "
        "(files still written), 2 on bad input.",
    )
    o.add_argument("--problem", required=True, metavar="K1|L5", help="the reference problem")
    _add_subject_and_exercise(o)
    o.add_argument(
        "--transcription", choices=["ms", "collocation"],
        help="ms: multiple shooting with RK4 substeps; collocation: Radau, degree 3. "
        "Default: ms for K1, collocation for L5 (L5 is stiff, ~3700 1/s from the seat and "
        "the light foot: ms needs 30 RK4 substeps per 20 ms interval there)",
    )
    o.add_argument(
        "--solver", choices=["ipopt", "fatrop", "sqp"],
        help="NLP solver. Default: ipopt (MUMPS with METIS ordering; measured on L5 over "
        "1 s: 4.2 s against fatrop's 5.5 s, offline_solve.md)",
    )
    o.add_argument(
        "--duration", type=float, metavar="S",
        help="horizon in s (default: one reference period for K1, 5 s for its built-in "
        "exercise; 2.5 s for L5)",
    )
    o.add_argument(
        "--out", metavar="DIR",
        help="directory for the files (default: emsmpc-out/optimize-<problem>)",
    )
    o.add_argument(
        "--quiet", action="store_true",
        help="do not print the solver's iteration table",
    )
    o.set_defaults(func=_optimize)

    d = SIMULATE_DEFAULTS
    s = sub.add_parser(
        "simulate",
        help="closed loop: an MPC controller drives the simulated leg (mismatched plant, "
        "sensor noise); writes the trace, metrics and plots",
        description="Closed-loop test of a reference problem: the controller (RTI or "
        "converged NMPC, with estimation and the safety layer) drives the plant (muscles "
        "20 % weaker than the controller's model, the noise case's sensor) at 50 Hz. "
        "Prints a progress line per simulated second and the summary (RMSE, stimulation, "
        "solve times against the deadline, fallbacks); writes trace.npz, metrics.json, "
        "summary.txt and angles/stimulation/activations/solve_times.png to --out. Exit "
        "code 0 when the run completed (whatever the tracking), 2 on bad input.",
    )
    s.add_argument("--problem", default=d["problem"], metavar="K1|L5",
                   help="the reference problem (default: %(default)s)")
    s.add_argument("--controller", default=d["controller"], choices=["rti", "nmpc"],
                   help="rti: one Gauss-Newton QP per sample; nmpc: the NLP solved to "
                   "convergence per sample (default: %(default)s)")
    s.add_argument("--qp", metavar="daqp|osqp|NAME",
                   help="rti's QP solver: daqp (the QP condensed onto the controls), osqp, "
                   f"hpipm or an installed qpsolvers backend (default: {d['qp']})")
    s.add_argument("--c-step", action="store_true",
                   help="rti, and nmpc's gn: linearise, condense and solve each QP in the "
                   "compiled C step (emsmpc cstep; built once per machine), the "
                   "processor-tuned libraries where installed")
    s.add_argument("--solver", choices=["gn", "ipopt", "fatrop", "sqp"],
                   help="nmpc's solver: gn, Gauss-Newton SQP on the RTI QP (the default: "
                   "K1 ~13 ms per step, L5 ~80 ms), or an NLP solver expanded to SX")
    s.add_argument("--noise", default=d["noise"], choices=["nominal", "imu"],
                   help="sensor case: nominal 0.5 deg / 5 deg/s; imu 3 deg, a drifting "
                   "bias up to 3 deg and a 25 ms plant delay (default: %(default)s)")
    s.add_argument("--sensing", default="joint", choices=["joint", "imu"],
                   help="how the controller measures the leg: joint, a joint-angle sensor "
                   "with the noise case's noise; imu, four synthetic IMUs (2 deg noise, "
                   "heading drift, unknown mountings) calibrated on a static trial and "
                   "fitted by IMU inverse kinematics (default: %(default)s)")
    s.add_argument("--delay", type=float, metavar="S",
                   help="the plant's stimulation-to-torque delay in s, e.g. 0.05 "
                   "(electromechanical delay; default: the noise case's, 0 or 0.025)")
    s.add_argument("--controller-delay", type=float, metavar="S",
                   help="the delay the controller compensates, in s (default: --delay plus "
                   "a fixed --latency; 0 for none); may differ from the plant's")
    s.add_argument("--delay-estimation", action="store_true",
                   help="estimate the delay online around --controller-delay (a bank of "
                   "one-step predictors, 0.6 to 1.4 times it) and compensate the estimate")
    s.add_argument("--reciprocal", action="store_true",
                   help="rti: at most one group of each antagonist pair per stage "
                   "(reciprocal inhibition: less co-contraction)")
    s.add_argument("--coactivation", type=float, default=0.0, metavar="C",
                   help="rti: weight of the co-activation cost C sum a_i a_j of each "
                   "antagonist pair over the horizon (e.g. 300 with --reciprocal; 0: none)")
    s.add_argument("--volitional", action="append", metavar="GROUP:LEVEL[:WHEN]",
                   help="the subject's own activation of a stimulated group, e.g. "
                   "knee_extensors:0.1 (while the reference moves the joint its way; "
                   "':always' for throughout); repeatable")
    s.add_argument("--emg", action="store_true",
                   help="measure the volitional activation by EMG (synthetic EMG with the "
                   "stimulation's artefacts, processed online) and give it to the "
                   "controller's prediction")
    s.add_argument("--latency", default="0", metavar="S|measured",
                   help="when a command reaches the plant after its sample starts: a fixed "
                   "compute latency in s, or measured (each command's own measurement-to-"
                   "command time) (default: %(default)s, at once)")
    s.add_argument("--duration", type=float, default=d["duration"], metavar="S",
                   help="simulated time in s (default: %(default)g)")
    s.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the sensor noise (default: %(default)s)")
    _add_subject_and_exercise(s)
    s.add_argument("--out", metavar="DIR",
                   help="directory for the files (default: "
                   "emsmpc-out/simulate-<problem>-<controller>)")
    s.add_argument("--quiet", action="store_true",
                   help="print only the summary and the paths, no progress lines")
    s.set_defaults(func=_simulate)

    r = sub.add_parser(
        "run",
        help="the real-time runner: a controller drives a stimulator from a sensor source "
        "at 50 Hz on absolute deadlines; writes the session log, trace and plots",
        description="Runs a session: start-up check (the device answers and accepts the "
        "channels, the sensors are fresh, the subject's electrodes are the controller's "
        "groups), then every sample: read the source, step the controller, send the command, "
        "log. Stops with a ramp to zero on Ctrl-C, SIGTERM, a device error, stale sensors or "
        "repeated deadline misses. Writes session.jsonl as it goes (one JSON line per step), "
        "then trace.npz, metrics.json, summary.txt and the plots to --out. Exit code 0 when "
        "the session ran to its end (or was stopped by Ctrl-C, SIGTERM, or the end of a "
        "replay), 1 when it stopped on a fault or the start-up check refused it, 2 on bad "
        "input.",
    )
    r.add_argument("--problem", default="K1", metavar="K1|L5",
                   help="the reference problem (default: %(default)s)")
    r.add_argument("--source", nargs="+", default=["sim"], metavar="sim|replay FILE|udp PORT",
                   help="sim: the simulated mismatched plant, driven by what was sent; "
                   "replay FILE: a trace.npz of emsmpc simulate, a session.jsonl, or an IMU "
                   "orientation file .sto (through IMU inverse kinematics); udp PORT: "
                   "datagrams on 127.0.0.1 (docs/runtime.md) (default: sim)")
    r.add_argument("--calibration", metavar="FILE.sto",
                   help="--source replay FILE.sto: the static trial to calibrate the IMUs on "
                   "(default: the file's first row)")
    r.add_argument("--device", default="sim", metavar="sim|rehastim2",
                   help="sim: a simulated stimulator that checks and records the sends; "
                   "rehastim2: RehaStim2 over ScienceMode2 (extra 'device') on --port "
                   "(default: %(default)s)")
    r.add_argument("--port", metavar="DEV", help="the stimulator's serial port, e.g. /dev/ttyUSB0")
    r.add_argument("--guardian", action=argparse.BooleanOptionalAction, default=None,
                   help="own the stimulator in a guardian process that stops it when this "
                   "one dies (docs/devices.md); its log is guardian.jsonl in --out "
                   "(default: on for rehastim2, off for sim)")
    r.add_argument("--channels", metavar="C1,C2,...",
                   help="device channel of each stimulated group, in the problem's order "
                   "(default: 1, 2, ...)")
    r.add_argument("--controller", default="rti", choices=["rti", "nmpc"],
                   help="the controller (default: %(default)s)")
    r.add_argument("--qp", metavar="daqp|osqp|NAME",
                   help=f"rti's QP solver (default: {DEFAULT_QP})")
    r.add_argument("--c-step", action="store_true",
                   help="rti: the QP linearised, condensed and solved by the compiled C step")
    r.add_argument("--noise", default="nominal", choices=["nominal", "imu"],
                   help="--source sim: the sensor case of the plant and its delay (imu: "
                   "25 ms), which the controller compensates as simulate's does "
                   "(default: %(default)s)")
    r.add_argument("--seed", type=int, default=0, metavar="N",
                   help="--source sim: seed of the sensor noise (default: %(default)s)")
    r.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="session length in s (default: %(default)g)")
    r.add_argument("--virtual-clock", action="store_true",
                   help="a virtual clock that jumps to each deadline (tests, soaks): no "
                   "real-time waiting")
    r.add_argument("--max-misses", type=int, default=5, metavar="N",
                   help="stop after N consecutive deadline misses (default: %(default)s)")
    r.add_argument("--max-sensor-age", type=float, default=0.1, metavar="S",
                   help="stop when no fresh reading came for S seconds (default: %(default)g)")
    _add_subject_and_exercise(r)
    r.add_argument("--out", metavar="DIR",
                   help="directory for the files (default: emsmpc-out/run-<problem>)")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.set_defaults(func=_run)

    rp = sub.add_parser(
        "replay",
        help="re-plot a session log of emsmpc run with the closed-loop trace tools",
        description="Reads a session.jsonl (a log cut short by a crash too: its partial "
        "last line is dropped) and writes trace.npz, metrics.json, summary.txt and the "
        "plots to --out; prints the summary and the stop reason.",
    )
    rp.add_argument("log", metavar="LOG", help="the session log (session.jsonl)")
    rp.add_argument("--out", metavar="DIR",
                    help="directory for the files (default: replay/ beside the log)")
    rp.set_defaults(func=_replay)

    k = sub.add_parser(
        "ik",
        help="IMU inverse kinematics: joint angles from an OpenSense orientation file "
        "(.sto quaternions), written as an OpenSim .mot and a plot",
        description="Calibrates the IMUs on a static trial (--calibration, all its rows, "
        "or the recording's first row) in a known pose (--pose: seated, standing or supine; "
        "by default told from the trial where it can be: an upright pelvis is taken as "
        "seated, and the summary says which pose was assumed), then fits every frame of "
        "--orientations by IMU inverse kinematics on the subject's leg. Columns follow "
        "OpenSense: pelvis_imu, femur_<side>_imu, tibia_<side>_imu, calcn_<side>_imu, "
        "each w,x,y,z. Writes ik.mot (OpenSim "
        "coordinates in degrees: loads in OpenSim and as an --exercise file), "
        "summary.txt and ik.png to --out.",
    )
    k.add_argument("--orientations", required=True, metavar="FILE",
                   help="the recording: an OpenSim .sto of quaternions (DataType=Quaternion)")
    k.add_argument("--calibration", metavar="FILE",
                   help="a static trial .sto with the same IMU columns (default: the "
                   "recording's first row)")
    k.add_argument("--side", default="r", choices=["r", "l"],
                   help="the leg the IMUs are on (default: %(default)s)")
    k.add_argument("--subject", metavar="FILE",
                   help="subject TOML file (default: 75 kg, 1.75 m male)")
    k.add_argument("--pose", default="auto", choices=list(POSTURE_CHOICES),
                   help="the static trial's pose: seated (hip flexion 90, knee 90 deg), "
                   "standing (the leg straight) or supine (lying on the back, the leg "
                   "straight; --heading-axis is then the base IMU's axis toward the feet); "
                   "auto tells the pelvis's attitude from gravity in the base IMU and takes "
                   "an upright pelvis as seated (default: %(default)s)")
    k.add_argument("--pose-deg", metavar="A,B,C,D,E",
                   help="the leg's angles in the static trial instead of the pose's: hip "
                   "flexion, abduction, rotation, knee, ankle in deg (e.g. 90,0,0,60,0)")
    k.add_argument("--sensor-to-opensim-deg", default="-90,0,0", metavar="X,Y,Z",
                   help="OpenSense's sensor_to_opensim_rotations in deg, space-fixed X, Y, "
                   "Z (default: %(default)s, Z-up sensor data)")
    k.add_argument("--base-imu", default="pelvis_imu", metavar="LABEL",
                   help="the heading correction's IMU (default: %(default)s)")
    k.add_argument("--heading-axis", default="z",
                   choices=["x", "-x", "y", "-y", "z", "-z", "none"],
                   help="the base IMU's axis that points forward (toward the feet for "
                   "--pose supine); none for no heading correction (default: %(default)s)")
    k.add_argument("--weights", metavar="LABEL=W,...",
                   help="orientation weights per IMU (OpenSense's orientation_weights; "
                   "default 1 each), e.g. tibia_r_imu=0.1,calcn_r_imu=0.1 to keep a knee "
                   "that the model's hinge cannot follow from pulling the hip")
    k.add_argument("--out", metavar="DIR", default="emsmpc-out/ik",
                   help="directory for the files (default: %(default)s)")
    k.add_argument("--quiet", action="store_true", help="no progress lines")
    k.set_defaults(func=_ik)

    e = sub.add_parser(
        "emg",
        help="EMG as CEINMS processes it: excitations and activations of a recording "
        "(CSV, OpenSim .sto/.mot, C3D), stimulation artefacts removed",
        description="Reads the recording's channels named in the subject file's [emg] "
        "table (channel -> muscle group, MVC), removes the artefacts and M-waves of the "
        "pulses in --pulses (blanking, pulse-interval templates), and computes the "
        "volitional excitation (high-pass 30 Hz, rectification, low-pass 6 Hz, / MVC; "
        "zero phase) and the activation (CEINMS's activation dynamics). Writes "
        "excitations.csv, activations.csv, summary.txt and emg.png to --out.",
    )
    e.add_argument("--file", required=True, metavar="FILE",
                   help="the recording: .csv (time_s + channels), .sto/.mot, or .c3d "
                   "(analog channels; needs the c3d extra)")
    e.add_argument("--subject", required=True, metavar="FILE",
                   help="subject TOML file with an [emg] table")
    e.add_argument("--pulses", metavar="FILE",
                   help="stimulation pulses: a CSV with columns time_s, group")
    e.add_argument("--out", metavar="DIR", default="emsmpc-out/emg",
                   help="directory for the files (default: %(default)s)")
    e.set_defaults(func=_emg)

    dm = sub.add_parser(
        "demo",
        help="the main job: K1 knee extension in closed loop with RTI/DAQP, nominal "
        "noise, 20 s",
        description="The closed-loop demo: emsmpc simulate --problem K1 --controller rti "
        f"--qp {DEFAULT_QP} --noise nominal --duration 20, quietly; prints the summary and "
        "writes "
        "the files and plots to --out.",
    )
    dm.add_argument("--out", metavar="DIR", default="emsmpc-out/demo",
                    help="directory for the files (default: %(default)s)")
    dm.add_argument("--duration", type=float, default=d["duration"], metavar="S",
                    help="simulated time in s (default: %(default)g)")
    _add_subject_and_exercise(dm)
    dm.set_defaults(func=_demo)

    cs = sub.add_parser(
        "cstep",
        help="the RTI controller's step as C (no Python): sources, library, timing harness",
        description="Generates the default RTI controller's step for a problem as C "
        "(emsmpc_rti.h: emsmpc_rti_prepare and emsmpc_rti_feedback every sample, no "
        "allocation in the loop) with its first linearisation point (w_init.txt) and, "
        "unless --sources-only, compiles the library and the timing harness against "
        "HPIPM, BLASFEO, DAQP and LAPACK: the processor-tuned builds where installed "
        "(acados's HPIPM and BLASFEO, scipy-openblas32's OpenBLAS), else the casadi "
        "wheel's. Exit code 0, 1 if the compile failed, 2 on bad input.",
    )
    cs.add_argument("--problem", required=True, metavar="K1|L5", help="the reference problem")
    _add_subject_and_exercise(cs)
    cs.add_argument("--out", metavar="DIR",
                    help="directory for the C step (default: emsmpc-out/cstep-<problem>); "
                    "it must be new, empty or hold an earlier C step")
    cs.add_argument("--sources-only", action="store_true",
                    help="write the sources without compiling them (for another target)")
    cs.add_argument("--hpipm", default="auto", choices=HPIPM_CHOICES,
                    help="HPIPM and BLASFEO: acados's (built for AVX2), the casadi wheel's "
                    "(generic), or auto (acados's where installed and supported; default)")
    cs.add_argument("--lapack", default="auto", choices=LAPACK_CHOICES,
                    help="LAPACK and BLAS: scipy-openblas32's OpenBLAS, the casadi wheel's, "
                    "or auto (scipy-openblas32's where installed; default)")
    cs.add_argument("--qp", default="auto", choices=QP_CHOICES,
                    help="the feedback's QP solver: DAQP on the condensed QP, HPIPM's "
                    "Riccati interior point on the partially condensed one, or auto "
                    "(HPIPM with acados's BLASFEO on a QP of 100 or more condensed "
                    "variables, else DAQP; default)")
    cs.set_defaults(func=_cstep)

    b = sub.add_parser(
        "bench",
        help="run the solver timing benchmarks (benchmarks/*.py) and write their tables",
        description="Runs the benchmark scripts of the source checkout one after another "
        f"(default: {', '.join(BENCH_DEFAULT)}; 638 s measured on 2 cores), each "
        "writing JSON and a markdown table to benchmarks/results/ (or --out). Needs the "
        "bench extra: pip install -e \".[bench]\".",
    )
    b.add_argument("scripts", nargs="*", metavar="SCRIPT",
                   help="scripts to run, by name (see --list)")
    b.add_argument("--quick", action="store_true",
                   help="tiny runs that only check the scripts work (writes *_quick.*)")
    b.add_argument("--out", metavar="DIR", help="results folder (default benchmarks/results)")
    b.add_argument("--list", action="store_true", help="list the scripts and exit")
    b.set_defaults(func=_bench)
    _add_study_parser(sub)
    return parser


class _MessageFormatter(logging.Formatter):
    """The emsmpc logger's records as ``emsmpc: message`` lines (compile notices)."""

    def format(self, record: logging.LogRecord) -> str:
        head = "emsmpc: warning: " if record.levelno >= logging.WARNING else "emsmpc: "
        return head + record.getMessage()


def _log_to_stderr() -> logging.Handler:
    """Print the emsmpc logger's INFO and WARNING records (e.g. "compiling ... to C") to
    stderr while a command runs; returns the handler to remove afterwards."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_MessageFormatter())
    logger = logging.getLogger("emsmpc")
    logger.addHandler(handler)
    if logger.level == logging.NOTSET or logger.level > logging.INFO:
        logger.setLevel(logging.INFO)
    return handler


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler = _log_to_stderr()
    try:
        rc = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, where it is caught, not at exit
        return rc
    except EmsmpcError as exc:
        print(f"emsmpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (``emsmpc model | head``): stop quietly. Point stdout at
        # devnull so the interpreter's final flush does not raise again.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # stdout is not a real file (a test's capture)
            pass
        return 1
    finally:
        logging.getLogger("emsmpc").removeHandler(handler)


if __name__ == "__main__":
    raise SystemExit(main())
