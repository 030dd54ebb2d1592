"""The MPC loop end to end: the recruitment drive, condensing, RTI against converged
NMPC and finite differences, closed-loop tracking bounds, and faults injected in the loop."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import ClassVar

import numpy as np
import pytest

from emsmpc.controllers.base import FallbackReason, Measurement, Status
from emsmpc.controllers.nmpc import NmpcController, solver_for
from emsmpc.controllers.receding import Plan
from emsmpc.controllers.rti import RtiController
from emsmpc.errors import ConfigError
from emsmpc.ocp import problems
from emsmpc.ocp.solvers import IpoptOptions
from emsmpc.sim.closed_loop import closed_loop
from emsmpc.sim.plant import Plant
from emsmpc.sim.scenario import IMU_NOISE

RELAXED = 2.0  # s: a deadline no solve misses, so the figures do not depend on machine load
TIGHT_OSQP = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200000}


# ------------------------------------------------------------------ recruitment drive


def test_recruitment_drive_predicts_the_motion_of_the_stimulation_it_maps_to(k1):
    m = k1.model
    direct = m.variant(recruitment="direct")
    rng = np.random.default_rng(0)
    for _ in range(20):
        u = rng.uniform(0.0, 1.0, m.nu)
        x = m.state(q=rng.uniform(k1.q_min, k1.q_max), qd=rng.normal(0, 1, m.nq),
                    a=rng.uniform(0, 1, m.n_stim))
        r = m.recruited(u)
        np.testing.assert_allclose(m.recruited(m.stimulation_for(r)), r, atol=1e-6)
        np.testing.assert_allclose(np.asarray(direct.ode(x=x, u=r)["xdot"]),
                                   np.asarray(m.ode(x=x, u=u)["xdot"]), rtol=1e-12, atol=1e-12)
    # the inverse is monotone and exact at the ends
    r = np.linspace(0, 1, 101)[:, None].repeat(m.nu, 1)
    u = m.stimulation_for(r)
    assert np.all(np.diff(u, axis=0) > 0) and np.all(u[0] == 0) and np.all(u[-1] == 1)


# --------------------------------------------------------------------- the RTI QP


def test_rti_linearisation_matches_finite_differences(k1):
    rti = RtiController(k1, deadline_s=RELAXED)
    tr = rti.transcription
    rng = np.random.default_rng(1)
    w = rti._w + 0.01 * rng.normal(size=tr.n_w)
    P = tr.parameters(k1.x0, *rti.reference_window(0.3), np.full(k1.model.nu, 0.1))
    lin = rti.qp_problem._lin  # the whole-horizon Function the QP's constants come from
    _, J, grad = lin(w, P)
    J = J.full()
    f = _cost(tr)
    h = 1e-6
    for _ in range(5):
        d = rng.normal(size=tr.n_w)
        g_p = np.asarray(lin(w + h * d, P)[0]).ravel()
        g_m = np.asarray(lin(w - h * d, P)[0]).ravel()
        np.testing.assert_allclose(J @ d, (g_p - g_m) / (2 * h), rtol=1e-5, atol=1e-6)
        fd = (f(w + h * d, P) - f(w - h * d, P)) / (2 * h)
        assert float(np.asarray(grad).ravel() @ d) == pytest.approx(float(fd), rel=1e-5)
        # the cost is quadratic, so the constant Gauss-Newton Hessian is exact
        dg = np.asarray(lin(w + h * d, P)[2]).ravel() - np.asarray(grad).ravel()
        H = rti.qp_problem.structure.H  # on the kept variables: all of w for K1 (ms)
        np.testing.assert_allclose(H @ d, dg / h, rtol=1e-4, atol=1e-4)


def _cost(tr):
    import casadi as ca

    F = ca.Function("f", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"]])
    return lambda w, P: float(F(w, P))


def test_rti_first_control_matches_converged_nmpc_on_a_nominal_k1_state(k1):
    """One Gauss-Newton QP from the optimum at the nominal start, for a state 2 deg and
    0.1 rad/s away, against Ipopt converged at that state: the first controls agree to
    0.005 of u (measured 0.0009; a stimulator's 1 mA step is 0.0077). The difference is
    the QP's linearisation error, second order in the step."""
    rti = RtiController(k1, deadline_s=RELAXED, osqp_settings=TIGHT_OSQP)
    nmpc = NmpcController(k1, solver=IpoptOptions(expand=True, tol=1e-10), deadline_s=RELAXED)
    x = k1.x0.copy()
    x[0] -= np.radians(2.0)
    x[1] = -0.1
    r_prev = np.zeros(k1.model.nu)
    p = k1.model.p_nominal
    u_rti = rti.to_stimulation(rti._plan(0.0, x, p, r_prev).u[0])
    plan = nmpc._plan(0.0, x, p, r_prev)
    assert plan.success
    u_nmpc = nmpc.to_stimulation(plan.u[0])
    np.testing.assert_allclose(u_rti, u_nmpc, atol=0.005)
    assert np.abs(u_nmpc).max() > 0.05  # the state offset needs a real correction


def test_hpipm_and_osqp_give_the_same_rti_step(k1):
    """The same K1 QP (2 deg off the nominal start) by OSQP and by HPIPM's Riccati
    recursion through CasADi: measured 2.4e-6 apart over the horizon."""
    x = k1.x0.copy()
    x[0] -= np.radians(2.0)
    args = (0.0, x, k1.model.p_nominal, np.zeros(k1.model.nu))
    plans = [RtiController(k1, qp=qp, deadline_s=RELAXED, osqp_settings=TIGHT_OSQP)._plan(*args)
             for qp in ("osqp", "hpipm")]
    assert all(p.success for p in plans)
    np.testing.assert_allclose(plans[1].u, plans[0].u, atol=1e-5)
    assert plans[0].u[0].max() > 0.1  # a real correction, not the zero step


def test_hpipm_is_refused_for_the_condensed_collocation_qp(l5):
    with pytest.raises(ConfigError, match="hpipm"):
        RtiController(problems.l5(N=2), qp="hpipm")


# ---------------------------------------------------------------- closed-loop tracking


@pytest.mark.slow
def test_k1_rti_offset_free_tracks_below_1_5_deg_over_20_s_and_what_the_estimate_buys(k1):
    """Reference-problems closed loop: plant 20 % weaker, piecewise recruitment, fatigue,
    nominal noise (0.5 deg, 5 deg/s). Measured: 0.63 deg with the disturbance estimate,
    4.59 deg without it (a steady lag)."""
    with_d = closed_loop(k1, RtiController(k1, deadline_s=RELAXED), duration=20.0).metrics
    plain = RtiController(k1, deadline_s=RELAXED, offset_free=False)
    without = closed_loop(k1, plain, duration=20.0).metrics
    assert with_d["rmse_deg"]["knee_flexion"] < 1.5, with_d["rmse_deg"]
    assert without["rmse_deg"]["knee_flexion"] > 2.0 * with_d["rmse_deg"]["knee_flexion"]
    assert with_d["fallbacks"] == {}


@pytest.mark.slow
def test_k1_rti_imu_noise_case(k1):
    """IMU-realistic sensing (the problem's IMU noise case: noise, drifting bias, a 25 ms
    plant delay the controller compensates, its estimator told the noise): measured 1.84
    deg over 20 s, no fallbacks."""
    ctrl = RtiController(k1, deadline_s=RELAXED, delay_s=IMU_NOISE.delay_s,
                         sensor_std=(IMU_NOISE.q_std, IMU_NOISE.qd_std))
    trace = closed_loop(k1, ctrl, duration=20.0, noise="imu")
    assert trace.metrics["rmse_deg"]["knee_flexion"] < 2.5, trace.metrics["rmse_deg"]


@pytest.mark.slow
def test_l5_rti_tracks_every_joint_below_2_5_deg(l5):
    """L5 over 10 s (two repetitions of the exercise), offset-free RTI on the condensed
    Radau QP. Measured (deg): hip rotation 0.49, abduction 0.81, flexion 0.22, knee
    0.54, ankle 0.53."""
    trace = closed_loop(l5, RtiController(l5, deadline_s=RELAXED), duration=10.0)
    rmse = trace.metrics["rmse_deg"]
    assert all(v < 2.5 for v in rmse.values()), rmse
    assert trace.metrics["fallbacks"].get("solver_failed", 0) <= 5


# ------------------------------------------------------------------ fault injection


class _FaultyPlant(Plant):
    """The test plant whose sensor misbehaves on scheduled samples."""

    def __init__(self, base: Plant, faults: dict[int, str]) -> None:
        self.__dict__.update(base.__dict__)
        self._faults, self._k, self._last = faults, 0, None

    def measure(self) -> Measurement:
        meas = super().measure()
        kind = self._faults.get(self._k)
        self._k += 1
        if kind == "nan":
            meas = replace(meas, q=np.full_like(meas.q, np.nan))
        elif kind == "inf":
            meas = replace(meas, qd=np.full_like(meas.qd, np.inf))
        elif kind == "frozen":
            meas = self._last  # the same reading, its old time stamp
        else:
            self._last = meas
        return meas


class _Sabotaged(RtiController):
    """RTI that fails or is late on scheduled samples."""

    schedule: ClassVar[dict[int, str]] = {}

    def _plan(self, t, x_hat, p_hat, u_prev):
        kind = self.schedule.get(round(t / self.problem.dt))
        if kind == "fail":
            return Plan(np.zeros((self.N, self.problem.model.nu)), False, "forced failure")
        plan = super()._plan(t, x_hat, p_hat, u_prev)
        if kind == "late":
            time.sleep(self.deadline_s * 1.5)
        return plan


class _Jump:
    """K1's reference with a 40 deg jump at 1 s (a reference file with a glitch)."""

    def __init__(self, base):
        self.base, self.period = base, getattr(base, "period", None)

    def __call__(self, t):
        q, qd, qdd = self.base(t)
        q = q - np.radians(40.0) * (np.asarray(t) >= 1.0)[:, None]
        return np.clip(q, 0.05, None), qd, qdd


def test_faults_in_the_loop_give_bounded_named_fallbacks_and_the_loop_goes_on(k1):
    pb = replace(k1, reference=_Jump(k1.reference))
    faults = {20: "nan", 21: "nan", 30: "inf", **{k: "frozen" for k in range(40, 46)}}
    plant = _FaultyPlant(Plant.from_problem(pb), faults)
    ctrl = _Sabotaged(pb, deadline_s=0.1)
    ctrl.schedule = {60: "fail", 61: "fail", 70: "late", 80: "fail"}
    trace = closed_loop(pb, ctrl, plant=plant, duration=2.0)
    u, lim = trace.u, ctrl.safety.limits
    assert len(trace.status) == 100  # the loop never stopped
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0
    assert np.all(np.diff(u, axis=0) <= lim.du_max + 1e-12)
    fb = trace.fallback
    assert fb[20] == fb[21] == fb[30] == FallbackReason.INVALID_MEASUREMENT.value
    # a frozen reading is used while fresh, then rejected as stale
    assert all(fb[k] == FallbackReason.STALE_MEASUREMENT.value for k in range(43, 46))
    assert fb[60] == fb[61] == fb[80] == FallbackReason.SOLVER_FAILED.value
    assert fb[70] == FallbackReason.DEADLINE_MISSED.value
    assert trace.status[60] == Status.FALLBACK_SHIFTED.value  # the previous plan, shifted
    assert all(trace.status[k] == Status.FALLBACK_RAMP.value for k in (20, 21, 30, 43, 44, 45))
    assert np.all(u[21] <= u[19] + 1e-12)  # ramping never raises u
    assert trace.status[-1] == Status.OK.value  # recovered
    assert trace.metrics["rmse_deg"]["knee_flexion"] < 15.0  # including the 40 deg jump


# ------------------------------------------------------------------ configuration


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: RtiController(problems.k1(N=0)), "N must be"),
        (lambda: RtiController(problems.k1(Wq=-1.0)), "Wq must be"),
        (lambda: RtiController(problems.k1(), deadline_s=0.0), "deadline_s"),
        (lambda: RtiController(problems.k1(), deadline_s=-0.02), "deadline_s"),
        (lambda: RtiController(problems.k1(), qp="no-such-solver"), "qp must be"),
        (lambda: RtiController(problems.k1(), drive="torque"), "drive must be"),
    ],
)
def test_invalid_controller_settings_raise_clear_errors(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


def test_nmpc_default_solver_is_gauss_newton_sqp_for_both_schemes():
    """By measurement (mpc_step.md): the SQP on the RTI QP is several times faster per
    step than fatrop (K1) and Ipopt (L5); the interior-point solvers stay selectable."""
    assert NmpcController(problems.k1(N=3), deadline_s=RELAXED).solver.name == "gn"
    assert NmpcController(problems.l5(N=2), deadline_s=RELAXED).solver.name == "gn"
    ip = NmpcController(problems.k1(N=3), solver=solver_for("ipopt"), deadline_s=RELAXED)
    assert ip.solver.name == "ipopt" and ip.name == "nmpc-ipopt"
