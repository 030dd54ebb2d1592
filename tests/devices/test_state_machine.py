"""Stopped means stopped: the device state machine of StimulatorBase, in every backend.

Once a Stop has been attempted (by stop(), by the base class after a failed send, by
RehaStim2's stall guard; acknowledged or not), no update leaves until configure() again.
Checked at the device: the bytes the pty fake received, the records of the simulated
stimulator, and the hook calls of a minimal backend written here (which has no rule of
its own, so the rule is the base class's)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from emsmpc.controllers.base import Command
from emsmpc.devices import (
    DeviceError,
    DeviceState,
    SendResult,
    SimulatedStimulator,
    StimulatorBase,
    StimulatorConfig,
)

GROUPS = ("knee_extensors", "knee_flexors")
CONFIG = StimulatorConfig(groups=GROUPS, channels=(1, 3), frequency_hz=50.0)
INIT, INIT_LIST, START, STOP = 1, 30, 32, 34


def cmd(*u: float) -> Command:
    return Command(u=np.array(u, dtype=float))


class Minimal(StimulatorBase):
    """A backend with nothing but hooks that record their calls; ``fail_send`` makes the
    next ``_send`` raise, ``fail_stop`` makes every ``_stop`` raise."""

    name = "minimal"

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[str] = []
        self.fail_send = False
        self.fail_stop = False

    def _open(self) -> None:
        self.calls.append("open")

    def _configure(self, config: StimulatorConfig) -> None:
        self.calls.append("configure")

    def _send(self, current_ma: np.ndarray, pulse_width_us: np.ndarray, t: float) -> SendResult:
        self.calls.append("send")
        if self.fail_send:
            self.fail_send = False
            raise DeviceError("minimal: no acknowledgement (timeout)")
        return SendResult(t, tuple(current_ma), tuple(pulse_width_us))

    def _stop(self) -> None:
        self.calls.append("stop")
        if self.fail_stop:
            raise DeviceError("minimal: stop not acknowledged")

    def _close(self) -> None:
        self.calls.append("close")


# ------------------------------------------------------------------ the rule, per backend

def _sends(stim: StimulatorBase) -> int:
    """How many updates reached the device (its own record, not the base's counter)."""
    if isinstance(stim, Minimal):
        return stim.calls.count("send")
    return len(stim.records)


@pytest.fixture(params=["simulated", "minimal"])
def stim(request) -> StimulatorBase:
    s = SimulatedStimulator() if request.param == "simulated" else Minimal()
    s.open()
    s.configure(CONFIG)
    return s


def _fail_next_send(stim: StimulatorBase) -> None:
    if isinstance(stim, Minimal):
        stim.fail_send = True
    else:
        stim.inject("timeout")


@pytest.mark.parametrize("how", ["stop", "failed send", "guard"])
def test_nothing_is_sent_after_a_stop_until_configure(stim, how):
    stim.send(cmd(0.2, 0.2), t=0.0)
    stim.send(cmd(0.3, 0.3), t=0.02)
    assert stim.state is DeviceState.STIMULATING
    if how == "stop":
        stim.stop(t=0.03)
    elif how == "failed send":
        _fail_next_send(stim)
        with pytest.raises(DeviceError, match="timeout"):
            stim.send(cmd(0.3, 0.3), t=0.04)
    else:  # a backend's own guard thread stops through the base class
        guard = threading.Thread(target=stim._halt, args=("guard: test", 0.05))
        guard.start()
        guard.join()
    assert stim.state is DeviceState.STOPPED
    n = _sends(stim)
    for k in range(3):  # the ramp of a runner after a device error: every one refused
        with pytest.raises(DeviceError, match=r"stopped at t=0\.0[345]0 s .*configure again "
                                              r"to restart; nothing sent"):
            stim.send(cmd(0.25 - 0.1 * k, 0.0), t=0.06 + 0.02 * k)
    assert _sends(stim) == n  # nothing reached the device
    stim.stop()  # more Stops are fine (the device may have missed the first)
    assert stim.state is DeviceState.STOPPED
    # the deliberate restart
    stim.configure(CONFIG)
    assert stim.state is DeviceState.CONFIGURED and stim.stop_record is None
    stim.send(cmd(0.1, 0.1), t=1.0)
    assert _sends(stim) == n + 1 and stim.state is DeviceState.STIMULATING


def test_the_reason_and_time_of_the_stop_are_kept():
    stim = Minimal()
    stim.open()
    stim.configure(CONFIG)
    stim.send(cmd(0.2, 0.2), t=1.5)
    stim.fail_send = True
    with pytest.raises(DeviceError):
        stim.send(cmd(0.2, 0.2), t=1.52)
    rec = stim.stop_record
    assert rec is not None and rec.t == pytest.approx(1.52)
    assert rec.reason.startswith("send at t=1.520 s failed: minimal: no acknowledgement")
    assert rec.acknowledged is True and rec.error is None
    stim.stop("operator")  # a later stop keeps the first reason
    assert stim.stop_reason == rec.reason


def test_a_stop_that_raises_still_stops():
    stim = Minimal()
    stim.open()
    stim.configure(CONFIG)
    stim.send(cmd(0.2, 0.2), t=0.0)
    stim.fail_stop = True
    stim.stop()  # never raises
    assert stim.state is DeviceState.STOPPED
    assert stim.stop_record.acknowledged is False
    assert "stop not acknowledged" in stim.stop_record.error
    with pytest.raises(DeviceError, match="stopped"):
        stim.send(cmd(0.2, 0.2), t=0.02)
    assert stim.calls.count("send") == 1
    stim.fail_stop = False
    stim.stop()  # a later Stop that gets through is recorded as acknowledged
    assert stim.stop_record.acknowledged is True


def test_every_state_change_is_reported_in_order():
    stim = Minimal()
    seen: list[tuple[str, str]] = []
    stim.on_state = lambda old, new, why: seen.append((old.value, new.value))
    assert stim.state is DeviceState.CLOSED and not stim.is_open
    stim.stop()  # on a closed device: nothing
    stim.open()
    stim.configure(CONFIG)
    stim.send(cmd(0.1, 0.1), t=0.0)
    stim.send(cmd(0.1, 0.1), t=0.02)
    stim.stop()
    stim.configure(CONFIG)
    stim.send(cmd(0.1, 0.1), t=0.04)
    stim.close()
    assert seen == [("closed", "open"), ("open", "configured"),
                    ("configured", "stimulating"), ("stimulating", "stopped"),
                    ("stopped", "configured"), ("configured", "stimulating"),
                    ("stimulating", "stopped"), ("stopped", "closed")]
    assert stim.calls == ["open", "configure", "send", "send", "stop", "configure", "send",
                          "stop", "close"]


def test_configure_while_stimulating_is_refused_and_a_failed_configure_stays_stopped():
    stim = SimulatedStimulator()
    stim.open()
    stim.configure(CONFIG)
    stim.send(cmd(0.2, 0.2), t=0.0)
    with pytest.raises(DeviceError, match="configure while stimulating: stop first"):
        stim.configure(CONFIG)
    stim.inject("disconnect")
    with pytest.raises(DeviceError, match="gone"):
        stim.send(cmd(0.2, 0.2), t=0.02)
    with pytest.raises(DeviceError, match="disconnected"):
        stim.configure(CONFIG)
    assert stim.state is DeviceState.STOPPED
    with pytest.raises(DeviceError, match=r"stopped at t=0\.020 s"):
        stim.send(cmd(0.2, 0.2), t=0.04)
    assert len(stim.records) == 1


def test_a_send_never_interleaves_with_a_guard_stop():
    """A guard thread halting while the main thread sends as fast as it can: every send
    the device records happened before the Stop."""
    stim = SimulatedStimulator()
    stim.open()
    stim.configure(CONFIG)
    errors: list[str] = []

    def loop() -> None:
        for k in range(100000):
            try:
                stim.send(cmd(0.2, 0.2), t=k * 1e-3)
            except DeviceError as exc:
                errors.append(str(exc))
                return

    main = threading.Thread(target=loop)
    main.start()
    time.sleep(0.05)
    stim._halt("guard: test", None)
    main.join(5.0)
    assert errors and "stopped" in errors[0]
    stop_wall = stim.stop_times[0]
    assert stim.records and all(r.wall_s < stop_wall for r in stim.records)


# ------------------------------------------------------------------ the bytes on the pty

pytest.importorskip("pysciencemode")

from emsmpc.devices.rehastim2 import RehaStim2  # noqa: E402
from tests.devices.fake_rehastim2 import FakeRehaStim2  # noqa: E402


def _after_first_stop(fake: FakeRehaStim2) -> list[int]:
    """The commands the device received from the first Stop on."""
    cmds = fake.commands()
    return cmds[cmds.index(STOP):] if STOP in cmds else []


def _no_update_after_stop_until_init(fake: FakeRehaStim2) -> None:
    """After every Stop, no StartChannelListMode until an InitChannelListMode; and the
    raw bytes after the first Stop are exactly the frames decoded (nothing else left)."""
    stopped = False
    for c in fake.commands():
        if c == STOP:
            stopped = True
        elif c == INIT_LIST:
            stopped = False
        elif c == START:
            assert not stopped, f"an update after a Stop: {fake.commands()}"
    first = next(i for i, f in enumerate(fake.frames) if f.command == STOP)
    tail = b"".join(f.raw for f in fake.frames[first:])
    assert bytes(fake.received).endswith(tail)


def test_device_falls_silent_then_nothing_but_stops_reach_it():
    """The issue's failure: the device falls silent; the update that times out is
    followed by Stop; then the runner's ramp (three updates) and more Stops. Only Stops
    may reach the device after the first one, until InitChannelListMode again."""
    with FakeRehaStim2(silent_after=2) as fake:
        stim = RehaStim2(fake.path, ack_timeout_s=0.05, init_timeout_s=0.5,
                         stall_timeout_s=None)
        with stim:
            stim.configure(CONFIG)
            stim.send(cmd(0.3, 0.3), t=0.0)
            stim.send(cmd(0.3, 0.3), t=0.02)
            with pytest.raises(DeviceError, match="timeout"):
                stim.send(cmd(0.3, 0.3), t=0.04)
            assert stim.state is DeviceState.STOPPED
            assert stim.stop_record.acknowledged is False  # the Stop's ack never came
            for k, u in enumerate((0.25, 0.15, 0.05)):  # a ramp: refused, not sent
                with pytest.raises(DeviceError, match=r"stopped at t=0\.040 s .*nothing sent"):
                    stim.send(cmd(u, u), t=0.06 + 0.02 * k)
                stim.stop()
            time.sleep(0.05)
            assert _after_first_stop(fake) == [STOP] * 4
            _no_update_after_stop_until_init(fake)
            # the deliberate restart, once the device answers again
            fake.resume()
            stim.configure(CONFIG)
            stim.send(cmd(0.2, 0.2), t=1.0)
            assert fake.wait_count(START, 4)
            assert stim.state is DeviceState.STIMULATING
        _no_update_after_stop_until_init(fake)
        assert fake.commands()[-4:] == [INIT_LIST, START, STOP, STOP]  # stop, then close


def test_a_stop_whose_answer_is_lost_still_stops_everything():
    """The device carries out Stop and only its ack is lost: the next update must not
    leave (it would start the stimulation again)."""
    with FakeRehaStim2(drop_stop_acks=True) as fake:
        stim = RehaStim2(fake.path, ack_timeout_s=0.05, init_timeout_s=0.5,
                         stall_timeout_s=None)
        with stim:
            stim.configure(CONFIG)
            stim.send(cmd(0.3, 0.3), t=0.0)
            assert fake.stimulating
            stim.stop(t=0.01)  # the ack times out; stop never raises
            assert stim.state is DeviceState.STOPPED and stim.stop_record.acknowledged is False
            assert not fake.stimulating  # the device did stop
            with pytest.raises(DeviceError, match=r"stopped at t=0\.010 s \(stop\(\) called\)"):
                stim.send(cmd(0.3, 0.3), t=0.02)
            time.sleep(0.03)
            assert not fake.stimulating and fake.count(START) == 1
        _no_update_after_stop_until_init(fake)


def test_the_stall_guard_stops_through_the_state_machine():
    with FakeRehaStim2() as fake:
        stim = RehaStim2(fake.path, ack_timeout_s=0.05, init_timeout_s=0.5,
                         stall_timeout_s=0.1)
        with stim:
            stim.configure(CONFIG)
            stim.send(cmd(0.3, 0.3), t=2.0)
            assert fake.wait_count(STOP, 1, timeout_s=1.0)
            time.sleep(0.02)
            assert stim.state is DeviceState.STOPPED
            assert stim.stop_reason.startswith("stall guard: no update for")
            assert stim.stop_record.acknowledged is True
            assert stim.stop_record.t > 2.1  # the last send's t plus the idle time
            with pytest.raises(DeviceError, match="stall guard"):
                stim.send(cmd(0.3, 0.3), t=2.5)
            assert fake.count(START) == 1
            stim.configure(CONFIG)
            stim.send(cmd(0.3, 0.3), t=2.6)
            assert fake.wait_count(START, 2)
        _no_update_after_stop_until_init(fake)


def test_the_devices_own_watchdog_reset_refuses_the_next_update():
    """The fake emulates the RehaStim2's watchdog (shortened to 0.3 s): the loop falls
    silent without a stall guard, the device stops on its own and sends Init again; the
    next update is refused before a byte leaves, naming the device's watchdog."""
    with FakeRehaStim2(watchdog_s=0.3) as fake:
        stim = RehaStim2(fake.path, ack_timeout_s=0.05, init_timeout_s=0.5,
                         stall_timeout_s=None)
        with stim:
            stim.configure(CONFIG)
            stim.send(cmd(0.3, 0.3), t=0.0)
            assert fake.stimulating
            deadline = time.perf_counter() + 2.0
            while not fake.watchdog_expiries and time.perf_counter() < deadline:
                time.sleep(0.01)
            assert fake.watchdog_expiries and not fake.stimulating
            time.sleep(0.05)  # its Init arrives
            with pytest.raises(DeviceError, match=r"restarted .*watchdog.*nothing sent"):
                stim.send(cmd(0.3, 0.3), t=0.5)
            assert fake.count(START) == 1 and stim.state is DeviceState.STOPPED
