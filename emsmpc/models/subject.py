"""A subject: body size, sex, segment overrides and ranges of motion; subject files.

A :class:`Subject` is inert, validated, immutable data in SI units (kg, m,
rad). Everything the leg model needs from the person comes from it: the
segment parameters (:meth:`Subject.segments`, de Leva 1996 scaled to body
mass and stature, then the overrides), the hip half width and the ranges of
motion that replace the model's default joint limits.

Subject file (TOML)
-------------------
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

Unknown sections or keys, values of the wrong type, a missing ``[subject]``
table, a missing or unreadable file and invalid TOML all raise
:class:`~emsmpc.errors.SubjectError` naming the file and the key. The
allowed top-level sections are listed once, in :data:`TOML_SECTIONS`.

Overrides and de Leva's proportions
-----------------------------------
An overridden segment mass or length is an input to de Leva's proportions:
unless they are overridden too, the COM and the inertia follow it (COM =
com_fraction * L, I = m (r L)^2, L the de Leva length). An overridden COM or
inertia is used as given.
"""

from __future__ import annotations

import math
import numbers
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from emsmpc.errors import SubjectError, describe_source
from emsmpc.models.anthropometry import (
    DE_LEVA_1996,
    HEEL_OFFSET_FRACTION,
    HIP_HALF_WIDTH_FRACTION,
    SEGMENT_NAMES,
    SEXES,
    Segment,
    scale_segment,
    segment_parameters,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "JOINT_NAMES",
    "MAX_BODY_MASS_KG",
    "MAX_HEIGHT_M",
    "MAX_HIP_HALF_WIDTH_M",
    "OVERRIDE_KEYS",
    "TOML_SECTIONS",
    "Subject",
]

JOINT_NAMES: tuple[str, ...] = (
    "hip_rotation",
    "hip_abduction",
    "hip_flexion",
    "knee_flexion",
    "ankle_dorsiflexion",
)
"""The leg's joints, in chain order (pelvis to foot)."""

TOML_SECTIONS: tuple[str, ...] = ("subject", "segments", "range_of_motion_deg")
"""Top-level tables a subject file may contain; add new sections here."""

SUBJECT_KEYS: tuple[str, ...] = ("name", "body_mass_kg", "height_m", "sex", "hip_half_width_m")
REQUIRED_SUBJECT_KEYS: tuple[str, ...] = ("body_mass_kg", "height_m", "sex")

OVERRIDE_KEYS: tuple[str, ...] = (
    "mass",
    "length",
    "com",
    "inertia_long",
    "inertia_sagittal",
    "inertia_transverse",
)
"""Keys of ``Subject.segment_overrides[segment]`` (SI: kg, m, m, kg m^2)."""

_INERTIA_KEYS = OVERRIDE_KEYS[3:]
# Subject-file spelling of each override key, for messages and parsing.
_OVERRIDE_TOML_NAMES = {
    "mass": "mass_kg",
    "length": "length_m",
    "com": "com_m",
    "inertia_long": "inertia_kgm2[0] (longitudinal)",
    "inertia_sagittal": "inertia_kgm2[1] (sagittal)",
    "inertia_transverse": "inertia_kgm2[2] (transverse)",
}
_OVERRIDE_UNITS = {"mass": "kg", "length": "m", "com": "m"}
SEGMENT_TOML_KEYS: tuple[str, ...] = ("mass_kg", "length_m", "com_m", "inertia_kgm2")

# Plausibility bounds: they catch unit slips (grams, centimetres), not unusual people.
MAX_BODY_MASS_KG: float = 500.0
MAX_HEIGHT_M: float = 3.0
MAX_HIP_HALF_WIDTH_M: float = 0.5
_ANGLE_LIMIT = math.pi + 1e-12  # rad; the slack lets [-180, 180] deg through rounding


