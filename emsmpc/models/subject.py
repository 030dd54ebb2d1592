"""A subject: body size, sex, segments, ranges of motion, muscles, electrodes, seat; files.

A :class:`Subject` is inert, validated, immutable data in SI units (kg, m,
rad, s). Everything the leg model needs from the person comes from it: the
segment parameters (:meth:`Subject.segments`, de Leva 1996 scaled to body
mass and stature, then the overrides), the hip half width, the ranges of
motion that replace the model's default joint limits, the muscle group
parameters (:meth:`Subject.muscle_parameters`), the groups that carry
electrodes and the seat contact (:meth:`Subject.seat_parameters`).

Subject files (TOML) are read by :func:`emsmpc.io.subject_files.load_subject`; the
file's spelling of each field (``subject.body_mass_kg``, ``muscles.<group>.tau_act_s``)
is the one every error message here uses, so a message about a file points at its key.
The file keys and the internal field names they map to are listed once, in
:data:`MUSCLE_TOML_KEYS` and :data:`SEAT_TOML_KEYS`; the ranges are those of
:class:`~emsmpc.models.muscle.MuscleGroupParameters` and
:class:`~emsmpc.models.seat.SeatParameters`, which do the checking.

Overrides and de Leva's proportions
-----------------------------------
An overridden segment mass or length is an input to de Leva's proportions:
unless they are overridden too, the COM and the inertia follow it (COM =
com_fraction * L, I = m (r L)^2, L the de Leva length). An overridden COM or
inertia is used as given.

EMG channels
------------
``Subject.emg`` lists the EMG channels of a recording (:class:`EmgChannel`: the
channel's name as the recording spells it, the muscle group it records and its MVC
value, the linear envelope at a maximum voluntary contraction in the recording's unit),
each channel at most once, in the order given.

Muscles and electrodes
----------------------
The muscle defaults are :func:`~emsmpc.models.muscle.default_muscle_parameters`
scaled to the subject's body mass and height (T_max_able by mass x height),
then the ``all`` overrides, then the group's own. An overridden T_max is used
as given, not scaled. The electrode groups are stored, and the problem's
controls ordered, in the canonical :data:`~emsmpc.models.muscle.MUSCLE_GROUP_NAMES`
order, whatever order the file lists them in.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any, NamedTuple

from emsmpc.checks import is_real, positive
from emsmpc.errors import ConfigError, SubjectError, describe_source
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
from emsmpc.models.muscle import (
    MUSCLE_GROUP_NAMES,
    MuscleGroupParameters,
    default_muscle_parameters,
)
from emsmpc.models.seat import SeatParameters

__all__ = [
    "EMG_CHANNEL_KEYS",
    "INERTIA_KEYS",
    "JOINT_NAMES",
    "MAX_BODY_MASS_KG",
    "MAX_HEIGHT_M",
    "MAX_HIP_HALF_WIDTH_M",
    "MUSCLES_ALL",
    "MUSCLE_FILE_KEYS",
    "MUSCLE_OVERRIDE_KEYS",
    "MUSCLE_TABLES",
    "MUSCLE_TOML_KEYS",
    "OVERRIDE_FILE_NAMES",
    "OVERRIDE_KEYS",
    "SEAT_FILE_KEYS",
    "SEAT_OVERRIDE_KEYS",
    "SEAT_TOML_KEYS",
    "EmgChannel",
    "FileKey",
    "Subject",
]

JOINT_NAMES: tuple[str, ...] = (
    "hip_flexion",
    "hip_abduction",
    "hip_rotation",
    "knee_flexion",
    "ankle_dorsiflexion",
)
"""The leg's joints, in chain order (pelvis to foot); the hip in the ISB / OpenSim order."""



OVERRIDE_KEYS: tuple[str, ...] = (
    "mass",
    "length",
    "com",
    "inertia_long",
    "inertia_sagittal",
    "inertia_transverse",
)
"""Keys of ``Subject.segment_overrides[segment]`` (SI: kg, m, m, kg m^2)."""

