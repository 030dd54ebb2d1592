"""The disturbance EKF against simulated plants.

Oracles are independent of the filter: the plant's true state (CVODES), the true
mismatch torque computed from the two models' own torque outputs at that state, finite
differences of the filter's transition, and the sensor's documented noise.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from emsmpc.controllers.base import Event, Measurement
from emsmpc.controllers.estimation import (
    COAST_S,
    ROM_MARGIN_RAD,
    DisturbanceEKF,
    EstimateResult,
    disturbance_bounds,
    speed_bounds,
)
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import muscle_group
from emsmpc.ocp.integrators import RK4_STABILITY_MARGIN, default_substeps, stiffness
from emsmpc.sim.plant import Plant
from emsmpc.sim.scenario import NOMINAL_NOISE, NoiseCase

NO_NOISE = NoiseCase("none", q_noise_deg=0.0, qd_noise_deg_s=0.0)


def _pattern(model, k: int, dt: float) -> np.ndarray:
    """Knee extensors at 0.5 for 2 s, then 0.3; flexors off."""
    u = np.zeros(model.nu)
    u[model.stimulated.index("knee_extensors")] = 0.5 if k * dt < 2.0 - 1e-9 else 0.3
    return u


def _muscle_torque(model, x, p) -> np.ndarray:
    return np.array(model.outputs(x, np.zeros(model.nu), p)[1], dtype=float).ravel()


def _run_k1(problem, plant, ekf, duration: float) -> dict[str, np.ndarray]:
    """Open-loop pattern; the filter gets the applied u and the plant's measurements."""
    m = problem.model
    ekf.reset(problem.x0)
    n = round(duration / problem.dt)
    rows: dict[str, list] = {k: [] for k in ("t", "x", "x_hat", "d_hat", "d_true", "y")}
    u_prev = None
    for k in range(n + 1):
        y = plant.measure()
        est = ekf.update(u_prev, y)
        # The torque the nominal model lacks at the plant's true state: plant - model.
        x_model = plant.x[: m.nx]
        d_true = _muscle_torque(plant.model, plant.x, plant.p) - _muscle_torque(
            m, x_model, m.p_nominal
        )
        for key, val in (("t", plant.t), ("x", x_model), ("x_hat", est.x_hat),
                         ("d_hat", est.d_hat), ("d_true", d_true), ("y", y.q)):
            rows[key].append(val)
        if k == n:
            break
        u_prev = _pattern(m, k, problem.dt)
        plant.step(u_prev)
    return {k: np.array(v) for k, v in rows.items()}


# ------------------------------------------------------------------ K1, weaker plant


def test_k1_tracks_activation_and_the_strength_deficit(k1):
    m = k1.model
    plant = Plant.from_problem(k1, noise="nominal", seed=1, fatigue=False)
    ekf = DisturbanceEKF.from_problem(k1)
    r = _run_k1(k1, plant, ekf, duration=5.0)
    t, x, xh = r["t"], r["x"], r["x_hat"]
    sl = m.slices()

    after1 = t >= 1.0 - 1e-9
    a_rms = np.sqrt(np.mean((xh[after1, sl["a"]] - x[after1, sl["a"]]) ** 2, axis=0))
    assert np.all(a_rms < 0.05), a_rms

    q_err = np.sqrt(np.mean((xh[:, 0] - x[:, 0]) ** 2))
    sensor = np.sqrt(np.mean((r["y"][:, 0] - x[:, 0]) ** 2))
    assert q_err < 0.6 * math.radians(NOMINAL_NOISE.q_noise_deg), (q_err, sensor)
    assert q_err < 0.6 * sensor

    # The mismatch is real (a 20 % weaker plant: several N m) and d_hat finds it.
    d_hat, d_true = r["d_hat"][:, 0], r["d_true"][:, 0]
    after2 = t >= 2.0 - 1e-9
    assert np.all(np.abs(d_true[after2]) > 4.0)
    rel = (d_hat[after2] - d_true[after2]) / np.abs(d_true[after2])
    assert np.sqrt(np.mean(rel**2)) < 0.15, np.sqrt(np.mean(rel**2))
    assert abs(np.mean(rel)) < 0.05, np.mean(rel)
    # The estimate is what the controller's model needs: p_hat carries d_hat.
    assert np.allclose(ekf.p, m.parameters(tau_dist=ekf.d))


