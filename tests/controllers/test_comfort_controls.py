"""Stimulation a person can bear: the threshold hysteresis, the L1 and co-activation
effort terms."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.controllers.comfort import ComfortSettings, ThresholdHysteresis
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import muscle_group
from emsmpc.ocp import problems
from emsmpc.ocp.costs import tracking_cost
from emsmpc.ocp.transcription import effort_matrix
from emsmpc.sim.comfort import threshold_switches

THR = np.array([0.154, 0.154])


def test_hysteresis_bounds_the_switching_of_a_chattering_request():
    """Requests hopping across the threshold every other sample (25 switches/s raw):
    with 1 s dwell times the output switches at most 2 / (1 + 1) = 1 per second, is
    always 0 or at/above the threshold, and a steady high request passes unchanged."""
    dt = 0.02
    h = ThresholdHysteresis(THR, dt, ComfortSettings(min_on_s=1.0, min_off_s=1.0))
    t = np.arange(0.0, 10.0, dt)
    req = np.where((np.arange(t.size) // 2) % 2 == 0, 0.2, 0.1)[:, None] * np.ones(2)
    out = np.array([h.apply(r) for r in req])
    assert threshold_switches(req, THR, dt).max() > 20
    assert threshold_switches(out, THR, dt).max() <= 1.0
    assert np.all((out == 0) | (out >= THR - 1e-12))
    h.reset()
    steady = np.array([h.apply(np.array([0.3, 0.0])) for _ in range(50)])
    assert np.allclose(steady[:, 0], 0.3) and np.allclose(steady[:, 1], 0.0)


def test_effort_matrix_couples_antagonists_only_and_stays_convex():
    m = problems.l5().model
    W = effort_matrix(m, 1.0, 2.0)
    joints = [muscle_group(g).joint for g in m.stimulated]
    off = np.argwhere(~np.eye(m.nu, dtype=bool) & (W != 0))
    assert off.shape[0] == 2 * 5  # one pair per joint, both off-diagonal entries
    assert all(joints[a] == joints[b] for a, b in off)
    assert np.linalg.eigvalsh(W).min() >= -1e-12  # C = 2 R: still convex
    with pytest.raises(ConfigError, match=r"C must be at most 2 R"):
        problems.k1(C=2.5)


def test_the_l1_term_is_linear_in_the_controls():
    cost = tracking_cost(1, 2, L1=0.5)
    z = np.zeros(1)
    u = np.array([0.2, 0.3])
    base = tracking_cost(1, 2)
    val = float(cost.stage(z, z, u, np.zeros(2), z, z)[0])
    ref = float(base.stage(z, z, u, np.zeros(2), z, z)[0])
    assert val - ref == pytest.approx(0.5 * 0.5)
    with pytest.raises(ConfigError, match="L1 must be finite and >= 0"):
        tracking_cost(1, 2, L1=-1.0)
