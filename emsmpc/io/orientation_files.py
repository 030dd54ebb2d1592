"""IMU orientation files (OpenSim quaternion ``.sto``, as OpenSense reads them) and
OpenSim Motion (``.mot``) files of coordinate values.

Orientation file
----------------
The format of OpenSim's ``STOFileAdapter_<SimTK::Quaternion>`` (what
``opensim.STOFileAdapterQuaternion.write`` writes and ``opensim.TimeSeriesTableQuaternion``
reads)::

    DataRate=100.000000          <- optional: samples per second (Hz), > 0
    DataType=Quaternion          <- required (OpenSim refuses the file without it)
    version=3
    OpenSimVersion=4.6-...       <- OpenSim writes its build string here
    endheader
    time<TAB>pelvis_imu<TAB>femur_r_imu     <- time, then one column per IMU
    0<TAB>0.9999,0.001,0.01,0<TAB>...       <- each cell w,x,y,z (scalar first)

The header is parsed as :func:`emsmpc.io.opensim.read_storage` parses it (same rules,
same code); a first line without a value is the table's name (OpenSim keeps it as the
metadata ``header``). Columns are separated by tabs (by white space if the labels line
has no tab); spaces around the commas of a cell are allowed. Every cell must be a
finite unit quaternion: NaN cells (rows OpenSense writes where an IMU has no
orientation) are refused, and the norm must be 1 within
:data:`QUATERNION_NORM_TOLERANCE`. Cells within the tolerance are divided by their
norm, except those whose norm is 1 to rounding (within 1e-12), which are kept bit for
bit so that a file written by :func:`write_orientations` reads back exactly. (OpenSim's
own reader normalises every cell silently, whatever its norm.)

Motion file
-----------
:func:`write_motion` writes coordinate values in the Storage format the module
docstring of :mod:`emsmpc.io.opensim` describes (name line, ``version=1``, ``nRows``,
``nColumns``, ``inDegrees``, ``endheader``, then ``time`` and one column per
coordinate), readable by :func:`emsmpc.io.opensim.read_storage`,
:func:`emsmpc.io.opensim.load_reference` and OpenSim (``opensim.Storage``,
``opensim.TimeSeriesTable``).

Numbers are written with Python's ``repr`` (the shortest text that reads back as the
same double), so our own round trip is exact.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emsmpc.checks import time_fault
from emsmpc.errors import ConfigError
from emsmpc.io.opensim import _check_header_counts, _read_storage_header
from emsmpc.io.reference_files import check_file_times, describe_file
from emsmpc.sensing.imu_setup import QUATERNION_NORM_TOLERANCE, rotations_from_quaternions

#: The ``DataType`` of orientation files.
QUATERNION_DATA_TYPE = "Quaternion"
#: The OpenSim version our files name (``OpenSimVersion=``).
WRITTEN_OPENSIM_VERSION = "4.6"
# |norm - 1| up to which a cell counts as unit already and is kept as written.
_UNIT_TO_ROUNDING = 1e-12


@dataclass(frozen=True, eq=False)
class OrientationTable:
    """IMU orientations over time, as read from (or to be written to) a quaternion file.

    Attributes:
        path: the file, None for a table not read from one.
        time: (K,) s, strictly increasing.
        labels: (m,) the column labels, e.g. ``pelvis_imu`` (OpenSense: ``<body>_imu``).
        quaternions: (K, m, 4) unit quaternions, scalar first (w, x, y, z).
        data_rate: Hz, the header's ``DataRate``; None without one.
        lines: (K,) the file line (1-based) of each row.
        header: every ``key=value`` header line, as text.
    """

    path: Path | None
    time: np.ndarray
    labels: tuple[str, ...]
    quaternions: np.ndarray
    data_rate: float | None = None
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    header: dict[str, str] = field(default_factory=dict)

    def _describe(self) -> str:
        return describe_file(self.path) if self.path is not None else "the orientation table"

    def rotations(self) -> np.ndarray:
        """(K, m, 3, 3) the rotation matrices of the quaternions (each maps vectors from
        the IMU's frame to the frame its orientation is given in)."""
        k, m = self.quaternions.shape[:2]
        if k * m == 0:
            return np.zeros((k, m, 3, 3))
        return rotations_from_quaternions(self.quaternions)

    def column(self, label: str) -> np.ndarray:
        """(K, 4) the quaternions (w, x, y, z) of the column ``label``."""
        self.require((label,), what="this look-up")
        return self.quaternions[:, self.labels.index(label)]

    def require(self, labels: Sequence[str], what: str = "this use") -> None:
        """ConfigError naming the file, the missing label(s) and the labels present if
        any of ``labels`` is not a column; ``what`` names what needs them."""
        if isinstance(labels, str):
            labels = (labels,)
        missing = [label for label in labels if label not in self.labels]
        if missing:
            noun = "column" if len(missing) == 1 else "columns"
            raise ConfigError(
                f"{self._describe()} has no {noun} {', '.join(missing)} (it has "
                f"{', '.join(self.labels) or 'none'}); {what} needs {', '.join(labels)}"
            )


def _split(line: str, tabs: bool) -> list[str]:
    text = line.strip()
    return [c.strip() for c in text.split("\t")] if tabs else text.split()


def _quaternion_cell(path: Path, cell: str, line: int, label: str) -> np.ndarray:
    """The unit quaternion (4,) of one cell, or ConfigError naming file, line, column."""
    parts = cell.split(",")
    try:
        if len(parts) != 4:
            raise ValueError
        q = np.array([float(p) for p in parts])
    except ValueError:
        raise ConfigError(
            f"{describe_file(path)} line {line}, column {label}: {cell!r} is not a quaternion "
            "(4 comma-separated numbers w,x,y,z)"
        ) from None
    if not np.all(np.isfinite(q)):
        raise ConfigError(
            f"{describe_file(path)} line {line}, column {label}: the quaternion {cell} is not "
            "finite; NaN rows (an IMU without an orientation) must be removed or filled "
            "before use"
        )
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ConfigError(
            f"{describe_file(path)} line {line}, column {label}: the quaternion {cell} has "
            f"norm {norm:.6g}; a unit quaternion's norm must be 1 within "
            f"{QUATERNION_NORM_TOLERANCE:g}"
        )
    return q if abs(norm - 1.0) <= _UNIT_TO_ROUNDING else q / norm


def read_orientations(path: str | Path) -> OrientationTable:
    """Read an OpenSim quaternion ``.sto`` file (format in the module docstring).

    Returns:
        OrientationTable with time (K,) s and quaternions (K, m, 4), w first.
    """
    path = Path(path)
    head = _read_storage_header(path, what="orientation")
    where = describe_file(path)
    header = head.header
    data_type = header.get("DataType")
    if data_type is None:
        raise ConfigError(
            f"{where} has no DataType line before 'endheader' (line {head.end + 1}); OpenSim "
            f"orientation files say DataType={QUATERNION_DATA_TYPE}"
        )
    if data_type != QUATERNION_DATA_TYPE:
        raise ConfigError(
            f"{where} line {head.key_lines['DataType']}: DataType is {data_type!r}; "
            f"orientation files hold DataType={QUATERNION_DATA_TYPE} (cells w,x,y,z)"
        )
    data_rate = None
    if "DataRate" in header:
        text = header["DataRate"]
        try:
            data_rate = float(text)
        except ValueError:
            data_rate = math.nan
        if not (math.isfinite(data_rate) and data_rate > 0):
            raise ConfigError(
                f"{where} line {head.key_lines['DataRate']}: DataRate must be a positive "
                f"number of samples per second (Hz), got {text!r}"
            )
    body = [(i + 1, ln) for i, ln in enumerate(head.lines) if i > head.end and ln.strip()]
    if not body:
        raise ConfigError(f"{where} has no column labels after 'endheader'")
    labels_line, text = body[0]
    tabs = "\t" in text
    labels = tuple(_split(text, tabs))
    if labels[0] != "time":
        raise ConfigError(
            f"{where} line {labels_line}: the first column must be time, got {labels[0]!r}"
        )
    dup = sorted({c for c in labels if labels.count(c) > 1})
    if dup:
        raise ConfigError(f"{where} line {labels_line} names the column(s) {dup} twice")
    if len(labels) < 2:
        raise ConfigError(
            f"{where} line {labels_line} has only the time column; no orientation columns"
        )
    if len(body) < 2:
        raise ConfigError(
            f"{where} has no data rows after its column labels (line {labels_line})"
        )
    times, quats, row_lines = [], [], []
    for line_no, text in body[1:]:
        cells = _split(text, tabs)
        if len(cells) != len(labels):
            which = (f"no cell for column {labels[len(cells)]}" if len(cells) < len(labels)
                     else f"cells after the last column, {labels[-1]}")
            raise ConfigError(
                f"{where} line {line_no} has {len(cells)} cells for the {len(labels)} "
                f"columns (time and {len(labels) - 1} orientations) of line {labels_line}: "
                f"{which}"
            )
        try:
            times.append(float(cells[0]))
        except ValueError:
            raise ConfigError(
                f"{where} line {line_no}, column time: {cells[0]!r} is not a number"
            ) from None
        quats.append([_quaternion_cell(path, cell, line_no, label)
                      for label, cell in zip(labels[1:], cells[1:], strict=True)])
        row_lines.append(line_no)
    _check_header_counts(path, header, len(row_lines), len(labels))
    t = np.array(times, dtype=float)
    lines = np.array(row_lines, dtype=int)
    check_file_times(path, t, lines)
    return OrientationTable(path, t, labels[1:], np.array(quats, dtype=float), data_rate,
                            lines, dict(header))


def _number(value: float) -> str:
    """The shortest text that reads back as the same double."""
    return repr(float(value))


def _checked_time(time: np.ndarray) -> np.ndarray:
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ConfigError(f"time must have shape (K,) with K >= 1, got shape {t.shape}")
    fault = time_fault(t)
    if fault is not None and fault[0] == "not finite":
        k = fault[1]
        raise ConfigError(f"time must be finite, got time[{k}] = {t[k]}")
    if fault is not None:
        k = fault[1]
        raise ConfigError(
            f"time must be strictly increasing, got time[{k}] = {t[k]!r} after "
            f"time[{k - 1}] = {t[k - 1]!r}"
        )
    return t


def _checked_labels(labels: Sequence[str], what: str) -> tuple[str, ...]:
    if isinstance(labels, str):
        raise ConfigError(f"{what} must be a sequence of column labels, got the string "
                          f"{labels!r}")
    out = tuple(labels)
    if not out:
        raise ConfigError(f"{what} must name at least one column")
    for label in out:
        if (not isinstance(label, str) or not label or label == "time"
                or any(c.isspace() or c in ",=" for c in label)):
            raise ConfigError(
                f"{what} must be non-empty texts without white space, commas or '=' and not "
                f"'time', got {label!r}"
            )
    dup = sorted({c for c in out if out.count(c) > 1})
    if dup:
        raise ConfigError(f"{what} must be distinct, got {dup} twice")
    return out


def _checked_name(name: str) -> str:
    if (not isinstance(name, str) or not name or name == "endheader"
            or any(c.isspace() or c == "=" for c in name)):
        raise ConfigError(
            f"name must be one word without white space or '=' (the file's first line), "
            f"got {name!r}"
        )
    return name


def _write_lines(path: Path, lines: Sequence[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_orientations(
    path: str | Path,
    time: np.ndarray,
    labels: Sequence[str],
    quaternions: np.ndarray,
    data_rate: float | None = None,
    name: str | None = None,
) -> Path:
    """Write an OpenSim quaternion ``.sto`` file (format in the module docstring).

    Args:
        path: the file (its directory is created).
        time: (K,) s, finite, strictly increasing.
        labels: (m,) the column labels, e.g. ``("pelvis_imu", "femur_r_imu")``.
        quaternions: (K, m, 4) unit quaternions (norm 1 within
            :data:`QUATERNION_NORM_TOLERANCE`), scalar first (w, x, y, z); written as given.
        data_rate: Hz, written as ``DataRate`` when given.
        name: a one-word first line naming the table (OpenSim's metadata ``header``).

    Returns:
        The path written.
    """
    path = Path(path)
    t = _checked_time(time)
    names = _checked_labels(labels, "labels")
    if name is not None:
        name = _checked_name(name)
    q = np.asarray(quaternions, dtype=float)
    if q.shape != (t.size, len(names), 4):
        raise ConfigError(
            f"quaternions must have shape (K, m, 4) = {(t.size, len(names), 4)} for "
            f"{t.size} times and {len(names)} labels, got shape {q.shape}"
        )
    bad = ~np.all(np.isfinite(q), axis=2)
    if np.any(bad):
        k, j = (int(i) for i in np.argwhere(bad)[0])
        raise ConfigError(
            f"quaternions must be finite, got {q[k, j].tolist()} at time[{k}] for {names[j]}"
        )
    off = np.abs(np.linalg.norm(q, axis=2) - 1.0)
    if np.any(off > QUATERNION_NORM_TOLERANCE):
        k, j = (int(i) for i in np.argwhere(off > QUATERNION_NORM_TOLERANCE)[0])
        raise ConfigError(
            f"quaternions must be unit (norm 1 within {QUATERNION_NORM_TOLERANCE:g}), got "
            f"norm {np.linalg.norm(q[k, j]):.6g} at time[{k}] for {names[j]}"
        )
    head = [] if name is None else [name]
    if data_rate is not None:
        rate = float(data_rate)
        if not (math.isfinite(rate) and rate > 0):
            raise ConfigError(f"data_rate must be a positive number (Hz), got {data_rate!r}")
        fixed = f"{rate:.6f}"
        head.append(f"DataRate={fixed if float(fixed) == rate else _number(rate)}")
    head += [f"DataType={QUATERNION_DATA_TYPE}", "version=3",
             f"OpenSimVersion={WRITTEN_OPENSIM_VERSION}", "endheader",
             "\t".join(("time", *names))]
    rows = ["\t".join([_number(t[k])]
                      + [",".join(_number(v) for v in q[k, j]) for j in range(len(names))])
            for k in range(t.size)]
    return _write_lines(path, head + rows)


def write_motion(
    path: str | Path,
    time: np.ndarray,
    columns: Mapping[str, np.ndarray],
    *,
    in_degrees: bool = True,
    name: str = "coordinates",
) -> Path:
    """Write an OpenSim Motion (``.mot``) file of coordinate values.

    Args:
        path: the file (its directory is created).
        time: (K,) s, finite, strictly increasing.
        columns: OpenSim coordinate name (e.g. ``knee_angle_r``) -> (K,) values in rad.
        in_degrees: write the values in degrees (``inDegrees=yes``; every column is then
            taken for an angle) or as given (``inDegrees=no``: rad, and m for
            translational coordinates).
        name: the table's name, one word (the file's first line).

    Returns:
        The path written.
    """
    path = Path(path)
    t = _checked_time(time)
    if not isinstance(columns, Mapping):
        raise ConfigError(
            f"columns must be a mapping of coordinate name to values, got "
            f"{type(columns).__name__}"
        )
    labels = _checked_labels(tuple(columns), "columns")
    checked_name = _checked_name(name)
    values = []
    for label in labels:
        v = np.asarray(columns[label], dtype=float)
        if v.shape != t.shape:
            raise ConfigError(
                f"columns[{label!r}] must have shape (K,) = {t.shape} like time, got shape "
                f"{v.shape}"
            )
        bad = ~np.isfinite(v)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ConfigError(f"columns[{label!r}] must be finite, got {v[k]} at time[{k}]")
        values.append(np.degrees(v) if in_degrees else v)
    data = np.column_stack(values)
    head = [checked_name, "version=1", f"nRows={t.size}", f"nColumns={len(labels) + 1}",
            f"inDegrees={'yes' if in_degrees else 'no'}", "endheader",
            "\t".join(("time", *labels))]
    rows = ["\t".join([_number(t[k]), *(_number(v) for v in data[k])]) for k in range(t.size)]
    return _write_lines(path, head + rows)
