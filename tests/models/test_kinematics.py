"""Geometric Jacobians against finite differences and CasADi AD of the forward kinematics."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from helpers import as_array, random_states

FRAMES = [1, 2, 3, 4, 5, 6]
#: points fixed in a link, m, in that link's frame (a COM-like point and an off-axis one)
POINTS = [(0.0, 0.0, 0.0), (0.15, 0.03, -0.02)]


def _vee(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def fd_jacobian(leg, frame, point, q, h=1e-6):
    """(6, n): central differences of the point position and of the frame rotation."""
    k = leg.chain.frame_index(frame)
    pos = leg.point_position(frame, point)
    J = np.zeros((6, leg.n))
    for i in range(leg.n):
        dq = np.zeros(leg.n)
        dq[i] = h
        J[:3, i] = (as_array(pos(q + dq)) - as_array(pos(q - dq))) / (2 * h)
        Rp = as_array(leg.forward_kinematics(q + dq)[k - 1])[:3, :3]
        Rm = as_array(leg.forward_kinematics(q - dq)[k - 1])[:3, :3]
        R = as_array(leg.forward_kinematics(q)[k - 1])[:3, :3]
        J[3:, i] = _vee((Rp - Rm) / (2 * h) @ R.T)  # skew(w) = Rdot R'
    return J


@pytest.mark.parametrize("point", POINTS)
@pytest.mark.parametrize("frame", FRAMES)
def test_jacobian_matches_finite_differences(leg, frame, point):
    J = leg.jacobian(frame, point)
    for q, _qd, _qdd in random_states(leg, 10, seed=frame):
        np.testing.assert_allclose(as_array(J(q)), fd_jacobian(leg, frame, point, q), atol=1e-8)


@pytest.mark.parametrize("frame", FRAMES)
def test_linear_jacobian_matches_casadi_ad(leg, frame):
    q = ca.SX.sym("q", leg.n)
    p = leg.point_position(frame, POINTS[1])(q)
    ad = ca.Function("ad", [q], [ca.jacobian(p, q)])
    J = leg.jacobian(frame, POINTS[1])
    for qv, _qd, _qdd in random_states(leg, 20, seed=10 + frame):
        np.testing.assert_allclose(as_array(J(qv))[:3], as_array(ad(qv)), atol=1e-12)


def test_frame_names_and_aliases_pick_the_same_frame(leg):
    q = leg.q_default
    np.testing.assert_array_equal(as_array(leg.jacobian("toe")(q)), as_array(leg.jacobian(6)(q)))
    np.testing.assert_array_equal(
        as_array(leg.jacobian("knee")(q)), as_array(leg.jacobian("shank")(q))
    )


def test_velocity_is_jacobian_times_qd(leg):
    v = leg.frame_velocity("toe")
    J = leg.jacobian("toe")
    for q, qd, _ in random_states(leg, 5):
        np.testing.assert_allclose(as_array(v(q, qd)), as_array(J(q)) @ qd, atol=1e-12)


def test_unknown_frame_is_a_clear_error(leg):
    from emsmpc.errors import ModelError

    with pytest.raises(ModelError, match=r"frame must be an index 1\.\.6 or one of"):
        leg.jacobian("elbow")
    with pytest.raises(ModelError, match="got 7"):
        leg.jacobian(7)


@pytest.mark.parametrize("frame", FRAMES)
def test_angular_jacobian_matches_casadi_ad(leg, frame):
    """skew(J_w[:, i]) = (dR/dq_i) R' with dR/dq_i from CasADi AD of the FK rotation."""
    q = ca.SX.sym("q", leg.n)
    R = leg.forward_kinematics(q)[frame - 1][:3, :3]
    cols = []
    for i in range(leg.n):
        S = ca.reshape(ca.jacobian(ca.vec(R), q)[:, i], 3, 3) @ R.T
        cols.append(ca.vertcat(S[2, 1], S[0, 2], S[1, 0]))
    ad = ca.Function("ad", [q], [ca.horzcat(*cols)])
    J = leg.jacobian(frame)
    for qv, _qd, _qdd in random_states(leg, 20, seed=20 + frame):
        np.testing.assert_allclose(as_array(J(qv))[3:], as_array(ad(qv)), atol=1e-12)
