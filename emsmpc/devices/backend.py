"""StimulatorBase: what every backend shares (the context, the per-send limit check).

A backend subclasses :class:`StimulatorBase` and implements the hooks ``_open``,
``_configure``, ``_send`` (device units in, a SendResult out), ``_stop`` and ``_close``.
The base class owns the rules:

- :meth:`StimulatorBase.send` refuses (DeviceError, nothing sent) before ``configure``,
  after ``close``, and any Command that :func:`~emsmpc.devices.limits.check_command`
  refuses; the hook only ever sees device units within the profile's limits.
- A DeviceError from the hook (NACK, timeout, lost connection) triggers a best-effort
  :meth:`stop` before it propagates, so a failing device is told to stop.
- ``with stimulator:`` opens; on any exit (normal, exception, KeyboardInterrupt,
  SystemExit from a SIGTERM handler) it stops stimulation, then closes. An error while
  stopping or closing never hides the exception that ended the block.
- :meth:`stop` is safe to call twice and on a closed or never-opened device.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from emsmpc.controllers.base import Command
from emsmpc.controllers.safety import SafetyLimits
from emsmpc.devices.base import DeviceError, SendResult, StimulatorConfig
from emsmpc.devices.limits import DEFAULT_MAX_CHANNELS, check_command, validate_config
from emsmpc.models.muscle import DeviceProfile

__all__ = ["StimulatorBase"]


class StimulatorBase(ABC):
    """Base of the stimulator backends (module docstring).

    Args:
        profile: the DeviceProfile whose limits every send is checked against.
        limits: stricter device-unit limits (SafetyLimits' max_current_ma,
            max_pulse_width_us, max_charge_uc); None: the profile's maxima.
        max_channels: the device's channels (1..max_channels).

    Attributes:
        name: the backend's name, in messages.
        config: the StimulatorConfig after :meth:`configure`, else None.
        is_open: between a successful :meth:`open` and :meth:`close`.
        sends: number of commands the device accepted.
        stops: number of times :meth:`stop` ran on an open device.
    """

    name = "stimulator"

    def __init__(
        self,
        profile: DeviceProfile | None = None,
        limits: SafetyLimits | None = None,
        max_channels: int = DEFAULT_MAX_CHANNELS,
    ) -> None:
        self.profile = profile if profile is not None else DeviceProfile()
        self.limits = limits
        if limits is not None:
            limits.device_limits(self.profile)  # ConfigError if above the device maxima
        self.max_channels = max_channels
        self.config: StimulatorConfig | None = None
        self.is_open = False
        self.sends = 0
        self.stops = 0

    # ------------------------------------------------------------------ the protocol

    def open(self) -> None:
        """Connect and check that the device answers (DeviceError if not)."""
        if self.is_open:
            return
        self._open()
        self.is_open = True

    def configure(self, config: StimulatorConfig) -> None:
        """Validate ``config`` against the profile, then set up the device (no current)."""
        validate_config(config, self.profile, self.max_channels, self.name)
        self._require_open("configure")
        self._configure(config)
        self.config = config

    def send(self, command: Command, t: float) -> SendResult:
        """Re-check ``command`` against the limits and send it; t: s, the caller's clock.

        Raises:
            DeviceError: refused (nothing sent), or the device failed (then stopped).
        """
        self._require_open("send")
        if self.config is None:
            raise DeviceError(f"{self.name}: send before configure; nothing sent")
        current, width, _ = check_command(
            command, self.profile, len(self.config.groups), self.config, self.limits, self.name
        )
        try:
            result = self._send(current, width, t)
        except DeviceError:
            self.stop()
            raise
        self.sends += 1
        return result

    def stop(self) -> None:
        """Stop all stimulation now; never raises (a device that cannot be reached
        cannot be stopped from here: its own watchdog must)."""
        if not self.is_open:
            return
        self.stops += 1
        try:
            self._stop()
        except Exception:  # stop must not raise; the device's watchdog backs it
            pass

    def close(self) -> None:
        """Stop, then disconnect (safe to call twice)."""
        if not self.is_open:
            return
        try:
            self.stop()
        finally:
            self.is_open = False
            self.config = None
            self._close()

    def __enter__(self) -> StimulatorBase:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            try:
                self.close()
            except Exception:  # never hide the exception that ended the block
                if exc[0] is None:
                    raise

    # ------------------------------------------------------------------ helpers

    def _require_open(self, what: str) -> None:
        if not self.is_open:
            raise DeviceError(f"{self.name}: {what} on a device that is not open; nothing sent")

    # ------------------------------------------------------------------ hooks

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _configure(self, config: StimulatorConfig) -> None: ...

    @abstractmethod
    def _send(self, current_ma: np.ndarray, pulse_width_us: np.ndarray, t: float) -> SendResult:
        """Send device units already within the limits: (nu,) mA and (nu,) us."""

    @abstractmethod
    def _stop(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...
