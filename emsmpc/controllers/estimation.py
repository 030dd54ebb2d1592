"""State and disturbance estimation for offset-free MPC: an extended Kalman filter.

An MPC controller needs the full state x = [q, qd, a, (fit)] of the leg model every
sample, but only q and qd are measured, and the plant is not the model (weaker muscles,
fatigue, another recruitment curve). :class:`DisturbanceEKF` estimates the augmented
state

    z = [x; d],   d = tau_dist (n_q,) N m, one disturbance torque per free joint,

with the discrete model (one sample dt, the intensity u held)

    x+ = F(x, u, p(d)),   d+ = d + w_d,      y = [q; qd] + v,

where F is the model's ODE over dt by explicit RK4 (:func:`emsmpc.ocp.transcription.rk4`)
and p(d) = [dstrength, d, a_vol] the model's parameter vector with the estimated
disturbance in its tau_dist slots and the volitional activation the filter is told (EMG,
:meth:`DisturbanceEKF.set_volitional`; 0 otherwise). Activations are predicted from
the applied stimulation by the model's own activation dynamics; the q, qd corrections
then move d until the model, driven by the estimated disturbance, reproduces the
measured motion, so d absorbs the torque mismatch (offset-free MPC: the controller
passes :attr:`DisturbanceEKF.p` to the prediction model's ``p``, no rebuild).

Noise units: the process noises are random walks given per square root of time, so the
tuning does not depend on dt: over one sample the increment of d has standard deviation
``disturbance_std * sqrt(dt)`` (N m / sqrt(s)), and likewise ``process_std_q`` rad/sqrt(s),
``process_std_qd`` rad/s/sqrt(s), ``process_std_a`` and ``process_std_fit`` 1/sqrt(s).
The sensor noises q_std (rad) and qd_std (rad/s) are per sample.

Substeps and stiffness: the prediction is explicit RK4 with M substeps over dt, M from
the problem's measured stiffness (:func:`emsmpc.ocp.integrators.default_substeps`, the
same number its multiple-shooting transcription uses): K1 1, L5 30. L5's stiff mode
(~3700 1/s) is *not* the activation dynamics (time constants 0.1 and 0.15 s, ~10 1/s):
it is the ankle velocity, damped by the active ankle muscles' force-velocity slope on
the light foot (the eigenvector is 99.98 % ankle_dorsiflexion_rate, and |lambda| grows
with activation: 65 1/s at a = 0, 1856 at 0.5, 3700 at 1). Integrating the activations
exactly would therefore not help, and the prediction keeps plain RK4 with M substeps
(~1.1 ms of the L5 update).

Covariance propagation needs A = dz+/dz. Two ways, both one CasADi Function call per
step (built once):

* ``jacobian="exact"``: the Jacobian of the RK4 map itself. Its cost grows with
  M x (nx + nq) directional ODE sweeps: ~0.35 ms per K1 update (M = 1), 20 to 40 ms per
  L5 update (M = 30, 25 directions): more than a 20 ms sample.
* ``jacobian="averaged"``: the continuous Jacobian J = d zdot/dz at the start and at the
  predicted end of the step, averaged (first Magnus term, trapezoid rule), turned into
  the transition matrix of the RK4 scheme itself, A = R(h J_avg)^M with R the RK4
  stability polynomial and h = dt / M (small numpy algebra). Stable for the same M; an L5
  update costs ~1.8 ms (median), 10 to 20 times less than "exact". Near rest on K1
  it is within 5 % of the exact Jacobian (tests); on L5 far from equilibrium (all
  groups at a = 0.3) entries differ by up to half a column's scale.

"auto" (the default) takes "exact" when M = 1 and "averaged" otherwise. The mean
prediction is the exact RK4 map in both cases; only the gain differs, so the steady
state of the estimate does not depend on the choice.

Measurements that are not finite (or have the wrong shape) are not used: the filter
predicts only and says so in the result (``corrected=False`` and a reason); intensities
that are NaN or outside [0, 1] are clipped (NaN as 0) and noted in the result's message.
:meth:`DisturbanceEKF.update` raises only for a u_applied of the wrong length, a
programming error.

Bounds (:attr:`DisturbanceEKF.z_min`, :attr:`~DisturbanceEKF.z_max`), applied after every
prediction and every correction:

* activations and fitness in [0, 1];
* q within the range of motion widened by :data:`ROM_MARGIN_RAD` (10 deg) on each side.
  The RoM is a soft limit of the passive moment and the plant does cross it (K1 open
  loop at u = 0.5 overshoots to -0.6 deg knee flexion); clipping at the RoM itself was
  measured to put a 0.01 rad error in q and a 0.5 N m spike in d on a plant equal to
  the model, so the bound sits beyond the safety layer's RoM guard (5 deg), where the
  plant does not go;
* |qd| per joint at most the fastest shortening velocity ``omega_max`` of the joint's
  muscle groups (:func:`speed_bounds`; Anderson et al. 2007 through the model's muscle
  parameters: knee 26.6, ankle 17.3, hip flexion 8.9, hip ab/adduction and rotation
  8 rad/s): beyond it no group adds concentric torque, and gravity alone swings a
  seated shank at about 7 rad/s;
* |d| per joint at most the able-bodied maximal isometric torque of the joint's
  strongest group (:func:`disturbance_bounds`, ``T_max_able``: knee 210 N m): the
  disturbance stands for torque the model misses (a weaker muscle, fatigue, the
  person's own effort), and no muscle torque is larger.

Gaps (consecutive samples without a correction: :meth:`~DisturbanceEKF.predict_only`, or
an unusable measurement): for the first ``coast_s`` (default :data:`COAST_S`, 0.1 s) the
filter predicts with the model as usual; after that it stops trusting the open-loop
model and *holds* the estimate: q stays, qd decays to zero with time constant
``coast_s``, the activations and fitness follow the model's activation dynamics under the
applied stimulation, d stays. The variances of q and qd become (at least) those of a
uniform distribution over their bounds, uncorrelated with the rest (all the filter knows
is that the leg is within its range and its speeds; propagated by the model instead,
over a 2 s gap at L5's start pose the q std stayed at 0.2 deg and the qd std fell from
0.45 to 0.04 rad/s); the rest is propagated as usual (d grows more uncertain with its
random walk). The first valid measurement after a gap is the event
:attr:`~emsmpc.controllers.base.Event.REENTRY` (``EstimateResult.event``). After a gap in
which the estimate was held, q and qd are re-initialised from the measurement (their
covariance R's, their cross-covariances zero; d, a and fit keep their estimates and
covariances); after a shorter gap, the measurement corrects the coasted prediction as
usual. Why: readings that do not answer the stimulation (a leg whose electrodes came
off, a stream that is not the stimulated leg's) drive the disturbance estimate to the
torque that cancels the stimulation (82 N m on K1); when the data stop and the
stimulation ramps down, the model swung the old estimate of the knee through the end of
its range (210.6 deg, 19.9 rad/s after 0.3 s; 212 deg and 22 rad/s in issue 29's run),
and correcting that prediction with the next measurement put d at -153 N m.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from emsmpc.checks import integer, number, positive, vector
from emsmpc.codegen import BufferedFunction, compiled
from emsmpc.controllers.base import Event, Measurement
from emsmpc.errors import ConfigError
from emsmpc.models.leg import LegModel
from emsmpc.models.muscle import MuscleGroupParameters, muscle_group
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp.delay import piecewise_rk4, segment_rk4
from emsmpc.ocp.integrators import default_substeps, rk4
from emsmpc.ocp.problems import Problem

JACOBIAN_MODES = ("auto", "exact", "averaged")

#: s, a transition slower than this in CasADi's VM is compiled to C (L5's took 1.3 ms;
#: K1's stays below it and in the VM).
COMPILE_ABOVE_S = 4e-4
#: Sensor noise (deg on q, deg/s on qd) the estimator assumes unless told otherwise: the
#: nominal case of the closed-loop test (reference problems: 0.5 deg, 5 deg/s).
NOMINAL_SENSOR_NOISE_DEG = (0.5, 5.0)
#: N m/sqrt(s), the disturbance random walk's intensity: how fast the estimate follows
#: a changing torque mismatch; faster tracks better and stimulates more nervously.
#: Measured in the reference closed loop (RTI-OSQP, plant 20 % weaker, nominal noise),
#: for 2, 5 and 10: K1 knee RMSE 1.00, 0.63, 0.54 deg (20 s) with co-contraction index
#: 0.006, 0.011, 0.029 and 1.9, 3.0, 4.8 threshold switches/s; L5 worst joint 1.25, 0.67,
#: 0.77 deg (6 s) with co-contraction 0.047, 0.092, 0.172. 5 is the compromise; with a
#: long delay (100 ms) 10 tracks better (K1 1.37 deg against 1.63 at 5).
DEFAULT_DISTURBANCE_STD = 5.0
#: rad, how far beyond the range of motion an estimated angle may go (module docstring):
#: twice the safety layer's RoM guard margin, a quarter of its plausibility bound.
ROM_MARGIN_RAD = math.radians(10.0)
#: s, how long the filter predicts with the model without a correction before it holds
#: the estimate (module docstring). On K1 with a leg that does not answer the stimulation
#: the open-loop estimate had moved 1.5 deg after 0.1 s and 27 deg after 0.2 s.
COAST_S = 0.1

#: s, how long a volitional activation told to the filter (:meth:`DisturbanceEKF.
#: set_volitional`) stays in the prediction when no newer one arrives: measurements
#: without ``volitional`` (an EMG path that stopped, a dropped sample) do not keep the
#: last value forever; after this many seconds of predictions it is cleared to 0 (the
#: model's assumption without EMG). 0.1 s = 5 samples at 50 Hz, the coast of a gap.
VOLITIONAL_HOLD_S = 0.1


def speed_bounds(model: LegModel) -> np.ndarray:
    """(nq,) rad/s, the largest |qd| the estimate may take per free joint: the fastest
    shortening velocity ``omega_max`` (f_v = 0) among the joint's muscle groups in the
    model's parameters (module docstring)."""
    return _per_joint(model, lambda prm: prm.omega_max, "omega_max")


