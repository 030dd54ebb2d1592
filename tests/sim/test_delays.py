"""Delays in the closed loop: a delayed plant, a controller that compensates a roughly
known delay, and a controller slow enough that its latency matters."""

from __future__ import annotations

import time

import numpy as np
import pytest

from emsmpc.controllers.rti import RtiController
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.sim.closed_loop import closed_loop
from emsmpc.sim.scenario import ClosedLoopSettings


def _run(problem, plant_delay: float, ctrl_delay: float, duration: float = 10.0, **kw):
    ctrl = kw.pop("controller", None) or RtiController(problem, delay_s=ctrl_delay)
    return closed_loop(problem, ctrl, ClosedLoopSettings(duration=duration,
                                                         plant_delay_s=plant_delay, **kw))


def _within_limits(problem, trace) -> None:
    """Every command inside the safety layer's caps (intensity, pulse width and charge
    per phase of the device profile): no breach, whatever the delay did."""
    m = problem.model
    layer = SafetyLayer(SafetyLimits(), m.stimulated, m.device, problem.q_min,
                        problem.q_max, m.free_joints)
    assert np.all(trace.u >= 0.0)
    assert np.all(trace.u <= layer.u_cap[None, :] + 1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("ctrl_delay", [0.04, 0.06])
def test_k1_tracks_a_50_ms_plant_delay_known_within_20_percent(k1, ctrl_delay):
    """Plant 50 ms late (20 % weaker, nominal noise), controller told 40 or 60 ms: knee
    RMSE <= 1.5 deg over 10 s (measured 0.81 and 0.97), every output within the limits;
    told nothing, it oscillates (next test)."""
    trace = _run(k1, 0.05, ctrl_delay)
    m = trace.metrics
    assert m["verdict"] == "ok"
    assert m["rmse_deg"]["knee_flexion"] <= 1.5, m["rmse_deg"]
    _within_limits(k1, trace)
    assert trace.controller_info["delay_s"] == ctrl_delay


@pytest.mark.slow
def test_without_compensation_the_same_delay_ruins_the_tracking(k1):
    m = _run(k1, 0.05, 0.0).metrics
    assert m["rmse_deg"]["knee_flexion"] > 5.0


@pytest.mark.slow
@pytest.mark.parametrize("ctrl_delay", [0.08, 0.12])
def test_k1_estimates_a_100_ms_delay_known_within_20_percent(k1, ctrl_delay):
    """Plant 100 ms late, controller told 80 or 120 ms and estimating the delay online:
    the estimate settles within 15 ms of 100 (measured 100-110) and the knee RMSE is at
    most 1.5 deg over 10 s (measured 1.45-1.46; without the estimate 1.27 at 80 ms and
    1.78 at 120)."""
    ctrl = RtiController(k1, delay_s=ctrl_delay, delay_estimation=True)
    trace = _run(k1, 0.1, ctrl_delay, controller=ctrl)
    m = trace.metrics
    assert m["verdict"] == "ok"
    est = m["delay_estimate_s"]
    assert abs(est["median_second_half"] - 0.1) <= 0.015, est
    assert trace.delay_estimate_s[0] == ctrl_delay
    assert m["rmse_deg"]["knee_flexion"] <= 1.5, m["rmse_deg"]
    _within_limits(k1, trace)


@pytest.mark.slow
@pytest.mark.parametrize(("plant_delay", "ctrl_delay"), [(0.05, 0.06), (0.1, 0.12)])
def test_l5_tracks_a_delay_known_within_20_percent(l5, plant_delay, ctrl_delay):
    """L5, plant 50 or 100 ms late, the controller told 20 % more (the worse side,
    measured): worst joint <= 2.5 deg over 10 s (measured 0.83 and 1.32; 0.77 and 1.10
    told 20 % less)."""
    trace = _run(l5, plant_delay, ctrl_delay)
    m = trace.metrics
    assert m["verdict"] == "ok"
    assert max(m["rmse_deg"].values()) <= 2.5, m["rmse_deg"]
    _within_limits(l5, trace)


class _Slow(RtiController):
    """An RTI controller that takes 15 ms longer per step (a slow computer)."""

    def _step(self, t, measurement):
        time.sleep(0.015)
        return super()._step(t, measurement)


@pytest.mark.slow
def test_a_controller_taking_15_ms_per_step_still_tracks_k1(k1):
    """Each command reaches the plant after its measured measurement-to-command time
    (>= 15 ms of a 20 ms sample); the controller, told to expect 17 ms, keeps the knee
    within 1.5 deg RMSE; the trace shows the latency."""
    ctrl = _Slow(k1, delay_s=0.017)
    trace = _run(k1, 0.0, 0.017, duration=6.0, controller=ctrl, compute_latency="measured")
    m = trace.metrics
    assert m["latency_s"]["median"] >= 0.015
    assert np.all(trace.applied_latency_s >= 0.015)
    assert np.allclose(trace.applied_latency_s, trace.latency_s)
    assert m["rmse_deg"]["knee_flexion"] <= 1.5, m["rmse_deg"]
    assert m["deadline_misses"] == 0  # the solve itself stays within the deadline


def test_the_latency_and_the_rti_split_show_in_the_trace(k1):
    """The loop prepares each RTI step after the command went out: every step but the
    first ran only its feedback phase after the measurement, and the metrics report the
    measurement-to-command latency apart from the compute per sample."""
    trace = _run(k1, 0.0, 0.0, duration=1.0, compute_latency=0.005)
    assert trace.prep_early is not None and trace.prep_early[1:].all()
    m = trace.metrics
    assert 0 < m["latency_s"]["median"] < m["compute_per_sample_s"]["median"]
    assert np.all(trace.applied_latency_s == 0.005)
    assert m["applied_latency_s"]["median"] == pytest.approx(0.005)
