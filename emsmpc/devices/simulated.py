"""SimulatedStimulator: a stimulator without hardware, for tests and hardware-free runs.

It records every accepted send (:class:`SendRecord`: the caller's time stamp, the wall
clock, the device units), every stop and every configure, applies a latency (slept, or
only reported when ``sleep=False``, for a virtual clock), and fails on demand
(:meth:`SimulatedStimulator.inject`): after N more accepted sends the next one raises a
DeviceError for a ``"nack"`` (once), a ``"timeout"`` (once, after the latency) or a
``"disconnect"`` (that send and every later operation fail; stop cannot reach it). The
limit checks are those of :class:`~emsmpc.devices.backend.StimulatorBase`, so the records
are exactly what a device would have received.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from emsmpc.controllers.safety import SafetyLimits
from emsmpc.devices.backend import StimulatorBase
from emsmpc.devices.base import DeviceError, SendResult, StimulatorConfig
from emsmpc.models.muscle import DeviceProfile

__all__ = ["FAILURES", "SendRecord", "SimulatedStimulator"]

#: The failures :meth:`SimulatedStimulator.inject` knows.
FAILURES = ("nack", "timeout", "disconnect")


@dataclass(frozen=True)
class SendRecord:
    """One accepted send.

    Attributes:
        t: s, the caller's time stamp.
        wall_s: s, ``time.perf_counter()`` when the device took it.
        current_ma, pulse_width_us: (nu,) what was delivered, in device units.
    """

    t: float
    wall_s: float
    current_ma: tuple[float, ...]
    pulse_width_us: tuple[float, ...]


class SimulatedStimulator(StimulatorBase):
    """A recording stimulator (module docstring).

    Args:
        profile, limits, max_channels: as :class:`StimulatorBase`.
        latency_s: s, >= 0, from the send to the (simulated) acknowledgement.
        sleep: True: the send sleeps latency_s; False: it is only reported (virtual clock).
        history: keep only the last ``history`` records and events (a long session's
            memory stays flat; ``sends`` still counts them all); None: all (lists).

    Attributes:
        records: the accepted sends, in order.
        stop_times: s, ``time.perf_counter()`` of every stop on an open device.
        configs: every StimulatorConfig applied.
        events: ("open" | "configure" | "send" | "stop" | "close" | failure, perf_counter s).
        connected: False after an injected disconnect.
    """

    name = "simulated stimulator"

    def __init__(
        self,
        profile: DeviceProfile | None = None,
        limits: SafetyLimits | None = None,
        max_channels: int = 8,
        latency_s: float = 0.0,
        sleep: bool = True,
        history: int | None = None,
    ) -> None:
        super().__init__(profile, limits, max_channels)
        if not (isinstance(latency_s, (int, float)) and 0.0 <= latency_s < float("inf")):
            raise DeviceError(
                f"{self.name}: latency_s must be a finite number >= 0, got {latency_s!r}"
            )
        self.latency_s = float(latency_s)
        self.sleep = bool(sleep)
        if history is not None and (isinstance(history, bool) or not isinstance(history, int)
                                    or history < 1):
            raise DeviceError(f"{self.name}: history must be an integer >= 1 or None, got "
                              f"{history!r}")
        keep = (lambda: []) if history is None else (lambda: deque(maxlen=history))
        self.records: list[SendRecord] | deque[SendRecord] = keep()
        self.stop_times: list[float] = []
        self.configs: list[StimulatorConfig] = []
        self.events: list[tuple[str, float]] | deque[tuple[str, float]] = keep()
        self.connected = True
        self._failure: tuple[str, int] | None = None

    def inject(self, failure: str, after: int = 0) -> None:
        """Fail the send that follows ``after`` more accepted sends (see module docstring)."""
        if failure not in FAILURES:
            raise DeviceError(
                f"{self.name}: failure must be one of {list(FAILURES)}, got {failure!r}"
            )
        if isinstance(after, bool) or not isinstance(after, int) or after < 0:
            raise DeviceError(f"{self.name}: after must be an integer >= 0, got {after!r}")
        self._failure = (failure, after)

    @property
    def stimulating(self) -> bool:
        """Whether the last thing the device received leaves current flowing."""
        last = next((e for e, _ in reversed(self.events) if e in ("send", "stop")), "stop")
        return last == "send" and bool(np.any(np.array(self.records[-1].current_ma) > 0))

    def _event(self, what: str) -> None:
        self.events.append((what, time.perf_counter()))

    def _check_connected(self, what: str) -> None:
        if not self.connected:
            raise DeviceError(f"{self.name}: {what}: the device is disconnected")

    def _open(self) -> None:
        self.connected = True
        self._event("open")

    def _configure(self, config: StimulatorConfig) -> None:
        self._check_connected("configure")
        self.configs.append(config)
        self._event("configure")

    def _send(self, current_ma: np.ndarray, pulse_width_us: np.ndarray, t: float) -> SendResult:
        self._check_connected("send")
        if self._failure is not None:
            kind, left = self._failure
            if left > 0:
                self._failure = (kind, left - 1)
            else:
                self._failure = None
                self._event(kind)
                if kind == "disconnect":
                    self.connected = False
                    raise DeviceError(f"{self.name}: send at t={t!r} s: the device is gone "
                                      f"(injected disconnect)")
                if kind == "timeout":
                    if self.sleep and self.latency_s:
                        time.sleep(self.latency_s)
                    raise DeviceError(f"{self.name}: send at t={t!r} s: no acknowledgement "
                                      f"(injected timeout)")
                raise DeviceError(f"{self.name}: send at t={t!r} s: the device answered NACK "
                                  f"(injected)")
        if self.sleep and self.latency_s:
            time.sleep(self.latency_s)
        record = SendRecord(
            t=float(t),
            wall_s=time.perf_counter(),
            current_ma=tuple(float(c) for c in current_ma),
            pulse_width_us=tuple(float(w) for w in pulse_width_us),
        )
        self.records.append(record)
        self._event("send")
        return SendResult(
            t=float(t),
            current_ma=record.current_ma,
            pulse_width_us=record.pulse_width_us,
            latency_s=self.latency_s,
            acknowledged=True,
        )

    def _stop(self) -> None:
        self.stop_times.append(time.perf_counter())
        self._event("stop")
        self._check_connected("stop")

    def _close(self) -> None:
        self._event("close")
