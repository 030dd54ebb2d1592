"""The shared base (limits re-checked per send, the context that always stops), the
channel map from a subject's electrodes, and the SimulatedStimulator."""

from __future__ import annotations

import time

import numpy as np
import pytest

from emsmpc.controllers.base import Command
from emsmpc.controllers.safety import SafetyLimits
from emsmpc.devices import (
    DeviceConfigError,
    DeviceError,
    SimulatedStimulator,
    Stimulator,
    StimulatorConfig,
    config_from_subject,
)
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import DeviceProfile
from emsmpc.models.subject import Subject

GROUPS = ("knee_extensors", "knee_flexors")
CONFIG = StimulatorConfig(groups=GROUPS, channels=(1, 3), frequency_hz=50.0)


def cmd(u, **units) -> Command:
    arrays = {k: np.asarray(v, float) for k, v in units.items()}
    return Command(u=np.asarray(u, dtype=float), **arrays)


def opened(**kw) -> SimulatedStimulator:
    stim = SimulatedStimulator(**kw)
    stim.open()
    stim.configure(CONFIG)
    return stim


def test_it_is_a_stimulator():
    assert isinstance(SimulatedStimulator(), Stimulator)


def test_send_records_device_units_of_the_profile():
    stim = opened()
    res = stim.send(cmd([0.5, 0.25]), t=1.25)
    # default RehaStim2 profile, current mode: u = 1 is 130 mA at 300 us
    assert res.current_ma == (65.0, 32.5)
    assert res.pulse_width_us == (300.0, 300.0)
    assert stim.records[-1].t == 1.25
    assert stim.records[-1].current_ma == (65.0, 32.5)


def test_pulse_width_mode_maps_u_to_pulse_width():
    profile = DeviceProfile(mode="pulse_width", current_ma=40.0, pulse_width_us=400.0)
    stim = SimulatedStimulator(profile=profile)
    stim.open()
    stim.configure(StimulatorConfig(GROUPS, (1, 2), 30.0, mode="pulse_width"))
    res = stim.send(cmd([1.0, 0.5]), t=0.0)
    assert res.current_ma == (40.0, 40.0) and res.pulse_width_us == (400.0, 200.0)


@pytest.mark.parametrize(
    "u, needle",
    [
        ([1.2, 0.0], "channel 1 (knee_extensors) u=1.2 is outside [0, 1]"),
        ([0.0, -0.1], "channel 3 (knee_flexors) u=-0.1"),
        ([float("nan"), 0.0], "u=nan"),
        ([0.1, 0.1, 0.1], "shape (2,)"),
        ([0.1], "shape (2,)"),
    ],
)
def test_bad_intensity_is_refused_and_nothing_is_sent(u, needle):
    stim = opened()
    with pytest.raises(DeviceError, match="refused") as err:
        stim.send(cmd(u), t=0.0)
    assert needle in str(err.value)
    assert stim.records == []


def test_device_units_above_the_profile_are_refused():
    stim = opened()
    with pytest.raises(DeviceError) as err:
        stim.send(cmd([0.5, 0.5], current_ma=[65.0, 131.0]), t=0.0)
    msg = str(err.value)
    assert "channel 3 (knee_flexors)" in msg and "131.0" in msg and "130.0" in msg
    with pytest.raises(DeviceError, match=r"pulse_width_us=600\.0 us"):
        stim.send(cmd([0.5, 0.5], pulse_width_us=[600.0, 300.0]), t=0.0)
    with pytest.raises(DeviceError, match=r"charge_uc=70\.0 uC"):
        stim.send(cmd([0.5, 0.5], charge_uc=[70.0, 1.0]), t=0.0)
    assert stim.records == []


def test_stricter_charge_limit_refuses_what_u_would_deliver():
    # 20 uC: u = 0.6 is 78 mA x 300 us = 23.4 uC > 20
    stim = opened(limits=SafetyLimits(max_charge_uc=20.0))
    with pytest.raises(DeviceError, match=r"charge_uc of u=23\.4.* uC is outside \[0, 20\.0\]"):
        stim.send(cmd([0.6, 0.0]), t=0.0)
    stim.send(cmd([0.5, 0.0]), t=0.0)  # 19.5 uC passes
    assert len(stim.records) == 1


def test_limits_above_the_device_are_a_config_error():
    with pytest.raises(ConfigError, match="max_current_ma"):
        SimulatedStimulator(limits=SafetyLimits(max_current_ma=150.0))


def test_send_before_configure_or_open_is_refused():
    stim = SimulatedStimulator()
    with pytest.raises(DeviceError, match="not open"):
        stim.send(cmd([0.1, 0.1]), t=0.0)
    stim.open()
    with pytest.raises(DeviceError, match="before configure"):
        stim.send(cmd([0.1, 0.1]), t=0.0)


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt, SystemExit])
def test_context_stops_and_closes_on_any_exit(exc):
    stim = SimulatedStimulator()
    with pytest.raises(exc):
        with stim:
            stim.configure(CONFIG)
            stim.send(cmd([0.3, 0.3]), t=0.0)
            assert stim.stimulating
            raise exc()
    assert not stim.stimulating
    assert [e for e, _ in stim.events][-2:] == ["stop", "close"]
    assert not stim.is_open