INERTIA_KEYS = OVERRIDE_KEYS[3:]
# Subject-file spelling of each override key, for messages and parsing.
OVERRIDE_FILE_NAMES = {
    "mass": "mass_kg",
    "length": "length_m",
    "com": "com_m",
    "inertia_long": "inertia_kgm2[0] (longitudinal)",
    "inertia_sagittal": "inertia_kgm2[1] (sagittal)",
    "inertia_transverse": "inertia_kgm2[2] (transverse)",
}
_OVERRIDE_UNITS = {"mass": "kg", "length": "m", "com": "m"}


@dataclass(frozen=True)
class EmgChannel:
    """One EMG channel of a recording and the muscle group it records.

    Attributes:
        name: the channel's label in the recording (a CSV/.sto column, a C3D analog label).
        group: a muscle group of :data:`~emsmpc.models.muscle.MUSCLE_GROUP_NAMES`.
        mvc: > 0, the channel's linear envelope (high-passed, rectified, low-passed) at a
            maximum voluntary contraction, in the recording's unit (V in the files emsmpc
            writes): the excitation is the envelope divided by it.
    """

    name: str
    group: str
    mvc: float


class FileKey(NamedTuple):
    """One key of a subject-file table and the internal field it sets."""

    file: str  # spelling in the file; a name ending in _deg holds degrees (radians inside)
    field: str  # internal field name
    unit: str  # unit of the internal value, for messages ("" when dimensionless)
    is_list: bool = False  # a list of numbers rather than one number


MUSCLE_FILE_KEYS: tuple[FileKey, ...] = (
    FileKey("T_max_Nm", "T_max_able", "N m"),
    FileKey("fes_fraction", "fes_fraction", ""),
    FileKey("threshold", "u_thr", ""),
    FileKey("saturation", "u_sat", ""),
    FileKey("recruitment_sharpness", "recruitment_sharpness", ""),
    FileKey("tau_act_s", "tau_act", "s"),
    FileKey("tau_deact_s", "tau_deact", "s"),
    FileKey("optimal_angle_deg", "c3", "rad"),
    FileKey("angle_width_per_rad", "c2", "1/rad"),
    FileKey("omega_max_rad_s", "omega_max", "rad/s"),
    FileKey("fv_curvature", "fv_curvature", ""),
    FileKey("fv_ecc_max", "fv_ecc_max", ""),
    FileKey("fl_floor", "fl_floor", ""),
    FileKey("T_fat_s", "T_fat", "s"),
    FileKey("T_rec_s", "T_rec", "s"),
    FileKey("fit_min", "fit_min", ""),
)
SEAT_FILE_KEYS: tuple[FileKey, ...] = (
    FileKey("stiffness_N_per_m", "stiffness", "N/m"),
    FileKey("damping_Ns_per_m", "damping", "N s/m"),
    FileKey("smoothing_m", "smoothing", "m"),
    FileKey("point_fractions", "point_fractions", "", is_list=True),
    FileKey("thigh_radius_m", "thigh_radius", "m"),
    FileKey("plane_height_m", "plane_height", "m"),
)
_MUSCLE_BY_FIELD = {k.field: k for k in MUSCLE_FILE_KEYS}
_SEAT_BY_FIELD = {k.field: k for k in SEAT_FILE_KEYS}

