"""The delay between a command and its torque: the split, the prediction through the
commands in flight, the estimator's delayed input, the real RTI split."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.controllers.base import Measurement
from emsmpc.controllers.delay_estimation import DelayEstimation, OnlineDelayEstimator
from emsmpc.controllers.estimation import DisturbanceEKF
from emsmpc.controllers.rti import RtiController
from emsmpc.ocp.delay import (
    DelayPredictor,
    applied_over_last_sample,
    delay_split,
    in_flight,
    in_flight_durations,
)
from emsmpc.ocp.integrators import default_substeps
from emsmpc.sim.plant import Plant

COMMANDS = np.array([[0.0, 0.4], [0.1, 0.5], [0.3, 0.2], [0.0, 0.6], [0.2, 0.3],
                     [0.5, 0.0], [0.0, 0.45], [0.25, 0.25]])


@pytest.mark.parametrize(("delay", "dt", "split"), [
    (0.0, 0.02, (0, 0.0)), (0.04, 0.02, (2, 0.0)), (0.05, 0.02, (2, 0.5)),
    (0.013, 0.02, (0, 0.65)), (0.1, 0.02, (5, 0.0)),
])
def test_delay_split(delay, dt, split):
    n, f = delay_split(delay, dt)
    assert n == split[0] and f == pytest.approx(split[1], abs=1e-12)


def test_history_gives_what_the_plant_felt_and_what_is_in_flight():
    """tau = 2.5 samples, commands c_0..c_7 sent: over [t_7, t_8) the plant felt c_4 for
    half a sample then c_5; in flight at t_8: c_5 (half), c_6, c_7."""
    hist = list(COMMANDS)
    felt = applied_over_last_sample(hist, 2, 0.5)
    assert np.array_equal(felt, COMMANDS[[4, 5]])
    assert np.array_equal(in_flight(hist, 2, 0.5), COMMANDS[[5, 6, 7]])
    assert np.array_equal(in_flight(hist, 2, 0.0), COMMANDS[[6, 7]])
    assert np.array_equal(applied_over_last_sample(hist, 0, 0.0)[1], COMMANDS[7])


def _open_loop(k1, delay: float, steps: int = 8):
    """The K1 model as its own plant (no mismatch) with a delay, driven by COMMANDS from
    a flexed pose; (plant states at every 1 ms, and the sample-time states)."""
    m = k1.model.variant(recruitment="smooth", fatigue=False)
    plant = Plant(m, dt=k1.dt, delay_s=delay)
    x0 = m.state(q=[np.radians(70.0)], qd=[0.0], a=0.1)
    plant.reset(x0)
    fine, samples = [x0], [x0]
    for u in COMMANDS[:steps]:
        step = plant.step(u)
        fine += list(step.x)
        samples.append(step.x[-1])
    return m, np.array(fine), np.array(samples)


@pytest.mark.parametrize("delay", [0.04, 0.05, 0.013])
def test_the_prediction_through_the_commands_in_flight_matches_the_delayed_plant(k1, delay):
    """From the plant's state at t_k and the commands sent before t_k, the predictor
    gives the delayed plant's state at t_k + tau (CVODES to 1e-8 against RK4 with the
    estimator's substeps: within 1e-4 rad and 1e-3 rad/s), whole and fractional delays."""
    m, fine, samples = _open_loop(k1, delay)
    pred = DelayPredictor(m, k1.dt, delay, default_substeps(k1))
    n, f = delay_split(delay, k1.dt)
    k = 5
    got = pred(samples[k], in_flight(list(COMMANDS[:k]), n, f), m.p_nominal)
    want = fine[round(k * 20 + delay * 1e3)]
    assert np.abs(got[0] - want[0]) < 1e-4
    assert np.abs(got[1] - want[1]) < 1e-3
    assert np.abs(got[2:] - want[2:]).max() < 1e-4
    # and without the in-flight commands (what an uncompensated controller assumes)
    # the prediction is off by far more
    wrong = pred(samples[k], np.zeros((pred.n_in_flight, m.nu)), m.p_nominal)
    assert np.abs(wrong[2:] - want[2:]).max() > 0.02