def disturbance_bounds(model: LegModel) -> np.ndarray:
    """(nq,) N m, the largest |d| per free joint: the able-bodied maximal isometric
    torque ``T_max_able`` of the joint's strongest group in the model's parameters."""
    return _per_joint(model, lambda prm: prm.T_max_able, "T_max_able")


def _per_joint(model: LegModel, value: Callable[[MuscleGroupParameters], float],
               what: str) -> np.ndarray:
    """(nq,) the largest ``value`` of the groups acting on each free joint."""
    out = np.zeros(model.nq)
    for i, joint in enumerate(model.free_joints):
        k = JOINT_NAMES.index(joint)
        vals = [float(value(prm)) for name, prm in model.muscles.items()
                if muscle_group(name).joint == k]
        if not vals:
            raise ConfigError(f"the model has no muscle group on {joint!r} to bound its "
                              f"estimate by ({what})")
        out[i] = max(vals)
    return out


@dataclass(frozen=True)
class EstimateResult:
    """What one filter step produced.

    Attributes:
        x_hat: (nx,) state estimate [q rad, qd rad/s, a, (fit)].
        d_hat: (nq,) N m, disturbance torque estimate on each free joint.
        p_hat: (np_,) the model's parameter vector [dstrength, d_hat], for the MPC.
        innovation: (2 nq,) y - y_predicted [rad, rad/s]; NaN when not corrected.
        covariance_diag: (nx + nq,) the diagonal of the posterior covariance of [x; d].
        corrected: whether the measurement was used.
        reason: why it was not: "predict_only" (asked so), "invalid_measurement"
            (not finite or the wrong shape), "singular_innovation" or
            "correction_failed" (numerical trouble); None when corrected.
        nis: normalised innovation squared y' S^-1 y (chi^2 with 2 nq dof if the
            filter is consistent); NaN when not corrected.
        t: s, the measurement's time stamp (NaN without a measurement).
        time_s: s, wall time of the step.
        message: free text (what was sanitised or went wrong).
        gap_samples: the samples without a correction so far, this one included when it
            was not corrected; on a re-entry, the gap's length (0 otherwise).
        held: the estimate was held this sample instead of predicted by the model (the
            gap had outlasted ``coast_s``).
        event: :attr:`Event.REENTRY` for the first corrected sample after a gap, else
            None.
        reinitialised: on a re-entry, q and qd were set from the measurement (the gap
            held the estimate).
    """

    x_hat: np.ndarray
    d_hat: np.ndarray
    p_hat: np.ndarray
    innovation: np.ndarray
    covariance_diag: np.ndarray
    corrected: bool
    reason: str | None = None
    nis: float = math.nan
    t: float = math.nan
    time_s: float = 0.0
    message: str = ""
    gap_samples: int = 0
    held: bool = False
    event: Event | None = None
    reinitialised: bool = False


