"""EMG -> volitional excitation -> activation per muscle group, offline and online.

The path of every channel (the stages are in their own modules)::

    raw x ─> pulse artefacts out (emg_artefacts: template subtraction, blanking; only
             on channels whose group is stimulated) ─> high-pass 30 Hz ─> |.| ─>
             low-pass 6 Hz (the blanked samples skipped) ─> / MVC ─> excitation e in [0, 1]
             (emg_filters) ─> CEINMS activation dynamics (delay, recursion, shape) on its
             own 100 Hz clock (emg_activation) ─> activation a per channel
    a per group = the mean over the group's channels

The evoked part removed from a stimulated channel goes through the same envelope:
``evoked_excitation``, the M-wave's envelope over the MVC, not clipped at 1 (a relative
measure of the evoked response, not calibrated to an activation).

- :func:`process_emg`: a whole recording, zero-phase envelope (``sosfiltfilt``).
- :class:`EmgActivation`: a stream, causal, sample by sample or in blocks with the same
  numbers: ``update(t, samples, pulses) -> EmgEstimate`` (the activation per group at
  the latest grid time), or ``process`` for every number of a block.

Channels come from a subject's ``[emg]`` table (:class:`~emsmpc.models.EmgChannel`:
name, group, MVC); pulses as ``{group: times (s)}`` (every channel of the group gets
them), e.g. from the stimulator's commands by
:func:`~emsmpc.sensing.emg_artefacts.pulses_from_commands`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from emsmpc.checks import first_non_finite, time_fault
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES
from emsmpc.models.subject import EmgChannel
from emsmpc.sensing.emg_activation import (
    ActivationDynamics,
    ActivationParameters,
    ActivationSamples,
)
from emsmpc.sensing.emg_artefacts import ArtefactSettings, PulseArtefactFilter
from emsmpc.sensing.emg_filters import (
    EnvelopeSettings,
    OnlineEnvelope,
    check_sample_rate,
    envelope_offline,
)

#: Relative spread of the sampling interval a recording may have (jitter), beyond which
#: it is refused as not uniformly sampled.
SAMPLING_JITTER = 0.01


@dataclass(frozen=True)
class EmgSettings:
    """Every setting of the EMG path.

    Attributes:
        envelope: the filters (:class:`~emsmpc.sensing.emg_filters.EnvelopeSettings`).
        artefacts: blanking and templates
            (:class:`~emsmpc.sensing.emg_artefacts.ArtefactSettings`).
        activation: CEINMS's activation model, the same for every channel
            (:class:`~emsmpc.sensing.emg_activation.ActivationParameters`).
    """

    envelope: EnvelopeSettings = field(default_factory=EnvelopeSettings)
    artefacts: ArtefactSettings = field(default_factory=ArtefactSettings)
    activation: ActivationParameters = field(default_factory=ActivationParameters)

    def __post_init__(self) -> None:
        for name, kind in (("envelope", EnvelopeSettings), ("artefacts", ArtefactSettings),
                           ("activation", ActivationParameters)):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"{name} must be a {kind.__name__}, got "
                                  f"{getattr(self, name)!r}")


def checked_channels(channels: Sequence[EmgChannel]) -> tuple[EmgChannel, ...]:
    """``channels`` as a tuple of distinct :class:`EmgChannel` (at least one)."""
    out = tuple(channels)
    if not out or not all(isinstance(c, EmgChannel) for c in out):
        raise ConfigError(
            f"channels must be one or more EmgChannel (a subject's emg table), got {channels!r}"
        )
    names = [c.name for c in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"channels must be distinct, got {dup} twice")
    return out


def channel_groups(channels: Sequence[EmgChannel]) -> tuple[str, ...]:
    """The groups the channels record, in the canonical muscle-group order."""
    have = {c.group for c in channels}
    return tuple(g for g in MUSCLE_GROUP_NAMES if g in have)


def _checked_pulses(pulses: Mapping[str, Sequence[float]] | None,
                    groups: Sequence[str]) -> dict[str, np.ndarray]:
    if pulses is None:
        return {}
    if not isinstance(pulses, Mapping):
        raise ConfigError(f"pulses must map a muscle group to pulse times (s), got {pulses!r}")
    out = {}
    for group, times in pulses.items():
        if group not in MUSCLE_GROUP_NAMES:
            raise ConfigError(f"pulses: {group!r} is not a muscle group; allowed: "
                              f"{', '.join(MUSCLE_GROUP_NAMES)}")
        if group in groups:  # a stimulated group without an EMG channel: nothing to clean
            out[group] = np.asarray(times, dtype=float).reshape(-1)
    return out


def sampling_rate(t: np.ndarray) -> float:
    """Hz, 1 / the median sampling interval of t (K,) s, once t is finite, strictly
    increasing and uniform within :data:`SAMPLING_JITTER`; else ConfigError naming the
    first bad sample."""
    tt = np.asarray(t, dtype=float).reshape(-1)
    if tt.size < 2:
        raise ConfigError(f"an EMG recording needs at least 2 samples, got {tt.size}")
    fault = time_fault(tt)
    if fault is not None:
        k = fault[1]
        raise ConfigError(f"time is {fault[0]} at sample {k} (t = {tt[k]!r} s)")
    dt = np.diff(tt)
    med = float(np.median(dt))
    off = np.abs(dt - med) > SAMPLING_JITTER * med
    if np.any(off):
        k = int(np.argmax(off)) + 1
        raise ConfigError(
            f"time is not uniformly sampled: sample {k} (t = {tt[k]:.6g} s) comes "
            f"{dt[k - 1]:.6g} s after the previous one, the median interval is {med:.6g} s"
        )
    return 1.0 / med


@dataclass(frozen=True)
class EmgResult:
    """A whole recording processed (:func:`process_emg`).

    Attributes:
        channels: (m,) the channels, in the samples' column order.
        groups: (G,) the groups they record (canonical order).
        fs_hz: Hz, the sampling rate.
        t: (K,) s.
        raw: (K, m) the samples as given.
        cleaned: (K, m) after the artefact stage (equal to raw on unstimulated channels).
        mask: (K, m) 1 where a sample counts, 0 blanked.
        excitation: (K, m) volitional excitation in [0, 1] (zero-phase envelope / MVC).
        evoked_excitation: (K, m) the removed evoked part's envelope / MVC.
        activation: per channel, on the activation grid: t (J,), u (J, m), a (J, m).
        group_activation: (J, G) the mean of ``activation.a`` over each group's channels.
        pulses: group -> (P,) s, the pulses used.
    """

    channels: tuple[EmgChannel, ...]
    groups: tuple[str, ...]
    fs_hz: float
    t: np.ndarray
    raw: np.ndarray
    cleaned: np.ndarray
    mask: np.ndarray
    excitation: np.ndarray
    evoked_excitation: np.ndarray
    activation: ActivationSamples
    group_activation: np.ndarray
    pulses: dict[str, np.ndarray]


def _group_matrix(channels: Sequence[EmgChannel], groups: Sequence[str]) -> np.ndarray:
    """(m, G) averaging weights: channel c's share of its group."""
    W = np.zeros((len(channels), len(groups)))
    for c, ch in enumerate(channels):
        W[c, groups.index(ch.group)] = 1.0
    return W / W.sum(axis=0, keepdims=True)


