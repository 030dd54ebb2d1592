"""Segment inertial parameters of the leg from body mass and stature (de Leva 1996).

Source: de Leva P., "Adjustments to Zatsiorsky-Seluyanov's segment inertia
parameters", J Biomech 29(9):1223-1230, 1996, Table 4 (adjusted
Zatsiorsky-Seluyanov parameters). Segment endpoints as de Leva defines them:

- thigh: hip joint centre (HJC) -> knee joint centre (KJC);
- shank: KJC -> lateral malleolus (taken here as the ankle joint);
- foot: heel -> tip of the longest toe.

The centre of mass (COM) is given from the first-named endpoint (hip, knee,
heel) as a fraction of the segment length, and the radii of gyration about
the COM as fractions of the segment length.

The foot and the heel offset
----------------------------
The kinematic chain's foot link runs from the ankle to the toe, but de Leva's
foot runs from the heel to the toe, and the heel lies behind the ankle. The
ankle is placed ``HEEL_OFFSET_FRACTION * stature`` in front of the heel
(0.05 m for a 1.741 m subject, as in the HeiMan model's Lua description of
de Leva's table), so for the foot::

    length (ankle -> toe) = L_deLeva - heel_offset
    com (from the ankle)  = com_fraction * L_deLeva - heel_offset

while the radii of gyration still scale with the heel-to-toe length L_deLeva.

Axis convention (link frames)
-----------------------------
Each leg link frame has

- x along the segment's long axis, from the proximal to the distal joint
  (hip -> knee, knee -> ankle; for the foot ankle -> toe);
- z along the medio-lateral flexion axis;
- y completing a right-handed frame (in the sagittal plane).

de Leva's "transverse" radius is about the transverse (medio-lateral) axis,
i.e. the flexion axis z; "sagittal" is about the sagittal axis (antero-
posterior for thigh and shank), here y; "longitudinal" is about the long
axis x (for the foot the heel-toe axis). The principal moments about the COM
in the link frame are therefore::

    (Ixx, Iyy, Izz) = (I_long, I_sag, I_trans) = m * (r_long L, r_sag L, r_trans L) ** 2

with L de Leva's segment length. The two readings of "sagittal" that the
literature allows differ by <= 0.4 % (thigh) to 10 % (foot) in the leg; this
module uses the one above, and ``tests/models/test_anthropometry.py`` pins it.
"""

from __future__ import annotations

from dataclasses import dataclass

from emsmpc.checks import positive
from emsmpc.errors import SubjectError

__all__ = [
    "DE_LEVA_1996",
    "HEEL_OFFSET_FRACTION",
    "HIP_HALF_WIDTH_FRACTION",
    "SEGMENT_NAMES",
    "SEXES",
    "DeLevaRow",
    "Segment",
    "scale_segment",
    "segment_parameters",
]

SEGMENT_NAMES: tuple[str, ...] = ("thigh", "shank", "foot")
"""Leg segments, ordered hip to toe."""

SEXES: tuple[str, ...] = ("male", "female")
"""Sexes of de Leva's table."""

HEEL_OFFSET_FRACTION: float = 0.05 / 1.741
"""Distance from the heel forward to the ankle joint, as a fraction of stature.

0.05 m for de Leva's 1.741 m male reference sample, from the HeiMan model
(Lua description of de Leva 1996, heel 0.05 m posterior of the ankle joint
centre). Used for both sexes.
"""

HIP_HALF_WIDTH_FRACTION: float = 0.10 / 1.75
"""Half the distance between the two hip joint centres, as a fraction of stature.

Engineering default, not from de Leva: 0.10 m for the 1.75 m reference
subject (the pelvis-centre to right-hip offset d0 of the leg5 chain).
"""


@dataclass(frozen=True)
class DeLevaRow:
    """One row of de Leva (1996) Table 4; every field is dimensionless.

    Attributes
    ----------
    mass_fraction : float
        Segment mass / body mass.
    length_fraction : float
        Segment length (between de Leva's endpoints) / stature.
    com_fraction : float
        COM distance from the proximal endpoint (hip, knee, heel) / segment length.
    r_sagittal, r_transverse, r_longitudinal : float
        Radii of gyration about the COM / segment length, about the sagittal
        (link y), transverse (link z, flexion) and longitudinal (link x) axes.
    """

    mass_fraction: float
    length_fraction: float
    com_fraction: float
    r_sagittal: float
    r_transverse: float
    r_longitudinal: float


