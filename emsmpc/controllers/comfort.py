"""Stimulation a person can bear: no twitching on and off at the recruitment threshold.

Below its recruitment threshold u_thr a channel recruits nothing; each crossing of the
threshold is a felt twitch. An optimiser that corrects small errors sends small
requests, and small requests cross the threshold every few samples (measured on K1 at
rest: 3-5 switches per second per channel). :class:`ThresholdHysteresis` sits between
the plan and the safety limiter, per channel:

* OFF: the output is 0 (a request below the threshold does nothing in the muscle
  anyway); the channel turns ON when the request reaches u_thr + ``on_margin`` and it has
  been OFF for at least ``min_off_s``;
* ON: the output is the request, but never below u_thr (the channel stays at the edge
  of recruitment, no twitch); it turns OFF when the request has stayed below
  u_thr - ``off_margin`` for ``min_off_request_s`` and it has been ON for at least
  ``min_on_s``.

With dwell times T_on and T_off a channel switches at most 2 / (T_on + T_off) times per
second. The output still passes the safety limiter, which has the last word.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emsmpc.checks import non_negative


@dataclass(frozen=True)
class ComfortSettings:
    """The hysteresis of :class:`ThresholdHysteresis` (intensities in [0, 1], times s)."""

    on_margin: float = 0.02
    off_margin: float = 0.02
    min_on_s: float = 1.0
    min_off_s: float = 1.0
    min_off_request_s: float = 0.2

    def __post_init__(self) -> None:
        for name, unit in (("on_margin", ""), ("off_margin", ""), ("min_on_s", "s"),
                           ("min_off_s", "s"), ("min_off_request_s", "s")):
            object.__setattr__(self, name, non_negative(getattr(self, name), name, unit))


class ThresholdHysteresis:
    """Per-channel on/off state with dwell times around the recruitment thresholds.

    Args:
        thresholds: (nu,) u_thr per channel.
        dt: s, sample time.
        settings: the margins and dwell times.
    """

    def __init__(self, thresholds: np.ndarray, dt: float,
                 settings: ComfortSettings | None = None) -> None:
        self.thr = np.asarray(thresholds, dtype=float)
        self.dt = float(dt)
        self.settings = settings or ComfortSettings()
        self.reset()

    def reset(self) -> None:
        n = self.thr.size
        self.on = np.zeros(n, dtype=bool)
        self._since = np.full(n, np.inf)  # s in the current state
        self._low = np.zeros(n)  # s the request has stayed below the off level

    def apply(self, u: np.ndarray) -> np.ndarray:
        """The output for requests u (nu,) this sample (advances the state by dt)."""
        s = self.settings
        u = np.asarray(u, dtype=float)
        self._since += self.dt
        below = u < self.thr - s.off_margin
        self._low = np.where(below, self._low + self.dt, 0.0)
        turn_on = ~self.on & (u >= self.thr + s.on_margin) & (self._since >= s.min_off_s)
        turn_off = (self.on & (self._low >= s.min_off_request_s)
                    & (self._since >= s.min_on_s))
        changed = turn_on | turn_off
        self.on = np.where(changed, ~self.on, self.on)
        self._since = np.where(changed, 0.0, self._since)
        return np.where(self.on, np.maximum(u, self.thr), 0.0)


__all__ = ["ComfortSettings", "ThresholdHysteresis"]
