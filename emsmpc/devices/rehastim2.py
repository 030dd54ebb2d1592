"""RehaStim2 over ScienceMode2, through ``pysciencemode`` (optional extra ``device``).

The protocol (ScienceMode2, as pysciencemode 1.1 implements it)
---------------------------------------------------------------
Serial line 460800 baud, 8 data bits, even parity, 1 stop bit
(``RehastimGeneric.__init__`` in pysciencemode/sciencemode.py). A frame is::

    0xF0 | 0x81 ck^0x55 | 0x81 len^0x55 | packet number | command | data ... | 0x0F

``ck`` is CRC-8 (polynomial 0x07, crccheck's ``Crc8``) and ``len`` the byte count of what
follows the header up to the stop byte, both computed on the bytes as transmitted; a data
byte that is one of 0xF0, 0x0F, 0x81, 0x55, 0x0A is sent as 0x81, byte^0x55
(``packet_construction`` and ``_stuff_packet_byte`` in pysciencemode/utils.py). Commands
(pysciencemode/enums.py ``Rehastim2Commands``): Init 1 (device -> PC on connection),
InitAck 2, UnknownCommand 3, Watchdog 4, InitChannelListMode 30 / Ack 31,
StartChannelListMode 32 / Ack 33 (start, and every update), StopChannelListMode 34 / Ack
35, StimulationError 38 (device -> PC, -1 emergency switch, -2 electrode error, -3
stimulation module error). An ack's first data byte is 0 for success or a negative error
code (-1 transfer, -2 parameter, -3 wrong mode, -8 busy; pysciencemode/acks.py).
InitChannelListMode carries (low-frequency factor, channel bit mask, low-frequency mask,
inter-pulse interval code, main interval msb, lsb, 0) with the main stimulation period
coded as (T_ms - 1) / 0.5; StartChannelListMode carries per active channel, in channel
order, (mode, pulse width msb, lsb, current mA) (``Rehastim2._packet_init_stimulation``
and ``_packet_start_stimulation`` in pysciencemode/rehastim2_interface.py).

What pysciencemode does, and why this backend changes two things
----------------------------------------------------------------
- ``Rehastim2.__init__`` loops until the device sends its Init packet, and
  ``_get_last_ack`` / ``_read_packet`` loop over ``port.read(port.inWaiting())`` until a
  stop byte arrives: there is no timeout, so a silent device hangs the caller forever
  (busy-waiting). A lost connection surfaces as pyserial's SerialException/OSError from
  whichever call touches the port; there is no reconnection and no stop.
- A background thread (``RehastimGeneric._watchdog``, started by ``send_generic_packet``
  on InitAck) sends a Watchdog frame whenever 0.8 s passed since the last command, and
  ``send_generic_packet`` writes one before any frame when more than 1 s passed. So with
  pysciencemode as is, a stalled control loop leaves the device stimulating with the last
  parameters for as long as the process lives: its watchdog thread keeps the device's
  watchdog satisfied.
- Acks are matched only when ``show_log`` is on (``command_send`` is filled only then), so
  by default NACKs are never seen.

This backend uses pysciencemode's ``Rehastim2`` (through a subclass) for every frame it
sends: ``init_channel``, ``start_stimulation(upd_list_channels=...)``, ``end_stimulation``,
``send_generic_packet``, ``_init_ack``, its ``Channel`` objects and its ack decoders. It
replaces two things: the ack reader (a deadline, frames checked for start byte, stuffing,
length and checksum, every ack's result checked, StimulationError turned into a
DeviceError; what is waiting before a command is drained first, so a stale ack is
never taken for the command's own and a StimulationError or an Init (the device reset
itself) reported between updates refuses the next one), and the free-running watchdog
thread, which it does not start.

The device's own watchdog, and the stall guard
----------------------------------------------
Hasomed's "ScienceMode2 - Description and Protocol" (version 1.24, 2012-12-12; table 7
and section 5.2) defines a WatchdogTimeout of 1200 ms: when the RehaStim2 receives no
valid packet for that long, it stops stimulation, resets every mode and sends Init
again (:data:`DEVICE_WATCHDOG_S`). Nothing enables or configures it: it is armed from
the connection (InitAck) on, and a Watchdog frame (command 4) only feeds it. This backend
keeps it armed by never feeding it on its own: pysciencemode's watchdog thread would send
a Watchdog frame every 0.8 s for as long as the process lives, so a stalled loop would
keep the device stimulating. (pysciencemode also writes one Watchdog frame right before
any command after more than 1 s of silence; that one is harmless, a real command
follows.) At 50 Hz every update feeds the device's watchdog. An Init that arrives
between commands (the device's watchdog expired) refuses the next command and stops.

Faster than the device's 1.2 s, a stall guard thread stops the device when no update
was sent for ``stall_timeout_s`` (default 0.25 s, 12 periods at 50 Hz) while
stimulating: it takes the base class's lock and calls its ``_halt``, so the device is
STOPPED (:class:`~emsmpc.devices.backend.DeviceState`) exactly as after ``stop()``, and
the next send raises a DeviceError naming the stall guard (configure again to restart).
A process that dies takes its stall guard with it; the guardian
(:mod:`emsmpc.devices.guardian`) is the separate process that stops the device then.
Every ack-less or failed send is followed by a Stop (by
:class:`~emsmpc.devices.backend.StimulatorBase`).

Device units are quantised down (floor) to whole mA and us, so what is sent never exceeds
the command; a channel below 1 mA or below the firmware's 20 us minimum pulse width
(pysciencemode/channel.py: "if (pw < 20) then pw = 20") is sent at 0 mA, because the
device would otherwise deliver more than commanded.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from emsmpc.controllers.safety import SafetyLimits
from emsmpc.devices.backend import DeviceState, StimulatorBase
from emsmpc.devices.base import DeviceConfigError, DeviceError, SendResult, StimulatorConfig
from emsmpc.models.muscle import DeviceProfile

__all__ = [
    "DEVICE_WATCHDOG_S",
    "MAX_RESPONSE_S",
    "MIN_PULSE_WIDTH_US",
    "REHASTIM2_MAX_CURRENT_MA",
    "REHASTIM2_MAX_PULSE_WIDTH_US",
    "Frame",
    "RehaStim2",
    "decode_frame",
]

#: Hardware limits of the RehaStim2 as pysciencemode checks them (channel.py).
REHASTIM2_MAX_CURRENT_MA = 130.0
REHASTIM2_MAX_PULSE_WIDTH_US = 500.0
#: us, the firmware raises any shorter pulse width to this (channel.py docstring).
MIN_PULSE_WIDTH_US = 20
#: s, the device's own watchdog: no valid packet for this long and it stops stimulating,
#: resets its modes and sends Init again (ScienceMode2 protocol v1.24, WatchdogTimeout).
DEVICE_WATCHDOG_S = 1.2
#: s, the longest the device takes to answer a command (protocol: MaxResponseTime
#: 100 ms, average below 20 ms).
MAX_RESPONSE_S = 0.1

START_BYTE, STOP_BYTE, STUFFING_BYTE, STUFFING_KEY = 0xF0, 0x0F, 0x81, 0x55
CMD_INIT, CMD_UNKNOWN, CMD_WATCHDOG = 1, 3, 4
CMD_INIT_ACK_LIST, CMD_START_ACK, CMD_STOP_ACK, CMD_STIM_ERROR = 31, 33, 35, 38
ACKS = {11, 31, 33, 35, 37, CMD_UNKNOWN, CMD_STIM_ERROR}


@dataclass(frozen=True)
class Frame:
    """One decoded ScienceMode2 frame: packet number, command id, data (unstuffed)."""

    packet_number: int
    command: int
    data: bytes

    def as_packet(self) -> bytes:
        """The unstuffed layout pysciencemode's ack decoders index ([6] command, [7] data)."""
        return bytes([START_BYTE, 0, 0, 0, 0, self.packet_number, self.command]) + self.data + (
            bytes([STOP_BYTE])
        )


