"""The simulated plant: misuse, CVODES accuracy, delay, mismatch, fatigue, sensors.

Oracles are independent of the code under test: a fixed-step RK4 written here, the
closed form of Riener's fitness ODE at constant activation, hand-written Anderson
torque, the documented sensor model and plain statistics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from emsmpc.errors import ConfigError, PlantError
from emsmpc.models.leg import LegModel, Recruitment
from emsmpc.models.muscle import frequency_factor
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp import problems
from emsmpc.sim.plant import Plant, PlantStep
from emsmpc.sim.scenario import IMU_NOISE, NOMINAL_NOISE, ClosedLoopSettings
from emsmpc.sim.sensors import JointSensor, Measurement

FLEX, EXT = 0, 1  # K1 control order: ("knee_flexors", "knee_extensors")
KNEE = JOINT_NAMES.index("knee_flexion")


@pytest.fixture(scope="module")
def k1_problem() -> problems.Problem:
    return problems.k1()


@pytest.fixture(scope="module")
def k1_model(k1_problem) -> LegModel:
    return k1_problem.model


#: The closed-loop test with a 20 ms plant output grid, for the long fatigue runs.
COARSE = ClosedLoopSettings(plant_output_dt=0.02)


def _arr(v) -> np.ndarray:
    return np.array(v, dtype=float).ravel()


def _run(plant: Plant, us) -> PlantStep:
    """Step through the commands us (n_steps, nu); the fine-grid rows concatenated."""
    steps = [plant.step(u) for u in us]
    return PlantStep(
        t=np.concatenate([s.t for s in steps]),
        x=np.vstack([s.x for s in steps]),
        u_applied=np.vstack([s.u_applied for s in steps]),
    )


# --------------------------------------------------------------------------- misuse


def test_k1_controls_are_in_the_order_the_tests_assume(k1_model):
    assert k1_model.u_names == ("knee_flexors", "knee_extensors")
    assert k1_model.x_names == (
        "knee_flexion", "knee_flexion_rate", "a_knee_flexors", "a_knee_extensors"
    )


@pytest.mark.parametrize(
    ("u", "pattern"),
    [
        ([0.0, 1.2], r"u\[1\] \(knee_extensors\) must be a number in \[0, 1\], got .*1\.2"),
        ([-0.1, 0.5], r"u\[0\] \(knee_flexors\) must be a number in \[0, 1\], got .*-0\.1"),
        ([0.3, math.nan], r"u\[1\] \(knee_extensors\).*got .*nan"),
        ([math.inf, 0.3], r"u\[0\] \(knee_flexors\).*got .*inf"),
        ([0.5], r"u must have 2 entries \(\('knee_flexors', 'knee_extensors'\)\), got shape"),
        ([0.1, 0.2, 0.3], r"u must have 2 entries .*knee_extensors.*got shape \(3,\)"),
    ],
)
def test_bad_intensity_raises_plant_error_naming_the_group(k1_model, u, pattern):
    plant = Plant(k1_model)
    x_before = plant.x.copy()
    with pytest.raises(PlantError, match=pattern):
        plant.step(np.array(u))
    # Refused means nothing happened: same time, same state.
    assert plant.t == 0.0
    np.testing.assert_array_equal(plant.x, x_before)


def test_plant_error_is_a_value_error(k1_model):
    with pytest.raises(ValueError):
        Plant(k1_model).step([2.0, 0.0])


def test_non_finite_initial_state_names_the_state(k1_model):
    plant = Plant(k1_model)
    with pytest.raises(PlantError, match=r"initial state is not finite in \['knee_flexion'\]"):
        plant.reset(k1_model.state([math.nan]))
    with pytest.raises(
        PlantError, match=r"initial state is not finite in \['a_knee_extensors'\]"
    ):
        plant.reset(k1_model.state(a=[0.0, math.nan]))
    with pytest.raises(
        PlantError, match=r"not finite in \['knee_flexion_rate', 'a_knee_flexors'\]"
    ):
        plant.reset(np.array([1.0, math.inf, math.nan, 0.0]))
    with pytest.raises(PlantError, match=r"plant state must have 4 entries"):
        plant.reset(np.zeros(5))


def test_bad_parameter_vector_is_a_config_error(k1_model):
    with pytest.raises(ConfigError, match=r"plant parameters must be 5 finite numbers"):
        Plant(k1_model, np.zeros(2))
    with pytest.raises(ConfigError, match=r"plant parameters must be 5 finite numbers"):
        Plant(k1_model, np.zeros(4))
    with pytest.raises(ConfigError, match=r"plant parameters must be 5 finite numbers"):
        Plant(k1_model, np.array([0.0, math.nan, 0.0, 0.0, 0.0]))


def test_bad_grid_settings_are_config_errors(k1_model):
    with pytest.raises(ConfigError, match=r"whole multiple of output_dt"):
        Plant(k1_model, dt=0.02, output_dt=0.003)
    with pytest.raises(ConfigError, match=r"must be > 0 s"):
        Plant(k1_model, output_dt=0.0)
    with pytest.raises(ConfigError, match=r"delay_s must be >= 0 s"):
        Plant(k1_model, delay_s=-0.01)


# ------------------------------------------------------------------------- accuracy


def _rk4_fine_grid(model: LegModel, x0, u_rows, p, out_dt: float, n_sub: int):
    """Classic fixed-step RK4 on model.ode, n_sub steps per output interval, u held
    constant per interval; the state at the end of each interval (rows)."""
    # A buffered call of the CasADi Function: the same ode, ~50x less call overhead.
    buf, evaluate = model.ode.buffer()
    xb, ub, pb, out = np.zeros(model.nx), np.zeros(model.nu), np.array(p, float), np.zeros(
        model.nx
    )
    for i, arr in enumerate((xb, ub, pb)):
        buf.set_arg(i, memoryview(arr))
    buf.set_res(0, memoryview(out))

    def f(x):
        xb[:] = x
        evaluate()
        return out.copy()

    h = out_dt / n_sub
    x = np.array(x0, float)
    rows = []
    for u in u_rows:
        ub[:] = u
        for _ in range(n_sub):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        rows.append(x.copy())
    return np.array(rows)


def test_cvodes_matches_fixed_step_rk4_at_every_output_time(k1_model):
    """0.5 s of K1 with the extensors ramped up and the flexors ramped down (u changes
    every 20 ms sample): CVODES and a 0.1 ms RK4 agree on q within 1e-6 rad at all
    500 output times (1 ms)."""
    m = k1_model
    plant = Plant(m)
    us = _ramp_commands()
    traj = _run(plant, us)

    out_dt = 1e-3
    np.testing.assert_allclose(traj.t, out_dt * np.arange(1, 501), rtol=0, atol=1e-12)
    u_rows = np.repeat(us, 20, axis=0)  # the command held over its 20 intervals
    np.testing.assert_array_equal(traj.u_applied, u_rows)
    ref = _rk4_fine_grid(m, m.state(), u_rows, m.p_nominal, out_dt, 10)

    q_err = np.abs(traj.x[:, 0] - ref[:, 0])
    assert q_err.max() < 1e-6
    np.testing.assert_allclose(traj.x[:, 2:], ref[:, 2:], atol=5e-7)  # activations (9e-8 seen)
    # Not a trivial comparison: the knee moved a lot and the end state is the last row.
    assert abs(ref[-1, 0] - ref[0, 0]) > math.radians(20.0)
    np.testing.assert_array_equal(plant.x, traj.x[-1])
    assert plant.t == pytest.approx(0.5, abs=1e-12)


# ---------------------------------------------------------------------------- delay


@pytest.mark.parametrize(("dt", "atol"), [(0.02, 2e-8), (0.005, 1e-8)])
def test_delay_shifts_the_command_by_whole_output_intervals(k1_model, dt, atol):
    """A unit step on the extensors at t = 0: with a 25 ms delay the extensor
    activation is exactly 0 over the first 25 output intervals, then the undelayed
    activation 25 ms later. Activation depends on the command history only, so the
    shift is exact up to the integration tolerance (default rtol 1e-8). Observed: 1.2e-8
    at the default 20 ms sample, where the delayed step lands 5 ms into a sample; 1e-9
    at a 5 ms sample, where the 25 ms delay is five whole samples."""
    m = k1_model
    a_ext = m.slices()["a"].start + EXT
    us = np.tile([0.0, 1.0], (round(0.16 / dt), 1))
    fast = _run(Plant(m, dt=dt), us)
    slow_plant = Plant(m, dt=dt, delay_s=0.025)
    assert slow_plant.delay_steps == 25
    slow = _run(slow_plant, us)

    assert np.all(slow.x[:25, a_ext] == 0.0)
    assert slow.x[25, a_ext] > 0.0
    assert fast.x[0, a_ext] > 0.0
    np.testing.assert_allclose(slow.x[25:, a_ext], fast.x[:-25, a_ext], rtol=0, atol=atol)
    assert np.all(slow.x[:, m.slices()["a"].start + FLEX] == 0.0)

    np.testing.assert_array_equal(fast.u_applied, np.tile([0.0, 1.0], (160, 1)))
    np.testing.assert_array_equal(slow.u_applied[:25], np.zeros((25, 2)))
    np.testing.assert_array_equal(slow.u_applied[25:], np.tile([0.0, 1.0], (135, 1)))


@pytest.mark.parametrize(
    ("delay_s", "steps"),
    [(0.0234, 23), (0.0236, 24), (0.0004, 0), (0.0006, 1)],
)
def test_delay_is_rounded_to_the_nearest_output_interval(k1_model, delay_s, steps):
    """Observed: the delay is rounded to the nearest whole output interval (Python
    round), so 23.4 ms acts as 23 ms, 23.6 ms as 24 ms, and a delay under half an
    interval (0.4 ms) silently disappears. (Exact halves follow round-half-even on the
    floating quotient: 12.5 ms -> 12, 13.5 ms -> 14, 25.5 ms -> 25.)

    One output interval per sample here, so the delayed step in u falls on a sample
    boundary (a step inside a sample is covered by the tests below)."""
    m = k1_model
    assert Plant(m, delay_s=delay_s).delay_steps == steps  # the default 20 ms sample
    plant = Plant(m, dt=1e-3, output_dt=1e-3, delay_s=delay_s)
    assert plant.delay_steps == steps
    traj = _run(plant, np.tile([0.0, 1.0], (40, 1)))
    a_ext = traj.x[:, m.slices()["a"].start + EXT]
    assert np.all(a_ext[:steps] == 0.0)
    assert a_ext[steps] > 0.0
    assert np.all(traj.u_applied[:steps, EXT] == 0.0)
    assert np.all(traj.u_applied[steps:, EXT] == 1.0)


# A command that changes inside a sample (any delay that is not a whole number of
# samples) once made CVODES fail its error test in one multi-point call (casadi #3189);
# the plant now restarts the integrator at each change. These tests guard that.


def _ramp_commands(n_steps: int = 25) -> np.ndarray:
    ramp = np.arange(n_steps) / (n_steps - 1)
    return np.column_stack([0.4 * (1.0 - ramp), 0.9 * ramp])


def test_unit_step_landing_inside_a_sample_integrates(k1_model):
    """23 ms delay: the step reaches the muscle 3 ms into the second sample. Same
    activation as a plant stepped once per output interval (where u only ever
    changes between integrator calls)."""
    m = k1_model
    us = np.tile([0.0, 1.0], (4, 1))
    fine = _run(Plant(m, dt=1e-3, output_dt=1e-3, delay_s=0.023), np.repeat(us, 20, axis=0))
    coarse = _run(Plant(m, delay_s=0.023), us)
    np.testing.assert_allclose(coarse.x, fine.x, rtol=1e-5, atol=1e-6)  # CVODES tolerance level


def test_delayed_ramp_matches_rk4_on_the_delayed_command(k1_model):
    """The accuracy test's ramp through a 25 ms delay: RK4 on the command shifted by
    25 output intervals."""
    m = k1_model
    us = _ramp_commands()
    traj = _run(Plant(m, delay_s=0.025), us)
    u_rows = np.vstack([np.zeros((25, 2)), np.repeat(us, 20, axis=0)[:-25]])
    np.testing.assert_array_equal(traj.u_applied, u_rows)
    ref = _rk4_fine_grid(m, m.state(), u_rows, m.p_nominal, 1e-3, 10)
    assert np.abs(traj.x[:, 0] - ref[:, 0]).max() < 1e-6


def test_imu_closed_loop_plant_runs_a_varying_command(k1_problem):
    """The IMU closed-loop plant of K1 (25 ms delay) under 1 s of a varying command."""
    plant = Plant.from_problem(k1_problem, noise="imu")
    assert plant.delay_steps == 25
    rng = np.random.default_rng(0)
    _run(plant, rng.uniform(0.0, 1.0, (50, 2)))
    assert plant.t == pytest.approx(1.0)


def test_delayed_command_is_not_changed_by_reusing_the_callers_buffer(k1_model):
    plant = Plant(k1_model, delay_s=0.025)
    u = np.array([0.0, 1.0])
    plant.step(u)  # applied over 25..45 ms
    u[:] = 0.0  # the caller reuses its buffer for the next command
    second = plant.step(u)  # covers 20..40 ms
    np.testing.assert_array_equal(second.u_applied[:5], np.zeros((5, 2)))
    np.testing.assert_array_equal(second.u_applied[5:], np.tile([0.0, 1.0], (15, 1)))


# ------------------------------------------------------------------------- mismatch


def _extensor_torque_by_hand(q: float, a: float, scale: float) -> float:
    """Anderson knee extensors at rest: -scale a 210 * 0.45 cos(1.258 (q - 1.133))."""
    return -scale * a * 210.0 * 0.45 * math.cos(1.258 * (q - 1.133))


def test_strength_mismatch_scales_the_muscle_torque_through_p(k1_model):
    m = k1_model
    x = m.state([math.radians(60.0)], [0.0], [0.3, 0.7])
    nominal = float(m.outputs(x=x, u=[0, 0], p=m.p_nominal)["tau_muscle"])
    weak = float(m.outputs(x=x, u=[0, 0], p=m.parameters(strength_scale=0.8))["tau_muscle"])
    assert weak == pytest.approx(0.8 * nominal, rel=1e-12)
    # Per group: only the extensors weaker (p order follows the stimulated order).
    x_ext = m.state([math.radians(60.0)], [0.0], [0.0, 0.7])
    x_flex = m.state([math.radians(60.0)], [0.0], [0.3, 0.0])
    t_ext = float(m.outputs(x=x_ext, u=[0, 0])["tau_muscle"])
    t_flex = float(m.outputs(x=x_flex, u=[0, 0])["tau_muscle"])
    mixed = float(
        m.outputs(x=x, u=[0, 0], p=m.parameters(strength_scale=[1.0, 0.8]))["tau_muscle"]
    )
    assert mixed == pytest.approx(t_flex + 0.8 * t_ext, rel=1e-12)
    assert t_ext < 0 < t_flex


def test_weaker_plant_lifts_the_knee_less_and_settles_where_its_torque_balances(
    k1_model,
):
    """u = 0.6 on the extensors for 1 s, nominal and 20 % weaker plant on the same
    model object: the weak knee ends less extended. Both settle (qd ~ 0), and at each
    settled angle the load (gravity minus passive and seat moments) equals the
    hand-computed Anderson torque times the plant's strength, 1.0 or 0.8."""
    m = k1_model
    limb_gravity = m.limb.gravity_torque
    us = np.tile([0.0, 0.6], (50, 1))  # 1 s
    at_1s, settled = {}, {}
    for scale in (1.0, 0.8):
        plant = Plant(m, m.parameters(strength_scale=scale))
        assert plant.model is m  # a plant of the same model; only p differs
        _run(plant, us)
        at_1s[scale] = plant.x.copy()
        _run(plant, np.tile([0.0, 0.6], (100, 1)))  # 2 s more to settle
        settled[scale] = plant.x.copy()
    for x in (at_1s, settled):
        assert x[0.8][0] > x[1.0][0] + math.radians(1.0)  # less extended (flexion larger)
        assert x[0.8][0] < math.radians(60.0)  # both really lifted from 90 deg
    for scale, x in settled.items():
        assert abs(x[1]) < 1e-4  # rad/s: at rest
        out = m.outputs(x=x, u=[0.0, 0.6], p=m.parameters(strength_scale=scale))
        q_full = _arr(out["q_full"])
        load = float(_arr(limb_gravity(q_full))[KNEE]) - float(out["tau_passive"]) - float(
            out["tau_seat"]
        )
        by_hand = _extensor_torque_by_hand(x[0], x[3], scale)
        assert load == pytest.approx(by_hand, rel=1e-5, abs=1e-6)
    # The nominal plant's torque law at the weak plant's angle is 1/0.8 of what held it.
    x_w = settled[0.8]
    nominal_there = float(m.outputs(x=x_w, u=[0.0, 0.6])["tau_muscle"])
    weak_there = float(
        m.outputs(x=x_w, u=[0.0, 0.6], p=m.parameters(strength_scale=0.8))["tau_muscle"]
    )
    assert weak_there / nominal_there == pytest.approx(0.8, rel=1e-12)