def _positive_std(name: str, value: object, n: int) -> np.ndarray:
    return vector(value, name, n)


def _non_negative_std(name: str, value: object, n: int) -> np.ndarray:
    return vector(value, name, n, allow_zero=True)


class DisturbanceEKF:
    """Extended Kalman filter over z = [x; d] (see the module docstring).

    Args:
        model: the controller's model (nominal; its p's dstrength part is fixed).
        dt: s, sample time (one :meth:`update` advances this much).
        q_std: rad, sensor noise std of q (scalar or (nq,)).
        qd_std: rad/s, sensor noise std of qd.
        substeps: RK4 substeps per dt (:meth:`from_problem` takes the problem's
            :func:`~emsmpc.ocp.integrators.default_substeps`).
        process_std_q: rad/sqrt(s), random-walk intensity on q.
        process_std_qd: rad/s/sqrt(s), on qd.
        process_std_a: 1/sqrt(s), on the activations.
        process_std_fit: 1/sqrt(s), on fitness (models with fatigue).
        disturbance_std: N m/sqrt(s), random-walk intensity of d; larger tracks a
            changing mismatch faster, noisier.
        initial_disturbance_std: N m, prior std of d at :meth:`reset`.
        activation_std: the noise std of an EMG-derived evoked activation per group
            (``Measurement.evoked``), used when a measurement carries one.
        strength_scale: the strength multiplier per stimulated group the controller
            believes in (scalar or (n_stim,)); None = nominal (1).
        jacobian: "auto", "exact" or "averaged" (module docstring).
        delay_fraction: the fraction f of a sample during which the older of two
            commands still acts on a delayed plant (:mod:`emsmpc.ocp.delay`); with
            f > 0, :meth:`update` takes u_applied as (2, nu): (older, newer).
        variable_delay: f is given to every :meth:`update` (an online delay estimate
            moves it); each of the two parts then takes ``substeps`` RK4 steps.
        q_min, q_max: rad, (nq,) the range of motion the estimated angles stay within
            (widened by ``rom_margin_rad``); default the model's.
        rom_margin_rad: rad, >= 0, how far beyond the RoM the estimate may go.
        coast_s: s, > 0, how long a gap is predicted with the model before the estimate
            is held (module docstring); None: never held (pure prediction).
        volitional_hold_s: s, > 0, how long a volitional activation stays in the
            prediction without a newer one (:data:`VOLITIONAL_HOLD_S`); None: until the
            next :meth:`set_volitional` or :meth:`reset`.

    Attributes:
        transition: Function ``(z, U, s) -> (z_next, A)`` ("exact") or
            ``(z_next, J_start, J_end)`` ("averaged"); U (nu, 2) the two inputs of the
            sample (the same twice without a delay), s = [dstrength, a_vol] (2 n_stim,).
        z_min, z_max: (nz,) the bounds of [x; d] kept after every step.
        coast_samples: samples of a gap predicted before the hold (None: no hold).
        substeps, jacobian_mode, nz, build_time_s.
    """

    def __init__(
        self,
        model: LegModel,
        dt: float,
        *,
        q_std: float | np.ndarray,
        qd_std: float | np.ndarray,
        substeps: int,
        process_std_q: float = 1e-3,
        process_std_qd: float = 0.1,
        process_std_a: float = 0.02,
        process_std_fit: float = 0.01,
        disturbance_std: float = DEFAULT_DISTURBANCE_STD,
        initial_disturbance_std: float = 5.0,
        activation_std: float | np.ndarray = 0.05,
        strength_scale: float | np.ndarray | None = None,
        jacobian: str = "auto",
        delay_fraction: float = 0.0,
        variable_delay: bool = False,
        q_min: np.ndarray | None = None,
        q_max: np.ndarray | None = None,
        rom_margin_rad: float = ROM_MARGIN_RAD,
        coast_s: float | None = COAST_S,
        volitional_hold_s: float | None = VOLITIONAL_HOLD_S,
    ) -> None:
        t0 = time.perf_counter()
        self.variable_delay = bool(variable_delay)
        self.delay_fraction = number(delay_fraction, "delay_fraction", low=0.0, high=1.0,
                                     low_open=False, high_open=True)
        dt = positive(dt, "dt", "s")
        substeps = integer(substeps, "substeps", low=1)
        if jacobian not in JACOBIAN_MODES:
            raise ConfigError(f"jacobian must be one of {list(JACOBIAN_MODES)}, got {jacobian!r}")
        self.model = model
        self.dt = float(dt)
        nq, ns, nx = model.nq, model.n_stim, model.nx
        self.nq, self.nx, self.nz = nq, nx, nx + nq
        self._sl = model.slices()
        self.substeps = substeps
        self.jacobian_mode = (
            ("exact" if self.substeps == 1 else "averaged") if jacobian == "auto" else jacobian
        )

        q_std_v = _positive_std("q_std", q_std, nq)
        qd_std_v = _positive_std("qd_std", qd_std, nq)
        self.R = np.diag(np.concatenate([q_std_v, qd_std_v]) ** 2)
        rate = np.zeros(self.nz)
        rate[self._sl["q"]] = _non_negative_std("process_std_q", process_std_q, nq)
        rate[self._sl["qd"]] = _non_negative_std("process_std_qd", process_std_qd, nq)
        rate[self._sl["a"]] = _non_negative_std("process_std_a", process_std_a, ns)
        if "fit" in self._sl:
            rate[self._sl["fit"]] = _non_negative_std("process_std_fit", process_std_fit, ns)
        rate[nx:] = _non_negative_std("disturbance_std", disturbance_std, nq)
        self.Q = np.diag(rate**2 * self.dt)
        d0 = _positive_std("initial_disturbance_std", initial_disturbance_std, nq)
        prior = np.zeros(self.nz)
        prior[self._sl["q"]] = q_std_v
        prior[self._sl["qd"]] = qd_std_v
        prior[self._sl["a"]] = 0.05
        if "fit" in self._sl:
            prior[self._sl["fit"]] = 0.05
        prior[nx:] = d0
        self._P0_default = np.diag(prior**2)

        self._a_vol = np.zeros(ns)
        self._a_std = _positive_std("activation_std", activation_std, ns)
        if strength_scale is None:
            self._dstrength = np.zeros(ns)
        else:
            self._dstrength = model.parameters(strength_scale=strength_scale)[:ns]
        self.H = np.zeros((2 * nq, self.nz))
        self.H[:, : 2 * nq] = np.eye(2 * nq)
        self._z_min, self._z_max = self._bounds(q_min, q_max, rom_margin_rad)
        # The variance of q, qd uniform over their bounds: what a hold knows.
        self._hold_var = (self._z_max - self._z_min)[: 2 * nq] ** 2 / 12.0
        if coast_s is None:
            self.coast_samples: int | None = None
            self._hold_decay = 1.0
        else:
            coast_s = positive(coast_s, "coast_s", "s")
            self.coast_samples = math.ceil(coast_s / self.dt - 1e-9)
            self._hold_decay = math.exp(-self.dt / coast_s)
        self._gap = 0
        if volitional_hold_s is None:
            self.volitional_hold_samples: int | None = None
        else:
            hold = positive(volitional_hold_s, "volitional_hold_s", "s")
            self.volitional_hold_samples = max(1, math.ceil(hold / self.dt - 1e-9))
        self._vol_age = 0
        self.transition = self._build_transition()
        self.transition_status = "vm"
        self._call = BufferedFunction(self.transition)
        self._compile_if_slow()
        self._eye = np.eye(self.nz)
        self.reset(model.state())
        self.build_time_s = time.perf_counter() - t0

    @classmethod
    def from_problem(
        cls,
        problem: Problem,
        *,
        model: LegModel | None = None,
        q_std: float | np.ndarray | None = None,
        qd_std: float | np.ndarray | None = None,
        **kwargs: object,
    ) -> DisturbanceEKF:
        """The filter for a problem: its model (or ``model``, e.g. a controller's
        :attr:`~emsmpc.controllers.receding.RecedingHorizonController.response`, the same
        leg with another recruitment curve) and dt, the substeps of
        :func:`~emsmpc.ocp.integrators.default_substeps` (stiffness along the reference),
        and the sensor noise ``q_std`` (rad) and ``qd_std`` (rad/s) the measurements carry
        (default :data:`NOMINAL_SENSOR_NOISE_DEG`); keywords override the rest."""
        q_deg, qd_deg = NOMINAL_SENSOR_NOISE_DEG
        kwargs.setdefault("substeps", default_substeps(problem))
        kwargs.setdefault("q_min", problem.q_min)
        kwargs.setdefault("q_max", problem.q_max)
        ekf = cls(problem.model if model is None else model, problem.dt,
                  q_std=math.radians(q_deg) if q_std is None else q_std,
                  qd_std=math.radians(qd_deg) if qd_std is None else qd_std, **kwargs)
        ekf.reset(problem.x0)
        return ekf

    # -- construction ------------------------------------------------------------------

    def _bounds(self, q_min: np.ndarray | None, q_max: np.ndarray | None,
                margin: float) -> tuple[np.ndarray, np.ndarray]:
        """(z_min, z_max) (nz,): q in [q_min - margin, q_max + margin], |qd| and |d| by
        :func:`speed_bounds` and :func:`disturbance_bounds`, a and fit in [0, 1]."""
        m, nq = self.model, self.nq
        margin = number(margin, "rom_margin_rad", "rad", low=0.0, low_open=False)
        lo = m.x_min[:nq] if q_min is None else np.asarray(q_min, dtype=float).ravel()
        hi = m.x_max[:nq] if q_max is None else np.asarray(q_max, dtype=float).ravel()
        if (lo.shape != (nq,) or hi.shape != (nq,) or not np.all(np.isfinite(lo))
                or not np.all(np.isfinite(hi)) or not np.all(lo < hi)):
            raise ConfigError(f"q_min, q_max must be {nq} finite angles (rad) with q_min "
                              f"< q_max ({m.free_joints}), got {q_min!r}, {q_max!r}")
        speed, torque = speed_bounds(m), disturbance_bounds(m)
        z_min = np.concatenate([lo - margin, -speed, m.x_min[2 * nq :], -torque])
        z_max = np.concatenate([hi + margin, speed, m.x_max[2 * nq :], torque])
        return z_min, z_max

    @property
    def z_min(self) -> np.ndarray:
        """(nz,) lower bounds of [q rad, qd rad/s, a, (fit), d N m] (module docstring)."""
        return self._z_min.copy()

    @property
    def z_max(self) -> np.ndarray:
        """(nz,) upper bounds of [x; d]."""
        return self._z_max.copy()

    def _build_transition(self) -> ca.Function:
        """(z, U (nu, 2), s) -> z_next and A (or the two Jacobians): column 0 of U held
        over the first ``delay_fraction`` of the sample, column 1 over the rest (the
        same column twice for an input held over the whole sample)."""
        m, M, f = self.model, self.substeps, self.delay_fraction
        nx = m.nx
        z = ca.MX.sym("z", self.nz)
        U = ca.MX.sym("U", m.nu, 2)
        # s = [dstrength (n_stim), a_vol (n_stim)]: the parameters the filter is told.
        ns = m.n_stim
        s = ca.MX.sym("s", 2 * ns)
        p = ca.vertcat(s[:ns], z[nx:], s[ns:])
        fs = ca.MX.sym("f")
        if self.variable_delay:
            xk = segment_rk4(m, 2, M)(z[:nx], U, ca.vertcat(fs * self.dt, (1 - fs) * self.dt),
                                      p)
        elif f > 0:
            xk = piecewise_rk4(m, [f * self.dt, (1 - f) * self.dt], self.dt / M)(z[:nx], U, p)
        else:
            step = rk4(m, self.dt / M, 1)
            xk = z[:nx]
            for _ in range(M):
                xk = step(xk, U[:, 1], p)
        z_next = ca.vertcat(xk, z[nx:])
        # The fraction is an input only when it varies (the fixed case keeps its
        # signature and its cost).
        ins, names = ([z, U, s, fs], ["z", "U", "s", "f"]) if self.variable_delay else (
            [z, U, s], ["z", "U", "s"])
        if self.jacobian_mode == "exact":
            return ca.Function(
                "ekf_transition", ins, [z_next, ca.densify(ca.jacobian(z_next, z))],
                names, ["z_next", "A"],
            )
        zs, us, ss = (ca.SX.sym("z", self.nz), ca.SX.sym("u", m.nu),
                      ca.SX.sym("s", 2 * ns))
        zdot = ca.vertcat(m.ode(zs[:nx], us, ca.vertcat(ss[:ns], zs[nx:], ss[ns:])),
                          ca.SX.zeros(self.nq))
        jac = ca.Function("ekf_jc", [zs, us, ss], [ca.jacobian(zdot, zs)])
        return ca.Function(
            "ekf_transition", ins,
            [z_next, ca.densify(jac(z, U[:, 0], s)), ca.densify(jac(z_next, U[:, 1], s))],
            names, ["z_next", "J_start", "J_end"],
        )

    def _compile_if_slow(self) -> None:
        """Replace the transition by generated C (compiled once per machine and cached,
        :mod:`emsmpc.codegen`) when CasADi's VM takes longer than
        :data:`COMPILE_ABOVE_S` for one evaluation. It is in every sample's
        measurement-to-command path: on L5 (30 RK4 substeps of 20 states) 1.3 ms in the VM
        against 0.38 ms compiled (4 s of gcc, once); K1's stays in the VM."""
        f = self.transition
        args = [np.zeros(f.size_in(i)) for i in range(f.n_in())]
        args[0] = np.concatenate([self.model.state(), np.zeros(self.nq)])
        t0 = time.perf_counter()
        for _ in range(3):
            f(*args)
        if (time.perf_counter() - t0) / 3 <= COMPILE_ABOVE_S:
            return
        c = compiled(f)
        self.transition, self.transition_status = c.function, c.status
        self._call = BufferedFunction(self.transition)

    # -- state -------------------------------------------------------------------------

    def reset(
        self,
        x0: np.ndarray,
        d0: np.ndarray | None = None,
        P0: np.ndarray | None = None,
    ) -> None:
        """Start from x0 (nx,), d0 (nq,) N m (default 0) and P0 ((nz, nz) or its (nz,)
        diagonal; default from the sensor stds, 0.05 on a and fit and
        initial_disturbance_std on d). The initial state is the constructor's in every
        other respect: no volitional activation (a_vol = 0), no gap."""
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.shape != (self.nx,) or not np.all(np.isfinite(x0)):
            raise ConfigError(
                f"x0 must be {self.nx} finite numbers ({self.model.x_names}), got {x0!r}"
            )
        d = np.zeros(self.nq) if d0 is None else np.asarray(d0, dtype=float).ravel()
        if d.shape != (self.nq,) or not np.all(np.isfinite(d)):
            raise ConfigError(f"d0 must be {self.nq} finite torques (N m), got {d0!r}")
        if P0 is None:
            P = self._P0_default.copy()
        else:
            P = np.asarray(P0, dtype=float)
            if P.shape == (self.nz,):
                P = np.diag(P)
            if P.shape != (self.nz, self.nz) or not np.all(np.isfinite(P)):
                raise ConfigError(
                    f"P0 must be ({self.nz}, {self.nz}) or ({self.nz},) finite, got {P.shape}"
                )
            P = 0.5 * (P + P.T)
        self._z = np.clip(np.concatenate([x0, d]), self._z_min, self._z_max)
        self._P = P
        self._gap = 0
        self._a_vol = np.zeros(self.model.n_stim)
        self._vol_age = 0

    @property
    def x(self) -> np.ndarray:
        """(nx,) the current state estimate."""
        return self._z[: self.nx].copy()

    @property
    def d(self) -> np.ndarray:
        """(nq,) N m, the current disturbance estimate."""
        return self._z[self.nx :].copy()

    @property
    def p(self) -> np.ndarray:
        """(np_,) the model's parameter vector with the disturbance estimate and the
        volitional activation the filter was told (:meth:`set_volitional`)."""
        return np.concatenate([self._dstrength, self._z[self.nx :], self._a_vol])

    @property
    def a_vol(self) -> np.ndarray:
        """(n_stim,) the volitional activation per group the prediction adds."""
        return self._a_vol.copy()

    def set_volitional(self, a_vol: np.ndarray | None) -> None:
        """The person's own activation per stimulated group (n_stim,), e.g. from EMG,
        added to the stimulated one from the next prediction on; None or NaN entries:
        0 (no volitional activity assumed). Values are clipped to [0, 1]. Without a newer
        value it is used for :attr:`volitional_hold_samples` predictions, then cleared
        to 0 (:data:`VOLITIONAL_HOLD_S`)."""
        self._vol_age = 0
        if a_vol is None:
            self._a_vol = np.zeros(self.model.n_stim)
            return
        v = np.asarray(a_vol, dtype=float).ravel()
        if v.shape != (self.model.n_stim,):
            raise ConfigError(f"a_vol must have {self.model.n_stim} entries "
                              f"({self.model.stimulated}), got shape {v.shape}")
        self._a_vol = np.clip(np.nan_to_num(v, nan=0.0), 0.0, 1.0)

    @property
    def P(self) -> np.ndarray:
        """(nz, nz) the current covariance of [x; d]."""
        return self._P.copy()

    @property
    def gap_samples(self) -> int:
        """Consecutive samples without a correction so far (0 after a correction)."""
        return self._gap

    def _holds_next(self) -> bool:
        """Whether the next sample without a correction holds the estimate (the gap,
        that sample included, outlasts the coast)."""
        return self.coast_samples is not None and self._gap + 1 > self.coast_samples

    # -- filtering ---------------------------------------------------------------------

    def predict_only(self, u_applied: np.ndarray,
                     delay_fraction: float | None = None) -> EstimateResult:
        """Advance one sample with the applied intensities (nu,) (or (2, nu), see
        :meth:`update`), without correction."""
        t0 = time.perf_counter()
        held = self._holds_next()
        message = self._predict(u_applied, delay_fraction, hold=held)
        self._age_volitional()
        self._gap += 1
        return self._result(False, "predict_only", t0, message=message, held=held)

    def update(
        self, u_applied: np.ndarray | None, measurement: Measurement,
        delay_fraction: float | None = None,
    ) -> EstimateResult:
        """Predict one sample with ``u_applied`` (the intensities held since the last
        estimate; None = no time has passed, correction only), then correct with the
        measurement of q, qd taken at the end of that sample. An invalid measurement
        (not finite, wrong shape) is skipped: the result says ``corrected=False``.
        ``delay_fraction`` (filters built with ``variable_delay``; default the
        constructor's) is the part of the sample the older command of a (2, nu)
        u_applied acted. The first correction after a gap is a re-entry
        (module docstring): the result's ``event``."""
        t0 = time.perf_counter()
        gap = self._gap
        held = u_applied is not None and self._holds_next()
        message = "" if u_applied is None else self._predict(u_applied, delay_fraction,
                                                             hold=held)
        if u_applied is not None:
            self._age_volitional()
        t_meas = float(getattr(measurement, "t", math.nan))
        y = self._measurement_vector(measurement)
        if y is None:
            text = "measurement not finite or of the wrong shape; predicted only"
            return self._uncorrected("invalid_measurement", t0, t_meas,
                                     _join(message, text), held)
        if gap > 0 and self.coast_samples is not None and gap >= self.coast_samples:
            # The gap held the estimate (or this sample's prediction did).
            return self._reinitialise(y, gap, t0, t_meas, message)
        H, z, P, R = self.H, self._z, self._P, self.R
        rows = self._evoked_rows(measurement)
        if rows is not None:
            # EMG's evoked activation measures the stimulated activation states directly.
            idx, values = rows
            a0 = self._sl["a"].start
            H = np.vstack([H, self._eye[a0 + idx]])
            y = np.concatenate([y, values])
            R = np.diag(np.concatenate([np.diag(R), self._a_std[idx] ** 2]))
        innovation = y - H @ z
        S = H @ P @ H.T + R
        try:
            PHt = P @ H.T
            K = np.linalg.solve(S, PHt.T).T
            nis = float(innovation @ np.linalg.solve(S, innovation))
        except np.linalg.LinAlgError:
            return self._uncorrected(
                "singular_innovation", t0, t_meas,
                _join(message, "innovation covariance singular; predicted only"), held,
            )
        z_new = z + K @ innovation
        IKH = self._eye - K @ H
        P_new = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form
        if not (np.all(np.isfinite(z_new)) and np.all(np.isfinite(P_new))):
            return self._uncorrected(
                "correction_failed", t0, t_meas,
                _join(message, "correction not finite; predicted only"), held,
            )
        self._z = np.clip(z_new, self._z_min, self._z_max)
        self._P = 0.5 * (P_new + P_new.T)
        self._gap = 0
        event = None
        if gap > 0:
            event = Event.REENTRY
            message = _join(message, f"re-entry after {gap} sample{'s' if gap > 1 else ''}"
                                     " without a correction: corrected the prediction")
        return self._result(True, None, t0, t_meas, message, innovation[: 2 * self.nq], nis,
                            gap_samples=gap, event=event)

    def _uncorrected(self, reason: str, t0: float, t_meas: float, message: str,
                     held: bool) -> EstimateResult:
        """The result of an update that could not correct: one more gap sample."""
        self._gap += 1
        return self._result(False, reason, t0, t_meas, message, held=held)

    def _reinitialise(self, y: np.ndarray, gap: int, t0: float, t_meas: float,
                      message: str) -> EstimateResult:
        """Re-entry after a held gap: q, qd from the measurement y (2 nq,) (within the
        bounds), their covariance R's and their cross-covariances zero; d, a and fit
        keep their estimates. An evoked activation in the measurement is not used in
        this sample."""
        n = 2 * self.nq
        innovation = y - self._z[:n]
        self._z[:n] = np.clip(y, self._z_min[:n], self._z_max[:n])
        self._P[:n, :] = 0.0
        self._P[:, :n] = 0.0
        self._P[:n, :n] = self.R
        self._gap = 0
        text = (f"re-entry after {gap} samples ({gap * self.dt:.2f} s) without a correction:"
                " the estimate was held; q, qd re-initialised from the measurement")
        return self._result(True, None, t0, t_meas, _join(message, text), innovation,
                            gap_samples=gap, event=Event.REENTRY, reinitialised=True)

    def _predict(self, u_applied: np.ndarray, delay_fraction: float | None = None,
                 hold: bool = False) -> str:
        """One prediction step; returns a note when something was sanitised. ``hold``:
        keep q, let qd decay, and take only the activations and fitness from the model
        (a gap longer than the coast; module docstring)."""
        m = self.model
        message = ""
        u = np.asarray(u_applied, dtype=float)
        if u.shape == (m.nu,):
            u = np.stack([u, u])
        if u.shape != (2, m.nu):
            raise ConfigError(f"u_applied must have {m.nu} entries ({m.u_names}), or (2, "
                              f"{m.nu}) for the two parts of a delayed sample, got {u.shape}")
        if not np.all(np.isfinite(u)) or np.any((u < 0) | (u > 1)):
            message = "u_applied outside [0, 1] or not finite: clipped, NaN taken as 0"
            u = np.clip(np.nan_to_num(u, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
        if self.variable_delay:
            f = self.delay_fraction if delay_fraction is None else float(delay_fraction)
            out = self._call(self._z, u.T, self._known(), f)
        elif delay_fraction is not None and abs(delay_fraction - self.delay_fraction) > 1e-9:
            raise ConfigError(f"this filter was built for delay_fraction "
                              f"{self.delay_fraction:g}; build it with variable_delay=True")
        else:
            out = self._call(self._z, u.T, self._known())
        nz = self.nz
        z_next = out[0].copy()
        if self.jacobian_mode == "exact":
            A = out[1].reshape(nz, nz, order="F")
        else:
            A = self._averaged_transition(out[1].reshape(nz, nz, order="F"),
                                          out[2].reshape(nz, nz, order="F"))
        P_next = A @ self._P @ A.T + self.Q
        if hold:
            n = self.nq
            z_next[:n] = self._z[:n]
            z_next[n : 2 * n] = self._hold_decay * self._z[n : 2 * n]
            var = np.maximum(np.diag(self._P)[: 2 * n], self._hold_var)
            P_next[: 2 * n, :] = 0.0
            P_next[:, : 2 * n] = 0.0
            P_next[: 2 * n, : 2 * n] = np.diag(var)
            message = _join(message, "estimate held (gap longer than the coast)")
        if not (np.all(np.isfinite(z_next)) and np.all(np.isfinite(P_next))):
            # Keep the last estimate and widen its uncertainty rather than propagate NaN.
            self._P = self._P + self.Q
            return _join(message, "prediction not finite: kept the previous estimate")
        self._z = np.clip(z_next, self._z_min, self._z_max)
        self._P = 0.5 * (P_next + P_next.T)
        return message

    def _age_volitional(self) -> None:
        """One prediction used the volitional activation: clear it once it has been
        used for :attr:`volitional_hold_samples` predictions without a newer one."""
        self._vol_age += 1
        n = self.volitional_hold_samples
        if n is not None and self._vol_age >= n and np.any(self._a_vol):
            self._a_vol = np.zeros(self.model.n_stim)

    def _known(self) -> np.ndarray:
        """[dstrength, a_vol]: the transition's parameter input s."""
        return np.concatenate([self._dstrength, self._a_vol])

    def _averaged_transition(self, J0: np.ndarray, J1: np.ndarray) -> np.ndarray:
        """R(h J)^M: RK4's own transition matrix for the averaged Jacobian."""
        W = (0.5 * self.dt / self.substeps) * (J0 + J1)
        W2 = W @ W
        R = self._eye + W + W2 @ (0.5 * self._eye + W / 6.0 + W2 / 24.0)
        return np.linalg.matrix_power(R, self.substeps)

    def _evoked_rows(self, measurement: Measurement) -> tuple[np.ndarray, np.ndarray] | None:
        """(group indices, values) of the finite entries of ``measurement.evoked`` (the
        stimulated activation per group from EMG's M-waves), or None."""
        ev = getattr(measurement, "evoked", None)
        if ev is None:
            return None
        try:
            ev = np.asarray(ev, dtype=float).ravel()
        except (TypeError, ValueError):  # not numbers: no evoked rows
            return None
        if ev.shape != (self.model.n_stim,):
            return None
        idx = np.flatnonzero(np.isfinite(ev))
        return (idx, np.clip(ev[idx], 0.0, 1.0)) if idx.size else None

    def _measurement_vector(self, measurement: Measurement) -> np.ndarray | None:
        try:
            q = np.asarray(measurement.q, dtype=float).ravel()
            qd = np.asarray(measurement.qd, dtype=float).ravel()
        except (AttributeError, TypeError, ValueError):
            return None
        if q.shape != (self.nq,) or qd.shape != (self.nq,):
            return None
        y = np.concatenate([q, qd])
        return y if np.all(np.isfinite(y)) else None

    def _result(
        self,
        corrected: bool,
        reason: str | None,
        t0: float,
        t: float = math.nan,
        message: str = "",
        innovation: np.ndarray | None = None,
        nis: float = math.nan,
        *,
        gap_samples: int | None = None,
        held: bool = False,
        event: Event | None = None,
        reinitialised: bool = False,
    ) -> EstimateResult:
        return EstimateResult(
            x_hat=self.x,
            d_hat=self.d,
            p_hat=self.p,
            innovation=(
                np.full(2 * self.nq, np.nan) if innovation is None else innovation.copy()
            ),
            covariance_diag=np.diag(self._P).copy(),
            corrected=corrected,
            reason=reason,
            nis=nis,
            t=t,
            time_s=time.perf_counter() - t0,
            message=message,
            gap_samples=self._gap if gap_samples is None else gap_samples,
            held=held,
            event=event,
            reinitialised=reinitialised,
        )


def _join(a: str, b: str) -> str:
    return f"{a}; {b}" if a else b
