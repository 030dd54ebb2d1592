"""The ``emsmpc`` command line.

    emsmpc model [--subject FILE] [--posture seated|supine|standing]
                 [--q-deg Q1 Q2 Q3 Q4 Q5] [--urdf PATH]
    emsmpc check --problem K1|L5 [--exercise FILE] [--subject FILE] [--out DIR]
    emsmpc optimize --problem K1|L5 [--exercise FILE] [--subject FILE]
                    [--transcription ms|collocation] [--solver ipopt|fatrop|sqp]
                    [--duration S] [--out DIR] [--quiet]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from emsmpc.errors import EmsmpcError, ModelError
from emsmpc.models import LowerLimb, Posture, Subject


def _model(args: argparse.Namespace) -> int:
    from emsmpc.io.model_report import model_report

    subject = Subject.from_toml(args.subject) if args.subject else Subject()
    leg = LowerLimb(subject, posture=args.posture)
    if args.q_deg is None:
        q = leg.q_default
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
        path = Path(args.urdf)
        path.parent.mkdir(parents=True, exist_ok=True)
        leg.to_urdf(path)
        print(f"URDF written to {path}")
    return 0


#: The free joints of each reference problem (the factories' models; checked by them).
_FREE_JOINTS: dict[str, tuple[str, ...]] = {
    "K1": ("knee_flexion",),
    "L5": ("hip_rotation", "hip_abduction", "hip_flexion", "knee_flexion",
           "ankle_dorsiflexion"),
}


def _build_problem(problem: str, subject_file: str | None, exercise_file: str | None):
    """The reference problem ``problem`` (K1, L5; any case) for the subject file (default
    subject if None), tracking the exercise file (the built-in exercise if None).

    The exercise is read for the problem's free joints (:func:`emsmpc.io.opensim.
    load_reference`) and passed to the factory as ``reference=``; every error about it
    (missing file, missing column, outside the range of motion) is a ConfigError naming
    the problem.
    """
    from emsmpc.errors import ConfigError
    from emsmpc.io.opensim import load_reference
    from emsmpc.ocp.problems import PROBLEMS

    name = problem.strip().upper()
    if name not in PROBLEMS:
        raise ConfigError(f"--problem must be one of {sorted(PROBLEMS)}, got {problem!r}")
    subject = Subject.from_toml(subject_file) if subject_file else None
    if not exercise_file:
        return PROBLEMS[name](subject)
    # Known without building the problem: its built-in exercise need not fit a subject
    # whose range of motion only the file's exercise respects.
    joints = _FREE_JOINTS.get(name) or PROBLEMS[name](subject).model.free_joints
    try:
        reference = load_reference(exercise_file, joints)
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


#: Per problem: default transcription, solver and horizon (s; None = one reference period).
OPTIMIZE_DEFAULTS: dict[str, tuple[str, str, float | None]] = {
    "K1": ("ms", "ipopt", None),
    "L5": ("collocation", "fatrop", 2.5),
}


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
    from emsmpc.errors import ConfigError
    from emsmpc.io.solution_files import write_solution
    from emsmpc.io.solution_plots import plot_solution
    from emsmpc.ocp.offline import OfflineOptimizer, horizon_for
    from emsmpc.ocp.solvers import SqpOptions, solver_options
    from emsmpc.ocp.transcription import TranscriptionOptions

    problem = _build_problem(args.problem, args.subject, args.exercise)
    name = problem.name
    scheme, solver_name, duration = OPTIMIZE_DEFAULTS.get(name, ("ms", "ipopt", None))
    scheme = args.transcription or scheme
    solver_name = args.solver or solver_name
    period = float(getattr(problem.reference, "period", 5.0))
    notes = []
    if args.duration is not None:
        duration = args.duration
    elif duration is not None and duration < period:
        notes.append(
            f"note: {name} optimises the first {duration:g} s by default; the full "
            f"{period:g} s exercise works but takes minutes (--duration {period:g})"
        )
    N = horizon_for(problem, duration)  # ConfigError for a bad --duration
    horizon = N * problem.dt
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
    optimizer = OfflineOptimizer(problem, duration, transcription, solver)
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
    from emsmpc.errors import ConfigError
    from emsmpc.io.reachability_report import (
        plot_reachability,
        reachability_text,
        write_reachability_json,
    )
    from emsmpc.ocp.reachability import check_reachability

    problem = _build_problem(args.problem, args.subject, args.exercise)
    report = check_reachability(problem)
    out = Path(args.out)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="emsmpc", description="Optimal control and MPC of FES for the lower limb."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser(
        "model",
        help="print the leg model (segments, DH table, frame poses, mass matrix); write its URDF",
    )
    m.add_argument(
        "--subject", metavar="FILE", help="subject TOML file (default: 75 kg, 1.75 m male)"
    )
    m.add_argument("--posture", default="seated", choices=[p.value for p in Posture])
    m.add_argument(
        "--q-deg", type=float, nargs="+", metavar="DEG",
        help="joint angles in deg (hip rotation, abduction, flexion, knee, ankle); "
        "default: the posture's pose",
    )
    m.add_argument("--urdf", metavar="PATH", help="write the model as URDF to PATH")
    m.set_defaults(func=_model)

    c = sub.add_parser(
        "check",
        help="static reachability check: can the stimulated muscles hold the exercise at all "
        "(exit code 0 reachable, 1 not)",
    )
    c.add_argument("--problem", required=True, metavar="K1|L5", help="the reference problem")
    c.add_argument(
        "--subject", metavar="FILE", help="subject TOML file (default: 75 kg, 1.75 m male)"
    )
    c.add_argument(
        "--exercise", metavar="FILE",
        help="exercise reference file (.csv in our conventions, or OpenSim .mot/.sto) for "
        "the problem's free joints, instead of the problem's built-in exercise",
    )
    c.add_argument(
        "--out", metavar="DIR", default="emsmpc-out/check",
        help="directory for reachability.json and reachability.png (default: %(default)s)",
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
        "L5 collocation with fatrop over 2.5 s (its full 11.5 s period works but takes "
        "minutes: --duration 11.5). Exit code 0 if the solver succeeded, 1 if it did not "
        "(files still written), 2 on bad input.",
    )
    o.add_argument("--problem", required=True, metavar="K1|L5", help="the reference problem")
    o.add_argument(
        "--exercise", metavar="FILE",
        help="exercise reference file (.csv in our conventions, or OpenSim .mot/.sto) for "
        "the problem's free joints, instead of the problem's built-in exercise",
    )
    o.add_argument(
        "--subject", metavar="FILE", help="subject TOML file (default: 75 kg, 1.75 m male)"
    )
    o.add_argument(
        "--transcription", choices=["ms", "collocation"],
        help="ms: multiple shooting with RK4 substeps; collocation: Radau, degree 3. "
        "Default: ms for K1, collocation for L5 (L5 is stiff, ~3700 1/s from the seat and "
        "the light foot: ms needs 30 RK4 substeps per 20 ms interval there)",
    )
    o.add_argument(
        "--solver", choices=["ipopt", "fatrop", "sqp"],
        help="NLP solver. Default: ipopt for K1, fatrop for L5 (fatrop exploits the "
        "stage structure; measured about 7x faster than Ipopt on L5)",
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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except EmsmpcError as exc:
        print(f"emsmpc {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
