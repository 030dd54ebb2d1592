"""Gauss-Newton SQP on the real-time iteration's QP machinery: converged NMPC that keeps up.

The horizon NLP's cost is a sum of squares, so its Gauss-Newton Hessian is exact for the
cost and leaves out only the constraints' curvature. One SQP iteration is therefore one
RTI step at the current iterate (:class:`~emsmpc.ocp.qp.RtiQp`: the compiled stage
linearisation, the collocation states eliminated, the QP condensed onto the controls and
solved by DAQP by default), and iterating it from the previous sample's shifted solution
converges to the NLP's optimum: at a zero step the QP's optimality conditions are the
NLP's. Unlike RTI's QP, the range of motion on q is kept as QP rows, as the NLP keeps it.

Stopping: when the full step's largest entry is at most ``tol_step`` (rad, rad/s, and
activation or recruitment units); the equality constraints' residual after it is then
of the order of the linearisation error, tol_step squared times the dynamics' curvature.
Full steps, no line search: from a warm start the iterates stay near the optimum
(measured on K1 and L5 in closed loop); a QP that fails, or no convergence within
``max_iter``, is a failed solve that says so, and the controller falls back.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from emsmpc.checks import integer, positive
from emsmpc.ocp.qp.backends import DEFAULT_QP
from emsmpc.ocp.qp.rti_qp import RtiQp
from emsmpc.ocp.solvers import NlpResult
from emsmpc.ocp.transcription import Transcription


@dataclass(frozen=True)
class GaussNewtonOptions:
    """Gauss-Newton SQP on the RTI QP (module docstring).

    Attributes:
        qp: the QP backend (:class:`~emsmpc.ocp.qp.RtiQp`'s names; DAQP by default).
        max_iter: QP iterations at most per solve.
        tol_step: converged when max |dw| of a full step is at most this.
    """

    qp: str = DEFAULT_QP
    max_iter: int = 20
    tol_step: float = 1e-6

    name = "gn"

    def __post_init__(self) -> None:
        integer(self.max_iter, "max_iter", low=1)
        positive(self.tol_step, "tol_step")


class GaussNewtonSqp:
    """The SQP of :class:`GaussNewtonOptions` for a transcription, built once; the same
    ``solve(P, w0, lam_g, lam_w) -> NlpResult`` as :class:`~emsmpc.ocp.solvers.NlpSolver`
    (the multipliers are neither used nor returned: zeros)."""

    def __init__(self, tr: Transcription, options: GaussNewtonOptions | None = None) -> None:
        t0 = time.perf_counter()
        self.transcription = tr
        self.options = options or GaussNewtonOptions()
        self.qp = RtiQp(tr, self.options.qp, rom_bounds=True)
        self.build_time_s = time.perf_counter() - t0

    @property
    def name(self) -> str:
        return self.options.name

    def solve(self, P: np.ndarray, w0: np.ndarray, lam_g: np.ndarray | None = None,
              lam_w: np.ndarray | None = None) -> NlpResult:
        """Iterate full Gauss-Newton steps from w0 (n_w,) for the parameters P until the
        step is below ``tol_step``; the result's ``iterations`` counts the QPs."""
        t0 = time.perf_counter()
        tr, opt = self.transcription, self.options
        w = np.clip(np.asarray(w0, float), tr.lbw, tr.ubw)
        x0 = P[tr.p_layout["x0"]]
        status, success, it = f"no convergence in {opt.max_iter} iterations", False, 0
        for it in range(1, opt.max_iter + 1):
            step = self.qp.feedback(self.qp.prepare(w, P, presolve=False), x0)
            if not step.success:
                status = f"QP failed at iteration {it}: {step.status}"
                if not step.finite:
                    self.qp.reset()
                break
            w = w + step.dw
            if np.max(np.abs(step.dw)) <= opt.tol_step:
                status, success = "converged", True
                break
        w[tr.x_idx[:, 0]] = x0  # exact: the initial-state rows are linear
        return NlpResult(w=w, lam_g=np.zeros(tr.lbg.size), lam_w=np.zeros(tr.n_w),
                         objective=float("nan"), status=status, success=success,
                         iterations=it, solve_time_s=time.perf_counter() - t0)


__all__ = ["GaussNewtonOptions", "GaussNewtonSqp"]