def test_k1_plant_equal_to_the_model_needs_no_disturbance(k1):
    m = k1.model
    plant = Plant.from_problem(
        k1, noise=NO_NOISE, fatigue=False, strength_scale=1.0, recruitment="smooth"
    )
    ekf = DisturbanceEKF.from_problem(k1, q_std=NOMINAL_NOISE.q_std, qd_std=NOMINAL_NOISE.qd_std)
    r = _run_k1(k1, plant, ekf, duration=4.0)
    assert np.abs(r["d_hat"]).max() < 0.5
    err = np.abs(r["x_hat"] - r["x"])
    assert err[:, 0].max() < math.radians(0.1)
    assert err[-1].max() < 1e-4, err[-1]
    assert np.all(np.isfinite(r["x_hat"]))
    assert m.nx == r["x_hat"].shape[1]


# ------------------------------------------------------------------ invalid measurements


@pytest.mark.parametrize(
    "bad",
    [
        {"q": [math.nan], "qd": [0.0]},
        {"q": [1.0], "qd": [math.inf]},
        {"q": [1.0, 2.0], "qd": [0.0, 0.0]},  # wrong shape
    ],
    ids=["nan_q", "inf_qd", "shape"],
)
def test_invalid_measurement_predicts_only(k1, bad):
    m = k1.model
    plant = Plant.from_problem(k1, noise="nominal", seed=3, fatigue=False)
    ekf = DisturbanceEKF.from_problem(k1)
    twin = DisturbanceEKF.from_problem(k1)
    u = _pattern(m, 0, k1.dt)
    for _ in range(10):
        plant.step(u)
        y = plant.measure()
        ekf.update(u, y)
        twin.update(u, y)
    before = np.diag(ekf.P)
    est = ekf.update(u, Measurement(plant.t, np.array(bad["q"]), np.array(bad["qd"])))
    ref = twin.predict_only(u)
    assert isinstance(est, EstimateResult)
    assert est.corrected is False and est.reason == "invalid_measurement"
    assert np.all(np.isnan(est.innovation)) and math.isnan(est.nis)
    assert np.all(np.isfinite(est.x_hat)) and np.all(np.isfinite(est.covariance_diag))
    np.testing.assert_allclose(est.x_hat, ref.x_hat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.covariance_diag, ref.covariance_diag, rtol=1e-12)
    assert est.covariance_diag[m.nx] > before[m.nx]  # d grew more uncertain
    # The next valid measurement is used again.
    plant.step(u)
    again = ekf.update(u, plant.measure())
    assert again.corrected and again.reason is None and np.isfinite(again.nis)


def test_bad_intensity_is_sanitised_not_raised(k1):
    ekf = DisturbanceEKF.from_problem(k1)
    est = ekf.update(np.array([math.nan, 1.5]), Measurement(0.02, k1.x0[:1], np.zeros(1)))
    assert est.corrected and "clipped" in est.message
    assert np.all(np.isfinite(est.x_hat))
    assert 0.0 <= est.x_hat[k1.model.slices()["a"]].min()


def test_correction_only_and_reset(k1):
    m = k1.model
    ekf = DisturbanceEKF.from_problem(k1)
    q0 = k1.x0[0]
    est = ekf.update(None, Measurement(0.0, np.array([q0 + 0.01]), np.zeros(1)))
    assert est.corrected and 0.0 < est.x_hat[0] - q0 < 0.01  # no time passed, pulled
    ekf.reset(k1.x0, d0=np.array([3.0]), P0=np.ones(m.nx + m.nq))
    assert np.allclose(ekf.x, k1.x0) and np.allclose(ekf.d, [3.0])
    assert np.allclose(ekf.P, np.eye(m.nx + m.nq))
    with pytest.raises(ConfigError):
        ekf.reset(np.zeros(m.nx + 1))
    with pytest.raises(ConfigError):
        DisturbanceEKF(m, k1.dt, q_std=0.0, qd_std=0.1, substeps=1)
    with pytest.raises(ConfigError):
        DisturbanceEKF(m, k1.dt, q_std=0.01, qd_std=0.1, substeps=1, jacobian="numeric")


# ------------------------------------------------------------------ the discrete model


