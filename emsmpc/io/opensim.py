"""OpenSim Storage / Motion files (.sto, .mot) as exercise references.

File format (OpenSim's ``Storage`` reader, opensim-core ``OpenSim/Common/Storage.cpp``,
and the "Motion (.mot) Files" page of the OpenSim documentation)::

    seated_leg            <- first line: the table's name
    version=1
    nRows=81              <- optional here; checked against the table when present
    nColumns=6
    inDegrees=yes
    endheader             <- the header ends at the line whose first word is endheader
    time  hip_flexion_r  hip_adduction_r  ...   <- column labels (tab or space separated)
    0.00  90.0           0.0              ...   <- one row per sample, time first

Header keys read: ``inDegrees`` (``yes``/``y`` or ``no``/``n``), ``version``,
``nRows``/``nr``/``datarows``, ``nColumns``/``nc``/``datacolumns``, and the old
``Angles are in degrees.`` / ``Angles are in radians.`` lines. Units when ``inDegrees``
is absent, as OpenSim's reader decides: a line ``Angles are in degrees.`` (or
``radians.``) decides; otherwise an old file without a ``version`` line (version 0,
SIMM) that is a ``.mot`` is in degrees; everything else is in radians (OpenSim's
default, ``inDegrees=no``). Unlike OpenSim, an explicit ``inDegrees`` always wins.

Coordinate columns may be plain coordinate names (``knee_angle_r``, inverse kinematics
output) or OpenSim 4 state paths ending in ``/<coordinate>/value``
(``/jointset/walker_knee_r/knee_angle_r/value``); ``.../speed`` columns and every
column not requested are ignored.

Mapping to our joints (written once, :data:`OPENSIM_COORDINATES`; ``_r`` or ``_l`` is
appended by ``side``), ours = sign x OpenSim:

=================== ================ ===== ==============================================
our joint           OpenSim column   sign  why
=================== ================ ===== ==============================================
hip_flexion         hip_flexion_r    +1    both + flexion
hip_abduction       hip_adduction_r  -1    OpenSim + is adduction, ours + abduction
hip_rotation        hip_rotation_r   +1    both + internal rotation
knee_flexion        knee_angle_r     k     k = ``knee_sign``: +1 Rajagopal2015, -1 gait2392
ankle_dorsiflexion  ankle_angle_r    +1    both + dorsiflexion, 0 with the foot flat
                                           under a vertical shank (no offset applied)
=================== ================ ===== ==============================================

Why a name and a sign are exact for the hip: our hip turns in OpenSim's own sequence
(gait2392's and Rajagopal2015's ``hip_r``: flexion about the pelvis's Z, then
adduction about the X that flexion left, then rotation about the femur's Y; see
:func:`emsmpc.models.chain.leg5_chain`), so the femur's orientation relative to the
pelvis is the same rotation in both models for every pose, not only near one posture.
Only the sign of the second angle differs. The knee and the ankle are one hinge each
here; OpenSim's are not quite (gait2392's knee also translates, Rajagopal2015's walker
knee also turns the tibia about its long axis and into varus as it flexes, and both
ankles turn about an oblique axis), so there a coordinate carries the main motion and
not the whole pose; how far apart the two models are is measured in ``docs/imu.md``
(``benchmarks/opensim_agreement.py``).

The knee's sign depends on the model that wrote the file. In gait2392 (and the models
built on it) the knee coordinate turns about the +z axis of the femur, so flexion is
negative: ``knee_angle_l``/``_r`` range [-2.0944, 0.17453] rad = [-120, 10] deg
(gait2392_simbody.osim). In Rajagopal2015 (and its descendants) the ``walker_knee``
coordinate is positive in flexion: ``knee_angle_r`` range [0, 2.0944] rad = [0, 120] deg
(Rajagopal2015.osim). Hence ``knee_sign`` (default +1, the Rajagopal2015 convention);
a mapped knee flexion below -:data:`KNEE_HYPEREXTENSION_LIMIT_DEG` is rejected as a
likely wrong sign.

Left leg (``side="l"``): OpenSim mirrors the left leg's axes so that its coordinates
mean the same anatomical motion as the right's (gait2392_simbody.osim: hip_l turns
``hip_adduction_l`` about -x and ``hip_rotation_l`` about -y, where hip_r uses +x and
+y). So the ``_l`` columns map with the same signs, and the left leg's motion is
carried over, mirrored, to our (right) leg model.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emsmpc.errors import ConfigError
from emsmpc.io.reference_files import (
    ReferenceColumn,
    build_reference,
    checked_joint_names,
    describe_file,
    load_csv_reference,
)
from emsmpc.models.opensim_frames import SIDES
from emsmpc.ocp.references import SampledReference


@dataclass(frozen=True)
class CoordinateMapping:
    """One of our joints read from an OpenSim coordinate: ours = sign x OpenSim.

    Attributes:
        joint: our joint name.
        coordinate: the OpenSim coordinate without its side suffix (``_r``/``_l``).
        sign: +1 or -1 (for the knee, multiplied by ``knee_sign``).
        note: the conventions behind the sign.
    """

    joint: str
    coordinate: str
    sign: int
    note: str


#: Our joints from OpenSim coordinates (see the module docstring for the sources).
OPENSIM_COORDINATES: tuple[CoordinateMapping, ...] = (
    CoordinateMapping("hip_flexion", "hip_flexion", +1, "both + flexion"),
    CoordinateMapping("hip_abduction", "hip_adduction", -1,
                      "OpenSim + adduction, ours + abduction"),
    CoordinateMapping("hip_rotation", "hip_rotation", +1, "both + internal rotation"),
    CoordinateMapping("knee_flexion", "knee_angle", +1,
                      "times knee_sign: +1 Rajagopal2015 (+ flexion), -1 gait2392 (- flexion)"),
    CoordinateMapping("ankle_dorsiflexion", "ankle_angle", +1,
                      "both + dorsiflexion, 0 = foot perpendicular to the shank"),
)


def opensim_columns(
    joint_names: Sequence[str],
    q: np.ndarray,
    *,
    locked: dict[str, float] | None = None,
    side: str = "r",
    knee_sign: int = 1,
) -> dict[str, np.ndarray]:
    """OpenSim coordinate -> (K,) rad of our joint angles (the inverse of reading them).

    Args:
        joint_names: (n,) our joints, the columns of ``q`` (any of ``OPENSIM_COORDINATES``).
        q: (K, n) rad.
        locked: our joint -> angle (rad) for joints held fixed: written as constant
            columns, so the file holds a whole pose.
        side: "r" or "l" (the suffix).
        knee_sign: +1 (Rajagopal2015, + flexion) or -1 (gait2392).

    The mapping is exact in every posture: OpenSim = sign x ours with the signs of
    :data:`OPENSIM_COORDINATES`, our hip turning in OpenSim's own sequence.
    """
    if side not in SIDES:
        raise ConfigError(f"side must be one of {list(SIDES)}, got {side!r}")
    if knee_sign not in (1, -1):
        raise ConfigError(f"knee_sign must be +1 or -1, got {knee_sign!r}")
    unknown = set(joint_names) - {c.joint for c in OPENSIM_COORDINATES}
    if unknown:
        raise ConfigError(f"joints {sorted(unknown)} have no OpenSim coordinate; joints are "
                          f"{[c.joint for c in OPENSIM_COORDINATES]}")
    q = np.asarray(q, dtype=float).reshape(-1, len(joint_names))
    held = dict(locked or {})
    cols: dict[str, np.ndarray] = {}
    for c in OPENSIM_COORDINATES:
        sign = c.sign * (knee_sign if c.joint == "knee_flexion" else 1)
        if c.joint in joint_names:
            values = q[:, list(joint_names).index(c.joint)]
        elif c.joint in held:
            values = np.full(q.shape[0], float(held[c.joint]))
        else:
            continue
        cols[f"{c.coordinate}_{side}"] = sign * values + 0.0  # + 0.0: no -0.0
    return cols


#: Knee sign of files written with Rajagopal2015 and its descendants (knee range 0..120 deg).
KNEE_SIGN_RAJAGOPAL2015 = 1
#: Knee sign of files written with gait2392 and its descendants (knee range -120..10 deg).
KNEE_SIGN_GAIT2392 = -1
#: deg; a mapped knee flexion below minus this is taken for a wrong ``knee_sign``.
KNEE_HYPEREXTENSION_LIMIT_DEG = 20.0
#: Suffixes read as OpenSim Storage files.
OPENSIM_SUFFIXES: tuple[str, ...] = (".mot", ".sto")
#: Suffixes :func:`load_reference` reads.
REFERENCE_SUFFIXES: tuple[str, ...] = (".csv", *OPENSIM_SUFFIXES)

_ROWS_KEYS = ("nRows", "nr", "datarows")
_COLUMNS_KEYS = ("nColumns", "nc", "datacolumns")


@dataclass(frozen=True, eq=False)
class StorageTable:
    """An OpenSim Storage table as read.

    Attributes:
        path: the file.
        name: the table's name (first header line), may be empty.
        labels: (m,) column labels, ``time`` among them.
        data: (K, m) the values as in the file (angles in the file's unit).
        lines: (K,) the file line (1-based) of each row.
        in_degrees: whether rotational columns are in degrees (see the module docstring).
        version: the header's ``version`` (0 when absent: an old SIMM-style file).
        header: every ``key=value`` / ``key value`` header line, as text.
    """

    path: Path
    name: str
    labels: tuple[str, ...]
    data: np.ndarray
    lines: np.ndarray
    in_degrees: bool
    version: int
    header: dict[str, str] = field(default_factory=dict)

    def column(self, label: str) -> np.ndarray:
        """(K,) the values of the column ``label``."""
        return self.data[:, self.labels.index(label)]


@dataclass(frozen=True)
class _StorageHeader:
    """The header of an OpenSim Storage file (shared by :func:`read_storage` and
    :func:`emsmpc.io.orientation_files.read_orientations`).

    Attributes:
        lines: every line of the file, without line ends.
        end: the index in ``lines`` of the ``endheader`` line.
        name: the table's name (first header line without a value, or ``name=``), or "".
        header: every ``key=value`` / ``key value`` header line, as text.
        key_lines: the file line (1-based) of each key in ``header``.
        in_degrees: the ``inDegrees`` line's answer, None without one.
        angles_line: the ``Angles are in degrees.``/``radians.`` line's answer, or None.
        version: the header's ``version`` (0 when absent).
    """

    lines: list[str]
    end: int
    name: str
    header: dict[str, str]
    key_lines: dict[str, int]
    in_degrees: bool | None
    angles_line: bool | None
    version: int


def _read_storage_header(path: Path, what: str = "reference") -> _StorageHeader:
    """Read ``path`` and parse its header up to ``endheader`` (rules in the module
    docstring); ConfigError naming ``what`` the file is if it cannot be read."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{what} {describe_file(path)} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {what} {describe_file(path)}: {exc}") from None
    lines = text.splitlines()
    header: dict[str, str] = {}
    key_lines: dict[str, int] = {}
    name, in_degrees, angles_line, version = "", None, None, 0
    end = None
    first = True
    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            continue
        match = re.match(r"([^\s=]*)[\s=]*(.*)", line)
        key, rest = (match.group(1), match.group(2).strip()) if match else (line, "")
        if key == "endheader":
            end = i
            break
        if key == "inDegrees":
            word = rest.lower()
            if word not in ("yes", "y", "no", "n"):
                raise ConfigError(
                    f"{describe_file(path)} line {i + 1}: inDegrees must be yes or no, got "
                    f"{rest!r}"
                )
            in_degrees = word in ("yes", "y")
        elif key == "version":
            try:
                version = int(rest)
            except ValueError:
                raise ConfigError(
                    f"{describe_file(path)} line {i + 1}: version must be an integer, got "
                    f"{rest!r}"
                ) from None
        elif line in ("Angles are in degrees.", "Angles are in radians."):
            angles_line = line.endswith("degrees.")
        elif key == "name":
            name = rest
        elif first and not rest:
            name = line
        if key:
            header[key] = rest
            key_lines[key] = i + 1
        first = False
    if end is None:
        raise ConfigError(
            f"{describe_file(path)} has no 'endheader' line: not an OpenSim Storage/Motion file"
        )
    return _StorageHeader(lines, end, name, header, key_lines, in_degrees, angles_line,
                          version)