# -------------------------------------------------------------------------- fatigue


def _riener_closed_form(t, prm, lam: float):
    """fit(t) from fit(0) = 1 at constant a = 1: linear ODE, exponential approach."""
    inv_T = lam / prm.T_fat + (1.0 - lam) / prm.T_rec
    T = 1.0 / inv_T
    fit_inf = (prm.fit_min * lam / prm.T_fat + (1.0 - lam) / prm.T_rec) * T
    return fit_inf + (1.0 - fit_inf) * np.exp(-np.asarray(t) / T)


def test_plant_fatigue_follows_riener_then_recovers_with_t_rec(k1):
    problem = k1
    assert COARSE.plant_fatigue is True and not problem.model.fatigue  # the plant's only
    plant = Plant.from_problem(problem, COARSE, noise=NOMINAL_NOISE)
    assert plant.output_dt == 0.02
    m = plant.model
    assert m.fatigue and m.nx == 6 and problem.x0.shape == (4,)
    sl = m.slices()
    np.testing.assert_array_equal(plant.x[:4], problem.x0)
    np.testing.assert_array_equal(plant.x[sl["fit"]], [1.0, 1.0])
    assert m.device.frequency_hz == 50.0
    lam = frequency_factor(50.0)
    assert lam == pytest.approx(1.0 - 0.6 + 0.6 * 0.25, rel=1e-15)  # 0.55

    fit_ext, fit_flex = sl["fit"].start + EXT, sl["fit"].start + FLEX
    work = _run(plant, np.tile([0.0, 1.0], (1000, 1)))  # 20 s
    prm = m.muscles["knee_extensors"]
    expected = _riener_closed_form(work.t, prm, lam)
    late = work.t >= 0.5
    rel = np.abs(work.x[late, fit_ext] - expected[late]) / expected[late]
    assert rel.max() < 0.02
    assert work.x[-1, fit_ext] < 0.85  # fatigue really happened
    # The activation lag only makes the muscle fatigue later, never earlier; the rate is
    # linear in a, so the lag acts as a dead time of about int (1 - a) dt ~ tau_act.
    assert np.all(work.x[:, fit_ext] >= expected - 1e-9)
    lagged = _riener_closed_form(work.t - prm.tau_act, prm, lam)
    np.testing.assert_allclose(work.x[late, fit_ext], lagged[late], rtol=2e-4)
    np.testing.assert_allclose(work.x[:, fit_flex], 1.0, atol=1e-12)  # never stimulated

    rest = _run(plant, np.zeros((500, 2)))  # 10 s at u = 0
    fit = rest.x[:, fit_ext]
    a_ext = rest.x[:, sl["a"].start + EXT]
    i0 = int(np.searchsorted(rest.t, 22.0 - 1e-9))
    assert a_ext[i0] < 1e-5  # activation gone: dfit/dt = (1 - fit) / T_rec
    assert np.all(np.diff(fit[i0:]) > 0)  # recovering from then on
    # Closed form of the pure recovery from 22 s on...
    t_rel = rest.t[i0:] - rest.t[i0]
    np.testing.assert_allclose(
        1.0 - fit[i0:], (1.0 - fit[i0]) * np.exp(-t_rel / prm.T_rec), rtol=1e-6
    )
    # ...and the rate at one point (central difference).
    i = i0 + 200
    rate = (fit[i + 1] - fit[i - 1]) / (rest.t[i + 1] - rest.t[i - 1])
    assert rate == pytest.approx((1.0 - fit[i]) / prm.T_rec, rel=1e-5)


