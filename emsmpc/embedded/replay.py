"""A Python RTI controller's per-sample inputs, recorded to replay into the C step.

The C step's API takes what the Python controller's QP is given every sample: the
reference window and the disturbance estimate of the preparation, the state and
disturbance estimates of the feedback. :class:`Recorder` records them from one
controller's closed loop (it wraps that controller's own QP object, nothing global);
:func:`harness_input` writes them in the C harness's input format and
:func:`run_harness` runs the harness on them.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from emsmpc.controllers.rti import RtiController

#: The preparation's phases the harness reports (emsmpc_rti.h), in order.
PHASES = ("stage data", "stage QP", "condensing", "least-distance form", "DAQP update",
          "solve at prediction")


class Recorder:
    """Records ``ctrl``'s inputs from now on (module docstring).

    Attributes:
        samples: per feedback, a dict of q_ref, qd_ref ((N+1, nq), rad, rad/s), p (np,)
            (the preparation's), x_hat (nx,) and p_hat (np,) (the feedback's).
        w_init: (n_w,) the controller's trajectory after its last reset (the C step's
            first linearisation point).
    """

    def __init__(self, ctrl: RtiController) -> None:
        self.ctrl = ctrl
        self.samples: list[dict[str, np.ndarray]] = []
        self.w_init: np.ndarray | None = ctrl.trajectory
        qp = ctrl.qp_problem
        tr = ctrl.transcription
        lay, nq, N = tr.p_layout, tr.problem.model.nq, ctrl.N
        prepare, feedback, reset = qp.prepare, qp.feedback, ctrl.reset
        pending: dict[str, np.ndarray] = {}

        def rec_prepare(w, P, **kw):
            pending.update(q_ref=P[lay["q_ref"]].reshape(N + 1, nq).copy(),
                           qd_ref=P[lay["qd_ref"]].reshape(N + 1, nq).copy(),
                           p=P[lay["p"]].copy())
            return prepare(w, P, **kw)

        def rec_feedback(prepared, x0, p=None, *args, **kw):
            if pending:
                self.samples.append({**pending, "x_hat": np.array(x0, float),
                                     "p_hat": np.array(p, float)})
                pending.clear()
            return feedback(prepared, x0, p, *args, **kw)

        def rec_reset(x0):
            reset(x0)
            self.w_init = ctrl.trajectory
            self.samples.clear()  # the reset's own start-up QP is not a sample

        qp.prepare, qp.feedback, ctrl.reset = rec_prepare, rec_feedback, rec_reset


def harness_input(rec: Recorder, path: Path, u_last: np.ndarray | None = None) -> int:
    """Write the recorded samples as the harness's input (emsmpc_harness.c); returns
    their number."""
    if rec.w_init is None:
        raise ValueError("nothing recorded: reset the controller after creating the Recorder")
    nu = rec.ctrl.problem.model.nu
    rows = [np.concatenate([s["q_ref"].ravel(), s["qd_ref"].ravel(), s["p"], s["x_hat"],
                            s["p_hat"]]) for s in rec.samples]
    u0 = np.zeros(nu) if u_last is None else np.asarray(u_last, float)
    data = np.concatenate([[len(rows)], rec.w_init, u0, *rows])
    data.astype(np.float64).tofile(path)
    return len(rows)


def run_harness(harness: Path, rec: Recorder, folder: Path) -> dict[str, np.ndarray]:
    """Run the C harness on ``rec``'s samples: u (S, nu), status (S,), iterations (S,),
    prep_s and feedback_s (S,) wall times, and phases_s (S, 6): the preparation's
    phases (emsmpc_rti.h)."""
    folder = Path(folder)
    n = harness_input(rec, folder / "harness_in.bin")
    run = subprocess.run([str(harness), str(folder / "harness_in.bin"),
                          str(folder / "harness_out.bin")], capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"the C harness failed: {run.stderr.strip()}")
    nu = rec.ctrl.problem.model.nu
    out = np.fromfile(folder / "harness_out.bin").reshape(n, nu + 4 + len(PHASES))
    return {"u": out[:, :nu], "status": out[:, nu].astype(int),
            "iterations": out[:, nu + 1].astype(int), "prep_s": out[:, nu + 2],
            "feedback_s": out[:, nu + 3], "phases_s": out[:, nu + 4:]}


__all__ = ["PHASES", "Recorder", "harness_input", "run_harness"]
