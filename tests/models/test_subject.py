"""Subject validation, segment overrides and subject files."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import pytest

from emsmpc.errors import SubjectError
from emsmpc.models.anthropometry import (
    DE_LEVA_1996,
    HEEL_OFFSET_FRACTION,
    segment_parameters,
)
from emsmpc.models.subject import JOINT_NAMES, Subject

# ---------------------------------------------------------------- construction


def test_defaults_are_the_reference_subject():
    s = Subject()
    assert (s.mass, s.height, s.sex, s.name) == (75.0, 1.75, "male", "reference")
    assert s.segments() == segment_parameters(75.0, 1.75, "male")
    assert s.hip_half_width_m == pytest.approx(0.10)
    assert Subject(hip_half_width=0.12).hip_half_width_m == 0.12
    assert Subject(height=1.50).hip_half_width_m == pytest.approx(0.10 * 1.50 / 1.75)


def test_joint_names():
    assert JOINT_NAMES == (
        "hip_flexion",
        "hip_abduction",
        "hip_rotation",
        "knee_flexion",
        "ankle_dorsiflexion",
    )


def test_subject_is_immutable_and_copies_its_inputs():
    overrides = {"thigh": {"mass": 10.0}}
    rom = {"knee_flexion": (0.0, 2.0)}
    s = Subject(segment_overrides=overrides, range_of_motion=rom)
    overrides["thigh"]["mass"] = 1.0
    rom["knee_flexion"] = (0.0, 1.0)
    assert s.segment_overrides["thigh"]["mass"] == 10.0
    assert s.range_of_motion["knee_flexion"] == (0.0, 2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mass = 80.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        s.segment_overrides["thigh"]["mass"] = 1.0  # type: ignore[index]
    with pytest.raises(TypeError):
        s.range_of_motion["hip_flexion"] = (0.0, 1.0)  # type: ignore[index]


def test_equal_subjects_hash_pickle_and_copy_alike():
    a = Subject(segment_overrides={"foot": {"mass": 1.0}}, range_of_motion={"knee_flexion": (0, 2)})
    b = Subject(segment_overrides={"foot": {"mass": 1.0}}, range_of_motion={"knee_flexion": (0, 2)})
    assert a == b and hash(a) == hash(b)
    assert a != Subject()
    assert pickle.loads(pickle.dumps(a)) == a
    assert copy.deepcopy(a) == a
    assert dataclasses.replace(a, mass=80.0).mass == 80.0


# ---------------------------------------------------------------- overrides


def test_mass_and_length_overrides_keep_de_leva_proportions():
    s = Subject(segment_overrides={"thigh": {"mass": 11.0, "length": 0.40}})
    thigh = s.segments()["thigh"]
    row = DE_LEVA_1996["male"]["thigh"]
    assert (thigh.mass, thigh.length) == (11.0, 0.40)
    assert thigh.com == pytest.approx(row.com_fraction * 0.40)
    assert thigh.inertia[2] == pytest.approx(11.0 * (row.r_transverse * 0.40) ** 2)
    assert thigh.source == "de Leva 1996, male; mass, length from segment_overrides"
    # The other segments are untouched.
    base = segment_parameters(75.0, 1.75, "male")
    assert s.segments()["shank"] == base["shank"]


def test_foot_length_override_is_ankle_to_toe():
    s = Subject(segment_overrides={"foot": {"length": 0.20}})
    foot = s.segments()["foot"]
    row = DE_LEVA_1996["male"]["foot"]
    heel = HEEL_OFFSET_FRACTION * 1.75
    L = 0.20 + heel  # de Leva's heel-to-toe length
    assert foot.length == 0.20
    assert foot.com == pytest.approx(row.com_fraction * L - heel)
    assert foot.inertia[0] == pytest.approx(foot.mass * (row.r_longitudinal * L) ** 2)




@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({"mass": -75.0}, "subject.body_mass_kg must be a finite number in (0, 500] kg, got -75.0"),
        ({"mass": 75000.0}, "subject.body_mass_kg"),
        ({"mass": math.nan}, "subject.body_mass_kg"),
        ({"height": 0.0}, "subject.height_m must be a finite number in (0, 3] m, got 0.0"),
        ({"height": 175.0}, "subject.height_m"),
        ({"sex": "f"}, "subject.sex must be one of 'male', 'female', got 'f'"),
        ({"name": ""}, "subject.name"),
        ({"hip_half_width": -0.1}, "subject.hip_half_width_m"),
        ({"segment_overrides": {"pelvis": {"mass": 1.0}}}, "segments.pelvis is not a known"),
        ({"segment_overrides": {"thigh": {"weight": 1.0}}}, "unknown override 'weight'"),
        ({"segment_overrides": {"thigh": {"mass": 0.0}}}, "segments.thigh.mass_kg"),
        ({"segment_overrides": {"thigh": {"mass": 80.0}}}, "at most the body mass"),
        ({"segment_overrides": {"shank": {"length": 2.0}}}, "segments.shank.length_m"),
        ({"segment_overrides": {"shank": {"com": 0.5}}}, "segments.shank.com_m must lie in"),
        ({"segment_overrides": {"foot": {"length": 0.03}}}, "segments.foot.com_m"),
        ({"segment_overrides": {"foot": {"inertia_long": 0.1}}}, "triangle inequality"),
        ({"segment_overrides": {"foot": {"inertia_long": -1.0}}}, "inertia_kgm2[0]"),
        ({"range_of_motion": {"knee": (0.0, 1.0)}}, "range_of_motion_deg.knee is not a known"),
        ({"range_of_motion": {"knee_flexion": (2.0, 0.0)}}, "lower < upper"),
        ({"range_of_motion": {"knee_flexion": (0.0, 4.0)}}, "[-180, 180] deg"),
        ({"range_of_motion": {"knee_flexion": (0.0,)}}, "pair of numbers"),
    ],
)
def test_invalid_subject(kwargs, expected):
    with pytest.raises(SubjectError) as info:
        Subject(**kwargs)
    assert expected in str(info.value)


# ---------------------------------------------------------------- subject files




