# -------------------------------------------------------------------------- sensors


def _measure_many(sensor: JointSensor, n: int, t: float, q, qd):
    ms = [sensor.measure(t, q, qd) for _ in range(n)]
    return np.array([m.q for m in ms]), np.array([m.qd for m in ms])


def test_same_seed_same_measurements_different_seed_different():
    q, qd = np.full(5, 0.3), np.full(5, -0.2)

    def sequence(seed: int, case=IMU_NOISE):
        s = JointSensor(case, 5, seed)
        return np.concatenate(
            [np.concatenate(_measure_many(s, 1, 0.1 * k, q, qd)).ravel() for k in range(20)]
        )

    np.testing.assert_array_equal(sequence(7), sequence(7))
    np.testing.assert_array_equal(sequence(7, NOMINAL_NOISE), sequence(7, NOMINAL_NOISE))
    assert np.all(sequence(7) != sequence(8))
    assert np.all(sequence(7, NOMINAL_NOISE) != sequence(8, NOMINAL_NOISE))


def test_plant_measure_reads_the_plant_state_through_its_sensor(k1_model):
    sensor = JointSensor(NOMINAL_NOISE, k1_model.nq, seed=5)
    plant = Plant(k1_model, sensor=sensor)
    plant.step([0.0, 0.5])
    twin = JointSensor(NOMINAL_NOISE, k1_model.nq, seed=5)
    got, want = plant.measure(), twin.measure(plant.t, plant.q, plant.qd)
    assert isinstance(got, Measurement)
    assert got.t == pytest.approx(0.02, abs=1e-15)
    np.testing.assert_array_equal(got.q, want.q)
    np.testing.assert_array_equal(got.qd, want.qd)
    assert got.q[0] != plant.q[0]  # noisy
    exact = Plant(k1_model).measure()  # no sensor: exact
    np.testing.assert_array_equal(exact.q, k1_model.state()[:1])


