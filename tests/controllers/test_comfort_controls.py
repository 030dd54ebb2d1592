"""Stimulation a person can bear: the threshold hold, reciprocal bounds, the L1 and
co-activation effort terms."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.controllers import NmpcController, RtiController
from emsmpc.controllers.comfort import (
    ComfortSettings,
    ThresholdHold,
    coactivation_gradient,
    reciprocal_bounds,
)
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import muscle_group
from emsmpc.ocp import problems
from emsmpc.ocp.costs import tracking_cost
from emsmpc.ocp.transcription import effort_matrix
from emsmpc.sim.comfort import threshold_switches

THR = np.array([0.154, 0.154])
RANGE = np.array([0.308, 0.308])


def _recruited(u: np.ndarray) -> np.ndarray:
    """Veltink's piecewise curve on THR .. THR + RANGE (the plant's)."""
    return np.clip((u - THR) / RANGE, 0.0, 1.0)


def test_the_hold_stops_the_chattering_and_changes_no_recruitment():
    """A request that recruits and stops every other sample (25 switches/s raw): held,
    the channel is on from the first sample and stays at or above its threshold while it is used,
    and every sample recruits exactly what was asked for."""
    dt = 0.02
    h = ThresholdHold(THR, dt, hold_s=2.0)
    k = np.arange(500)
    req = np.where((k // 2) % 2 == 0, 0.2, 0.0)[:, None] * np.ones(2)
    out = np.array([h.apply(r) for r in req])
    assert threshold_switches(req, THR, dt).max() > 20
    assert threshold_switches(out, THR, dt).max() == 0.0  # on from sample 0, never off
    np.testing.assert_array_equal(_recruited(out), _recruited(req))


def test_an_unused_channel_turns_off_after_the_hold_and_on_at_once():
    dt, hold = 0.02, 0.5
    h = ThresholdHold(THR, dt, hold_s=hold)
    seq = [np.array([0.3, 0.0])] + [np.zeros(2)] * 40 + [np.array([0.2, 0.0])]
    out = np.array([h.apply(r) for r in seq])
    on = out[:, 0] >= THR[0]
    # On for the request and hold/dt - 1 samples more (the hold counts from it), then off.
    assert on[: round(hold / dt)].all() and not on[round(hold / dt) : 41].any()
    assert out[-1, 0] == pytest.approx(0.2)  # a new request turns it on at once
    assert np.all(out[:, 1] == 0.0)  # a channel never asked for stays off


def test_weak_requests_neither_wake_a_channel_nor_keep_it_held():
    """onset at u = 0.17: 0.16 to an idle channel is not sent; 0.2 switches it on; then
    0.16 passes but does not restart the hold, which ends 0.5 s after the 0.2."""
    dt = 0.02
    h = ThresholdHold(THR, dt, hold_s=0.5, onset_levels=np.full(2, 0.17))
    weak, strong = np.array([0.16, 0.0]), np.array([0.2, 0.0])
    assert h.apply(weak)[0] == 0.0
    assert h.apply(strong)[0] == pytest.approx(0.2)
    out = np.array([h.apply(weak)[0] for _ in range(40)])
    assert np.allclose(out[:24], 0.16) and np.all(out[24:] == 0.0)


def test_random_requests_switch_at_most_two_per_hold():
    dt, hold = 0.02, 2.0
    rng = np.random.default_rng(1)
    req = np.where(rng.random((3000, 2)) < 0.3, 0.16 + 0.1 * rng.random((3000, 2)), 0.0)
    h = ThresholdHold(THR, dt, hold_s=hold)
    out = np.array([h.apply(r) for r in req])
    np.testing.assert_array_equal(_recruited(out), _recruited(req))
    assert threshold_switches(out, THR, dt).max() <= 2 / hold
    # Sparse requests (one every ~3 s) do switch: the hold is not "always on".
    sparse = np.zeros((3000, 2))
    sparse[::150, 0] = 0.2
    h.reset()
    out = np.array([h.apply(r) for r in sparse])
    assert 0.2 < threshold_switches(out, THR, dt)[0] <= 2 / hold


def test_reciprocal_bounds_keep_the_side_the_plan_used_more():
    pairs = [(3, 0, 1)]  # (joint, +q group, -q group)
    U = np.array([[0.3, 0.0, 0.0, 0.1],
                  [0.0, 0.2, 0.0, 0.1 + 1e-6]])
    off = reciprocal_bounds(U, pairs)
    np.testing.assert_array_equal(off, [[False, True, False, False],
                                        [True, False, False, False]])
    assert not reciprocal_bounds(np.ones((3, 2)), []).any()


def test_comfort_settings_are_checked():
    with pytest.raises(ConfigError, match="hold_s"):
        ComfortSettings(hold_s=-1.0)
    k1 = problems.k1()
    with pytest.raises(ConfigError, match="needs the piecewise response curve"):
        RtiController(k1, recruitment="smooth", comfort=ComfortSettings())
    with pytest.raises(ConfigError, match="recruitment must be one of"):
        RtiController(k1, recruitment="direct")
    with pytest.raises(ConfigError, match=r"comfort\.reciprocal needs"):
        NmpcController(k1, comfort=ComfortSettings(reciprocal=True))
    # The smooth curve keeps working without a hold ("auto" switches it off).
    assert RtiController(k1, recruitment="smooth").comfort is None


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


def test_coactivation_gradient_is_the_gradient_of_the_product_cost():
    """Central differences of c sum_pairs sum_k A[i, k] A[j, k]; a group in no pair
    gets none, a group in two pairs the sum of both."""
    rng = np.random.default_rng(1)
    A = rng.uniform(0, 0.5, (5, 7))
    pairs = [("knee", 0, 1), ("hip", 2, 3), ("odd", 2, 0)]
    c = 40.0

    def cost(A):
        return c * sum(float(np.sum(A[i] * A[j])) for _, i, j in pairs)

    G = coactivation_gradient(A, pairs, c)
    fd = np.zeros_like(A)
    for idx in np.ndindex(A.shape):
        e = np.zeros_like(A)
        e[idx] = 1e-6
        fd[idx] = (cost(A + e) - cost(A - e)) / 2e-6
    np.testing.assert_allclose(G, fd, rtol=1e-7, atol=1e-8)
    assert np.all(G[4] == 0.0) and np.any(G[2] != 0.0)
    assert not coactivation_gradient(A, [], c).any()


def test_the_coactivation_cost_is_checked_and_rti_only():
    with pytest.raises(ConfigError, match="coactivation"):
        ComfortSettings(coactivation=-1.0)
    with pytest.raises(ConfigError, match=r"comfort\.coactivation needs"):
        NmpcController(problems.k1(), comfort=ComfortSettings(coactivation=10.0))
    ctrl = RtiController(problems.k1(), comfort=ComfortSettings(coactivation=10.0))
    assert ctrl.info["coactivation"] == 10.0
