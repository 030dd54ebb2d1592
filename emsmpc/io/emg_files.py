"""EMG recordings (CSV, OpenSim .sto/.mot, C3D analog channels), pulse files, and the
``emsmpc emg`` outputs.

Recording formats (one time axis, one column per channel; the channel names are those
of the subject file's ``[emg]`` table):

- **CSV** (``.csv``): one header row, ``time`` or ``time_s`` (s) and one column per
  channel, then one row per sample; blank lines and lines starting with ``#`` are
  skipped. Samples in the recording's unit (V in the files emsmpc writes).
- **OpenSim Storage** (``.sto``, ``.mot``): a header ending in ``endheader``, then
  ``time`` and the channels, read by :func:`emsmpc.io.opensim.read_storage` (the reader
  of exercise files; CEINMS reads its EMG from such files too).
- **C3D** (``.c3d``): the analog channels, through the optional ``ezc3d``
  (``pip install "emsmpc[c3d]"``), their labels the channel names; time from the file's
  first frame and the analog rate.

Every recording must be finite (no NaN sample), strictly increasing in time, uniformly
sampled (within 1 %) at 500 Hz or more; a bad one is refused with one line naming the
file, the line (the sample, in a C3D file) and the channel.

Pulse file (``--pulses``, CSV): columns ``time_s`` and ``group``, one row per
stimulation pulse, e.g. ``0.020,knee_extensors``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from emsmpc.checks import first_non_finite
from emsmpc.errors import ConfigError
from emsmpc.io.opensim import OPENSIM_SUFFIXES, read_storage
from emsmpc.io.reference_files import (
    CSV_TIME_COLUMNS,
    check_file_times,
    describe_file,
    read_csv_table,
)
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES
from emsmpc.models.subject import EmgChannel
from emsmpc.sensing.emg import SAMPLING_JITTER, EmgResult
from emsmpc.sensing.emg_filters import MIN_SAMPLE_RATE_HZ

#: Suffixes :func:`read_emg` reads.
EMG_SUFFIXES: tuple[str, ...] = (".csv", *OPENSIM_SUFFIXES, ".c3d")


@dataclass(frozen=True, eq=False)
class EmgRecording:
    """An EMG recording as read.

    Attributes:
        path: the file (None for a recording not read from one).
        time: (K,) s, strictly increasing, uniform.
        labels: (m,) the channel names.
        samples: (K, m) in the recording's unit.
        fs_hz: Hz, the sampling rate (1 / the median interval).
        lines: (K,) where each sample is: the file line (1-based) of text files, the
            sample index of C3D files.
        where: "line" or "sample", what ``lines`` counts.
    """

    path: Path | None
    time: np.ndarray
    labels: tuple[str, ...]
    samples: np.ndarray
    fs_hz: float
    lines: np.ndarray
    where: str = "line"

    def _describe(self) -> str:
        return describe_file(self.path) if self.path is not None else "the EMG recording"

    def select(self, channels: Sequence[EmgChannel]) -> np.ndarray:
        """(K, len(channels)) the columns of ``channels``, in their order; ConfigError
        naming the file, the unknown channel(s) and the channels it has."""
        names = [c.name for c in channels]
        missing = [n for n in names if n not in self.labels]
        if missing:
            noun = "channel" if len(missing) == 1 else "channels"
            raise ConfigError(
                f"{self._describe()} has no {noun} {', '.join(missing)} (named in the "
                f"subject's [emg] table); its channels: {', '.join(self.labels)}"
            )
        return self.samples[:, [self.labels.index(n) for n in names]]


def _check_recording(path: Path, t: np.ndarray, labels: Sequence[str], x: np.ndarray,
                     lines: np.ndarray, where: str = "line") -> float:
    """The sampling rate (Hz) once the recording passes the module docstring's checks."""
    name = describe_file(path)
    if t.size < 2:
        raise ConfigError(f"{name} has {t.size} sample(s); an EMG recording needs at least 2")
    if where == "line":
        check_file_times(path, t, lines)
    else:
        bad = np.flatnonzero(~np.isfinite(t) | np.append(False, np.diff(t) <= 0))
        if bad.size:
            raise ConfigError(f"time in {name} is not finite and strictly increasing at "
                              f"sample {lines[bad[0]]}")
    bad = first_non_finite(x)
    if bad is not None:
        k, c = bad
        raise ConfigError(f"{name} {where} {lines[k]}, channel {labels[c]}: the sample is "
                          f"{x[k, c]}; every sample must be finite")
    dt = np.diff(t)
    med = float(np.median(dt))
    fs = 1.0 / med
    if fs < MIN_SAMPLE_RATE_HZ:
        raise ConfigError(
            f"{name} is sampled at {fs:.6g} Hz ({where}s {lines[0]} to {lines[-1]}, median "
            f"interval {med * 1e3:.4g} ms); EMG needs at least {MIN_SAMPLE_RATE_HZ:g} Hz"
        )
    off = np.abs(dt - med) > SAMPLING_JITTER * med
    if np.any(off):
        k = int(np.argmax(off)) + 1
        raise ConfigError(
            f"{name} {where} {lines[k]}: t = {t[k]:.6g} s comes {dt[k - 1] * 1e3:.4g} ms after "
            f"the previous sample; the recording must be uniformly sampled (median "
            f"interval {med * 1e3:.4g} ms)"
        )
    return fs


