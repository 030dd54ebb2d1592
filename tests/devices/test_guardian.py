"""The guardian process and its client GuardedStimulator.

Unit tests of the client against a guardian that owns a SimulatedStimulator (errors when
the guardian is gone or silent, limits refused in both processes, the state machine
across the pipe, a missed heartbeat), the spec, and the issue's test: a runner-like child
process sending at 50 Hz through a guardian that owns a RehaStim2 on the pty fake is
killed with SIGKILL; the fake must receive StopChannelListMode within 150 ms of the kill.
A hung runner (SIGSTOP) is stopped within the heartbeat timeout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from emsmpc.controllers.base import Command
from emsmpc.controllers.safety import SafetyLimits
from emsmpc.devices import (
    DeviceConfigError,
    DeviceError,
    DeviceState,
    GuardedBackend,
    GuardedStimulator,
    GuardianSpec,
    Stimulator,
    StimulatorConfig,
)
from emsmpc.models.muscle import DeviceProfile

ROOT = Path(__file__).resolve().parents[2]
GROUPS = ("knee_extensors", "knee_flexors")
CONFIG = StimulatorConfig(groups=GROUPS, channels=(1, 3), frequency_hz=50.0)
START, STOP, INIT_LIST = 32, 34, 30


def cmd(*u: float) -> Command:
    return Command(u=np.array(u, dtype=float))


def events(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]


def wait_for(predicate, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def guarded(tmp_path):
    """A configured GuardedStimulator over a simulated stimulator; closed afterwards."""
    # a long heartbeat timeout: a loaded machine must not stop these tests' device
    stim = GuardedStimulator(GuardianSpec(backend="simulated", heartbeat_timeout_s=30.0),
                             log_path=tmp_path / "g.jsonl", reply_timeout_s=2.0)
    stim.open()
    stim.configure(CONFIG)
    yield stim
    stim.close()
    proc = stim.process
    assert proc is None


# ------------------------------------------------------------------ the spec


def test_spec_round_trips_through_json():
    spec = GuardianSpec(backend="rehastim2", port="/dev/ttyUSB0",
                        profile=DeviceProfile(frequency_hz=50.0),
                        limits=SafetyLimits(max_current_ma=80.0, u_max=(0.5, 0.6)),
                        stall_timeout_s=None, heartbeat_timeout_s=0.08)
    again = GuardianSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again == spec and again.backend is GuardedBackend.REHASTIM2


@pytest.mark.parametrize("data, needle", [
    ({"backend": "rehastim3"}, "backend must be one of ['rehastim2', 'simulated'], got "
                               "'rehastim3'"),
    ({"backend": "rehastim2"}, "port must name the serial device"),
    ({"heartbeat_timeout_s": 0.0}, "heartbeat_timeout_s must be a finite number > 0, got 0.0"),
    ({"stall_timeout_s": -1}, "stall_timeout_s must be a finite number > 0, or None"),
    ({"latency_s": float("nan")}, "latency_s must be a finite number >= 0"),
    ({"baud": 9600}, "unknown fields ['baud']"),
    ({"profile": {"max_current_ma": -1}}, "max_current_ma must be a finite number > 0"),
    ({"profile": {"colour": "red"}}, "profile"),
])
def test_a_bad_spec_names_the_field(data, needle):
    with pytest.raises(DeviceConfigError) as err:
        GuardianSpec.from_dict(data)
    assert needle in str(err.value)


# ------------------------------------------------------------------ the client


def test_sends_go_through_the_guardian(guarded, tmp_path):
    assert isinstance(guarded, Stimulator)
    res = guarded.send(cmd(0.5, 0.25), t=0.0)
    # the default RehaStim2 profile, current mode: u = 1 is 130 mA at 300 us
    assert res.current_ma == (65.0, 32.5) and res.pulse_width_us == (300.0, 300.0)
    assert res.latency_s > 0 and res.acknowledged
    assert guarded.state is DeviceState.STIMULATING
    assert guarded.guardian_state is DeviceState.STIMULATING and guarded.guardian_sends == 1
    assert guarded.heartbeat() is DeviceState.STIMULATING
    guarded.stop("operator")
    assert guarded.guardian_state is DeviceState.STOPPED
    assert guarded.guardian_stop["reason"] == "runner: operator"
    log = events(tmp_path / "g.jsonl")
    states = [(e["from_state"], e["to_state"]) for e in log if e["event"] == "state"]
    assert states == [("closed", "open"), ("open", "configured"),
                      ("configured", "stimulating"), ("stimulating", "stopped")]
    assert log[0]["event"] == "start" and log[0]["runner_pid"] == os.getpid()
    assert log[0]["spec"]["backend"] == "simulated"


def test_stopped_means_stopped_on_both_sides(guarded):
    guarded.send(cmd(0.2, 0.2), t=0.0)
    guarded.stop(t=0.01)
    with pytest.raises(DeviceError, match=r"stopped at t=0\.010 s .*nothing sent"):
        guarded.send(cmd(0.2, 0.2), t=0.02)
    assert guarded.heartbeat() is DeviceState.STOPPED and guarded.guardian_sends == 1
    # a send that bypasses the client's state machine is refused by the guardian's
    with pytest.raises(DeviceError, match=r"stopped at t=0\.010 s .*nothing sent"):
        guarded._call({"op": "send", "t": 0.04, "u": [0.2, 0.2]}, 1.0)
    assert guarded.guardian_sends == 1
    guarded.configure(CONFIG)  # the deliberate restart, through the guardian too
    assert guarded.guardian_state is DeviceState.CONFIGURED
    guarded.send(cmd(0.2, 0.2), t=0.06)
    assert guarded.guardian_sends == 2


def test_an_interrupted_wait_does_not_shift_the_answers(guarded, monkeypatch):
    """A Ctrl-C while the runner waits for an answer leaves that answer in the pipe; the
    next request must get its own answer, not the stale one."""
    from emsmpc.devices.guardian import LineReader

    guarded.send(cmd(0.2, 0.2), t=0.0)
    real = LineReader.next

    def interrupted(self, timeout_s):
        monkeypatch.setattr(LineReader, "next", real)
        raise KeyboardInterrupt

    monkeypatch.setattr(LineReader, "next", interrupted)
    with pytest.raises(KeyboardInterrupt):
        guarded.send(cmd(0.5, 0.5), t=0.02)  # delivered; its answer is left unread
    res = guarded.send(cmd(0.1, 0.1), t=0.04)
    assert res.current_ma == (13.0, 13.0) and res.t == 0.04  # not the 65 mA answer
    assert guarded.guardian_sends == 3


def test_a_stop_by_the_guardian_stops_the_client(guarded):
    guarded.send(cmd(0.2, 0.2), t=0.0)
    guarded._call({"op": "stop", "reason": "test"}, 1.0)  # the client does not know
    assert guarded.state is DeviceState.STIMULATING
    with pytest.raises(DeviceError, match="stopped"):
        guarded.send(cmd(0.2, 0.2), t=0.02)
    assert guarded.state is DeviceState.STOPPED and guarded.guardian_sends == 1


#: Commands refused by the limits (a stricter charge limit of 20 uC), and why.
REFUSED = [
    ([1.5, 0.0], "channel 1 (knee_extensors) u=1.5 is outside [0, 1]"),
    ([float("nan"), 0.0], "u=nan"),
    ([0.1], "shape (2,)"),
    ([0.6, 0.0], "charge_uc of u=23.4"),  # 78 mA x 300 us
]


def test_limits_are_refused_in_both_processes(tmp_path):
    spec = GuardianSpec(backend="simulated", limits=SafetyLimits(max_charge_uc=20.0),
                        heartbeat_timeout_s=30.0)
    with GuardedStimulator(spec, log_path=tmp_path / "g.jsonl") as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.1, 0.1), t=0.0)
        for k, (u, needle) in enumerate(REFUSED):
            with pytest.raises(DeviceError, match="refused") as here:  # the runner's check
                stim.send(cmd(*u), t=0.02 * k)
            assert needle in str(here.value)
            assert stim.state is DeviceState.STIMULATING  # a refusal is not a failure
            with pytest.raises(DeviceError, match="refused") as there:  # the guardian's own
                stim._call({"op": "send", "t": 0.02 * k, "u": u}, 1.0)
            assert needle in str(there.value)
            assert stim.guardian_sends == 1 and stim.guardian_state is DeviceState.STIMULATING
        stim.send(cmd(0.5, 0.0), t=1.0)  # 19.5 uC passes
        assert stim.guardian_sends == 2
    refused = [e["message"] for e in events(tmp_path / "g.jsonl") if e["event"] == "error"]
    assert len(refused) == len(REFUSED)
    for message, (_, needle) in zip(refused, REFUSED, strict=True):
        assert needle in message


def test_a_guardian_that_dies_is_a_device_error(guarded):
    guarded.send(cmd(0.2, 0.2), t=0.0)
    guarded.process.kill()
    guarded.process.wait()
    with pytest.raises(DeviceError, match=r"the guardian (exited \(code -9\)|is gone)"):
        guarded.send(cmd(0.2, 0.2), t=0.02)
    assert guarded.state is DeviceState.STOPPED
    assert guarded.stop_record.acknowledged is False  # the Stop could not reach it
    with pytest.raises(DeviceError, match="stopped"):
        guarded.send(cmd(0.2, 0.2), t=0.04)
    with pytest.raises(DeviceError, match="the guardian is gone"):
        guarded.heartbeat()


def test_a_guardian_that_does_not_answer_is_given_up(tmp_path):
    """SIGSTOP the guardian: the send times out (DeviceError), the client hangs up; the
    guardian, once it runs again, sees the end of file, stops the device and exits."""
    log = tmp_path / "g.jsonl"
    stim = GuardedStimulator(GuardianSpec(backend="simulated", heartbeat_timeout_s=30.0),
                             log_path=log, reply_timeout_s=0.2, exit_timeout_s=5.0)
    stim.open()
    stim.configure(CONFIG)
    stim.send(cmd(0.2, 0.2), t=0.0)
    proc = stim.process
    os.kill(proc.pid, signal.SIGSTOP)
    try:
        t0 = time.perf_counter()
        with pytest.raises(DeviceError, match="did not answer within 200 ms"):
            stim.send(cmd(0.2, 0.2), t=0.02)
        assert time.perf_counter() - t0 < 2.0
        assert stim.state is DeviceState.STOPPED
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    stim.close()
    assert proc.returncode == 0
    ev = [e["event"] for e in events(log)]
    assert "runner_gone" in ev and ev[-1] == "exit"
    # the send it found waiting when it ran again had expired: refused, not delivered
    expired = [e for e in events(log) if e["event"] == "error"]
    assert expired and "expired" in expired[0]["message"] and expired[0]["op"] == "send"
    stops = [e for e in events(log) if e["event"] == "stop"]
    assert stops and stops[-1]["acknowledged"] is True


def test_a_missed_heartbeat_stops_the_device(tmp_path):
    log = tmp_path / "g.jsonl"
    spec = GuardianSpec(backend="simulated", heartbeat_timeout_s=0.05)
    with GuardedStimulator(spec, log_path=log) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        assert wait_for(lambda: any(e["event"] == "heartbeat_missed" for e in events(log)))
        assert stim.heartbeat() is DeviceState.STOPPED
        assert stim.state is DeviceState.STOPPED  # the client followed
        assert "heartbeat missed" in stim.stop_reason
        with pytest.raises(DeviceError, match="heartbeat missed"):
            stim.send(cmd(0.2, 0.2), t=0.5)
    missed = next(e for e in events(log) if e["event"] == "heartbeat_missed")
    assert missed["silence_s"] >= 0.05
    stop = next(e for e in events(log) if e["event"] == "stop")
    assert stop["reason"].startswith("guardian: heartbeat missed") and stop["acknowledged"]


def test_heartbeats_keep_a_stimulating_guardian_going(tmp_path):
    spec = GuardianSpec(backend="simulated", heartbeat_timeout_s=0.2)
    with GuardedStimulator(spec, log_path=tmp_path / "g.jsonl") as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        for _ in range(20):  # 0.4 s of heartbeats 20 ms apart
            time.sleep(0.02)
            assert stim.heartbeat() is DeviceState.STIMULATING
        stim.send(cmd(0.2, 0.2), t=0.42)
        assert stim.guardian_sends == 2


def test_a_bad_spec_is_refused_before_a_guardian_starts():
    with pytest.raises(DeviceConfigError, match="port must name"):
        GuardedStimulator({"backend": "rehastim2"})
    # the backend's own checks run at construction too
    with pytest.raises(DeviceConfigError, match="within 130 mA"):
        GuardedStimulator(GuardianSpec(backend="rehastim2", port="/dev/ttyUSB0",
                                       profile=DeviceProfile(max_current_ma=150.0)))
    with pytest.raises(DeviceConfigError, match="reply_timeout_s must be a finite number"):
        GuardedStimulator(GuardianSpec(), reply_timeout_s=0)


def test_a_guardian_that_cannot_open_the_port_is_an_open_error(tmp_path):
    pytest.importorskip("pysciencemode")
    stim = GuardedStimulator(GuardianSpec(backend="rehastim2",
                                          port="/dev/does-not-exist-emsmpc"),
                             log_path=tmp_path / "g.jsonl")
    with pytest.raises(DeviceError, match="cannot open"):
        stim.open()
    assert stim.state is DeviceState.CLOSED and stim.process is None


# ------------------------------------------------------------------ a runner that dies

RUNNER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from emsmpc.controllers.base import Command
    from emsmpc.devices import (DeviceError, GuardedStimulator, GuardianSpec,
                                StimulatorConfig)

    port, log, heartbeat = sys.argv[1], sys.argv[2], float(sys.argv[3])
    ballast = bytearray(int(sys.argv[4]) << 20)  # MB the kernel frees before closing files
    spec = GuardianSpec(backend="rehastim2", port=port, init_timeout_s=1.0,
                        stall_timeout_s=None, heartbeat_timeout_s=heartbeat)
    stim = GuardedStimulator(spec, log_path=log)
    stim.open()
    stim.configure(StimulatorConfig(("knee_extensors", "knee_flexors"), (1, 3), 50.0))
    t0 = time.perf_counter()
    k = 0
    while True:  # 50 Hz on absolute deadlines, 30 % intensity
        deadline = t0 + 0.02 * k
        time.sleep(max(0.0, deadline - time.perf_counter()))
        try:
            stim.send(Command(u=np.array([0.3, 0.3])), 0.02 * k)
        except DeviceError as exc:
            print("device error:", exc, flush=True)
            stim.close()
            sys.exit(3)
        k += 1
""")