MUSCLE_TOML_KEYS: Mapping[str, str] = MappingProxyType({k.file: k.field for k in MUSCLE_FILE_KEYS})
"""``[muscles.<group>]`` file key -> :class:`MuscleGroupParameters` field it overrides."""
MUSCLE_OVERRIDE_KEYS: tuple[str, ...] = tuple(k.field for k in MUSCLE_FILE_KEYS)
"""Keys of ``Subject.muscles[group]``: overridable MuscleGroupParameters fields (SI, rad)."""
SEAT_TOML_KEYS: Mapping[str, str] = MappingProxyType({k.file: k.field for k in SEAT_FILE_KEYS})
"""``[seat]`` file key -> :class:`SeatParameters` field it overrides."""
SEAT_OVERRIDE_KEYS: tuple[str, ...] = tuple(k.field for k in SEAT_FILE_KEYS)
"""Keys of ``Subject.seat``: overridable SeatParameters fields (SI)."""
EMG_CHANNEL_KEYS: tuple[str, ...] = ("group", "mvc")
"""Keys of a subject file's ``[emg.<channel>]`` table (both required)."""
MUSCLES_ALL: str = "all"
"""Key of ``Subject.muscles`` (table ``[muscles.all]``) whose overrides apply to every group."""
MUSCLE_TABLES: tuple[str, ...] = (MUSCLES_ALL, *MUSCLE_GROUP_NAMES)


def _field_pattern(keys: tuple[FileKey, ...]) -> re.Pattern[str]:
    names = sorted((k.field for k in keys), key=len, reverse=True)
    return re.compile(r"\b(" + "|".join(map(re.escape, names)) + r")\b")


_MUSCLE_FIELD_PATTERN = _field_pattern(MUSCLE_FILE_KEYS)
_SEAT_FIELD_PATTERN = _field_pattern(SEAT_FILE_KEYS)

# Plausibility bounds: they catch unit slips (grams, centimetres), not unusual people.
MAX_BODY_MASS_KG: float = 500.0
MAX_HEIGHT_M: float = 3.0
MAX_HIP_HALF_WIDTH_M: float = 0.5
_ANGLE_LIMIT = math.pi + 1e-12  # rad; the slack lets [-180, 180] deg through rounding


def _number(
    field_name: str,
    value: object,
    unit: str,
    source: str | None,
    upper: float | None = None,
    upper_note: str = "",
) -> float:
    """``value`` as a float if it is a finite real in (0, upper], else SubjectError."""
    return positive(value, field_name, unit, upper=upper, note=upper_note, error=SubjectError,
                    source=source)


def _deg_text(value: float) -> str:
    # Round away the noise of deg -> rad -> deg so a file's 150 reads back as 150.0.
    return repr(round(math.degrees(value), 9))


def _empty_mapping() -> Mapping[str, Any]:
    return MappingProxyType({})


def _is_list_like(value: object) -> bool:
    return not isinstance(value, (str, bytes, Mapping)) and hasattr(value, "__len__")


def _override_value(field_name: str, value: object, key: FileKey, where: str) -> float:
    """``value`` as a float if it is a finite real, else SubjectError; angles within +-180 deg."""
    in_degrees = key.file.endswith("_deg")
    unit = f" in {key.unit}" if key.unit else ""
    if not is_real(value):
        raise SubjectError(
            f"{field_name} must be a number{unit}, got {value!r} ({type(value).__name__}){where}"
        )
    shown = f"{_deg_text(value)} deg" if in_degrees else repr(value)
    if not math.isfinite(value):
        raise SubjectError(f"{field_name} must be a finite number, got {shown}{where}")
    if in_degrees and abs(value) > _ANGLE_LIMIT:
        raise SubjectError(f"{field_name} must lie within [-180, 180] deg, got {shown}{where}")
    return float(value)


