"""The assembled leg ODE: shapes, physics of the actuation, locking, oracles."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import fsolve

from emsmpc.errors import ModelError
from emsmpc.models.leg import LegModel
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES, force_length, muscle_group
from emsmpc.models.passive import PassiveParameters
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp import problems
from emsmpc.sim.plant import Plant

SEATED = np.radians([90.0, 0.0, 0.0, 90.0, 0.0])
K1_LOCKS = {j: SEATED[i] for i, j in enumerate(JOINT_NAMES) if j != "knee_flexion"}


@pytest.fixture(scope="module")
def l5_model() -> LegModel:
    return problems.l5().model


@pytest.fixture(scope="module")
def k1_model() -> LegModel:
    return problems.k1().model


def _arr(v) -> np.ndarray:
    return np.array(v, dtype=float).ravel()


def _random_x(m: LegModel, rng: np.random.Generator) -> np.ndarray:
    q = rng.uniform(m.q_min, m.q_max)
    return m.state(q, rng.normal(0, 1.0, m.nq), rng.uniform(0, 1, m.n_stim))


def test_sizes_names_and_default_p(k1_model, l5_model):
    assert (k1_model.nx, k1_model.nu, k1_model.np_) == (4, 2, 5)
    assert (l5_model.nx, l5_model.nu, l5_model.np_) == (20, 10, 25)
    assert l5_model.u_names == MUSCLE_GROUP_NAMES
    assert k1_model.u_names == ("knee_flexors", "knee_extensors")
    assert k1_model.ode.name_in() == ["x", "u", "p"]
    assert k1_model.ode.name_out() == ["xdot"]
    x, u = k1_model.state(a=0.3), np.array([0.2, 0.6])
    with_default = _arr(k1_model.ode(x=x, u=u)["xdot"])
    explicit = _arr(k1_model.ode(x, u, k1_model.p_nominal))
    np.testing.assert_array_equal(with_default, explicit)
    fat = problems.l5(fatigue=True).model
    assert fat.nx == l5_model.nx + l5_model.n_stim
    assert fat.x_names[-1] == "fit_ankle_plantarflexors"


def test_stimulated_order_is_canonical_whatever_the_input():
    m = LegModel(stimulated=["ankle_plantarflexors", "hip_flexors"], seat=False)
    assert m.stimulated == ("hip_flexors", "ankle_plantarflexors")


def test_ode_jacobian_matches_finite_differences(l5_model):
    m = l5_model
    x, u, p = (ca.SX.sym(s, n) for s, n in (("x", m.nx), ("u", m.nu), ("p", m.np_)))
    xdot = m.ode(x, u, p)
    jac = ca.Function("J", [x, u, p], [ca.jacobian(xdot, ca.vertcat(x, u, p))])
    rng = np.random.default_rng(3)
    for _ in range(5):
        x0 = _random_x(m, rng)
        u0 = rng.uniform(0.05, 0.95, m.nu)
        p0 = rng.normal(0, 0.1, m.np_)
        z0 = np.concatenate([x0, u0, p0])
        J = np.array(jac(x0, u0, p0))

        def f(z):
            return _arr(m.ode(z[: m.nx], z[m.nx : m.nx + m.nu], z[m.nx + m.nu :]))

        h = 1e-6
        fd = np.column_stack([
            (f(z0 + h * e) - f(z0 - h * e)) / (2 * h) for e in np.eye(z0.size)
        ])
        np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-4 * (1 + np.abs(J).max()))


def test_held_pose_torque_equals_hand_computation(k1_model):
    """Knee extensors at 60 deg, at rest, a = 0.7, plant 20 % weaker:
    tau = -0.8 * 0.7 * 210 * 0.45 * cos(1.258 (60 deg - 1.133 rad))."""
    m = k1_model
    q = math.radians(60.0)
    x = m.state([q], [0.0], [0.0, 0.7])
    tau = float(m.outputs(x=x, u=[0, 0], p=m.parameters(strength_scale=0.8))["tau_muscle"])
    expected = -0.8 * 0.7 * 210.0 * 0.45 * math.cos(1.258 * (q - 1.133))
    assert tau == pytest.approx(expected, rel=1e-12)
    prm = m.muscles["knee_extensors"]
    assert tau == pytest.approx(-0.8 * 0.7 * prm.T_max_fes * float(force_length(q, prm)))


@pytest.mark.parametrize("group", MUSCLE_GROUP_NAMES)
def test_each_group_accelerates_its_joint_in_its_direction(l5_model, group):
    m = l5_model
    k = m.stimulated.index(group)
    j = muscle_group(group).joint
    a = np.zeros(m.n_stim)
    rest = _arr(m.ode(x=m.state(a=a), u=np.zeros(m.nu))["xdot"])
    a[k] = 1.0
    active = _arr(m.ode(x=m.state(a=a), u=np.zeros(m.nu))["xdot"])
    dqdd = (active - rest)[m.nq + j]
    assert np.sign(dqdd) == muscle_group(group).sign
    assert abs(dqdd) > 1.0  # rad/s^2: a real push, not rounding


def test_knee_extensors_reduce_knee_flexion(k1_model):
    x = k1_model.state(a=[0.0, 1.0])
    assert _arr(k1_model.ode(x=x, u=[0, 1])["xdot"])[1] < -50.0


def test_locked_k1_equals_the_full_model_with_joints_held(k1_model, l5_model):
    """Same knee torque and, through the full model's inverse dynamics with the other
    joints held still, the same knee acceleration."""
    rng = np.random.default_rng(7)
    full, k1 = l5_model, k1_model
    knee = JOINT_NAMES.index("knee_flexion")
    for _ in range(20):
        qk, qdk = rng.uniform(0.1, 2.5), rng.normal(0, 2)
        a_k1 = rng.uniform(0, 1, 2)
        out = k1.outputs(x=k1.state([qk], [qdk], a_k1), u=[0, 0])
        qdd_k1 = float(out["qdd"])
        q_full = SEATED.copy()
        q_full[knee] = qk
        qd_full = np.zeros(5)
        qd_full[knee] = qdk
        a_full = np.zeros(full.n_stim)
        for g, a in zip(k1.stimulated, a_k1, strict=True):
            a_full[full.stimulated.index(g)] = a
        out_full = full.outputs(x=full.state(q_full, qd_full, a_full), u=np.zeros(full.nu))
        tau_knee = float(_arr(out_full["tau_total"])[knee])
        assert float(out["tau_total"]) == pytest.approx(tau_knee, rel=1e-12, abs=1e-12)
        qdd_held = np.zeros(5)
        qdd_held[knee] = qdd_k1
        tau_id = _arr(full.limb.inverse_dynamics(q_full, qd_full, qdd_held))
        assert tau_id[knee] == pytest.approx(tau_knee, rel=1e-10, abs=1e-9)
        # And the ABA route: those joint torques give back qdd_held exactly.
        qdd_aba = _arr(full.limb.forward_dynamics(q_full, qd_full, tau_id))
        np.testing.assert_allclose(qdd_aba, qdd_held, atol=1e-8)


def test_two_free_joints_locked_model_matches_full_model():
    """Knee and ankle free: the LDL route for D_FF agrees with the full inverse dynamics."""
    locks = {j: SEATED[i] for i, j in enumerate(JOINT_NAMES) if j in
             ("hip_rotation", "hip_abduction", "hip_flexion")}
    m = LegModel(locked=locks)
    rng = np.random.default_rng(2)
    for _ in range(10):
        x = _random_x(m, rng)
        out = m.outputs(x=x, u=np.zeros(m.nu))
        q, qd = _arr(out["q_full"]), _arr(out["qd_full"])
        qdd = np.zeros(5)
        qdd[3:] = _arr(out["qdd"])
        tau_id = _arr(m.limb.inverse_dynamics(q, qd, qdd))
        np.testing.assert_allclose(tau_id[3:], _arr(out["tau_total"]), rtol=1e-10, atol=1e-9)


@pytest.mark.slow
def test_passive_equilibrium_is_where_the_unstimulated_leg_comes_to_rest(l5_model):
    """Zero stimulation, damping on: from a displaced pose the leg settles at the static
    equilibrium a root finder gives for the same torques (an independent oracle).

    The start is displaced in the sagittal plane only: hip rotation and ab/adduction have
    no passive stiffness mid-range (Anderson's moments act near the limits) and the seat
    is frictionless, so out of that plane the thigh drifts slowly along a nearly neutral
    valley instead of settling."""
    m = l5_model
    plant = Plant(m, dt=0.02, output_dt=0.02)
    start = np.radians([95.0, 0.0, 0.0, 50.0, 10.0])
    plant.reset(m.state(start))
    for _ in range(int(60.0 / 0.02)):  # the knee creeps: ~8 s time constant
        plant.step(np.zeros(m.nu))
    # Static balance tau_total(q, 0) = g(q), with its exact Jacobian for the root finder.
    qs = ca.SX.sym("q", m.nq)
    out = m.outputs(x=ca.vertcat(qs, ca.DM.zeros(m.nq + m.n_stim)), u=ca.DM.zeros(m.nu))
    residual = out["tau_total"] - m.limb.gravity_torque(out["q_full"])
    res = ca.Function("res", [qs], [residual, ca.jacobian(residual, qs)])

    def qdd(q):
        return _arr(res(q)[0])

    q_star = fsolve(qdd, plant.q, fprime=lambda q: np.array(res(q)[1]), xtol=1e-13)
    assert np.abs(qdd(q_star)).max() < 1e-8  # N m
    np.testing.assert_allclose(plant.q, q_star, atol=math.radians(0.05))
    assert np.abs(plant.qd).max() < 1e-3


def test_energy_never_increases_without_stimulation():
    """Gravity, seat and damping only (elastic passive moments switched off: Riener &
    Edrich's two-joint terms are not conservative): T + V + seat energy is
    non-increasing along the trajectory, and falls by what damping dissipates."""
    m = LegModel(passive=PassiveParameters(elastic=False))
    plant = Plant(m, dt=0.02, output_dt=1e-3, rtol=1e-10, atol=1e-12)
    plant.reset(m.state(np.radians([92.0, 5.0, 10.0, 40.0, 15.0]), np.array([0, 0, 1, -1, 2.0])))
    k, w = m.seat.stiffness, m.seat.smoothing

    def seat_energy(depths):
        # Integral of k w softplus(s/w) ds = k w^2 (-Li2(-e^{d/w})); by quadrature here.
        from scipy.integrate import quad

        return sum(
            quad(lambda s: k * w * np.logaddexp(0.0, s / w), -0.05, d, limit=200)[0]
            for d in depths
        )

    energies = []
    for _ in range(100):
        step = plant.step(np.zeros(m.nu))
        for x in step.x[::5]:
            T, V = (float(v) for v in m.energy(x))
            depths = _arr(m.outputs(x=x, u=np.zeros(m.nu))["seat_depth"])
            energies.append(T + V + seat_energy(depths))
    e = np.array(energies)
    assert np.max(np.diff(e)) < 1e-6  # J, integration tolerance
    assert e[0] - e[-1] > 1.0  # J: damping really dissipated something


def test_invalid_descriptions_raise():
    with pytest.raises(ModelError, match="locked joint 'hip' is not a joint"):
        LegModel(locked={"hip": 0.0})
    with pytest.raises(ModelError, match=r"knee_flexion must lie in its range of motion"):
        LegModel(locked={"knee_flexion": math.radians(170.0)})
    with pytest.raises(ModelError, match=r"knee_extensors.*acts on knee_flexion, which is locked"):
        LegModel(locked={"knee_flexion": 1.0}, stimulated=["knee_extensors"])
    with pytest.raises(ModelError, match="twice"):
        LegModel(stimulated=["hip_flexors", "hip_flexors"])
    with pytest.raises(ValueError, match="muscle group must be one of"):
        LegModel(stimulated=["quads"])
    with pytest.raises(ModelError, match="recruitment must be one of"):
        LegModel(recruitment="linear")
    with pytest.raises(ModelError, match="unknown LegModel argument"):
        problems.k1().model.variant(knee=1)
    with pytest.raises(ModelError, match="strength_scale must be finite and > 0"):
        problems.k1().model.parameters(strength_scale=-1.0)


# -------------------------------------------------------------- recruitment and its inverse


def _softplus(x: np.ndarray, k: float) -> np.ndarray:
    return np.logaddexp(0.0, k * x) / k


def _smooth_curve(u: np.ndarray, prm) -> np.ndarray:
    """The smooth curve of the muscle module's docstring, written out independently:
    g(u) = sp(u - u_thr) - sp(u - u_sat), k = sharpness / (u_sat - u_thr), normalised
    so that r(0) = 0 and r(1) = 1."""
    k = prm.recruitment_sharpness / (prm.u_sat - prm.u_thr)

    def g(x):
        return _softplus(x - prm.u_thr, k) - _softplus(x - prm.u_sat, k)

    return (g(u) - g(0.0)) / (g(1.0) - g(0.0))


def _piecewise_curve(u: np.ndarray, prm) -> np.ndarray:
    """Veltink's piecewise-linear recruitment: 0 below threshold, 1 above saturation."""
    return np.clip((u - prm.u_thr) / (prm.u_sat - prm.u_thr), 0.0, 1.0)


@pytest.mark.parametrize("recruitment", ["smooth", "piecewise"])
def test_recruited_and_stimulation_for_are_the_curve_and_its_inverse(k1_model, recruitment):
    """recruited() is the documented curve; stimulation_for() maps its values back to the
    intensities (smooth: to 1e-4 in u, the inverse table's accuracy; piecewise: exactly,
    on the rising part), so planning in r and sending stimulation_for(r) is the same."""
    m = k1_model.variant(recruitment=recruitment)
    curve = _smooth_curve if recruitment == "smooth" else _piecewise_curve
    u = np.linspace(0.0, 1.0, 401)
    U = np.column_stack([u, u[::-1]])
    r = m.recruited(U)
    for k, g in enumerate(m.stimulated):
        np.testing.assert_allclose(r[:, k], curve(U[:, k], m.muscles[g]), rtol=0, atol=1e-12)
    back = m.stimulation_for(r)
    rising = (r > 1e-6) & (r < 1 - 1e-6)
    assert rising.sum() > 100
    np.testing.assert_allclose(back[rising], U[rising], rtol=0, atol=1e-4)
    np.testing.assert_allclose(m.recruited(back), r, rtol=0, atol=1e-5)
    # An intensity is not its recruitment: below threshold r is ~0 while u is not.
    thr = m.muscles[m.stimulated[0]].u_thr
    assert np.abs(back - r).max() > 0.5 * thr
    if recruitment == "piecewise":
        np.testing.assert_array_equal(m.stimulation_for(np.zeros((1, 2))), 0.0)  # not u_thr


@pytest.mark.parametrize("recruitment", ["smooth", "piecewise"])
def test_every_group_is_recruited_by_its_own_curve_for_any_batch_shape(l5_model, recruitment):
    """The output map takes all groups at once: with a different threshold, saturation
    and sharpness per group, each column follows its own group's curve, for a batch of
    any shape (..., nu), and stimulation_for inverts it column by column."""
    groups = l5_model.stimulated
    muscles = dict(l5_model.muscles)
    for k, g in enumerate(groups):
        muscles[g] = dataclasses.replace(muscles[g], u_thr=0.05 + 0.02 * k,
                                         u_sat=0.6 + 0.03 * k,
                                         recruitment_sharpness=4.0 + k)
    m = l5_model.variant(muscles=muscles, recruitment=recruitment)
    curve = _smooth_curve if recruitment == "smooth" else _piecewise_curve
    U = np.random.default_rng(4).uniform(0.0, 1.0, (3, 7, len(groups)))
    r = m.recruited(U)
    assert r.shape == U.shape
    for k, g in enumerate(groups):
        np.testing.assert_allclose(r[..., k], curve(U[..., k], muscles[g]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.recruited(U[1, 2]), r[1, 2], rtol=0, atol=0)
    rising = (r > 1e-3) & (r < 1 - 1e-3)
    np.testing.assert_allclose(m.stimulation_for(r)[rising], U[rising], rtol=0, atol=1e-4)


def test_the_direct_variant_is_the_identity_and_bad_values_are_clipped(k1_model):
    m = k1_model.variant(recruitment="direct")
    v = np.array([[0.0, 0.3], [0.7, 1.0]])
    np.testing.assert_array_equal(m.recruited(v), v)
    np.testing.assert_array_equal(m.stimulation_for(v), v)
    np.testing.assert_array_equal(k1_model.recruited(np.array([np.nan, 2.0])),
                                  k1_model.recruited(np.array([0.0, 1.0])))
    # NaN and -inf read as 0, +inf as 1, on the output map too (what leaves the toolbox).
    bad = np.array([[np.nan, np.inf], [-np.inf, -0.5]])
    good = np.array([[0.0, 1.0], [0.0, 0.0]])
    np.testing.assert_array_equal(m.stimulation_for(bad), good)
    np.testing.assert_array_equal(k1_model.stimulation_for(bad), k1_model.stimulation_for(good))
    np.testing.assert_array_equal(k1_model.recruited(bad), k1_model.recruited(good))