@pytest.mark.parametrize("case", [NOMINAL_NOISE, IMU_NOISE], ids=lambda c: c.name)
def test_noise_std_and_mean_match_the_noise_case(case):
    n, t = 4000, 7.3
    q, qd = np.radians([90.0, -10.0, 5.0, 45.0, 0.0]), np.array([-0.5, 0.0, 0.1, 1.0, 2.0])
    sensor = JointSensor(case, 5, seed=11)
    qm, qdm = _measure_many(sensor, n, t, q, qd)
    sq, sqd = math.radians(case.q_noise_deg), math.radians(case.qd_noise_deg_s)
    np.testing.assert_allclose((qm - q).std(axis=0, ddof=1), sq, rtol=0.05)
    np.testing.assert_allclose((qdm - qd).std(axis=0, ddof=1), sqd, rtol=0.05)
    # Means: q is offset by the bias at t (zero without bias), qd is unbiased; 4.5 SE.
    bias = sensor.bias(t)
    np.testing.assert_allclose((qm - q).mean(axis=0), bias, atol=4.5 * sq / math.sqrt(n))
    np.testing.assert_allclose((qdm - qd).mean(axis=0), 0.0, atol=4.5 * sqd / math.sqrt(n))
    if case.bias_max_deg == 0:
        np.testing.assert_array_equal(bias, 0.0)
    else:
        # The bias shows in the means where it is well above the standard error.
        big = np.abs(bias) > 8 * sq / math.sqrt(n)
        assert big.any()
        assert np.all(np.abs((qm - q).mean(axis=0)[big]) > 4 * sq / math.sqrt(n))


