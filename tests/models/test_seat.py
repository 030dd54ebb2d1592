"""The compliant seat: the force law, its torques, and what it does to the resting leg."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models.leg import LegModel
from emsmpc.models.seat import (
    SeatParameters,
    contact_points,
    depth_for_force,
    normal_force,
    seat_contact,
)
from emsmpc.ocp import problems
from emsmpc.sim.plant import Plant

P = SeatParameters()


def _arr(v) -> np.ndarray:
    return np.array(v, dtype=float).ravel()


def test_force_law_values_and_inverse():
    """F = k w softplus(d/w) (at rest): 50 N * log 2 at d = 0, ~k d deep in, ~0 far above."""
    assert float(normal_force(0.0, 0.0, P)) == pytest.approx(5e4 * 1e-3 * math.log(2.0))
    assert float(normal_force(0.01, 0.0, P)) == pytest.approx(5e4 * 0.01, rel=1e-4)
    assert float(normal_force(-0.02, 0.0, P)) < 1e-6
    for force in (1.0, 34.0, 85.4, 500.0):
        assert float(normal_force(depth_for_force(force, P), 0.0, P)) == pytest.approx(force)
    with pytest.raises(ConfigError, match="can only push"):
        depth_for_force(-3.0, P)


def test_force_never_pulls():
    rng = np.random.default_rng(0)
    d = rng.uniform(-0.01, 0.01, 20000)
    rate = rng.normal(0.0, 2.0, 20000)  # m/s, far faster than any leg motion on a seat
    f = _arr(normal_force(ca.DM(d), ca.DM(rate), P))
    assert f.min() >= 0.0
    # Where the formula's damping term would pull, the force is exactly zero.
    raw = 5e4 * 1e-3 * np.logaddexp(0, d / 1e-3) + 300 * rate / (1 + np.exp(-d / 1e-3))
    assert np.all(f[raw < 0] == 0.0)
    np.testing.assert_allclose(f[raw > 0], raw[raw > 0], rtol=1e-9)


def test_seat_torque_is_the_jacobian_transpose_of_the_force():
    """tau = sum J_p' n F with J_p from LowerLimb.jacobian (an independent route)."""
    m = LegModel()
    limb, chain = m.limb, m.limb.chain
    q, qd = ca.SX.sym("q", 5), ca.SX.sym("qd", 5)
    c = seat_contact(chain, limb.gravity, q, qd, m.seat, m.seat_plane_height)
    f = ca.Function("seat", [q, qd], [c.torque, c.force])
    rng = np.random.default_rng(1)
    up = np.array([1.0, 0.0, 0.0])
    for _ in range(10):
        q0 = m.start_pose + rng.normal(0, 0.05, 5)
        qd0 = rng.normal(0, 0.3, 5)
        tau, force = (_arr(v) for v in f(q0, qd0))
        expected = np.zeros(5)
        for point, fi in zip(contact_points(chain, m.seat), force, strict=True):
            J = np.array(limb.jacobian("thigh", point)(q0))[:3, :]
            expected += J.T @ up * fi
        np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-10)


def test_plane_is_placed_for_hip_equilibrium_a_millimetre_or_two_deep():
    m = problems.l5().model
    out = m.outputs(x=m.state(), u=np.zeros(m.nu))
    hip = 0  # hip flexion
    g_hip = float(_arr(m.limb.gravity_torque(m.start_pose))[hip])
    assert float(_arr(out["tau_total"])[hip]) == pytest.approx(g_hip, abs=1e-9)
    depth = _arr(out["seat_depth"])
    assert np.all((depth > 0.5e-3) & (depth < 3e-3))
    np.testing.assert_allclose(depth[0], depth[1], atol=1e-12)  # level thigh, equal share
    # Each contact carries the same share F, with (0.2 + 0.8) l1 F = g_hip - tau_passive.
    l1 = m.limb.segments["thigh"].length
    share = (g_hip - float(_arr(out["tau_passive"])[hip])) / ((0.2 + 0.8) * l1)
    np.testing.assert_allclose(_arr(out["seat_force"]), [share, share], rtol=1e-9)


def test_unstimulated_thigh_rests_on_the_seat_near_the_nominal_pose():
    """Zero stimulation for 10 s from the start pose: the thigh's contacts stay within
    2 mm of where they started, the seat force stays positive and never pulls, and hip
    flexion stays within 0.3 deg of 90."""
    m = problems.l5().model
    plant = Plant(m, dt=0.02, output_dt=0.01)
    plant.reset(m.state())
    heights0 = None
    forces, hips = [], []
    for _ in range(500):
        step = plant.step(np.zeros(m.nu))
        for x in step.x:
            out = m.outputs(x=x, u=np.zeros(m.nu))
            h = m.seat_plane_height - _arr(out["seat_depth"])
            heights0 = h if heights0 is None else heights0
            assert np.abs(h - heights0).max() < 2e-3
            forces.append(_arr(out["seat_force"]))
            hips.append(x[0])
    forces = np.array(forces)
    assert forces.min() > 0.0
    assert abs(math.degrees(max(hips, key=lambda v: abs(v - math.pi / 2))) - 90.0) < 0.3


def test_without_the_seat_no_stimulation_holds_the_thigh_horizontal():
    """docs/problems.md: the hip flexors alone cannot hold the thigh at 90 deg."""
    m = LegModel(seat=False, stimulated=["hip_flexors"])
    x = m.state(a=[1.0])  # full activation, at rest
    qdd_hip = _arr(m.ode(x=x, u=[1.0])["xdot"])[m.nq + 0]
    assert qdd_hip < -5.0  # rad/s^2: the thigh falls even at full stimulation
    seated = LegModel(stimulated=["hip_flexors"])
    assert abs(_arr(seated.ode(x=seated.state(), u=[0.0])["xdot"])[seated.nq + 0]) < 2.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"stiffness": -1.0}, "stiffness"),
        ({"damping": -1.0}, "damping"),
        ({"smoothing": 0.0}, "smoothing"),
        ({"thigh_radius": -0.01}, "thigh_radius"),
        ({"point_fractions": (0.0, 0.8)}, r"point_fractions\[0\]"),
        ({"point_fractions": (0.2, 1.5)}, r"point_fractions\[1\]"),
        ({"point_fractions": ()}, "point_fractions"),
        ({"plane_height": float("nan")}, "plane_height"),
    ],
)
def test_invalid_seat_parameters_raise(kwargs, field):
    with pytest.raises(ConfigError, match=f"seat.{field}"):
        SeatParameters(**kwargs)
