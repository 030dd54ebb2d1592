"""Issue 30, findings 4, 7 and 8 on the controller side: reset returns a controller to
the state of a freshly built one; the volitional activation does not outlive its EMG;
bad inputs and a failed first plan are named, never raised; and the three safety
mutants that survived every test (the RoM guard only on OK, no prediction on a rejected
sample, the estimator fed the request instead of what was sent) are each killed here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emsmpc.controllers.base import FallbackReason, Measurement, Status
from emsmpc.controllers.estimation import VOLITIONAL_HOLD_S, DisturbanceEKF
from emsmpc.controllers.receding import Plan
from emsmpc.controllers.rti import RtiController
from emsmpc.ocp.references import rest_move

RELAXED = 2.0  # s: a deadline no solve misses, so nothing here depends on machine load


@pytest.fixture(scope="module")
def pair(k1):
    """Two K1 RTI controllers built alike: one to drive, one never stepped."""
    return RtiController(k1, deadline_s=RELAXED), RtiController(k1, deadline_s=RELAXED)


def _meas(k1, t, q=None, **kw):
    q = k1.x0[:1] if q is None else q
    return Measurement(t, np.asarray(q, float), np.zeros(1), **kw)


def _observable(ctrl) -> dict:
    est = ctrl.estimator
    return {
        "x": est.x, "p": est.p, "P": est.P, "a_vol": est.a_vol, "d": est.d,
        "gap": est.gap_samples, "u_last": ctrl.u_last, "sent": np.array(list(ctrl._sent)),
        "felt": ctrl.felt(), "fallback": ctrl._fallback,
        "q_ref": ctrl.reference_window(0.4)[0], "qd_ref": ctrl.reference_window(0.4)[1],
        "delay": ctrl.delay_estimate_s, "info": ctrl.info,
        "comfort_on": None if ctrl.comfort is None else ctrl.comfort.on.copy(),
        "comfort_idle": None if ctrl.comfort is None else ctrl.comfort._idle.copy(),
        "trajectory": ctrl.trajectory, "reset_error": ctrl.last_reset_error,
    }


def test_reset_returns_every_state_to_a_fresh_controllers(k1, pair):
    used, fresh = pair
    dt = k1.dt
    for k in range(6):  # EMG says 0.6 on both groups
        used.step(k * dt, _meas(k1, k * dt, volitional=np.array([0.6, 0.6])))
    assert np.all(used.estimator.a_vol == 0.6)
    q = k1.x0[:1]
    used.retarget(rest_move(k1.model.free_joints, q, np.zeros(1), q - 0.3))
    for k in range(6, 9):  # a gap
        used.step(k * dt, _meas(k1, k * dt, q=[math.nan]))
    for k in range(9, 14):
        used.step(k * dt, _meas(k1, k * dt, q=q - 0.05))
    assert not np.allclose(used.reference_window(0.4)[0], fresh.reference_window(0.4)[0])
    used.reset(k1.x0)
    a, b = _observable(used), _observable(fresh)
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_allclose(a[key], b[key], rtol=1e-7, atol=1e-9, err_msg=key)
        else:
            assert a[key] == b[key], key
    assert np.all(used.estimator.a_vol == 0.0)  # the 0.6 is gone from p as well
    # And from there on it behaves as the fresh one: the same first commands.
    for k in range(3):
        ca = used.step(k * dt, _meas(k1, k * dt))
        cb = fresh.step(k * dt, _meas(k1, k * dt))
        np.testing.assert_allclose(ca.u, cb.u, atol=1e-9)
        assert ca.status is cb.status
    used.reset(k1.x0)
    fresh.reset(k1.x0)


def test_a_volitional_value_is_cleared_once_its_emg_stops(k1):
    ekf = DisturbanceEKF.from_problem(k1)
    n = ekf.volitional_hold_samples
    assert n == round(VOLITIONAL_HOLD_S / k1.dt) == 5
    ekf.set_volitional(np.array([0.6, 0.3]))
    u = np.zeros(2)
    for _ in range(n - 1):  # predictions without a newer value: still used
        ekf.update(u, _meas(k1, 0.0))
        np.testing.assert_array_equal(ekf.a_vol, [0.6, 0.3])
    ekf.predict_only(u)  # the n-th: cleared, in p too
    np.testing.assert_array_equal(ekf.a_vol, [0.0, 0.0])
    np.testing.assert_array_equal(ekf.p[k1.model.volitional_slice()], [0.0, 0.0])
    # A value that keeps coming stays; reset clears it at once.
    for _ in range(3 * n):
        ekf.set_volitional(np.array([0.2, 0.0]))
        ekf.update(u, _meas(k1, 0.0))
    np.testing.assert_array_equal(ekf.a_vol, [0.2, 0.0])
    ekf.reset(k1.x0)
    np.testing.assert_array_equal(ekf.a_vol, [0.0, 0.0])
    # None: held until told otherwise.
    keep = DisturbanceEKF.from_problem(k1, volitional_hold_s=None)
    assert keep.volitional_hold_samples is None
    keep.set_volitional(np.array([0.6, 0.3]))
    for _ in range(3 * n):
        keep.predict_only(u)
    np.testing.assert_array_equal(keep.a_vol, [0.6, 0.3])


def test_the_controller_clears_volitional_after_measurements_without_it(k1, pair):
    ctrl, _ = pair
    ctrl.reset(k1.x0)
    dt = k1.dt
    ctrl.step(0.0, _meas(k1, 0.0, volitional=np.array([0.6, 0.6])))
    n = ctrl.estimator.volitional_hold_samples
    for k in range(1, n):
        ctrl.step(k * dt, _meas(k1, k * dt))
    np.testing.assert_array_equal(ctrl.estimator.a_vol, [0.0, 0.0])
    ctrl.reset(k1.x0)


MALFORMED_JOINTS = [
    ("q missing", dict(q=None)),
    ("q not numbers", dict(q="ninety")),
    ("q not numbers", dict(q=[object()])),
    ("q has 3 entries, expected 1", dict(q=np.zeros(3))),
    ("qd missing", dict(qd=None)),
    ("qd not numbers", dict(qd=["fast"])),
    ("t not a number", dict(t="now")),
]
MALFORMED_EMG = [
    ("volitional not numbers", dict(volitional="high")),
    ("volitional not numbers", dict(volitional=["a", "b"])),
    ("volitional has 3 entries, expected 2", dict(volitional=np.ones(3))),
    ("evoked not numbers", dict(evoked={"a": 1})),
]


def _raw(k1, **fields):
    base = dict(t=0.0, q=k1.x0[:1].copy(), qd=np.zeros(1), volitional=None, evoked=None)
    base.update(fields)
    return Measurement(**base)


@pytest.mark.parametrize("what, fields", MALFORMED_JOINTS)
def test_an_unreadable_joint_measurement_is_a_named_fallback(k1, pair, what, fields):
    ctrl, _ = pair
    ctrl.reset(k1.x0)
    cmd = ctrl.step(0.0, _raw(k1, **fields))
    assert cmd.status is Status.FALLBACK_RAMP
    assert cmd.fallback_reason is FallbackReason.INVALID_MEASUREMENT
    assert f"invalid_measurement ({what})" in cmd.message
    assert np.all(cmd.u == 0.0) and ctrl.estimator.gap_samples == 1


@pytest.mark.parametrize("what, fields", MALFORMED_EMG)
def test_an_unreadable_emg_field_is_ignored_and_named(k1, pair, what, fields):
    ctrl, _ = pair
    ctrl.reset(k1.x0)
    cmd = ctrl.step(0.0, _raw(k1, **fields))
    assert cmd.status is Status.OK and cmd.fallback_reason is None
    assert f"{what}: ignored" in cmd.message
    assert ctrl.estimator.gap_samples == 0 and np.all(ctrl.estimator.a_vol == 0.0)


def test_a_failed_first_plan_is_recorded_and_named_in_the_first_step(k1):
    ctrl = RtiController(k1, deadline_s=RELAXED)
    assert ctrl.last_reset_error is None and ctrl.trajectory is not None

    def boom(x0):
        raise RuntimeError("initial NLP exploded\nsecond line")

    ctrl._initialise = boom
    ctrl.reset(k1.x0)  # never raises
    assert ctrl.last_reset_error == "RuntimeError: initial NLP exploded"
    assert ctrl.trajectory is None
    first = ctrl.step(0.0, _meas(k1, 0.0))
    assert first.message.startswith("first plan from a cold start: the initial plan failed "
                                    "at reset (RuntimeError: initial NLP exploded)")
    second = ctrl.step(k1.dt, _meas(k1, k1.dt))
    assert "cold start" not in second.message


# -- the three mutants of finding 8 -------------------------------------------------------


def _failing(ctrl):
    nu = ctrl.problem.model.nu

    def plan(t, x_hat, p_hat, u_prev):
        return Plan(np.zeros((ctrl.N, nu)), False, "forced failure")

    return plan


def test_the_rom_guard_stops_a_shifted_plan_that_pushes_past_the_range(k1):
    """(a) A fallback-shifted plan is guarded too: the group that pushes the knee further
    beyond its range gets 0 (a guard applied only on OK let the plan through)."""
    ctrl = RtiController(k1, deadline_s=RELAXED)
    safety = ctrl.safety
    g = int(np.flatnonzero(safety.group_sign > 0)[0])
    j = int(safety.group_joint[g])
    q = k1.x0[:1].copy()
    q[j] = k1.q_max[j] + safety.limits.rom_margin_rad + math.radians(3.0)
    ctrl.u_last = np.full(k1.model.nu, 0.5)
    ctrl._fallback = np.full((5, k1.model.nu), 0.6)
    ctrl._plan = _failing(ctrl)
    cmd = ctrl.step(0.0, _meas(k1, 0.0, q=q))
    assert cmd.status is Status.FALLBACK_SHIFTED
    assert cmd.u[g] == 0.0 and cmd.limited[g]
    other = [i for i in range(k1.model.nu) if i != g]
    assert np.all(cmd.u[other] > 0.0)  # the group pulling back keeps its plan


def test_a_rejected_sample_advances_the_estimate(k1):
    """(b) A rejected measurement still predicts the estimate one sample (its gap count
    and covariance grow, its activation follows what was sent), equal to the filter's
    own predict_only."""
    ctrl = RtiController(k1, deadline_s=RELAXED)
    twin = DisturbanceEKF.from_problem(k1, model=ctrl.response)
    sent = np.array([0.4, 0.0])
    ctrl._sent.append(sent.copy())
    P0 = ctrl.estimator.P
    ctrl.step(0.0, _meas(k1, 0.0, q=[math.nan]))
    assert ctrl.estimator.gap_samples == 1
    assert np.trace(ctrl.estimator.P) > np.trace(P0)
    twin.predict_only(sent)
    np.testing.assert_allclose(ctrl.estimator.x, twin.x, atol=1e-12)
    np.testing.assert_allclose(ctrl.estimator.P, twin.P, atol=1e-12)
    assert ctrl.estimator.x[k1.model.slices()["a"]][0] > 0.0


def test_the_estimator_is_fed_what_was_sent_not_the_request(k1):
    """(c) A big request is rate-limited; the estimator predicts the next sample with
    the limited command that went out, not with the request."""
    ctrl = RtiController(k1, deadline_s=RELAXED)
    nu = k1.model.nu
    big = ctrl.to_drive(np.full(nu, 0.9))
    ctrl._plan = lambda t, x, p, u: Plan(np.tile(big, (ctrl.N, 1)), True, "big")
    cmd = ctrl.step(0.0, _meas(k1, 0.0))
    du = ctrl.safety.limits.du_max
    np.testing.assert_allclose(cmd.u, np.full(nu, du), atol=1e-12)  # 0.9 asked, 0.25 sent
    np.testing.assert_allclose(ctrl.felt()[-1], cmd.u, atol=1e-12)  # the newest, felt now
    twin = DisturbanceEKF.from_problem(k1, model=ctrl.response)
    twin.update(np.zeros(nu), _meas(k1, 0.0))
    twin.predict_only(cmd.u)
    ctrl.step(k1.dt, _meas(k1, k1.dt, q=[math.nan]))
    np.testing.assert_allclose(ctrl.estimator.x, twin.x, atol=1e-12)


def test_a_correction_towards_an_angle_beyond_the_rom_stays_within_the_margin(k1):
    """The corrected estimate is kept within the RoM plus the estimator's margin and the
    speed bounds, however far out the (plausible) measurement is (safety_mutants E2)."""
    from emsmpc.controllers.estimation import ROM_MARGIN_RAD

    ekf = DisturbanceEKF.from_problem(k1, q_std=1e-4, qd_std=1e-4)
    far = k1.q_max + ROM_MARGIN_RAD + math.radians(20.0)
    res = ekf.update(np.zeros(2), Measurement(0.0, far, np.zeros(1)))
    assert res.corrected
    assert ekf.x[0] == pytest.approx(k1.q_max[0] + ROM_MARGIN_RAD, abs=1e-12)
    np.testing.assert_array_less(ekf.z_min - 1e-12, np.concatenate([ekf.x, ekf.d]))
    np.testing.assert_array_less(np.concatenate([ekf.x, ekf.d]), ekf.z_max + 1e-12)
