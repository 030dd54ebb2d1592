"""What every stimulator backend offers: open, configure, send, stop, and a context that
always stops.

A backend turns one :class:`~emsmpc.controllers.base.Command` (intensities u in [0, 1]
per muscle group, and their device units: mA, us, uC) into the stimulator's own frames.
Whatever the controller did, a backend re-checks every command against the device
profile's limits before it is sent and refuses (raises :class:`DeviceError`, sends
nothing) a command outside them. ``with stimulator:`` opens and, on any exit (normal,
exception, KeyboardInterrupt), stops stimulation and closes. The backends of emsmpc
(subclasses of :class:`~emsmpc.devices.backend.StimulatorBase`) share one state machine:
after a Stop nothing is sent until ``configure`` again.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from emsmpc.controllers.base import Command
from emsmpc.errors import ConfigError, EmsmpcError


class DeviceError(EmsmpcError):
    """The stimulator refused a command, answered with an error, timed out or is gone.
    The message names the device, what was sent and what came back."""


class DeviceConfigError(DeviceError, ConfigError):
    """A stimulator configuration does not fit the subject, the device or its profile
    (groups without channels, channels out of range or repeated, frequency, mode)."""


@dataclass(frozen=True)
class StimulatorConfig:
    """How the stimulator is set up before any current flows.

    Attributes:
        groups: (nu,) the muscle groups in the order of ``Command.u``.
        channels: (nu,) the device channel (1-based, as printed on the device) of each
            group, from the subject's ``[electrodes]`` table.
        frequency_hz: Hz, the pulse frequency of every channel.
        mode: "current" (the intensity sets the current at a fixed pulse width) or
            "pulse_width" (the intensity sets the pulse width at a fixed current), as the
            device profile says.
    """

    groups: tuple[str, ...]
    channels: tuple[int, ...]
    frequency_hz: float
    mode: str = "current"


@dataclass(frozen=True)
class SendResult:
    """What one send did.

    Attributes:
        t: s, the caller's time stamp of the send (its clock).
        current_ma, pulse_width_us: (nu,) what was sent, in device units.
        latency_s: s, from the call to the device's acknowledgement (0 for a device that
            does not acknowledge).
        acknowledged: whether the device confirmed the frame.
    """

    t: float
    current_ma: tuple[float, ...]
    pulse_width_us: tuple[float, ...]
    latency_s: float = 0.0
    acknowledged: bool = True
    notes: tuple[str, ...] = field(default_factory=tuple)


@runtime_checkable
class Stimulator(Protocol):
    """A stimulator backend (module docstring)."""

    name: str

    def open(self) -> None:
        """Connect (and check that the device answers)."""
        ...

    def configure(self, config: StimulatorConfig) -> None:
        """Set channels, frequency and mode; no current flows yet."""
        ...

    def send(self, command: Command, t: float) -> SendResult:
        """Send one command (after re-checking its limits); raises DeviceError."""
        ...

    def stop(self) -> None:
        """Stop all stimulation now (safe to call twice, and on a closed device). In a
        :class:`~emsmpc.devices.backend.StimulatorBase` backend nothing is sent after it
        until ``configure`` again."""
        ...

    def close(self) -> None:
        """Stop, then disconnect."""
        ...

    def __enter__(self) -> Stimulator: ...

    def __exit__(self, *exc: object) -> None: ...


__all__ = ["DeviceConfigError", "DeviceError", "SendResult", "Stimulator", "StimulatorConfig"]