def test_segments_of_run_time_durations_are_the_fixed_prediction():
    """The predictor whose delay is an input (an online estimate) gives the fixed one's
    prediction for every delay up to its maximum, and the filter whose fraction is an
    input the fixed filter's update."""
    from emsmpc.ocp import problems

    k1 = problems.k1()
    m = k1.model.variant(recruitment="piecewise")
    x = m.state(q=[np.radians(60.0)], qd=[0.3], a=0.2)
    var = DelayPredictor(m, k1.dt, 0.05, 2, max_delay_s=0.14)
    for delay in (0.013, 0.04, 0.05, 0.1, 0.14):
        fixed = DelayPredictor(m, k1.dt, delay, 2)
        n, f = delay_split(delay, k1.dt)
        fl = in_flight(list(COMMANDS), n, f)
        want = fixed(x, fl, m.p_nominal)
        got = var(x, fl, m.p_nominal, delay)
        # The same RK4 steps except where the fixed predictor takes fewer on a fraction.
        assert np.abs(got - want).max() < (1e-12 if f == 0 else 1e-5), delay
    assert np.array_equal(in_flight_durations(0.05, 0.02, 4), [0.0, 0.01, 0.02, 0.02])
    with pytest.raises(ValueError, match="needs 4 segments"):
        in_flight_durations(0.07, 0.02, 3)
    fixed_ekf = DisturbanceEKF(m, k1.dt, q_std=0.01, qd_std=0.1, substeps=1,
                               delay_fraction=0.5)
    var_ekf = DisturbanceEKF(m, k1.dt, q_std=0.01, qd_std=0.1, substeps=1,
                             variable_delay=True)
    meas = Measurement(0.02, x[:1] + 0.01, x[1:2])
    U = COMMANDS[:2]
    for e in (fixed_ekf, var_ekf):
        e.reset(x)
    a = fixed_ekf.update(U, meas)
    b = var_ekf.update(U, meas, delay_fraction=0.5)
    np.testing.assert_allclose(b.x_hat, a.x_hat, atol=1e-9)
    np.testing.assert_allclose(var_ekf.P, fixed_ekf.P, atol=1e-9)
    with pytest.raises(Exception, match="build it with variable_delay=True"):
        fixed_ekf.update(U, meas, delay_fraction=0.25)


def test_the_bank_of_predictors_finds_the_delay_of_a_plant_equal_to_its_model(k1):
    """Open loop on the K1 model as its own plant, 70 ms late, the estimator told 50 ms
    and fed the exact state: after 3 s of varied commands the estimate is within 3 ms
    of 70 (candidates 10 to 90 ms: spread 0.8), and the best candidate is the nearest."""
    m = k1.model.variant(recruitment="piecewise", fatigue=False)
    plant = Plant(m, dt=k1.dt, delay_s=0.07)
    x0 = m.state(q=[np.radians(70.0)], qd=[0.0], a=0.0)
    plant.reset(x0)
    est = OnlineDelayEstimator(m, k1.dt, 0.05, 1, np.array([0.01, 0.1]),
                               DelayEstimation(spread=0.8, smoothing_s=0.0, warmup_s=0.5))
    est.reset(x0)
    rng = np.random.default_rng(3)
    hist = [np.zeros(2)] * est.max_history
    x_prev = x0
    for k in range(150):
        u = np.where(rng.random(2) < 0.5, 0.2 + 0.3 * rng.random(2), 0.0) if k % 10 == 0 \
            else hist[-1]
        step = plant.step(u)
        hist.append(u)
        y = step.x[-1][:2]
        # The posterior a perfect estimator would have: the plant's own state.
        est.update(x_prev, m.p_nominal, hist, y)
        x_prev = step.x[-1]
    assert abs(est.estimate_s - 0.07) < 0.003, est.estimate_s
    assert int(np.argmin(est.scores)) == int(np.argmin(np.abs(est.candidates_s - 0.07)))