def test_context_stops_on_normal_exit_and_stop_is_idempotent():
    with SimulatedStimulator() as stim:
        stim.configure(CONFIG)
        stim.send(cmd([0.3, 0.3]), t=0.0)
    assert len(stim.stop_times) >= 1
    stim.stop()
    stim.close()  # on a closed device: nothing, no error


@pytest.mark.parametrize("kind, needle", [("nack", "NACK"), ("timeout", "timeout"),
                                          ("disconnect", "gone")])
def test_injected_failure_after_n_sends_raises_and_stops(kind, needle):
    stim = opened()
    stim.inject(kind, after=3)
    for k in range(3):
        stim.send(cmd([0.2, 0.2]), t=0.02 * k)
    n_stops = len(stim.stop_times)
    with pytest.raises(DeviceError, match=needle):
        stim.send(cmd([0.2, 0.2]), t=0.06)
    assert len(stim.records) == 3
    assert len(stim.stop_times) == n_stops + 1  # the base stopped after the failure
    # stopped means stopped: nothing is sent until a deliberate restart
    with pytest.raises(DeviceError, match=r"stopped at t=0\.060 s"):
        stim.send(cmd([0.2, 0.2]), t=0.08)
    assert len(stim.records) == 3
    if kind == "disconnect":
        with pytest.raises(DeviceError, match="disconnected"):
            stim.configure(CONFIG)
    else:  # a NACK or a timeout is one-off: configure again restarts
        stim.configure(CONFIG)
        stim.send(cmd([0.2, 0.2]), t=0.08)
        assert len(stim.records) == 4


def test_inject_rejects_unknown_failure():
    with pytest.raises(DeviceError, match="one of"):
        SimulatedStimulator().inject("fire")


def test_latency_virtual_is_reported_not_slept():
    stim = opened(latency_s=0.5, sleep=False)
    t0 = time.perf_counter()
    res = stim.send(cmd([0.1, 0.1]), t=0.0)
    assert res.latency_s == 0.5
    assert time.perf_counter() - t0 < 0.4


def test_latency_sleeps_when_asked():
    stim = opened(latency_s=0.03, sleep=True)
    t0 = time.perf_counter()
    stim.send(cmd([0.1, 0.1]), t=0.0)
    assert time.perf_counter() - t0 >= 0.03


# ------------------------------------------------------------------ the channel map


def test_config_from_subject_maps_groups_to_channels():
    subject = Subject(electrodes=("knee_flexors", "knee_extensors"))
    cfg = config_from_subject(subject, GROUPS, {"knee_extensors": 2, "knee_flexors": 5})
    assert cfg.groups == GROUPS and cfg.channels == (2, 5)
    assert cfg.frequency_hz == DeviceProfile().frequency_hz and cfg.mode == "current"
    assert config_from_subject(Subject(), GROUPS).channels == (1, 2)


@pytest.mark.parametrize(
    "electrodes, channels, needle",
    [
        (("knee_extensors",), None, "['knee_flexors'] have no electrode"),
        (("knee_extensors", "knee_flexors", "ankle_plantarflexors"), None,
         "['ankle_plantarflexors'] are not controlled"),
        (None, {"knee_extensors": 1}, "missing ['knee_flexors']"),
        (None, {"knee_extensors": 1, "knee_flexors": 2, "hip_flexors": 3}, "not controlled"),
        (None, (1, 2, 3), "3 channels [1, 2, 3] for 2 groups"),
        (None, (1, 1), "repeats"),
        (None, (1, 9), "channel of 'knee_flexors' must be an integer in [1, 8], got 9"),
        (None, (0, 2), "got 0"),
    ],
)
def test_config_from_subject_errors(electrodes, channels, needle):
    with pytest.raises(DeviceConfigError) as err:
        config_from_subject(Subject(electrodes=electrodes), GROUPS, channels)
    assert needle in str(err.value)
    assert isinstance(err.value, ConfigError)


def test_configure_validates_frequency_and_mode():
    stim = SimulatedStimulator()
    stim.open()
    with pytest.raises(DeviceConfigError, match="frequency_hz"):
        stim.configure(StimulatorConfig(GROUPS, (1, 2), 60.0))
    with pytest.raises(DeviceConfigError, match="mode"):
        stim.configure(StimulatorConfig(GROUPS, (1, 2), 50.0, mode="pulse_width"))
    assert stim.configs == []


def test_a_bounded_history_keeps_the_last_sends_and_counts_all():
    stim = opened(history=3)
    for k in range(10):
        stim.send(cmd([0.1 * (k % 5), 0.0]), t=0.02 * k)
    assert stim.sends == 10 and len(stim.records) == 3
    assert [r.t for r in stim.records] == pytest.approx([0.14, 0.16, 0.18])
    assert len(stim.events) == 3
    with pytest.raises(DeviceError, match="history must be an integer >= 1"):
        SimulatedStimulator(history=0)
