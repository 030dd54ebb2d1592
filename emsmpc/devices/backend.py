"""StimulatorBase: what every backend shares (the state machine, the context, the
per-send limit check).

A backend subclasses :class:`StimulatorBase` and implements the hooks ``_open``,
``_configure``, ``_send`` (device units in, a SendResult out), ``_stop`` and ``_close``.
The base class owns the rules, so they hold in every backend by construction:

- The device is in one :class:`DeviceState`::

      CLOSED --open()--> OPEN --configure()--> CONFIGURED --send()--> STIMULATING
                                                   ^                      |
                                                   |                  stop(), a failed
                                               configure()            send, a backend's
                                                   |                  own guard
                                                   +------- STOPPED <-----+

  ``close()`` returns to CLOSED from anywhere (stopping first). CONFIGURED is armed
  with no current; STIMULATING is from the first update sent after a configure.
- **Stopped means stopped.** Once a Stop has been *attempted* (acknowledged or not;
  by :meth:`~StimulatorBase.stop`, by the base class after a failed send, or by a
  backend's own guard through :meth:`~StimulatorBase._halt`), every later
  :meth:`~StimulatorBase.send` raises DeviceError ("stopped at t=...: configure again
  to restart; nothing sent") and the hook ``_send`` is never called: no byte leaves.
  ``configure()`` again is the only deliberate restart. The state turns STOPPED
  *before* the Stop frame is attempted, so a Stop whose answer was lost, or that
  raised, still blocks every later update.
- :meth:`~StimulatorBase.send` refuses (DeviceError, nothing sent) before
  ``configure``, after ``close``, and any Command that
  :func:`~emsmpc.devices.limits.check_command` refuses; the hook only ever sees device
  units within the profile's limits.
- A DeviceError from the hook (NACK, timeout, lost connection) stops the device (a
  best-effort Stop) before it propagates.
- ``with stimulator:`` opens; on any exit (normal, exception, KeyboardInterrupt,
  SystemExit from a SIGTERM handler) it stops stimulation, then closes. An error while
  stopping or closing never hides the exception that ended the block.
- :meth:`~StimulatorBase.stop` never raises, is safe to call twice (each call sends
  Stop again: the device may have missed the first) and on a closed device.

Every transition holds one re-entrant lock (``_lock``), which a backend's own threads
(RehaStim2's stall guard) take too, so a send and a stop never interleave.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np

from emsmpc.controllers.base import Command
from emsmpc.controllers.safety import SafetyLimits
from emsmpc.devices.base import DeviceError, SendResult, StimulatorConfig
from emsmpc.devices.limits import DEFAULT_MAX_CHANNELS, check_command, validate_config
from emsmpc.models.muscle import DeviceProfile

__all__ = ["DeviceState", "StateListener", "StimulatorBase", "StopRecord"]


class DeviceState(str, Enum):
    """Where a stimulator is in its life (module docstring)."""

    CLOSED = "closed"
    OPEN = "open"
    CONFIGURED = "configured"
    STIMULATING = "stimulating"
    STOPPED = "stopped"


@dataclass(frozen=True)
class StopRecord:
    """Why and when a device was stopped (the first Stop since the last configure).

    Attributes:
        reason: what stopped it ("stop() called", "send at t=1.24 s failed: ...",
            "stall guard: ...", "guardian: heartbeat missed ...").
        t: s, the caller's clock at the stop: the failed send's t, the t given to
            :meth:`StimulatorBase.stop`, the last send's t plus the time since (a
            backend's guard), else the last send's t; None before any send.
        wall_s: s, ``time.perf_counter()`` when the Stop was attempted.
        acknowledged: whether the hook's Stop returned without error (the device
            confirmed it); None while it is being sent.
        error: the hook's error when it raised, else None.
    """

    reason: str
    t: float | None
    wall_s: float
    acknowledged: bool | None = None
    error: str | None = None

    def as_dict(self) -> dict[str, object]:
        """The fields as a JSON-able dict."""
        return dataclasses.asdict(self)


#: Called on every state change: (old state, new state, why).
StateListener = Callable[[DeviceState, DeviceState, str], None]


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
        sends: number of commands the device accepted.
        stops: number of Stops attempted on an open device.
        on_state: a :data:`StateListener` called on every state change (under the
            lock, possibly from a backend's thread; its exceptions are ignored), or None.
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
        self.sends = 0
        self.stops = 0
        self.on_state: StateListener | None = None
        self._lock = threading.RLock()
        self._state = DeviceState.CLOSED
        self._stopped: StopRecord | None = None
        self._last_attempt: StopRecord | None = None
        self._last_t: float | None = None
        self._last_send_wall = 0.0

    # ------------------------------------------------------------------ the state

    @property
    def state(self) -> DeviceState:
        """The current :class:`DeviceState` (read-only)."""
        return self._state

    @property
    def is_open(self) -> bool:
        """Between a successful :meth:`open` and :meth:`close`."""
        return self._state is not DeviceState.CLOSED

    @property
    def stop_record(self) -> StopRecord | None:
        """Why and when the device was stopped, while STOPPED (else None)."""
        return self._stopped if self._state is DeviceState.STOPPED else None

    @property
    def last_stop_attempt(self) -> StopRecord | None:
        """The latest Stop attempted on this device, whatever the state (its reason is the
        one given to that call, its ``acknowledged`` that call's outcome), or None."""
        return self._last_attempt

    @property
    def stop_reason(self) -> str | None:
        """The reason text of :attr:`stop_record`, or None."""
        rec = self.stop_record
        return None if rec is None else rec.reason

    def _set_state(self, new: DeviceState, why: str) -> None:
        old = self._state
        if new is old:
            return
        self._state = new
        listener = self.on_state
        if listener is not None:
            try:
                listener(old, new, why)
            except Exception:  # a listener (a log) must never change what the device does
                pass

    def _stopped_message(self) -> str:
        rec = self._stopped
        reason = rec.reason if rec is not None else "stopped"
        when = "before any update" if rec is None or rec.t is None else f"at t={rec.t:.3f} s"
        return (f"{self.name}: stopped {when} ({reason}): configure again to restart; "
                f"nothing sent")

    # ------------------------------------------------------------------ the protocol

    def open(self) -> None:
        """Connect and check that the device answers (DeviceError if not): CLOSED -> OPEN;
        nothing on an open device."""
        with self._lock:
            if self._state is not DeviceState.CLOSED:
                return
            self._open()
            self._stopped = None
            self._last_t = None
            self._set_state(DeviceState.OPEN, "opened")

    def configure(self, config: StimulatorConfig) -> None:
        """Validate ``config`` against the profile, then set up the device (no current):
        OPEN, CONFIGURED or STOPPED -> CONFIGURED. The only way to restart after a stop.

        Raises:
            DeviceConfigError: the config does not fit the profile or the device.
            DeviceError: not open, stimulating (stop first), or the device refused; the
                state is then unchanged (a STOPPED device stays stopped).
        """
        validate_config(config, self.profile, self.max_channels, self.name)
        with self._lock:
            self._require_open("configure")
            if self._state is DeviceState.STIMULATING:
                raise DeviceError(f"{self.name}: configure while stimulating: stop first; "
                                  f"nothing sent")
            self._configure(config)
            self.config = config
            self._stopped = None
            self._set_state(DeviceState.CONFIGURED, "configured")

    def send(self, command: Command, t: float) -> SendResult:
        """Re-check ``command`` against the limits and send it; t: s, the caller's clock.
        CONFIGURED or STIMULATING -> STIMULATING.

        Raises:
            DeviceError: refused (nothing sent: not open, not configured, stopped, or
                outside the limits), or the device failed (then it was stopped).
        """
        with self._lock:
            self._require_open("send")
            if self._state is DeviceState.STOPPED:
                raise DeviceError(self._stopped_message())
            if self.config is None or self._state is DeviceState.OPEN:
                raise DeviceError(f"{self.name}: send before configure; nothing sent")
            current, width, _ = check_command(
                command, self.profile, len(self.config.groups), self.config, self.limits,
                self.name,
            )
            if self._state is DeviceState.CONFIGURED:
                self._last_send_wall = time.perf_counter()
                self._set_state(DeviceState.STIMULATING, f"first update at t={float(t):.3f} s")
            try:
                result = self._send_command(command, current, width, t)
            except DeviceError as exc:
                self._halt(f"send at t={float(t):.3f} s failed: {exc}", float(t))
                raise
            self.sends += 1
            self._last_t = float(t)
            self._last_send_wall = time.perf_counter()
            return result

    def stop(self, reason: str | None = None, t: float | None = None) -> None:
        """Stop all stimulation now: the state turns STOPPED, then Stop is sent. Never
        raises (a device that cannot be reached cannot be stopped from here: its own
        watchdog must). Each call sends Stop again; the first one's reason is kept.

        Args:
            reason: why, for :attr:`stop_reason` and the messages; default "stop() called".
            t: s, the caller's clock now; default the last send's t.
        """
        self._halt(reason or "stop() called", t)

    def close(self) -> None:
        """Stop, then disconnect (safe to call twice): any state -> CLOSED."""
        with self._lock:
            if self._state is DeviceState.CLOSED:
                return
            try:
                self._halt("closed", None)
            finally:
                self.config = None
                self._set_state(DeviceState.CLOSED, "closed")
        self._close()

    def __enter__(self) -> StimulatorBase:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop("the with block ended" if exc[0] is None
                      else f"the with block raised {getattr(exc[0], '__name__', exc[0])}")
        finally:
            try:
                self.close()
            except Exception:  # never hide the exception that ended the block
                if exc[0] is None:
                    raise

    # ------------------------------------------------------------------ for backends

    def _halt(self, reason: str, t: float | None) -> None:
        """Turn STOPPED (recording why, unless already stopped), then attempt the hook's
        Stop; never raises an Exception. For a backend's own guard thread too: it may
        hold ``_lock`` already (the lock is re-entrant)."""
        with self._lock:
            if self._state is DeviceState.CLOSED:
                return
            self.stops += 1
            first = self._state is not DeviceState.STOPPED or self._stopped is None
            if first:
                when = t if t is not None else self._last_t
                self._stopped = StopRecord(reason=reason, t=when, wall_s=time.perf_counter())
                self._set_state(DeviceState.STOPPED, reason)
            attempt = StopRecord(reason=reason, t=t if t is not None else self._last_t,
                                 wall_s=time.perf_counter())
            self._last_attempt = attempt
            error: str | None = None
            try:
                self._stop()
            except Exception as exc:  # stop must not raise; the device's watchdog backs it
                error = f"{type(exc).__name__}: {exc}"
            self._last_attempt = dataclasses.replace(attempt, acknowledged=error is None,
                                                     error=error)
            if self._stopped is not None and (first or self._stopped.acknowledged is not True):
                self._stopped = dataclasses.replace(self._stopped, acknowledged=error is None,
                                                    error=error)

    def _send_command(self, command: Command, current_ma: np.ndarray,
                      pulse_width_us: np.ndarray, t: float) -> SendResult:
        """Deliver one checked command; the default calls ``_send`` with the device units.
        A backend that needs the Command itself (the guardian's client forwards u)
        overrides this instead."""
        return self._send(current_ma, pulse_width_us, t)

    def _seconds_since_send(self) -> float:
        """s since the last accepted send (or since the first update started)."""
        return time.perf_counter() - self._last_send_wall

    def _require_open(self, what: str) -> None:
        if self._state is DeviceState.CLOSED:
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
