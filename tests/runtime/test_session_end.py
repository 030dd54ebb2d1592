"""Every planned end is safe: a session that reaches its duration, or that a person stops
(Ctrl-C, SIGTERM, :meth:`Runner.request_stop`), lowers the leg under control to its rest
pose and releases the stimulation there; it does not cut the current with the leg up.

The oracle is the simulated plant's true state (the log's ``true``), and the plant left
alone with no stimulation for 2 s after the session: a leg dropped from 30 deg swings
past its rest at over 3 rad/s (measured on the runner that cut the current: 3.26 rad/s,
to 101 deg); a leg put down stays, swaying a few degrees at most.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from emsmpc.controllers.rti import RtiController
from emsmpc.devices import SimulatedStimulator
from emsmpc.ocp.references import rest_move
from emsmpc.ocp.rest import rest_pose
from emsmpc.runtime import (
    EndPath,
    Runner,
    RunnerSettings,
    SimulatedPlantSource,
    StopReason,
    VirtualClock,
)


def _session(problem, tmp_path, duration, hook=None, **settings):
    src = SimulatedPlantSource(problem)
    stim = SimulatedStimulator(problem.model.device, sleep=False)
    ctrl = RtiController(problem, qp="osqp")
    runner = Runner(problem, ctrl, stim, src, VirtualClock(), tmp_path / "s.jsonl",
                    RunnerSettings(duration_s=duration, **settings),
                    progress=None if hook is None else (lambda rec: hook(runner, rec)))
    res = runner.run()
    lines = [json.loads(x) for x in (tmp_path / "s.jsonl").read_text().splitlines()]
    return res, runner, src, stim, lines


def _left_alone(src, nu, seconds=2.0):
    """The plant with no stimulation after the session: (peak |qd| rad/s, q (nq,) rad)."""
    speeds = []
    for _ in range(round(seconds / src.dt)):
        src.apply(np.zeros(nu), 0.0)
        speeds.append(np.max(np.abs(src.truth()["qd"])))
    return max(speeds), np.array(src.truth()["q"])


def test_k1_rest_pose_is_where_the_released_shank_settles(k1):
    # The seated shank released at 90 deg swings about 80 deg (passive knee moments
    # against gravity): that equilibrium, not the start pose, is where the end puts it.
    rest = rest_pose(k1)
    assert rest.is_equilibrium
    assert 75.0 < math.degrees(rest.q[0]) < 85.0
    src = SimulatedPlantSource(k1)
    q = []
    for _ in range(500):
        src.apply(np.zeros(2), 0.0)
        q.append(src.truth()["q"][0])
    # the swing's mean over its last 6 s, against the equilibrium of the model
    assert abs(np.mean(q[200:]) - rest.q[0]) < math.radians(2.0)


@pytest.mark.parametrize("duration", [1.2, 2.0])  # mid-extension (0.9 rad/s), at the top
def test_a_planned_end_lowers_the_k1_leg_and_releases_it_at_rest(k1, tmp_path, duration):
    res, runner, src, stim, lines = _session(k1, tmp_path, duration)
    assert res.stop_reason is StopReason.COMPLETED and res.end_path is EndPath.LOWERED
    end = lines[-1]
    assert end["end_path"] == "lowered" and end["lower_steps"] == res.lower_steps > 50
    steps = [r for r in lines if r.get("type") == "step"]
    run = [r for r in steps if r["phase"] == "run"]
    lower = [r for r in steps if r["phase"] == "lower"]
    assert len(run) == res.steps == round(duration / k1.dt) and len(lower) == res.lower_steps
    # The leg was up when the session ended, and under stimulation.
    assert math.degrees(run[-1]["true"]["q"][0]) < 60.0
    assert max(run[-1]["current_ma"]) > 25.0
    # During the end the true knee follows the lowering (within 3 deg) and moves no
    # faster than the leg already did at the stop or the lowering's peak, + 0.3 rad/s.
    err = [abs(r["true"]["q"][0] - r["q_ref"][0]) for r in lower]
    assert math.degrees(max(err)) < 3.0
    v_stop = abs(run[-1]["true"]["qd"][0])
    v_end = max(abs(r["true"]["qd"][0]) for r in lower)
    assert v_end <= max(v_stop, runner.settings.lower_peak_speed_rad_s) + 0.3
    # The reported peak is the largest true speed over the end's records (lower, ramp).
    end_records = [r for r in steps if r["phase"] != "run"]
    assert res.end_peak_true_speed_rad_s == pytest.approx(
        max(abs(r["true"]["qd"][0]) for r in end_records), abs=1e-12)
    # The stimulation falls to zero at rest: the last command of the end is 0, and at
    # the start of the release the knee is within 2 deg of the rest pose.
    assert stim.records[-1].current_ma == (0.0, 0.0)
    n_release = round(runner.settings.release_s / k1.dt)
    assert abs(lower[-n_release]["true"]["q"][0] - runner.rest_q[0]) < math.radians(2.0)
    # Left alone afterwards the leg stays: no fall, at most a sway of a few degrees
    # about the rest pose (the lightly damped shank; measured 0.04-0.3 rad/s).
    v_after, q_after = _left_alone(src, k1.model.nu)
    assert v_after < 0.5
    assert abs(q_after[0] - runner.rest_q[0]) < math.radians(5.0)


def test_a_session_that_ends_at_rest_only_ramps_out(k1, tmp_path):
    # Start the plant at the rest pose and track the rest pose: nothing to lower.
    from dataclasses import replace

    from emsmpc.ocp.references import via_pose_reference_deg

    rest = rest_pose(k1).q
    still = via_pose_reference_deg(("knee_flexion",), (math.degrees(rest[0]),),
                                   [((math.degrees(rest[0]),), 1.0, 0.0)])
    x0 = k1.x0.copy()
    x0[0] = rest[0]
    problem = replace(k1, reference=still, x0=x0)
    res, _, _, _, lines = _session(problem, tmp_path, 1.0)
    assert res.end_path is EndPath.AT_REST and res.lower_steps == 0
    assert lines[-1]["end_path"] == "at_rest"


def test_an_operator_stop_takes_the_same_path(k1, tmp_path):
    def hook(runner, rec):
        if rec["phase"] == "run" and rec["k"] == 60:
            runner.request_stop("the person asked to stop")

    res, _, src, _, lines = _session(k1, tmp_path, 5.0, hook=hook)
    assert res.stop_reason is StopReason.OPERATOR and res.steps == 61
    assert res.end_path is EndPath.LOWERED and "asked to stop" in lines[-1]["message"]
    v_after, _ = _left_alone(src, k1.model.nu)
    assert v_after < 0.5


def test_a_second_stop_during_the_lowering_ramps_out_at_once(k1, tmp_path):
    def hook(runner, rec):
        if rec["phase"] == "run" and rec["k"] == 60:
            runner.request_stop()
        if rec["phase"] == "lower" and rec["k"] == 70:
            runner.request_stop("again")

    res, _, _, stim, lines = _session(k1, tmp_path, 5.0, hook=hook)
    assert res.end_path is EndPath.RAMP and res.lower_steps == 10
    assert "abandoned" in res.end_note and res.ramp_steps >= 1
    assert stim.records[-1].current_ma == (0.0, 0.0)
    ramp = [r for r in lines if r.get("type") == "step" and r["phase"] == "ramp"]
    assert len(ramp) == res.ramp_steps


def test_rest_move_meets_its_ends_and_its_speed_bound():
    q0, v0, rest = [math.radians(40.0)], [-0.3], [math.radians(80.0)]
    move = rest_move(("knee_flexion",), q0, v0, rest, peak_speed=0.8,
                     q_min=[0.0], q_max=[math.radians(150.0)])
    q, qd, qdd = move(0.0)
    np.testing.assert_allclose([q[0], qd[0], qdd[0]], [q0[0], v0[0], 0.0], atol=1e-12)
    q, qd, qdd = move(move.duration)
    np.testing.assert_allclose([q[0], qd[0], qdd[0]], [rest[0], 0.0, 0.0], atol=1e-9)
    assert move.peak_speed()[0] <= 0.8 + 1e-9
    # qd and qdd are the derivatives of q (central differences)
    t = np.linspace(0.05, move.duration - 0.05, 40)
    h = 1e-6
    np.testing.assert_allclose((move(t + h)[0] - move(t - h)[0]) / (2 * h), move(t)[1],
                               atol=1e-6)
    np.testing.assert_allclose((move(t + h)[1] - move(t - h)[1]) / (2 * h), move(t)[2],
                               atol=1e-6)
    # A leg moving fast away from rest near a bound: the move stays inside the range.
    fast = rest_move(("knee_flexion",), [math.radians(10.0)], [-1.5], rest, peak_speed=0.8,
                     q_min=[0.0], q_max=[math.radians(150.0)])
    assert fast(np.linspace(0, fast.duration, 400))[0].min() >= -1e-9


@pytest.mark.slow
def test_a_planned_end_lowers_the_l5_leg_mid_movement(l5, tmp_path):
    # 1 s into L5: the external rotation under way (every joint but the rotation held).
    src = SimulatedPlantSource(l5)
    stim = SimulatedStimulator(l5.model.device, sleep=False, max_channels=16)
    runner = Runner(l5, RtiController(l5), stim, src, VirtualClock(), tmp_path / "s.jsonl",
                    RunnerSettings(duration_s=1.0))
    res = runner.run()
    assert res.end_path is EndPath.LOWERED
    assert res.end_peak_true_speed_rad_s < runner.settings.lower_peak_speed_rad_s + 0.3
    assert stim.records[-1].current_ma == (0.0,) * l5.model.nu
    v_after, q_after = _left_alone(src, l5.model.nu)
    assert v_after < 0.5
    assert np.max(np.abs(q_after - runner.rest_q)) < math.radians(5.0)


def test_a_planned_end_during_invalid_readings_lowers_from_the_last_valid_one(k1, tmp_path):
    """NaN readings over the last 0.1 s of the session: the end does not raise; it
    lowers from the last valid reading and the controller meets the valid ones after."""
    from emsmpc.sensing.measurement import Measurement

    class NanAtTheEnd(SimulatedPlantSource):
        def read(self, t):
            m = super().read(t)
            if m is not None and 1.9 <= t < 2.05:
                return Measurement(m.t, np.full_like(m.q, np.nan), np.full_like(m.qd, np.nan))
            return m

    src = NanAtTheEnd(k1)
    stim = SimulatedStimulator(k1.model.device, sleep=False)
    runner = Runner(k1, RtiController(k1, qp="osqp"), stim, src, VirtualClock(),
                    tmp_path / "s.jsonl", RunnerSettings(duration_s=2.0))
    res = runner.run()
    assert res.stop_reason is StopReason.COMPLETED and res.end_path is EndPath.LOWERED
    lines = [json.loads(x) for x in (tmp_path / "s.jsonl").read_text().splitlines()]
    lower = [r for r in lines if r.get("type") == "step" and r["phase"] == "lower"]
    assert lower[0]["fallback"] == "invalid_measurement"  # still NaN at 2.0 s
    assert sum(r.get("event") == "reentry" for r in lower) == 1
    assert stim.records[-1].current_ma == (0.0, 0.0)
    v_after, _ = _left_alone(src, k1.model.nu)
    assert v_after < 0.5
