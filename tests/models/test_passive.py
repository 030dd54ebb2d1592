"""Tests of emsmpc.models.passive: published values, range-end signs, damping, CasADi use."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models.passive import (
    PassiveParameters,
    passive_elastic,
    passive_torque,
    passive_torque_function,
)

HIP_FLEX, HIP_ABD, HIP_ROT, KNEE, ANKLE = range(5)
SEATED_DEG = (90.0, 0.0, 0.0, 90.0, 0.0)


def elastic_deg(**deg: float) -> np.ndarray:
    """Elastic torque (5,) N m with the given joints in deg, all others at 0."""
    q = np.zeros(5)
    for name, value in deg.items():
        q[globals()[name.upper()]] = math.radians(value)
    return np.asarray(passive_elastic(q)).ravel()


#: Anderson's limit moments alone, without our mid-range hip stiffness.
ANDERSON_ONLY = PassiveParameters(rot_stiffness=0.0, abd_stiffness=0.0)


def seated_with(joint: int, deg: float, params: PassiveParameters | None = None) -> np.ndarray:
    q = np.radians(SEATED_DEG)
    q[joint] = math.radians(deg)
    return np.asarray(passive_elastic(q, params)).ravel()


def close(value: float, expected: float) -> bool:
    return abs(value - expected) <= max(0.15, 0.02 * abs(expected))


# -- published sanity values, converted to our signs ----------


def test_hip_sanity_values() -> None:
    """M_hip(phi_H=0, phi_K=0) = 8.6 and M_hip(-20, 0) = 25 N m; hip flexion is + in both."""
    assert close(elastic_deg()[HIP_FLEX], 8.6)
    assert close(elastic_deg(hip_flex=-20.0)[HIP_FLEX], 25.4)


def test_knee_sanity_values() -> None:
    """M_knee(0, 0, 0) = 10.4 and M_knee(phi_K=130) = -16.5 N m; knee flexion is + in both."""
    assert close(elastic_deg()[KNEE], 10.4)
    assert close(elastic_deg(knee=130.0)[KNEE], -16.5)


def test_ankle_sanity_values() -> None:
    """Paper: M_ankle(0, 0) = 6.4 and M_ankle(phi_A=-20, 0) = 42 N m, + toward plantarflexion.

    Ours is dorsiflexion +, so both change sign: -6.4 and, at 20 deg dorsiflexion, -42
    (the stretched calf pushes toward plantarflexion).
    """
    assert close(elastic_deg()[ANKLE], -6.4)
    assert close(elastic_deg(ankle=20.0)[ANKLE], -42.4)


def test_knee_ankle_coupling_sign() -> None:
    """Dorsiflexion stretches the gastrocnemius, a knee flexor: the knee moment grows."""
    assert elastic_deg(ankle=20.0)[KNEE] > elastic_deg(ankle=-20.0)[KNEE]


# -- every joint pushes back into its range at the range ends ----------------------


def test_knee_range_ends_push_back() -> None:
    """Knee 0 deg with hip 90 deg: stretched hamstrings push toward flexion (+47 N m);
    knee 150 deg: pushes toward extension (-14.6 N m)."""
    assert close(seated_with(KNEE, 0.0)[KNEE], 47.0)
    assert close(seated_with(KNEE, 150.0)[KNEE], -14.6)


def test_ankle_range_ends_push_back() -> None:
    """Seated (knee 90 deg): +20 deg dorsiflexion -> -7.27 N m; -40 deg -> +2.63 N m."""
    assert close(seated_with(ANKLE, 20.0)[ANKLE], -7.27)
    assert close(seated_with(ANKLE, -40.0)[ANKLE], 2.63)
    # and with the knee straight, the stretched gastrocnemius makes it much stiffer
    assert elastic_deg(ankle=20.0)[ANKLE] < seated_with(ANKLE, 20.0)[ANKLE] < 0.0
    assert elastic_deg(ankle=-40.0)[ANKLE] > 0.0


def test_hip_flexion_range_ends_push_back() -> None:
    """Seated (knee 90 deg): hip 100 deg -> -2.48 N m; hip -30 deg -> +38.1 N m."""
    assert close(seated_with(HIP_FLEX, 100.0)[HIP_FLEX], -2.48)
    assert close(seated_with(HIP_FLEX, -30.0)[HIP_FLEX], 38.1)


def test_hip_abduction_range_ends_push_back() -> None:
    """+40 deg abduction (-0.698 rad OpenSim adduction) -> -0.578 N m.

    At -20 deg (20 deg adduction) the Anderson limit term, centred on +-0.5 rad, is still
    far from its limit: it does push back, but only by about +3.2e-3 N m. That is what the
    published model gives; we assert the sign and the small size, not a larger value.
    """
    t_abd = seated_with(HIP_ABD, 40.0, ANDERSON_ONLY)[HIP_ABD]
    t_add = seated_with(HIP_ABD, -20.0, ANDERSON_ONLY)[HIP_ABD]
    assert t_abd == pytest.approx(-0.578, rel=0.02)
    assert t_add > 0.0
    assert t_add == pytest.approx(3.15e-3, rel=0.05)
    # the limit moments do not depend on the other joints
    q = np.zeros(5)
    q[HIP_ABD] = math.radians(40.0)
    assert float(passive_elastic(q, ANDERSON_ONLY)[HIP_ABD]) == pytest.approx(t_abd)


def test_hip_rotation_range_ends_push_back() -> None:
    """-50 deg (external) -> +0.0148 N m; +40 deg (internal) -> -1.09e-3 N m.

    The Anderson limits are +-0.92 rad (+-52.7 deg), outside our +40 deg end, so the
    moment there pushes back but is tiny; asserted as the model gives it.
    """
    t_ext = seated_with(HIP_ROT, -50.0, ANDERSON_ONLY)[HIP_ROT]
    t_int = seated_with(HIP_ROT, 40.0, ANDERSON_ONLY)[HIP_ROT]
    assert t_ext == pytest.approx(0.0148, rel=0.03)
    assert t_int < 0.0
    assert t_int == pytest.approx(-1.09e-3, rel=0.05)


@pytest.mark.parametrize("joint", [HIP_ROT, HIP_ABD])
@pytest.mark.parametrize("deg", [-20.0, 15.0, 35.0])
def test_mid_range_hip_stiffness_adds_minus_k_q(joint: int, deg: float) -> None:
    """Default = Anderson's limit moment - 5 N m/rad * q: it pushes back everywhere."""
    with_k = seated_with(joint, deg)[joint]
    anderson = seated_with(joint, deg, ANDERSON_ONLY)[joint]
    assert with_k - anderson == pytest.approx(-5.0 * math.radians(deg), rel=1e-12)
    assert np.sign(with_k) == -np.sign(deg)


