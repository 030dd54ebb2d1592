"""Estimating the stimulation-to-torque delay online, from how the leg answers.

The delay a controller compensates is known only roughly (the electromechanical delay
varies between people and grows with fatigue). Over one sample the leg moves according
to the activations, and the activations follow the commands felt tau ago; so each
candidate delay tau_j predicts the next measurement differently, and the candidate that
predicts best is the delay the plant has.

:class:`OnlineDelayEstimator` keeps, for each of a grid of candidates around the
configured delay, the activations that candidate implies (integrated from the commands
it says the muscles felt: activation dynamics do not depend on the motion, so this needs
no measurement), and every sample

1. predicts the measurement from the estimator's last posterior (q, qd, disturbance),
   with the candidate's activations and the commands it says were felt over the sample
   (one mapped RK4 Function over all candidates, built once);
2. scores the prediction error by its sensor-noise-weighted square, with exponential
   forgetting over ``memory_s``;
3. reports the minimum of the scores, refined by a parabola through the best grid point
   and its neighbours, low-pass filtered so that the compensation changes smoothly.

It is a multiple-model (bank of one-step predictors) estimate of a single parameter;
the mechanical state is shared, so the cost is one model step per candidate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from emsmpc.checks import integer, non_negative, positive
from emsmpc.codegen import BufferedFunction, compiled
from emsmpc.errors import ConfigError
from emsmpc.models.leg import LegModel
from emsmpc.ocp.delay import applied_over_last_sample, delay_split, segment_rk4
from emsmpc.ocp.problems import MAX_DELAY_S


@dataclass(frozen=True)
class DelayEstimation:
    """How the delay is estimated online.

    Attributes:
        spread: the candidates run from (1 - spread) to (1 + spread) times the
            configured delay (in (0, 1)).
        candidates: how many (odd, >= 3).
        memory_s: s, forgetting time constant of the prediction scores.
        smoothing_s: s, time constant of the low-pass on the reported estimate.
        warmup_s: s, how long the configured delay is kept before the estimate is used.
    """

    spread: float = 0.4
    candidates: int = 9
    memory_s: float = 5.0
    smoothing_s: float = 0.5
    warmup_s: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.spread, int | float) and 0 < self.spread < 1):
            raise ConfigError(f"spread must be in (0, 1), got {self.spread!r}")
        n = integer(self.candidates, "candidates", low=3)
        if n % 2 == 0:
            raise ConfigError(f"candidates must be odd (the configured delay in the "
                              f"middle), got {n}")
        positive(self.memory_s, "memory_s", "s")
        non_negative(self.smoothing_s, "smoothing_s", "s")
        non_negative(self.warmup_s, "warmup_s", "s")


class OnlineDelayEstimator:
    """The bank of one-step predictors of the module docstring.

    Args:
        model: the controller's response model (its controls are intensities u).
        dt: s, sample time.
        delay_s: s, > 0, the configured delay (the middle candidate).
        substeps: RK4 steps per part of a sample (the estimator's).
        noise_std: (2 nq,) the sensor noise std of [q, qd] (rad, rad/s), the weights.
        settings: the grid and time constants.

    Attributes:
        candidates_s: (n,) s, the candidate delays.
        estimate_s: s, the current estimate.
        scores: (n,) the forgetting sums of the weighted squared prediction errors.
        max_history: how many sent commands :meth:`update` needs (newest last).
    """

    def __init__(self, model: LegModel, dt: float, delay_s: float, substeps: int,
                 noise_std: np.ndarray, settings: DelayEstimation | None = None) -> None:
        if not delay_s > 0:
            raise ConfigError(f"online delay estimation needs a configured delay > 0 s, "
                              f"got {delay_s!r}")
        self.model, self.dt, self.delay_s = model, float(dt), float(delay_s)
        self.settings = s = settings or DelayEstimation()
        self.candidates_s = np.clip(
            delay_s * np.linspace(1 - s.spread, 1 + s.spread, s.candidates), 0.0, MAX_DELAY_S)
        self._splits = [delay_split(c, dt) for c in self.candidates_s]
        self.max_history = max(w for w, _ in self._splits) + 2
        n = self.candidates_s.size
        self._durations = np.array([[f * dt, (1 - f) * dt] for _, f in self._splits]).T
        step = segment_rk4(model, 2, substeps)
        c = compiled(step.map(n))
        self.status = c.status
        self._call = BufferedFunction(c.function)
        self._w = 1.0 / np.asarray(noise_std, dtype=float) ** 2
        self._sl = model.slices()
        self._forget = math.exp(-dt / s.memory_s)
        self._smooth = 0.0 if s.smoothing_s == 0 else math.exp(-dt / s.smoothing_s)
        self._n = n
        self.reset(model.state())

    def reset(self, x0: np.ndarray) -> None:
        a0 = np.asarray(x0, dtype=float)[self._sl["a"]]
        self._a = np.tile(a0[:, None], (1, self._n))
        self.scores = np.zeros(self._n)
        self.estimate_s = self.delay_s
        self._time = 0.0

    def update(self, x_prev: np.ndarray, p_prev: np.ndarray, history: list[np.ndarray],
               y: np.ndarray | None) -> float:
        """One sample: x_prev (nx,) and p_prev (np,) the estimator's posterior and
        parameters at the last sample, ``history`` the commands sent (newest last, at
        least :attr:`max_history`), y (2 nq,) the measurement now (None: invalid, the
        candidates' activations advance, the scores do not). Returns the estimate, s."""
        m, n = self.model, self._n
        X = np.tile(np.asarray(x_prev, dtype=float)[:, None], (1, n))
        X[self._sl["a"]] = self._a
        U = np.hstack([applied_over_last_sample(history, w, f).T for w, f in self._splits])
        P = np.tile(np.asarray(p_prev, dtype=float)[:, None], (1, n))
        X_next = self._call(X, U, self._durations, P)[0].reshape((m.nx, n), order="F")
        self._a = np.clip(X_next[self._sl["a"]], 0.0, 1.0)
        self._time += self.dt
        if y is None or not np.all(np.isfinite(X_next)):
            return self.estimate_s
        nq = m.nq
        err = np.asarray(y, dtype=float)[:, None] - X_next[: 2 * nq]
        self.scores = self._forget * self.scores + self._w @ err**2
        if self._time < self.settings.warmup_s:
            return self.estimate_s
        target = self._minimum()
        self.estimate_s = self._smooth * self.estimate_s + (1 - self._smooth) * target
        return self.estimate_s

    def _minimum(self) -> float:
        """The delay at the scores' minimum: the best grid point, moved to the vertex of
        the parabola through it and its neighbours (when that opens upwards)."""
        j = int(np.argmin(self.scores))
        c = self.candidates_s
        if 0 < j < self._n - 1:
            s0, s1, s2 = self.scores[j - 1 : j + 2]
            curvature = s0 - 2 * s1 + s2
            if curvature > 0:
                shift = 0.5 * (s0 - s2) / curvature  # in grid steps, within [-0.5, 0.5]
                return float(c[j] + shift * (c[j + 1] - c[j]))
        return float(c[j])


__all__ = ["DelayEstimation", "OnlineDelayEstimator"]