def _group_filter(channels: Sequence[EmgChannel], group: str, fs: float,
                  settings: ArtefactSettings) -> tuple[np.ndarray, PulseArtefactFilter]:
    """(the group's channel columns, one artefact filter for them all)."""
    cols = np.array([c for c, ch in enumerate(channels) if ch.group == group])
    return cols, PulseArtefactFilter(fs, settings, n_channels=cols.size)


def _clean(filters: Mapping[str, tuple[np.ndarray, PulseArtefactFilter]], t: np.ndarray,
           x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cleaned, mask, evoked = x.copy(), np.ones_like(x), np.zeros_like(x)
    for cols, f in filters.values():
        part = f.process(t, x[:, cols])
        cleaned[:, cols], mask[:, cols], evoked[:, cols] = part.cleaned, part.mask, part.evoked
    return cleaned, mask, evoked


def process_emg(
    t: np.ndarray,
    samples: np.ndarray,
    channels: Sequence[EmgChannel],
    settings: EmgSettings | None = None,
    pulses: Mapping[str, Sequence[float]] | None = None,
) -> EmgResult:
    """A whole recording, offline (module docstring).

    Args:
        t: (K,) s, uniformly sampled at >= 500 Hz.
        samples: (K, m) raw EMG in the recording's unit, columns in ``channels`` order.
        channels: (m,) the channels (name, group, MVC in the recording's unit).
        settings: the path's settings (default :class:`EmgSettings`).
        pulses: group -> (P,) s, the stimulation pulses (None: no stimulation).

    Returns:
        EmgResult.
    """
    s = settings or EmgSettings()
    chans = checked_channels(channels)
    tt = np.asarray(t, dtype=float).reshape(-1)
    x = np.asarray(samples, dtype=float)
    x = x[:, None] if x.ndim == 1 else x
    if x.shape != (tt.size, len(chans)):
        raise ConfigError(f"samples must have shape (K, m) = {(tt.size, len(chans))}, got "
                          f"{x.shape}")
    bad = first_non_finite(x)
    if bad is not None:
        k, c = bad
        raise ConfigError(f"sample {k} (t = {tt[k]:.6g} s) of channel {chans[c].name} is "
                          f"{x[k, c]}; every sample must be finite")
    fs = check_sample_rate(sampling_rate(tt), "the sampling rate")
    groups = channel_groups(chans)
    used = _checked_pulses(pulses, groups)
    filters = {g: _group_filter(chans, g, fs, s.artefacts) for g in used}
    for g, (_, f) in filters.items():
        f.add_pulses(used[g])
    cleaned, mask, evoked = _clean(filters, tt, x)
    mvc = np.array([c.mvc for c in chans])
    exc = envelope_offline(cleaned, fs, mvc, s.envelope, mask)
    evoked_exc = envelope_offline(evoked, fs, mvc, s.envelope, mask, upper=None)
    act = ActivationDynamics(s.activation, len(chans)).push(tt, exc)
    return EmgResult(chans, groups, fs, tt, x, cleaned, mask, exc, evoked_exc, act,
                     act.a @ _group_matrix(chans, groups), used)


@dataclass(frozen=True)
class EmgBlock:
    """Every number of one online block (:meth:`EmgActivation.process`).

    Attributes:
        t: (n,) s, the samples' times.
        cleaned, mask, evoked: (n, m) the artefact stage's output.
        excitation: (n, m) volitional excitation in [0, 1] (causal).
        evoked_excitation: (n, m) the evoked part's envelope / MVC (causal).
        activation: the grid points the block completed: t (J,), u (J, m), a (J, m).
        group_activation: (J, G) per group.
    """

    t: np.ndarray
    cleaned: np.ndarray
    mask: np.ndarray
    evoked: np.ndarray
    excitation: np.ndarray
    evoked_excitation: np.ndarray
    activation: ActivationSamples
    group_activation: np.ndarray


@dataclass(frozen=True)
class EmgEstimate:
    """The latest estimate of an EMG stream (:meth:`EmgActivation.update`).

    Attributes:
        t: s, the time of ``activation`` (an activation grid time, delay included);
            NaN before the first grid point.
        groups: (G,) the muscle groups.
        activation: (G,) volitional activation per group, in [0, 1] (NaN when invalid).
        excitation: (m,) the latest volitional excitation per channel.
        evoked_excitation: (m,) the latest evoked envelope / MVC per channel.
        valid: False when the last block was refused (NaN samples, time not advancing);
            its samples were not used and ``fault`` says why.
        fault: "" or the reason.
    """

    t: float
    groups: tuple[str, ...]
    activation: np.ndarray
    excitation: np.ndarray
    evoked_excitation: np.ndarray
    valid: bool = True
    fault: str = ""

    def group(self, name: str) -> float:
        """The volitional activation of the group ``name``."""
        if name not in self.groups:
            raise ConfigError(f"no EMG channel records {name!r}; groups: {list(self.groups)}")
        return float(self.activation[self.groups.index(name)])


class EmgActivation:
    """An EMG stream -> volitional activation per muscle group, causal (module docstring).

    Args:
        channels: (m,) the channels, in the samples' column order.
        fs_hz: Hz, >= 500, the EMG's sampling rate.
        settings: the path's settings (default :class:`EmgSettings`).

    ``update`` and ``process`` carry every state (artefact templates, filter states, the
    activation recursion and its clock): a stream fed sample by sample or in blocks of
    any size gives the same numbers.
    """

    def __init__(
        self,
        channels: Sequence[EmgChannel],
        fs_hz: float,
        settings: EmgSettings | None = None,
    ) -> None:
        self.settings = settings or EmgSettings()
        self.channels = checked_channels(channels)
        self.groups = channel_groups(self.channels)
        self.fs_hz = check_sample_rate(fs_hz)
        m = len(self.channels)
        self._W = _group_matrix(self.channels, self.groups)
        mvc = np.array([c.mvc for c in self.channels])
        # One envelope for the volitional (columns :m, clipped at 1) and the evoked
        # (columns m:, not clipped) parts: one filter call per stage.
        self._envelope = OnlineEnvelope(self.fs_hz, 2 * m, np.concatenate([mvc, mvc]),
                                        self.settings.envelope,
                                        upper=np.concatenate([np.ones(m), np.full(m, np.inf)]))
        self._activation = ActivationDynamics(self.settings.activation, m)
        self._filters: dict[str, tuple[np.ndarray, PulseArtefactFilter]] = {}
        self._last_t = -math.inf
        G = len(self.groups)
        self.last = EmgEstimate(math.nan, self.groups, np.full(G, math.nan), np.zeros(m),
                                np.zeros(m))
        self._last_activation = np.full(G, math.nan)
        self._last_activation_t = math.nan
        self.fault = ""

    def add_pulses(self, pulses: Mapping[str, Sequence[float]]) -> None:
        """Announce stimulation pulses, group -> times (s), before their samples arrive
        (groups without an EMG channel are ignored)."""
        for group, times in _checked_pulses(pulses, self.groups).items():
            if group not in self._filters:
                self._filters[group] = _group_filter(self.channels, group, self.fs_hz,
                                                     self.settings.artefacts)
            self._filters[group][1].add_pulses(times)

    def _times(self, t: float | np.ndarray, n: int) -> np.ndarray:
        tt = np.asarray(t, dtype=float)
        if tt.ndim == 0:
            return float(tt) - (n - 1 - np.arange(n)) / self.fs_hz
        tt = tt.reshape(-1)
        if tt.size != n:
            raise ConfigError(f"t must be one time (the last sample's) or {n} times, got "
                              f"{tt.size}")
        return tt

    def _checked_block(self, t: float | np.ndarray,
                       samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(samples, dtype=float)
        m = len(self.channels)
        x = x.reshape(1, -1) if x.ndim == 1 else x
        if x.ndim != 2 or x.shape[1] != m:
            raise ConfigError(f"samples must have shape (n, {m}) (or ({m},) for one sample), "
                              f"got {np.shape(samples)}")
        tt = self._times(t, x.shape[0])
        bad = first_non_finite(x)
        if bad is not None:
            k, c = bad
            raise ConfigError(f"sample at t = {tt[k]:.6g} s of channel {self.channels[c].name} "
                              f"is {x[k, c]}")
        fault = time_fault(np.concatenate([[self._last_t], tt]) if math.isfinite(self._last_t)
                           else tt)
        if fault is not None:
            raise ConfigError(f"time is {fault[0]}: t = {tt.min():.6g} s does not follow "
                              f"the previous sample at {self._last_t:.6g} s"
                              if fault[0] == "not increasing" else f"time is {fault[0]}")
        return tt, x

    def process(self, t: float | np.ndarray, samples: np.ndarray,
                pulses: Mapping[str, Sequence[float]] | None = None) -> EmgBlock:
        """The next n samples (n, m) (or (m,)), at times t: (n,) s, or one number, the
        last sample's time (the others 1 / fs_hz apart); ``pulses`` as in
        :meth:`add_pulses`, announced before the samples are processed. Raises
        ConfigError on NaN samples or time that does not advance (nothing is used)."""
        tt, x = self._checked_block(t, samples)
        if pulses:
            self.add_pulses(pulses)
        cleaned, mask, evoked = _clean(self._filters, tt, x)
        m = len(self.channels)
        both = self._envelope.process(np.hstack([cleaned, evoked]), np.hstack([mask, mask]))
        exc, evoked_exc = both[:, :m], both[:, m:]
        act = self._activation.push(tt, exc)
        self._last_t = float(tt[-1])
        ga = act.a @ self._W
        if act.t.size:
            self._last_activation = ga[-1]
            self._last_activation_t = float(act.t[-1])
        self.last = EmgEstimate(self._last_activation_t, self.groups,
                                self._last_activation.copy(), exc[-1].copy(),
                                evoked_exc[-1].copy())
        self.fault = ""
        return EmgBlock(tt, cleaned, mask, evoked, exc, evoked_exc, act, ga)

    def update(self, t: float | np.ndarray, samples: np.ndarray,
               pulses: Mapping[str, Sequence[float]] | None = None) -> EmgEstimate:
        """Like :meth:`process`, returning the latest :class:`EmgEstimate`; a block with
        a NaN sample or a time that does not advance is not used and gives an invalid
        estimate (NaN activation, ``fault`` set) instead of raising."""
        try:
            self.process(t, samples, pulses)
        except ConfigError as exc:
            self.fault = str(exc)
            G = len(self.groups)
            m = len(self.channels)
            return EmgEstimate(self._last_activation_t, self.groups, np.full(G, math.nan),
                               np.full(m, math.nan), np.full(m, math.nan), False, self.fault)
        return self.last


__all__ = [
    "SAMPLING_JITTER",
    "EmgActivation",
    "EmgBlock",
    "EmgEstimate",
    "EmgResult",
    "EmgSettings",
    "channel_groups",
    "checked_channels",
    "process_emg",
    "sampling_rate",
]