def _start_runner(tmp_path: Path, port: str, heartbeat_s: float,
                  ballast_mb: int = 0) -> subprocess.Popen:
    script = tmp_path / "runner.py"
    script.write_text(RUNNER)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, str(script), port, str(tmp_path / "g.jsonl"),
                             str(heartbeat_s), str(ballast_mb)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _stop_after(fake, t: float):
    return next((f for f in list(fake.frames) if f.command == STOP and f.t > t), None)


@pytest.mark.slow
@pytest.mark.parametrize("ballast_mb", [0, 1024])
def test_sigkill_of_the_runner_stops_the_device_within_150_ms(tmp_path, cores, ballast_mb):
    """The runner as it is, and holding 1 GB: the kernel frees a killed process's memory
    before it closes its files, so the guardian's end of file came 120-155 ms after the
    kill then; the heartbeat (100 ms after the last send) stops the device first."""
    pytest.importorskip("pysciencemode")
    from tests.devices.fake_rehastim2 import FakeRehaStim2

    with FakeRehaStim2() as fake:
        runner = _start_runner(tmp_path, fake.path, 0.1, ballast_mb)
        try:
            assert fake.wait_count(START, 25, timeout_s=120.0), runner.communicate()[0]
            assert fake.count(STOP) == 0
            t_kill = time.perf_counter()
            os.kill(runner.pid, signal.SIGKILL)
            assert wait_for(lambda: _stop_after(fake, t_kill) is not None, 2.0)
            stop = _stop_after(fake, t_kill)
            delay = stop.t - t_kill
            time.sleep(0.1)
            starts_after = [f for f in fake.frames if f.command == START and f.t > stop.t]
        finally:
            runner.kill()
            runner.wait()
        log = tmp_path / "g.jsonl"
        assert wait_for(lambda: events(log)[-1]["event"] == "exit", 5.0)
    print(f"SIGKILL ({ballast_mb} MB) -> StopChannelListMode at the device: "
          f"{delay * 1e3:.1f} ms")
    assert delay < 0.150, f"Stop {delay * 1e3:.0f} ms after the kill"
    assert not starts_after
    ev = events(log)
    gone = next(e for e in ev if e["event"] == "runner_gone")
    assert gone["how"] == "end of file"
    stop = next(e for e in ev if e["event"] == "stop")
    assert (stop["reason"] == "guardian: the runner is gone"
            or stop["reason"].startswith("guardian: heartbeat missed"))
    assert stop["acknowledged"] is True
    assert ev[-1]["event"] == "exit" and ev[-1]["code"] == 0


