"""Nonlinear MPC: the horizon NLP built once, solved to convergence every sample.

The NLP is the problem's transcription over N stages (parametric in the current state
estimate, the reference window, the previous stimulation and the model parameters,
which carry the estimated disturbance torque). Each step starts from the previous
solution shifted by one stage, primal and dual.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from emsmpc.controllers.receding import (
    Drive,
    Plan,
    RecedingHorizonController,
    planning_problem,
)
from emsmpc.errors import parse_choice
from emsmpc.ocp.problems import Problem
from emsmpc.ocp.qp.sqp import GaussNewtonOptions, GaussNewtonSqp
from emsmpc.ocp.solvers import IpoptOptions, NlpSolver, SolverOptions, solver_options
from emsmpc.ocp.transcription import (
    Transcription,
    TranscriptionOptions,
    controller_transcription,
    transcribe,
)

#: The default SQP's time budget as a fraction of the controller's deadline: the rest of
#: the sample is for the shift, the output map, the safety layer and timing jitter.
BUDGET_FRACTION = 0.75


def default_solver(tr: Transcription, deadline_s: float | None = None) -> GaussNewtonOptions:
    """The NMPC's NLP solver when none is given, by measurement (benchmarks/mpc_step.py,
    closed loop, one run): Gauss-Newton SQP on the RTI QP, converged to an estimated
    1e-4 from the optimum, for both schemes: K1 3.7 ms per step (median) against
    fatrop's 25.1 and Ipopt's 31.7; L5 28.9 ms against Ipopt's 469 (fatrop took 17 s
    for a step on L5's collocation, and one of its two steps failed); with
    the compiled C step as its QP (``use_c_step``) K1 0.95 ms and L5 7.0 ms.
    ``solver_for("fatrop")`` and ``solver_for("ipopt")`` give the interior-point
    solvers, which need no warm start.

    With ``deadline_s`` (s) the SQP stops within :data:`BUDGET_FRACTION` of it and plans
    on its last iterate (:mod:`emsmpc.ocp.qp.sqp`): a timely plan instead of a late
    converged one, which the controller would discard for its fallback."""
    if deadline_s is None:
        return GaussNewtonOptions()
    return GaussNewtonOptions(time_budget_s=BUDGET_FRACTION * deadline_s)


def solver_for(name: str) -> SolverOptions | GaussNewtonOptions:
    """The NMPC's solver options by name: "gn" (:class:`GaussNewtonOptions`), or
    "ipopt", "fatrop", "sqp" (CasADi's, expanded to SX)."""
    if name == "gn":
        return GaussNewtonOptions()
    return solver_options(name, expand=True)


class NmpcController(RecedingHorizonController):
    """Converged NMPC with Ipopt, fatrop or sqpmethod (see :mod:`emsmpc.ocp.solvers`),
    or Gauss-Newton SQP on the real-time iteration's QP (:mod:`emsmpc.ocp.qp.sqp`).

    Args:
        problem: the reference problem; its settings give N, dt and the weights.
        solver: :class:`~emsmpc.ocp.qp.sqp.GaussNewtonOptions` (the default,
            :func:`default_solver`, with a time budget of 3/4 of the deadline) or the
            options of an NLP solver (Ipopt, fatrop, sqpmethod: :func:`solver_for`).
        transcription: default :func:`controller_transcription` (scheme by measured stiffness).
        drive: what the NLP plans (:class:`~emsmpc.controllers.receding.Drive`).
        **kwargs: estimator, sensor_std, safety, deadline_s, offset_free (see the base
            class).
    """

    name = "nmpc"

    def __init__(
        self,
        problem: Problem,
        solver: SolverOptions | GaussNewtonOptions | None = None,
        transcription: TranscriptionOptions | None = None,
        drive: Drive | str = Drive.RECRUITMENT,
        **kwargs: Any,
    ) -> None:
        drive = parse_choice(Drive, drive, "drive")
        self._check_base_options(kwargs)
        plan_problem = planning_problem(problem, drive, kwargs.get("recruitment") or "piecewise")
        self.transcription = transcribe(
            plan_problem, problem.N, transcription or controller_transcription(plan_problem)
        )
        self.solver: NlpSolver | GaussNewtonSqp
        self._init_solver: NlpSolver | None = None
        deadline = kwargs.get("deadline_s") or problem.dt  # the base class's default
        solver = solver or default_solver(self.transcription, deadline)
        if isinstance(solver, GaussNewtonOptions):
            self.solver = GaussNewtonSqp(self.transcription, solver)
            # Full Gauss-Newton steps need a warm start: the first one is Ipopt's
            # converged plan at the start state, before the loop (as RTI's).
            self._init_solver = NlpSolver(self.transcription, IpoptOptions(expand=True,
                                                                           tol=1e-8))
        else:
            self.solver = NlpSolver(self.transcription, solver)
        self.name = f"nmpc-{self.solver.name}"
        super().__init__(problem, drive=drive, **kwargs)

    @property
    def info(self) -> dict[str, Any]:
        """The base class's, plus the NLP solver."""
        return {**super().info, "solver": self.solver.name}

    def _reset_solver(self) -> None:
        self._w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_w: np.ndarray | None = None

    def _skip_sample(self) -> None:
        """A sample without a plan: the warm start (primal and dual) moves on one stage."""
        if self._w is not None:
            self._w, self._lam_g, self._lam_w = self.transcription.shift(
                self._w, self._lam_g, self._lam_w)

    def _initialise(self, x0: np.ndarray) -> None:
        """The Gauss-Newton SQP's first warm start: Ipopt's plan at the start state."""
        if self._init_solver is None:
            return
        res, _ = self._converged_start(self._init_solver, x0)
        if res.success:
            self._w, self._lam_g, self._lam_w = res.w, res.lam_g, res.lam_w

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        tr = self.transcription
        q_ref, qd_ref = self.reference_window(t)
        P = tr.parameters(x_hat, q_ref, qd_ref, u_prev, p_hat)
        if self._w is None:
            res = self.solver.solve(P, tr.reference_guess(x_hat, q_ref, qd_ref, u_prev))
        else:
            w0, lam_g, lam_w = tr.shift(self._w, self._lam_g, self._lam_w)
            w0[tr.x_idx[:, 0]] = x_hat  # the new initial state
            w0 = np.clip(w0, tr.lbw, tr.ubw)
            res = self.solver.solve(P, w0, lam_g, lam_w)
        if res.success:
            self._w, self._lam_g, self._lam_w = res.w, res.lam_g, res.lam_w
        else:
            self._reset_solver()
        _, u = tr.unpack(res.w)
        return Plan(u=u, success=res.success, message=res.status, iterations=res.iterations)
