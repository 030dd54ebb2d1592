"""CEINMS's activation dynamics: the recursion on a hand-computed sequence, its
constraints, the shape, the delay and the clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.sensing.emg_activation import (
    ActivationDynamics,
    ActivationParameters,
    activation_offline,
    activation_shape,
)


def test_recursion_reproduces_a_hand_computed_sequence():
    """C1 = -0.5, C2 = -0.4: beta1 = -0.9, beta2 = 0.2, alpha = 1 + beta1 + beta2 = 0.3.
    u(j) = 0.3 e(j) + 0.9 u(j - 1) - 0.2 u(j - 2) from rest, e = 1, 1, 0, 0.5 sampled
    at the recursion's 100 Hz:
        u0 = 0.3, u1 = 0.3 + 0.27 = 0.57, u2 = 0 + 0.513 - 0.06 = 0.453,
        u3 = 0.15 + 0.4077 - 0.114 = 0.4437,
    at the times t_j + d (d = 20 ms: the excitation at t_j acts at t_j + d)."""
    p = ActivationParameters(c1=-0.5, c2=-0.4, shape_factor=-1.5, delay_s=0.02,
                             rate_hz=100.0)
    assert (p.beta1, p.beta2, p.alpha) == pytest.approx((-0.9, 0.2, 0.3))
    t = np.array([0.0, 0.01, 0.02, 0.03])
    out = activation_offline(t, np.array([1.0, 1.0, 0.0, 0.5]), p)
    np.testing.assert_allclose(out.u[:, 0], [0.3, 0.57, 0.453, 0.4437], rtol=1e-12)
    np.testing.assert_allclose(out.t, t + 0.02)
    A = -1.5
    expected = [(math.exp(A * u) - 1) / (math.exp(A) - 1) for u in (0.3, 0.57, 0.453, 0.4437)]
    np.testing.assert_allclose(out.a[:, 0], expected, rtol=1e-12)


def test_steady_state_gain_is_one_and_the_shape_is_ceinms():
    p = ActivationParameters(c1=-0.9, c2=-0.3, shape_factor=-2.0)
    t = np.arange(0, 3.0, 0.001)
    out = activation_offline(t, np.full(t.size, 0.4), p)
    assert out.u[-1, 0] == pytest.approx(0.4, abs=1e-9)
    assert out.a[-1, 0] == pytest.approx(math.expm1(-0.8) / math.expm1(-2.0), abs=1e-9)
    # a(0) = 0, a(1) = 1, concave for A < 0 (a(0.5) > 0.5).
    np.testing.assert_allclose(activation_shape([0.0, 1.0], -2.0), [0.0, 1.0], atol=1e-15)
    assert activation_shape(0.5, -2.0) > 0.7
    # Excitations are clipped to [0, 1] as CEINMS's setEmg does.
    clipped = activation_offline(t, np.full(t.size, 3.0), p)
    assert clipped.u[-1, 0] == pytest.approx(1.0, abs=1e-9)


def test_the_grid_runs_at_rate_hz_whatever_the_emg_rate():
    p = ActivationParameters(rate_hz=100.0, delay_s=0.015)
    t = np.arange(0, 1.0, 1 / 2000)
    out = activation_offline(t, 0.5 * np.ones(t.size), p)
    assert out.t.size == 100
    np.testing.assert_allclose(np.diff(out.t), 0.01, atol=1e-12)
    assert out.t[0] == pytest.approx(0.015)


@pytest.mark.parametrize("block", [1, 3, 19, 20, 21, 500])
def test_online_blocks_equal_one_pass(block):
    rng = np.random.default_rng(1)
    t = np.arange(0, 1.0, 1 / 1000)
    e = rng.uniform(0, 1, (t.size, 2))
    params = (ActivationParameters(), ActivationParameters.critically_damped(0.05))
    ref = activation_offline(t, e, params)
    dyn = ActivationDynamics(params, 2)
    parts = [dyn.push(t[k:k + block], e[k:k + block]) for k in range(0, t.size, block)]
    np.testing.assert_allclose(np.concatenate([q.t for q in parts]), ref.t, rtol=0, atol=0)
    np.testing.assert_allclose(np.vstack([q.u for q in parts]), ref.u, rtol=1e-13)
    np.testing.assert_allclose(np.vstack([q.a for q in parts]), ref.a, rtol=1e-13)


def test_reset_to_a_steady_state():
    p = ActivationParameters()
    dyn = ActivationDynamics(p, 1)
    dyn.reset(0.3)
    out = dyn.push(np.arange(0, 0.2, 0.001), np.full(200, 0.3))
    np.testing.assert_allclose(out.u[:, 0], 0.3, atol=1e-12)


def test_critically_damped_pole():
    p = ActivationParameters.critically_damped(tau_s=0.025, rate_hz=100.0)
    assert p.c1 == p.c2 == pytest.approx(-math.exp(-0.4))
    assert ActivationParameters().c1 == pytest.approx(-math.exp(-0.4))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"c1": 1.0}, r"activation.c1 must be a finite number in \(-1, 1\) \(\|C\| < 1"),
    ({"c2": -1.0}, r"activation.c2 must be a finite number in \(-1, 1\)"),
    ({"c1": float("nan")}, r"activation.c1 must be a finite number in \(-1, 1\)"),
    ({"shape_factor": 0.0}, r"activation.shape_factor must be a finite number in \(-3, 0\)"),
    ({"shape_factor": -3.0}, r"activation.shape_factor must be a finite number in \(-3, 0\)"),
    ({"delay_s": -0.01}, r"activation.delay_s must be a finite number in \[0, 1\] s"),
    ({"rate_hz": 0.0}, r"activation.rate_hz must be a finite number in \(0, 10000\] Hz"),
])
def test_coefficient_constraints_raise_clear_errors(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        ActivationParameters(**kwargs)
