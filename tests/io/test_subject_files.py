"""Subject files (TOML) read into a Subject: units, defaults, every error names the key."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
from pathlib import Path

import pytest
from helpers import ROOT

from emsmpc.errors import SubjectError
from emsmpc.io.subject_files import TOML_SECTIONS, load_subject, subject_from_mapping
from emsmpc.models.seat import SeatParameters
from emsmpc.models.subject import Subject

EXAMPLES = ROOT / "examples" / "subjects"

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


def test_sections():
    assert TOML_SECTIONS == (
        "subject", "segments", "range_of_motion_deg", "muscles", "electrodes", "seat", "emg"
    )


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
    s = load_subject(path)
    shank = s.segments()["shank"]
    assert shank.com == 0.2
    assert shank.inertia == (0.007, 0.041, 0.039)
    assert shank.mass == pytest.approx(3.248, rel=2e-3)
    assert shank.source == (
        f"de Leva 1996, male; com, inertia_long, inertia_sagittal, inertia_transverse "
        f"from subject file {path}"
    )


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
    s = load_subject(path)
    assert s.name == "s01"
    assert s.source == f"subject file {path}"
    assert s.hip_half_width_m == 0.09
    assert s.range_of_motion["knee_flexion"] == pytest.approx((0.0, math.radians(120)))
    assert s.range_of_motion["ankle_dorsiflexion"] == pytest.approx(
        (math.radians(-30), math.radians(15))
    )


def test_name_defaults_to_file_stem(tmp_path):
    text = VALID.replace('name = "s01"\n', "")
    assert load_subject(write(tmp_path, text, "patient_7.toml")).name == "patient_7"


@pytest.mark.parametrize("name", ["reference_male.toml", "example_female.toml"])
def test_example_files_load(name):
    s = load_subject(EXAMPLES / name)
    segments = s.segments()
    assert tuple(segments) == ("thigh", "shank", "foot")
    assert all(seg.mass > 0 and 0 < seg.com < seg.length for seg in segments.values())


def test_reference_example_is_the_default_subject():
    s = load_subject(EXAMPLES / "reference_male.toml")
    assert s.segments() == Subject().segments()
    assert s.hip_half_width_m == pytest.approx(Subject().hip_half_width_m)


BAD_SUBJECT_FILES = [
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


@pytest.mark.parametrize(("text", "expected"), BAD_SUBJECT_FILES)
def test_bad_subject_file(tmp_path, text, expected):
    path = write(tmp_path, text, "bad_subject.toml")
    with pytest.raises(SubjectError) as info:
        load_subject(path)
    message = str(info.value)
    assert expected in message
    assert "bad_subject.toml" in message


def test_missing_file(tmp_path):
    with pytest.raises(SubjectError, match=r"nowhere\.toml does not exist"):
        load_subject(tmp_path / "nowhere.toml")


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(SubjectError, match="cannot read subject file"):
        load_subject(tmp_path)


def test_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(VALID.replace("s01", "J\xfcrgen").encode("latin-1"))
    with pytest.raises(SubjectError, match=r"latin1\.toml"):
        load_subject(path)


def test_from_mapping_without_file():
    s = subject_from_mapping(
        {"subject": {"body_mass_kg": 60, "height_m": 1.6, "sex": "female"}}, source="test dict"
    )
    assert (s.mass, s.height, s.sex, s.name) == (60.0, 1.6, "female", "reference")
    assert s.source == "test dict"
    with pytest.raises(SubjectError, match=r"\(test dict\)"):
        subject_from_mapping({"subject": {"body_mass_kg": 60}}, source="test dict")


FULL = (
    VALID
    + """
[electrodes]
groups = ["knee_flexors", "knee_extensors"]

[muscles.all]
fes_fraction = 0.40

[muscles.knee_extensors]
T_max_Nm = 180
fes_fraction = 0.45
threshold = 0.15
saturation = 0.46
recruitment_sharpness = 12.0
tau_act_s = 0.08
tau_deact_s = 0.12
optimal_angle_deg = 65.0
angle_width_per_rad = 1.3
omega_max_rad_s = 10.0
fv_curvature = 0.3
fv_ecc_max = 1.5
fl_floor = 0.04
T_fat_s = 25.0
T_rec_s = 45.0
fit_min = 0.1