def _check_header_counts(path: Path, header: dict[str, str], rows: int, columns: int) -> None:
    """ConfigError if the header's ``nRows``/``nColumns`` (or their old names) disagree
    with the table's ``rows`` and ``columns`` (time included)."""
    for keys, count, what in ((_ROWS_KEYS, rows, "rows"), (_COLUMNS_KEYS, columns, "columns")):
        for key in keys:
            if key in header:
                try:
                    said = int(header[key])
                except ValueError:
                    raise ConfigError(
                        f"{describe_file(path)}: {key} must be an integer, got {header[key]!r}"
                    ) from None
                if said != count:
                    raise ConfigError(
                        f"{describe_file(path)}: the header says {key}={said} but the table "
                        f"has {count} {what}"
                    )


def read_storage(path: str | Path) -> StorageTable:
    """Read an OpenSim .sto/.mot table (format and unit rules in the module docstring)."""
    path = Path(path)
    head = _read_storage_header(path)
    lines, end, header, version = head.lines, head.end, head.header, head.version
    in_degrees = head.in_degrees
    if in_degrees is None:
        if head.angles_line is not None:
            in_degrees = head.angles_line
        else:
            in_degrees = version < 1 and path.suffix.lower() == ".mot"
    body = [(i + 1, ln.split()) for i, ln in enumerate(lines) if i > end and ln.strip()]
    if not body:
        raise ConfigError(f"{describe_file(path)} has no column labels after 'endheader'")
    labels = tuple(body[0][1])
    dup = sorted({c for c in labels if labels.count(c) > 1})
    if dup:
        raise ConfigError(f"{describe_file(path)} names the column(s) {dup} twice")
    rows, row_lines = [], []
    for line_no, cells in body[1:]:
        if len(cells) != len(labels):
            raise ConfigError(
                f"{describe_file(path)} line {line_no} has {len(cells)} values for "
                f"{len(labels)} columns"
            )
        row = []
        for label, cell in zip(labels, cells, strict=True):
            try:
                row.append(float(cell))
            except ValueError:
                raise ConfigError(
                    f"{describe_file(path)} line {line_no}, column {label}: {cell!r} is not "
                    "a number"
                ) from None
        rows.append(row)
        row_lines.append(line_no)
    _check_header_counts(path, header, len(rows), len(labels))
    data = np.array(rows, dtype=float).reshape(len(rows), len(labels))
    return StorageTable(path, head.name, labels, data, np.array(row_lines, dtype=int),
                        bool(in_degrees), version, header)