@pytest.mark.slow
def test_a_hung_runner_is_stopped_within_the_heartbeat_timeout(tmp_path, cores):
    pytest.importorskip("pysciencemode")
    from tests.devices.fake_rehastim2 import FakeRehaStim2

    heartbeat = 0.1
    with FakeRehaStim2() as fake:
        runner = _start_runner(tmp_path, fake.path, heartbeat)
        try:
            assert fake.wait_count(START, 25, timeout_s=120.0), runner.communicate()[0]
            os.kill(runner.pid, signal.SIGSTOP)
            t_stop = time.perf_counter()
            assert wait_for(lambda: _stop_after(fake, t_stop) is not None, 2.0)
            stop = _stop_after(fake, t_stop)
            last_update = max(f.t for f in fake.frames if f.command == START and f.t < stop.t)
            os.kill(runner.pid, signal.SIGCONT)  # it comes back: its next send is refused
            out, _ = runner.communicate(timeout=30)
        finally:
            if runner.poll() is None:
                os.kill(runner.pid, signal.SIGCONT)
                runner.kill()
                runner.wait()
        assert wait_for(lambda: events(tmp_path / "g.jsonl")[-1]["event"] == "exit", 5.0)
        after = [f.command for f in fake.frames if f.t > stop.t]
    silence = stop.t - last_update
    print(f"hung runner: Stop {silence * 1e3:.1f} ms after the last update")
    # counted from the request, which the update follows by a fraction of a ms
    assert heartbeat - 0.01 <= silence < heartbeat + 0.1
    assert runner.returncode == 3 and b"heartbeat missed" in out
    assert START not in after  # stopped means stopped, across the pipe
    ev = events(tmp_path / "g.jsonl")
    missed = next(e for e in ev if e["event"] == "heartbeat_missed")
    assert heartbeat <= missed["silence_s"] < heartbeat + 0.1


