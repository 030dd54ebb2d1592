"""A fake RehaStim2 on a pseudo-terminal, and a ScienceMode2 frame codec written from the
protocol description (not from the code under test).

Frame: 0xF0, then 0x81 and the checksum XOR 0x55, 0x81 and the length XOR 0x55 (both
always stuffed), then the packet number, the command and the data, each data byte among
0xF0 0x0F 0x81 0x55 0x0A sent as 0x81 followed by the byte XOR 0x55, then 0x0F. The
checksum is CRC-8 (polynomial x^8 + x^2 + x + 1, i.e. 0x07, initial value 0, no
reflection) and the length the byte count of the transmitted payload (after stuffing).

The fake answers as the device does: it sends Init (command 1) when started, ignores
InitAck (2) and Watchdog (4), answers InitChannelListMode (30), StartChannelListMode (32)
and StopChannelListMode (34) with their acks (31, 33, 35) carrying 0 (success), and can be
told to NACK, to send a StimulationError (38), to fall silent (and to answer again), to
carry out a Stop but lose its ack, to vanish (close the master side of the pty), and to
emulate the device's own watchdog (ScienceMode2 protocol v1.24: no valid packet for
1200 ms and the device stops stimulating, resets its modes and sends Init again).

It assumes the worst of an update after a Stop: it carries it out (starts stimulating
again) rather than refusing it, so a test sees whether one was sent.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from dataclasses import dataclass

START, STOP, STUFF, KEY = 0xF0, 0x0F, 0x81, 0x55
SPECIAL = {0xF0, 0x0F, 0x81, 0x55, 0x0A}


def crc8(data: bytes) -> int:
    """CRC-8, polynomial 0x07, init 0x00, MSB first (bit by bit)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def encode(packet_number: int, command: int, data: bytes | list[int] = b"") -> bytes:
    """A ScienceMode2 frame (packet number and command must not be special bytes)."""
    assert packet_number not in SPECIAL and command not in SPECIAL
    payload = bytearray([packet_number, command])
    for b in data:
        payload += bytes([STUFF, b ^ KEY]) if b in SPECIAL else bytes([b])
    return (
        bytes([START, STUFF, crc8(payload) ^ KEY, STUFF, len(payload) ^ KEY])
        + bytes(payload)
        + bytes([STOP])
    )


@dataclass(frozen=True)
class Received:
    """A frame the fake decoded: when (perf_counter s), fields, the raw bytes, checksum ok."""

    t: float
    packet_number: int
    command: int
    data: bytes
    raw: bytes
    checksum_ok: bool


def decode(raw: bytes) -> Received:
    body = raw[1:-1]
    assert body[0] == STUFF and body[2] == STUFF, raw.hex(" ")
    checksum, length = body[1] ^ KEY, body[3] ^ KEY
    payload = body[4:]
    out, k = bytearray(), 0
    while k < len(payload):
        if payload[k] == STUFF:
            out.append(payload[k + 1] ^ KEY)
            k += 2
        else:
            out.append(payload[k])
            k += 1
    ok = crc8(payload) == checksum and length == len(payload)
    return Received(time.perf_counter(), out[0], out[1], bytes(out[2:]), bytes(raw), ok)