def test_limit_moments_zero_at_neutral() -> None:
    tau = elastic_deg()
    assert abs(tau[HIP_ROT]) < 1e-12
    assert abs(tau[HIP_ABD]) < 1e-12


# -- damping ----------------------------------------------------------------------


def test_damping_is_minus_point_one_qd() -> None:
    q = np.radians(SEATED_DEG)
    qd = np.array([2.0, -1.0, 0.5, -3.0, 4.0])
    diff = np.asarray(passive_torque(q, qd) - passive_elastic(q)).ravel()
    np.testing.assert_allclose(diff, -0.1 * qd, atol=1e-12)


def test_custom_damping_scalar_and_tuple() -> None:
    q, qd = np.zeros(5), np.ones(5)
    p = PassiveParameters(damping=0.2)
    assert p.damping == (0.2,) * 5
    diff = np.asarray(passive_torque(q, qd, p) - passive_elastic(q, p)).ravel()
    np.testing.assert_allclose(diff, -0.2 * np.ones(5), atol=1e-12)


def test_negative_damping_raises() -> None:
    with pytest.raises(ConfigError, match=r"damping\[3\].*>= 0.*-0\.1"):
        PassiveParameters(damping=(0.1, 0.1, 0.1, -0.1, 0.1))
    with pytest.raises(ConfigError, match="damping"):
        PassiveParameters(damping=-1.0)


def test_non_finite_coefficient_raises() -> None:
    with pytest.raises(ConfigError, match=r"knee_x_knee.*finite.*nan"):
        PassiveParameters(knee_x_knee=float("nan"))


def test_wrong_q_size_raises() -> None:
    with pytest.raises(ConfigError, match="q must have 5"):
        passive_elastic(np.zeros(4))


# -- CasADi use -------------------------------------------------------------------


def test_sx_function_and_jacobian_match_finite_differences() -> None:
    f = passive_torque_function()
    q = ca.SX.sym("q", 5)
    qd = ca.SX.sym("qd", 5)
    tau = f(q, qd)
    jac = ca.Function("passive_jacobians", [q, qd], [ca.jacobian(tau, q), ca.jacobian(tau, qd)])

    q0 = np.radians([60.0, 15.0, -10.0, 45.0, 5.0])
    qd0 = np.array([0.1, -0.2, 0.3, 0.4, -0.5])
    jq, jqd = (np.asarray(m) for m in jac(q0, qd0))
    h = 1e-6
    fd_q = np.zeros((5, 5))
    fd_qd = np.zeros((5, 5))
    for j in range(5):
        e = np.zeros(5)
        e[j] = h
        fd_q[:, j] = (np.asarray(f(q0 + e, qd0)) - np.asarray(f(q0 - e, qd0))).ravel() / (2 * h)
        fd_qd[:, j] = (np.asarray(f(q0, qd0 + e)) - np.asarray(f(q0, qd0 - e))).ravel() / (2 * h)
    np.testing.assert_allclose(jq, fd_q, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(jqd, fd_qd, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(np.diag(jqd), -0.1 * np.ones(5))


def test_accepts_mx_and_matches_numeric() -> None:
    qm, qdm = ca.MX.sym("q", 5), ca.MX.sym("qd", 5)
    f = ca.Function("f", [qm, qdm], [passive_torque(qm, qdm)])
    q0 = np.radians(SEATED_DEG)
    qd0 = np.full(5, 0.1)
    np.testing.assert_allclose(
        np.asarray(f(q0, qd0)).ravel(), np.asarray(passive_torque(q0, qd0)).ravel()
    )
    assert passive_torque(q0, qd0).shape == (5, 1)