def test_exact_jacobian_matches_finite_differences_and_averaged_is_close(k1):
    m = k1.model
    exact = DisturbanceEKF(m, k1.dt, q_std=0.01, qd_std=0.1, substeps=1, jacobian="exact")
    avg = DisturbanceEKF(m, k1.dt, q_std=0.01, qd_std=0.1, substeps=1, jacobian="averaged")
    z = np.concatenate([m.state(q=[math.radians(60.0)], qd=[0.5], a=0.2), [1.5]])
    u, s = np.array([0.0, 0.3]), np.zeros(2 * m.n_stim)  # [dstrength, a_vol]
    u = np.column_stack([u, u])  # held over the whole sample (no delay)
    z_next, A = (np.array(v, dtype=float) for v in exact.transition(z, u, s))
    fd = np.zeros_like(A)
    h = 1e-6
    for j in range(z.size):
        e = np.zeros(z.size)
        e[j] = h
        plus = np.array(exact.transition(z + e, u, s)[0]).ravel()
        minus = np.array(exact.transition(z - e, u, s)[0]).ravel()
        fd[:, j] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(A, fd, rtol=1e-5, atol=1e-7)
    # d enters through p: one sample of d moves qd by about dt / inertia, not zero.
    assert A[1, -1] > 1e-3 and A[-1, -1] == 1.0
    z_avg, J0, J1 = (np.array(v, dtype=float) for v in avg.transition(z, u, s))
    np.testing.assert_allclose(z_avg.ravel(), z_next.ravel(), rtol=0, atol=1e-12)
    A_avg = avg._averaged_transition(J0, J1)
    assert np.abs(A_avg - A).max() / np.abs(A).max() < 0.05


def test_substeps_follow_the_one_stiffness_estimate(k1, l5):
    """The estimator predicts with the substeps the problem's stiffness asks for, the same
    number multiple shooting uses (one estimate, not two)."""
    assert stiffness(k1) < 100.0  # ~59 1/s: one RK4 step per 20 ms
    assert DisturbanceEKF.from_problem(k1).substeps == default_substeps(k1) == 1
    stiff = stiffness(l5)
    assert stiff > 3000.0  # the active ankle's damping on the light foot
    ekf = DisturbanceEKF.from_problem(l5)
    assert ekf.substeps == default_substeps(l5)
    assert ekf.substeps * RK4_STABILITY_MARGIN >= stiff * l5.dt
    assert (ekf.substeps - 1) * RK4_STABILITY_MARGIN < stiff * l5.dt  # the smallest such
    assert ekf.jacobian_mode == "averaged"
    with pytest.raises(ConfigError, match="substeps"):
        DisturbanceEKF(k1.model, k1.dt, q_std=0.01, qd_std=0.1, substeps=0)


# ------------------------------------------------------------------ L5 at rest


def test_l5_at_rest_stays_on_the_truth(l5, capsys):
    m = l5.model
    plant = Plant.from_problem(l5, noise="nominal", seed=2, fatigue=False)
    ekf = DisturbanceEKF.from_problem(l5)
    u = np.zeros(m.nu)
    times, worst = [], 0.0
    est = ekf.update(None, plant.measure())
    for _ in range(50):
        plant.step(u)
        t0 = time.perf_counter()
        est = ekf.update(u, plant.measure())
        times.append(time.perf_counter() - t0)
        assert est.corrected
        assert np.all(np.isfinite(est.x_hat)) and np.all(np.isfinite(est.d_hat))
        worst = max(worst, float(np.abs(est.x_hat[: m.nq] - plant.x[: m.nq]).max()))
    assert worst < math.radians(1.0), math.degrees(worst)
    with capsys.disabled():
        print(
            f"\n[L5 EKF] substeps {ekf.substeps}, jacobian {ekf.jacobian_mode}: per update "
            f"median {1e3 * np.median(times):.2f} ms, max {1e3 * np.max(times):.2f} ms; "
            f"worst q error {math.degrees(worst):.2f} deg"
        )