def _reworded(
    message: str, pattern: re.Pattern[str], file_name: Mapping[str, str], head: Callable[[str], str]
) -> str | None:
    """A ConfigError ``message`` naming internal fields, in the subject file's spelling.

    The first internal field name in ``message`` (``pattern`` matches them) and all
    before it become ``head(field)``; later field names become their file keys. None
    if the message names no field. This relies on MuscleGroupParameters and
    SeatParameters naming the offending field in their messages; when a message names
    none, callers fall back to quoting it whole.
    """
    first = pattern.search(message)
    if first is None:
        return None
    tail = pattern.sub(lambda m: file_name[m.group(1)], message[first.end() :])
    return head(first.group(1)) + tail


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
    muscles : Mapping[str, Mapping[str, float]]
        Per muscle group (a name in ``MUSCLE_GROUP_NAMES``, or ``"all"`` for
        every group), values replacing the defaults: any of
        ``MUSCLE_OVERRIDE_KEYS``, internal field names of
        :class:`~emsmpc.models.muscle.MuscleGroupParameters` in its units
        (N m, s, rad, rad/s; c3 in rad). ``"all"`` is applied first, then the
        group's own. Stored read-only; see :meth:`muscle_parameters`.
    electrodes : tuple[str, ...] or None
        The muscle groups that carry electrodes, each at most once; None: not
        specified (the problem decides). Stored in the canonical
        ``MUSCLE_GROUP_NAMES`` order, which is the order of the controls,
        whatever order was given.
    emg : tuple[EmgChannel, ...]
        The EMG channels of a recording (name, group, MVC), each name at most once, in
        the order given; empty: no EMG. Mappings ``{"group": ..., "mvc": ...}`` (a
        subject file's ``[emg.<channel>]`` tables) are accepted per channel name.
    seat : Mapping[str, object]
        Values replacing :class:`~emsmpc.models.seat.SeatParameters` defaults:
        any of ``SEAT_OVERRIDE_KEYS`` (N/m, N s/m, m; ``point_fractions`` a
        sequence of fractions of the thigh length). Stored read-only; see
        :meth:`seat_parameters`.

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
    muscles: Mapping[str, Mapping[str, float]] = field(default_factory=_empty_mapping)
    electrodes: tuple[str, ...] | None = None
    seat: Mapping[str, Any] = field(default_factory=_empty_mapping)
    emg: tuple[EmgChannel, ...] = ()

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
        set_(self, "muscles", self._checked_muscles())
        set_(self, "electrodes", self._checked_electrodes())
        set_(self, "seat", self._checked_seat())
        set_(self, "emg", self._checked_emg())
        # Ranges and relations between fields are the parameter classes' to check.
        self.muscle_parameters()
        self.seat_parameters()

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
                field_name = f"segments.{seg_name}.{OVERRIDE_FILE_NAMES[key]}"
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
                or not all(is_real(b) for b in bounds)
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

    def _checked_muscles(self) -> Mapping[str, Mapping[str, float]]:
        where = describe_source(self.source)
        muscles = self.muscles
        if not isinstance(muscles, Mapping):
            raise SubjectError(
                f"muscles must be a mapping of muscle group (or {MUSCLES_ALL!r}) to overrides, "
                f"got {muscles!r}{where}"
            )
        checked: dict[str, Mapping[str, float]] = {}
        for group, values in muscles.items():
            prefix = f"muscles.{group}"
            if group not in MUSCLE_TABLES:
                raise SubjectError(
                    f"{prefix} is not a known muscle group; allowed: "
                    f"{', '.join(MUSCLE_TABLES)}{where}"
                )
            if not isinstance(values, Mapping):
                raise SubjectError(f"{prefix} must be a table of overrides, got {values!r}{where}")
            given: dict[str, float] = {}
            for key, value in values.items():
                spec = _MUSCLE_BY_FIELD.get(key)
                if spec is None:
                    raise SubjectError(
                        f"{prefix} has unknown override {key!r}; allowed: "
                        f"{', '.join(MUSCLE_OVERRIDE_KEYS)}{where}"
                    )
                given[key] = _override_value(f"{prefix}.{spec.file}", value, spec, where)
            checked[group] = MappingProxyType(
                {k: given[k] for k in MUSCLE_OVERRIDE_KEYS if k in given}
            )
        return MappingProxyType({g: checked[g] for g in MUSCLE_TABLES if g in checked})

    def _checked_electrodes(self) -> tuple[str, ...] | None:
        where = describe_source(self.source)
        groups = self.electrodes
        if groups is None:
            return None
        name = "electrodes.groups"
        if not _is_list_like(groups):
            raise SubjectError(
                f"{name} must be a list of muscle group names, got {groups!r}{where}"
            )
        if len(groups) == 0:
            raise SubjectError(
                f"{name} must name at least one muscle group (leave out [electrodes] to let "
                f"the problem decide), got {list(groups)!r}{where}"
            )
        seen: set[str] = set()
        for i, group in enumerate(groups):
            if group not in MUSCLE_GROUP_NAMES:
                raise SubjectError(
                    f"{name}[{i}] must be one of {', '.join(MUSCLE_GROUP_NAMES)}, "
                    f"got {group!r}{where}"
                )
            if group in seen:
                raise SubjectError(
                    f"{name} must list each muscle group at most once, got {group!r} twice "
                    f"in {list(groups)!r}{where}"
                )
            seen.add(group)
        # Canonical order: the controls follow MUSCLE_GROUP_NAMES, not the file.
        return tuple(g for g in MUSCLE_GROUP_NAMES if g in seen)

    def _checked_emg(self) -> tuple[EmgChannel, ...]:
        where = describe_source(self.source)
        given = self.emg
        if isinstance(given, Mapping):  # name -> {"group": ..., "mvc": ...} or EmgChannel
            items = []
            for name, spec in given.items():
                if isinstance(spec, EmgChannel):
                    items.append(spec)
                    continue
                if not isinstance(spec, Mapping):
                    raise SubjectError(
                        f"emg.{name} must be a table with group and mvc, got {spec!r}{where}"
                    )
                unknown = [k for k in spec if k not in EMG_CHANNEL_KEYS]
                if unknown:
                    raise SubjectError(
                        f"emg.{name}.{unknown[0]} is not a known key; allowed: "
                        f"{', '.join(EMG_CHANNEL_KEYS)}{where}"
                    )
                for key in EMG_CHANNEL_KEYS:
                    if key not in spec:
                        raise SubjectError(f"emg.{name}.{key} is missing (required){where}")
                items.append(EmgChannel(name, spec["group"], spec["mvc"]))
            given = tuple(items)
        if isinstance(given, (str, bytes)) or not _is_list_like(given):
            raise SubjectError(
                f"emg must be a sequence of EmgChannel (or a table per channel), got "
                f"{given!r}{where}"
            )
        checked: list[EmgChannel] = []
        seen: set[str] = set()
        for ch in given:
            if not isinstance(ch, EmgChannel):
                raise SubjectError(f"emg entries must be EmgChannel, got {ch!r}{where}")
            if not isinstance(ch.name, str) or not ch.name.strip() or "," in ch.name:
                raise SubjectError(
                    f"emg channel names must be non-empty texts without commas, got "
                    f"{ch.name!r}{where}"
                )
            if ch.name in seen:
                raise SubjectError(
                    f"emg.{ch.name} is given twice; each channel at most once{where}"
                )
            seen.add(ch.name)
            if ch.group not in MUSCLE_GROUP_NAMES:
                raise SubjectError(
                    f"emg.{ch.name}.group must be one of {', '.join(MUSCLE_GROUP_NAMES)}, got "
                    f"{ch.group!r}{where}"
                )
            mvc = positive(ch.mvc, f"emg.{ch.name}.mvc", "(the recording's unit)",
                           error=SubjectError, source=self.source)
            checked.append(EmgChannel(ch.name, ch.group, mvc))
        return tuple(checked)

    def _checked_seat(self) -> Mapping[str, Any]:
        where = describe_source(self.source)
        seat = self.seat
        if not isinstance(seat, Mapping):
            raise SubjectError(f"seat must be a mapping of overrides, got {seat!r}{where}")
        checked: dict[str, Any] = {}
        for key, value in seat.items():
            spec = _SEAT_BY_FIELD.get(key)
            if spec is None:
                raise SubjectError(
                    f"seat has unknown override {key!r}; allowed: "
                    f"{', '.join(SEAT_OVERRIDE_KEYS)}{where}"
                )
            name = f"seat.{spec.file}"
            if spec.is_list:
                if not _is_list_like(value):
                    raise SubjectError(f"{name} must be a list of numbers, got {value!r}{where}")
                checked[key] = tuple(
                    _override_value(f"{name}[{i}]", v, spec, where) for i, v in enumerate(value)
                )
            else:
                checked[key] = _override_value(name, value, spec, where)
        return MappingProxyType({k: checked[k] for k in SEAT_OVERRIDE_KEYS if k in checked})

    def _muscle_error(self, group: str, exc: ConfigError) -> SubjectError:
        """``exc`` from building ``group``'s parameters, in the file's spelling."""
        own = self.muscles.get(group, {})
        shared = self.muscles.get(MUSCLES_ALL, {})

        def head(internal: str) -> str:
            key = _MUSCLE_BY_FIELD[internal].file
            if internal in own:
                return f"muscles.{group}.{key}"
            if internal in shared:
                return f"muscles.{MUSCLES_ALL}.{key} (applied to {group})"
            return f"muscles.{group}.{key} (default)"

        names = {k.field: k.file for k in MUSCLE_FILE_KEYS}
        text = _reworded(str(exc), _MUSCLE_FIELD_PATTERN, names, head)
        return SubjectError(f"{text or f'muscles.{group}: {exc}'}{describe_source(self.source)}")

    def _seat_error(self, exc: ConfigError) -> SubjectError:
        """``exc`` from building the seat parameters, in the file's spelling."""
        names = {k.field: k.file for k in SEAT_FILE_KEYS}
        text = _reworded(str(exc), _SEAT_FIELD_PATTERN, names, lambda f: f"seat.{names[f]}")
        return SubjectError(f"{text or f'seat: {exc}'}{describe_source(self.source)}")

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
                tuple((g, tuple(v.items())) for g, v in self.muscles.items()),
                self.electrodes,
                tuple(self.seat.items()),
                self.emg,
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
                {g: dict(v) for g, v in self.muscles.items()},
                self.electrodes,
                dict(self.seat),
                self.emg,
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
                given.get(k, v) for k, v in zip(INERTIA_KEYS, scaled.inertia, strict=True)
            )
            origin = self.source or "segment_overrides"
            result[name] = replace(
                scaled,
                com=given.get("com", scaled.com),
                inertia=inertia,
                source=f"{seg.source}; {', '.join(given)} from {origin}",
            )
        return result

    def muscle_parameters(self) -> dict[str, MuscleGroupParameters]:
        """Muscle group parameters of this subject, keyed by name in canonical order.

        Returns
        -------
        dict[str, MuscleGroupParameters]
            :func:`~emsmpc.models.muscle.default_muscle_parameters` scaled to this
            subject's body mass and height (T_max_able by mass x height), then the
            ``"all"`` overrides, then the group's own (N m, s, rad, rad/s). An
            overridden T_max_able is used as given, not scaled. For the Anderson
            groups omega_max and fv_curvature default to the values derived from
            c4, c5; overriding one leaves the other as derived.

        Raises
        ------
        SubjectError
            Only while the subject is validated (never once it exists): an override
            outside what MuscleGroupParameters allows, named in the file's spelling.
        """
        shared = self.muscles.get(MUSCLES_ALL, {})
        result: dict[str, MuscleGroupParameters] = {}
        for name, base in default_muscle_parameters(self.mass, self.height).items():
            given = {**shared, **self.muscles.get(name, {})}
            try:
                result[name] = replace(base, **given) if given else base
            except ConfigError as exc:
                raise self._muscle_error(name, exc) from exc
        return result

    def seat_parameters(self) -> SeatParameters:
        """The seat contact: SeatParameters defaults, then this subject's ``seat`` overrides.

        Raises
        ------
        SubjectError
            Only while the subject is validated: an override outside what
            SeatParameters allows, named in the file's spelling.
        """
        try:
            return SeatParameters(**self.seat)
        except ConfigError as exc:
            raise self._seat_error(exc) from exc