def test_the_estimator_driven_by_the_delayed_input_follows_the_delayed_plant(k1):
    """Open loop, predictions only: the EKF fed what the plant felt (two commands per
    sample for a 2.5-sample delay) stays on the plant; fed the commands as sent, it
    drifts off."""
    delay = 0.05
    m, _, samples = _open_loop(k1, delay)
    n, f = delay_split(delay, k1.dt)
    # coast_s=None: predict all seven samples (by default a gap is held after 0.1 s).
    felt_ekf = DisturbanceEKF(m, k1.dt, q_std=0.01, qd_std=0.1, substeps=1,
                              delay_fraction=f, coast_s=None)
    naive = DisturbanceEKF(m, k1.dt, q_std=0.01, qd_std=0.1, substeps=1, coast_s=None)
    for e in (felt_ekf, naive):
        e.reset(samples[0])
    hist = [np.zeros(2)] * (n + 2)
    for k, u in enumerate(COMMANDS):
        felt_ekf.predict_only(applied_over_last_sample(hist, n, f)) if k else None
        naive.predict_only(hist[-1]) if k else None
        hist.append(u)
    # both have predicted samples 1..7; compare with the plant's state at t_7
    assert np.abs(felt_ekf.x - samples[7]).max() < 1e-3
    assert np.abs(naive.x - samples[7]).max() > 0.05


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_rti_prepare_then_feedback_is_the_step_with_the_new_state(k1, backend):
    """The real RTI split: the QP prepared before the measurement (a placeholder x0) and
    fed back with the new state gives the same step as the one built with it (OSQP:
    bit-identical, the same QP data; DAQP: within its primal tolerance of 1e-6, its
    linear term moved by the state's change and the solve started from another active
    set); a disturbance estimate that changed in between is taken to first order."""
    ctrl = RtiController(k1, qp=backend)
    tr, qp, w = ctrl.transcription, ctrl.qp_problem, ctrl._w
    q_ref, qd_ref = ctrl.reference_window(0.0)
    u = np.zeros(k1.model.nu)
    x_a = k1.x0.copy()
    x_b = x_a.copy()
    x_b[:2] += [0.05, 0.1]
    p_a = k1.model.p_nominal.copy()
    p_b = p_a.copy()
    p_b[k1.model.n_stim + k1.model.nq - 1] = 2.0  # N m of disturbance torque on the knee
    P_a = tr.parameters(x_a, q_ref, qd_ref, u, p_a)
    qp.reset()
    direct = qp.step(w, tr.parameters(x_b, q_ref, qd_ref, u, p_a))
    qp.reset()
    split = qp.feedback(qp.prepare(w, P_a), x_b)
    if backend == "osqp":
        assert np.array_equal(direct.dw, split.dw)
    np.testing.assert_allclose(split.dw, direct.dw, rtol=0, atol=1e-6)
    qp.reset()
    direct_p = qp.step(w, tr.parameters(x_b, q_ref, qd_ref, u, p_b))
    qp.reset()
    first_order = qp.feedback(qp.prepare(w, P_a), x_b, p_b)
    qp.reset()
    stale = qp.feedback(qp.prepare(w, P_a), x_b)
    err_first = np.abs(first_order.dw - direct_p.dw).max()
    err_stale = np.abs(stale.dw - direct_p.dw).max()
    assert err_first < 0.02 * err_stale