def _crc8(data: bytes) -> int:
    import crccheck  # a dependency of pysciencemode

    return int(crccheck.crc.Crc8.calc(data))


def decode_frame(raw: bytes) -> Frame:
    """Decode one frame from its start byte to its stop byte (both included).

    Raises:
        DeviceError: bad start/stop byte, header stuffing, length or checksum.
    """
    if len(raw) < 7 or raw[0] != START_BYTE or raw[-1] != STOP_BYTE:
        raise DeviceError(f"RehaStim2: malformed frame {raw.hex(' ')}")
    body = raw[1:-1]
    if body[0] != STUFFING_BYTE or body[2] != STUFFING_BYTE:
        raise DeviceError(f"RehaStim2: frame header not stuffed: {raw.hex(' ')}")
    checksum, length = body[1] ^ STUFFING_KEY, body[3] ^ STUFFING_KEY
    payload = body[4:]
    if len(payload) != length:
        raise DeviceError(
            f"RehaStim2: frame length field {length} != {len(payload)} bytes: {raw.hex(' ')}"
        )
    if _crc8(payload) != checksum:
        raise DeviceError(f"RehaStim2: frame checksum mismatch: {raw.hex(' ')}")
    out = bytearray()
    k = 0
    while k < len(payload):
        b = payload[k]
        if b == STUFFING_BYTE and k + 1 < len(payload):
            out.append(payload[k + 1] ^ STUFFING_KEY)
            k += 2
        else:
            out.append(b)
            k += 1
    if len(out) < 2:
        raise DeviceError(f"RehaStim2: frame without command: {raw.hex(' ')}")
    return Frame(out[0], out[1], bytes(out[2:]))