def test_nominal_noise_has_no_bias_at_any_time():
    sensor = JointSensor(NOMINAL_NOISE, 5, seed=3)
    for t in np.linspace(0.0, 200.0, 401):
        np.testing.assert_array_equal(sensor.bias(t), np.zeros(5))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_imu_bias_is_bounded_drifts_and_is_slow(seed):
    """Bounded by bias_max over [0, 200] s, a range above 0.5 deg within 100 s, and a
    change over 0.1 s below the documented model's bound 2 pi bias_max / T_min * 0.1 s
    (T_min = 20 s: 0.094 deg)."""
    sensor = JointSensor(IMU_NOISE, 5, seed)
    ts = np.arange(0.0, 200.0 + 1e-9, 0.01)
    b = np.degrees(np.array([sensor.bias(t) for t in ts]))  # (n_t, 5) deg
    assert np.abs(b).max() <= IMU_NOISE.bias_max_deg
    first_100 = b[ts <= 100.0]
    spread = first_100.max(axis=0) - first_100.min(axis=0)
    assert spread.max() > 0.5
    assert np.all(spread > 0.5)  # with periods <= 60 s every joint drifts
    change = np.abs(b[10:] - b[:-10])  # over 0.1 s
    bound = 2 * math.pi * IMU_NOISE.bias_max_deg / 20.0 * 0.1
    assert change.max() < bound
    assert change.max() > 0.0


