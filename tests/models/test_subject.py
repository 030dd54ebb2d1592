"""Subject validation, segment overrides and subject files."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
from pathlib import Path

import pytest

from emsmpc.errors import SubjectError
from emsmpc.models.anthropometry import (
    DE_LEVA_1996,
    HEEL_OFFSET_FRACTION,
    segment_parameters,
)
from emsmpc.models.subject import JOINT_NAMES, TOML_SECTIONS, Subject

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "subjects"

VALID = """
[subject]
name = "s01"
body_mass_kg = 75.0
height_m = 1.75
sex = "male"
"""


def write(tmp_path: Path, text: str, name: str = "s01.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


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
        "hip_rotation",
        "hip_abduction",
        "hip_flexion",
        "knee_flexion",
        "ankle_dorsiflexion",
    )
    assert TOML_SECTIONS == (
        "subject", "segments", "range_of_motion_deg", "muscles", "electrodes", "seat"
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


def test_com_and_inertia_overrides_are_literal(tmp_path):
    path = write(
        tmp_path,
        VALID
        + """
[segments.shank]
com_m = 0.2
inertia_kgm2 = [0.007, 0.041, 0.039]
""",
    )
    s = Subject.from_toml(path)
    shank = s.segments()["shank"]
    assert shank.com == 0.2
    assert shank.inertia == (0.007, 0.041, 0.039)
    assert shank.mass == pytest.approx(3.248, rel=2e-3)
    assert shank.source == (
        f"de Leva 1996, male; com, inertia_long, inertia_sagittal, inertia_transverse "
        f"from subject file {path}"
    )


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


def test_load_file_converts_degrees(tmp_path):
    path = write(
        tmp_path,
        VALID
        + """
hip_half_width_m = 0.09

