"""Exercise references from our CSV files, and the checks every reference file shares.

CSV reference file
------------------
Comma separated, one header row of column names, then one row per sample; lines whose
first cell starts with ``#`` and blank lines are skipped (use them for notes)::

    # knee extension, seated
    time_s,knee_flexion_deg
    0.0,90.0
    0.1,89.9
    ...

- time: one column named ``time`` or ``time_s``, in seconds, finite and strictly
  increasing (both names in one file is an error).
- angles: a column per requested joint, named by our joint name with its unit,
  ``<joint>_deg`` or ``<joint>_rad`` (e.g. ``knee_flexion_deg``), in our sign conventions
  (:data:`emsmpc.models.subject.JOINT_NAMES`: hip_rotation + internal, hip_abduction +
  abduction, hip_flexion + flexion, knee_flexion + flexion with 0 straight,
  ankle_dorsiflexion + dorsiflexion with 0 the foot perpendicular to the shank). Both
  suffixes for one joint is an error; columns that are not requested are ignored.

Radians inside: the result is a :class:`~emsmpc.ocp.references.SampledReference`.
:func:`emsmpc.io.opensim.load_reference` picks this reader or the OpenSim one by suffix.
The reference keeps each sample's line and value as written
(:class:`~emsmpc.ocp.references.SampleOrigin`): a sample outside a joint's range of motion
is reported at that line, with its time and angle as the file gives them.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from emsmpc.checks import time_fault
from emsmpc.errors import ConfigError
from emsmpc.ocp.references import SampledReference, SampleOrigin

#: Names the CSV time column may have (seconds).
CSV_TIME_COLUMNS: tuple[str, ...] = ("time", "time_s")
#: Unit suffixes of the CSV angle columns, and the factor to radians.
CSV_UNITS: dict[str, float] = {"_deg": math.pi / 180.0, "_rad": 1.0}


@dataclass(frozen=True)
class ReferenceColumn:
    """One joint's samples as read from a file, before the reference is built.

    Attributes:
        joint: our joint name.
        label: the file's column name (for messages).
        values: (K,) rad, in our sign convention.
        written: (K,) the column's values as the file gives them, in ``unit`` and the
            file's sign (for messages); None: ``values`` as written.
        unit: the unit of ``written``: "deg" or "rad".
        sign: +1 or -1, our angle = sign x the written one (after the unit).
    """

    joint: str
    label: str
    values: np.ndarray
    written: np.ndarray | None = None
    unit: str = "rad"
    sign: int = 1


def describe_file(path: Path) -> str:
    """How messages name a file: 'file <path>'."""
    return f"file {path}"


def check_file_times(path: Path, t: np.ndarray, lines: np.ndarray) -> None:
    """ConfigError naming the file, line and value of the first non-finite or
    non-increasing time; t (K,) s, lines (K,) the file's line numbers (1-based)."""
    fault = time_fault(t)
    if fault is not None and fault[0] == "not finite":
        k = fault[1]
        raise ConfigError(
            f"time in {describe_file(path)} is {t[k]} at line {lines[k]}; times must be finite"
        )
    if fault is not None:
        k = fault[1]
        raise ConfigError(
            f"time in {describe_file(path)} must be strictly increasing: {t[k]:g} s at line "
            f"{lines[k]} (sample {k}) is not after {t[k - 1]:g} s at line {lines[k - 1]}"
        )


def build_reference(
    path: Path,
    t: np.ndarray,
    lines: np.ndarray,
    columns: Sequence[ReferenceColumn],
    repeat: bool,
) -> SampledReference:
    """The :class:`SampledReference` of ``columns`` (in their order) at times t (K,) s.

    Checks the times and that every angle is finite first, so that messages name the
    file, the column, the joint, the time and the line; the reference keeps each sample's
    line and written value (its ``origin``) for the range-of-motion check's message.
    """
    if t.size < 2:
        raise ConfigError(
            f"{describe_file(path)} has {t.size} sample(s); a reference needs at least 2"
        )
    check_file_times(path, t, lines)
    for col in columns:
        bad = ~np.isfinite(col.values)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ConfigError(
                f"{col.label} (joint {col.joint}) in {describe_file(path)} is "
                f"{col.values[k]} at t = {t[k]:g} s (line {lines[k]}); every angle must be "
                "finite"
            )
    q = np.column_stack([col.values for col in columns])
    origin = SampleOrigin(
        lines=lines,
        columns=tuple(col.label for col in columns),
        written=np.column_stack(
            [col.values if col.written is None else col.written for col in columns]
        ),
        units=tuple(col.unit for col in columns),
        signs=tuple(col.sign for col in columns),
    )
    return SampledReference(
        tuple(col.joint for col in columns), t, q, repeat=repeat, source=describe_file(path),
        origin=origin,
    )


