"""The runner on a virtual clock: a 60 s K1 session that tracks, deadlines without
drift, deadline misses, and every stop path (misses, stale sensors, a device error,
SIGTERM, Ctrl-C, a controller exception, a recording that runs out) ramping to zero;
the start-up check refusing mismatched electrodes, a silent device and a silent sensor.

The stimulator here is a recording test double (:class:`RecordingStimulator`), not a
backend of emsmpc.devices.
"""

from __future__ import annotations

import json
import math
import os
import signal

import numpy as np
import pytest

from emsmpc.controllers.base import Command, Status
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.devices.base import DeviceError, SendResult, StimulatorConfig
from emsmpc.io.session_log import read_session_log
from emsmpc.runtime import (
    EndPath,
    ReplaySource,
    Runner,
    RunnerSettings,
    SimulatedPlantSource,
    StartupError,
    StopReason,
    VirtualClock,
)
from emsmpc.sensing.measurement import Measurement

RAMP_RATE = SafetyLimits().ramp_rate  # 0.1 per sample


class RecordingStimulator:
    """A Stimulator double: records open/configure/send/stop/close; fails on demand.

    fail_at: the send index that raises DeviceError; gone: every later send fails too.
    refuse_config: configure raises DeviceError.
    """

    name = "recording"
    test_double = True  # no profile and limits: the runner's device check is skipped

    def __init__(self, fail_at: int | None = None, gone: bool = False,
                 refuse_config: bool = False) -> None:
        self.fail_at, self.gone, self.refuse_config = fail_at, gone, refuse_config
        self.calls: list[str] = []
        self.sent: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.config: StimulatorConfig | None = None
        self._n = 0
        self._failed = False

    def open(self) -> None:
        self.calls.append("open")

    def configure(self, config: StimulatorConfig) -> None:
        self.calls.append("configure")
        if self.refuse_config:
            raise DeviceError("recording: NACK on configure")
        self.config = config

    def send(self, command: Command, t: float) -> SendResult:
        n, self._n = self._n, self._n + 1
        if n == self.fail_at or (self.gone and self._failed):
            self._failed = True
            raise DeviceError(f"recording: send {n} timed out")
        self.calls.append("send")
        self.sent.append((t, np.array(command.u, float), np.array(command.current_ma, float)))
        return SendResult(t=t, current_ma=tuple(command.current_ma),
                          pulse_width_us=tuple(command.pulse_width_us))

    def stop(self) -> None:
        self.calls.append("stop")

    def close(self) -> None:
        self.calls.append("close")

    def __enter__(self) -> RecordingStimulator:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def u(self) -> np.ndarray:
        return np.array([s[1] for s in self.sent])


class ConstantController:
    """u = level on every group, through the safety layer; ``slow`` (k -> s) spends
    virtual time in the step; ``hook`` (k) runs inside the step (a signal, an error)."""

    name = "constant"

    def __init__(self, problem, clock: VirtualClock, level: float = 0.35,
                 slow=None, hook=None) -> None:
        self.safety = SafetyLayer.for_problem(problem, SafetyLimits(du_max=1.0))
        self.level, self.clock, self.slow, self.hook = level, clock, slow, hook
        self.k = 0
        self.u = np.zeros(self.safety.nu)

    def reset(self, x0) -> None:
        self.k = 0

    def step(self, t: float, measurement: Measurement) -> Command:
        k, self.k = self.k, self.k + 1
        if self.hook is not None:
            self.hook(k)
        if self.slow is not None:
            self.clock.advance(self.slow(k))
        self.u, _ = self.safety.limit(np.full(self.safety.nu, self.level), self.u)
        return self.safety.command(self.u, Status.OK)


