"""The runner with the real RehaStim2 backend on its pty fake, and in real time.

What reaches the device is checked at the device: every StartChannelListMode frame the
fake decoded, its currents and pulse widths against the device profile."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.controllers.rti import RtiController
from emsmpc.io.session_log import read_session_log
from emsmpc.runtime import (
    MonotonicClock,
    Runner,
    RunnerSettings,
    SimulatedPlantSource,
    StopReason,
    VirtualClock,
)

pytest.importorskip("pysciencemode")

from emsmpc.devices import RehaStim2, SimulatedStimulator
from tests.devices.fake_rehastim2 import FakeRehaStim2

UPDATE, STOP = 32, 34  # ScienceMode2: StartChannelListMode, StopChannelListMode


def _updates(fake: FakeRehaStim2) -> tuple[np.ndarray, np.ndarray]:
    """(current mA, pulse width us), one row per update frame the device received (per
    channel: mode, pulse width high and low byte, current)."""
    rows = [np.frombuffer(f.data, np.uint8).reshape(-1, 4) for f in fake.frames
            if f.command == UPDATE]
    cur = np.array([r[:, 3] for r in rows], float)
    pw = np.array([r[:, 1] * 256.0 + r[:, 2] for r in rows], float)
    return cur, pw


def _run(k1, tmp_path, fake, duration=3.0):
    stim = RehaStim2(fake.path, profile=k1.model.device)
    runner = Runner(k1, RtiController(k1), stim, SimulatedPlantSource(k1), VirtualClock(),
                    tmp_path / "s.jsonl", RunnerSettings(duration_s=duration))
    return runner.run()


def _within_profile(k1, cur: np.ndarray, pw: np.ndarray) -> None:
    """Every update inside the profile: current, pulse width, charge per phase."""
    d = k1.model.device
    assert cur.size and np.all(cur <= d.max_current_ma) and np.all(pw <= d.max_pulse_width_us)
    assert np.all(cur * pw * 1e-3 <= d.max_current_ma * d.max_pulse_width_us * 1e-3 + 1e-9)


@pytest.mark.parametrize("fault", ["nack", "silent"])
def test_a_device_fault_stops_the_session_and_nothing_out_of_profile_reached_it(
        k1, tmp_path, fault):
    """K1 on the simulated plant, the real backend on the fake: the device NACKs (or
    goes silent) after 60 updates; the session stops as a device error, the log says
    so, the device got a Stop (NACK: it still answers), and every update it received
    was inside the device profile."""
    kw = {"nack_after": 60} if fault == "nack" else {"silent_after": 60}
    with FakeRehaStim2(**kw) as fake:
        res = _run(k1, tmp_path, fake)
        assert res.stop_reason is StopReason.DEVICE_ERROR, res.message
        cur, pw = _updates(fake)
        if fault == "nack":
            assert fake.wait_count(STOP, 1)
    assert 60 <= res.steps <= 62
    _within_profile(k1, cur, pw)
    log = read_session_log(tmp_path / "s.jsonl")
    assert log.end["stop_reason"] == "device_error"


def test_a_completed_session_on_the_fake_sends_one_update_per_step(k1, tmp_path):
    with FakeRehaStim2() as fake:
        res = _run(k1, tmp_path, fake, duration=2.0)
        assert fake.wait_count(STOP, 1)
        cur, pw = _updates(fake)
    assert res.stop_reason is StopReason.COMPLETED and res.steps == 100
    # One update per step: the 100 of the exercise, then the end's (the leg lowered to
    # rest and released there).
    assert res.lower_steps > 0
    assert cur.shape[0] == 100 + res.lower_steps + res.ramp_steps
    _within_profile(k1, cur, pw)
    log = read_session_log(tmp_path / "s.jsonl")
    # What the log says was sent is what the device received (whole mA, rounded down).
    sent = np.array([r["current_ma"] for r in log.records])
    np.testing.assert_array_equal(np.sort(np.floor(sent + 1e-9), axis=1), np.sort(cur, axis=1))


@pytest.mark.slow
def test_k1_in_real_time_for_10_s(k1, tmp_path, cores):
    """The simulated plant and stimulator on the monotonic clock for 10 s: the session
    completes (no run of misses) and tracks like the offline-clock loop (RMSE below
    1.0 deg, measured 0.5). The jitter (send time minus deadline) is in the log; the
    benchmark reports its distribution."""
    runner = Runner(k1, RtiController(k1), SimulatedStimulator(k1.model.device),
                    SimulatedPlantSource(k1), MonotonicClock(), tmp_path / "s.jsonl",
                    RunnerSettings(duration_s=10.0))
    res = runner.run()
    assert res.stop_reason is StopReason.COMPLETED, res.message
    assert res.steps == 500
    log = read_session_log(tmp_path / "s.jsonl")
    assert log.trace.metrics["rmse_deg"]["knee_flexion"] < 1.0
    sent = np.array([r["sent_s"] for r in log.records])
    assert np.all(sent > 0)  # every command left after its deadline, none early
