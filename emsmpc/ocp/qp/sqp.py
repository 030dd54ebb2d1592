"""Gauss-Newton SQP on the real-time iteration's QP machinery: converged NMPC that keeps up.

The horizon NLP's cost is a sum of squares, so its Gauss-Newton Hessian is exact for the
cost and leaves out only the constraints' curvature. One SQP iteration is therefore one
RTI step at the current iterate (:class:`~emsmpc.ocp.qp.RtiQp`: the compiled stage
linearisation, the collocation states eliminated, the QP condensed onto the controls and
solved by DAQP by default), and iterating it from the previous sample's shifted solution
converges to the NLP's optimum: at a zero step the QP's optimality conditions are the
NLP's. Unlike RTI's QP, the range of motion on q is kept as QP rows, as the NLP keeps it.

Stopping: near the optimum the full Gauss-Newton steps contract linearly (the Hessian
leaves out the constraints' curvature), with a rate r below 1: on L5 in closed loop
0.06-0.3 per iteration (10 and 90 % quantiles), 0.5 at worst. After a step of size s
(max |dw|: rad, rad/s, and activation or recruitment units) the iterate is then about
r s / (1 - r) from the optimum. The solve estimates r as the larger of the last two
ratios of consecutive step sizes and stops when that distance is at most ``tol``.
After the first two steps it stops only when the step itself is: one ratio, the first,
understates r, since the first step carries the new initial state's linear response
(on K1 it stopped 2.8e-4 from the optimum with a tolerance of 1e-4). The last two
ratios, not all of them: a step that grows, as when the active set changes, would
otherwise block the estimate for the rest of the solve (measured on L5: a ratio of 1.5
at the fourth step, then steps down to 1e-14 and no convergence in 20 iterations).
The default, 1e-4, keeps the planned stimulation within 2e-4 of full scale of the
solution converged to 1e-6 (L5, closed loop), far below the stimulator's 1 mA step
(1/130); it took 3.9 QPs per sample on L5 where stopping at a step of 1e-6 took 8.9
(the C step's QP, closed loop, one run each).
Full steps, no line search: from a warm start the iterates stay near the optimum
(measured on K1 and L5 in closed loop); a QP that fails, or no convergence within
``max_iter``, is a failed solve that says so, and the controller falls back.

Real time: with ``time_budget_s`` the solve also stops before a QP that would not end
within the budget (by the longest QP so far), and returns its iterate as a solution
that says how far from the optimum it is estimated to be. Its first QP is what the
real-time iteration plans (one QP from the shifted solution) and each further one a
Gauss-Newton step on from it, so a budget turns a late converged plan, which the
controller would have to discard, into a timely less converged one.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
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
        tol: converged when the estimated distance to the optimum (max norm over w,
            module docstring) is at most this.
        time_budget_s: wall time per solve, s, within which the QPs start and end (at
            least one QP always runs); None: no limit.
    """

    qp: str = DEFAULT_QP
    max_iter: int = 20
    tol: float = 1e-4
    time_budget_s: float | None = None

    name = "gn"

    def __post_init__(self) -> None:
        integer(self.max_iter, "max_iter", low=1)
        positive(self.tol, "tol")
        if self.time_budget_s is not None:
            positive(self.time_budget_s, "time_budget_s", "s")


def remaining_distance(steps: Sequence[float]) -> float:
    """The estimated distance to the optimum after the steps so far (their max norms, in
    order; the module docstring): s r / (1 - r) for the last step s and the larger of
    the last two ratios of consecutive steps r; inf when that ratio is 1 or more (a step
    that grew, as when the active set changes, recovers two steps later). After one or
    two steps, the last step itself: there is no ratio yet, or only the first, which
    understates r (the first step carries the new initial state's linear response)."""
    if len(steps) <= 2:
        return float(steps[-1])
    rate = max(steps[-1] / steps[-2], steps[-2] / steps[-3])
    return np.inf if rate >= 1.0 else float(steps[-1] * rate / (1.0 - rate))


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
        estimated distance to the optimum is at most ``tol``, or the time budget would
        be exceeded (module docstring); the result's ``iterations`` counts the QPs."""
        t0 = time.perf_counter()
        tr, opt = self.transcription, self.options
        w = np.clip(np.asarray(w0, float), tr.lbw, tr.ubw)
        x0 = P[tr.p_layout["x0"]]
        status, success, it = f"no convergence in {opt.max_iter} iterations", False, 0
        sizes: list[float] = []  # max |dw| of every step so far; none is 0 but the last
        budget = np.inf if opt.time_budget_s is None else opt.time_budget_s
        longest = 0.0  # the longest QP so far, s: the next one's expected cost
        for it in range(1, opt.max_iter + 1):
            t_qp = time.perf_counter()
            if it > 1 and t_qp - t0 + longest > budget:
                it -= 1
                status, success = (f"time budget: {it} QPs, an estimated "
                                   f"{remaining_distance(sizes):.1e} from the optimum"), True
                break
            step = self.qp.feedback(self.qp.prepare(w, P, presolve=False), x0)
            longest = max(longest, time.perf_counter() - t_qp)
            if not step.success:
                status = f"QP failed at iteration {it}: {step.status}"
                if not step.finite:
                    self.qp.reset()
                break
            w = w + step.dw
            sizes.append(float(np.max(np.abs(step.dw))))
            if remaining_distance(sizes) <= opt.tol:
                status, success = "converged", True
                break
        w[tr.x_idx[:, 0]] = x0  # exact: the initial-state rows are linear
        return NlpResult(w=w, lam_g=np.zeros(tr.lbg.size), lam_w=np.zeros(tr.n_w),
                         objective=float("nan"), status=status, success=success,
                         iterations=it, solve_time_s=time.perf_counter() - t0)


__all__ = ["GaussNewtonOptions", "GaussNewtonSqp", "remaining_distance"]
