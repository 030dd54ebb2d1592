"""Subject files (TOML): read a person's description into a :class:`~emsmpc.models.Subject`.

    from emsmpc.io.subject_files import load_subject
    subject = load_subject("examples/subjects/example_female.toml")

Degrees appear only in the file (``*_deg`` names); they are converted to
radians on loading::

    [subject]                     # required
    name = "s01"                  # optional, default: the file name without suffix
    body_mass_kg = 75.0           # required, (0, 500]
    height_m = 1.75               # required, (0, 3]
    sex = "male"                  # required, "male" or "female"
    hip_half_width_m = 0.10       # optional, default HIP_HALF_WIDTH_FRACTION * height_m

    [segments.thigh]              # optional; thigh, shank, foot; any of:
    mass_kg = 10.6
    length_m = 0.42               # joint to joint; for the foot ankle -> toe
    com_m = 0.17                  # from the proximal joint (foot: from the ankle)
    inertia_kgm2 = [0.0425, 0.207, 0.207]   # (longitudinal, sagittal, transverse) about the COM

    [range_of_motion_deg]         # optional, [lower, upper] per joint name
    knee_flexion = [0, 120]

    [electrodes]                  # optional; absent: the problem decides
    groups = ["knee_extensors", "knee_flexors"]   # muscle group names, each at most once

    [muscles.all]                 # optional; applied to every group, before its own table
    fes_fraction = 0.40

    [muscles.knee_extensors]      # optional, per group name; any of:
    T_max_Nm = 180.0              # -> T_max_able, N m, > 0, able-bodied maximum (not scaled)
    fes_fraction = 0.45           # (0, 1], stimulated maximum = T_max_Nm * fes_fraction
    threshold = 0.15              # -> u_thr, normalised intensity in [0, 1)
    saturation = 0.46             # -> u_sat, in (threshold, 1]
    recruitment_sharpness = 10.0  # > 0
    tau_act_s = 0.10              # -> tau_act, s, > 0
    tau_deact_s = 0.15            # -> tau_deact, s, > 0
    optimal_angle_deg = 65.0      # -> c3, rad inside, within [-180, 180] deg
    angle_width_per_rad = 1.258   # -> c2, 1/rad, >= 0
    omega_max_rad_s = 10.0        # -> omega_max, rad/s, > 0
    fv_curvature = 0.25           # > 0
    fv_ecc_max = 1.4              # [1, 2]
    fl_floor = 0.05               # (0, 1)
    T_fat_s = 30.0                # -> T_fat, s, > 0
    T_rec_s = 50.0                # -> T_rec, s, > 0
    fit_min = 0.2                 # [0, 1)

    [emg.vastus_lateralis]        # optional, one table per EMG channel (its label in
    group = "knee_extensors"      #   the recording); group: a muscle group name
    mvc = 4.2e-4                  # > 0, the envelope at MVC in the recording's unit

    [seat]                        # optional; any of:
    stiffness_N_per_m = 5.0e4     # -> stiffness, > 0
    damping_Ns_per_m = 300.0      # -> damping, >= 0
    smoothing_m = 0.001           # -> smoothing, > 0
    point_fractions = [0.2, 0.8]  # contact points along the thigh, each in (0, 1]
    thigh_radius_m = 0.07         # -> thigh_radius, >= 0
    plane_height_m = -0.07        # -> plane_height, m along x0; absent: placed for equilibrium

The file keys and the internal field names they map to are listed once, in
:data:`MUSCLE_TOML_KEYS` and :data:`SEAT_TOML_KEYS`; the ranges are those of
:class:`~emsmpc.models.muscle.MuscleGroupParameters` and
:class:`~emsmpc.models.seat.SeatParameters`, which do the checking.

Unknown sections or keys, values of the wrong type, a missing ``[subject]``
table, a missing or unreadable file and invalid TOML all raise
:class:`~emsmpc.errors.SubjectError` naming the file and the key. The
allowed top-level sections are listed once, in :data:`TOML_SECTIONS`.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from emsmpc.checks import is_real
from emsmpc.errors import SubjectError, describe_source
from emsmpc.models.anthropometry import SEGMENT_NAMES
from emsmpc.models.subject import (
    INERTIA_KEYS,
    MUSCLE_FILE_KEYS,
    MUSCLE_TABLES,
    SEAT_FILE_KEYS,
    FileKey,
    Subject,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

TOML_SECTIONS: tuple[str, ...] = (
    "subject",
    "segments",
    "range_of_motion_deg",
    "muscles",
    "electrodes",
    "seat",
    "emg",
)
"""Top-level tables a subject file may contain; add new sections here."""

SUBJECT_KEYS: tuple[str, ...] = ("name", "body_mass_kg", "height_m", "sex", "hip_half_width_m")

REQUIRED_SUBJECT_KEYS: tuple[str, ...] = ("body_mass_kg", "height_m", "sex")

SEGMENT_TOML_KEYS: tuple[str, ...] = ("mass_kg", "length_m", "com_m", "inertia_kgm2")

ELECTRODE_TOML_KEYS: tuple[str, ...] = ("groups",)
"""Keys of the ``[electrodes]`` table (``groups`` is required there)."""


def subject_from_mapping(data: Mapping[str, Any], source: str | None = None) -> Subject:
    """Build a subject from the parsed contents of a subject file.

    Parameters
    ----------
    data : Mapping
        Tables as in the module docstring (degrees in ``*_deg`` keys).
    source : str, optional
        Where ``data`` came from, for messages.

    Raises
    ------
    SubjectError
        On unknown sections or keys, wrong types or invalid values.
    """
    return _from_mapping(data, source, default_name="reference")

def load_subject(path: str | os.PathLike[str]) -> Subject:
    """Load a subject file (layout in the module docstring).

    Parameters
    ----------
    path : str or PathLike
        The TOML file. The subject's ``name`` defaults to its stem and its
        ``source`` is "subject file <path>".

    Raises
    ------
    SubjectError
        If the file is missing, unreadable or not valid TOML, or its content
        is invalid; the message names the file and the offending key.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError as exc:
        raise SubjectError(f"subject file {path} does not exist") from exc
    except OSError as exc:
        raise SubjectError(f"cannot read subject file {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SubjectError(f"subject file {path} is not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise SubjectError(f"subject file {path} is not UTF-8 text: {exc}") from exc
    return _from_mapping(data, f"subject file {path}", default_name=path.stem)

def _from_mapping(
    data: Mapping[str, Any], source: str | None, default_name: str
) -> Subject:
    # Structure (sections, keys, list shapes) is checked here; values and their
    # types are checked by __post_init__, which already uses the file's spelling.
    where = describe_source(source)
    if not isinstance(data, Mapping):
        raise SubjectError(f"a subject description must be a table, got {data!r}{where}")
    for section in data:
        if section not in TOML_SECTIONS:
            allowed = ", ".join(f"[{s}]" for s in TOML_SECTIONS)
            raise SubjectError(
                f"unknown top-level section [{section}]; allowed: {allowed}{where}"
            )
    if "subject" not in data:
        raise SubjectError(
            f"missing the [subject] table (with {', '.join(REQUIRED_SUBJECT_KEYS)}){where}"
        )
    table = _table(data["subject"], "subject", where)
    _check_keys(table, "subject", SUBJECT_KEYS, where)
    for key in REQUIRED_SUBJECT_KEYS:
        if key not in table:
            raise SubjectError(f"subject.{key} is missing (required){where}")

    overrides: dict[str, dict[str, Any]] = {}
    for seg_name, seg_table in _table(data.get("segments", {}), "segments", where).items():
        prefix = f"segments.{seg_name}"
        if seg_name not in SEGMENT_NAMES:
            raise SubjectError(
                f"{prefix} is not a known segment; allowed: {', '.join(SEGMENT_NAMES)}{where}"
            )
        seg_table = _table(seg_table, prefix, where)
        _check_keys(seg_table, prefix, SEGMENT_TOML_KEYS, where)
        seg: dict[str, Any] = {}
        for key, internal in (("mass_kg", "mass"), ("length_m", "length"), ("com_m", "com")):
            if key in seg_table:
                seg[internal] = seg_table[key]
        if "inertia_kgm2" in seg_table:
            inertia = seg_table["inertia_kgm2"]
            if not isinstance(inertia, list) or len(inertia) != 3:
                raise SubjectError(
                    f"{prefix}.inertia_kgm2 must be a list of 3 numbers "
                    f"[longitudinal, sagittal, transverse] in kg m^2, got {inertia!r}{where}"
                )
            seg.update(zip(INERTIA_KEYS, inertia, strict=True))
        overrides[seg_name] = seg

    rom: dict[str, tuple[float, float]] = {}
    rom_table = _table(data.get("range_of_motion_deg", {}), "range_of_motion_deg", where)
    for joint, bounds in rom_table.items():
        if not (
            isinstance(bounds, list) and len(bounds) == 2 and all(is_real(b) for b in bounds)
        ):
            raise SubjectError(
                f"range_of_motion_deg.{joint} must be a list of 2 numbers [lower, upper] "
                f"in deg, got {bounds!r}{where}"
            )
        rom[joint] = (math.radians(bounds[0]), math.radians(bounds[1]))

    muscles: dict[str, dict[str, Any]] = {}
    for group, group_table in _table(data.get("muscles", {}), "muscles", where).items():
        prefix = f"muscles.{group}"
        if group not in MUSCLE_TABLES:
            raise SubjectError(
                f"{prefix} is not a known muscle group; allowed: "
                f"{', '.join(MUSCLE_TABLES)}{where}"
            )
        muscles[group] = _overrides_from_table(
            _table(group_table, prefix, where), prefix, MUSCLE_FILE_KEYS, where
        )

    electrodes: tuple[Any, ...] | None = None
    if "electrodes" in data:
        el_table = _table(data["electrodes"], "electrodes", where)
        _check_keys(el_table, "electrodes", ELECTRODE_TOML_KEYS, where)
        if "groups" not in el_table:
            raise SubjectError(
                f"electrodes.groups is missing (required in [electrodes]; leave out the "
                f"table to let the problem decide){where}"
            )
        groups = el_table["groups"]
        if not isinstance(groups, list):
            raise SubjectError(
                f"electrodes.groups must be a list of muscle group names, got {groups!r}{where}"
            )
        electrodes = tuple(groups)

    seat = _overrides_from_table(
        _table(data.get("seat", {}), "seat", where), "seat", SEAT_FILE_KEYS, where
    )

    # [emg.<channel>] tables: names, keys and values are checked by Subject.
    emg = {name: _table(spec, f"emg.{name}", where)
           for name, spec in _table(data.get("emg", {}), "emg", where).items()}

    return Subject(
        mass=table["body_mass_kg"],
        height=table["height_m"],
        sex=table["sex"],
        name=table.get("name", default_name),
        segment_overrides=overrides,
        hip_half_width=table.get("hip_half_width_m"),
        range_of_motion=rom,
        source=source,
        muscles=muscles,
        electrodes=electrodes,
        seat=seat,
        emg=emg,
    )


def _table(value: object, name: str, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise SubjectError(f"{name} must be a table, got {value!r}{where}")
    return value


def _check_keys(table: Mapping[str, Any], name: str, allowed: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in allowed:
            raise SubjectError(
                f"{name}.{key} is not a known key; allowed: {', '.join(allowed)}{where}"
            )


def _overrides_from_table(
    table: Mapping[str, Any], name: str, keys: tuple[FileKey, ...], where: str
) -> dict[str, Any]:
    """File keys of ``table`` -> internal fields; degrees -> rad, lists checked as lists.

    Numbers and their types are checked by ``Subject.__post_init__``; only what the
    conversion needs (a number to convert from degrees, a list) is checked here.
    """
    _check_keys(table, name, tuple(k.file for k in keys), where)
    result: dict[str, Any] = {}
    for key in keys:
        if key.file not in table:
            continue
        value = table[key.file]
        field_name = f"{name}.{key.file}"
        if key.is_list and not isinstance(value, list):
            raise SubjectError(f"{field_name} must be a list of numbers, got {value!r}{where}")
        if key.file.endswith("_deg"):
            if not is_real(value):
                raise SubjectError(
                    f"{field_name} must be a number in deg, got {value!r} "
                    f"({type(value).__name__}){where}"
                )
            value = math.radians(value)
        result[key.field] = value
    return result


__all__ = [
    "ELECTRODE_TOML_KEYS",
    "REQUIRED_SUBJECT_KEYS",
    "SEGMENT_TOML_KEYS",
    "SUBJECT_KEYS",
    "TOML_SECTIONS",
    "load_subject",
    "subject_from_mapping",
]