def test_a_command_reaches_the_plant_after_its_latency(k1):
    """15 ms latency on a 20 ms sample and a 1 ms grid: the first 15 intervals still
    feel the previous command, the rest the new one; with the plant's own 10 ms delay on
    top, each command arrives 25 ms after its sample starts, 5 ms into the next."""
    m = k1.model
    plant = Plant(m, dt=k1.dt)
    plant.reset(k1.x0)
    plant.step(np.array([0.1, 0.2]))
    step = plant.step(np.array([0.3, 0.4]), latency_s=0.015)
    assert np.allclose(step.u_applied[:15], [0.1, 0.2]) and np.allclose(
        step.u_applied[15:], [0.3, 0.4])
    delayed = Plant(m, dt=k1.dt, delay_s=0.01)
    delayed.reset(k1.x0)
    first = delayed.step(np.array([0.3, 0.4]), latency_s=0.015)
    assert np.allclose(first.u_applied, 0.0)
    second = delayed.step(np.array([0.5, 0.5]), latency_s=0.015)
    assert np.allclose(second.u_applied[:5], 0.0)  # the first arrives at 25 ms
    assert np.allclose(second.u_applied[5:], [0.3, 0.4])
    third = delayed.step(np.array([0.0, 0.0]), latency_s=0.015)
    assert np.allclose(third.u_applied[:5], [0.3, 0.4])
    assert np.allclose(third.u_applied[5:], [0.5, 0.5])
    with pytest.raises(Exception, match="latency_s must be a number >= 0"):
        plant.step(np.zeros(2), latency_s=-1.0)


def test_delay_options_are_checked(k1):
    from emsmpc.ocp import problems

    with pytest.raises(Exception, match=r"delay_s must be a finite number in \[0, 0.25\] s"):
        problems.k1(delay_s=0.3)
    with pytest.raises(Exception, match=r"delay_s must be a finite number in \[0, 0.25\] s"):
        RtiController(k1, delay_s=-0.01)
    ctrl = RtiController(k1)
    ekf = DisturbanceEKF.from_problem(k1, model=ctrl.response)
    with pytest.raises(Exception, match="does not match delay_s"):
        RtiController(k1, delay_s=0.05, estimator=ekf)
    with pytest.raises(Exception, match="the estimator's model recruits by the smooth"):
        RtiController(k1, estimator=DisturbanceEKF.from_problem(k1))
    with pytest.raises(Exception, match="delay_estimation needs a configured delay_s > 0"):
        RtiController(k1, delay_estimation=True)
    with pytest.raises(Exception, match="delay_estimation needs an estimator built with"):
        RtiController(k1, delay_s=0.05, delay_estimation=True, estimator=DisturbanceEKF
                      .from_problem(k1, model=ctrl.response, delay_fraction=0.5))
    with pytest.raises(Exception, match="candidates must be odd"):
        DelayEstimation(candidates=4)
    with pytest.raises(Exception, match=r"spread must be in \(0, 1\)"):
        DelayEstimation(spread=1.5)


def test_the_gap_sensitivity_of_a_condensed_collocation_qp_is_first_order_exact():
    """L5 (Radau collocation, condensed) with a short horizon: moving the disturbance
    torques by dp moves the prepared QP's gap rows by S dp to second order (the error of
    S dp is below 1 % of the change)."""
    from emsmpc.ocp import problems

    l5 = problems.l5(N=4)
    ctrl = RtiController(l5)
    tr, qp = ctrl.transcription, ctrl.qp_problem
    q_ref, qd_ref = ctrl.reference_window(0.0)
    P = tr.parameters(l5.x0, q_ref, qd_ref, np.zeros(l5.model.nu), l5.model.p_nominal)
    w = ctrl._w
    prep = qp.prepare(w, P)
    dp = np.zeros_like(prep.p)
    ns, nq = l5.model.n_stim, l5.model.nq
    dp[ns : ns + nq] = 0.2  # N m on every joint
    P2 = P.copy()
    P2[tr.p_layout["p"]] = prep.p + dp
    moved = qp.prepare(w, P2).g
    predicted = prep.g.copy()
    predicted[qp._condenser.gap_rows_c] += np.einsum("kij,j->ki", prep.gap_sensitivity, dp)
    change = np.abs(moved - prep.g).max()
    assert change > 1e-4
    assert np.abs(predicted - moved).max() < 0.01 * change
