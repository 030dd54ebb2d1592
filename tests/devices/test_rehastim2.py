"""The RehaStim2 backend against a fake device on a pty: byte-exact frames, acks, NACK,
StimulationError, timeout, disconnect, the stall guard, and the context that stops."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("pysciencemode")

from emsmpc.controllers.base import Command
from emsmpc.devices import DeviceConfigError, DeviceError, Stimulator, StimulatorConfig
from emsmpc.devices.rehastim2 import RehaStim2, decode_frame
from emsmpc.models.muscle import DeviceProfile
from tests.devices.fake_rehastim2 import FakeRehaStim2, crc8, encode

GROUPS = ("knee_extensors", "knee_flexors")
# extensors on channel 3, flexors on channel 1: the device wants channel order
CONFIG = StimulatorConfig(groups=GROUPS, channels=(3, 1), frequency_hz=50.0)
INIT, INIT_ACK, WATCHDOG, INIT_LIST, START, STOP = 1, 2, 4, 30, 32, 34


def cmd(*u: float) -> Command:
    return Command(u=np.array(u, dtype=float))


def stim_on(fake: FakeRehaStim2, **kw) -> RehaStim2:
    kw.setdefault("ack_timeout_s", 0.1)
    kw.setdefault("init_timeout_s", 0.5)
    kw.setdefault("stall_timeout_s", None)
    return RehaStim2(fake.path, **kw)


def test_codec_matches_known_crc():
    # CRC-8/SMBUS check value ("123456789" -> 0xF4): the test codec is right
    assert crc8(b"123456789") == 0xF4
    # and the backend decodes what the independent encoder builds, stuffing included
    f = decode_frame(encode(7, 33, [0x55, 0x0A, 0xF0, 3]))
    assert (f.packet_number, f.command, f.data) == (7, 33, bytes([0x55, 0x0A, 0xF0, 3]))


def test_decode_rejects_bad_checksum():
    raw = bytearray(encode(7, 33, [0]))
    raw[2] ^= 0x01
    with pytest.raises(DeviceError, match="checksum"):
        decode_frame(bytes(raw))


def test_exact_bytes_of_handshake_init_and_update():
    with FakeRehaStim2() as fake, stim_on(fake) as stim:
        assert isinstance(stim, Stimulator)
        stim.configure(CONFIG)
        res = stim.send(cmd(85.5 / 130, 10.5 / 130), t=0.0)
        assert fake.wait_count(START, 1)
        expected = (
            encode(0, WATCHDOG)  # pysciencemode sends one before a frame after > 1 s silence
            + encode(0, INIT_ACK, [0])  # answers the device's Init (packet number 0)
            # low-freq factor 0, channels 1 and 3 = 0b101, low-freq mask 0,
            # inter-pulse interval (2 ms - 1.5) * 2 = 1, period (20 ms - 1) / 0.5 = 38
            + encode(1, INIT_LIST, [0, 0b101, 0, 1, 0, 38, 0])
            # per channel in channel order: mode 0 (single), pulse width 300 us = 1*256+44,
            # current mA: channel 1 (flexors) 10 = 0x0A, channel 3 (extensors) 85 = 0x55,
            # both stuffed
            + encode(2, START, [0, 1, 44, 10, 0, 1, 44, 85])
        )
        assert bytes(fake.received) == expected
        assert res.current_ma == (85.0, 10.0) and res.pulse_width_us == (300.0, 300.0)
        assert res.acknowledged and res.latency_s > 0
        assert stim.interval_ms == 20.0
    # leaving the block stopped stimulation: a Stop frame after the update, acknowledged
    assert fake.commands()[-1] == STOP
    assert all(f.checksum_ok for f in fake.frames)
    # byte-exact: StopChannelListMode with no data; pysciencemode numbers it 0
    assert fake.frames[-1].raw == encode(0, STOP)
    assert bytes(fake.received).endswith(encode(0, STOP))


def test_every_update_is_acknowledged_and_counted():
    with FakeRehaStim2() as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        for k in range(20):
            stim.send(cmd(0.1 * (k % 5), 0.05), t=0.02 * k)
        assert fake.updates_acked == 20 and stim.sends == 20
        starts = [f for f in fake.frames if f.command == START]
        # channel 1 = flexors: 0.05 * 130 = 6.5 mA, sent as 6 (floor, never above)
        assert [f.data[3] for f in starts] == [6] * 20
        # channel 3 = extensors: 0, 13, 26, 39, 52 mA
        assert [f.data[7] for f in starts] == [int(np.floor(0.1 * (k % 5) * 130))
                                               for k in range(20)]
        # packet numbers count up; pysciencemode XORs a special packet number (10, 15) with
        # 0x55 without the 0x81 marker (utils._stuff_packet_byte), so 10 arrives as 95
        assert [f.packet_number for f in starts] == [
            n ^ 0x55 if n in (0x0A, 0x0F) else n for n in range(2, 22)
        ]


def test_nack_raises_and_stops():
    with FakeRehaStim2(nack_after=2) as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        stim.send(cmd(0.2, 0.2), t=0.02)
        with pytest.raises(DeviceError, match=r"NACK -2: Parameter error"):
            stim.send(cmd(0.2, 0.2), t=0.04)
        assert fake.wait_count(STOP, 1)  # the backend stopped the device
        assert fake.commands()[-2:] == [START, STOP]


def test_stimulation_error_raises_and_stops():
    with FakeRehaStim2(error_after=1) as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        with pytest.raises(DeviceError, match="StimulationError -2: Electrode error"):
            stim.send(cmd(0.2, 0.2), t=0.02)
        assert fake.wait_count(STOP, 1)


def test_timeout_raises_and_stops():
    with FakeRehaStim2(silent_after=1) as fake, stim_on(fake, ack_timeout_s=0.05) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        t0 = time.perf_counter()
        with pytest.raises(DeviceError, match="no answer within 50 ms"):
            stim.send(cmd(0.2, 0.2), t=0.02)
        assert time.perf_counter() - t0 < 1.0
        assert fake.wait_count(STOP, 1)  # sent even though the device stays silent


def test_disconnect_raises():
    with FakeRehaStim2() as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        fake.disconnect()
        with pytest.raises(DeviceError, match=r"failed|lost connection"):
            stim.send(cmd(0.2, 0.2), t=0.02)
    assert not stim.is_open  # closing a dead link does not raise


def test_device_that_never_sends_init_is_an_error():
    with FakeRehaStim2(send_init=False) as fake:
        stim = stim_on(fake, init_timeout_s=0.1)
        with pytest.raises(DeviceError, match="no answer"):
            stim.open()
        assert not stim.is_open


def test_unopenable_port_is_an_error():
    with pytest.raises(DeviceError, match="cannot open"):
        RehaStim2("/dev/does-not-exist-emsmpc").open()


def test_context_stops_on_exception():
    with FakeRehaStim2() as fake:
        with pytest.raises(RuntimeError, match="controller blew up"):
            with stim_on(fake) as stim:
                stim.configure(CONFIG)
                stim.send(cmd(0.3, 0.3), t=0.0)
                raise RuntimeError("controller blew up")
        assert fake.wait_count(STOP, 1)
        assert fake.commands()[-1] == STOP
        assert not stim.is_open


def test_context_stops_on_keyboard_interrupt():
    with FakeRehaStim2() as fake:
        with pytest.raises(KeyboardInterrupt):
            with stim_on(fake) as stim:
                stim.configure(CONFIG)
                stim.send(cmd(0.3, 0.3), t=0.0)
                raise KeyboardInterrupt
        assert fake.commands()[-1] == STOP


@pytest.mark.parametrize("u", [(1.5, 0.0), (float("nan"), 0.0), (0.1,), (0.1, -0.01)])
def test_limits_refused_before_any_byte_is_written(u):
    with FakeRehaStim2() as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.1, 0.1), t=0.0)
        assert fake.wait_count(START, 1)
        n = len(fake.received)
        with pytest.raises(DeviceError, match="refused"):
            stim.send(cmd(*u), t=0.02)
        time.sleep(0.05)
        assert len(fake.received) == n  # not a byte
        # a refusal is not a device failure: the device keeps going
        stim.send(cmd(0.1, 0.1), t=0.04)


def test_units_above_profile_refused_before_any_byte():
    with FakeRehaStim2() as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        n = len(fake.received)
        bad = Command(u=np.array([0.5, 0.5]), current_ma=np.array([65.0, 140.0]))
        with pytest.raises(DeviceError, match=r"channel 1 \(knee_flexors\) current_ma=140\.0"):
            stim.send(bad, t=0.0)
        time.sleep(0.03)
        assert len(fake.received) == n


def test_nothing_out_of_profile_reaches_the_device():
    with FakeRehaStim2() as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        rng = np.random.default_rng(0)
        for k in range(30):
            u = rng.uniform(-0.5, 1.5, size=2)
            try:
                stim.send(cmd(*u), t=0.02 * k)
            except DeviceError:
                pass
        for f in fake.frames:
            if f.command == START:
                for c in range(2):
                    width = f.data[4 * c + 1] * 256 + f.data[4 * c + 2]
                    assert f.data[4 * c + 3] <= 130 and width <= 500


def test_stall_guard_stops_the_device():
    with FakeRehaStim2() as fake, stim_on(fake, stall_timeout_s=0.1) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.3, 0.3), t=0.0)
        t_send = time.perf_counter()
        assert fake.wait_count(STOP, 1, timeout_s=1.0)  # the loop stalls: the guard stops
        stop_frame = next(f for f in fake.frames if f.command == STOP)
        assert 0.1 <= stop_frame.t - t_send < 1.0
        with pytest.raises(DeviceError, match="stall guard"):
            stim.send(cmd(0.3, 0.3), t=0.5)
        stim.configure(CONFIG)  # configure again: stimulation may resume
        stim.send(cmd(0.3, 0.3), t=0.6)


def test_guard_quiet_while_the_loop_keeps_time():
    with FakeRehaStim2() as fake, stim_on(fake, stall_timeout_s=0.3) as stim:
        stim.configure(CONFIG)
        for k in range(15):  # 20 ms apart, far inside 0.3 s even on a loaded machine
            stim.send(cmd(0.2, 0.2), t=0.02 * k)
            time.sleep(0.02)
        assert fake.count(STOP) == 0


def test_profile_above_rehastim2_is_refused():
    with pytest.raises(DeviceConfigError, match="within 130 mA"):
        RehaStim2("/dev/null", profile=DeviceProfile(max_current_ma=150.0))


def test_pulse_width_below_firmware_minimum_is_sent_as_zero_current():
    profile = DeviceProfile(mode="pulse_width", current_ma=40.0, pulse_width_us=400.0)
    with FakeRehaStim2() as fake, stim_on(fake, profile=profile) as stim:
        stim.configure(StimulatorConfig(GROUPS, (1, 2), 50.0, mode="pulse_width"))
        res = stim.send(cmd(0.5, 0.04), t=0.0)  # 200 us, and 16 us (< 20 us)
        assert res.current_ma == (40.0, 0.0) and res.pulse_width_us == (200.0, 16.0)
        assert res.notes
        f = [f for f in fake.frames if f.command == START][-1]
        assert f.data == bytes([0, 0, 200, 40, 0, 0, 16, 0])


def test_escaped_checksum_equal_to_the_stop_byte_is_not_a_stop():
    from emsmpc.devices.rehastim2 import _frame_end

    # a payload whose checksum 0x5A is sent as 0x81 0x0F
    d = next(d for d in range(256) if d not in (0xF0, 0x0F, 0x81, 0x55, 0x0A)
             and crc8(bytes([3, 33, d])) == 0x5A)
    raw = encode(3, 33, [d])
    assert raw[2] == 0x0F
    assert _frame_end(raw + encode(4, 33, [0])) == len(raw) - 1
    assert decode_frame(raw).data == bytes([d])


def test_long_run_wraps_packet_numbers_with_every_frame_valid():
    rng = np.random.default_rng(3)
    with FakeRehaStim2() as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        for k in range(300):  # packet numbers wrap at 256; random bytes hit every escape
            stim.send(cmd(*rng.uniform(0, 1, 2)), t=0.02 * k)
        assert fake.updates_acked == 300
        assert all(f.checksum_ok for f in fake.frames)


def test_a_stale_ack_is_not_taken_for_the_next_one():
    # every update acked twice, then silence: the third update must time out, not be
    # "acknowledged" by the duplicate of the second
    with FakeRehaStim2(duplicate_acks=True, silent_after=2) as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        stim.send(cmd(0.2, 0.2), t=0.02)
        time.sleep(0.02)  # the duplicate arrives before the next update
        with pytest.raises(DeviceError, match="timeout"):
            stim.send(cmd(0.2, 0.2), t=0.04)


def test_an_error_reported_between_updates_refuses_the_next_and_stops():
    with FakeRehaStim2(report_error_after=1) as fake, stim_on(fake) as stim:
        stim.configure(CONFIG)
        stim.send(cmd(0.2, 0.2), t=0.0)
        time.sleep(0.02)
        n_updates = fake.count(START)
        with pytest.raises(DeviceError, match="Emergency switch"):
            stim.send(cmd(0.2, 0.2), t=0.02)
        assert fake.count(START) == n_updates  # the update was not sent
        assert fake.wait_count(STOP, 1)
