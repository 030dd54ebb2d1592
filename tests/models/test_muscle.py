"""Muscle-group model: recruitment, activation, torque, fatigue and stimulator units."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models.chain import LEG5_ROM_DEG
from emsmpc.models.muscle import (
    MUSCLE_GROUP_NAMES,
    MUSCLE_GROUPS,
    DeviceProfile,
    MuscleGroupParameters,
    activation_rate,
    charge_per_phase_uC,
    default_muscle_parameters,
    fitness_rate,
    force_length,
    force_velocity,
    frequency_factor,
    muscle_group,
    muscle_torque,
    recruitment_piecewise,
    recruitment_smooth,
    stimulus,
)

PARAMS = default_muscle_parameters()
JOINTS = list(LEG5_ROM_DEG)  # q order
RECRUITMENTS = {"smooth": recruitment_smooth, "piecewise": recruitment_piecewise}


def elementwise(n: int, build) -> ca.Function:
    """An SX Function of n-vectors (the model functions are elementwise)."""
    x = ca.SX.sym("x", n)
    y = ca.SX.sym("y", n)
    return ca.Function("f", [x, y], [build(x, y)])


def call(f: ca.Function, *args) -> np.ndarray:
    return np.array(f(*args), dtype=float).ravel()


def rk4(rate, x0: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """Fixed-step RK4 of dx/dt = rate(x); returns the (steps + 1, n) trajectory."""
    xs = [np.asarray(x0, dtype=float)]
    x = xs[0]
    for _ in range(steps):
        k1 = rate(x)
        k2 = rate(x + 0.5 * dt * k1)
        k3 = rate(x + 0.5 * dt * k2)
        k4 = rate(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
    return np.array(xs)


def crossing_time(t: np.ndarray, x: np.ndarray, level: float) -> float:
    """Time at which a monotone trajectory x(t) passes level (linear interpolation)."""
    if x[-1] < x[0]:
        return float(np.interp(level, x[::-1], t[::-1]))
    return float(np.interp(level, x, t))


# ------------------------------------------------------------------------- groups


def test_ten_groups_in_documented_order():
    assert [(g.name, g.joint, g.sign) for g in MUSCLE_GROUPS] == [
        ("hip_flexors", 0, 1), ("hip_extensors", 0, -1),
        ("hip_abductors", 1, 1), ("hip_adductors", 1, -1),
        ("hip_internal_rotators", 2, 1), ("hip_external_rotators", 2, -1),
        ("knee_flexors", 3, 1), ("knee_extensors", 3, -1),
        ("ankle_dorsiflexors", 4, 1), ("ankle_plantarflexors", 4, -1),
    ]
    assert list(PARAMS) == list(MUSCLE_GROUP_NAMES)
    for g in MUSCLE_GROUPS:
        assert (PARAMS[g.name].joint, PARAMS[g.name].sign) == (g.joint, g.sign)
    with pytest.raises(ConfigError, match="quads"):
        muscle_group("quads")


def test_default_torques_are_anderson_and_placeholders():
    t_max = {n: p.T_max_able for n, p in PARAMS.items()}
    assert t_max == {
        "hip_internal_rotators": 40.0, "hip_external_rotators": 40.0,
        "hip_abductors": 100.0, "hip_adductors": 100.0,
        "hip_flexors": 146.0, "hip_extensors": 207.0,
        "knee_flexors": 112.0, "knee_extensors": 210.0,
        "ankle_dorsiflexors": 42.5, "ankle_plantarflexors": 122.0,
    }
    for p in PARAMS.values():
        assert p.fes_fraction == 0.45
        assert (p.tau_act, p.tau_deact) == (0.10, 0.15)
        assert p.u_thr == pytest.approx(20 / 130) and p.u_sat == pytest.approx(60 / 130)
    # omega_max from Anderson's c4, c5 (Anderson 2007 Table 3 via the RBDL transcription)
    expected = {"hip_extensors": 6.5, "hip_flexors": 8.9, "knee_extensors": 20.0,
                "knee_flexors": 26.6, "ankle_plantarflexors": 11.8, "ankle_dorsiflexors": 17.3}
    for name, w in expected.items():
        assert PARAMS[name].omega_max == pytest.approx(w, abs=0.05)


# -------------------------------------------------------------------- recruitment


@pytest.mark.parametrize("form", list(RECRUITMENTS))
@pytest.mark.parametrize("name", MUSCLE_GROUP_NAMES)
def test_recruitment_monotone_with_exact_endpoints(form, name):
    p = PARAMS[name]
    rec = RECRUITMENTS[form]
    u = np.linspace(0.0, 1.0, 4001)
    f = elementwise(u.size, lambda x, _y: rec(x, p))
    r = call(f, u, u)
    assert r[0] == 0.0 and r[-1] == 1.0
    assert float(rec(0.0, p)) == 0.0 and float(rec(1.0, p)) == 1.0
    assert np.all(np.diff(r) >= 0.0)
    if form == "smooth":
        assert np.all(np.diff(r) > 0.0)  # never flat: the NLP always sees a gradient
    assert np.all((r >= 0.0) & (r <= 1.0))


def test_piecewise_recruitment_values_and_smooth_closeness():
    p = PARAMS["knee_extensors"]
    assert float(recruitment_piecewise(20 / 130, p)) == pytest.approx(0.0, abs=1e-15)
    assert float(recruitment_piecewise(40 / 130, p)) == pytest.approx(0.5)
    assert float(recruitment_piecewise(60 / 130, p)) == pytest.approx(1.0)
    u = np.linspace(0, 1, 1001)
    f = elementwise(u.size, lambda x, _y: recruitment_smooth(x, p) - recruitment_piecewise(x, p))
    assert np.max(np.abs(call(f, u, u))) < 0.08  # softplus corners: log(2)/10 ~ 0.07


def test_smooth_forms_have_finite_gradients_in_sx():
    p = PARAMS["knee_extensors"]
    u, a, q, qd = (ca.SX.sym(s) for s in ("u", "a", "q", "qd"))
    expr = ca.vertcat(
        recruitment_smooth(u, p),
        activation_rate(a, recruitment_smooth(u, p), p),
        muscle_torque(a, q, qd, p),
    )
    jac = ca.Function("j", [u, a, q, qd], [ca.jacobian(expr, ca.vertcat(u, a, q, qd))])
    for point in [(0, 0, 0, 0), (1, 1, 1, -1), (0.2, 0.5, 2.0, 1e-9), (0.5, 0.5, 1.0, 30.0)]:
        assert np.all(np.isfinite(np.array(jac(*point), dtype=float)))


# --------------------------------------------------------------------- activation


@pytest.mark.parametrize("form", list(RECRUITMENTS))
def test_activation_stays_in_unit_interval(form):
    p = PARAMS["knee_extensors"]
    rng = np.random.default_rng(1)
    a0 = np.repeat(np.linspace(0.0, 1.0, 11), 11)
    u_levels = np.tile(np.linspace(0.0, 1.0, 11), 11)
    n = a0.size
    rec = RECRUITMENTS[form]
    f = elementwise(n, lambda a, u: activation_rate(a, rec(u, p), p))
    a, dt = a0.copy(), 2e-3
    for _ in range(5):  # five random intensity segments of 0.3 s each
        u = u_levels if _ == 0 else rng.uniform(0.0, 1.0, n)
        traj = rk4(lambda x, u=u: call(f, x, u), a, dt, 150)
        assert traj.min() >= -1e-12 and traj.max() <= 1.0 + 1e-12
        a = traj[-1]
    # invariance of [0, 1]: the rate points inward on both edges
    u = np.linspace(0.0, 1.0, n)
    assert np.all(call(f, np.zeros(n), u) >= 0.0)
    assert np.all(call(f, np.ones(n), u) <= 0.0)


@pytest.mark.parametrize("taus", [(0.10, 0.15), (0.05, 0.30), (0.2, 0.1)])
def test_step_responses_reach_63_percent_in_tau(taus):
    p = dataclasses.replace(PARAMS["knee_extensors"], tau_act=taus[0], tau_deact=taus[1])
    level = 1.0 - math.exp(-1.0)
    dt = 1e-4
    rise = rk4(lambda a: np.array([float(activation_rate(a[0], 1.0, p))]), [0.0], dt, 8000)
    fall = rk4(lambda a: np.array([float(activation_rate(a[0], 0.0, p))]), [1.0], dt, 8000)
    t = np.arange(rise.shape[0]) * dt
    t_rise = crossing_time(t, rise[:, 0], level)
    t_fall = crossing_time(t, fall[:, 0], 1.0 - level)
    assert t_rise == pytest.approx(p.tau_act, rel=0.05)
    assert t_fall == pytest.approx(p.tau_deact, rel=0.05)
    # in fact much tighter than 5 %: the blend is exact to 1e-8 over the first tau
    assert t_rise == pytest.approx(p.tau_act, rel=1e-3)
    assert t_fall == pytest.approx(p.tau_deact, rel=1e-3)


# ------------------------------------------------------------------------- torque


def test_knee_extensor_torque_at_60_deg_by_hand():
    p = PARAMS["knee_extensors"]
    q = math.radians(60.0)
    f_l = math.cos(1.258 * (q - 1.133))  # Anderson knee extension c2, c3
    for a, fit in [(1.0, 1.0), (0.7, 1.0), (0.7, 0.8)]:
        expected = -a * fit * 210.0 * 0.45 * f_l * 1.0  # f_v(0) = 1
        assert float(muscle_torque(a, q, 0.0, p, fit)) == pytest.approx(expected, rel=1e-12)
    assert float(muscle_torque(0.7, q, 0.0, p)) == pytest.approx(-65.765, abs=1e-3)
    # extending at 2 rad/s = shortening: Anderson's concentric hyperbola by hand
    c4, c5, w = 1.517, 3.952, 2.0
    f_v = (2 * c4 * c5 + w * (c5 - 3 * c4)) / (2 * c4 * c5 + w * (2 * c5 - 4 * c4))
    expected = -0.7 * 210.0 * 0.45 * f_l * f_v
    assert float(muscle_torque(0.7, q, -2.0, p)) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("name", MUSCLE_GROUP_NAMES)
def test_each_group_pushes_its_anatomical_direction(name):
    p = PARAMS[name]
    lo, hi = LEG5_ROM_DEG[JOINTS[p.joint]]
    q = np.radians(np.linspace(lo, hi, 41))
    for qd in (-3.0, 0.0, 3.0):
        f = elementwise(q.size, lambda x, _y, qd=qd: muscle_torque(0.5, x, qd, p))
        tau = call(f, q, q)
        assert np.all(np.sign(tau) == p.sign), (name, qd)
    assert float(muscle_torque(0.0, 0.3, 0.0, p)) == 0.0


@pytest.mark.parametrize("name", MUSCLE_GROUP_NAMES)
def test_force_length_positive_and_peaks_at_c3(name):
    p = PARAMS[name]
    q = np.linspace(-3.0, 3.0, 601)
    f = elementwise(q.size, lambda x, _y: force_length(x, p))
    fl = call(f, q, q)
    assert np.all(fl >= p.fl_floor) and np.all(fl <= 1.0)
    assert float(force_length(p.c3, p)) == 1.0


@pytest.mark.parametrize("name", MUSCLE_GROUP_NAMES)
def test_force_velocity_shape(name):
    p = PARAMS[name]
    assert float(force_velocity(0.0, p)) == 1.0
    for eps in (1e-9, -1e-9):
        assert float(force_velocity(eps, p)) == pytest.approx(1.0, abs=1e-6)
    # shortening = moving the joint in the group's own direction
    v = np.linspace(0.0, p.omega_max, 501)
    f = elementwise(v.size, lambda x, _y: force_velocity(p.sign * x, p))
    fv = call(f, v, v)
    assert np.all(np.diff(fv) < 0.0)
    assert fv[-1] == pytest.approx(0.0, abs=1e-12)
    assert float(force_velocity(p.sign * 2 * p.omega_max, p)) == 0.0
    # lengthening: a bounded rise above 1
    fe = call(f, -v, -v)
    assert np.all(np.diff(fe) >= 0.0) and fe[1] > 1.0 and fe.max() <= p.fv_ecc_max
    assert fe[-1] == pytest.approx(p.fv_ecc_max, abs=0.05)


def test_force_velocity_is_anderson_for_sagittal_groups():
    for name in ("hip_flexors", "hip_extensors", "knee_flexors", "knee_extensors",
                 "ankle_dorsiflexors"):
        p = PARAMS[name]
        for w in (0.5, 2.0, 0.5 * p.omega_max):
            c4, c5 = p.c4, p.c5
            anderson = (2 * c4 * c5 + w * (c5 - 3 * c4)) / (2 * c4 * c5 + w * (2 * c5 - 4 * c4))
            assert float(force_velocity(p.sign * w, p)) == pytest.approx(anderson, rel=1e-12)


# ------------------------------------------------------------------------ fatigue


def test_full_activation_fatigues_with_t_fat():
    p = PARAMS["knee_extensors"]
    dt, steps = 0.05, 2400  # 120 s
    traj = rk4(lambda x: np.array([float(fitness_rate(x[0], 1.0, p))]), [1.0], dt, steps)
    t = np.arange(steps + 1) * dt
    analytic = 0.2 + 0.8 * np.exp(-t / 30.0)
    assert np.max(np.abs(traj[:, 0] - analytic)) < 1e-9
    assert traj[600, 0] == pytest.approx(0.2 + 0.8 * math.exp(-1.0), abs=1e-9)  # t = T_fat
    assert traj[-1, 0] > 0.2


def test_rest_recovers_with_t_rec():
    p = PARAMS["knee_extensors"]
    dt, steps = 0.05, 3000  # 150 s
    traj = rk4(lambda x: np.array([float(fitness_rate(x[0], 0.0, p))]), [0.3], dt, steps)
    t = np.arange(steps + 1) * dt
    analytic = 1.0 - 0.7 * np.exp(-t / 50.0)
    assert np.max(np.abs(traj[:, 0] - analytic)) < 1e-9
    assert float(fitness_rate(1.0, 0.0, p)) == 0.0


def test_frequency_factor():
    assert float(frequency_factor(20.0)) == pytest.approx(0.424)
    assert float(frequency_factor(30.0)) == pytest.approx(0.454)
    assert float(frequency_factor(50.0)) == pytest.approx(0.55)
    assert float(frequency_factor(100.0)) == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="beta"):
        frequency_factor(30.0, beta=1.5)


# --------------------------------------------------------------------- stimulator


def test_stimulus_mapping_and_charge():
    dev = DeviceProfile()
    assert (dev.max_current_ma, dev.max_pulse_width_us, dev.max_frequency_hz) == (130, 500, 50)
    assert [float(v) for v in stimulus(0.5, dev)] == [65.0, 300.0]
    assert float(charge_per_phase_uC(1.0, dev)) == pytest.approx(39.0)  # 130 mA x 300 us
    assert float(charge_per_phase_uC(0.0, dev)) == 0.0
    assert float(charge_per_phase_uC(1.7, dev)) == pytest.approx(39.0)  # u clipped to 1
    full = DeviceProfile(mode="current", pulse_width_us=500.0)
    assert float(charge_per_phase_uC(1.0, full)) == pytest.approx(65.0)  # RehaStim2 limit
    pw = DeviceProfile(mode="pulse_width", pulse_width_us=500.0)
    assert [float(v) for v in stimulus(0.5, pw)] == [130.0, 250.0]
    assert float(charge_per_phase_uC(1.0, pw)) == pytest.approx(65.0)
    u = ca.SX.sym("u")
    assert isinstance(charge_per_phase_uC(u, dev), ca.SX)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"current_ma": 150.0}, "current_ma"),
        ({"max_current_ma": 0.0}, "max_current_ma"),
        ({"max_pulse_width_us": -1.0}, "max_pulse_width_us"),
        ({"max_frequency_hz": 0.0}, "max_frequency_hz"),
        ({"pulse_width_us": 600.0}, "pulse_width_us"),
        ({"frequency_hz": 80.0}, "frequency_hz"),
        ({"mode": "voltage"}, "mode"),
    ],
)
def test_invalid_device_raises(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        DeviceProfile(**kwargs)


# --------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"u_thr": 0.5, "u_sat": 0.3}, "u_sat"),
        ({"u_sat": 0.1}, "u_sat"),
        ({"u_sat": 1.2}, "u_sat"),
        ({"u_thr": -0.1}, "u_thr"),
        ({"tau_act": 0.0}, "tau_act"),
        ({"tau_deact": -0.1}, "tau_deact"),
        ({"fes_fraction": 0.0}, "fes_fraction"),
        ({"fes_fraction": 1.5}, "fes_fraction"),
        ({"T_max_able": -10.0}, "T_max_able"),
        ({"T_fat": 0.0}, "T_fat"),
        ({"T_rec": -5.0}, "T_rec"),
        ({"fit_min": 1.0}, "fit_min"),
        ({"omega_max": 0.0}, "omega_max"),
        ({"fv_ecc_max": 0.9}, "fv_ecc_max"),
        ({"c2": float("nan")}, "c2"),
    ],
)
def test_invalid_parameters_raise_config_error(kwargs, field):
    with pytest.raises(ConfigError, match=field) as err:
        dataclasses.replace(PARAMS["knee_extensors"], **kwargs)
    assert "knee_extensors" in str(err.value)
    assert "got" in str(err.value)


def test_invalid_name_and_anderson_coefficients():
    with pytest.raises(ConfigError, match="name"):
        MuscleGroupParameters("quadriceps", T_max_able=210.0)
    with pytest.raises(ConfigError, match="ankle_plantarflexors"):
        # plantarflexor c4, c5 alone give no zero crossing: omega_max must be given
        MuscleGroupParameters("ankle_plantarflexors", T_max_able=122.0, c4=0.987, c5=3.558)
    assert MuscleGroupParameters("knee_extensors", T_max_able=1.0).omega_max == 8.0
