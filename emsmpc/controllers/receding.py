"""What every receding-horizon controller shares: estimation, fallbacks, safety.

:class:`RecedingHorizonController` owns the per-sample logic around an optimiser:

1. check the measurement (NaN, implausible, stale) -> if invalid: predict the estimate
   without correction and ramp the stimulation down;
2. update the estimate (EKF over activations and a disturbance torque) with the
   stimulation applied in the last sample;
3. ask the subclass for a plan over the horizon (:meth:`_plan`), timing it;
4. if the solve failed or took longer than the deadline: use the previous plan shifted
   by one sample while it lasts, else ramp down;
5. stop groups that push a joint further beyond its range of motion;
6. pass everything through the one safety limiter and return a :class:`Command`.

It never raises out of :meth:`step`: an exception inside the optimiser is a failed solve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from emsmpc.controllers.base import Command, FallbackReason, Measurement, Status
from emsmpc.controllers.estimation import DisturbanceEKF
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.ocp.problems import Problem


@dataclass(frozen=True)
class Plan:
    """A solve's outcome: u (N, nu) over the horizon, success, message, iterations."""

    u: np.ndarray
    success: bool
    message: str
    iterations: int = 0
    prep_time_s: float = 0.0
    feedback_time_s: float = 0.0


class RecedingHorizonController:
    """Base class; subclasses implement :meth:`_plan` (and :meth:`_reset_solver`).

    Args:
        problem: the reference problem (model, reference, settings, bounds).
        estimator: state/disturbance estimator; default a :class:`DisturbanceEKF` with
            the problem's nominal sensor noise.
        safety: the limiter; default :class:`SafetyLimits` on the problem's device.
        deadline_s: solve-time budget per step (default one sample, problem.dt).
        offset_free: feed the estimated disturbance torque to the prediction model.
    """

    name = "receding"

    def __init__(
        self,
        problem: Problem,
        *,
        estimator: DisturbanceEKF | None = None,
        safety: SafetyLayer | None = None,
        deadline_s: float | None = None,
        offset_free: bool = True,
    ) -> None:
        self.problem = problem
        m = problem.model
        self.estimator = estimator or DisturbanceEKF.from_problem(problem)
        self.safety = safety or SafetyLayer(
            SafetyLimits(), m.stimulated, m.device, problem.q_min, problem.q_max,
            m.free_joints,
        )
        self.deadline_s = problem.dt if deadline_s is None else float(deadline_s)
        self.offset_free = offset_free
        self.N = problem.N
        self._x_lo, self._x_hi = problem.x_min, problem.x_max
        self.reset(problem.x0)

    # -- to implement --------------------------------------------------------------------

    def _reset_solver(self) -> None:
        """Forget warm starts."""

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        raise NotImplementedError

    # -- the loop ------------------------------------------------------------------------

    def reset(self, x0: np.ndarray) -> None:
        """Restart from x0 (model.nx,): estimator, warm starts, fallback plan, last u."""
        m = self.problem.model
        self.estimator.reset(np.asarray(x0, float))
        self.u_last = np.zeros(m.nu)
        self._fallback: np.ndarray | None = None  # remaining shifted plan (k, nu)
        self._reset_solver()
        try:
            self._initialise(np.clip(np.asarray(x0, float), self._x_lo, self._x_hi))
        except Exception:  # no initial plan: the first steps fall back and say so
            self._reset_solver()

    def _initialise(self, x0: np.ndarray) -> None:
        """Prepare the first plan before the loop starts (no deadline applies here)."""

    def reference_window(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref, qd_ref) (N+1, nq) from t on the controller grid."""
        q, qd, _ = self.problem.reference(t + self.problem.dt * np.arange(self.N + 1))
        return q, qd

    def step(self, t: float, measurement: Measurement) -> Command:
        """The command for time t (s); never raises (a failure is a Command's status)."""
        reason = self.safety.check_measurement(measurement, t)
        if reason is not None:
            self.estimator.predict_only(self.u_last)
            return self._finish(self.safety.ramp_down(self.u_last), Status.FALLBACK_RAMP,
                                reason, 0.0, f"measurement rejected: {reason.value}",
                                measurement)
        est = self.estimator.update(self.u_last, measurement)
        p_hat = est.p_hat if self.offset_free else self.problem.model.p_nominal
        # The horizon starts from an estimate inside the bounds (noise can put it just
        # outside, which would make the initial-state constraint infeasible).
        x_hat = np.clip(est.x_hat, self._x_lo, self._x_hi)
        t0 = time.perf_counter()
        try:
            plan = self._plan(t, x_hat, p_hat, self.u_last)
        except Exception as exc:  # the loop must survive any solver error
            plan = Plan(np.zeros((self.N, self.problem.model.nu)), False,
                        f"exception: {exc}".splitlines()[0])
        elapsed = time.perf_counter() - t0
        late = elapsed > self.deadline_s
        if plan.success and not late and np.all(np.isfinite(plan.u)):
            self._fallback = plan.u[1:].copy()
            return self._finish(plan.u[0], Status.OK, None, elapsed, plan.message,
                                measurement, plan)
        why = FallbackReason.DEADLINE_MISSED if plan.success and late else (
            FallbackReason.SOLVER_FAILED)
        if self._fallback is not None and len(self._fallback) > 0:
            u, self._fallback = self._fallback[0], self._fallback[1:]
            status = Status.FALLBACK_SHIFTED
        else:
            u, status = self.safety.ramp_down(self.u_last), Status.FALLBACK_RAMP
        return self._finish(u, status, why, elapsed, plan.message, measurement, plan)

    def _finish(self, u_request, status, reason, solve_time, message, measurement, plan=None):
        stopped = np.zeros(self.problem.model.nu, bool)
        if reason not in (FallbackReason.INVALID_MEASUREMENT, FallbackReason.STALE_MEASUREMENT):
            # A rejected measurement already ramps everything down; its q is not trusted.
            u_request, stopped = self.safety.rom_guard(np.asarray(measurement.q, float),
                                                       u_request)
            if np.any(stopped) and status is Status.OK:
                status, reason = Status.STOPPED, FallbackReason.ROM_EXCEEDED
        u, limited = self.safety.limit(u_request, self.u_last)
        self.u_last = u
        extra = {}
        if plan is not None:
            extra = {"iterations": plan.iterations, "prep_time_s": plan.prep_time_s,
                     "feedback_time_s": plan.feedback_time_s}
        return self.safety.command(u, status, reason, solve_time_s=solve_time,
                                   message=message, limited=limited | stopped, **extra)