# de Leva P., J Biomech 29(9):1223-1230, 1996, Table 4 (adjusted Zatsiorsky-Seluyanov).
# Endpoints: thigh HJC->KJC, shank KJC->lateral malleolus, foot heel->toe tip; COM from
# hip, knee, heel. Lengths are de Leva's mean lengths over the reference statures (males
# 1741 mm, females 1735 mm). Two transcription disagreements, resolved as the majority
# of transcriptions: male shank mass 4.33 % (not 4.32 %), female foot r_long 0.139 (not
# the male 0.124).
DE_LEVA_1996: dict[str, dict[str, DeLevaRow]] = {
    "male": {
        "thigh": DeLevaRow(0.1416, 0.2425, 0.4095, 0.329, 0.329, 0.149),
        "shank": DeLevaRow(0.0433, 0.2493, 0.4459, 0.255, 0.249, 0.103),
        "foot": DeLevaRow(0.0137, 0.1482, 0.4415, 0.257, 0.245, 0.124),
    },
    "female": {
        "thigh": DeLevaRow(0.1478, 0.2124, 0.3612, 0.369, 0.364, 0.162),
        "shank": DeLevaRow(0.0481, 0.2492, 0.4416, 0.271, 0.267, 0.093),
        "foot": DeLevaRow(0.0129, 0.1316, 0.4014, 0.299, 0.279, 0.139),
    },
}


@dataclass(frozen=True)
class Segment:
    """Inertial parameters of one leg link, in its link frame (see the module docstring).

    Attributes
    ----------
    name : str
        "thigh", "shank" or "foot".
    mass : float
        Segment mass, kg.
    length : float
        Joint-to-joint length used by the kinematic chain, m: thigh hip -> knee,
        shank knee -> ankle, foot ankle -> toe (de Leva's heel-to-toe length
        minus the heel offset).
    com : float
        COM position along the link x axis from the proximal joint, m (for the
        foot from the ankle, so de Leva's COM-from-heel minus the heel offset).
    inertia : tuple[float, float, float]
        Principal moments of inertia about the COM, kg m^2:
        (I_long, I_sag, I_trans) = (Ixx, Iyy, Izz) in the link frame.
    source : str
        Short citation of where the numbers come from, e.g. "de Leva 1996, male".
    """

    name: str
    mass: float
    length: float
    com: float
    inertia: tuple[float, float, float]
    source: str


def _check_positive(field: str, value: object, unit: str) -> float:
    """``value`` as a float if it is a finite real number > 0, else SubjectError."""
    return positive(value, field, unit, error=SubjectError)


def _check_sex(sex: object) -> str:
    if sex not in SEXES:
        raise SubjectError(f"sex must be one of {', '.join(map(repr, SEXES))}, got {sex!r}")
    return str(sex)


def scale_segment(
    name: str,
    row: DeLevaRow,
    mass: float,
    length: float,
    endpoint_offset: float = 0.0,
    source: str = "de Leva 1996",
) -> Segment:
    """A segment with de Leva's proportions, given its mass and joint-to-joint length.

    The COM and the radii of gyration are scaled by de Leva's segment length
    ``L = length + endpoint_offset``; the COM is then shifted to be measured
    from the proximal joint.

    Parameters
    ----------
    name : str
        Segment name, copied to the result.
    row : DeLevaRow
        The table row giving the proportions.
    mass : float
        Segment mass, kg.
    length : float
        Joint-to-joint length of the link (the chain's length), m.
    endpoint_offset : float
        Distance, m, from de Leva's proximal endpoint forward to the link's
        proximal joint, along the link: the heel offset for the foot, 0 for
        thigh and shank (whose endpoints are the joints).
    source : str
        Citation text for the result.

    Returns
    -------
    Segment
        com = com_fraction * L - endpoint_offset (m), inertia = mass * (r * L)^2
        as (I_long, I_sag, I_trans) (kg m^2).
    """
    L = length + endpoint_offset
    inertia = (
        mass * (row.r_longitudinal * L) ** 2,
        mass * (row.r_sagittal * L) ** 2,
        mass * (row.r_transverse * L) ** 2,
    )
    return Segment(
        name=name,
        mass=mass,
        length=length,
        com=row.com_fraction * L - endpoint_offset,
        inertia=inertia,
        source=source,
    )


def segment_parameters(mass: float, height: float, sex: str) -> dict[str, Segment]:
    """Scale de Leva's (1996) table to a subject.

    Parameters
    ----------
    mass : float
        Body mass, kg, > 0.
    height : float
        Stature, m, > 0.
    sex : str
        "male" or "female" (which half of the table to use).

    Returns
    -------
    dict[str, Segment]
        "thigh", "shank", "foot", in that order (hip to toe); lengths and COM
        in m, masses in kg, inertias in kg m^2. The foot's ``length`` and
        ``com`` are from the ankle, which lies ``HEEL_OFFSET_FRACTION * height``
        in front of the heel.

    Raises
    ------
    SubjectError
        If mass or height is not a finite number > 0, or sex is unknown.
    """
    mass = _check_positive("mass", mass, "kg")
    height = _check_positive("height", height, "m")
    sex = _check_sex(sex)
    heel_offset = HEEL_OFFSET_FRACTION * height
    segments: dict[str, Segment] = {}
    for name in SEGMENT_NAMES:
        row = DE_LEVA_1996[sex][name]
        # Only the foot's de Leva endpoint (the heel) is not the link's proximal joint.
        offset = heel_offset if name == "foot" else 0.0
        segments[name] = scale_segment(
            name,
            row,
            mass=row.mass_fraction * mass,
            length=row.length_fraction * height - offset,
            endpoint_offset=offset,
            source=f"de Leva 1996, {sex}",
        )
    return segments