class HeldSource:
    """Fresh readings of the start pose at every read until ``until`` s, then nothing."""

    name = "held"

    def __init__(self, problem, until: float = math.inf) -> None:
        nq = problem.model.nq
        self.q, self.until = problem.x0[:nq].copy(), until
        self.finished, self.fresh, self._t = False, False, -math.inf
        self.applied: list[np.ndarray] = []

    def read(self, t: float):
        if t <= self.until:
            self._t, self.fresh = t, True
        else:
            self.fresh = False
        return None if self._t == -math.inf else Measurement(self._t, self.q, 0 * self.q)

    def age(self, t: float) -> float:
        return t - self._t

    def apply(self, u, t: float) -> None:
        self.applied.append(np.array(u))

    def close(self) -> None:
        pass


def _run(problem, tmp_path, *, duration=2.0, controller=None, stimulator=None, source=None,
         clock=None, **settings):
    clock = clock or VirtualClock()
    controller = controller or ConstantController(problem, clock)
    stimulator = stimulator or RecordingStimulator()
    source = source or HeldSource(problem)
    runner = Runner(problem, controller, stimulator, source, clock, tmp_path / "s.jsonl",
                    RunnerSettings(duration_s=duration, **settings))
    return runner.run(), stimulator, clock, source


def _assert_ramped(stim: RecordingStimulator, level: float) -> None:
    """The last sends step down by the ramp rate to exactly 0, then stop and close."""
    u = stim.u[:, 0]
    n = math.ceil(level / RAMP_RATE - 1e-9)
    np.testing.assert_allclose(u[-n - 1:], [level - RAMP_RATE * i for i in range(n)] + [0.0],
                               atol=1e-12)
    assert stim.calls[-2:] == ["stop", "close"]


def _lines(path):
    return [json.loads(x) for x in path.read_text().splitlines()]


@pytest.mark.slow
def test_60_s_k1_session_on_the_virtual_clock_tracks(k1, tmp_path):
    from emsmpc.controllers.rti import RtiController

    clock = VirtualClock(t0=1000.0)
    stim = RecordingStimulator()
    runner = Runner(k1, RtiController(k1, qp="osqp"), stim, SimulatedPlantSource(k1), clock,
                    tmp_path / "session.jsonl", RunnerSettings(duration_s=60.0),
                    electrodes=("knee_extensors", "knee_flexors"))
    res = runner.run()
    assert res.stop_reason is StopReason.COMPLETED
    # 3000 steps of the exercise, then the end (60 s is 12 periods: the knee is at its
    # 90 deg start, 10 deg above the rest pose, so it is lowered there and released).
    assert res.steps == 3000 and res.misses == 0
    assert len(stim.sent) == 3000 + res.lower_steps + res.ramp_steps
    assert stim.calls[:2] == ["open", "configure"] and stim.calls[-2:] == ["stop", "close"]
    assert stim.config.groups == k1.model.stimulated and stim.config.channels == (1, 2)
    # No drift: every deadline is exactly t0 + k dt as the clock computes it.
    n = len(stim.sent)
    expected = 1000.0 + np.arange(n) * k1.dt
    assert np.array_equal(np.array(clock.sleeps[:n]), expected)
    log = read_session_log(tmp_path / "session.jsonl")
    assert len(log.records) == n and [r["k"] for r in log.records] == list(range(n))
    assert log.end["stop_reason"] == "completed" and log.dropped_lines == 0
    # Tracking: the true plant knee against the reference, on the 50 Hz grid (measured
    # 0.53 deg; the offline-clock closed loop of the same controller: see closed_loop).
    rmse = log.trace.metrics["rmse_deg"]["knee_flexion"]
    assert rmse < 1.0
    rec = log.records[100]
    assert set(rec) >= {"t", "q", "qd", "q_ref", "x_hat", "true", "u", "current_ma",
                        "pulse_width_us", "charge_uc", "status", "sent_s", "late"}
    np.testing.assert_allclose(rec["current_ma"], np.array(rec["u"]) * 130.0)


