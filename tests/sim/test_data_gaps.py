"""Gaps in the measurements, in the closed loop (issue 29, item 3: a bounded estimator).

A burst of NaN readings at every phase of the exercise: the estimate stays within the
range of motion (plus the estimator's margin) and its speed bound, every command is
finite and in [0, 1], the first valid reading after the burst is reported once as a
re-entry, no linearisation is non-finite, and the tracking recovers. The oracles are
the problem's own bounds, the plant's true motion and the reference; the recovery bound
is the controller's own tracking without a burst (K1 RTI 0.28 to 0.86 deg over the same
windows, L5 up to 0.76 deg per joint), with room for the sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import pytest

from emsmpc.controllers.base import Command, Event, FallbackReason, Measurement, Status
from emsmpc.controllers.estimation import ROM_MARGIN_RAD
from emsmpc.controllers.nmpc import NmpcController
from emsmpc.controllers.receding import Plan
from emsmpc.controllers.rti import RtiController
from emsmpc.ocp import problems
from emsmpc.sim.closed_loop import ClosedLoopTrace, closed_loop
from emsmpc.sim.plant import Plant

RELAXED = 2.0  # s: a deadline no solve misses, so the figures do not depend on machine load
RECOVERY_S = 2.0  # s of tracking checked after each burst
#: deg, the worst joint's RMSE over the second second after a re-entry (measured: K1 RTI
#: and NMPC at most 0.82, L5 RTI 0.70; without a burst 0.28 to 0.86 over such windows).
RECOVERED_DEG = 1.5
#: K1's phases (its period: 2 s extension 90 -> 30 deg, 1 s hold, 2 s return, then rest
#: at 90 deg as the next period starts): when each burst starts, s.
K1_PHASES = {"extension": 1.0, "hold": 2.5, "return": 3.5, "rest": 5.0}
BURSTS_S = (0.1, 0.5, 2.0)


class _NanBursts(Plant):
    """The test plant whose sensor reads NaN (q and qd) from each start for its length."""

    def __init__(self, base: Plant, bursts: list[tuple[float, float]]) -> None:
        self.__dict__.update(base.__dict__)
        self.bursts = bursts

    def measure(self) -> Measurement:
        meas = super().measure()
        if any(t0 - 1e-9 <= meas.t < t0 + n - 1e-9 for t0, n in self.bursts):
            meas = replace(meas, q=np.full_like(meas.q, np.nan),
                           qd=np.full_like(meas.qd, np.nan))
        return meas


class _Unanswering(_NanBursts):
    """Readings that do not answer the stimulation (q_read, at rest, whatever the leg
    does), between the bursts: a stream that is not the stimulated leg's (issue 29's own
    UDP sender)."""

    def __init__(self, base: Plant, bursts: list[tuple[float, float]],
                 q_read: np.ndarray) -> None:
        super().__init__(base, bursts)
        self.q_read = np.asarray(q_read, dtype=float).copy()

    def measure(self) -> Measurement:
        meas = super().measure()
        if np.all(np.isfinite(meas.q)):
            meas = replace(meas, q=self.q_read.copy(), qd=np.zeros_like(meas.qd))
        return meas


@dataclass
class _Run:
    trace: ClosedLoopTrace
    x_hat: np.ndarray  # (K, nx) the estimate after each sample
    commands: list[Command]


def _run(problem, ctrl, bursts, duration, plant: Plant | None = None) -> _Run:
    plant = plant or _NanBursts(Plant.from_problem(problem), bursts)
    x_hat, commands = [], []

    def record(k, K, cmd):
        x_hat.append(ctrl.estimator.x)
        commands.append(cmd)

    trace = closed_loop(problem, ctrl, plant=plant, duration=duration, progress=record)
    return _Run(trace, np.array(x_hat), commands)


def _check_bounded(problem, ctrl, run: _Run) -> None:
    """Estimate within the RoM plus the margin and the speed bound; commands finite in
    [0, 1]; never a non-finite linearisation."""
    nq = problem.model.nq
    q, qd = run.x_hat[:, :nq], run.x_hat[:, nq : 2 * nq]
    beyond = np.maximum(q - problem.q_max, problem.q_min - q).max()
    assert beyond <= ROM_MARGIN_RAD + 1e-12, math.degrees(beyond)
    speed = ctrl.estimator.z_max[nq : 2 * nq]
    assert np.all(np.abs(qd) <= speed + 1e-12), np.abs(qd).max(axis=0)
    u = run.trace.u
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0
    assert not any("not finite" in c.message for c in run.commands)
    assert FallbackReason.NOT_FINITE.value not in run.trace.fallback


def _check_bursts(problem, run: _Run, bursts) -> None:
    """One re-entry per burst, at its first valid sample, saying how long the gap was,
    never on a stage of the old plan; the tracking recovered within a second (the fall
    during the gap, with the stimulation ramped out, is the first second's: up to 19 deg
    RMSE over the 2 s after a 0.5 s burst in K1's hold)."""
    dt = problem.dt
    events = [k for k, c in enumerate(run.commands) if c.event is Event.REENTRY]
    ends = [round((t0 + n) / dt) for t0, n in bursts]
    assert events == ends
    tr = run.trace
    for (_, n), k in zip(bursts, ends, strict=True):
        cmd = run.commands[k]
        assert f"reentry after {round(n / dt)} rejected samples" in cmd.message
        assert cmd.status is not Status.FALLBACK_SHIFTED
        late = (tr.t >= k * dt + 1.0) & (tr.t < k * dt + RECOVERY_S)
        rmse = np.degrees(np.sqrt(np.mean((tr.q[late] - tr.q_ref[late]) ** 2, axis=0)))
        assert rmse.max() < RECOVERED_DEG, rmse


# ------------------------------------------------------------- issue 29's failure


def test_a_gap_after_readings_that_did_not_answer_keeps_the_estimate_in_the_rom(k1):
    """Issue 29 reproduced: K1 RTI, readings that do not answer the stimulation (the
    start pose), 0.3 s of NaN mid-extension (t = 1 s). The disturbance estimate has grown
    to the torque that cancels the stimulation (82 N m), so the open-loop model swung
    the old estimate through the end of the range of motion (210.6 deg, 19.9 rad/s at
    the last NaN sample), the first step after the gap failed with "linearisation not
    finite" and sent the stale plan's u = 0.46 (FALLBACK_SHIFTED). Now the estimate
    coasts 0.1 s (91.5 deg, 1.3 rad/s) and is held, the re-entry re-initialises q, qd
    from the reading, and the re-entry step solves."""
    plant = _Unanswering(Plant.from_problem(k1), [(1.0, 0.3)], k1.x0[: k1.model.nq])
    ctrl = RtiController(k1, deadline_s=RELAXED)
    run = _run(k1, ctrl, [(1.0, 0.3)], 2.5, plant)
    assert ctrl.estimator.d[0] > 50.0  # the torque that cancels the stimulation
    _check_bounded(k1, ctrl, run)
    peak = math.degrees(run.x_hat[50:65, 0].max())
    assert peak < 92.0, peak  # 210.6 before
    assert np.abs(run.x_hat[50:65, 1]).max() < 1.5  # rad/s; 19.9 before
    events = [k for k, c in enumerate(run.commands) if c.event is Event.REENTRY]
    assert events == [65]
    cmd = run.commands[65]
    assert cmd.status is Status.OK and "re-initialised" in cmd.message
    assert abs(run.x_hat[65, 0] - k1.x0[0]) < 1e-12  # q from the reading
    assert all(c.status is Status.OK for c in run.commands[65:])


# --------------------------------------------------- NaN bursts at every phase of K1


@pytest.fixture(scope="module")
def k1_controllers():
    k1 = problems.k1()
    return k1, {"rti": RtiController(k1, deadline_s=RELAXED),
                "nmpc": NmpcController(k1, deadline_s=RELAXED)}


@pytest.mark.parametrize("length", BURSTS_S)
@pytest.mark.parametrize("phase", list(K1_PHASES))
@pytest.mark.parametrize("kind", ["rti", "nmpc"])
def test_k1_nan_bursts_at_every_phase(k1_controllers, kind, phase, length):
    k1, ctrls = k1_controllers
    ctrl = ctrls[kind]
    bursts = [(K1_PHASES[phase], length)]
    run = _run(k1, ctrl, bursts, K1_PHASES[phase] + length + RECOVERY_S)
    _check_bounded(k1, ctrl, run)
    _check_bursts(k1, run, bursts)


# --------------------------------------------------- NaN bursts at every phase of L5

#: L5's phases (period 11.5 s: hip rotation out 0-2 s, hold to 2.5, back to 4.5;
#: abduction with knee extension and plantarflexion to 7.5, hold to 8.5, back to 11.5),
#: burst starts per length, each burst followed by 2 s of tracking before the next.
L5_BURSTS = {
    0.1: (1.0, 3.5, 6.0, 8.1, 10.2),  # rotation out, back, abduction, its hold, return
    0.5: (2.1, 6.0, 9.5),  # rotation hold, abduction, return
    2.0: (1.0, 7.0, 11.5),  # rotation out, end of the abduction, rest (next period)
}


@pytest.fixture(scope="module")
def l5_rti():
    l5 = problems.l5()
    return l5, RtiController(l5, deadline_s=RELAXED)


@pytest.mark.slow
@pytest.mark.parametrize("length", list(L5_BURSTS))
def test_l5_nan_bursts_at_every_phase(l5_rti, length):
    l5, ctrl = l5_rti
    bursts = [(t0, length) for t0 in L5_BURSTS[length]]
    run = _run(l5, ctrl, bursts, bursts[-1][0] + length + RECOVERY_S)
    _check_bounded(l5, ctrl, run)
    _check_bursts(l5, run, bursts)


# --------------------------------------------------- the plan through a gap


class _Scripted(RtiController):
    """RTI that records its plans (stimulation, by sample) and fails on given samples
    (a failed solve, or a non-finite linearisation)."""

    schedule: ClassVar[dict[int, str]] = {}

    def _plan(self, t, x_hat, p_hat, u_prev):
        k = round(t / self.problem.dt)
        kind = self.schedule.get(k)
        if kind == "fail":
            return Plan(np.zeros((self.N, self.problem.model.nu)), False, "forced failure")
        if kind == "not_finite":
            return Plan(np.zeros((self.N, self.problem.model.nu)), False,
                        "linearisation not finite (forced)", finite=False)
        plan = super()._plan(t, x_hat, p_hat, u_prev)
        self.plans[k] = self.to_stimulation(plan.u)
        return plan


@pytest.fixture(scope="module")
def scripted():
    k1 = problems.k1()
    return k1, _Scripted(k1, deadline_s=RELAXED, comfort=None)


def _scripted_run(k1, ctrl, nan_samples, schedule):
    ctrl.schedule, ctrl.plans = schedule, {}
    dt = k1.dt
    bursts = [(k * dt, dt) for k in nan_samples]
    return _run(k1, ctrl, bursts, 1.0)


def test_rejected_samples_advance_the_plan_by_one_stage_each(scripted):
    """Two NaN samples (19, 20) inside the coast, then a failed solve at the re-entry
    (21): the fallback is the stage of sample 18's plan meant for sample 21 (its fourth
    row), not its second (before issue 29 rejected samples did not consume the plan)."""
    k1, ctrl = scripted
    run = _scripted_run(k1, ctrl, (19, 20), {21: "fail"})
    cmd = run.commands[21]
    assert cmd.event is Event.REENTRY and "re-initialised" not in cmd.message
    assert cmd.status is Status.FALLBACK_SHIFTED
    assert cmd.fallback_reason is FallbackReason.SOLVER_FAILED
    plan = ctrl.plans[18]
    assert np.abs(plan[3] - plan[1]).max() > 1e-3  # the test can tell the stages apart
    expected = np.minimum(plan[3], run.trace.u[20] + ctrl.safety.limits.du_max)
    np.testing.assert_allclose(cmd.u, expected, rtol=0, atol=1e-12)


def test_a_failed_step_after_a_held_gap_ramps_down_rather_than_use_the_old_plan(scripted):
    """Ten NaN samples (the estimate held after five) and a failed solve at the
    re-entry: the old plan still had 14 stages, but it predates the gap, so the step
    ramps down, and says it is a re-entry."""
    k1, ctrl = scripted
    run = _scripted_run(k1, ctrl, range(10, 20), {20: "fail"})
    cmd = run.commands[20]
    assert cmd.event is Event.REENTRY and "re-initialised" in cmd.message
    assert cmd.status is Status.FALLBACK_RAMP
    assert cmd.fallback_reason is FallbackReason.SOLVER_FAILED
    np.testing.assert_allclose(cmd.u, ctrl.safety.ramp_down(run.trace.u[19]), atol=1e-12)
    assert run.commands[21].status is Status.OK and run.commands[21].event is None


def test_a_non_finite_linearisation_ramps_down_and_says_so(scripted):
    """A plan whose linearisation was not finite: the step ramps down with the reason
    not_finite, although a shifted plan is at hand (it was planned along the trajectory
    that just failed)."""
    k1, ctrl = scripted
    run = _scripted_run(k1, ctrl, (), {30: "not_finite"})
    cmd = run.commands[30]
    assert cmd.status is Status.FALLBACK_RAMP
    assert cmd.fallback_reason is FallbackReason.NOT_FINITE
    assert run.trace.u[29].max() > 0.1  # there was something to ramp down from
    np.testing.assert_allclose(cmd.u, ctrl.safety.ramp_down(run.trace.u[29]), atol=1e-12)
