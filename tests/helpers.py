"""Plain helpers shared by the tests (fixtures live in conftest.py)."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from emsmpc.models import LowerLimb

#: The repository's root folder.
ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def cores_to_ourselves(tmp_path_factory) -> Iterator[None]:
    """Hold the suite's one inter-process lock while the block runs.

    Tests on the wall clock (the real-time runner), tests that start worker processes
    of their own (a Dask cluster: three more processes importing emsmpc on two cores)
    and tests that compile an L5 C step take it, so they never overlap. The first CI
    run of the Dask tests made the real-time session miss five deadlines in a row, and
    the runner stopped as designed; a later one did the same once while the L5 C-step
    tests compiled (not proven to be the cause; they take the lock since).
    The lock file sits in the session's temporary root, which pytest-xdist's workers
    share; the other tests do not take it and run on beside.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock (the suite runs in one process there)
        yield
        return
    lock = tmp_path_factory.getbasetemp().parent / "emsmpc-cores.lock"
    with open(lock, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def random_states(leg: LowerLimb, count: int, seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    """(q, qd, qdd) triples: q uniform in the RoM, qd ~ N(0, 2 rad/s), qdd ~ N(0, 10 rad/s^2)."""
    rng = np.random.default_rng(seed)
    return [
        (
            rng.uniform(leg.q_min, leg.q_max),
            rng.normal(0.0, 2.0, leg.n),
            rng.normal(0.0, 10.0, leg.n),
        )
        for _ in range(count)
    ]


def as_array(value: object) -> np.ndarray:
    """A CasADi DM (or anything array-like) as a float ndarray, keeping 2-D shapes."""
    arr = np.array(value, dtype=float)
    return arr.ravel() if arr.ndim == 2 and 1 in arr.shape else arr


def run_quick(script: str, out: Path) -> dict:
    """Run ``benchmarks/<script>.py --quick --out out``; its JSON result."""
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / f"{script}.py"), "--quick", "--out",
         str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert res.returncode == 0, res.stderr
    return json.loads((out / f"{script}_quick.json").read_text())


#: Whether the optional matplotlib is installed (the plot files are written only then).
HAVE_MPL = importlib.util.find_spec("matplotlib") is not None
#: The first bytes of every PNG file.
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_cli(argv: list[str]) -> int:
    """``emsmpc.cli.main``'s exit code, whether it returns it or argparse exits."""
    from emsmpc.cli import main

    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def strict_json(path: Path) -> dict:
    """A JSON file, refusing NaN and Infinity (the files must be strict JSON)."""

    def no_constant(name: str) -> None:
        raise AssertionError(f"{path.name} holds {name}: not strict JSON")

    return json.loads(path.read_text(), parse_constant=no_constant)


def planning_transcription(pb):
    """The planning transcription a receding-horizon controller builds for ``pb``."""
    from emsmpc.controllers.receding import planning_problem
    from emsmpc.ocp.transcription import controller_transcription, transcribe

    plan = planning_problem(pb)
    return transcribe(plan, pb.N, controller_transcription(plan))


def linearisation_point(tr, pb, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(w, P): a linearisation point off the reference, and the parameters of a later
    sample (start state, reference window from 0.3 s, previous recruitment 0.1)."""
    rng = np.random.default_rng(seed)
    t = 0.3 + pb.dt * np.arange(pb.N + 1)
    q_ref, qd_ref, _ = pb.reference(t)
    w0 = tr.reference_guess(pb.x0, q_ref, qd_ref, np.full(pb.model.nu, 0.2))
    w = np.clip(w0 + 0.05 * rng.normal(size=tr.n_w), tr.lbw, tr.ubw)
    P = tr.parameters(pb.x0 + 0.01, q_ref, qd_ref, np.full(pb.model.nu, 0.1),
                      pb.model.p_nominal)
    return w, P