def test_deadline_misses_are_counted_and_n_in_a_row_stop_with_a_ramp(k1, tmp_path):
    clock = VirtualClock()
    # Steps 10, 12, 14 are slow (30 ms > 20 ms budget), then from step 30 on every step.
    slow = lambda k: 0.03 if k in (10, 12, 14) or k >= 30 else 0.0  # noqa: E731
    ctrl = ConstantController(k1, clock, level=0.35, slow=slow)
    res, stim, _, _ = _run(k1, tmp_path, controller=ctrl, clock=clock,
                           max_consecutive_misses=5)
    assert res.stop_reason is StopReason.DEADLINE_MISSES
    assert res.misses == 3 + 5 and res.max_run_of_misses == 5 and res.steps == 35
    _assert_ramped(stim, 0.35)
    lines = _lines(tmp_path / "s.jsonl")
    late = [r["k"] for r in lines if r["type"] == "step" and r["late"]]
    assert late == [10, 12, 14, 30, 31, 32, 33, 34]
    assert lines[-1]["stop_reason"] == "deadline_misses"
    assert [r["phase"] for r in lines if r["type"] == "step"][-4:] == ["ramp"] * 4


def test_stale_sensor_ramps_and_stops(k1, tmp_path):
    res, stim, _, src = _run(k1, tmp_path, source=HeldSource(k1, until=1.0),
                             max_sensor_age_s=0.11)
    assert res.stop_reason is StopReason.STALE_SENSOR
    # Readings end at t = 1.0; at t = 1.12 (step 56) the newest is 0.12 s old (> 0.11).
    assert res.steps == 56
    _assert_ramped(stim, 0.35)
    assert len(src.applied) == len(stim.sent)  # the source felt every send


@pytest.mark.parametrize("gone", [False, True])
def test_device_error_stops(k1, tmp_path, gone):
    res, stim, _, _ = _run(k1, tmp_path, stimulator=RecordingStimulator(fail_at=20, gone=gone))
    assert res.stop_reason is StopReason.DEVICE_ERROR and "send 20 timed out" in res.message
    assert res.steps == 20
    # A failed send is followed by the device's Stop: nothing more is sent, not even a
    # ramp (an update after Stop could start the stimulation again).
    assert len(stim.sent) == 20 and stim.calls[-2:] == ["stop", "close"]
    assert "send" not in stim.calls[stim.calls.index("stop"):]
    end = _lines(tmp_path / "s.jsonl")[-1]
    assert end["stop_reason"] == "device_error" and end["end_path"] == "cut"
    assert res.end_path is EndPath.CUT and res.ramp_steps == 0


