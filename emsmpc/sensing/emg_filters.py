"""EMG linear envelope as CEINMS computes its excitation: high-pass, full-wave
rectification, low-pass, normalisation to the channel's MVC.

CEINMS's documentation (``help/introduction/activationDynamics.rst`` of the CEINMS
repository) describes the excitation e(t) as: "Raw EMG signals are first high-pass
filtered using a zero-lag fourth-order recursive Butterworth filter (30 Hz), then full
wave rectified, and finally filtered using a Butterworth low-pass filter with a 6 Hz
cutoff". MOtoNMS (``EMGLinearEnvelope.m``), the pre-processing tool CEINMS is used
with, low-passes at 6 Hz with a second-order zero-lag filter and normalises each channel
to its maximum. Here:

- **offline** (:func:`envelope_offline`): each filter is a Butterworth design of order
  ``highpass_order`` / ``lowpass_order`` (default 2) applied forward and backward
  (``scipy.signal.sosfiltfilt``): zero phase, twice the order in magnitude; the default
  high-pass is thus the "zero-lag fourth-order" 30 Hz filter;
- **online** (:class:`OnlineEnvelope`): the same designs applied once, causally
  (``scipy.signal.sosfilt`` with the filter states carried from call to call), so that
  a stream processed sample by sample or in blocks of any size gives the same numbers.
  The causal low-pass delays the envelope by its group delay (at 6 Hz, order 2: about
  37 ms at low frequencies, :func:`lowpass_group_delay_s`).

Samples that must not count (blanked after a stimulation pulse, see
:mod:`emsmpc.sensing.emg_artefacts`) are excluded by normalised convolution: with a mask
m (1 counts, 0 blanked), the envelope is LP(|x| m) / LP(m), the mean rectified value of
the samples kept near each instant (LP(m) below ``mask_floor`` counts as
``mask_floor``). Without a mask this is LP(|x|).

The excitation is the envelope divided by the channel's MVC value and clipped to [0, 1]
(CEINMS clips the excitation it is given to [0, 1] too, ``ExponentialActivation::setEmg``).
Shapes: samples (K, m), K samples of m channels; mvc (m,); Hz and seconds throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from emsmpc.checks import integer, number, positive
from emsmpc.errors import ConfigError

#: Hz; EMG sampled slower than this is refused (surface EMG carries power up to
#: ~400 Hz; the 30 Hz high-pass and the pulse-interval processing need the resolution).
MIN_SAMPLE_RATE_HZ = 500.0


def check_sample_rate(fs_hz: float, field: str = "fs_hz") -> float:
    """``fs_hz`` as a float if it is a finite number >= :data:`MIN_SAMPLE_RATE_HZ`,
    else ConfigError naming ``field``."""
    return number(fs_hz, field, "Hz", low=MIN_SAMPLE_RATE_HZ, low_open=False,
                  note=" (EMG sampling rate)")


@dataclass(frozen=True)
class EnvelopeSettings:
    """The linear envelope's filters (module docstring).

    Attributes:
        highpass_hz: Hz, the high-pass cut-off (CEINMS: 30).
        highpass_order: Butterworth order of one pass (offline runs it twice), 1..8.
        lowpass_hz: Hz, the envelope's cut-off (CEINMS: 6).
        lowpass_order: Butterworth order of one pass, 1..8.
        mask_floor: in (0, 1], the smallest LP(mask) divided by (long blanked stretches).
    """

    highpass_hz: float = 30.0
    highpass_order: int = 2
    lowpass_hz: float = 6.0
    lowpass_order: int = 2
    mask_floor: float = 0.05

    def __post_init__(self) -> None:
        positive(self.highpass_hz, "envelope.highpass_hz", "Hz")
        positive(self.lowpass_hz, "envelope.lowpass_hz", "Hz")
        integer(self.highpass_order, "envelope.highpass_order", low=1, high=8)
        integer(self.lowpass_order, "envelope.lowpass_order", low=1, high=8)
        number(self.mask_floor, "envelope.mask_floor", low=0.0, high=1.0)
        if self.lowpass_hz >= self.highpass_hz:
            raise ConfigError(
                f"envelope.lowpass_hz must be below envelope.highpass_hz = "
                f"{self.highpass_hz:g} Hz, got {self.lowpass_hz:g} Hz"
            )

    def _check_nyquist(self, fs_hz: float) -> float:
        fs = check_sample_rate(fs_hz)
        if self.highpass_hz >= fs / 2:
            raise ConfigError(
                f"envelope.highpass_hz must be below the Nyquist frequency {fs / 2:g} Hz, got "
                f"{self.highpass_hz:g} Hz"
            )
        return fs

    def highpass_sos(self, fs_hz: float) -> np.ndarray:
        """(n, 6) second-order sections of the Butterworth high-pass at ``fs_hz``."""
        fs = self._check_nyquist(fs_hz)
        return signal.butter(self.highpass_order, self.highpass_hz, "highpass", fs=fs,
                             output="sos")

    def lowpass_sos(self, fs_hz: float) -> np.ndarray:
        """(n, 6) second-order sections of the Butterworth low-pass at ``fs_hz``."""
        fs = self._check_nyquist(fs_hz)
        return signal.butter(self.lowpass_order, self.lowpass_hz, "lowpass", fs=fs,
                             output="sos")


def lowpass_group_delay_s(settings: EnvelopeSettings, fs_hz: float,
                          frequency_hz: float = 0.5) -> float:
    """s, the causal low-pass's group delay at ``frequency_hz`` (the online envelope's lag
    behind the offline one for a slowly varying amplitude)."""
    b, a = signal.sos2tf(settings.lowpass_sos(fs_hz))
    _, gd = signal.group_delay((b, a), w=[frequency_hz], fs=fs_hz)
    return float(gd[0]) / fs_hz


def _checked_samples(x: np.ndarray, n_channels: int | None, field: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or (n_channels is not None and arr.shape[1] != n_channels):
        want = f"(K, {n_channels})" if n_channels is not None else "(K, m)"
        raise ConfigError(f"{field} must have shape {want}, got shape {np.shape(x)}")
    return arr


def _checked_mvc(mvc: object, n_channels: int) -> np.ndarray:
    arr = np.asarray(mvc, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n_channels, float(arr[0]))
    if arr.shape != (n_channels,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(f"mvc must be {n_channels} finite numbers > 0 (or one), got {mvc!r}")
    return arr


def envelope_offline(
    x: np.ndarray,
    fs_hz: float,
    mvc: np.ndarray | float = 1.0,
    settings: EnvelopeSettings | None = None,
    mask: np.ndarray | None = None,
    upper: float | None = 1.0,
) -> np.ndarray:
    """Zero-phase excitation of a whole recording.

    Args:
        x: (K, m) raw EMG (or (K,) for one channel), the recording's unit.
        fs_hz: Hz, >= :data:`MIN_SAMPLE_RATE_HZ`.
        mvc: (m,) or one number, the envelope at MVC in the recording's unit.
        settings: the filters (default :class:`EnvelopeSettings`).
        mask: (K, m) 1 where a sample counts, 0 where it is blanked; None: all count.
        upper: the excitation is clipped to [0, upper] (None: to [0, inf)).

    Returns:
        (K, m) excitation in [0, 1] (in [0, upper]).
    """
    s = settings or EnvelopeSettings()
    arr = _checked_samples(x, None, "x")
    m = arr.shape[1]
    scale = _checked_mvc(mvc, m)
    hp = signal.sosfiltfilt(s.highpass_sos(fs_hz), arr, axis=0)
    lp = s.lowpass_sos(fs_hz)
    rect = np.abs(hp)
    if mask is None:
        env = signal.sosfiltfilt(lp, rect, axis=0)
    else:
        w = _checked_samples(mask, m, "mask")
        env = (signal.sosfiltfilt(lp, rect * w, axis=0)
               / np.maximum(signal.sosfiltfilt(lp, w, axis=0), s.mask_floor))
    return np.clip(env / scale, 0.0, upper)


class OnlineEnvelope:
    """Causal excitation of a stream, sample by sample or in blocks (module docstring).

    Args:
        fs_hz: Hz, >= :data:`MIN_SAMPLE_RATE_HZ`.
        n_channels: m, the number of channels.
        mvc: (m,) or one number, the envelope at MVC in the recording's unit.
        settings: the filters (default :class:`EnvelopeSettings`).
        upper: the excitation is clipped to [0, upper] (None: to [0, inf)); one number
            or (m,).

    The filters start at rest (zero input so far): the envelope rises from 0 over the
    first ~0.1 s. :meth:`process` carries every filter state across calls.
    """

    def __init__(
        self,
        fs_hz: float,
        n_channels: int,
        mvc: np.ndarray | float = 1.0,
        settings: EnvelopeSettings | None = None,
        upper: float | np.ndarray | None = 1.0,
    ) -> None:
        self.settings = settings or EnvelopeSettings()
        self.upper = upper
        self.fs_hz = check_sample_rate(fs_hz)
        self.n_channels = integer(n_channels, "n_channels", low=1)
        self.mvc = _checked_mvc(mvc, self.n_channels)
        self._hp = self.settings.highpass_sos(self.fs_hz)
        self._lp = self.settings.lowpass_sos(self.fs_hz)
        self.reset()

    def reset(self) -> None:
        """Filters back at rest (the mask's low-pass at its steady state for 'all kept')."""
        m = self.n_channels
        self._zi_hp = np.zeros((self._hp.shape[0], 2, m))
        # One low-pass call for LP(|x| m) (columns :m, at rest) and LP(m) (columns m:).
        self._zi_lp = np.concatenate(
            [np.zeros((self._lp.shape[0], 2, m)),
             signal.sosfilt_zi(self._lp)[:, :, None] * np.ones((1, 1, m))], axis=2)

    def process(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """(n, m) excitation in [0, 1] of the next n samples x (n, m), raw, in the
        recording's unit; mask (n, m): 1 counts, 0 blanked (None: all count)."""
        arr = _checked_samples(x, self.n_channels, "x")
        hp, self._zi_hp = signal.sosfilt(self._hp, arr, axis=0, zi=self._zi_hp)
        w = (np.ones_like(arr) if mask is None
             else _checked_samples(mask, self.n_channels, "mask"))
        both, self._zi_lp = signal.sosfilt(self._lp, np.hstack([np.abs(hp) * w, w]), axis=0,
                                           zi=self._zi_lp)
        m = self.n_channels
        env = both[:, :m] / np.maximum(both[:, m:], self.settings.mask_floor)
        return np.clip(env / self.mvc, 0.0, self.upper)


__all__ = [
    "MIN_SAMPLE_RATE_HZ",
    "EnvelopeSettings",
    "OnlineEnvelope",
    "check_sample_rate",
    "envelope_offline",
    "lowpass_group_delay_s",
]
