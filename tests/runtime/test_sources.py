"""Sources and clocks: the UDP format and a loopback round trip, replay's zero-order
hold, the simulated plant stepped by what was sent, the clocks' deadlines."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.runtime import (
    MonotonicClock,
    ReplaySource,
    SimulatedPlantSource,
    UdpSource,
    VirtualClock,
    pack_udp,
    unpack_udp,
)


def test_udp_format_packs_and_unpacks_exactly():
    q, qd = np.array([0.1, -2.5, 3.0]), np.array([1e-3, 0.0, -7.25])
    data = pack_udp(42, 12.5, q, qd)
    assert len(data) == 18 + 16 * 3 and data[:4] == b"EMSQ"
    seq, t, q2, qd2 = unpack_udp(data)
    assert (seq, t) == (42, 12.5)
    assert np.array_equal(q2, q) and np.array_equal(qd2, qd)
    with pytest.raises(ConfigError, match="magic"):
        unpack_udp(b"XXXX" + data[4:])
    with pytest.raises(ConfigError, match="bytes"):
        unpack_udp(data[:-1])


def test_udp_round_trip_on_loopback():
    src = UdpSource(0, nq=2)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert src.read(0.0) is None and not src.fresh and math.isinf(src.age(0.0))
        for seq in (1, 3, 2):  # 2 arrives after 3: older, dropped
            tx.sendto(pack_udp(seq, 100.0 + seq, [0.1 * seq, 0.2], [seq, 0.0]),
                      ("127.0.0.1", src.port))
        tx.sendto(b"garbage", ("127.0.0.1", src.port))
        tx.sendto(pack_udp(9, 0.0, [1.0], [0.0]), ("127.0.0.1", src.port))  # wrong nq
        m = _read_until(src, 0.5)
        assert src.fresh and src.seq == 3 and src.sender_t == 103.0
        np.testing.assert_array_equal(m.q, [0.30000000000000004, 0.2])
        np.testing.assert_array_equal(m.qd, [3.0, 0.0])
        assert m.t == 0.5  # stamped with its arrival on the session clock
        assert src.rejected == 2
        again = src.read(0.7)  # nothing new: the same reading, not fresh, aging
        assert again is m and not src.fresh and src.age(0.7) == pytest.approx(0.2)
        # A restarted sender (sequence from 0) is taken after a second without news.
        tx.sendto(pack_udp(0, 0.0, [0.5, 0.5], [0.0, 0.0]), ("127.0.0.1", src.port))
        time.sleep(0.05)
        m = src.read(2.0)
        assert src.fresh and src.seq == 0 and m.q[0] == 0.5
    finally:
        tx.close()
        src.close()


def _read_until(src: UdpSource, t: float):
    """Read at session time t until the two malformed datagrams (sent last) have been
    seen: loopback delivery is quick but not instantaneous. The reading of the read
    that was fresh."""
    import time

    fresh = None
    for _ in range(400):
        m = src.read(t)
        if src.fresh:
            fresh = m
        if src.rejected == 2:
            src.fresh = fresh is not None
            return fresh
        time.sleep(0.005)
    raise AssertionError("the datagrams did not arrive on 127.0.0.1")


def test_udp_refuses_a_port_in_use():
    a = UdpSource(0, nq=1)
    try:
        with pytest.raises(ConfigError, match="cannot listen"):
            UdpSource(a.port, nq=1)
    finally:
        a.close()


def test_replay_holds_the_last_sample_and_finishes():
    t = np.array([10.0, 10.02, 10.04])
    q = np.array([[0.1], [0.2], [0.3]])
    src = ReplaySource(t, q, 0 * q)
    m = src.read(0.0)
    assert m.t == 0.0 and m.q[0] == 0.1 and src.fresh
    assert src.read(0.019) is m and not src.fresh
    m = src.read(0.02)
    assert m.q[0] == 0.2 and m.t == pytest.approx(0.02) and src.fresh
    src.read(0.05)
    assert not src.finished
    src.read(0.06)
    assert src.finished and src.age(0.06) == pytest.approx(0.02)
    with pytest.raises(ConfigError, match="increasing"):
        ReplaySource([0.0, 0.0], q[:2], q[:2])


def test_simulated_plant_source_steps_with_what_was_sent(k1):
    a = SimulatedPlantSource(k1, seed=3)
    b = SimulatedPlantSource(k1, seed=3)
    m0 = a.read(0.0)
    assert a.fresh and m0.t == 0.0
    assert a.read(0.0) is m0 and not a.fresh  # the plant has not moved
    for k in range(25):
        a.apply(np.array([0.0, 0.45]), k * k1.dt)  # knee extensors on
        b.apply(np.zeros(2), k * k1.dt)
    ma = a.read(0.5)
    assert ma.t == pytest.approx(0.5) and a.fresh
    # Extension reduces knee flexion; with nothing sent, gravity and the seat hold it.
    assert a.truth()["q"][0] < b.truth()["q"][0] - np.radians(5)


def test_virtual_clock_jumps_and_never_goes_back():
    c = VirtualClock(5.0)
    c.sleep_until(6.0)
    assert c.now() == 6.0
    c.advance(0.5)
    c.sleep_until(6.2)  # already past: returns at once, time stays
    assert c.now() == 6.5 and c.sleeps == [6.0, 6.2]
    with pytest.raises(ConfigError):
        c.advance(-1.0)


def test_monotonic_clock_wakes_at_or_after_the_deadline():
    c = MonotonicClock()
    for _ in range(3):
        deadline = c.now() + 0.003
        c.sleep_until(deadline)
        assert c.now() >= deadline


def test_runner_on_a_udp_stream_stops_when_the_sender_goes_quiet(k1, tmp_path, cores):
    """Real time: a sender thread streams at 100 Hz for 0.6 s; the session (2 s) runs on
    fresh readings, then stops on stale sensors with a ramp to zero."""
    import threading

    from emsmpc.controllers.base import Status
    from emsmpc.controllers.safety import SafetyLayer
    from emsmpc.devices import SimulatedStimulator
    from emsmpc.io.session_log import read_session_log
    from emsmpc.runtime import Runner, RunnerSettings, StopReason

    m = k1.model

    class Constant:
        name = "constant"
        safety = SafetyLayer.for_problem(k1)

        def reset(self, x0):
            self.u = np.zeros(2)

        def step(self, t, meas):
            self.u, _ = self.safety.limit(np.full(2, 0.3), self.u)
            return self.safety.command(self.u, Status.OK)

    src = UdpSource(0, nq=1)
    stop = threading.Event()

    def send():
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        seq, t_end = 0, time.monotonic() + 0.6
        while time.monotonic() < t_end and not stop.is_set():
            tx.sendto(pack_udp(seq, time.monotonic(), [k1.x0[0]], [0.0]),
                      ("127.0.0.1", src.port))
            seq += 1
            time.sleep(0.01)
        tx.close()

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    stim = SimulatedStimulator(m.device)
    try:
        res = Runner(k1, Constant(), stim, src, MonotonicClock(), tmp_path / "s.jsonl",
                     RunnerSettings(duration_s=2.0, max_sensor_age_s=0.1)).run()
    finally:
        stop.set()
        sender.join()
        src.close()
    assert res.stop_reason is StopReason.STALE_SENSOR
    assert 0 < res.steps < 100
    assert stim.records[-1].current_ma == (0.0, 0.0) and stim.stops >= 1
    log = read_session_log(tmp_path / "s.jsonl")
    run = [r for r in log.records if r["phase"] == "run"]
    assert all(r["age_s"] <= 0.1 for r in run)
