"""The delay between a command and its torque, and the prediction through it.

A command c_j sent at t_j = j dt acts on the plant over [t_j + tau, t_{j+1} + tau), tau
the delay (electromechanical delay plus the loop's latency, :data:`Problem.delay_s`).
With tau = (n + f) dt, n whole samples and 0 <= f < 1:

* over the sample [t_{k-1}, t_k) the plant felt c_{k-n-2} for its first f dt and then
  c_{k-n-1} (what an estimator must be driven with: :func:`applied_over_last_sample`);
* at t_k the commands already sent but not yet acting are c_{k-n-1} (for f dt, when
  f > 0) and c_{k-n}, ..., c_{k-1} (one sample each): they decide the state at
  t_k + tau whatever the controller does now. :class:`DelayPredictor` integrates the
  model through them, so the horizon starts at t_k + tau from that predicted state and
  its first control is the command sent now.

The predictor is explicit RK4 with the estimator's substeps per sample (fewer for the
fractional part, never coarser), one CasADi Function built once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from emsmpc.codegen import BufferedFunction, compiled
from emsmpc.models.leg import LegModel
from emsmpc.ocp.integrators import rk4, rk4_step


def delay_split(delay_s: float, dt: float) -> tuple[int, float]:
    """(n, f): delay_s = (n + f) dt with n whole and 0 <= f < 1 (f snapped to 0 within
    1e-9 of a whole number of samples)."""
    ratio = delay_s / dt
    n = math.floor(ratio + 1e-9)
    f = ratio - n
    return n, (0.0 if abs(f) < 1e-9 else float(f))


def piecewise_rk4(model: LegModel, durations: Sequence[float], h_max: float) -> ca.Function:
    """MX Function ``(x, U (nu, len(durations)), p) -> x_end``: RK4 through successive
    intervals of the given durations (s), column i of U held over interval i, each
    interval in steps of at most h_max (s)."""
    x = ca.MX.sym("x", model.nx)
    U = ca.MX.sym("U", model.nu, len(durations))
    p = ca.MX.sym("p", model.np_)
    xk = x
    steps: dict[float, ca.Function] = {}  # one single-step SX Function per step size
    for i, d in enumerate(durations):
        n = max(1, math.ceil(d / h_max - 1e-9))
        h = d / n
        if h not in steps:
            steps[h] = rk4(model, h, 1)
        for _ in range(n):
            xk = steps[h](xk, U[:, i], p)
    return ca.Function("delay_prediction", [x, U, p], [xk], ["x", "U", "p"], ["x_end"])


def segment_rk4(model: LegModel, n_segments: int, steps: int) -> ca.Function:
    """MX Function ``(x, U (nu, n), d (n,), p) -> x_end``: column i of U held for d[i] s
    (>= 0, an input: the split of a delay can change at run time), in ``steps`` RK4 steps
    of d[i] / steps each; a segment of duration 0 changes nothing."""
    x = ca.MX.sym("x", model.nx)
    U = ca.MX.sym("U", model.nu, n_segments)
    d = ca.MX.sym("d", n_segments)
    p = ca.MX.sym("p", model.np_)
    step = rk4_step(model)
    xk = x
    for i in range(n_segments):
        for _ in range(steps):
            xk = step(xk, U[:, i], p, d[i] / steps)
    return ca.Function("segment_prediction", [x, U, d, p], [xk], ["x", "U", "d", "p"],
                       ["x_end"])


def in_flight_durations(delay_s: float, dt: float, n_segments: int) -> np.ndarray:
    """(n_segments,) s: how long each command in flight at a delay acts before t + tau,
    oldest first as :func:`in_flight` lists them, padded with zeros in front."""
    whole, fraction = delay_split(delay_s, dt)
    durations = ([fraction * dt] if fraction > 0 else []) + [dt] * whole
    if len(durations) > n_segments:
        raise ValueError(f"a delay of {delay_s:g} s needs {len(durations)} segments, "
                         f"the predictor has {n_segments}")
    return np.concatenate([np.zeros(n_segments - len(durations)), durations])


class DelayPredictor:
    """x(t_k + tau) from x(t_k) and the commands in flight (module docstring).

    Args:
        model: the prediction model (its controls are stimulation intensities u).
        dt: s, sample time.
        delay_s: s, tau.
        substeps: RK4 steps per sample (the estimator's; stability on stiff models).
        max_delay_s: s, when given (>= delay_s): predict through any delay up to it,
            given per call (an online delay estimate); every in-flight segment then
            takes ``substeps`` steps whatever its length.

    Attributes:
        whole, fraction: tau = (whole + fraction) dt.
        status: how the prediction runs (generated C "compiled"/"cached", or why not).
        n_in_flight: how many commands are in flight at a sample (whole, plus one when
            fraction > 0).
    """

    def __init__(self, model: LegModel, dt: float, delay_s: float, substeps: int,
                 max_delay_s: float | None = None) -> None:
        self.model, self.dt, self.delay_s = model, float(dt), float(delay_s)
        self.whole, self.fraction = delay_split(delay_s, dt)
        durations = ([self.fraction * dt] if self.fraction > 0 else []) + [dt] * self.whole
        self.n_in_flight = len(durations)
        self.function: ca.Function | None = None
        self.status = "no delay"
        self.max_delay_s = max_delay_s
        if max_delay_s is not None:
            if max_delay_s < delay_s:
                raise ValueError(f"max_delay_s {max_delay_s:g} s < delay_s {delay_s:g} s")
            self.n_segments = delay_split(max_delay_s, dt)[0] + 1
            c = compiled(segment_rk4(model, self.n_segments, substeps))
            self.function, self.status = c.function, c.status
            self._call = BufferedFunction(self.function)
        elif durations:
            # Generated C (cached; L5, 100 ms: 7.6 ms per call in the VM, ~2 ms in C).
            c = compiled(piecewise_rk4(model, durations, dt / substeps))
            self.function, self.status = c.function, c.status
            self._call = BufferedFunction(self.function)

    def __call__(self, x: np.ndarray, in_flight: np.ndarray, p: np.ndarray,
                 delay_s: float | None = None) -> np.ndarray:
        """x at t_k + tau; in_flight (n_in_flight, nu), oldest first (as
        :func:`in_flight` gives them for the delay); ``delay_s`` (s, <= max_delay_s)
        replaces tau on a predictor built with ``max_delay_s``."""
        if self.max_delay_s is not None:
            tau = self.delay_s if delay_s is None else float(delay_s)
            d = in_flight_durations(tau, self.dt, self.n_segments)
            rows = np.asarray(in_flight, dtype=float).reshape(-1, self.model.nu)
            U = np.zeros((self.n_segments, self.model.nu))
            if rows.shape[0]:
                U[-rows.shape[0]:] = rows
            return self._call(x, U.T, d, p)[0].copy()
        if delay_s is not None and abs(delay_s - self.delay_s) > 1e-12:
            raise ValueError("this predictor was built for one delay; give max_delay_s")
        if self.function is None:
            return np.asarray(x, dtype=float).copy()
        U = np.asarray(in_flight, dtype=float).reshape(self.n_in_flight, self.model.nu).T
        return self._call(x, U, p)[0].copy()


def applied_over_last_sample(history: Sequence[np.ndarray], whole: int, fraction: float
                             ) -> np.ndarray:
    """(2, nu) the commands the plant felt over [t_{k-1}, t_k): rows (c_{k-n-2} for the
    first f dt, c_{k-n-1} for the rest), from ``history`` of sent commands, newest last
    (history[-1] = c_{k-1}); commands before the first are zero."""
    def sent(back: int) -> np.ndarray:  # c_{k-back}
        return history[-back] if back <= len(history) else np.zeros_like(history[-1])

    return np.array([sent(whole + 2), sent(whole + 1)])


def in_flight(history: Sequence[np.ndarray], whole: int, fraction: float) -> np.ndarray:
    """(n_in_flight, nu) the commands sent but not yet acting at t_k, oldest first:
    c_{k-n-1} (when f > 0), c_{k-n}, ..., c_{k-1}."""
    first = whole + (1 if fraction > 0 else 0)
    rows = [history[-b] if b <= len(history) else np.zeros_like(history[-1])
            for b in range(first, 0, -1)]
    return np.array(rows).reshape(first, -1)


__all__ = ["DelayPredictor", "applied_over_last_sample", "delay_split", "in_flight",
           "in_flight_durations", "piecewise_rk4", "segment_rk4"]
