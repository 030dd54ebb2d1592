"""The ``emsmpc`` command line.

    emsmpc model [--subject FILE] [--posture seated|supine|standing]
                 [--q-deg Q1 Q2 Q3 Q4 Q5] [--urdf PATH]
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