def _number(path: Path, text: str, line: int, label: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(
            f"{describe_file(path)} line {line}, column {label}: {text.strip()!r} is not a "
            "number"
        ) from None


def read_csv_table(path: Path, what: str) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """(header line, column names, data rows as (line, cells)) of a CSV file whose blank
    lines and lines starting with ``#`` are skipped; ConfigError naming ``what`` the file
    is (e.g. "reference") when it is missing or unreadable, and the file and line when it
    has no header or names a column twice."""
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = [(i, row) for i, row in enumerate(csv.reader(f), start=1)]
    except FileNotFoundError:
        raise ConfigError(f"{what} {describe_file(path)} does not exist") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"cannot read {what} {describe_file(path)}: {exc}") from None
    rows = [(i, r) for i, r in rows
            if any(c.strip() for c in r) and not r[0].strip().startswith("#")]
    if not rows:
        raise ConfigError(f"{describe_file(path)} has no header row")
    header_line, header = rows[0]
    names = [c.strip() for c in header]
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise ConfigError(
            f"{describe_file(path)} line {header_line} names the column(s) {dup} twice"
        )
    return header_line, names, rows[1:]


def load_csv_reference(
    path: str | Path, joint_names: Sequence[str], *, repeat: bool = False
) -> SampledReference:
    """Read a CSV reference file (format in the module docstring).

    Args:
        path: the .csv file.
        joint_names: our joints to read, in the order the reference gives them.
        repeat: periodic reference (first and last row must agree), else held at the ends.

    Returns:
        SampledReference with t (K,) s and q (K, len(joint_names)) rad.
    """
    path = Path(path)
    wanted = checked_joint_names(joint_names)
    _, names, rows = read_csv_table(path, "reference")
    time_cols = [c for c in CSV_TIME_COLUMNS if c in names]
    if len(time_cols) != 1:
        found = "none" if not time_cols else f"both {time_cols}"
        raise ConfigError(
            f"{describe_file(path)} needs exactly one time column, named "
            f"{' or '.join(CSV_TIME_COLUMNS)} (s); found {found}; its columns: {names}"
        )
    picked: list[tuple[str, str, float]] = []  # (joint, column, factor)
    missing = []
    for joint in wanted:
        have = [joint + suffix for suffix in CSV_UNITS if joint + suffix in names]
        if len(have) > 1:
            raise ConfigError(
                f"{describe_file(path)} gives {joint} twice, as {have}; keep one unit "
                f"({' or '.join(CSV_UNITS)})"
            )
        if not have:
            missing.append(joint)
            continue
        picked.append((joint, have[0], CSV_UNITS[have[0][len(joint):]]))
    if missing:
        bare = [j for j in missing if j in names]
        hint = (f"; a column named {bare} needs a unit suffix ({' or '.join(CSV_UNITS)})"
                if bare else "")
        raise ConfigError(
            f"{describe_file(path)} has no column for the joint(s) {missing} (expected "
            f"<joint>_deg or <joint>_rad){hint}; its columns: {names}"
        )
    index = {c: names.index(c) for c in [time_cols[0], *(col for _, col, _ in picked)]}
    t_vals, q_vals, lines = [], [], []
    for line, row in rows:
        if len(row) != len(names):
            raise ConfigError(
                f"{describe_file(path)} line {line} has {len(row)} cells, the header "
                f"{len(names)}"
            )
        t_vals.append(_number(path, row[index[time_cols[0]]], line, time_cols[0]))
        q_vals.append([_number(path, row[index[col]], line, col) for _, col, _ in picked])
        lines.append(line)
    written = np.array(q_vals, dtype=float).reshape(len(lines), len(picked))
    columns = [ReferenceColumn(joint, col, factor * written[:, j], written[:, j],
                               col[len(joint) + 1:])
               for j, (joint, col, factor) in enumerate(picked)]
    return build_reference(path, np.array(t_vals, dtype=float), np.array(lines), columns,
                           repeat)


def checked_joint_names(joint_names: Sequence[str]) -> tuple[str, ...]:
    """joint_names as a tuple of distinct non-empty names (a single name is accepted)."""
    if isinstance(joint_names, str):
        joint_names = (joint_names,)
    wanted = tuple(joint_names)
    if not wanted or not all(isinstance(j, str) and j for j in wanted):
        raise ConfigError(f"joint_names must be one or more joint names, got {joint_names!r}")
    dup = sorted({j for j in wanted if wanted.count(j) > 1})
    if dup:
        raise ConfigError(f"joint_names must be distinct, got {dup} twice")
    return wanted
