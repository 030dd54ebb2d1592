"""The ``emsmpc`` command line.

    emsmpc model [--subject FILE] [--posture seated|supine|standing]
                 [--q-deg Q1 Q2 Q3 Q4 Q5] [--urdf PATH]
    emsmpc check --problem K1|L5 [--subject FILE] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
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
    from emsmpc.ocp.problems import PROBLEMS
    from emsmpc.ocp.reachability import check_reachability

    name = args.problem.strip().upper()
    if name not in PROBLEMS:
        raise ConfigError(f"--problem must be one of {sorted(PROBLEMS)}, got {args.problem!r}")
    subject = Subject.from_toml(args.subject) if args.subject else None
    factory_kwargs: dict[str, object] = {}
    # Hook for `--exercise FILE`: once file references exist, load the file here into a
    # Reference for the problem's free joints and pass it as factory_kwargs["reference"]
    # (k1() and l5() both accept reference=...).
    problem = PROBLEMS[name](subject, **factory_kwargs)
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
    # `--exercise FILE` goes here once file references exist (see _check).
    c.add_argument(
        "--out", metavar="DIR", default="emsmpc-out/check",
        help="directory for reachability.json and reachability.png (default: %(default)s)",
    )
    c.set_defaults(func=_check)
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