def _frame_end(buf: bytes | bytearray) -> int:
    """Index of the stop byte of the frame starting at buf[0], or -1 if not there yet.

    The byte after a stuffing byte is taken literally: the always-stuffed checksum or
    length can be 0x0F or 0xF0 once XORed (e.g. checksum 0x5A is sent as 0x81 0x0F).
    """
    k = 1
    while k < len(buf):
        if buf[k] == STUFFING_BYTE:
            k += 2
            continue
        if buf[k] == STOP_BYTE:
            return k
        k += 1
    return -1


def _signed(b: int) -> int:
    return b - 256 if b > 127 else b


def _link_class() -> type:
    """pysciencemode's Rehastim2 with a bounded ack reader and no free-running watchdog."""
    try:
        import serial
        from pysciencemode import Rehastim2
        from pysciencemode.sciencemode import RehastimGeneric
    except ImportError as exc:  # the optional extra
        raise DeviceError(
            f"RehaStim2 needs pysciencemode and pyserial: pip install 'emsmpc[device]' ({exc})"
        ) from None

    class _Link(Rehastim2):  # type: ignore[misc, valid-type]
        def __init__(self, port: str, ack_timeout_s: float) -> None:
            # RehastimGeneric opens the serial port (460800 8E1); Rehastim2.__init__ is
            # not called: it would wait for the device without a timeout.
            RehastimGeneric.__init__(self, port, False, False, device_type="Rehastim2")
            self.list_channels = None
            self.stimulation_interval = None
            self.inter_pulse_interval = 2
            self.low_frequency_factor = 0
            self.electrode_number = 0
            self.electrode_number_low_frequency = 0
            self.amplitude, self.pulse_width, self.mode = [], [], []
            self.muscle, self.given_channels = [], []
            self.stimulation_started = None
            self.stimulation_active = False
            self.ack_timeout_s = ack_timeout_s
            self.buffer = bytearray()
            self.last_frame: Frame | None = None
            self.serial_errors = (serial.SerialException, OSError)

        def _start_watchdog(self) -> None:
            """Not started: a stalled loop must not keep the device stimulating."""
            self.reha_connected = True

        def read_frame(self, timeout_s: float, wanted: set[int]) -> Frame:
            deadline = time.perf_counter() + timeout_s
            while True:
                start = self.buffer.find(bytes([START_BYTE]))
                if start > 0:
                    del self.buffer[:start]
                    start = 0
                end = _frame_end(self.buffer) if start == 0 else -1
                if end > 0:
                    raw = bytes(self.buffer[: end + 1])
                    del self.buffer[: end + 1]
                    frame = decode_frame(raw)
                    if frame.command in wanted:
                        return frame
                    if frame.command == CMD_INIT and CMD_INIT not in wanted:
                        raise DeviceError("RehaStim2: the device restarted (sent Init again)")
                    continue  # Watchdog, MOTOmed values...: not ours
                if time.perf_counter() >= deadline:
                    raise DeviceError(
                        f"RehaStim2: no answer within {timeout_s * 1e3:.0f} ms (timeout)"
                    )
                try:
                    waiting = self.port.in_waiting
                    chunk = self.port.read(waiting) if waiting else b""
                except self.serial_errors as exc:
                    raise DeviceError(f"RehaStim2: lost connection while reading: {exc}") from None
                if chunk:
                    self.buffer += chunk
                else:  # poll: never block past the deadline (the port's timeout is 0.1 s)
                    time.sleep(0.0002)

        def drain(self) -> list[Frame]:
            """Read what is waiting, without waiting: the complete frames (stale acks,
            unsolicited StimulationError). Called before every command so that its ack
            is the one read after it."""
            try:
                waiting = self.port.in_waiting
                if waiting:
                    self.buffer += self.port.read(waiting)
            except self.serial_errors as exc:
                raise DeviceError(f"RehaStim2: lost connection while reading: {exc}") from None
            frames = []
            while True:
                start = self.buffer.find(bytes([START_BYTE]))
                if start < 0:
                    self.buffer.clear()
                    return frames
                del self.buffer[:start]
                end = _frame_end(self.buffer)
                if end < 0:
                    return frames
                raw = bytes(self.buffer[: end + 1])
                del self.buffer[: end + 1]
                frames.append(decode_frame(raw))

        def _get_last_ack(self, init: bool = False) -> bytes:
            frame = self.read_frame(self.ack_timeout_s, ACKS)
            self.last_frame = frame
            return frame.as_packet()

    return _Link