def _is_real(value: object) -> bool:
    # bool is an int subclass; a TOML `true` where a number belongs is a mistake.
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _number(
    field_name: str,
    value: object,
    unit: str,
    source: str | None,
    upper: float | None = None,
    upper_note: str = "",
) -> float:
    """``value`` as a float if it is a finite real in (0, upper], else SubjectError."""
    where = describe_source(source)
    if not _is_real(value):
        raise SubjectError(
            f"{field_name} must be a number in {unit}, got {value!r} "
            f"({type(value).__name__}){where}"
        )
    allowed = f"in (0, {upper:g}] {unit}{upper_note}" if upper is not None else f"> 0 {unit}"
    if not (math.isfinite(value) and value > 0 and (upper is None or value <= upper)):
        raise SubjectError(f"{field_name} must be a finite number {allowed}, got {value!r}{where}")
    return float(value)


def _deg_text(value: float) -> str:
    # Round away the noise of deg -> rad -> deg so a file's 150 reads back as 150.0.
    return repr(round(math.degrees(value), 9))


def _empty_mapping() -> Mapping[str, Any]:
    return MappingProxyType({})


@dataclass(frozen=True)
class Subject:
    """A person, in SI units; validated on construction.

    Attributes
    ----------
    mass : float
        Body mass, kg, in (0, 500].
    height : float
        Stature, m, in (0, 3].
    sex : str
        "male" or "female"; selects de Leva's table.
    name : str
        Identifier used in outputs.
    segment_overrides : Mapping[str, Mapping[str, float]]
        Per segment ("thigh", "shank", "foot"), values replacing de Leva's:
        any of ``OVERRIDE_KEYS`` ("mass" kg, "length" m, "com" m,
        "inertia_long", "inertia_sagittal", "inertia_transverse" kg m^2). See
        the module docstring for how the others follow. Stored read-only.
    hip_half_width : float or None
        Pelvis centre to hip joint centre, m; None means
        ``HIP_HALF_WIDTH_FRACTION * height`` (see :attr:`hip_half_width_m`).
    range_of_motion : Mapping[str, tuple[float, float]]
        (lower, upper) joint limits, rad, per name in ``JOINT_NAMES``,
        replacing the model's defaults for those joints. Stored read-only.
    source : str or None
        Where the subject came from, e.g. "subject file s01.toml"; appended to
        error messages and segment citations.

    Raises
    ------
    SubjectError
        On any invalid field; the message uses the subject-file spelling of
        the field (e.g. ``subject.body_mass_kg``), the value received, what is
        allowed and the source.
    """

    mass: float = 75.0
    height: float = 1.75
    sex: str = "male"
    name: str = "reference"
    segment_overrides: Mapping[str, Mapping[str, float]] = field(default_factory=_empty_mapping)
    hip_half_width: float | None = None
    range_of_motion: Mapping[str, tuple[float, float]] = field(default_factory=_empty_mapping)
    source: str | None = None

    def __post_init__(self) -> None:
        source = self.source
        if source is not None and not isinstance(source, str):
            raise SubjectError(f"source must be a string or None, got {source!r}")
        where = describe_source(source)
        set_ = object.__setattr__  # frozen: normalised values are stored this way

        set_(
            self, "mass", _number("subject.body_mass_kg", self.mass, "kg", source, MAX_BODY_MASS_KG)
        )
        set_(self, "height", _number("subject.height_m", self.height, "m", source, MAX_HEIGHT_M))
        if self.sex not in SEXES:
            allowed = ", ".join(map(repr, SEXES))
            raise SubjectError(f"subject.sex must be one of {allowed}, got {self.sex!r}{where}")
        if not isinstance(self.name, str) or not self.name:
            raise SubjectError(f"subject.name must be a non-empty string, got {self.name!r}{where}")
        if self.hip_half_width is not None:
            set_(
                self,
                "hip_half_width",
                _number(
                    "subject.hip_half_width_m",
                    self.hip_half_width,
                    "m",
                    source,
                    MAX_HIP_HALF_WIDTH_M,
                ),
            )
        set_(self, "segment_overrides", self._checked_overrides())
        set_(self, "range_of_motion", self._checked_range_of_motion())
        self._check_resolved_segments()

    def _checked_overrides(self) -> Mapping[str, Mapping[str, float]]:
        source, where = self.source, describe_source(self.source)
        overrides = self.segment_overrides
        if not isinstance(overrides, Mapping):
            raise SubjectError(
                f"segments must be a mapping of segment name to overrides, got {overrides!r}{where}"
            )
        checked: dict[str, Mapping[str, float]] = {}
        for seg_name, values in overrides.items():
            if seg_name not in SEGMENT_NAMES:
                raise SubjectError(
                    f"segments.{seg_name} is not a known segment; allowed: "
                    f"{', '.join(SEGMENT_NAMES)}{where}"
                )
            if not isinstance(values, Mapping):
                raise SubjectError(
                    f"segments.{seg_name} must be a table of overrides, got {values!r}{where}"
                )
            seg: dict[str, float] = {}
            for key, value in values.items():
                if key not in OVERRIDE_KEYS:
                    raise SubjectError(
                        f"segments.{seg_name} has unknown override {key!r}; allowed: "
                        f"{', '.join(OVERRIDE_KEYS)}{where}"
                    )
                field_name = f"segments.{seg_name}.{_OVERRIDE_TOML_NAMES[key]}"
                unit = _OVERRIDE_UNITS.get(key, "kg m^2")
                # A segment heavier than the body, or longer than it is tall, is a unit slip.
                if key == "mass":
                    upper, note = self.mass, " (at most the body mass)"
                elif key == "length":
                    upper, note = self.height, " (at most the height)"
                else:
                    upper, note = None, ""
                seg[key] = _number(field_name, value, unit, source, upper, note)
            # Canonical key order, so equal subjects print and hash alike.
            checked[seg_name] = MappingProxyType({k: seg[k] for k in OVERRIDE_KEYS if k in seg})
        return MappingProxyType({s: checked[s] for s in SEGMENT_NAMES if s in checked})

    def _checked_range_of_motion(self) -> Mapping[str, tuple[float, float]]:
        where = describe_source(self.source)
        rom = self.range_of_motion
        if not isinstance(rom, Mapping):
            raise SubjectError(
                f"range_of_motion_deg must be a mapping of joint name to (lower, upper), "
                f"got {rom!r}{where}"
            )
        checked: dict[str, tuple[float, float]] = {}
        for joint, bounds in rom.items():
            field_name = f"range_of_motion_deg.{joint}"
            if joint not in JOINT_NAMES:
                raise SubjectError(
                    f"{field_name} is not a known joint; allowed: {', '.join(JOINT_NAMES)}{where}"
                )
            if (
                isinstance(bounds, (str, bytes))
                or not hasattr(bounds, "__len__")
                or len(bounds) != 2
                or not all(_is_real(b) for b in bounds)
            ):
                raise SubjectError(
                    f"{field_name} must be a pair of numbers [lower, upper], got {bounds!r}{where}"
                )
            lower, upper = float(bounds[0]), float(bounds[1])
            shown = f"[{_deg_text(lower)}, {_deg_text(upper)}] deg"
            if not (math.isfinite(lower) and math.isfinite(upper)):
                raise SubjectError(f"{field_name} must be finite, got {shown}{where}")
            if not lower < upper:
                raise SubjectError(f"{field_name} must have lower < upper, got {shown}{where}")
            if lower < -_ANGLE_LIMIT or upper > _ANGLE_LIMIT:
                raise SubjectError(
                    f"{field_name} must lie within [-180, 180] deg, got {shown}{where}"
                )
            checked[joint] = (lower, upper)
        return MappingProxyType({j: checked[j] for j in JOINT_NAMES if j in checked})

    def _check_resolved_segments(self) -> None:
        """Checks that need the final segment values (overridden or derived)."""
        where = describe_source(self.source)
        for name, seg in self.segments().items():
            given = self.segment_overrides.get(name, {})
            prefix = f"segments.{name}"
            if not 0.0 < seg.com < seg.length:
                how = "" if "com" in given else " (derived from de Leva's proportions; set com_m)"
                raise SubjectError(
                    f"{prefix}.com_m must lie in (0, length_m) = (0, {seg.length:.4g}) m, "
                    f"got {seg.com:.4g}{how}{where}"
                )
            # Principal moments of a real body: each at most the sum of the other two.
            i_long, i_sag, i_trans = seg.inertia
            if i_long > i_sag + i_trans or i_sag > i_long + i_trans or i_trans > i_long + i_sag:
                raise SubjectError(
                    f"{prefix}.inertia_kgm2 must satisfy the triangle inequality (each moment "
                    f"<= the sum of the other two), got [{i_long:.4g}, {i_sag:.4g}, "
                    f"{i_trans:.4g}] kg m^2{where}"
                )

    # Mappings are read-only proxies, which neither hash nor pickle: do both by value.
    def __hash__(self) -> int:
        return hash(
            (
                self.mass,
                self.height,
                self.sex,
                self.name,
                tuple((s, tuple(v.items())) for s, v in self.segment_overrides.items()),
                self.hip_half_width,
                tuple(self.range_of_motion.items()),
                self.source,
            )
        )

    def __reduce__(self) -> tuple[Any, ...]:
        overrides = {s: dict(v) for s, v in self.segment_overrides.items()}
        return (
            type(self),
            (
                self.mass,
                self.height,
                self.sex,
                self.name,
                overrides,
                self.hip_half_width,
                dict(self.range_of_motion),
                self.source,
            ),
        )

    @property
    def hip_half_width_m(self) -> float:
        """Pelvis centre to hip joint centre, m (the given value or the default fraction)."""
        if self.hip_half_width is not None:
            return self.hip_half_width
        return HIP_HALF_WIDTH_FRACTION * self.height

    def segments(self) -> dict[str, Segment]:
        """Segment parameters: de Leva (1996) scaled to this subject, then the overrides.

        Returns
        -------
        dict[str, Segment]
            "thigh", "shank", "foot" (hip to toe); kg, m, kg m^2. An overridden
            segment's ``source`` names the overridden fields and where they came
            from, e.g. "de Leva 1996, male; mass, length from subject file s01.toml".
        """
        base = segment_parameters(self.mass, self.height, self.sex)
        heel_offset = HEEL_OFFSET_FRACTION * self.height
        result: dict[str, Segment] = {}
        for name, seg in base.items():
            given = self.segment_overrides.get(name)
            if not given:
                result[name] = seg
                continue
            # Mass and length feed de Leva's proportions; COM and inertia follow unless given.
            scaled = scale_segment(
                name,
                DE_LEVA_1996[self.sex][name],
                mass=given.get("mass", seg.mass),
                length=given.get("length", seg.length),
                endpoint_offset=heel_offset if name == "foot" else 0.0,
            )
            inertia = tuple(
                given.get(k, v) for k, v in zip(_INERTIA_KEYS, scaled.inertia, strict=True)
            )
            origin = self.source or "segment_overrides"
            result[name] = replace(
                scaled,
                com=given.get("com", scaled.com),
                inertia=inertia,
                source=f"{seg.source}; {', '.join(given)} from {origin}",
            )
        return result

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str | None = None) -> Subject:
        """Build a subject from the parsed contents of a subject file.

        Parameters
        ----------
        data : Mapping
            Tables as in the module docstring (degrees for ranges of motion).
        source : str, optional
            Where ``data`` came from, for messages.

        Raises
        ------
        SubjectError
            On unknown sections or keys, wrong types or invalid values.
        """
        return cls._from_mapping(data, source, default_name="reference")

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> Subject:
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
        return cls._from_mapping(data, f"subject file {path}", default_name=path.stem)

    @classmethod
    def _from_mapping(
        cls, data: Mapping[str, Any], source: str | None, default_name: str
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
                seg.update(zip(_INERTIA_KEYS, inertia, strict=True))
            overrides[seg_name] = seg

        rom: dict[str, tuple[float, float]] = {}
        rom_table = _table(data.get("range_of_motion_deg", {}), "range_of_motion_deg", where)
        for joint, bounds in rom_table.items():
            if not (
                isinstance(bounds, list) and len(bounds) == 2 and all(_is_real(b) for b in bounds)
            ):
                raise SubjectError(
                    f"range_of_motion_deg.{joint} must be a list of 2 numbers [lower, upper] "
                    f"in deg, got {bounds!r}{where}"
                )
            rom[joint] = (math.radians(bounds[0]), math.radians(bounds[1]))

        return cls(
            mass=table["body_mass_kg"],
            height=table["height_m"],
            sex=table["sex"],
            name=table.get("name", default_name),
            segment_overrides=overrides,
            hip_half_width=table.get("hip_half_width_m"),
            range_of_motion=rom,
            source=source,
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
