"""Receding-horizon controllers in the closed loop: bounded output, fallbacks, tracking."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from emsmpc.controllers import receding
from emsmpc.controllers.base import FallbackReason, Measurement, Status
from emsmpc.controllers.receding import Plan, RecedingHorizonController
from emsmpc.controllers.rti import RtiController
from emsmpc.sim.closed_loop import closed_loop

RELAXED = 1.0  # s: a deadline no solve misses, so runs do not depend on machine load


@pytest.fixture(scope="module")
def rti(k1):
    return RtiController(k1, deadline_s=RELAXED)


def test_every_command_is_bounded_and_in_device_limits(k1, rti):
    trace = closed_loop(k1, rti, duration=2.0, seed=3)
    assert np.all(np.isfinite(trace.u)) and trace.u.min() >= 0.0 and trace.u.max() <= 1.0
    assert np.all(np.abs(np.diff(trace.u, axis=0)) <= rti.safety.limits.du_max + 1e-12)
    cmd = rti.step(2.0, Measurement(2.0, trace.q_meas[-1], trace.qd_meas[-1]))
    dev = k1.model.device
    assert np.all(cmd.current_ma <= dev.max_current_ma + 1e-9)
    assert np.all(cmd.pulse_width_us <= dev.max_pulse_width_us + 1e-9)


class _Failing(RtiController):
    def _plan(self, t, x_hat, p_hat, u_prev):
        raise RuntimeError("injected solver crash")


def test_solver_crash_ramps_down_and_never_raises(k1):
    ctrl = _Failing(k1, deadline_s=RELAXED)
    ctrl.u_last = np.array([0.35, 0.2])
    seen = []
    for k in range(6):
        cmd = ctrl.step(0.02 * k, Measurement(0.02 * k, np.radians([90.0]), np.zeros(1)))
        seen.append(cmd.u.copy())
        assert cmd.status is Status.FALLBACK_RAMP
        assert cmd.fallback_reason is FallbackReason.SOLVER_FAILED
        assert "injected solver crash" in cmd.message
    seen = np.array(seen)
    assert np.all(np.diff(seen, axis=0) <= 0) and np.all(seen[-1] == 0.0)


class _Clock:
    """Stands in for ``time`` in the controller module: every solve takes ``solve`` s
    (the scripted controller's plan advances it)."""

    def __init__(self) -> None:
        self.now, self.solve = 0.0, 0.0

    def perf_counter(self) -> float:
        return self.now


class _Scripted(RecedingHorizonController):
    """Plans whose every entry says which step made it: u[j] = 0.2 + 1e-4 (100 k + j)."""

    name = "scripted"
    succeed = True

    def _reset_solver(self) -> None:
        self.k = 0

    clock: _Clock | None = None

    def _plan(self, t, x_hat, p_hat, u_prev):
        if self.clock is not None:
            self.clock.now += self.clock.solve
        codes = 100 * self.k + np.arange(self.N)
        u = 0.2 + 1e-4 * codes[:, None] * np.ones(self.problem.model.nu)
        self.k += 1
        return Plan(u=u, success=self.succeed, message="scripted")


def _origin(u: np.ndarray) -> tuple[int, int]:
    """(step k, stage j) of a scripted plan entry."""
    code = round((float(u[0]) - 0.2) / 1e-4)
    return code // 100, code % 100


@pytest.mark.parametrize(("solve_ms", "n"), [(25.0, 1), (50.0, 2)])
def test_a_late_plan_takes_over_shifted_by_the_samples_it_was_late(k1, monkeypatch, solve_ms,
                                                                    n):
    """Deadline 20 ms: a 25 ms solve at sample k meets sample k+1's deadline, a 50 ms one
    sample k+2's; until then the older plan bridges, and the stage used is the sample's
    offset from the plan's own start."""
    clock = _Clock()
    monkeypatch.setattr(receding, "time", clock)
    ctrl = _Scripted(k1, drive="stimulation")
    ctrl.clock = clock
    meas = Measurement(0.0, np.radians([90.0]), np.zeros(1))
    first = ctrl.step(0.0, meas)  # on time: plan 0, stage 0
    assert first.status is Status.OK and _origin(first.u) == (0, 0)
    clock.solve = solve_ms * 1e-3
    used = []
    for k in range(1, 8):
        cmd = ctrl.step(0.02 * k, replace(meas, t=0.02 * k))
        assert cmd.status is Status.FALLBACK_SHIFTED, (k, cmd.status)
        assert cmd.fallback_reason is FallbackReason.DEADLINE_MISSED
        assert "late by" in cmd.message
        used.append(_origin(cmd.u))
    # The plan made at sample m is first usable at m + n: sample k > n uses plan k - n at
    # its stage n.
    for k, (made, stage) in enumerate(used, start=1):
        if k <= n:  # the on-time plan 0 bridges until the first late plan is due
            assert (made, stage) == (0, k)
        else:
            assert (made, stage) == (k - n, n)


def test_failed_solves_use_the_shifted_plan_then_ramp(k1, monkeypatch):
    monkeypatch.setattr(receding, "time", _Clock())
    ctrl = _Scripted(k1, drive="stimulation")
    meas = Measurement(0.0, np.radians([90.0]), np.zeros(1))
    assert ctrl.step(0.0, meas).status is Status.OK
    ctrl.succeed = False
    cmds = [ctrl.step(0.02 * k, replace(meas, t=0.02 * k)) for k in range(1, k1.N + 3)]
    assert all(c.fallback_reason is FallbackReason.SOLVER_FAILED for c in cmds)
    shifted = [c for c in cmds if c.status is Status.FALLBACK_SHIFTED]
    assert [_origin(c.u) for c in shifted] == [(0, j) for j in range(1, k1.N)]
    assert cmds[-1].status is Status.FALLBACK_RAMP  # the plan ran out


@pytest.mark.parametrize(
    ("q", "qd", "t_meas", "reason"),
    [
        ([np.nan], [0.0], 0.0, FallbackReason.INVALID_MEASUREMENT),
        ([1.5], [np.inf], 0.0, FallbackReason.INVALID_MEASUREMENT),
        ([1.5], [100.0], 0.0, FallbackReason.INVALID_MEASUREMENT),
        ([1.5], [0.0], -1.0, FallbackReason.STALE_MEASUREMENT),
    ],
)
def test_bad_measurements_ramp_down_and_recover(k1, rti, q, qd, t_meas, reason):
    rti.reset(k1.x0)
    rti.u_last = np.array([0.3, 0.3])
    cmd = rti.step(0.0, Measurement(t_meas, np.array(q), np.array(qd)))
    assert cmd.status is Status.FALLBACK_RAMP and cmd.fallback_reason is reason
    assert np.all(cmd.u <= 0.3 - rti.safety.limits.ramp_rate + 1e-12)
    # The next valid measurements are used again (the first QP after a reset may need
    # more than OSQP's iteration budget, so allow a few samples).
    after = [rti.step(0.02 * k, Measurement(0.02 * k, np.radians([90.0]), np.zeros(1)))
             for k in range(1, 5)]
    assert any(c.status is Status.OK for c in after)


class _Fixed(RtiController):
    """Always plans both knee groups at 0.2 (a successful solve), to isolate the guard."""

    def _plan(self, t, x_hat, p_hat, u_prev):
        return Plan(np.full((self.N, 2), 0.2), True, "fixed")


@pytest.mark.parametrize(("side", "stopped_group"), [("above", "knee_flexors"),
                                                      ("below", "knee_extensors")])
def test_joint_beyond_its_range_stops_the_groups_pushing_it_further(k1, side, stopped_group):
    ctrl = _Fixed(k1, deadline_s=RELAXED, drive="stimulation")  # the plan is u itself
    margin = ctrl.safety.limits.rom_margin_rad + np.radians(1.0)
    q = k1.q_max + margin if side == "above" else k1.q_min - margin
    cmd = ctrl.step(0.0, Measurement(0.0, q, np.zeros(1)))
    names = k1.model.stimulated
    assert cmd.status is Status.STOPPED and cmd.fallback_reason is FallbackReason.ROM_EXCEEDED
    assert cmd.u[names.index(stopped_group)] == 0.0
    other = next(g for g in names if g != stopped_group)
    assert cmd.u[names.index(other)] == pytest.approx(0.2)  # the group pushing back stays
    inside = ctrl.step(0.02, Measurement(0.02, np.radians([90.0]), np.zeros(1)))
    assert inside.status is Status.OK and np.allclose(inside.u, 0.2)
