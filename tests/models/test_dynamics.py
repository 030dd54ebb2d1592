"""Euler-Lagrange dynamics: structure, energy, and the two independent routes to the torques."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from helpers import as_array, random_states
from scipy.integrate import solve_ivp

from emsmpc.models import DHRow, KinematicChain, LinkInertia, LowerLimb, Subject


def test_mass_matrix_is_symmetric_positive_definite(leg):
    for q, _qd, _qdd in random_states(leg, 200):
        D = as_array(leg.mass_matrix(q))
        np.testing.assert_array_equal(D, D.T)
        assert np.linalg.eigvalsh(D).min() > 1e-4  # kg m^2; the foot's smallest mode


def test_ddot_minus_2c_is_skew_symmetric(leg):
    q = ca.SX.sym("q", leg.n)
    qd = ca.SX.sym("qd", leg.n)
    Ddot = ca.Function("Ddot", [q, qd], [ca.jtimes(leg.mass_matrix(q), q, qd)])
    for qv, qdv, _ in random_states(leg, 50):
        N = as_array(Ddot(qv, qdv)) - 2 * as_array(leg.coriolis_matrix(qv, qdv))
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-12)


def test_christoffel_matrix_reproduces_coriolis_torque(leg):
    for q, qd, _ in random_states(leg, 50):
        Cqd = as_array(leg.coriolis_matrix(q, qd)) @ qd
        np.testing.assert_allclose(Cqd, as_array(leg.coriolis_torque(q, qd)), atol=1e-11)
        h = as_array(leg.nonlinear_effects(q, qd))
        g = as_array(leg.gravity_torque(q))
        np.testing.assert_allclose(h - g, Cqd, atol=1e-11)


def test_gravity_torque_is_gradient_of_potential(leg_any_posture):
    leg = leg_any_posture
    for q, _qd, _qdd in random_states(leg, 20):
        fd = np.zeros(leg.n)
        for i in range(leg.n):
            e = np.zeros(leg.n)
            e[i] = 1e-6
            fd[i] = (float(leg.potential_energy(q + e)) - float(leg.potential_energy(q - e))) / 2e-6
        np.testing.assert_allclose(as_array(leg.gravity_torque(q)), fd, atol=1e-7)


def test_forward_dynamics_inverts_inverse_dynamics(leg):
    for q, qd, qdd in random_states(leg, 100):
        tau = as_array(leg.inverse_dynamics(q, qd, qdd))
        np.testing.assert_allclose(as_array(leg.forward_dynamics(q, qd, tau)), qdd, atol=1e-9)


@pytest.mark.parametrize("solve", ["aba", "ldl", "qr", "linsol"])
@pytest.mark.parametrize("bias", ["rnea", "lagrange"])
def test_all_formulations_agree(leg, solve, bias):
    other = LowerLimb(leg.subject, posture="seated", solve_method=solve, bias_method=bias)
    for q, qd, qdd in random_states(leg, 30, seed=3):
        tau = as_array(leg.inverse_dynamics(q, qd, qdd))
        np.testing.assert_allclose(as_array(other.inverse_dynamics(q, qd, qdd)), tau, atol=1e-10)
        np.testing.assert_allclose(
            as_array(other.forward_dynamics(q, qd, tau)),
            as_array(leg.forward_dynamics(q, qd, tau)),
            atol=1e-9,
        )


def test_recursive_bias_equals_lagrangian_bias(leg):
    lag = LowerLimb(leg.subject, posture="seated", bias_method="lagrange")
    for q, qd, _ in random_states(leg, 50, seed=5):
        h_rnea = as_array(leg.nonlinear_effects(q, qd))
        h_lag = as_array(lag.nonlinear_effects(q, qd))
        np.testing.assert_allclose(h_rnea, h_lag, rtol=1e-12, atol=1e-11)


@pytest.mark.parametrize("posture", ["seated", "supine"])
def test_energy_is_conserved_without_torque(posture):
    """Zero torque, no damping: T + V constant over 2 s (DOP853, rtol 1e-12)."""
    leg = LowerLimb(Subject(), posture=posture)
    n = leg.n

    def rhs(_t, x):
        return np.concatenate([x[n:], as_array(leg.forward_dynamics(x[:n], x[n:], np.zeros(n)))])

    q0 = np.radians([60.0, 15.0, 10.0, 70.0, -10.0])
    qd0 = np.array([1.0, -0.8, 0.5, -1.5, 2.0])
    sol = solve_ivp(rhs, (0.0, 2.0), np.concatenate([q0, qd0]), method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=False)
    assert sol.success
    T = np.array([float(leg.kinetic_energy(x[:n], x[n:])) for x in sol.y.T])
    V = np.array([float(leg.potential_energy(x[:n])) for x in sol.y.T])
    E = T + V
    scale = T.max()  # the energy that is exchanged; V's zero is arbitrary
    assert scale > 1.0
    assert np.abs(E - E[0]).max() / scale < 1e-6
    assert np.ptp(T) > 0.1 * scale  # the motion did exchange energy


def test_chain_as_data_pendulum_matches_closed_form():
    """A one-joint chain from DHRows alone: D = I_zz + m c^2, g = -m g c sin(q).

    The link lies along x0 at q = 0 and gravity is -x0, so q = 0 is the inverted pendulum.
    """
    m, c, Izz, L = 2.0, 0.3, 0.05, 0.6
    chain = KinematicChain(
        joints=(DHRow("swing", alpha=0.0, a=0.0, d=0.0, theta_offset=0.0),),
        tip=DHRow("tip", alpha=0.0, a=L, d=0.0, theta_offset=0.0),
        links=(LinkInertia("bob", m, (c, 0.0, 0.0), ((0.01, 0, 0), (0, 0.05, 0), (0, 0, Izz))),),
    )
    leg = LowerLimb(chain=chain, posture="standing")  # gravity (-9.81, 0, 0)
    for q in np.linspace(-2.0, 2.0, 9):
        assert float(leg.mass_matrix([q])) == pytest.approx(Izz + m * c**2, rel=1e-14)
        assert float(leg.gravity_torque([q])) == pytest.approx(-m * 9.81 * c * np.sin(q), abs=1e-13)
        qdd = float(leg.forward_dynamics([q], [0.7], [0.0]))
        assert qdd == pytest.approx(m * 9.81 * c * np.sin(q) / (Izz + m * c**2), abs=1e-12)