def test_an_evoked_activation_measurement_corrects_the_activation_states(k1):
    """The stimulator delivers more than commanded (the plant gets u + 0.05, a third more
    recruitment than the filter's model predicts); plant otherwise equal to the model,
    small q, qd noise. Without EMG the filter's activation stays near what the command
    recruits (the motion's mismatch goes to the disturbance torque); fed the evoked
    activation by EMG (noise 0.03, the std it is told) it follows the plant's: after 1 s
    its error is below 0.02 and below a third of the error without it (measured with
    the activation's random walk at 0.3 /sqrt(s); at the default 0.02 the filter trusts
    its activation model so much that the measurement moves it little: 0.13 against
    0.16). NaN entries are skipped, and the returned innovation stays the q, qd one."""
    m = k1.model.variant(recruitment="piecewise", fatigue=False)
    ext = m.stimulated.index("knee_extensors")
    u = np.zeros(m.nu)
    u[ext] = 0.154 + 0.15 * 0.308  # recruits 0.15 by the model's curve
    u_plant = u.copy()
    u_plant[ext] += 0.05  # 0.31 recruited in the plant
    x0 = m.state(q=[math.radians(60.0)], qd=[0.0], a=0.0)
    errors = {}
    for with_emg in (False, True):
        rng = np.random.default_rng(0)
        plant = Plant(m, dt=k1.dt)
        plant.reset(x0)
        ekf = DisturbanceEKF(m, k1.dt, q_std=1e-3, qd_std=1e-2, substeps=1,
                             activation_std=0.03, process_std_a=0.3)
        ekf.reset(x0)
        for _ in range(50):
            plant.step(u_plant)
            a_true = plant.x[m.slices()["a"]]
            evoked = np.array([np.nan, a_true[ext] + 0.03 * rng.standard_normal()])
            q = plant.x[:1] + 1e-3 * rng.standard_normal(1)
            qd = plant.x[1:2] + 1e-2 * rng.standard_normal(1)
            est = ekf.update(u, Measurement(plant.t, q, qd,
                                            evoked=evoked if with_emg else None))
        assert est.innovation.shape == (2,)
        errors[with_emg] = abs(est.x_hat[m.slices()["a"]][ext] - a_true[ext])
    assert errors[True] < 0.02 and errors[True] < errors[False] / 3, errors


# ------------------------------------------------------------------ gaps in the data


def _pushing_up(model) -> np.ndarray:
    """u = 1 on every group that pushes its joint towards q_max, 0 on the others."""
    return np.array([1.0 if muscle_group(g).sign > 0 else 0.0 for g in model.stimulated])


@pytest.mark.parametrize("name", ["k1", "l5"])
def test_a_long_prediction_under_strong_stimulation_stays_bounded_and_holds(name, request):
    """100 samples (2 s) of predict_only from a state already on its way out of the
    range of motion (every joint at its upper RoM end, moving up at 2 rad/s), the
    disturbance estimate at its bound in the same direction and every group pushing
    that way at full intensity. The estimate stays within the RoM widened by the margin
    and within the speed and torque bounds, and stays finite; after the coast (5
    samples) q no longer moves, |qd| decays by exp(-dt / coast_s) a sample, the
    variances of q and qd are those of a uniform distribution over their bounds or what
    the coast had reached, whichever is larger, and the activations still follow the
    stimulation (they rise towards full activation).
    Without the bounds and the hold (the filter before issue 29) the same 2 s took
    K1's knee estimate 86 deg beyond its RoM (27 rad/s), and L5's joints 200 deg
    (98 rad/s)."""
    problem = request.getfixturevalue(name)
    m = problem.model
    ekf = DisturbanceEKF.from_problem(problem)
    sl = m.slices()
    lo, hi = ekf.z_min, ekf.z_max
    np.testing.assert_allclose(hi[sl["q"]], problem.q_max + ROM_MARGIN_RAD)
    np.testing.assert_allclose(lo[sl["q"]], problem.q_min - ROM_MARGIN_RAD)
    np.testing.assert_allclose(hi[sl["qd"]], speed_bounds(m))
    np.testing.assert_allclose(hi[m.nx:], disturbance_bounds(m))
    x0 = m.state(q=problem.q_max, qd=np.full(m.nq, 2.0), a=0.0)
    ekf.reset(x0, d0=hi[m.nx:])
    u = _pushing_up(m)
    C = ekf.coast_samples
    assert C == 5
    rows, var = [], []
    for k in range(100):
        est = ekf.predict_only(u)
        rows.append(np.concatenate([est.x_hat, est.d_hat]))
        var.append(est.covariance_diag)
        assert est.held is (k + 1 > C) and est.gap_samples == k + 1
        assert np.all(np.isfinite(est.covariance_diag))
    var = np.array(var)[:, : 2 * m.nq]
    uniform = (hi - lo)[: 2 * m.nq] ** 2 / 12.0
    held = np.maximum(uniform, var[C - 1])
    np.testing.assert_allclose(var[C:], np.broadcast_to(held, var[C:].shape), rtol=1e-12)
    z = np.array(rows)
    assert np.all(np.isfinite(z))
    assert np.all(z >= lo - 1e-12) and np.all(z <= hi + 1e-12)
    q, qd = z[:, sl["q"]], z[:, sl["qd"]]
    np.testing.assert_array_equal(q[C:], np.broadcast_to(q[C - 1], q[C:].shape))
    decay = math.exp(-problem.dt / COAST_S)
    np.testing.assert_allclose(qd[C:], qd[C - 1 : -1] * decay, rtol=1e-12, atol=1e-15)
    assert np.abs(qd[-1]).max() < 1e-6  # at rest after 1.9 s of hold
    pushed = u > 0
    a = z[:, sl["a"]][:, pushed]
    assert np.all(np.diff(a, axis=0) >= -1e-12) and a[-1].min() > 0.9
    unbounded = DisturbanceEKF(m, problem.dt, q_std=0.01, qd_std=0.1, substeps=ekf.substeps,
                               coast_s=None)
    unbounded.reset(x0, d0=hi[m.nx:])
    for _ in range(100):
        est = unbounded.predict_only(u)  # saturated, never held: bounded all the same
        assert np.all(est.x_hat[sl["q"]] <= hi[sl["q"]] + 1e-12)
        assert np.all(np.abs(est.x_hat[sl["qd"]]) <= hi[sl["qd"]] + 1e-12)


