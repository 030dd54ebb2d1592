"""Real-time iteration: one Gauss-Newton QP step per sample.

The horizon NLP is the same transcription as NMPC's, planned in the recruited fraction r
(:func:`~emsmpc.controllers.receding.planning_problem`). The QP of each step (linearise
at the shifted previous solution, condense the collocation states, solve with OSQP,
HPIPM or a qpsolvers backend) is :class:`~emsmpc.ocp.qp.RtiQp`'s; this controller only
orchestrates it: it keeps the linearisation point, shifts it by one stage every sample,
initialises it once with a converged NLP solve, and restarts it from the estimate when a
linearisation is not finite. Estimation, fallbacks and the safety layer are the base
class's.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from emsmpc.controllers.comfort import coactivation_gradient, reciprocal_bounds
from emsmpc.controllers.receding import (
    Drive,
    Plan,
    RecedingHorizonController,
    planning_problem,
)
from emsmpc.errors import parse_choice
from emsmpc.ocp.problems import Problem
from emsmpc.ocp.qp import Linearisation, PreparedQp, RtiQp
from emsmpc.ocp.qp.backends import DEFAULT_QP, check_qp_name
from emsmpc.ocp.solvers import IpoptOptions, NlpSolver
from emsmpc.ocp.transcription import (
    TranscriptionOptions,
    controller_transcription,
    transcribe,
)


class RtiController(RecedingHorizonController):
    """RTI with DAQP (default), OSQP, HPIPM or any qpsolvers backend.

    Args:
        problem: the reference problem.
        qp: "daqp" (the QP condensed onto the controls, factored in the preparation
            phase), "osqp" (set up once, updated each sample), "hpipm" (multiple
            shooting) or a qpsolvers solver name
            (:func:`~emsmpc.ocp.qp.backends.qp_backend_names`).
        transcription: default :func:`controller_transcription` (scheme by measured stiffness).
        osqp_settings: extra OSQP settings (eps_abs, max_iter, ...) for qp="osqp".
        drive: what the QP plans (:class:`~emsmpc.controllers.receding.Drive`).
        condense: eliminate collocation states before the QP; False keeps the full QP,
            linearised over the whole horizon.
        linearisation: how the dynamics are linearised each sample
            (:class:`~emsmpc.ocp.qp.Linearisation`: "compiled" by default).
        **kwargs: estimator, sensor_std, safety, deadline_s, offset_free (see the base
            class).

    Attributes:
        qp_problem: the :class:`~emsmpc.ocp.qp.RtiQp` of each step.
        transcription: the horizon NLP.
    """

    name = "rti"
    supports_reciprocal = True

    def __init__(
        self,
        problem: Problem,
        qp: str = DEFAULT_QP,
        transcription: TranscriptionOptions | None = None,
        osqp_settings: dict | None = None,
        drive: Drive | str = Drive.RECRUITMENT,
        condense: bool = True,
        linearisation: Linearisation | str = Linearisation.COMPILED,
        **kwargs: Any,
    ) -> None:
        # Closed option sets first: a typo costs no build.
        self.qp = check_qp_name(qp)
        linearisation = parse_choice(Linearisation, linearisation, "linearisation")
        drive = parse_choice(Drive, drive, "drive")
        self._check_base_options(kwargs)
        plan_problem = planning_problem(problem, drive, kwargs.get("recruitment") or "piecewise")
        tr = transcribe(plan_problem, problem.N,
                        transcription or controller_transcription(plan_problem))
        self.transcription = tr
        self.name = f"rti-{qp}"
        self.qp_problem = RtiQp(tr, qp, condense=condense, linearisation=linearisation,
                                osqp_settings=osqp_settings)
        self.condensed = condense
        self.linearisation = self.qp_problem.linearisation
        # A converged NLP solve initialises the linearisation trajectory at reset.
        self._init_solver = NlpSolver(tr, IpoptOptions(expand=True, tol=1e-6))
        super().__init__(problem, drive=drive, **kwargs)

    @property
    def info(self) -> dict[str, Any]:
        """The base class's, plus how the linearisation runs (generated C, cached, or
        CasADi's VM and why) and the QP backend."""
        qp = self.qp_problem
        return {**super().info, "qp": self.qp, "linearisation": qp.linearisation.value,
                "linearisation_status": qp.linearisation_status,
                "compile_fell_back": qp.compile_fell_back,
                "compile_time_s": qp.compile_time_s, "qp_variables": qp.n_v}

    @property
    def trajectory(self) -> np.ndarray | None:
        """(n_w,) a copy of the decision vector the next preparation shifts (the last
        solution; after :meth:`reset`, the converged initial plan), or None before it."""
        return None if self._w is None else self._w.copy()

    def _reset_solver(self) -> None:
        self._w: np.ndarray | None = None
        self._prepared: tuple[float, PreparedQp] | None = None
        self.qp_problem.reset()

    def _skip_sample(self) -> None:
        """A sample without a plan: the linearisation trajectory moves on one stage (a
        preparation made for this sample is void)."""
        self._prepared = None
        if self._w is not None:
            tr = self.transcription
            self._w = np.clip(tr.shift(self._w)[0], tr.lbw, tr.ubw)

    def _linearisation_point(self, t: float, x0: np.ndarray, u_prev: np.ndarray,
                             p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(w, P) of the QP for the horizon starting at t (s): the previous solution
        shifted by one stage (or a guess on the reference), and its parameters."""
        tr = self.transcription
        q_ref, qd_ref = self.reference_window(t)
        if self._w is None:
            w = tr.reference_guess(x0, q_ref, qd_ref, u_prev)
        else:
            w = np.clip(tr.shift(self._w)[0], tr.lbw, tr.ubw)
        return w, tr.parameters(x0, q_ref, qd_ref, u_prev, p)

    def prepare(self, t: float) -> float:
        """RTI's preparation phase for the sample at t (s), after the last command went
        out: linearise and condense along the shifted solution, with the disturbance
        estimate of the last sample (the new one arrives with the measurement; only the
        initial state is replaced in the feedback phase). Returns its wall time, s."""
        if self._w is None:
            self._prepared = None
            return 0.0
        t0 = time.perf_counter()
        tr = self.transcription
        p = self.estimator.p if self.offset_free else self.problem.model.p_nominal
        t_plan = t + self.delay_estimate_s
        x_placeholder = tr.unpack(np.clip(tr.shift(self._w)[0], tr.lbw, tr.ubw))[0][0]
        w, P = self._linearisation_point(t_plan, x_placeholder,
                                         self.to_drive(self.u_last), p)
        self._prepared = (t_plan, self.qp_problem.prepare(w, P))
        return time.perf_counter() - t0

    def _initialise(self, x0: np.ndarray) -> None:
        """Solve the horizon NLP to convergence at the start state before the loop begins
        (Ipopt, no deadline), so the first real-time step linearises along a good
        trajectory. From a cold guess at u = 0 the linearised recruitment has almost no
        slope below threshold and OSQP hit its iteration limit on the first QP."""
        res, P = self._converged_start(self._init_solver, x0)
        if res.success:
            # One untimed QP at the optimum sets OSQP up and warms its iterates (a cold
            # OSQP needed > 1000 iterations on this QP, a warm one ~50).
            self.qp_problem.step(res.w, P)
            self._w = res.w

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        tr = self.transcription
        prepared, self._prepared = self._prepared, None
        prep = 0.0
        if prepared is not None and abs(prepared[0] - t) <= 1e-9 * max(1.0, abs(t)):
            # The preparation ran after the last command: only the feedback phase here.
            qp_in = prepared[1]
            early = True
        else:
            t0 = time.perf_counter()
            w, P = self._linearisation_point(t, x_hat, u_prev, p_hat)
            prep = time.perf_counter() - t0
            qp_in = self.qp_problem.prepare(w, P)
            early = False
        w = qp_in.w
        u_upper = None
        if self.reciprocal:
            # One side of each antagonist pair per stage: the one the shifted previous
            # plan (this QP's linearisation point) used more (comfort module).
            off = reciprocal_bounds(tr.unpack(w)[1].T, self._pairs)
            u_upper = np.where(off, 0.0, np.inf)
        x_grad = None
        if self.coactivation > 0:
            # The co-activation cost's gradient at the linearisation point, on the
            # activation states of every node (comfort module).
            X = tr.unpack(w)[0]
            x_grad = np.zeros((X.shape[1], X.shape[0]))
            x_grad[self._a_slice] = coactivation_gradient(X[:, self._a_slice].T,
                                                          self._pairs, self.coactivation)
        step = self.qp_problem.feedback(qp_in, x_hat, p_hat, u_upper, x_grad)
        if not step.finite:
            # Start the next linearisation afresh from the estimate.
            self._w = None
        else:
            # On failure keep linearising along the shifted trajectory and keep the QP's
            # warm start: restarting from a cold guess makes the next QPs fail too
            # (measured).
            self._w = w + step.dw if step.success else w
        _, u = tr.unpack(w + step.dw)
        return Plan(u=u, success=step.success, message=step.status,
                    iterations=step.iterations, prep_time_s=prep + step.prep_time_s,
                    feedback_time_s=step.feedback_time_s, prepared_early=early,
                    finite=step.finite)