def _cell(path: Path, text: str, line: int, column: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"{describe_file(path)} line {line}, column {column}: "
                          f"{text.strip()!r} is not a number") from None


def _read_csv(path: Path) -> EmgRecording:
    header_line, names, rows = read_csv_table(path, "EMG recording")
    time_cols = [c for c in CSV_TIME_COLUMNS if c in names]
    if len(time_cols) != 1:
        raise ConfigError(f"{describe_file(path)} line {header_line} needs exactly one time "
                          f"column, named {' or '.join(CSV_TIME_COLUMNS)} (s); its columns: "
                          f"{names}")
    ti = names.index(time_cols[0])
    labels = [n for i, n in enumerate(names) if i != ti]
    if not labels:
        raise ConfigError(f"{describe_file(path)} line {header_line} has no channel column")
    t, x, lines = [], [], []
    for line, row in rows:
        if len(row) != len(names):
            raise ConfigError(f"{describe_file(path)} line {line} has {len(row)} cells, the "
                              f"header {len(names)}")
        t.append(_cell(path, row[ti], line, names[ti]))
        x.append([_cell(path, row[i], line, n) for i, n in enumerate(names) if i != ti])
        lines.append(line)
    tt = np.array(t, dtype=float)
    xx = np.array(x, dtype=float).reshape(len(lines), len(labels))
    ll = np.array(lines, dtype=int)
    fs = _check_recording(path, tt, labels, xx, ll)
    return EmgRecording(path, tt, tuple(labels), xx, fs, ll)


def _read_storage(path: Path) -> EmgRecording:
    table = read_storage(path)
    if "time" not in table.labels:
        raise ConfigError(f"{describe_file(path)} has no 'time' column; its columns: "
                          f"{list(table.labels)}")
    labels = tuple(c for c in table.labels if c != "time")
    if not labels:
        raise ConfigError(f"{describe_file(path)} has no channel column besides time")
    t = table.column("time")
    x = np.column_stack([table.column(c) for c in labels])
    fs = _check_recording(path, t, labels, x, table.lines)
    return EmgRecording(path, t, labels, x, fs, table.lines)


def _read_c3d(path: Path) -> EmgRecording:
    try:
        import ezc3d  # optional extra
    except ModuleNotFoundError:
        raise ConfigError(
            f"reading {describe_file(path)} needs the optional package ezc3d: "
            "pip install \"emsmpc[c3d]\" (or convert the analog channels to CSV or .sto)"
        ) from None
    if not path.is_file():
        raise ConfigError(f"EMG recording {describe_file(path)} does not exist")
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises plain RuntimeError/IOError on bad files
        raise ConfigError(f"cannot read C3D {describe_file(path)}: {exc}") from None
    analog = np.asarray(c3d["data"]["analogs"], dtype=float)
    labels = tuple(str(s).strip() for s in c3d["parameters"]["ANALOG"]["LABELS"]["value"])
    if analog.size == 0 or not labels:
        raise ConfigError(f"{describe_file(path)} has no analog channels")
    x = analog[0].T  # (K, m)
    rate = float(c3d["header"]["analogs"]["frame_rate"])
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f"{describe_file(path)}: the analog rate is {rate}, not a positive "
                          "number of samples per second")
    point_rate = float(c3d["header"]["points"]["frame_rate"]) or rate
    t0 = float(c3d["header"]["points"]["first_frame"]) / point_rate
    t = t0 + np.arange(x.shape[0]) / rate
    dup = sorted({c for c in labels if labels.count(c) > 1})
    if dup:
        raise ConfigError(f"{describe_file(path)} names the analog channel(s) {dup} twice")
    idx = np.arange(x.shape[0])
    fs = _check_recording(path, t, labels, x, idx, where="sample")
    return EmgRecording(path, t, labels, x, fs, idx, where="sample")