def test_reentry_corrects_after_a_short_gap_and_reinitialises_after_a_held_one(k1):
    """The first valid measurement after a gap is the re-entry event. After 2 samples
    without data (inside the coast) it corrects the prediction as any sample does;
    after 10 (the estimate held) q and qd are set from the measurement, their
    covariance is the sensor's and uncorrelated with the rest, and d and a keep their
    estimates. Unusable measurements count as gap samples; a measurement beyond the
    bounds leaves the estimate at the bound."""
    m = k1.model
    plant = Plant.from_problem(k1, noise="nominal", seed=4, fatigue=False)
    ekf = DisturbanceEKF.from_problem(k1)
    u = _pattern(m, 0, k1.dt)
    for _ in range(10):
        plant.step(u)
        est = ekf.update(u, plant.measure())
        assert est.event is None and est.gap_samples == 0
    for _ in range(2):
        plant.step(u)
        ekf.predict_only(u)
    plant.step(u)
    est = ekf.update(u, plant.measure())
    assert est.corrected and est.event is Event.REENTRY and not est.reinitialised
    assert est.gap_samples == 2 and np.isfinite(est.nis)
    plant.step(u)
    assert ekf.update(u, plant.measure()).event is None
    nan = Measurement(plant.t, np.array([math.nan]), np.zeros(1))
    for k in range(10):
        plant.step(u)
        est = ekf.update(u, nan) if k % 2 else ekf.predict_only(u)
        assert not est.corrected and est.gap_samples == k + 1
    d_before, a_before = ekf.d, ekf.x[m.slices()["a"]]
    plant.step(u)
    y = plant.measure()
    est = ekf.update(u, y)
    assert est.corrected and est.event is Event.REENTRY and est.reinitialised
    assert est.gap_samples == 10
    np.testing.assert_array_equal(est.x_hat[:2], np.concatenate([y.q, y.qd]))
    P = ekf.P
    np.testing.assert_array_equal(P[:2, :2], ekf.R)
    assert np.all(P[:2, 2:] == 0.0) and np.all(P[2:, :2] == 0.0)
    np.testing.assert_array_equal(est.d_hat, d_before)
    # a followed the activation dynamics through the hold and this sample's prediction
    assert np.abs(est.x_hat[m.slices()["a"]] - a_before).max() < 0.05
    far = Measurement(plant.t, k1.q_max + math.radians(30.0), np.array([40.0]))
    est = ekf.update(None, far)
    assert est.x_hat[0] <= k1.q_max[0] + ROM_MARGIN_RAD + 1e-12
    assert abs(est.x_hat[1]) <= speed_bounds(m)[0] + 1e-12
