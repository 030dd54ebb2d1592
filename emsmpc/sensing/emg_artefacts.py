"""Volitional EMG under stimulation: blank each pulse's artefact, remove the evoked
M-wave by per-pulse-interval template subtraction.

Every stimulation pulse puts a large artefact (the stimulus itself and the amplifier's
recovery, a few ms) and an evoked M-wave (the compound action potential of the
recruited fibres, ~5-20 ms after the pulse) on the electrodes; both repeat, nearly the
same, after every pulse, while the volitional EMG is a random signal that does not.
(Blanking, template subtraction, comb and adaptive filters are the published families
of methods; see docs/emg.md.) Per channel, for the interval that starts at each pulse:

1. **template subtraction** (a comb over pulse intervals): at offset o samples after the
   pulse, subtract T(o), the mean of the samples at the same offset after the previous
   N pulses (``template_pulses``; those whose interval reached offset o). The evoked
   part, the same after every pulse, cancels; the volitional part x_v gains the
   template's noise, x_v - mean of N independent copies, whose standard deviation is
   sqrt(1 + 1/N) times x_v's: the result is divided by that factor, so the volitional
   envelope keeps its scale. T(o) itself is the estimate of the evoked signal.
2. **blanking**: the samples within ``blank_s`` of the pulse (the artefact, too large
   and too variable to subtract) are held at the last value before the pulse and marked
   as not counting (mask 0); the envelope skips them
   (:mod:`emsmpc.sensing.emg_filters`). The first interval of a pulse train, which has
   no template yet, is blanked up to ``template_s`` (its evoked part is unknown).
   Offsets beyond every earlier interval's length (the train has stopped) pass
   unchanged.

Only past intervals enter the template, so the filter is causal and runs sample by
sample or in blocks with the same result (:class:`PulseArtefactFilter`). A pulse acts
from the first sample at or after its time (pulse times are not interpolated between
samples: a pulse that falls between samples shifts its M-wave by up to one sample
against the template). ``template_pulses = 0`` blanks only.

The defaults (a 3 ms blank, the previous interval as the template: the comb
x(t) - x(t - one interval), rescaled by 1 / sqrt(2)) were chosen by measurement
(docs/emg.md has the table): synthetic EMG at 2 kHz, volitional activation 0.2 +- 0.1,
pulses at 50 Hz with artefacts of 100 times the MVC envelope decaying with 1 ms and
M-waves of 10 times the MVC envelope at full recruitment, the evoked activation
constant or swinging by +-0.2 at 0.3 and 1 Hz. Averaging more intervals helps while
the M-wave keeps its amplitude (RMS excitation error 0.019 with 4 or 8 intervals
against 0.023 with 1) but lags when it changes (0.071 and 0.174 at 1 Hz, 0.024 with
1); longer blanks only cost (0.025 at 4 ms); blanking alone needs 16 ms of every 20
and leaves 0.043.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from emsmpc.checks import integer, number, positive
from emsmpc.errors import ConfigError
from emsmpc.sensing.emg_filters import check_sample_rate

#: Tolerance (s) for a sample to count as at or after a pulse.
_TIME_TOLERANCE_S = 1e-9


@dataclass(frozen=True)
class ArtefactSettings:
    """How pulse artefacts and M-waves are removed (module docstring).

    Attributes:
        blank_s: s, the window after each pulse that is blanked, in [0, 0.05].
        template_pulses: N, the previous pulse intervals averaged into the template,
            0..200 (0: blanking only).
        template_s: s, the longest stretch after a pulse that is templated, in
            (0, 1]; later samples of a long interval pass unchanged.
    """

    blank_s: float = 0.003
    template_pulses: int = 1
    template_s: float = 0.1

    def __post_init__(self) -> None:
        number(self.blank_s, "artefacts.blank_s", "s", low=0.0, low_open=False, high=0.05)
        integer(self.template_pulses, "artefacts.template_pulses", low=0, high=200)
        positive(self.template_s, "artefacts.template_s", "s", upper=1.0)


@dataclass(frozen=True)
class CleanedSamples:
    """What the artefact stage gives for n samples of one or more channels.

    Attributes:
        cleaned: (n,) or (n, m) the volitional estimate (template removed, blanked
            samples held), the recording's unit.
        mask: same shape, 1.0 where a sample counts, 0.0 where it was blanked.
        evoked: same shape, the template subtracted (the evoked estimate), 0 outside.
    """

    cleaned: np.ndarray
    mask: np.ndarray
    evoked: np.ndarray


class PulseArtefactFilter:
    """The artefact stage of the k channels that share one pulse train (module
    docstring); each channel gets its own template.

    Args:
        fs_hz: Hz, the EMG's sampling rate.
        settings: the windows and the template length (default :class:`ArtefactSettings`).
        n_channels: k, the channels filtered together (samples (n,) for k = 1, else (n, k)).
    """

    def __init__(self, fs_hz: float, settings: ArtefactSettings | None = None,
                 n_channels: int = 1) -> None:
        self.settings = settings or ArtefactSettings()
        self.fs_hz = check_sample_rate(fs_hz)
        self.n_channels = integer(n_channels, "n_channels", low=1)
        self._length = max(1, round(self.settings.template_s * self.fs_hz))
        n = self.settings.template_pulses
        self._rows = np.zeros((n, self._length, self.n_channels))
        self._row_len = np.zeros(n, dtype=int)
        self.reset()

    def reset(self) -> None:
        """No pulse seen, no template, no pending pulses."""
        self._rows[:] = 0.0
        self._row_len[:] = 0
        self._head = 0
        self._current = np.zeros((self._length, self.n_channels))
        self._offset = 0          # samples since the current interval's pulse
        self._pulse: float | None = None  # the current interval's pulse time
        self._pending: list[float] = []
        self._hold = np.zeros(self.n_channels)  # the value blanked samples are held at
        self._last_clean = np.zeros(self.n_channels)
        self._last_t = -math.inf
        self.pulses_seen = 0

    @property
    def pending_pulses(self) -> tuple[float, ...]:
        """s, the announced pulses not reached by a sample yet."""
        return tuple(self._pending)

    def add_pulses(self, times: Sequence[float] | np.ndarray) -> None:
        """Announce pulse times (s): each must not be before the last processed sample."""
        tt = np.asarray(times, dtype=float).reshape(-1)
        if tt.size == 0:
            return
        if not np.all(np.isfinite(tt)):
            raise ConfigError(f"pulse times must be finite, got {tt[~np.isfinite(tt)][0]}")
        late = tt < self._last_t - _TIME_TOLERANCE_S
        if np.any(late):
            raise ConfigError(
                f"a pulse at t = {tt[late][0]:.6g} s is before the last processed sample "
                f"(t = {self._last_t:.6g} s): announce pulses before their samples"
            )
        self._pending = sorted([*self._pending, *tt.tolist()])

    def _close_interval(self, pulse: float) -> None:
        n = self.settings.template_pulses
        if self._pulse is not None and n > 0:
            self._rows[self._head] = self._current
            self._row_len[self._head] = min(self._offset, self._length)
            self._head = (self._head + 1) % n
        self._current = np.zeros((self._length, self.n_channels))
        self._offset = 0
        self._pulse = pulse
        self._hold = self._last_clean
        self.pulses_seen += 1

    def _segment(self, t: np.ndarray, x: np.ndarray) -> CleanedSamples:
        """Samples of one interval (or before the first pulse)."""
        n = x.shape[0]
        if self._pulse is None:
            return CleanedSamples(x.copy(), np.ones_like(x), np.zeros_like(x))
        o = self._offset + np.arange(n)
        inside = o < self._length
        oi = o[inside]
        self._current[oi] = x[inside]
        self._offset += n
        evoked = np.zeros_like(x)
        clean = x.copy()
        if self.settings.template_pulses > 0 and oi.size:
            valid = self._row_len[:, None] > oi[None, :]
            count = valid.sum(axis=0)
            sums = np.einsum("rok,ro->ok", self._rows[:, oi], valid)
            have = (count > 0)[:, None]
            c = np.maximum(count, 1)[:, None]
            mean = np.where(have, sums / c, 0.0)
            scale = np.where(have, 1.0 / np.sqrt(1.0 + 1.0 / c), 1.0)
            evoked[inside] = mean
            clean[inside] = (x[inside] - mean) * scale
        blank = t < self._pulse + self.settings.blank_s - _TIME_TOLERANCE_S
        if self.settings.template_pulses > 0 and not np.any(self._row_len):
            blank |= inside  # the first interval: no template yet, its evoked part unknown
        clean[blank] = self._hold
        mask = np.repeat(np.where(blank, 0.0, 1.0)[:, None], self.n_channels, axis=1)
        return CleanedSamples(clean, mask, evoked)

    def process(self, t: np.ndarray, x: np.ndarray) -> CleanedSamples:
        """The next n samples x ((n,) for one channel, else (n, k)) at times t (n,) s
        (increasing, after the previous call's): cleaned, mask and evoked, each shaped
        like x."""
        tt = np.asarray(t, dtype=float).reshape(-1)
        given = np.asarray(x, dtype=float)
        if given.shape not in ((tt.size,), (tt.size, self.n_channels)) or (
                given.ndim == 1 and self.n_channels != 1):
            raise ConfigError(f"x must have shape ({tt.size}, {self.n_channels}) (or "
                              f"({tt.size},) for one channel) like t, got {given.shape}")
        xx = given.reshape(tt.size, self.n_channels)
        parts: list[CleanedSamples] = []
        start = 0
        while start < tt.size:
            # The next pulse reached within this block splits it.
            while self._pending and tt[start] >= self._pending[0] - _TIME_TOLERANCE_S:
                # Several pulses before one sample: the last of them starts the interval.
                pulse = self._pending.pop(0)
                while self._pending and tt[start] >= self._pending[0] - _TIME_TOLERANCE_S:
                    pulse = self._pending.pop(0)
                self._close_interval(pulse)
            if self._pending:
                stop = int(np.searchsorted(tt, self._pending[0] - _TIME_TOLERANCE_S, "left"))
                stop = max(stop, start + 1)
            else:
                stop = tt.size
            part = self._segment(tt[start:stop], xx[start:stop])
            self._last_clean = part.cleaned[-1].copy()
            parts.append(part)
            start = stop
        if tt.size:
            self._last_t = float(tt[-1])
        shape = given.shape
        if not parts:
            z = np.zeros(shape)
            return CleanedSamples(z, z.copy(), z.copy())
        if len(parts) == 1:
            p = parts[0]
            return CleanedSamples(p.cleaned.reshape(shape), p.mask.reshape(shape),
                                  p.evoked.reshape(shape))
        return CleanedSamples(*(np.concatenate([getattr(p, k) for p in parts]).reshape(shape)
                                for k in ("cleaned", "mask", "evoked")))


def pulse_train(t_start: float, t_end: float, frequency_hz: float) -> np.ndarray:
    """(P,) s, pulses at ``frequency_hz`` from ``t_start`` (included) to ``t_end``
    (excluded)."""
    f = positive(frequency_hz, "frequency_hz", "Hz", upper=1000.0)
    n = max(0, math.ceil((t_end - t_start) * f - 1e-9))
    return t_start + np.arange(n) / f


def pulses_from_commands(
    t: np.ndarray, u: np.ndarray, frequency_hz: float, threshold: float = 0.0
) -> list[np.ndarray]:
    """Pulse times per channel from stimulation commands: command i (u[i] of each
    channel, normalised intensity) holds from t[i] to t[i + 1] (the last for the median
    command interval, or one stimulation period for a single command), and the
    stimulator pulses at ``frequency_hz`` from t[i] while u > threshold.

    Args:
        t: (N,) s, increasing command times.
        u: (N, c) (or (N,)) the commands.
        frequency_hz: Hz, the stimulation frequency.
        threshold: intensities at or below it send no pulse.

    Returns:
        c arrays (P_c,) s.
    """
    tt = np.asarray(t, dtype=float).reshape(-1)
    uu = np.asarray(u, dtype=float)
    uu = uu[:, None] if uu.ndim == 1 else uu
    if uu.shape[0] != tt.size:
        raise ConfigError(f"u must have one row per command time, got {uu.shape[0]} rows for "
                          f"{tt.size} times")
    f = positive(frequency_hz, "frequency_hz", "Hz", upper=1000.0)
    last = float(np.median(np.diff(tt))) if tt.size > 1 else 1.0 / f
    ends = np.append(tt[1:], tt[-1] + last) if tt.size else tt
    out = []
    for c in range(uu.shape[1]):
        on = uu[:, c] > threshold
        trains = [pulse_train(a, b, f) for a, b, k in zip(tt, ends, on, strict=True) if k]
        out.append(np.concatenate(trains) if trains else np.zeros(0))
    return out


__all__ = [
    "ArtefactSettings",
    "CleanedSamples",
    "PulseArtefactFilter",
    "pulse_train",
    "pulses_from_commands",
]
