"""Excitation -> activation as CEINMS models it.

Sources: CEINMS's documentation (``help/introduction/activationDynamics.rst``) and its
implementation (``lib/NMSmodel/Activation/ExponentialActivation.cpp``), after Lloyd &
Besier, J Biomech 36:765 (2003) and Buchanan et al., J Appl Biomech 20:367 (2004).

Neural activation, a second-order recursive filter of the excitation delayed by the
electromechanical delay d::

    u(t) = alpha e(t - d) - beta1 u(t - 1) - beta2 u(t - 2)
    beta1 = C1 + C2,  beta2 = C1 C2,  |C1| < 1,  |C2| < 1,  alpha - beta1 - beta2 = 1

(so the poles -C1, -C2 lie inside the unit circle and the gain at rest is 1; CEINMS
computes alpha = 1 + beta1 + beta2 from C1 and C2, and so does
:class:`ActivationParameters`). Activation, the non-linear shape of Lloyd & Besier::

    a = (exp(A u) - 1) / (exp(A) - 1),   A in (-3, 0)

CEINMS's calibration searches C1, C2 in [-0.95, -0.05] and A in [-2.999, -0.001]
(``help/manual/xsd/calibration.xsd.rst``; its subject example uses emDelay = 0.015 s).

The recursion's t - 1, t - 2 are samples, so C1 and C2 hold at one sampling rate:
``rate_hz``. The recursion runs on its own clock at that rate, whatever the EMG's rate:
grid point j reads the excitation at s_j = t0 + j / rate_hz (the first EMG sample at or
after s_j; t0 the first sample's time) and gives the activation at s_j + d. Like CEINMS,
the excitation is clipped to [0, 1] first. The filter is ``scipy.signal.lfilter`` with
b = [alpha], a = [1, beta1, beta2], its state carried across calls; it starts at rest
(u = 0) or at the steady state of a given excitation (CEINMS instead starts its third
sample from the mean of the first two).

Defaults (ours, to be calibrated per subject as CEINMS does): C1 = C2 = -exp(-1 /
(rate_hz tau)) with tau = 25 ms at 100 Hz (-0.670, a critically damped twitch of time
constant tau: :meth:`ActivationParameters.critically_damped`), A = -1, d = 15 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from emsmpc.checks import integer, number, positive
from emsmpc.errors import ConfigError

#: s, the default time constant of the critically damped activation twitch (ours).
DEFAULT_TWITCH_TAU_S = 0.025
#: Hz, the default rate of the activation recursion.
DEFAULT_ACTIVATION_RATE_HZ = 100.0
#: Tolerance (s) for an EMG sample time to count as at or after a grid time.
_TIME_TOLERANCE_S = 1e-9


def _default_c(tau_s: float = DEFAULT_TWITCH_TAU_S,
               rate_hz: float = DEFAULT_ACTIVATION_RATE_HZ) -> float:
    return -math.exp(-1.0 / (rate_hz * tau_s))


@dataclass(frozen=True)
class ActivationParameters:
    """CEINMS's activation model of one muscle (module docstring).

    Attributes:
        c1, c2: the recursion's C1, C2 at ``rate_hz``, each in (-1, 1).
        shape_factor: A, in (-3, 0).
        delay_s: d, s, the electromechanical delay, in [0, 1].
        rate_hz: Hz, the rate the recursion runs at (C1, C2 hold at it), in (0, 10000].
    """

    c1: float = _default_c()
    c2: float = _default_c()
    shape_factor: float = -1.0
    delay_s: float = 0.015
    rate_hz: float = DEFAULT_ACTIVATION_RATE_HZ

    def __post_init__(self) -> None:
        for name in ("c1", "c2"):
            number(getattr(self, name), f"activation.{name}", low=-1.0, high=1.0,
                   high_open=True, note=" (|C| < 1: a stable recursion, CEINMS)")
        number(self.shape_factor, "activation.shape_factor", low=-3.0, high=0.0,
               high_open=True, note=" (A of Lloyd & Besier 2003, CEINMS)")
        number(self.delay_s, "activation.delay_s", "s", low=0.0, low_open=False, high=1.0)
        positive(self.rate_hz, "activation.rate_hz", "Hz", upper=10000.0)

    @classmethod
    def critically_damped(
        cls,
        tau_s: float = DEFAULT_TWITCH_TAU_S,
        rate_hz: float = DEFAULT_ACTIVATION_RATE_HZ,
        shape_factor: float = -1.0,
        delay_s: float = 0.015,
    ) -> ActivationParameters:
        """C1 = C2 = -exp(-1 / (rate_hz tau_s)): a double pole at exp(-dt / tau), the
        backward-difference form of a critically damped twitch of time constant tau_s."""
        tau = positive(tau_s, "tau_s", "s")
        rate = positive(rate_hz, "activation.rate_hz", "Hz", upper=10000.0)
        c = -math.exp(-1.0 / (rate * tau))
        return cls(c, c, shape_factor, delay_s, rate)

    @property
    def beta1(self) -> float:
        """C1 + C2."""
        return self.c1 + self.c2

    @property
    def beta2(self) -> float:
        """C1 C2."""
        return self.c1 * self.c2

    @property
    def alpha(self) -> float:
        """1 + beta1 + beta2 (unit gain at rest)."""
        return 1.0 + self.beta1 + self.beta2

    def filter_coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """(b, a) of the recursion for ``scipy.signal.lfilter``: b = [alpha],
        a = [1, beta1, beta2]."""
        return np.array([self.alpha]), np.array([1.0, self.beta1, self.beta2])


def activation_shape(u: np.ndarray, shape_factor: float) -> np.ndarray:
    """a = (exp(A u) - 1) / (exp(A) - 1) of neural activation u (any shape), A in (-3, 0)."""
    A = number(shape_factor, "activation.shape_factor", low=-3.0, high=0.0, high_open=True)
    return np.expm1(A * np.asarray(u, dtype=float)) / math.expm1(A)


@dataclass(frozen=True)
class ActivationSamples:
    """Activation on the recursion's grid.

    Attributes:
        t: (J,) s, the activation's times (the excitation's times + the delay).
        u: (J, m) neural activation.
        a: (J, m) activation in [0, 1] (for excitations in [0, 1] and C1, C2 <= 0).
    """

    t: np.ndarray
    u: np.ndarray
    a: np.ndarray


class ActivationDynamics:
    """The recursion of m channels on its own clock, fed by EMG-rate excitations
    (module docstring); :meth:`push` carries the state, so a stream fed sample by
    sample or in blocks gives the same activations.

    Args:
        parameters: one :class:`ActivationParameters` for every channel, or one per
            channel (they must share ``rate_hz`` and ``delay_s``).
        n_channels: m.
    """

    def __init__(
        self,
        parameters: ActivationParameters | tuple[ActivationParameters, ...],
        n_channels: int,
    ) -> None:
        m = integer(n_channels, "n_channels", low=1)
        params = ((parameters,) * m if isinstance(parameters, ActivationParameters)
                  else tuple(parameters))
        if len(params) != m or not all(isinstance(p, ActivationParameters) for p in params):
            raise ConfigError(
                f"parameters must be one ActivationParameters or {m} of them, got "
                f"{parameters!r}"
            )
        if len({(p.rate_hz, p.delay_s) for p in params}) != 1:
            raise ConfigError(
                "activation.rate_hz and activation.delay_s must be the same for every "
                f"channel, got {[(p.rate_hz, p.delay_s) for p in params]}"
            )
        self.parameters = params
        self.n_channels = m
        self.rate_hz = params[0].rate_hz
        self.delay_s = params[0].delay_s
        self._b = np.array([p.alpha for p in params])
        self._a1 = np.array([p.beta1 for p in params])
        self._a2 = np.array([p.beta2 for p in params])
        self._A = np.array([p.shape_factor for p in params])
        self.reset()

    def reset(self, excitation: np.ndarray | float | None = None) -> None:
        """Back to rest (u = 0), or to the steady state of ``excitation`` ((m,) or one
        number in [0, 1]); the clock restarts at the next sample's time."""
        self._t0: float | None = None
        self._next = 0
        e0 = (np.zeros(self.n_channels) if excitation is None
              else np.clip(np.broadcast_to(np.asarray(excitation, float),
                                           (self.n_channels,)), 0.0, 1.0))
        # lfilter's direct form II transposed state of a system at rest at u = e0:
        # z1 = -(beta1 + beta2) u, z2 = -beta2 u (with u = e0 at unit gain).
        self._zi = np.stack([-(self._a1 + self._a2) * e0, -self._a2 * e0])

    @property
    def t0(self) -> float | None:
        """s, the time of the first sample pushed since the last reset (None before)."""
        return self._t0

    def grid_time(self, j: int) -> float:
        """s, the excitation time read by grid point j (add ``delay_s`` for the
        activation's time)."""
        if self._t0 is None:
            raise ConfigError("no sample pushed yet: the clock starts at the first sample")
        return self._t0 + j / self.rate_hz

    def push(self, t: np.ndarray, e: np.ndarray) -> ActivationSamples:
        """Feed excitations e (n, m) at times t (n,) s (increasing, after every earlier
        push); the grid points they complete, in order (J may be 0)."""
        tt = np.asarray(t, dtype=float).reshape(-1)
        ee = np.asarray(e, dtype=float).reshape(tt.size, self.n_channels)
        if tt.size == 0:
            return self._empty()
        if self._t0 is None:
            self._t0 = float(tt[0])
        last = (tt[-1] - self._t0 + _TIME_TOLERANCE_S) * self.rate_hz
        j_end = math.floor(last) + 1 if last >= 0 else 0
        if j_end <= self._next:
            return self._empty()
        j = np.arange(self._next, j_end)
        s = self._t0 + j / self.rate_hz
        k = np.searchsorted(tt, s - _TIME_TOLERANCE_S, side="left")
        x = np.clip(ee[k], 0.0, 1.0)
        u = np.empty_like(x)
        for c in range(self.n_channels):
            u[:, c], self._zi[:, c] = signal.lfilter(
                [self._b[c]], [1.0, self._a1[c], self._a2[c]], x[:, c], zi=self._zi[:, c])
        self._next = j_end
        a = np.expm1(self._A * u) / np.expm1(self._A)
        return ActivationSamples(s + self.delay_s, u, a)

    def _empty(self) -> ActivationSamples:
        z = np.zeros((0, self.n_channels))
        return ActivationSamples(np.zeros(0), z, z.copy())


def activation_offline(
    t: np.ndarray,
    e: np.ndarray,
    parameters: ActivationParameters | tuple[ActivationParameters, ...] | None = None,
) -> ActivationSamples:
    """The activation of a whole excitation record: e (K, m) (or (K,)) at times t (K,) s;
    the same numbers as :class:`ActivationDynamics` fed in any blocks."""
    ee = np.asarray(e, dtype=float)
    ee = ee[:, None] if ee.ndim == 1 else ee
    dyn = ActivationDynamics(parameters or ActivationParameters(), ee.shape[1])
    return dyn.push(t, ee)


__all__ = [
    "DEFAULT_ACTIVATION_RATE_HZ",
    "DEFAULT_TWITCH_TAU_S",
    "ActivationDynamics",
    "ActivationParameters",
    "ActivationSamples",
    "activation_offline",
    "activation_shape",
]
