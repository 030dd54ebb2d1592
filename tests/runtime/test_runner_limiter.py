"""Issue 30 on the runner side: every command the runner sends goes through one safety
layer (a raw controller is limited, a limiting one passes unchanged); the stimulator's
profile and limits must equal the layer's; the session starts from the measured
start-up reading; the timing limits are consistent; stop/close and ramp-read errors
are logged with their reason."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from emsmpc.controllers.base import Command, Status
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.devices import SimulatedStimulator
from emsmpc.errors import ConfigError
from emsmpc.runtime import ReplaySource, Runner, RunnerSettings, StartupError, VirtualClock
from emsmpc.sensing.measurement import Measurement


class RawController:
    """No safety layer of its own: asks ``level`` on every group at every step, and
    remembers the x0 of its last reset."""

    name = "raw"

    def __init__(self, nu: int, level: float = 1.0) -> None:
        self.nu, self.level = nu, level
        self.x0: np.ndarray | None = None

    def reset(self, x0) -> None:
        self.x0 = np.array(x0, dtype=float)

    def step(self, t: float, measurement: Measurement) -> Command:
        return Command(u=np.full(self.nu, self.level))


class LimitingController(RawController):
    """Limits its request through ``safety`` against its own previous output, as the
    controllers of emsmpc do (RoM guard, then the limiter)."""

    def __init__(self, safety: SafetyLayer, level: float) -> None:
        super().__init__(safety.nu, level)
        self.safety = safety
        self.u = np.zeros(safety.nu)

    def step(self, t: float, measurement: Measurement) -> Command:
        u, stopped = self.safety.rom_guard(measurement.q, np.full(self.nu, self.level))
        self.u, limited = self.safety.limit(u, self.u)
        return self.safety.command(self.u, Status.OK, limited=limited | stopped)


def _held(problem, knee_deg: float, duration: float = 1.0) -> ReplaySource:
    t = np.arange(0.0, duration + 2 * problem.dt, problem.dt)
    q = np.full((t.size, 1), math.radians(knee_deg))
    return ReplaySource(t, q, 0 * q)


def _steps(path):
    return [r for r in map(json.loads, path.read_text().splitlines()) if r["type"] == "step"]


def _end(path):
    return next(r for r in map(json.loads, path.read_text().splitlines()) if r["type"] == "end")


def _runner(problem, controller, stim, source, path, duration=0.4, **kw):
    return Runner(problem, controller, stim, source, VirtualClock(), path,
                  RunnerSettings(duration_s=duration, handle_signals=False), **kw)


@pytest.mark.parametrize("knee_deg", [150.0, 160.0])
def test_a_raw_controller_through_the_runner_is_rate_rom_and_charge_limited(k1, tmp_path,
                                                                          knee_deg):
    """0 -> 1.0 on both antagonists asked at once (today: 0 -> 130 mA in one sample on
    both). Sent: +0.25 per sample (du_max), at most the charge limit (20 uC -> 0.5128
    of the 300 us x 130 mA profile), and at 160 deg (beyond q_max 150 + 5 deg margin)
    the flexors, which push further out, get 0."""
    m = k1.model
    stim = SimulatedStimulator(m.device, SafetyLimits(max_charge_uc=20.0), sleep=False)
    limits = SafetyLimits(max_charge_uc=20.0)
    runner = _runner(k1, RawController(2), stim, _held(k1, knee_deg), tmp_path / "s.jsonl",
                     limits=limits)
    runner.run()
    sent = np.array([r.current_ma for r in stim.records])  # mA, (sends, 2)
    u = sent / m.device.current_ma
    du = np.diff(np.vstack([np.zeros(2), u]), axis=0)
    assert np.all(du <= limits.du_max + 1e-12)
    cap = 20.0 / 39.0
    charge = sent * m.device.pulse_width_us * 1e-3
    assert np.all(charge <= 20.0) and charge.max() == pytest.approx(20.0, abs=1e-9)
    ext = list(m.stimulated).index("knee_extensors")
    flx = list(m.stimulated).index("knee_flexors")
    np.testing.assert_allclose(u[:3, ext], [0.25, 0.5, cap], atol=1e-12)
    if knee_deg > 155.0:
        assert np.all(u[:, flx] == 0.0)
    else:
        np.testing.assert_allclose(u[:3, flx], [0.25, 0.5, cap], atol=1e-12)
    steps = [r for r in _steps(tmp_path / "s.jsonl") if r["phase"] == "run"]
    assert all(any(r["runner_limited"]) for r in steps)  # every request of 1.0 was changed
    assert steps[0]["u_requested"] == [1.0, 1.0]
    np.testing.assert_allclose(steps[0]["charge_uc"], charge[0], atol=1e-12)


def test_a_command_already_limited_by_the_same_layer_passes_unchanged(k1, tmp_path):
    """The controller's own layer is the runner's: limiting twice is the identity (no
    double rate limiting): what is sent is exactly what the controller returned."""
    safety = SafetyLayer.for_problem(k1, SafetyLimits(du_max=0.1))
    ctrl = LimitingController(safety, level=0.7)
    stim = SimulatedStimulator(k1.model.device, sleep=False)
    runner = _runner(k1, ctrl, stim, _held(k1, 90.0), tmp_path / "s.jsonl")
    assert runner.safety is safety
    runner.run()
    steps = [r for r in _steps(tmp_path / "s.jsonl") if r["phase"] == "run"]
    assert not any(any(r["runner_limited"]) for r in steps)
    u = np.array([r["u"] for r in steps])[:, 0]
    np.testing.assert_allclose(u[:8], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.7], atol=1e-12)


def test_runner_limits_that_differ_from_the_controllers_are_a_config_error(k1, tmp_path):
    safety = SafetyLayer.for_problem(k1)
    with pytest.raises(ConfigError, match="differ from the controller's safety limits"):
        _runner(k1, LimitingController(safety, 0.3), SimulatedStimulator(k1.model.device),
                _held(k1, 90.0), tmp_path / "s.jsonl", limits=SafetyLimits(du_max=0.1))


def test_the_issue_case_a_500_us_stimulator_under_a_20_uc_layer_is_refused(k1, tmp_path):
    """SafetyLimits(max_charge_uc=20) on the model's 300 us profile, a stimulator with a
    500 us profile: today it completed and delivered 33.3 uC per phase; now StartupError
    and nothing is sent (the stimulator is never opened)."""
    wide = dataclasses.replace(k1.model.device, pulse_width_us=500.0)
    stim = SimulatedStimulator(wide, sleep=False)
    runner = _runner(k1, RawController(2), stim, _held(k1, 90.0), tmp_path / "s.jsonl",
                     limits=SafetyLimits(max_charge_uc=20.0))
    with pytest.raises(StartupError, match=r"pulse_width_us=500\.0.*is not the safety layer"):
        runner.run()
    assert stim.records == [] and stim.configs == []
    assert _end(tmp_path / "s.jsonl")["stop_reason"] == "startup_failed"


def test_a_stimulator_with_looser_limits_than_the_layer_is_refused(k1, tmp_path):
    """Same profile, but the stimulator checks the device maxima (39 uC) while the layer
    limits 20 uC: refused, naming both triples."""
    stim = SimulatedStimulator(k1.model.device, sleep=False)
    runner = _runner(k1, RawController(2), stim, _held(k1, 90.0), tmp_path / "s.jsonl",
                     limits=SafetyLimits(max_charge_uc=20.0))
    with pytest.raises(StartupError, match=r"\(130.0, 500.0, 65.0\).*\(130.0, 500.0, 20.0\)"):
        runner.run()
    assert stim.records == []


class _Bare:
    """A stimulator without profile and limits (not marked a test double)."""

    name = "bare"

    def __init__(self) -> None:
        self.calls: list[str] = []

    def open(self) -> None:
        self.calls.append("open")

    def configure(self, config) -> None:
        self.calls.append("configure")

    def send(self, command, t):
        self.calls.append("send")

    def stop(self) -> None:
        self.calls.append("stop")
        raise RuntimeError("port vanished")

    def close(self) -> None:
        self.calls.append("close")


def test_a_stimulator_without_a_profile_is_refused_and_stop_errors_are_logged(k1, tmp_path):
    stim = _Bare()
    runner = _runner(k1, RawController(2), stim, _held(k1, 90.0), tmp_path / "s.jsonl")
    with pytest.raises(StartupError, match="'bare' has no device profile and limits"):
        runner.run()
    assert "send" not in stim.calls and "open" not in stim.calls
    end = _end(tmp_path / "s.jsonl")
    assert end["stop_errors"] == ["stop: RuntimeError('port vanished')"]


def test_the_session_starts_from_the_measured_reading_not_x0(k1, tmp_path):
    """Leg at 60 deg, x0 at 90 deg: the controller is reset to the reading (q = 60 deg,
    qd = 0, activations 0); a reading beyond the RoM is clipped into it."""
    for knee_deg, expect_deg in ((60.0, 60.0), (160.0, 150.0)):
        ctrl = RawController(2, level=0.0)
        stim = SimulatedStimulator(k1.model.device, sleep=False)
        _runner(k1, ctrl, stim, _held(k1, knee_deg), tmp_path / f"{knee_deg}.jsonl",
                duration=0.1).run()
        np.testing.assert_allclose(ctrl.x0, k1.model.state(q=[math.radians(expect_deg)]),
                                   atol=1e-12)
        assert math.degrees(k1.x0[0]) == pytest.approx(90.0)


def test_the_rti_estimate_starts_at_the_measured_60_deg(k1, tmp_path):
    """With the RTI controller (its estimator), the first step's estimate is within
    2 deg of the measured 60 deg (today it started at x0 = 90 deg and took 4 samples)."""
    from emsmpc.controllers.rti import RtiController

    stim = SimulatedStimulator(k1.model.device, sleep=False)
    _runner(k1, RtiController(k1, qp="osqp"), stim, _held(k1, 60.0), tmp_path / "s.jsonl",
            duration=0.1).run()
    first = _steps(tmp_path / "s.jsonl")[0]
    assert abs(math.degrees(first["x_hat"][0]) - 60.0) < 2.0


@pytest.mark.parametrize(("limits", "settings", "device", "match"), [
    (SafetyLimits(max_age_s=0.2), {"max_sensor_age_s": 0.1}, {},
     r"max_age_s=0.2 s exceeds the runner's max_sensor_age_s=0.1 s"),
    (SafetyLimits(), {}, {"frequency_hz": 10.0},
     r"frequency_hz=10 Hz gives 0.2 pulses per sample of dt=0.02 s"),
])
def test_inconsistent_ages_or_frequency_are_refused(k1, tmp_path, limits, settings, device,
                                                    match):
    profile = dataclasses.replace(k1.model.device, **device)
    safety = SafetyLayer(limits, k1.model.stimulated, profile, k1.q_min, k1.q_max,
                         k1.model.free_joints)
    stim = SimulatedStimulator(profile, sleep=False)
    runner = Runner(k1, LimitingController(safety, 0.3), stim, _held(k1, 90.0),
                    VirtualClock(), tmp_path / "s.jsonl",
                    RunnerSettings(duration_s=0.2, handle_signals=False, **settings))
    with pytest.raises(StartupError, match=match):
        runner.run()
    assert stim.records == []


class _FailingReads(ReplaySource):
    """Reads raise once the session is stopping (after ``t_fail`` s)."""

    def __init__(self, problem, t_fail: float) -> None:
        t = np.arange(0.0, 0.2 + 1e-9, problem.dt)
        q = np.full((t.size, 1), math.radians(90.0))
        super().__init__(t, q, 0 * q)
        self.t_fail = t_fail

    def read(self, t: float):
        if t > self.t_fail:
            raise OSError("sensor cable pulled")
        return super().read(t)


def test_failed_reads_during_the_ramp_are_logged_with_their_reason(k1, tmp_path):
    """The recording ends at 0.2 s (source ended -> the ramp); every ramp read raises:
    each ramp record and the end record say why."""
    stim = SimulatedStimulator(k1.model.device, sleep=False)
    _runner(k1, RawController(2, level=0.5), stim, _FailingReads(k1, 0.25),
            tmp_path / "s.jsonl", duration=1.0).run()
    ramp = [r for r in _steps(tmp_path / "s.jsonl") if r["phase"] == "ramp"]
    assert ramp and all(r["errors"] == ["read: OSError('sensor cable pulled')"]
                        for r in ramp if r["t"] > 0.25)
    end = _end(tmp_path / "s.jsonl")
    assert any("sensor cable pulled" in e for e in end["ramp_errors"])
    assert end["stop_errors"] == []
