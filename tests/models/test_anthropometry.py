"""de Leva (1996) table, its scaling, and the foot's heel offset."""

from __future__ import annotations

import math

import pytest

from emsmpc.errors import SubjectError
from emsmpc.models.anthropometry import (
    DE_LEVA_1996,
    HEEL_OFFSET_FRACTION,
    HIP_HALF_WIDTH_FRACTION,
    SEGMENT_NAMES,
    segment_parameters,
)

REL = 2e-3

# Worked values for the reference subject (75 kg, 1.75 m, male), computed by hand from
# de Leva's Table 4: m kg, length m (joint to joint),
# COM m from the proximal joint, (I_long, I_sag, I_trans) kg m^2. Written as printed, so
# a value with few digits is compared to within half a unit of its last digit.
REFERENCE = {
    "thigh": ("10.620", "0.4244", "0.1738", ("0.0425", "0.2070", "0.2070")),
    "shank": ("3.248", "0.4362", "0.1945", ("0.0066", "0.0402", "0.0383")),
    "foot": ("1.028", "0.2091", "0.0643", ("0.00106", "0.00457", "0.00415")),
}


def approx_printed(text: str):
    """pytest.approx of a printed decimal: rel 2e-3, or half a unit of its last digit."""
    decimals = len(text.split(".")[1])
    return pytest.approx(float(text), rel=REL, abs=0.5 * 10.0**-decimals)


@pytest.fixture(scope="module")
def reference() -> dict:
    return segment_parameters(75.0, 1.75, "male")


@pytest.mark.parametrize("name", SEGMENT_NAMES)
def test_reference_subject_worked_values(reference, name):
    mass, length, com, inertia = REFERENCE[name]
    seg = reference[name]
    assert seg.name == name
    assert seg.mass == approx_printed(mass)
    assert seg.length == approx_printed(length)
    assert seg.com == approx_printed(com)
    assert seg.inertia == tuple(approx_printed(i) for i in inertia)
    assert seg.source == "de Leva 1996, male"


def test_segments_ordered_hip_to_toe(reference):
    assert tuple(reference) == ("thigh", "shank", "foot")


def test_foot_heel_offset(reference):
    foot = reference["foot"]
    heel_offset = HEEL_OFFSET_FRACTION * 1.75
    assert heel_offset == pytest.approx(0.0503, rel=REL)
    # de Leva's heel-to-toe length is the chain's ankle-to-toe length plus the offset.
    assert foot.length + heel_offset == pytest.approx(0.2594, rel=REL)
    assert foot.com + heel_offset == pytest.approx(0.1145, rel=REL)
    assert 0.0 < foot.com < foot.length


def test_hip_half_width_fraction():
    assert HIP_HALF_WIDTH_FRACTION * 1.75 == pytest.approx(0.10)


@pytest.mark.parametrize(
    ("sex", "fractions"),
    [("male", (0.1416, 0.0433, 0.0137)), ("female", (0.1478, 0.0481, 0.0129))],
)
def test_mass_fractions(sex, fractions):
    table = DE_LEVA_1996[sex]
    assert tuple(table[name].mass_fraction for name in SEGMENT_NAMES) == fractions


def test_transcription_disagreements_resolved():
    assert DE_LEVA_1996["female"]["foot"].r_longitudinal == 0.139
    assert DE_LEVA_1996["male"]["shank"].mass_fraction == 0.0433


@pytest.mark.parametrize("sex", ["male", "female"])
@pytest.mark.parametrize("name", SEGMENT_NAMES)
def test_inertia_is_m_rL_squared_in_link_axes(sex, name):
    mass, height = 68.0, 1.62
    row = DE_LEVA_1996[sex][name]
    seg = segment_parameters(mass, height, sex)[name]
    L = row.length_fraction * height  # de Leva's length: for the foot heel to toe
    m = row.mass_fraction * mass
    assert seg.mass == pytest.approx(m)
    expected = (
        m * (row.r_longitudinal * L) ** 2,  # Ixx, long axis
        m * (row.r_sagittal * L) ** 2,  # Iyy
        m * (row.r_transverse * L) ** 2,  # Izz, flexion axis
    )
    assert seg.inertia == pytest.approx(expected, rel=1e-12)
    offset = HEEL_OFFSET_FRACTION * height if name == "foot" else 0.0
    assert seg.length == pytest.approx(L - offset, rel=1e-12)
    assert seg.com == pytest.approx(row.com_fraction * L - offset, rel=1e-12)
    assert seg.source == f"de Leva 1996, {sex}"


@pytest.mark.parametrize("sex", ["male", "female"])
def test_table_moments_are_physical(sex):
    # Principal moments of a rigid body satisfy the triangle inequality.
    for seg in segment_parameters(75.0, 1.75, sex).values():
        a, b, c = seg.inertia
        assert a <= b + c and b <= a + c and c <= a + b
        assert 0.0 < seg.com < seg.length


@pytest.mark.parametrize("sex", ["male", "female"])
def test_scaling_with_height_and_mass(sex):
    base = segment_parameters(70.0, 1.70, sex)
    tall = segment_parameters(70.0, 3.40, sex)  # height doubled
    heavy = segment_parameters(140.0, 1.70, sex)
    for name in SEGMENT_NAMES:
        b, t, h = base[name], tall[name], heavy[name]
        assert t.length == pytest.approx(2.0 * b.length, rel=1e-12)
        assert t.com == pytest.approx(2.0 * b.com, rel=1e-12)
        assert t.mass == pytest.approx(b.mass, rel=1e-12)
        assert h.mass == pytest.approx(2.0 * b.mass, rel=1e-12)
        assert h.length == pytest.approx(b.length, rel=1e-12)
        # I ~ m L^2: x4 with height, x2 with mass.
        assert t.inertia == pytest.approx(tuple(4.0 * i for i in b.inertia), rel=1e-12)
        assert h.inertia == pytest.approx(tuple(2.0 * i for i in b.inertia), rel=1e-12)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        ((-75.0, 1.75, "male"), "mass"),
        ((0.0, 1.75, "male"), "mass"),
        ((math.nan, 1.75, "male"), "mass"),
        ((75.0, 0.0, "male"), "height"),
        ((75.0, -1.0, "male"), "height"),
        ((75.0, math.inf, "male"), "height"),
        ((75.0, "1.75", "male"), "height"),
        ((75.0, 1.75, "other"), "sex"),
        ((75.0, 1.75, "Male"), "sex"),
    ],
)
def test_invalid_arguments(args, expected):
    with pytest.raises(SubjectError, match=expected) as info:
        segment_parameters(*args)
    # The message also says what is allowed.
    assert "must be" in str(info.value)
    assert isinstance(info.value, ValueError)