[seat]
stiffness_N_per_m = 4.0e4
damping_Ns_per_m = 250.0
smoothing_m = 0.002
point_fractions = [0.3, 0.9]
thigh_radius_m = 0.06
plane_height_m = -0.43
"""
)


def test_full_file_round_trip(tmp_path):
    path = write(tmp_path, FULL)
    s = load_subject(path)
    assert s.electrodes == ("knee_flexors", "knee_extensors")
    knee = s.muscle_parameters()["knee_extensors"]
    assert knee.T_max_able == 180.0 and isinstance(knee.T_max_able, float)
    assert (knee.fes_fraction, knee.u_thr, knee.u_sat) == (0.45, 0.15, 0.46)
    assert (knee.recruitment_sharpness, knee.tau_act, knee.tau_deact) == (12.0, 0.08, 0.12)
    assert knee.c3 == pytest.approx(math.radians(65.0), abs=1e-15)
    assert knee.c3 == pytest.approx(1.1344640137963142, abs=1e-15)
    assert (knee.c2, knee.omega_max, knee.fv_curvature, knee.fv_ecc_max) == (1.3, 10.0, 0.3, 1.5)
    assert (knee.fl_floor, knee.T_fat, knee.T_rec, knee.fit_min) == (0.04, 25.0, 45.0, 0.1)
    assert s.muscle_parameters()["knee_flexors"].fes_fraction == 0.40
    assert s.seat_parameters() == SeatParameters(
        stiffness=4.0e4,
        damping=250.0,
        smoothing=0.002,
        point_fractions=(0.3, 0.9),
        thigh_radius=0.06,
        plane_height=-0.43,
    )
    # The same subject built in Python compares, hashes and pickles alike.
    same = Subject(
        name="s01",
        source=f"subject file {path}",
        muscles={k: dict(v) for k, v in s.muscles.items()},
        electrodes=("knee_extensors", "knee_flexors"),
        seat=dict(s.seat),
    )
    assert same == s and hash(same) == hash(s)
    restored = pickle.loads(pickle.dumps(s))
    assert restored == s and hash(restored) == hash(s)
    assert restored.muscle_parameters() == s.muscle_parameters()
    assert copy.deepcopy(s) == s
    assert dataclasses.replace(s, mass=80.0).muscles == s.muscles


@pytest.mark.parametrize("name", ["reference_male.toml", "example_female.toml"])
def test_example_files_have_electrodes(name):
    s = load_subject(EXAMPLES / name)
    assert s.electrodes == ("knee_flexors", "knee_extensors")
    assert s.seat_parameters() == SeatParameters()


BAD_MUSCLE_FILES = [
    pytest.param(
        "[muscles.knee_extensors]\nthreshold = 0.3\nsaturation = 0.2\n",
        "muscles.knee_extensors.saturation must be in (threshold=0.3, 1], got 0.2",
        id="saturation-below-threshold",
    ),
    pytest.param(
        "[muscles.all]\nsaturation = 0.1\n",
        "muscles.all.saturation (applied to hip_flexors) must be in (threshold=",
        id="all-saturation-below-default-threshold",
    ),
    pytest.param(
        "[muscles.knee_flexors]\nthreshold = 0.5\n",
        "muscles.knee_flexors.saturation (default) must be in (threshold=0.5, 1]",
        id="threshold-above-default-saturation",
    ),
    pytest.param(
        "[muscles.knee_extensors]\ntau_act_s = 0.0\n",
        "muscles.knee_extensors.tau_act_s must be > 0, got 0.0",
        id="tau-act-zero",
    ),
    pytest.param(
        "[muscles.hip_flexors]\ntau_act_s = -0.1\n",
        "muscles.hip_flexors.tau_act_s must be > 0, got -0.1",
        id="tau-act-negative",
    ),
    pytest.param(
        "[muscles.knee_extensors]\nfes_fraction = 0\n",
        "muscles.knee_extensors.fes_fraction must be in (0, 1], got 0.0",
        id="fes-fraction-zero",
    ),
    pytest.param(
        "[muscles.knee_extensors]\nfes_fraction = 1.5\n",
        "muscles.knee_extensors.fes_fraction must be in (0, 1], got 1.5",
        id="fes-fraction-above-one",
    ),
    pytest.param(
        "[muscles.knee_extensors]\nT_max_Nm = -10.0\n",
        "muscles.knee_extensors.T_max_Nm must be > 0, got -10.0",
        id="negative-tmax",
    ),
    pytest.param(
        "[muscles.quadriceps]\nfes_fraction = 0.4\n",
        "muscles.quadriceps is not a known muscle group; allowed: all, hip_flexors",
        id="unknown-group",
    ),
    pytest.param(
        "[muscles.knee_extensors]\nu_sat = 0.5\n",
        "muscles.knee_extensors.u_sat is not a known key; allowed: T_max_Nm, fes_fraction",
        id="unknown-muscle-key",
    ),
    pytest.param(
        '[muscles.knee_extensors]\nsaturation = "0.5"\n',
        "muscles.knee_extensors.saturation must be a number, got '0.5' (str)",
        id="string-saturation",
    ),
    pytest.param(
        "[muscles.knee_extensors]\nT_max_Nm = true\n",
        "muscles.knee_extensors.T_max_Nm must be a number in N m, got True (bool)",
        id="bool-tmax",
    ),
    pytest.param(
        "[muscles.knee_extensors]\ntau_deact_s = nan\n",
        "muscles.knee_extensors.tau_deact_s must be a finite number, got nan",
        id="nan-tau",
    ),
    pytest.param(
        '[muscles.knee_extensors]\noptimal_angle_deg = "65"\n',
        "muscles.knee_extensors.optimal_angle_deg must be a number in deg, got '65' (str)",
        id="string-angle",
    ),
    pytest.param(
        "[muscles.knee_extensors]\noptimal_angle_deg = 200\n",
        "muscles.knee_extensors.optimal_angle_deg must lie within [-180, 180] deg, got 200.0 deg",
        id="angle-beyond-180",
    ),
    pytest.param(
        "[muscles]\nknee_extensors = 3\n",
        "muscles.knee_extensors must be a table",
        id="group-not-table",
    ),
    pytest.param(
        '[electrodes]\ngroups = ["knee_extensors", "knee_flexors", "knee_extensors"]\n',
        "electrodes.groups must list each muscle group at most once, got 'knee_extensors' twice",
        id="duplicate-electrode",
    ),
    pytest.param(
        '[electrodes]\ngroups = ["knee_extensors", "quadriceps"]\n',
        "electrodes.groups[1] must be one of hip_flexors,",
        id="unknown-electrode",
    ),
    pytest.param(
        "[electrodes]\ngroups = []\n",
        "electrodes.groups must name at least one muscle group",
        id="no-electrode",
    ),
    pytest.param(
        '[electrodes]\ngroups = "knee_extensors"\n',
        "electrodes.groups must be a list of muscle group names, got 'knee_extensors'",
        id="electrodes-not-list",
    ),
    pytest.param(
        "[electrodes]\n", "electrodes.groups is missing", id="electrodes-without-groups"
    ),
    pytest.param(
        '[electrodes]\nchannels = ["knee_extensors"]\n',
        "electrodes.channels is not a known key; allowed: groups",
        id="unknown-electrode-key",
    ),
    pytest.param(
        "[seat]\nstiffness_N_per_m = -5.0e4\n",
        "seat.stiffness_N_per_m must be a finite number > 0 N/m, got -50000.0",
        id="negative-stiffness",
    ),
    pytest.param(
        "[seat]\npoint_fractions = [0.0, 0.8]\n",
        "seat.point_fractions[0] must be a number in (0, 1], got 0.0",
        id="point-fraction-zero",
    ),
    pytest.param(
        "[seat]\npoint_fractions = [0.2, 1.2]\n",
        "seat.point_fractions[1] must be a number in (0, 1], got 1.2",
        id="point-fraction-above-one",
    ),
    pytest.param(
        "[seat]\npoint_fractions = 0.5\n",
        "seat.point_fractions must be a list of numbers, got 0.5",
        id="point-fractions-not-list",
    ),
    pytest.param(
        '[seat]\npoint_fractions = [0.2, "x"]\n',
        "seat.point_fractions[1] must be a number, got 'x' (str)",
        id="point-fraction-string",
    ),
    pytest.param(
        '[seat]\ndamping_Ns_per_m = "300"\n',
        "seat.damping_Ns_per_m must be a number in N s/m, got '300' (str)",
        id="string-damping",
    ),
    pytest.param(
        "[seat]\nstiffness = 5.0e4\n",
        "seat.stiffness is not a known key; allowed: stiffness_N_per_m, damping_Ns_per_m",
        id="unknown-seat-key",
    ),
    pytest.param("seat = 3\n", "subject.seat is not a known key", id="seat-misplaced"),
]


@pytest.mark.parametrize(("text", "expected"), BAD_MUSCLE_FILES)
def test_bad_muscle_or_seat_file(tmp_path, text, expected):
    path = write(tmp_path, VALID + text, "bad_subject.toml")
    with pytest.raises(SubjectError) as info:
        load_subject(path)
    message = str(info.value)
    assert expected in message
    assert message.endswith(f"(subject file {path})")