class RehaStim2(StimulatorBase):
    """The Hasomed RehaStim2 in ScienceMode2 channel list mode (module docstring).

    Args:
        port: the serial device (e.g. "/dev/ttyUSB0"; a pty path for the fake).
        profile, limits: as :class:`StimulatorBase`; the profile's maxima must be within
            the RehaStim2's 130 mA, 500 us, 50 Hz.
        ack_timeout_s: s, how long to wait for each acknowledgement.
        init_timeout_s: s, how long :meth:`open` waits for the device's Init packet.
        stall_timeout_s: s, the stall guard stops stimulation when no update was sent for
            this long; None: no guard (then only the device's own watchdog, 1.2 s).

    Attributes:
        interval_ms: ms, the main stimulation period sent (1000 / frequency_hz rounded to
            the protocol's 0.5 ms steps).
        stalled_s: s without a send when the stall guard stopped the device, else None.
    """

    name = "RehaStim2"

    def __init__(
        self,
        port: str,
        profile: DeviceProfile | None = None,
        limits: SafetyLimits | None = None,
        ack_timeout_s: float = 0.1,
        init_timeout_s: float = 2.0,
        stall_timeout_s: float | None = 0.25,
    ) -> None:
        super().__init__(profile, limits, max_channels=8)
        p = self.profile
        if (
            p.max_current_ma > REHASTIM2_MAX_CURRENT_MA
            or p.max_pulse_width_us > REHASTIM2_MAX_PULSE_WIDTH_US
            or p.max_frequency_hz > 50.0
        ):
            raise DeviceConfigError(
                f"RehaStim2: profile {p.name!r} maxima ({p.max_current_ma} mA, "
                f"{p.max_pulse_width_us} us, {p.max_frequency_hz} Hz) must be within "
                f"130 mA, 500 us, 50 Hz"
            )
        self.port = port
        self.ack_timeout_s = float(ack_timeout_s)
        self.init_timeout_s = float(init_timeout_s)
        self.stall_timeout_s = stall_timeout_s
        self.interval_ms: float | None = None
        self.stalled_s: float | None = None
        self._link: Any = None
        self._channels: list[Any] = []
        self._order: np.ndarray = np.zeros(0, dtype=int)
        self._initialised = False
        self._answered = False  # the device acknowledged a command since InitAck
        self._guard: threading.Thread | None = None
        self._guard_stop = threading.Event()

    # ------------------------------------------------------------------ hooks

    def _io(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        """Call pysciencemode; its and pyserial's errors become DeviceError."""
        try:
            return fn(*args, **kwargs)
        except DeviceError:
            raise
        except (OSError, ValueError, RuntimeError, TypeError) as exc:
            # serial.SerialException is an OSError (IOError) subclass
            raise DeviceError(f"RehaStim2: {what} failed: {exc}") from None

    def _link_drain(self) -> list[Frame]:
        return self._link.drain()

    def _raise_reported(self, frames: list[Frame]) -> None:
        """DeviceError for a StimulationError the device sent between commands, or an
        Init (the device reset itself, e.g. its watchdog expired)."""
        from pysciencemode.acks import rehastim_error

        for f in frames:
            # before the first ack, an Init is one the device repeated before our InitAck
            if f.command == CMD_INIT and self._answered:
                raise DeviceError(
                    "RehaStim2: the device restarted (sent Init: its watchdog expires after "
                    f"{DEVICE_WATCHDOG_S:g} s without a frame, or it was switched off and "
                    "on); open again to reconnect; nothing sent"
                )
            if f.command == CMD_STIM_ERROR:
                code = _signed(f.data[0]) if f.data else 0
                raise DeviceError(
                    f"RehaStim2: the device reported StimulationError {code}: "
                    f"{rehastim_error(code)}; nothing sent"
                )

    def _expect(self, what: str, command: int, ok: str, decoder: Any) -> None:
        frame = self._link.last_frame
        if frame is None:
            raise DeviceError(f"RehaStim2: {what}: no acknowledgement")
        if frame.command == CMD_STIM_ERROR:
            from pysciencemode.acks import rehastim_error

            code = _signed(frame.data[0]) if frame.data else 0
            raise DeviceError(
                f"RehaStim2: {what}: the device reports StimulationError {code}: "
                f"{rehastim_error(code)}"
            )
        if frame.command != command:
            raise DeviceError(
                f"RehaStim2: {what}: expected ack {command}, got command {frame.command}"
            )
        answer = decoder(frame.as_packet())
        if answer != ok:
            code = _signed(frame.data[0]) if frame.data else None
            raise DeviceError(f"RehaStim2: {what}: NACK {code}: {answer}")

    def _open(self) -> None:
        link_cls = _link_class()
        try:
            link = link_cls(self.port, self.ack_timeout_s)
        except Exception as exc:  # pyserial: SerialException, termios.error, ValueError
            raise DeviceError(f"RehaStim2: cannot open {self.port!r}: {exc}") from None
        self._link = link
        self._answered = False
        try:
            init = link.read_frame(self.init_timeout_s, {CMD_INIT})
            self._io("InitAck", link.send_generic_packet, "InitAck",
                     packet=link._init_ack(init.packet_number))
        except DeviceError:
            link.close_port()
            self._link = None
            raise
        if self.stall_timeout_s is not None:
            self._guard_stop.clear()
            self._guard = threading.Thread(target=self._stall_guard, daemon=True,
                                           name="rehastim2-stall-guard")
            self._guard.start()

    def _configure(self, config: StimulatorConfig) -> None:
        from pysciencemode import Channel
        from pysciencemode.acks import init_stimulation_ack

        interval = round(2000.0 / config.frequency_hz) / 2.0
        if not 8 <= interval <= 1025:
            raise DeviceConfigError(
                f"RehaStim2: stimulation period {interval} ms (frequency_hz="
                f"{config.frequency_hz}) must be in [8, 1025] ms"
            )
        order = np.argsort(config.channels, kind="stable")
        width0 = int(self.profile.pulse_width_us) if self.profile.mode == "current" else 0
        channels = [
            self._io("Channel", Channel, mode="SINGLE", no_channel=int(config.channels[i]),
                     amplitude=0, pulse_width=width0, name=config.groups[i],
                     device_type="Rehastim2")
            for i in order
        ]
        with self._lock:
            self.stalled_s = None
            self._raise_reported(self._link_drain())
            self._link.last_frame = None
            self._io("InitChannelListMode", self._link.init_channel, interval, channels)
            self._expect("InitChannelListMode", CMD_INIT_ACK_LIST, "Stimulation initialized",
                         init_stimulation_ack)
            self._answered = True
        self._channels, self._order = channels, order
        self.interval_ms = interval
        self._initialised = True

    def _send(self, current_ma: np.ndarray, pulse_width_us: np.ndarray, t: float) -> SendResult:
        from pysciencemode.acks import start_stimulation_ack

        # floor: what is sent never exceeds the command
        amps = np.floor(current_ma).astype(int)
        widths = np.floor(pulse_width_us).astype(int)
        notes = []
        off = (amps < 1) | (widths < MIN_PULSE_WIDTH_US)
        if np.any(off & (current_ma > 0)):
            notes.append(f"below 1 mA or {MIN_PULSE_WIDTH_US} us sent as 0 mA")
        amps = np.where(off, 0, amps)
        with self._lock:  # the base class holds it too: the stall guard cannot interleave
            self._raise_reported(self._link_drain())
            for ch, i in zip(self._channels, self._order, strict=True):
                ch.set_amplitude(int(amps[i]))
                ch.set_pulse_width(int(widths[i]))
            self._link.last_frame = None
            t0 = time.perf_counter()
            self._io("StartChannelListMode", self._link.start_stimulation,
                     upd_list_channels=self._channels)
            self._expect("StartChannelListMode", CMD_START_ACK, "Stimulation started",
                         start_stimulation_ack)
            latency = time.perf_counter() - t0
        return SendResult(
            t=float(t),
            current_ma=tuple(float(a) for a in amps),
            pulse_width_us=tuple(float(w) for w in widths),
            latency_s=latency,
            acknowledged=True,
            notes=tuple(notes),
        )

    def _stop(self) -> None:
        from pysciencemode.acks import stop_stimulation_ack

        if self._link is None or not self._initialised:
            return
        with self._lock:
            try:  # a reported error must not keep Stop from being sent
                self._link_drain()
            except DeviceError:
                pass
            self._link.last_frame = None
            self._io("StopChannelListMode", self._link.end_stimulation)
            self._expect("StopChannelListMode", CMD_STOP_ACK, "Stimulation stopped",
                         stop_stimulation_ack)

    def _close(self) -> None:
        self._guard_stop.set()
        if self._guard is not None:
            self._guard.join(timeout=1.0)
            self._guard = None
        if self._link is not None:
            try:
                self._link.close_port()
            finally:
                self._link = None
                self._initialised = False

    # ------------------------------------------------------------------ the stall guard

    def _stall_guard(self) -> None:
        """Stop the device (through the base class: STOPPED, then Stop) when no update was
        sent for stall_timeout_s while stimulating."""
        assert self.stall_timeout_s is not None
        period = max(self.stall_timeout_s / 5.0, 0.005)
        while not self._guard_stop.wait(period):
            if self.state is not DeviceState.STIMULATING:
                continue
            if self._seconds_since_send() <= self.stall_timeout_s:
                continue
            if not self._lock.acquire(timeout=period):  # a send is under way
                continue
            try:
                idle = self._seconds_since_send()
                if self.state is DeviceState.STIMULATING and idle > self.stall_timeout_s:
                    self.stalled_s = idle
                    last = self._last_t
                    self._halt(f"stall guard: no update for {idle:.3f} s (stall_timeout_s="
                               f"{self.stall_timeout_s:g})",
                               None if last is None else last + idle)
            finally:
                self._lock.release()