# ---------------------------------------------------------------------- recruitment


def _smooth_recruitment_by_hand(u: float, u_thr: float, u_sat: float, sharp: float) -> float:
    k = sharp / (u_sat - u_thr)

    def sp(z):
        return math.log1p(math.exp(k * z)) / k

    def g(v):
        return sp(v - u_thr) - sp(v - u_sat)

    return (g(u) - g(0.0)) / (g(1.0) - g(0.0))


def test_from_problem_plant_uses_piecewise_recruitment(k1_problem):
    plant = Plant.from_problem(k1_problem)
    assert plant.model.recruitment is Recruitment.PIECEWISE
    assert k1_problem.model.recruitment is Recruitment.SMOOTH
    prm = plant.model.muscles["knee_extensors"]
    u_low = 0.1
    assert u_low < prm.u_thr == pytest.approx(20.0 / 130.0)

    sl = plant.model.slices()
    traj = _run(plant, np.full((10, 2), u_low))  # 0.2 s below threshold
    assert np.all(traj.x[:, sl["a"]] == 0.0)
    # Above threshold the same plant does activate (the zero above is recruitment).
    above = _run(plant, np.full((2, 2), 0.2))
    assert np.all(above.x[-1, sl["a"]] > 0.0)

    x0 = k1_problem.x0
    da_smooth = _arr(k1_problem.model.ode(x0, [u_low, u_low], k1_problem.model.p_nominal))[2:]
    assert np.all(da_smooth > 0.0)
    # The smooth ramp's r(0.1) by hand; at a = 0 and r > 0 the rate is r / tau with tau
    # blended toward tau_act by sigmoid(50 r).
    for k, g in enumerate(k1_problem.model.stimulated):
        p = k1_problem.model.muscles[g]
        r = _smooth_recruitment_by_hand(u_low, p.u_thr, p.u_sat, p.recruitment_sharpness)
        w = 1.0 / (1.0 + math.exp(-p.tau_switch_sharpness * r))
        tau = p.tau_deact + (p.tau_act - p.tau_deact) * w
        assert da_smooth[k] == pytest.approx(r / tau, rel=1e-10)
        assert 0.0 < r < 0.05  # small
    x0_plant = plant.model.state()
    da_pw = _arr(plant.model.ode(x0_plant, [u_low, u_low], plant.model.p_nominal))
    np.testing.assert_array_equal(da_pw[sl["a"]], 0.0)


def test_from_problem_wires_mismatch_noise_and_delay(k1_problem):
    plant = Plant.from_problem(k1_problem, noise="imu", seed=4, fatigue=False)
    assert not plant.model.fatigue and plant.model.nx == 4
    np.testing.assert_allclose(plant.p, [-0.2, -0.2, 0.0, 0.0, 0.0], atol=1e-15)  # x 0.8
    assert plant.delay_steps == 25  # IMU case: 25 ms at 1 ms output
    assert plant.sensor.noise is IMU_NOISE
    assert (plant.dt, plant.output_dt) == (k1_problem.dt, 1e-3)
    np.testing.assert_array_equal(plant.x, k1_problem.x0)
    with pytest.raises(ConfigError, match=r"noise must be a NoiseCase or one of \['nominal'"):
        Plant.from_problem(k1_problem, noise="gps")
