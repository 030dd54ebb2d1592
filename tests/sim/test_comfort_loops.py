"""How bearable the closed loop's stimulation is: the threshold hold, reciprocal
inhibition and the co-activation cost on K1 and L5 (plant 20 % weaker, nominal noise)."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.controllers.comfort import ComfortSettings
from emsmpc.controllers.rti import RtiController
from emsmpc.sim.closed_loop import closed_loop
from emsmpc.sim.scenario import ClosedLoopSettings


def _run(problem, duration: float, **kw):
    ctrl = RtiController(problem, **kw)
    return closed_loop(problem, ctrl, ClosedLoopSettings(duration=duration))


@pytest.mark.slow
def test_the_hold_stops_k1_switching_without_touching_the_motion(k1):
    """The same loop with and without the hold (onset 0: every request sent): the plant
    moves identically (the held channels sit at their threshold, where the muscle
    recruits nothing), but the switching falls from several per second to at most 0.5
    per second per channel (measured 7.8 -> 0.1), and the knee tracks within 0.74 deg
    (measured 0.48). The price is the held channels' threshold charge, which the
    default onset (5 % of the range) cuts back (measured 43.3 -> 37.2 mC/min, 0.49
    deg)."""
    held = _run(k1, 10.0, comfort=ComfortSettings(onset=0.0))
    free = _run(k1, 10.0, comfort=None)
    default = _run(k1, 10.0)
    np.testing.assert_allclose(held.q, free.q, atol=1e-9)
    assert free.metrics["switches_per_s_max"] > 2.0
    for trace in (held, default):
        assert trace.metrics["switches_per_s_max"] <= 0.5
        assert trace.metrics["rmse_deg"]["knee_flexion"] <= 0.74
    charge = [t.metrics["charge_uc_per_min_total"] for t in (free, default, held)]
    assert charge[0] < charge[1] < charge[2]


@pytest.mark.slow
def test_reciprocal_inhibition_and_the_coactivation_cost_cut_k1_co_contraction(k1):
    """One side of the knee pair per stage: the co-contraction index falls at least
    two-fold (measured 0.070 -> 0.029) at the same tracking (within 0.2 deg: 0.49 ->
    0.53). With the co-activation cost (c = 300) as well it falls five-fold (measured
    0.012) at 0.54-0.55 deg, still switching at most 0.5 per second per channel."""
    base = _run(k1, 10.0).metrics
    recip = _run(k1, 10.0, comfort=ComfortSettings(reciprocal=True)).metrics
    both = _run(k1, 10.0, comfort=ComfortSettings(reciprocal=True,
                                                  coactivation=300.0)).metrics
    for m, fold in ((recip, 2.0), (both, 5.0)):
        assert m["co_contraction_mean"] <= base["co_contraction_mean"] / fold
        assert m["rmse_deg"]["knee_flexion"] <= base["rmse_deg"]["knee_flexion"] + 0.2
        assert m["switches_per_s_max"] <= 0.5


@pytest.mark.slow
def test_l5_switches_at_most_half_a_time_per_second(l5):
    """L5 over 10 s: every channel switches at most 0.5 times per second (measured 0.4;
    16 with the smooth curve and no hold) while the worst joint stays within 0.9 deg
    (measured 0.49)."""
    m = _run(l5, 10.0).metrics
    assert m["switches_per_s_max"] <= 0.5, m["switches_per_s"]
    assert max(m["rmse_deg"].values()) <= 0.9, m["rmse_deg"]
