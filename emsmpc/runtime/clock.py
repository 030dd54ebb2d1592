"""Clocks for the real-time runner: absolute deadlines, real or virtual time.

    clock = MonotonicClock()            # time.perf_counter, time.sleep to the deadline
    clock = VirtualClock()              # time jumps to each deadline: 60 s in a moment

The runner computes its deadlines as t0 + k dt from the clock's own time and sleeps
*until* each one (never *for* a period), so lateness in one step does not shift the
later ones: no drift.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

from emsmpc.errors import ConfigError


@runtime_checkable
class Clock(Protocol):
    """A time source the runner sleeps on (s, arbitrary origin, never going back)."""

    def now(self) -> float:
        """s, the current time."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return at (or, if already past, at once after) time t (s)."""
        ...


class MonotonicClock:
    """Real time: ``time.perf_counter`` and ``time.sleep`` to absolute deadlines.

    ``sleep_until`` sleeps to ``spin_s`` before the deadline and then polls, so the
    wake-up error is the polling granularity rather than the scheduler's sleep overshoot
    (spin_s = 0: plain sleep).
    """

    def __init__(self, spin_s: float = 0.0005) -> None:
        if not spin_s >= 0:
            raise ConfigError(f"spin_s must be a number >= 0 s, got {spin_s!r}")
        self.spin_s = float(spin_s)

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> None:
        while True:
            left = t - time.perf_counter()
            if left <= 0:
                return
            if left > self.spin_s:
                time.sleep(left - self.spin_s)
            # else: poll (the last fraction of a millisecond)


class VirtualClock:
    """Simulated time: ``sleep_until`` jumps to the deadline at once; ``advance`` lets a
    test spend time (a slow controller, a late device). Starts at ``t0`` s.

    Attributes:
        sleeps: the deadlines it was asked to sleep until, in order (for tests).
    """

    def __init__(self, t0: float = 0.0) -> None:
        self._t = float(t0)
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        self.sleeps.append(float(t))
        if t > self._t:
            self._t = float(t)

    def advance(self, dt: float) -> None:
        """Let dt (s, >= 0) pass, as a computation would."""
        if not dt >= 0:
            raise ConfigError(f"a virtual clock only goes forward, got dt={dt!r} s")
        self._t += float(dt)


__all__ = ["Clock", "MonotonicClock", "VirtualClock"]