def opensim_column(table: StorageTable, coordinate: str) -> str | None:
    """The label of ``coordinate``'s value column (plain or ``/.../<coordinate>/value``)."""
    found = [c for c in table.labels if c == coordinate or c.endswith(f"/{coordinate}/value")]
    if len(found) > 1:
        raise ConfigError(
            f"{describe_file(table.path)} gives the coordinate {coordinate} in more than one "
            f"column: {found}"
        )
    return found[0] if found else None


def load_opensim_reference(
    path: str | Path,
    joint_names: Sequence[str],
    *,
    side: str = "r",
    repeat: bool = False,
    knee_sign: int = KNEE_SIGN_RAJAGOPAL2015,
) -> SampledReference:
    """Read our joints from an OpenSim .mot/.sto file (mapping in the module docstring).

    Args:
        path: the .mot or .sto file.
        joint_names: our joints to read, in the order the reference gives them.
        side: "r" (columns ``..._r``) or "l" (``..._l``, the left leg onto our leg).
        repeat: periodic reference (first and last row must agree), else held at the ends.
        knee_sign: +1 (:data:`KNEE_SIGN_RAJAGOPAL2015`) or -1 (:data:`KNEE_SIGN_GAIT2392`).

    Returns:
        SampledReference with t (K,) s and q (K, len(joint_names)) rad, our conventions.
    """
    path = Path(path)
    wanted = checked_joint_names(joint_names)
    if side not in SIDES:
        raise ConfigError(f"side must be one of {list(SIDES)}, got {side!r}")
    if isinstance(knee_sign, bool) or knee_sign not in (1, -1):
        raise ConfigError(
            f"knee_sign must be +1 (Rajagopal2015: knee_angle + in flexion) or -1 (gait2392: "
            f"knee_angle - in flexion), got {knee_sign!r}"
        )
    mapping = {m.joint: m for m in OPENSIM_COORDINATES}
    unknown = [j for j in wanted if j not in mapping]
    if unknown:
        raise ConfigError(
            f"no OpenSim coordinate is mapped to the joint(s) {unknown}; mapped joints: "
            f"{list(mapping)}"
        )
    table = read_storage(path)
    if "time" not in table.labels:
        raise ConfigError(
            f"{describe_file(path)} has no 'time' column; its columns: {list(table.labels)}"
        )
    unit = math.pi / 180.0 if table.in_degrees else 1.0
    columns, missing = [], []
    for joint in wanted:
        m = mapping[joint]
        coordinate = f"{m.coordinate}_{side}"
        label = opensim_column(table, coordinate)
        if label is None:
            missing.append(coordinate)
            continue
        sign = m.sign * (knee_sign if joint == "knee_flexion" else 1)
        written = table.column(label)
        columns.append(ReferenceColumn(joint, label, sign * unit * written, written,
                                       "deg" if table.in_degrees else "rad", sign))
    if missing:
        raise ConfigError(
            f"{describe_file(path)} has no column for the coordinate(s) {missing} (for "
            f"{[j for j in wanted if f'{mapping[j].coordinate}_{side}' in missing]}); its "
            f"columns: {list(table.labels)}"
        )
    t = table.column("time")
    reference = build_reference(path, t, table.lines, columns, repeat)
    _check_knee_sign(table, t, columns, knee_sign)
    return reference