@pytest.mark.slow
def test_a_runner_session_through_the_guardian(k1, tmp_path):
    """emsmpc.runtime.Runner with the guardian in front of the RehaStim2 fake (K1 on the
    simulated plant, the virtual clock): the session ends as it would without the
    guardian, every update the runner logged reached the device, the device got Stop
    and the guardian closed."""
    pytest.importorskip("pysciencemode")
    from emsmpc.controllers.rti import RtiController
    from emsmpc.io.session_log import read_session_log
    from emsmpc.runtime import Runner, RunnerSettings, SimulatedPlantSource, VirtualClock
    from tests.devices.fake_rehastim2 import FakeRehaStim2

    glog = tmp_path / "guardian.jsonl"
    controller = RtiController(k1)
    with FakeRehaStim2() as fake:
        spec = GuardianSpec(backend="rehastim2", port=fake.path, profile=k1.model.device,
                            heartbeat_timeout_s=1.0)
        stim = GuardedStimulator(spec, log_path=glog)
        res = Runner(k1, controller, stim, SimulatedPlantSource(k1), VirtualClock(),
                     tmp_path / "s.jsonl", RunnerSettings(duration_s=1.0)).run()
        assert fake.wait_count(STOP, 1)
        updates = fake.count(START)
        last = fake.commands()[-1]
    assert res.steps == 50, res.message
    session = read_session_log(tmp_path / "s.jsonl")
    assert updates == len([r for r in session.records if r.get("current_ma") is not None])
    assert last == STOP and stim.state is DeviceState.CLOSED and stim.process is None
    ev = events(glog)
    assert ev[-1]["event"] == "exit" and ev[-1]["why"] == "closed" and ev[-1]["code"] == 0
    assert not [e for e in ev if e["event"] in ("heartbeat_missed", "runner_gone")]
