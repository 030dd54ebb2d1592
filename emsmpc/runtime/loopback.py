"""A stimulator without hardware: records every send (``emsmpc run --device sim``).

It implements :class:`emsmpc.devices.base.Stimulator` and re-checks each command
against the device profile's limits like a real backend (current, pulse width, charge
per phase; a command outside them is a DeviceError and is not recorded as sent).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emsmpc.controllers.base import Command
from emsmpc.devices.base import DeviceError, SendResult, StimulatorConfig
from emsmpc.models.muscle import DeviceProfile


@dataclass(frozen=True)
class Sent:
    """One recorded send: t (s, the caller's clock), u (nu,), current_ma, pulse_width_us
    (nu,)."""

    t: float
    u: np.ndarray
    current_ma: np.ndarray
    pulse_width_us: np.ndarray


class LoopbackStimulator:
    """Records sends; no current flows anywhere.

    Args:
        device: the profile whose limits every send is checked against.

    Attributes:
        sent: every accepted send, in order. stops: how many times :meth:`stop` ran.
        config: the last configuration. is_open: between open and close.
    """

    def __init__(self, device: DeviceProfile | None = None, name: str = "loopback") -> None:
        self.device = device or DeviceProfile()
        self.name = name
        self.sent: list[Sent] = []
        self.stops = 0
        self.config: StimulatorConfig | None = None
        self.is_open = False

    def open(self) -> None:
        self.is_open = True

    def configure(self, config: StimulatorConfig) -> None:
        if not self.is_open:
            raise DeviceError(f"{self.name}: configure before open")
        if len(config.groups) != len(config.channels) or len(set(config.channels)) != len(
                config.channels):
            raise DeviceError(f"{self.name}: groups {config.groups} and channels "
                              f"{config.channels} must pair up, channels without repeats")
        if not 0 < config.frequency_hz <= self.device.max_frequency_hz:
            raise DeviceError(f"{self.name}: frequency {config.frequency_hz!r} Hz must be in "
                              f"(0, {self.device.max_frequency_hz}]")
        self.config = config

    def send(self, command: Command, t: float) -> SendResult:
        if self.config is None:
            raise DeviceError(f"{self.name}: send before configure")
        d = self.device
        cur = np.asarray(command.current_ma, dtype=float).ravel()
        pw = np.asarray(command.pulse_width_us, dtype=float).ravel()
        n = len(self.config.groups)
        if cur.shape != (n,) or pw.shape != (n,):
            raise DeviceError(f"{self.name}: command for {cur.size} channels, configured {n}")
        charge = cur * pw * 1e-3
        top = d.max_current_ma * d.max_pulse_width_us * 1e-3
        bad = (~np.isfinite(cur) | ~np.isfinite(pw) | (cur < 0) | (pw < 0)
               | (cur > d.max_current_ma) | (pw > d.max_pulse_width_us) | (charge > top))
        if bad.any():
            k = int(np.argmax(bad))
            raise DeviceError(f"{self.name}: refused channel {self.config.channels[k]}: "
                              f"{cur[k]!r} mA, {pw[k]!r} us outside {d.max_current_ma} mA, "
                              f"{d.max_pulse_width_us} us, {top} uC")
        self.sent.append(Sent(float(t), np.array(command.u, dtype=float), cur, pw))
        return SendResult(t=float(t), current_ma=tuple(cur.tolist()),
                          pulse_width_us=tuple(pw.tolist()))

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        self.stop()
        self.is_open = False

    def __enter__(self) -> LoopbackStimulator:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["LoopbackStimulator", "Sent"]