def _check_knee_sign(
    table: StorageTable, t: np.ndarray, columns: Sequence[ReferenceColumn], knee_sign: int
) -> None:
    """ConfigError if the mapped knee flexion is an impossible hyperextension."""
    for col in columns:
        if col.joint != "knee_flexion":
            continue
        k = int(np.argmin(col.values))
        value_deg = math.degrees(col.values[k])
        if value_deg < -KNEE_HYPEREXTENSION_LIMIT_DEG:
            other = "-1 (gait2392)" if knee_sign == 1 else "+1 (Rajagopal2015)"
            raise ConfigError(
                f"{col.label} in {describe_file(table.path)} gives knee_flexion "
                f"{value_deg:.2f} deg at t = {t[k]:g} s (line {table.lines[k]}) with "
                f"knee_sign={knee_sign:+d}; more than {KNEE_HYPEREXTENSION_LIMIT_DEG:g} deg of "
                f"hyperextension is not anatomical: the file's model likely has the other "
                f"knee sign, pass knee_sign={other}"
            )


def load_reference(
    path: str | Path,
    joint_names: Sequence[str],
    *,
    side: str = "r",
    repeat: bool = False,
    knee_sign: int = KNEE_SIGN_RAJAGOPAL2015,
) -> SampledReference:
    """An exercise reference from a file, by suffix: .mot/.sto (OpenSim, this module) or
    .csv (:mod:`emsmpc.io.reference_files`).

    Args:
        path: the file.
        joint_names: our joints to read, in the order the reference gives them (for a
            problem factory: its model's free joints).
        side: OpenSim files only: "r" or "l", the leg whose columns are read.
        repeat: periodic reference (first and last sample must agree within 1e-9 rad),
            else the end poses are held.
        knee_sign: OpenSim files only: +1 Rajagopal2015 convention, -1 gait2392.

    Returns:
        SampledReference, t (K,) s, q (K, len(joint_names)) rad.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in OPENSIM_SUFFIXES:
        return load_opensim_reference(path, joint_names, side=side, repeat=repeat,
                                      knee_sign=knee_sign)
    if suffix == ".csv":
        if side != "r" or knee_sign != KNEE_SIGN_RAJAGOPAL2015:
            raise ConfigError(
                f"side and knee_sign apply to OpenSim files only; {describe_file(path)} is a "
                f"CSV file in our conventions (got side={side!r}, knee_sign={knee_sign!r})"
            )
        return load_csv_reference(path, joint_names, repeat=repeat)
    raise ConfigError(
        f"{describe_file(path)} has the suffix {path.suffix!r}; reference files must be one of "
        f"{list(REFERENCE_SUFFIXES)}"
    )


#: deg; a knee column that stays within this of straight says nothing about its sign.
KNEE_SIGN_AMBIGUOUS_DEG = 5.0


def detect_knee_sign(path: str | Path, side: str = "r") -> tuple[int, str]:
    """(knee_sign, why) for an OpenSim file: -1 when its ``knee_angle_<side>`` column is
    mostly negative (gait2392 writes flexion negative, range [-120, 10] deg), +1 when it
    is mostly positive (Rajagopal2015, [0, 120] deg); +1 with a note when the knee stays
    within :data:`KNEE_SIGN_AMBIGUOUS_DEG` of straight, or when the file has no knee
    column (the reader then reports the missing column)."""
    if side not in SIDES:
        raise ConfigError(f"side must be one of {list(SIDES)}, got {side!r}")
    table = read_storage(path)
    label = opensim_column(table, f"knee_angle_{side}")
    if label is None:
        return KNEE_SIGN_RAJAGOPAL2015, f"no knee_angle_{side} column"
    values = table.column(label) * (1.0 if table.in_degrees else 180.0 / math.pi)
    lo, hi, mid = float(values.min()), float(values.max()), float(np.median(values))
    span = f"{label} spans [{lo:.0f}, {hi:.0f}] deg"
    if max(abs(lo), abs(hi)) < KNEE_SIGN_AMBIGUOUS_DEG:
        return KNEE_SIGN_RAJAGOPAL2015, (f"{span}, too close to straight to tell; "
                                         "Rajagopal2015's + in flexion assumed")
    if mid < 0:
        return KNEE_SIGN_GAIT2392, f"{span}: negative in flexion, gait2392's convention"
    return KNEE_SIGN_RAJAGOPAL2015, f"{span}: positive in flexion, Rajagopal2015's convention"