class FakeRehaStim2:
    """The device end of a pty (module docstring).

    Args:
        nack_after: NACK (result -2, parameter error) every StartChannelListMode after
            this many acknowledged ones.
        silent_after: stop answering after this many acknowledged StartChannelListMode.
        error_after: after this many acknowledged updates, answer the next with a
            StimulationError -2 (electrode error).
        send_init: send the Init packet on start (a device that is off does not).
        duplicate_acks: acknowledge every update twice (a stale ack for the next read).
        report_error_after: after acknowledging this many updates, send an unsolicited
            StimulationError -1 (emergency switch).
        drop_stop_acks: carry out every StopChannelListMode but never acknowledge it (the
            answer is lost on the way).
        watchdog_s: s, emulate the device's watchdog: once connected, no valid frame for
            this long stops stimulation, resets the connection and sends Init again
            (every 20 ms, until InitAck); None: no watchdog.

    Attributes:
        path: the pty path to open as the serial port.
        frames: every decoded frame from the PC, in order.
        received: every byte from the PC.
        stimulating: whether the fake device would be delivering pulses now (an
            acknowledged update started it; a Stop, a StimulationError or the watchdog
            ended it).
        watchdog_expiries: perf_counter s of every expiry of the emulated watchdog.
    """

    def __init__(
        self,
        nack_after: int | None = None,
        silent_after: int | None = None,
        error_after: int | None = None,
        send_init: bool = True,
        duplicate_acks: bool = False,
        report_error_after: int | None = None,
        drop_stop_acks: bool = False,
        watchdog_s: float | None = None,
    ) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.nack_after, self.silent_after, self.error_after = nack_after, silent_after, error_after
        self.send_init = send_init
        self.duplicate_acks = duplicate_acks
        self.report_error_after = report_error_after
        self.drop_stop_acks = drop_stop_acks
        self.watchdog_s = watchdog_s
        self.stimulating = False
        self.watchdog_expiries: list[float] = []
        self.frames: list[Received] = []
        self.received = bytearray()
        self.updates_acked = 0
        self.silent = False
        self.initialised = False
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._closed = False

    def __enter__(self) -> FakeRehaStim2:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def commands(self) -> list[int]:
        return [f.command for f in self.frames]

    def count(self, command: int) -> int:
        return sum(1 for f in self.frames if f.command == command)

    def wait_count(self, command: int, n: int, timeout_s: float = 1.0) -> bool:
        """Whether at least n frames of ``command`` arrived within timeout_s."""
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            if self.count(command) >= n:
                return True
            time.sleep(0.005)
        return self.count(command) >= n

    def first(self, command: int, after: float = float("-inf")) -> Received | None:
        """The first frame of ``command`` received after perf_counter time ``after``."""
        return next((f for f in list(self.frames) if f.command == command and f.t > after),
                    None)

    def resume(self) -> None:
        """Answer again after falling silent (and no longer fall silent)."""
        self.silent_after = None
        self.silent = False

    def reply(self, packet_number: int, command: int, data: list[int]) -> None:
        if packet_number in SPECIAL:
            packet_number = 1
        os.write(self.master, encode(packet_number, command, data))

    def _handle(self, f: Received) -> None:
        if self.silent or not f.checksum_ok:
            return
        if f.command == 30:
            self.reply(f.packet_number, 31, [0])
        elif f.command == 32:
            n = self.updates_acked
            if self.silent_after is not None and n >= self.silent_after:
                self.silent = True
            elif self.nack_after is not None and n >= self.nack_after:
                self.reply(f.packet_number, 33, [0xFE])  # -2: parameter error
            elif self.error_after is not None and n >= self.error_after:
                self.stimulating = False
                self.reply(f.packet_number, 38, [0xFE])  # -2: electrode error
            else:
                self.stimulating = True
                self.updates_acked += 1
                self.reply(f.packet_number, 33, [0])
                if self.duplicate_acks:
                    self.reply(f.packet_number, 33, [0])
                if self.report_error_after is not None and self.updates_acked == (
                    self.report_error_after
                ):
                    self.reply(0, 38, [0xFF])  # -1: emergency switch, unsolicited
        elif f.command == 34:
            self.stimulating = False
            if not self.drop_stop_acks:
                self.reply(f.packet_number, 35, [0])
        elif f.command == 2:
            self.initialised = True
        elif f.command != 4:
            self.reply(f.packet_number, 3, [])  # UnknownCommand

    def _run(self) -> None:
        buf = bytearray()
        last_init = 0.0
        last_valid = time.perf_counter()
        while not self._halt.is_set():
            if (self.watchdog_s is not None and self.initialised
                    and time.perf_counter() - last_valid > self.watchdog_s):
                self.watchdog_expiries.append(time.perf_counter())
                self.stimulating = False  # stops stimulation, resets every mode
                self.initialised = False  # and sends Init again
            if self.send_init and not self.initialised and time.perf_counter() - last_init > 0.02:
                try:  # until acknowledged (pyserial flushes the input when it opens the port)
                    os.write(self.master, encode(0, 1, [0x01]))  # Init, protocol version 1
                except OSError:
                    return
                last_init = time.perf_counter()
            try:
                ready, _, _ = select.select([self.master], [], [], 0.01)
                if not ready:
                    continue
                chunk = os.read(self.master, 4096)
            except OSError:
                return
            self.received += chunk
            buf += chunk
            while True:
                s = buf.find(bytes([START]))
                if s < 0:
                    buf.clear()
                    break
                e = s + 1  # the stop byte: the first 0x0F not right after a 0x81
                while e < len(buf) and buf[e] != STOP:
                    e += 2 if buf[e] == STUFF else 1
                if e >= len(buf):
                    del buf[:s]
                    break
                raw = bytes(buf[s : e + 1])
                del buf[: e + 1]
                frame = decode(raw)
                self.frames.append(frame)
                if frame.checksum_ok:
                    last_valid = frame.t
                try:
                    self._handle(frame)
                except OSError:
                    return

    def disconnect(self) -> None:
        """The cable is pulled: the master side closes, the PC side gets EIO."""
        self._halt.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        if not self._closed:
            os.close(self.master)
            self._closed = True

    def close(self) -> None:
        self.disconnect()
        try:
            os.close(self.slave)
        except OSError:
            pass