[range_of_motion_deg]
knee_flexion = [0, 120]
ankle_dorsiflexion = [-30.0, 15]
""",
    )
    s = Subject.from_toml(path)
    assert s.name == "s01"
    assert s.source == f"subject file {path}"
    assert s.hip_half_width_m == 0.09
    assert s.range_of_motion["knee_flexion"] == pytest.approx((0.0, math.radians(120)))
    assert s.range_of_motion["ankle_dorsiflexion"] == pytest.approx(
        (math.radians(-30), math.radians(15))
    )


def test_name_defaults_to_file_stem(tmp_path):
    text = VALID.replace('name = "s01"\n', "")
    assert Subject.from_toml(write(tmp_path, text, "patient_7.toml")).name == "patient_7"


@pytest.mark.parametrize("name", ["reference_male.toml", "example_female.toml"])
def test_example_files_load(name):
    s = Subject.from_toml(EXAMPLES / name)
    segments = s.segments()
    assert tuple(segments) == ("thigh", "shank", "foot")
    assert all(seg.mass > 0 and 0 < seg.com < seg.length for seg in segments.values())


def test_reference_example_is_the_default_subject():
    s = Subject.from_toml(EXAMPLES / "reference_male.toml")
    assert s.segments() == Subject().segments()
    assert s.hip_half_width_m == pytest.approx(Subject().hip_half_width_m)


BAD_FILES = [
    pytest.param(VALID.replace("75.0", "-75.0"), "subject.body_mass_kg", id="negative-mass"),
    pytest.param(VALID.replace("1.75", "0.0"), "subject.height_m", id="zero-height"),
    pytest.param(
        VALID + "[range_of_motion_deg]\nknee_flexion = [150, 0]\n",
        "range_of_motion_deg.knee_flexion must have lower < upper, got [150.0, 0.0] deg",
        id="inverted-rom",
    ),
    pytest.param(VALID + "[stimulator]\nquadriceps = 1\n", "[stimulator]", id="unknown-section"),
    pytest.param(VALID + "mass = 75.0\n", "subject.mass is not a known key", id="unknown-key"),
    pytest.param(
        VALID + "[segments.thigh]\nmass = 10.0\n",
        "segments.thigh.mass is not a known key",
        id="unknown-segment-key",
    ),
    pytest.param(
        VALID + "[segments.pelvis]\nmass_kg = 10.0\n",
        "segments.pelvis is not a known segment",
        id="unknown-segment",
    ),
    pytest.param(
        VALID + "[range_of_motion_deg]\nknee = [0, 120]\n",
        "range_of_motion_deg.knee is not a known joint",
        id="unknown-joint",
    ),
    pytest.param(VALID.replace('"male"', '"robot"'), "subject.sex", id="unknown-sex"),
    pytest.param(
        VALID.replace("75.0", '"75 kg"'), "subject.body_mass_kg must be a number", id="str-mass"
    ),
    pytest.param(
        VALID.replace("1.75", "true"), "subject.height_m must be a number", id="bool-height"
    ),
    pytest.param(
        VALID + "[segments.foot]\ninertia_kgm2 = [0.001, 0.004]\n",
        "segments.foot.inertia_kgm2 must be a list of 3 numbers",
        id="inertia-length",
    ),
    pytest.param(
        VALID + '[segments.foot]\ninertia_kgm2 = [0.001, 0.004, "x"]\n',
        "segments.foot.inertia_kgm2[2]",
        id="inertia-type",
    ),
    pytest.param(
        VALID + "[range_of_motion_deg]\nknee_flexion = [0, 120, 150]\n",
        "range_of_motion_deg.knee_flexion must be a list of 2 numbers",
        id="rom-length",
    ),
    pytest.param(
        VALID + '[range_of_motion_deg]\nknee_flexion = ["0", "120"]\n',
        "range_of_motion_deg.knee_flexion",
        id="rom-type",
    ),
    pytest.param(
        VALID + "[range_of_motion_deg]\nknee_flexion = [0, 200]\n",
        "[-180, 180] deg",
        id="rom-beyond-180",
    ),
    pytest.param(VALID + "segments = 3\n", "subject.segments is not a known key", id="misplaced"),
    pytest.param("segments = 3\n" + VALID, "segments must be a table", id="flat"),
    pytest.param(
        VALID + "[segments]\nthigh = 3\n", "segments.thigh must be a table", id="segment-not-table"
    ),
    pytest.param("[segments.thigh]\nmass_kg = 10.0\n", "missing the [subject] table", id="no-subj"),
    pytest.param(
        VALID.replace("height_m = 1.75\n", ""), "subject.height_m is missing", id="missing-height"
    ),
    pytest.param(
        VALID + "[segments.thigh]\ncom_m = 0.5\n", "segments.thigh.com_m must lie in", id="com"
    ),
    pytest.param(VALID + "[subject\n", "not valid TOML", id="invalid-toml"),
    pytest.param(VALID + "[subject]\n", "not valid TOML", id="duplicate-table"),
]


@pytest.mark.parametrize(("text", "expected"), BAD_FILES)
def test_bad_subject_file(tmp_path, text, expected):
    path = write(tmp_path, text, "bad_subject.toml")
    with pytest.raises(SubjectError) as info:
        Subject.from_toml(path)
    message = str(info.value)
    assert expected in message
    assert "bad_subject.toml" in message


def test_missing_file(tmp_path):
    with pytest.raises(SubjectError, match=r"nowhere\.toml does not exist"):
        Subject.from_toml(tmp_path / "nowhere.toml")


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(SubjectError, match="cannot read subject file"):
        Subject.from_toml(tmp_path)


def test_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(VALID.replace("s01", "J\xfcrgen").encode("latin-1"))
    with pytest.raises(SubjectError, match=r"latin1\.toml"):
        Subject.from_toml(path)


def test_from_mapping_without_file():
    s = Subject.from_mapping(
        {"subject": {"body_mass_kg": 60, "height_m": 1.6, "sex": "female"}}, source="test dict"
    )
    assert (s.mass, s.height, s.sex, s.name) == (60.0, 1.6, "female", "reference")
    assert s.source == "test dict"
    with pytest.raises(SubjectError, match=r"\(test dict\)"):
        Subject.from_mapping({"subject": {"body_mass_kg": 60}}, source="test dict")
