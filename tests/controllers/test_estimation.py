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

from emsmpc.controllers.base import Measurement
from emsmpc.controllers.estimation import DisturbanceEKF, EstimateResult
from emsmpc.errors import ConfigError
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
