"""What every receding-horizon controller shares: estimation, fallbacks, safety.

:class:`RecedingHorizonController` owns the per-sample logic around an optimiser:

1. check the measurement (NaN, implausible, stale) -> if invalid: predict the estimate
   without correction (the estimator holds it once the gap outlasts its coast), advance
   the shifted plan and the warm start by one sample, and ramp the stimulation down;
2. update the estimate (EKF over activations and a disturbance torque) with the
   stimulation the plant felt over the last sample (with a delay tau, the commands sent
   tau earlier, two of them when tau is not a whole number of samples). The first valid
   measurement after a gap is a re-entry (:attr:`~emsmpc.controllers.base.Event.REENTRY`
   on the Command, and in its message); when the estimator had to hold its estimate
   (and re-initialised q, qd from the measurement), the plan and the warm start from
   before the gap are dropped, so nothing is linearised along a stale trajectory and a
   failed re-entry step ramps down;
3. with a delay, predict the state at t + tau through the commands still in flight
   (:class:`~emsmpc.ocp.delay.DelayPredictor`): the horizon starts there, on the
   reference from t + tau, and its first control is the command sent now;
4. ask the subclass for a plan over the horizon (:meth:`_plan`), timing it;
5. if the solve failed or took longer than the deadline: use the previous plan shifted
   by one sample while it lasts, else ramp down; a plan whose linearisation or QP data
   was not finite ramps down (``not_finite``). A late but successful plan is not
   thrown away: it takes over from the first sample whose deadline it met (shifted by
   the samples it was late), the old plan bridging the samples in between;
6. keep the stimulation bearable (:mod:`emsmpc.controllers.comfort`: hold a channel
   that is in use at its recruitment threshold instead of switching it off and on);
7. stop groups that push a joint further beyond its range of motion;
8. pass everything through the one safety limiter and return a :class:`Command`, with
   the time from the call to the command (``latency_s``).

A loop that calls :meth:`RecedingHorizonController.prepare` after sending a command lets
a controller do the work that needs no measurement then (RTI: linearise and condense),
so that only the feedback phase sits between measurement and command.

It never raises out of :meth:`step`: an exception inside the optimiser is a failed solve.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from emsmpc.checks import positive
from emsmpc.controllers.base import Command, Event, FallbackReason, Measurement, Status
from emsmpc.controllers.comfort import ComfortSettings, ThresholdHold
from emsmpc.controllers.delay_estimation import DelayEstimation, OnlineDelayEstimator
from emsmpc.controllers.estimation import DisturbanceEKF, EstimateResult
from emsmpc.controllers.safety import SafetyLayer
from emsmpc.errors import ConfigError, parse_choice
from emsmpc.models.leg import LegModel, Recruitment
from emsmpc.models.muscle import antagonist_pairs
from emsmpc.ocp.delay import DelayPredictor, applied_over_last_sample, delay_split, in_flight
from emsmpc.ocp.problems import Problem, check_delay
from emsmpc.ocp.references import Reference


class Drive(str, Enum):
    """What the optimiser's controls are.

    RECRUITMENT (default): the recruited fraction r per group; the stimulation sent out
    is the model's inverse recruitment curve of the plan. STIMULATION: the stimulation
    intensity u itself.
    """

    RECRUITMENT = "recruitment"
    STIMULATION = "stimulation"


#: The recruitment curves a controller can assume for the person (:func:`response_model`).
RESPONSE_CURVES = (Recruitment.PIECEWISE, Recruitment.SMOOTH)


def response_curve(recruitment: Recruitment | str) -> Recruitment:
    """The response curve named ``recruitment``; ConfigError unless one of
    :data:`RESPONSE_CURVES`."""
    rec = parse_choice(Recruitment, recruitment, "recruitment")
    if rec not in RESPONSE_CURVES:
        raise ConfigError(f"recruitment must be one of {[c.value for c in RESPONSE_CURVES]}, "
                          f"got {rec.value!r}")
    return rec


def response_model(problem: Problem, drive: Drive | str = Drive.RECRUITMENT,
                   recruitment: Recruitment | str = Recruitment.PIECEWISE) -> LegModel:
    """The model of how the person answers the stimulation that a controller sends: what
    its estimator and delay predictor simulate, and (recruitment drive) the curve its
    output map inverts.

    For the recruitment drive, the problem's model with the ``recruitment`` curve:
    "piecewise" (default), Veltink's ramp from the calibrated threshold u_thr to the
    saturation u_sat, which recruits exactly nothing below threshold (as a stimulated
    muscle does); or "smooth", the problem's optimisation curve, which recruits a few
    per cent at u_thr and puts a plan's small recruitments below threshold, where the
    muscle does nothing (measured on K1: RMSE 0.66 deg smooth, 0.48 piecewise, same
    run). The stimulation drive plans through the problem's own curve and keeps it.
    """
    rec = response_curve(recruitment)
    if parse_choice(Drive, drive, "drive") is Drive.STIMULATION:
        return problem.model
    m = problem.model
    return m if m.recruitment is rec else m.variant(recruitment=rec.value)


def planning_problem(problem: Problem, drive: Drive | str = Drive.RECRUITMENT,
                     recruitment: Recruitment | str = Recruitment.PIECEWISE) -> Problem:
    """The problem the optimiser solves for a drive (see :class:`Drive`).

    "stimulation": the problem itself. "recruitment": the same problem on the model's
    DIRECT variant (controls r in [R(u_min), R(u_max)], R the ``recruitment`` curve of
    :func:`response_model`). Both predict the same motion for u = R^-1(r); planning in r keeps the
    activation dynamics linear in the control, which a one-step (RTI) QP needs: with u
    as control, the linearised smooth curve is flat below threshold and above
    saturation, and on K1 RTI's QPs went infeasible (measured: RMSE 36 deg with a plant
    equal to the model, against 1.03 deg in r).
    """
    if parse_choice(Drive, drive, "drive") is Drive.STIMULATION:
        return problem
    m = problem.model
    curve = response_model(problem, drive, recruitment)
    return dataclasses.replace(
        problem, model=m.variant(recruitment="direct"),
        u_min=curve.recruited(problem.u_min), u_max=curve.recruited(problem.u_max),
    )


@dataclass(frozen=True)
class Plan:
    """A solve's outcome: u (N, nu) over the horizon (in the controller's drive: r or
    u), success, message, iterations."""

    u: np.ndarray
    success: bool
    message: str
    iterations: int = 0
    prep_time_s: float = 0.0
    feedback_time_s: float = 0.0
    prepared_early: bool = False  # the preparation ran before the measurement
    finite: bool = True  # False: the linearisation or the QP data was not finite


class RecedingHorizonController:
    """Base class; subclasses implement :meth:`_plan` (and :meth:`_reset_solver`).

    Args:
        problem: the reference problem (model, reference, settings, bounds).
        estimator: state/disturbance estimator; default a :class:`DisturbanceEKF` of
            the problem assuming the sensor noise ``sensor_std``.
        sensor_std: (q_std rad, qd_std rad/s) the default estimator assumes; default
            the nominal 0.5 deg and 5 deg/s
            (:data:`~emsmpc.controllers.estimation.NOMINAL_SENSOR_NOISE_DEG`).
        safety: the limiter; default :class:`SafetyLimits` on the problem's device.
        deadline_s: solve-time budget per step, s (default one sample, problem.dt).
        offset_free: feed the estimated disturbance torque to the prediction model.
        drive: what the optimiser plans (:class:`Drive`, default recruitment); the
            Command's u is always stimulation.
        delay_s: s, the command-to-torque delay to compensate (default the problem's
            ``settings.delay_s``; 0 = none): electromechanical delay plus the loop's
            latency. Need not be a whole number of samples.
        delay_estimation: estimate the delay online around ``delay_s``
            (:class:`~emsmpc.controllers.delay_estimation.DelayEstimation`, or True
            for the default settings) and compensate the estimate
            (:attr:`delay_estimate_s`); None/False: compensate ``delay_s`` as given.
        recruitment: the recruitment curve assumed for the person (recruitment drive;
            :func:`response_model`): "piecewise" (default) or "smooth".
        comfort: :class:`~emsmpc.controllers.comfort.ComfortSettings` (threshold hold,
            reciprocal inhibition, co-activation cost), None for none; default
            ("auto") the default settings when the response curve is piecewise, else
            none. A threshold hold on a smooth response curve is refused (it would
            recruit a few per cent).
    """

    #: Whether the optimiser can take per-stage control bounds and a per-step gradient
    #: (reciprocal inhibition, the co-activation cost).
    supports_reciprocal = False

    name = "receding"

    def __init__(
        self,
        problem: Problem,
        *,
        estimator: DisturbanceEKF | None = None,
        sensor_std: tuple[float, float] | None = None,
        safety: SafetyLayer | None = None,
        deadline_s: float | None = None,
        offset_free: bool = True,
        drive: Drive | str = Drive.RECRUITMENT,
        delay_s: float | None = None,
        delay_estimation: DelayEstimation | bool | None = None,
        recruitment: Recruitment | str = Recruitment.PIECEWISE,
        comfort: ComfortSettings | str | None = "auto",
    ) -> None:
        self.problem = problem
        self.drive = parse_choice(Drive, drive, "drive")
        self._check_base_options({"estimator": estimator, "sensor_std": sensor_std,
                                  "comfort": comfort})
        #: How the person answers the stimulation (estimator, delay, output map).
        self.response = m = response_model(problem, self.drive, recruitment)
        self.delay_s = problem.delay_s if delay_s is None else check_delay(delay_s)
        #: s, the delay compensated now: delay_s, or its online estimate.
        self.delay_estimate_s = self.delay_s
        if delay_estimation is True:
            delay_estimation = DelayEstimation()
        if delay_estimation is not None and delay_estimation is not False:
            if not isinstance(delay_estimation, DelayEstimation):
                raise ConfigError(f"delay_estimation must be a DelayEstimation, True or "
                                  f"None, got {delay_estimation!r}")
            if not self.delay_s > 0:
                raise ConfigError("delay_estimation needs a configured delay_s > 0 s (the "
                                  "middle of the candidates)")
        else:
            delay_estimation = None
        _, fraction = delay_split(self.delay_s, problem.dt)
        q_std, qd_std = (None, None) if sensor_std is None else sensor_std
        self.estimator = estimator or DisturbanceEKF.from_problem(
            problem, model=m, q_std=q_std, qd_std=qd_std, delay_fraction=fraction,
            variable_delay=delay_estimation is not None)
        if delay_estimation is not None and not self.estimator.variable_delay:
            raise ConfigError("delay_estimation needs an estimator built with "
                              "variable_delay=True")
        if self.estimator.model.recruitment is not m.recruitment:
            raise ConfigError(
                f"the estimator's model recruits by the {self.estimator.model.recruitment.value}"
                f" curve, the controller's response curve is {m.recruitment.value}: build "
                f"it with DisturbanceEKF.from_problem(problem, model=controller.response)")
        if abs(self.estimator.delay_fraction - fraction) > 1e-9:
            raise ConfigError(
                f"the estimator's delay_fraction {self.estimator.delay_fraction:g} does not "
                f"match delay_s = {self.delay_s:g} s ({fraction:g} of a sample)")
        self.delay_estimator: OnlineDelayEstimator | None = None
        max_delay = None
        if delay_estimation is not None:
            self.delay_estimator = OnlineDelayEstimator(
                m, problem.dt, self.delay_s, self.estimator.substeps,
                np.sqrt(np.diag(self.estimator.R)), delay_estimation)
            max_delay = float(self.delay_estimator.candidates_s.max())
        self.delay = DelayPredictor(m, problem.dt, self.delay_s, self.estimator.substeps,
                                    max_delay_s=max_delay)
        self.comfort_settings = self._comfort_settings(comfort, m)
        self.comfort = None
        if self.comfort_settings is not None and self.comfort_settings.hold_s > 0:
            thr = np.array([m.muscles[g].u_thr for g in m.stimulated])
            ramp = np.array([m.muscles[g].u_sat for g in m.stimulated]) - thr
            self.comfort = ThresholdHold(thr, problem.dt, self.comfort_settings.hold_s,
                                         thr + self.comfort_settings.onset * ramp)
        self.reciprocal = (self.comfort_settings is not None
                           and self.comfort_settings.reciprocal)
        self.coactivation = (0.0 if self.comfort_settings is None
                             else self.comfort_settings.coactivation)
        self._pairs = antagonist_pairs(m.stimulated)
        self._a_slice = m.slices()["a"]
        self.safety = safety or SafetyLayer.for_problem(problem)
        self.deadline_s = problem.dt if deadline_s is None else positive(
            deadline_s, "deadline_s", "s")
        self.offset_free = offset_free
        self.N = problem.N
        self._x_lo, self._x_hi = problem.x_min, problem.x_max
        self._ref_table = self._tabulate_reference()
        self._retarget: tuple[Reference, float] | None = None
        self.reset(problem.x0)

    #: The keyword arguments of the base class (what subclasses pass on).
    BASE_OPTIONS = ("estimator", "sensor_std", "safety", "deadline_s", "offset_free",
                    "delay_s", "delay_estimation", "recruitment", "comfort")

    def _comfort_settings(self, comfort: object, m: LegModel) -> ComfortSettings | None:
        piecewise = m.recruitment is Recruitment.PIECEWISE
        if isinstance(comfort, str) and comfort == "auto":
            return ComfortSettings() if piecewise else None
        if comfort is None:
            return None
        if not isinstance(comfort, ComfortSettings):
            raise ConfigError(f"comfort must be a ComfortSettings, None or 'auto', got "
                              f"{comfort!r}")
        if comfort.hold_s > 0 and not piecewise:
            raise ConfigError(
                f"a threshold hold (comfort.hold_s = {comfort.hold_s:g} s) needs the "
                f"piecewise response curve (recruitment='piecewise'): the "
                f"{m.recruitment.value} curve recruits a few per cent at the threshold")
        if comfort.reciprocal and not self.supports_reciprocal:
            raise ConfigError(f"comfort.reciprocal needs a controller that takes per-stage "
                              f"bounds (RTI); {type(self).__name__} does not")
        if comfort.coactivation > 0 and not self.supports_reciprocal:
            raise ConfigError(f"comfort.coactivation needs a controller that takes a "
                              f"per-step QP gradient (RTI); {type(self).__name__} does not")
        return comfort

    @classmethod
    def _check_base_options(cls, kwargs: dict[str, Any]) -> None:
        """Refuse unknown keywords and a bad deadline before a subclass builds anything
        expensive (the base class checks everything again when it runs)."""
        unknown = sorted(set(kwargs) - set(cls.BASE_OPTIONS))
        if unknown:
            raise ConfigError(f"unknown controller option(s) {unknown}; allowed: "
                              f"{list(cls.BASE_OPTIONS)}")
        if kwargs.get("deadline_s") is not None:
            positive(kwargs["deadline_s"], "deadline_s", "s")
        if kwargs.get("estimator") is not None and kwargs.get("sensor_std") is not None:
            raise ConfigError("give either estimator or sensor_std, not both")
        if kwargs.get("delay_s") is not None:
            check_delay(kwargs["delay_s"])
        if kwargs.get("recruitment") is not None:
            response_curve(kwargs["recruitment"])

    # -- to implement --------------------------------------------------------------------

    def _reset_solver(self) -> None:
        """Forget warm starts."""

    def _skip_sample(self) -> None:
        """A sample passed without a plan (its measurement was rejected): move the warm
        start on by one stage, as the shifted plan is."""

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        raise NotImplementedError

    # -- the loop ------------------------------------------------------------------------

    def reset(self, x0: np.ndarray) -> None:
        """Restart from x0 (model.nx,), to the state a freshly built controller has:

        - the estimator at x0 with its default covariance, d = 0, no volitional
          activation, no gap (:meth:`DisturbanceEKF.reset`);
        - u_last = 0, the sent-command history all zeros, no shifted plan, the comfort
          holds off, the compensated delay the configured ``delay_s`` (the online delay
          estimator restarted), the problem's exercise as reference (no retarget);
        - the optimiser's warm start and first plan prepared again at x0.

        It never raises on a failing first plan: the controller then starts cold (its
        first steps fall back and say so), and :attr:`last_reset_error` says why (None
        when the first plan was prepared). x0 of the wrong shape or not finite is a
        ConfigError (the estimator's)."""
        m = self.problem.model
        self.estimator.reset(np.asarray(x0, float))
        self.u_last = np.zeros(m.nu)
        if self.comfort is not None:
            self.comfort.reset()
        # Commands sent, newest last: the delayed plant still feels the older ones.
        keep = self.delay.whole + 2
        self.delay_estimate_s = self.delay_s
        if self.delay_estimator is not None:
            self.delay_estimator.reset(np.asarray(x0, float))
            keep = max(keep, self.delay_estimator.max_history)
        self._sent: deque[np.ndarray] = deque([np.zeros(m.nu)] * keep, maxlen=keep)
        self._fallback: np.ndarray | None = None  # remaining shifted plan (k, nu)
        self._retarget = None
        #: Why the last :meth:`reset` could not prepare the first plan (the exception's
        #: type and first line), or None; the first step's message repeats it.
        self.last_reset_error: str | None = None
        self._cold_note: str | None = None
        self._reset_solver()
        try:
            self._initialise(np.clip(np.asarray(x0, float), self._x_lo, self._x_hi))
        except Exception as exc:  # no initial plan: the first steps fall back and say so
            self._reset_solver()
            first = (str(exc).splitlines() or [""])[0]
            self.last_reset_error = f"{type(exc).__name__}: {first}"
            self._cold_note = ("first plan from a cold start: the initial plan failed at "
                               f"reset ({self.last_reset_error})")

    def _initialise(self, x0: np.ndarray) -> None:
        """Prepare the first plan before the loop starts (no deadline applies here)."""

    def _converged_start(self, solver: Any, x0: np.ndarray) -> tuple[Any, np.ndarray]:
        """(result, P) of the horizon NLP solved by ``solver`` (an NLP solver built on
        this controller's transcription) at the start state x0 and time 0, from the
        reference guess: the first plan of the controllers that iterate from a warm
        start."""
        tr, m = self.transcription, self.problem.model
        q_ref, qd_ref = self.reference_window(0.0)
        u0 = np.zeros(m.nu)
        P = tr.parameters(x0, q_ref, qd_ref, u0, m.p_nominal)
        return solver.solve(P, tr.reference_guess(x0, q_ref, qd_ref, u0)), P

    def to_drive(self, u: np.ndarray) -> np.ndarray:
        """Stimulation (..., nu) -> the optimiser's controls (r for the recruitment drive)."""
        u = np.asarray(u, dtype=float)
        return self.response.recruited(u) if self.drive is Drive.RECRUITMENT else u

    def to_stimulation(self, v: np.ndarray) -> np.ndarray:
        """The optimiser's controls (..., nu) -> stimulation intensities."""
        v = np.asarray(v, dtype=float)
        return self.response.stimulation_for(v) if self.drive is Drive.RECRUITMENT else v

    def retarget(self, reference: Reference | None, t0: float = 0.0) -> None:
        """Track ``reference(t - t0)`` from now on instead of the problem's exercise
        (e.g. a :class:`~emsmpc.ocp.references.RestMove` that lowers the leg at the end of
        a session); None: the exercise again. The optimiser is not rebuilt: only the
        reference it is given changes. :meth:`reset` returns to the exercise."""
        if reference is None:
            self._retarget = None
            return
        names = tuple(getattr(reference, "joint_names", ()))
        if names != tuple(self.problem.model.free_joints):
            raise ConfigError(f"retarget: the reference's joints {list(names)} are not the "
                              f"problem's free joints {list(self.problem.model.free_joints)}")
        self._retarget = (reference, float(t0))

    def reference_window(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref, qd_ref) (N+1, nq) from t on the controller grid."""
        dt = self.problem.dt
        if self._retarget is not None:
            ref, t0 = self._retarget
            q, qd, _ = ref(t - t0 + dt * np.arange(self.N + 1))
            return q, qd
        k = round(t / dt)
        if self._ref_table is not None and abs(t - k * dt) <= 1e-9 * max(1.0, abs(t)):
            q_tab, qd_tab = self._ref_table
            i = k % (q_tab.shape[0] - self.N - 1)  # rows: one period + N + 1
            return q_tab[i : i + self.N + 1], qd_tab[i : i + self.N + 1]
        q, qd, _ = self.problem.reference(t + dt * np.arange(self.N + 1))
        return q, qd

    def _tabulate_reference(self) -> tuple[np.ndarray, np.ndarray] | None:
        """One period of a repeating reference on the sample grid plus N samples, when the
        period is a whole number of samples: reference_window then slices it instead of
        evaluating the reference every step (0.15 ms of K1's ~0.9 ms step, measured)."""
        ref, dt = self.problem.reference, self.problem.dt
        period = getattr(ref, "period", None)
        if not getattr(ref, "repeat", False) or not period:
            return None
        n = round(period / dt)
        if n < 1 or abs(n * dt - period) > 1e-9 * period:
            return None
        q, qd, _ = ref(dt * np.arange(n + self.N + 1))
        return q, qd

    def felt(self) -> np.ndarray:
        """(2, nu) what the plant felt over the last sample: the older command for the
        delay's fraction of a sample, then the newer (:mod:`emsmpc.ocp.delay`)."""
        return applied_over_last_sample(self._sent, *delay_split(self.delay_estimate_s,
                                                                  self.problem.dt))

    def in_flight(self) -> np.ndarray:
        """(n, nu) the commands sent but not yet acting, oldest first."""
        return in_flight(self._sent, *delay_split(self.delay_estimate_s, self.problem.dt))

    def prepare(self, t: float) -> float:
        """Work for the sample at t (s) that needs no measurement, done after the last
        command went out (RTI: linearise and condense); returns its wall time, s. Calling
        it is optional: :meth:`step` does what was not prepared."""
        return 0.0

    def step(self, t: float, measurement: Measurement) -> Command:
        """The command for time t (s); never raises (a failure is a Command's status).

        A measurement whose q, qd or t cannot be read (None, not numbers, q or qd of the
        wrong size) is a rejected measurement: FALLBACK_RAMP with INVALID_MEASUREMENT,
        the message naming the field. A non-numeric or wrongly sized ``volitional`` or
        ``evoked`` (EMG) is ignored and named in the message, the joint measurement
        used (the last volitional value stays, for at most the estimator's
        ``volitional_hold_samples``). Any other exception inside the step ramps down as
        a rejected measurement, its type and message in the Command's message."""
        t_in = time.perf_counter()
        try:
            cmd = self._checked_step(t, measurement)
        except Exception as exc:  # the promise: no exception out of the loop
            first = (str(exc).splitlines() or [""])[0]
            cmd = self._rejected(f"step failed ({type(exc).__name__}: {first})",
                                 FallbackReason.INVALID_MEASUREMENT, measurement,
                                 predict=False)
        if self._cold_note is not None:
            note, self._cold_note = self._cold_note, None
            cmd = dataclasses.replace(cmd, message=f"{note}; {cmd.message}"
                                      if cmd.message else note)
        return dataclasses.replace(cmd, latency_s=time.perf_counter() - t_in)

    def _checked_step(self, t: float, measurement: Measurement) -> Command:
        """:meth:`_step` after the inputs it reads were checked to be readable."""
        nq, ns = self.problem.model.nq, self.response.n_stim
        bad = _malformed(measurement, (("q", nq), ("qd", nq)), optional=False)
        if bad is None:
            try:
                float(getattr(measurement, "t", math.nan))
            except (TypeError, ValueError):
                bad = "t not a number"
        if bad is not None:
            return self._rejected(f"measurement rejected: invalid_measurement ({bad})",
                                  FallbackReason.INVALID_MEASUREMENT, measurement)
        cmd = self._step(float(t), measurement)
        note = _malformed(measurement, (("volitional", ns), ("evoked", ns)), optional=True)
        if note is None:
            return cmd
        note = f"{note}: ignored"
        return dataclasses.replace(cmd, message=f"{cmd.message}; {note}" if cmd.message
                                   else note)

    def _rejected(self, message: str, reason: FallbackReason, measurement: Measurement,
                  predict: bool = True) -> Command:
        """The Command of a sample whose measurement is not used: the estimate predicted
        (``predict``), the shifted plan and the warm start moved on one sample, the
        output ramped down."""
        if predict:
            fraction = delay_split(self.delay_estimate_s, self.problem.dt)[1]
            self._estimate_delay(None)
            est = self.estimator.predict_only(self.felt(), fraction)
            if est.held:
                message += f"; estimate held ({est.gap_samples} samples without data)"
        self._skip_sample()
        u, _ = self._next_fallback(use_plan=False)
        return self._finish(u, Status.FALLBACK_RAMP, reason, 0.0, message, measurement)

    def _step(self, t: float, measurement: Measurement) -> Command:
        reason = self.safety.check_measurement(measurement, t)
        fraction = delay_split(self.delay_estimate_s, self.problem.dt)[1]
        if reason is not None:
            # The sample passes: the estimate is predicted, the shifted plan and the
            # warm start move on with it.
            return self._rejected(f"measurement rejected: {reason.value}", reason,
                                  measurement)
        x_prev, p_prev = self.estimator.x, self.estimator.p
        self._take_volitional(measurement)
        est = self.estimator.update(self.felt(), measurement, fraction)
        reentry = est.event is Event.REENTRY
        if reentry and est.reinitialised:
            # The plan and the trajectory of the warm start predate the gap.
            self._fallback = None
            self._reset_solver()
        # After a held gap the previous estimate says nothing about the delay.
        next_delay = self._estimate_delay(
            None if est.reinitialised else (x_prev, p_prev, measurement))
        p_hat = est.p_hat if self.offset_free else self.problem.model.p_nominal
        # The horizon starts from an estimate inside the bounds (noise can put it just
        # outside, which would make the initial-state constraint infeasible), carried
        # through the commands in flight to t + tau.
        x_hat = np.clip(est.x_hat, self._x_lo, self._x_hi)
        tau = self.delay_estimate_s
        if tau > 0:
            x_hat = np.clip(self.delay(x_hat, self.in_flight(), p_hat, tau),
                            self._x_lo, self._x_hi)
        t0 = time.perf_counter()
        try:
            plan = self._plan(t + tau, x_hat, p_hat, self.to_drive(self.u_last))
            plan = dataclasses.replace(plan, u=self.to_stimulation(plan.u))
        except Exception as exc:  # the loop must survive any solver error
            plan = Plan(np.zeros((self.N, self.problem.model.nu)), False,
                        f"exception: {exc}".splitlines()[0])
        elapsed = time.perf_counter() - t0
        # The new estimate applies from the next sample on (its preparation included).
        self.delay_estimate_s = next_delay
        late = elapsed > self.deadline_s
        fresh = plan.success and bool(np.all(np.isfinite(plan.u)))
        if fresh and not late:
            self._fallback = plan.u[1:].copy()
            cmd = self._finish(plan.u[0], Status.OK, None, elapsed, plan.message,
                               measurement, plan)
            return _announce(cmd, est) if reentry else cmd
        message = plan.message
        if not plan.finite:
            # The shifted plan was planned along the trajectory that just failed.
            u, status = self._next_fallback(use_plan=False)
            why = FallbackReason.NOT_FINITE
        elif fresh:
            u, status = self._next_fallback()
            # Late but good: this sample's output was due before the plan existed, so it
            # comes from the old plan; the new one takes over at the first sample whose
            # deadline it met, n samples on, the old plan bridging the samples between
            # (a NaN row: nothing left of it, ramp down there).
            n = math.ceil((elapsed - self.deadline_s) / self.problem.dt - 1e-12)
            n = max(1, n)
            bridge = np.full((n - 1, plan.u.shape[1]), np.nan)
            if self._fallback is not None and len(self._fallback):
                k = min(n - 1, len(self._fallback))
                bridge[:k] = self._fallback[:k]
            self._fallback = np.vstack([bridge, plan.u[n:]])
            message = (f"{plan.message}; late by {1e3 * (elapsed - self.deadline_s):.1f} ms: "
                       f"its plan applies from {n} sample{'s' if n > 1 else ''} on")
            why = FallbackReason.DEADLINE_MISSED
        else:
            u, status = self._next_fallback()
            why = FallbackReason.SOLVER_FAILED
        cmd = self._finish(u, status, why, elapsed, message, measurement, plan)
        return _announce(cmd, est) if reentry else cmd

    def _take_volitional(self, measurement: Measurement) -> None:
        """An EMG-derived volitional activation in the measurement goes to the estimator
        (and so to the prediction, through p); a malformed one is ignored (the last
        stays), a NaN entry counts as none."""
        v = getattr(measurement, "volitional", None)
        if v is None:
            return
        try:
            v = np.asarray(v, dtype=float).ravel()
        except (TypeError, ValueError):
            return
        if v.shape == (self.response.n_stim,):
            self.estimator.set_volitional(v)

    def _estimate_delay(self, data: tuple | None) -> float:
        """The online delay estimate after this sample (the compensated delay without
        estimation); ``data`` = (posterior x and p of the last sample, measurement), or
        None for a rejected measurement (the estimate stays, the candidates advance)."""
        if self.delay_estimator is None:
            return self.delay_estimate_s
        history = list(self._sent)
        if data is None:
            x = self.estimator.x
            self.delay_estimator.update(x, self.estimator.p, history, None)
            return self.delay_estimate_s
        x_prev, p_prev, meas = data
        y = np.concatenate([np.asarray(meas.q, float).ravel(),
                            np.asarray(meas.qd, float).ravel()])
        return self.delay_estimator.update(x_prev, p_prev, history, y)

    def _next_fallback(self, use_plan: bool = True) -> tuple[np.ndarray, Status]:
        """The next sample of the shifted plan (consumed), or a ramp down when none is
        left (or the buffer holds no plan for this sample). ``use_plan=False``: the
        sample is consumed all the same (the plan stays aligned with time) and the
        output ramps down."""
        if self._fallback is not None and len(self._fallback) > 0:
            u, self._fallback = self._fallback[0], self._fallback[1:]
            if use_plan and np.all(np.isfinite(u)):
                return u, Status.FALLBACK_SHIFTED
        return self.safety.ramp_down(self.u_last), Status.FALLBACK_RAMP

    @property
    def info(self) -> dict[str, Any]:
        """What a run should report about how this controller ran (name, deadline)."""
        return {"controller": self.name, "deadline_s": self.deadline_s,
                "drive": self.drive.value, "delay_s": self.delay_s,
                "delay_estimation": self.delay_estimator is not None,
                "recruitment": self.response.recruitment.value,
                "hold_s": 0.0 if self.comfort is None else self.comfort.hold_s,
                "reciprocal": self.reciprocal, "coactivation": self.coactivation}

    def _finish(self, u_request, status, reason, solve_time, message, measurement, plan=None):
        stopped = np.zeros(self.problem.model.nu, bool)
        if self.comfort is not None and status in (Status.OK, Status.FALLBACK_SHIFTED):
            u_request = self.comfort.apply(u_request)
        if reason not in (FallbackReason.INVALID_MEASUREMENT, FallbackReason.STALE_MEASUREMENT):
            # A rejected measurement already ramps everything down; its q is not trusted.
            u_request, stopped = self.safety.rom_guard(getattr(measurement, "q", None),
                                                       u_request)
            if np.any(stopped) and status is Status.OK:
                status, reason = Status.STOPPED, FallbackReason.ROM_EXCEEDED
        u, limited = self.safety.limit(u_request, self.u_last)
        self.u_last = u
        self._sent.append(np.asarray(u, dtype=float).copy())
        extra = {}
        if plan is not None:
            extra = {"iterations": plan.iterations, "prep_time_s": plan.prep_time_s,
                     "feedback_time_s": plan.feedback_time_s}
        return self.safety.command(u, status, reason, solve_time_s=solve_time,
                                   message=message, limited=limited | stopped, **extra)


def _malformed(measurement: object, fields: tuple[tuple[str, int], ...],
               optional: bool) -> str | None:
    """What cannot be read in a measurement's ``fields`` ((name, size) pairs), as a
    short text naming the field, or None: each must be ``size`` numbers (None allowed
    when ``optional``). NaN and inf are readable: the safety layer judges values."""
    for name, n in fields:
        value = getattr(measurement, name, None)
        if value is None:
            if optional:
                continue
            return f"{name} missing"
        try:
            v = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            return f"{name} not numbers"
        if v.size != n:
            return f"{name} has {v.size} entries, expected {n}"
    return None


def _announce(cmd: Command, est: EstimateResult) -> Command:
    """The Command of a re-entry: its event, and the estimator's account first in the
    message (how long the gap was, whether q, qd were re-initialised)."""
    n = est.gap_samples
    what = f"reentry after {n} rejected sample{'s' if n != 1 else ''}"
    if est.reinitialised:
        what += ": q, qd re-initialised from the measurement, plan and warm start reset"
    return dataclasses.replace(cmd, event=Event.REENTRY,
                               message=f"{what}; {cmd.message}" if cmd.message else what)