def read_emg(path: str | Path) -> EmgRecording:
    """An EMG recording by suffix: .csv, .sto/.mot or .c3d (module docstring)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _read_csv(path)
    if suffix in OPENSIM_SUFFIXES:
        return _read_storage(path)
    if suffix == ".c3d":
        return _read_c3d(path)
    raise ConfigError(f"{describe_file(path)} has the suffix {path.suffix!r}; EMG recordings "
                      f"must be one of {list(EMG_SUFFIXES)}")


def read_pulses(path: str | Path) -> dict[str, np.ndarray]:
    """group -> (P,) s, sorted, from a pulse file (columns ``time_s``, ``group``)."""
    path = Path(path)
    header_line, names, rows = read_csv_table(path, "pulse file")
    if sorted(names) != ["group", "time_s"]:
        raise ConfigError(f"{describe_file(path)} line {header_line}: a pulse file has the "
                          f"columns time_s and group, got {names}")
    ti, gi = names.index("time_s"), names.index("group")
    out: dict[str, list[float]] = {}
    for line, row in rows:
        if len(row) != 2:
            raise ConfigError(f"{describe_file(path)} line {line} has {len(row)} cells, not 2")
        group = row[gi].strip()
        if group not in MUSCLE_GROUP_NAMES:
            raise ConfigError(f"{describe_file(path)} line {line}, column group: {group!r} is "
                              f"not a muscle group; allowed: {', '.join(MUSCLE_GROUP_NAMES)}")
        value = _cell(path, row[ti], line, "time_s")
        if not math.isfinite(value):
            raise ConfigError(f"{describe_file(path)} line {line}, column time_s: {value} is "
                              "not finite")
        out.setdefault(group, []).append(value)
    return {g: np.sort(np.array(v)) for g, v in out.items()}


def _number(value: float) -> str:
    return repr(float(value))


def _write_csv(path: Path, header: Sequence[str], columns: Sequence[np.ndarray],
               comments: Sequence[str] = ()) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = np.column_stack(columns) if columns else np.zeros((0, 0))
    lines = [f"# {c}" for c in comments] + [",".join(header)]
    lines += [",".join(_number(v) for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_emg_csv(path: str | Path, t: np.ndarray, labels: Sequence[str],
                  samples: np.ndarray, comments: Sequence[str] = ()) -> Path:
    """Write a CSV recording (``time_s`` and one column per label) that :func:`read_emg`
    reads back exactly; ``comments`` become ``#`` lines above the header."""
    x = np.asarray(samples, dtype=float)
    return _write_csv(Path(path), ["time_s", *labels],
                      [np.asarray(t, float), *(x[:, j] for j in range(x.shape[1]))], comments)


def write_pulses(path: str | Path, pulses: Mapping[str, np.ndarray]) -> Path:
    """Write a pulse file (``time_s,group``), sorted by time."""
    rows = sorted((float(p), g) for g, times in pulses.items() for p in times)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "time_s,group\n" + "".join(f"{_number(p)},{g}\n" for p, g in rows)
    path.write_text(text, encoding="utf-8")
    return path


def write_emg_results(out: str | Path, res: EmgResult) -> list[Path]:
    """``excitations.csv`` (time_s; per channel its volitional excitation and, as
    ``<channel>_evoked``, the evoked envelope / MVC) and ``activations.csv`` (time_s on
    the activation grid; per group its activation, per channel ``<channel>_activation``)
    in ``out``; the paths written."""
    out = Path(out)
    names = [c.name for c in res.channels]
    exc = _write_csv(
        out / "excitations.csv",
        ["time_s", *names, *(f"{n}_evoked" for n in names)],
        [res.t, *res.excitation.T, *res.evoked_excitation.T],
        ["volitional excitation per channel (envelope / MVC, in [0, 1]); <channel>_evoked: "
         "the removed evoked part's envelope / MVC"],
    )
    act = _write_csv(
        out / "activations.csv",
        ["time_s", *res.groups, *(f"{n}_activation" for n in names)],
        [res.activation.t, *res.group_activation.T, *res.activation.a.T],
        ["volitional activation per muscle group (mean of its channels) and per channel, "
         "CEINMS activation dynamics; time_s includes the electromechanical delay"],
    )
    return [exc, act]


def emg_summary_text(res: EmgResult, source: str = "") -> str:
    """A short text summary of a processed recording."""
    s = res.t
    lines = [f"EMG {source}".rstrip() + ":",
             f"  {s.size} samples at {res.fs_hz:.6g} Hz, {s[-1] - s[0]:.3f} s, "
             f"{len(res.channels)} channel(s)"]
    for g, p in res.pulses.items():
        rate = (p.size - 1) / (p[-1] - p[0]) if p.size > 1 and p[-1] > p[0] else math.nan
        lines.append(f"  pulses on {g}: {p.size} ({rate:.4g} Hz), blanked and templated")
    if not res.pulses:
        lines.append("  no stimulation pulses")
    lines.append("  channel  group  MVC  excitation mean / max  blanked %  evoked mean")
    for c, ch in enumerate(res.channels):
        e = res.excitation[:, c]
        lines.append(
            f"  {ch.name}  {ch.group}  {ch.mvc:.4g}  {e.mean():.3f} / {e.max():.3f}  "
            f"{100 * (1 - res.mask[:, c].mean()):.1f}  {res.evoked_excitation[:, c].mean():.3f}"
        )
    lines.append("  group  activation mean / max")
    for g, name in enumerate(res.groups):
        a = res.group_activation[:, g]
        lines.append(f"  {name}  {a.mean():.3f} / {a.max():.3f}")
    return "\n".join(lines)


__all__ = [
    "EMG_SUFFIXES",
    "EmgRecording",
    "emg_summary_text",
    "read_emg",
    "read_pulses",
    "write_emg_csv",
    "write_emg_results",
    "write_pulses",
]
