"""Synthetic surface EMG from activations: volitional noise, pulse artefacts, M-waves.

One channel per muscle group. For activations a_vol(t) (volitional) and a_evk(t)
(evoked by stimulation), K samples at ``fs_hz``::

    x(t) = a_vol(t) * mvc * sqrt(pi / 2) * n(t)                 volitional EMG
         + sum over pulses p of the group:
             artefact_scale * mvc * exp(-(t - p) / artefact_tau_s)     for t >= p
           + a_evk(p) * mwave_scale * mvc * w(t - p)                    the M-wave
         + sensor noise (white, ``noise_rms``)

- n(t): Gaussian white noise band-passed to [``band_hz``] (4th-order Butterworth,
  ``scipy.signal.sosfiltfilt``) and scaled to unit RMS, seeded: a band-limited
  carrier whose rectified mean is sqrt(2 / pi) RMS, so that the ideal linear envelope
  of the volitional part is a_vol * mvc (the excitation a_vol);
- w(tau): a biphasic M-wave, the difference of two Gaussians of width
  ``mwave_width_s`` at ``mwave_latency_s`` and twice that, normalised to a peak of 1;
- the artefact: a jump to ``artefact_scale`` times the MVC envelope at the pulse,
  decaying with ``artefact_tau_s`` (amplifier recovery); on every pulse of the group,
  whatever the intensity;
- the M-wave scales with the evoked activation at the pulse (a_evk(p)).

The shapes and scales are our choice for testing (typical orders of magnitude, not
measured values): a 1 ms artefact, an M-wave at 6 ms and 12 ms of 1.5 ms width, ten
times the MVC envelope at full recruitment. ``mvc`` is in V (default 0.5 mV).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal

from emsmpc.checks import integer, non_negative, number, positive
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES
from emsmpc.sensing.emg_filters import check_sample_rate


@dataclass(frozen=True)
class SyntheticEmgSettings:
    """Scales and shapes of the synthetic EMG (module docstring).

    Attributes:
        mvc: V, the volitional envelope at activation 1 (every channel), > 0.
        band_hz: (low, high) Hz, the volitional carrier's band.
        noise_rms: V, the sensor noise (white), >= 0.
        artefact_scale: the artefact's peak over ``mvc``, >= 0.
        artefact_tau_s: s, the artefact's decay, > 0.
        mwave_scale: the M-wave's peak at evoked activation 1 over ``mvc``, >= 0.
        mwave_latency_s: s, the M-wave's first phase after the pulse (the second at
            twice it), > 0.
        mwave_width_s: s, each phase's Gaussian width, > 0.
    """

    mvc: float = 5e-4
    band_hz: tuple[float, float] = (50.0, 400.0)
    noise_rms: float = 5e-6
    artefact_scale: float = 100.0
    artefact_tau_s: float = 0.001
    mwave_scale: float = 10.0
    mwave_latency_s: float = 0.006
    mwave_width_s: float = 0.0015

    def __post_init__(self) -> None:
        positive(self.mvc, "emg_sim.mvc", "V")
        lo, hi = (positive(v, "emg_sim.band_hz", "Hz") for v in self.band_hz)
        if not lo < hi:
            raise ConfigError(f"emg_sim.band_hz must be (low, high) with low < high, got "
                              f"{self.band_hz}")
        non_negative(self.noise_rms, "emg_sim.noise_rms", "V")
        non_negative(self.artefact_scale, "emg_sim.artefact_scale")
        positive(self.artefact_tau_s, "emg_sim.artefact_tau_s", "s")
        non_negative(self.mwave_scale, "emg_sim.mwave_scale")
        positive(self.mwave_latency_s, "emg_sim.mwave_latency_s", "s", upper=0.05)
        positive(self.mwave_width_s, "emg_sim.mwave_width_s", "s", upper=0.02)

    def mwave(self, tau: np.ndarray) -> np.ndarray:
        """The M-wave shape w(tau) (peak 1) at tau (any shape) s after a pulse."""
        tau = np.asarray(tau, dtype=float)
        lat, wid = self.mwave_latency_s, self.mwave_width_s
        g = (np.exp(-0.5 * ((tau - lat) / wid) ** 2)
             - np.exp(-0.5 * ((tau - 2 * lat) / wid) ** 2))
        return g / _peak(lat, wid)


def _peak(lat: float, wid: float) -> float:
    tau = np.linspace(0.0, 4.0 * lat, 4001)
    g = (np.exp(-0.5 * ((tau - lat) / wid) ** 2)
         - np.exp(-0.5 * ((tau - 2 * lat) / wid) ** 2))
    return float(np.max(np.abs(g)))


class SyntheticEmg:
    """Synthetic EMG, one channel per group (module docstring).

    Args:
        groups: (G,) muscle group names, the channels' order.
        fs_hz: Hz, >= 500.
        seed: the random generator's seed (same seed and inputs: same samples).
        settings: scales and shapes (default :class:`SyntheticEmgSettings`).
    """

    def __init__(
        self,
        groups: Sequence[str],
        fs_hz: float,
        seed: int = 0,
        settings: SyntheticEmgSettings | None = None,
    ) -> None:
        names = (groups,) if isinstance(groups, str) else tuple(groups)
        for g in names:
            if g not in MUSCLE_GROUP_NAMES:
                raise ConfigError(f"groups: {g!r} is not a muscle group; allowed: "
                                  f"{', '.join(MUSCLE_GROUP_NAMES)}")
        if not names or len(set(names)) != len(names):
            raise ConfigError(f"groups must be one or more distinct muscle groups, got {groups!r}")
        self.groups = names
        self.fs_hz = check_sample_rate(fs_hz)
        self.seed = integer(seed, "seed", low=0)
        self.settings = settings or SyntheticEmgSettings()
        if self.settings.band_hz[1] >= self.fs_hz / 2:
            raise ConfigError(f"emg_sim.band_hz's upper edge must be below the Nyquist "
                              f"frequency {self.fs_hz / 2:g} Hz, got {self.settings.band_hz}")

    def carrier(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) the band-limited unit-RMS carrier."""
        sos = signal.butter(4, self.settings.band_hz, "bandpass", fs=self.fs_hz, output="sos")
        c = signal.sosfiltfilt(sos, rng.standard_normal(n))
        return c / np.sqrt(np.mean(c**2))

    def _checked(self, t: np.ndarray, a: np.ndarray | None, name: str) -> np.ndarray:
        if a is None:
            return np.zeros((t.size, len(self.groups)))
        arr = np.asarray(a, dtype=float)
        arr = arr[:, None] if arr.ndim == 1 else arr
        if arr.shape != (t.size, len(self.groups)):
            raise ConfigError(f"{name} must have shape (K, G) = {(t.size, len(self.groups))}, "
                              f"got {np.shape(a)}")
        if not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr > 1):
            raise ConfigError(f"{name} must be finite activations in [0, 1]")
        return arr

    def generate(
        self,
        t: np.ndarray,
        a_volitional: np.ndarray | None = None,
        a_evoked: np.ndarray | None = None,
        pulse_times: Mapping[str, Sequence[float]] | None = None,
    ) -> np.ndarray:
        """(K, G) V, the EMG of every channel at t.

        Args:
            t: (K,) s, uniformly sampled at ``fs_hz``.
            a_volitional: (K, G) volitional activation per group in [0, 1] (None: 0).
            a_evoked: (K, G) evoked activation per group in [0, 1] (None: 0), read at
                each pulse.
            pulse_times: group -> (P,) s, the stimulation pulses (groups absent: none).
        """
        s = self.settings
        tt = np.asarray(t, dtype=float).reshape(-1)
        if tt.size >= 2:
            number(1.0 / np.median(np.diff(tt)), "1 / the sampling interval of t", "Hz",
                   low=0.99 * self.fs_hz, high=1.01 * self.fs_hz)
        a_v = self._checked(tt, a_volitional, "a_volitional")
        a_e = self._checked(tt, a_evoked, "a_evoked")
        pulses = dict(pulse_times or {})
        for g in pulses:
            if g not in self.groups:
                raise ConfigError(f"pulse_times: {g!r} has no channel; groups: "
                                  f"{list(self.groups)}")
        rng = np.random.default_rng(self.seed)
        x = np.empty((tt.size, len(self.groups)))
        amp = s.mvc * math.sqrt(math.pi / 2.0)
        window = math.ceil(max(8 * s.artefact_tau_s, 3 * s.mwave_latency_s)
                               * self.fs_hz) + 1
        for j, g in enumerate(self.groups):
            x[:, j] = a_v[:, j] * amp * self.carrier(tt.size, rng)
            x[:, j] += s.noise_rms * rng.standard_normal(tt.size)
            p = np.asarray(pulses.get(g, ()), dtype=float).reshape(-1)
            if p.size == 0 or tt.size == 0:
                continue
            k0 = np.searchsorted(tt, p - 1e-9, side="left")
            idx = k0[:, None] + np.arange(window)[None, :]
            ok = idx < tt.size
            tau = np.where(ok, tt[np.minimum(idx, tt.size - 1)] - p[:, None], 0.0)
            gain = np.interp(p, tt, a_e[:, j])[:, None]
            wave = s.mvc * (s.artefact_scale * np.exp(-tau / s.artefact_tau_s)
                            + s.mwave_scale * gain * s.mwave(tau))
            np.add.at(x[:, j], idx[ok], wave[ok])
        return x


__all__ = ["SyntheticEmg", "SyntheticEmgSettings"]