def _main_thread_only() -> None:
    """Signal handlers can only be installed from the main thread (else the signal
    would kill the test process)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers need the main thread")


def test_sigterm_ramps_and_stops(k1, tmp_path):
    _main_thread_only()
    clock = VirtualClock()
    before = signal.getsignal(signal.SIGTERM)
    hook = lambda k: os.kill(os.getpid(), signal.SIGTERM) if k == 25 else None  # noqa: E731
    res, stim, _, _ = _run(k1, tmp_path, controller=ConstantController(k1, clock, hook=hook),
                           clock=clock)
    assert res.stop_reason is StopReason.SIGTERM
    assert res.steps == 26  # the step that was running finishes; the next one stops
    _assert_ramped(stim, 0.35)
    assert signal.getsignal(signal.SIGTERM) is before


def test_ctrl_c_ramps_and_stops(k1, tmp_path):
    clock = VirtualClock()

    def hook(k):
        if k == 30:
            raise KeyboardInterrupt

    res, stim, _, _ = _run(k1, tmp_path, controller=ConstantController(k1, clock, hook=hook),
                           clock=clock)
    assert res.stop_reason is StopReason.INTERRUPTED and res.steps == 30
    _assert_ramped(stim, 0.35)


def test_sigint_handler_stops_at_the_next_step(k1, tmp_path):
    _main_thread_only()
    clock = VirtualClock()
    hook = lambda k: os.kill(os.getpid(), signal.SIGINT) if k == 5 else None  # noqa: E731
    res, stim, _, _ = _run(k1, tmp_path, controller=ConstantController(k1, clock, hook=hook),
                           clock=clock)
    assert res.stop_reason is StopReason.INTERRUPTED and res.steps == 6
    _assert_ramped(stim, 0.35)


def test_controller_exception_ramps_and_stops(k1, tmp_path):
    clock = VirtualClock()

    def hook(k):
        if k == 12:
            raise RuntimeError("boom")

    res, stim, _, _ = _run(k1, tmp_path, controller=ConstantController(k1, clock, hook=hook),
                           clock=clock)
    assert res.stop_reason is StopReason.CONTROLLER_ERROR and "boom" in res.message
    _assert_ramped(stim, 0.35)


def test_replay_runs_out_and_stops(k1, tmp_path):
    t = np.arange(40) * k1.dt
    q = np.full((40, 1), k1.x0[0])
    res, stim, _, _ = _run(k1, tmp_path, source=ReplaySource(t, q, 0 * q))
    assert res.stop_reason is StopReason.SOURCE_ENDED
    assert res.steps == 40
    _assert_ramped(stim, 0.35)


def test_completed_session_ramps_out_when_the_controller_cannot_lower(k1, tmp_path):
    # The constant controller follows no reference: the planned end is the ramp.
    res, stim, _, _ = _run(k1, tmp_path, duration=1.0)
    assert res.stop_reason is StopReason.COMPLETED and res.steps == 50
    assert res.end_path is EndPath.RAMP and "retarget" in res.end_note
    assert res.ramp_steps == 4 and len(stim.sent) == 54
    _assert_ramped(stim, 0.35)


def test_startup_refuses_mismatched_electrodes(k1, tmp_path):
    clock = VirtualClock()
    stim = RecordingStimulator()
    runner = Runner(k1, ConstantController(k1, clock), stim, HeldSource(k1), clock,
                    tmp_path / "s.jsonl", RunnerSettings(duration_s=1.0),
                    electrodes=("knee_extensors",))
    with pytest.raises(StartupError, match=r"no electrode on \['knee_flexors'\]"):
        runner.run()
    assert stim.sent == [] and "send" not in stim.calls
    assert _lines(tmp_path / "s.jsonl")[-1]["stop_reason"] == "startup_failed"


def test_startup_refuses_a_device_that_does_not_configure(k1, tmp_path):
    with pytest.raises(StartupError, match="NACK on configure"):
        _run(k1, tmp_path, stimulator=RecordingStimulator(refuse_config=True))


def test_startup_refuses_a_silent_sensor(k1, tmp_path):
    with pytest.raises(StartupError, match="no valid reading within 1 s"):
        _run(k1, tmp_path, source=HeldSource(k1, until=-1.0))


def test_startup_refuses_duplicate_channels(k1, tmp_path):
    clock = VirtualClock()
    runner = Runner(k1, ConstantController(k1, clock), RecordingStimulator(), HeldSource(k1),
                    clock, tmp_path / "s.jsonl", RunnerSettings(duration_s=1.0),
                    channels=(1, 1))
    with pytest.raises(StartupError, match="distinct"):
        runner.run()


def test_settings_are_validated():
    from emsmpc.errors import ConfigError

    with pytest.raises(ConfigError, match="max_consecutive_misses"):
        RunnerSettings(max_consecutive_misses=0)
    with pytest.raises(ConfigError, match="max_sensor_age_s"):
        RunnerSettings(max_sensor_age_s=-1.0)


def test_log_reader_drops_a_partial_last_line_and_refuses_other_files(k1, tmp_path):
    from emsmpc.errors import ConfigError

    _run(k1, tmp_path, duration=0.5)
    path = tmp_path / "s.jsonl"
    lines = path.read_text().splitlines()
    cut = tmp_path / "cut.jsonl"  # as if killed while writing step 10
    cut.write_text("\n".join(lines[:11]) + "\n" + lines[11][: len(lines[11]) // 2])
    log = read_session_log(cut)
    assert log.end is None and log.dropped_lines == 1 and len(log.records) == 10
    assert log.trace.metrics["session"]["stop_reason"] is None
    assert log.trace.u.shape == (10, 2) and np.all(log.trace.u[:, 0] > 0)
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"type": "step"}\n')
    with pytest.raises(ConfigError, match="no emsmpc session-log header"):
        read_session_log(bad)
