"""Subject muscles, electrodes and seat: defaults, scaling, overrides and subject files."""

from __future__ import annotations

import dataclasses
import math
import pickle

import pytest

from emsmpc.errors import ConfigError, SubjectError
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES, default_muscle_parameters
from emsmpc.models.seat import SeatParameters
from emsmpc.models.subject import (
    MUSCLE_OVERRIDE_KEYS,
    MUSCLE_TOML_KEYS,
    SEAT_OVERRIDE_KEYS,
    SEAT_TOML_KEYS,
    Subject,
)

REFERENCE_T_MAX = {
    "hip_internal_rotators": 40.0,
    "hip_external_rotators": 40.0,
    "hip_abductors": 100.0,
    "hip_adductors": 100.0,
    "hip_flexors": 146.0,
    "hip_extensors": 207.0,
    "knee_flexors": 112.0,
    "knee_extensors": 210.0,
    "ankle_dorsiflexors": 42.5,
    "ankle_plantarflexors": 122.0,
}


# ---------------------------------------------------------------- tables


def test_sections_and_key_tables():
    assert MUSCLE_TOML_KEYS["T_max_Nm"] == "T_max_able"
    assert MUSCLE_TOML_KEYS["threshold"] == "u_thr"
    assert MUSCLE_TOML_KEYS["saturation"] == "u_sat"
    assert MUSCLE_TOML_KEYS["optimal_angle_deg"] == "c3"
    assert MUSCLE_TOML_KEYS["angle_width_per_rad"] == "c2"
    assert len(MUSCLE_TOML_KEYS) == len(MUSCLE_OVERRIDE_KEYS) == 16
    assert tuple(MUSCLE_TOML_KEYS.values()) == MUSCLE_OVERRIDE_KEYS
    assert tuple(SEAT_TOML_KEYS.values()) == SEAT_OVERRIDE_KEYS
    # Every overridable field exists on the parameter classes.
    muscle_fields = {f.name for f in dataclasses.fields(default_muscle_parameters()["hip_flexors"])}
    assert set(MUSCLE_OVERRIDE_KEYS) <= muscle_fields
    assert set(SEAT_OVERRIDE_KEYS) == {f.name for f in dataclasses.fields(SeatParameters)}


# ---------------------------------------------------------------- defaults and scaling


def test_default_muscle_parameters_keep_the_reference_numbers():
    params = default_muscle_parameters()
    assert tuple(params) == MUSCLE_GROUP_NAMES
    assert {n: p.T_max_able for n, p in params.items()} == REFERENCE_T_MAX
    assert default_muscle_parameters(75.0, 1.75) == params


def test_default_muscle_parameters_scale_by_mass_times_height():
    base = default_muscle_parameters()
    scaled = default_muscle_parameters(body_mass=90.0, height=1.80)
    ratio = 90.0 * 1.80 / (75.0 * 1.75)
    assert ratio == pytest.approx(1.2342857142857142, rel=1e-15)
    for name in MUSCLE_GROUP_NAMES:
        assert scaled[name].T_max_able / base[name].T_max_able == pytest.approx(ratio, rel=1e-14)
        # Nothing else depends on body size.
        assert dataclasses.replace(scaled[name], T_max_able=base[name].T_max_able) == base[name]
    assert scaled["knee_extensors"].T_max_able == pytest.approx(259.2, rel=1e-14)


@pytest.mark.parametrize(("mass", "height"), [(0.0, 1.75), (75.0, -1.0), (math.nan, 1.75)])
def test_default_muscle_parameters_reject_bad_sizes(mass, height):
    with pytest.raises(ConfigError, match="must be a finite number > 0"):
        default_muscle_parameters(mass, height)


def test_reference_subject_muscles_are_the_defaults():
    s = Subject()
    assert s.muscles == {} and s.electrodes is None and s.seat == {}
    assert s.muscle_parameters() == default_muscle_parameters()
    assert s.seat_parameters() == SeatParameters()


def test_subject_muscles_scale_with_mass_and_height():
    s = Subject(mass=90.0, height=1.80)
    base = default_muscle_parameters()
    ratio = 90.0 * 1.80 / (75.0 * 1.75)
    for name, p in s.muscle_parameters().items():
        assert p.T_max_able == pytest.approx(base[name].T_max_able * ratio, rel=1e-14)
    female = Subject(mass=62.0, height=1.65, sex="female").muscle_parameters()
    assert female["hip_extensors"].T_max_able == pytest.approx(207.0 * 62 * 1.65 / 131.25)


# ---------------------------------------------------------------- overrides


def test_all_then_group_overrides():
    s = Subject(
        mass=90.0,
        height=1.80,
        muscles={
            "knee_extensors": {"fes_fraction": 0.30, "T_max_able": 180.0},
            "all": {"fes_fraction": 0.40, "tau_act": 0.05},
        },
    )
    params = s.muscle_parameters()
    assert tuple(params) == MUSCLE_GROUP_NAMES
    assert tuple(s.muscles) == ("all", "knee_extensors")  # canonical order
    knee = params["knee_extensors"]
    assert knee.fes_fraction == 0.30  # the group's own beats "all"
    assert knee.tau_act == 0.05  # from "all"
    assert knee.T_max_able == 180.0  # an overridden T_max is not scaled
    assert knee.T_max_fes == pytest.approx(54.0)
    hip = params["hip_flexors"]
    assert (hip.fes_fraction, hip.tau_act) == (0.40, 0.05)
    assert hip.T_max_able == pytest.approx(146.0 * 90.0 * 1.80 / (75.0 * 1.75), rel=1e-14)
    # Anderson-derived velocity shape is untouched by unrelated overrides.
    assert knee.omega_max == default_muscle_parameters()["knee_extensors"].omega_max


def test_overrides_are_read_only_and_copied():
    given = {"knee_flexors": {"u_sat": 0.5}}
    seat = {"point_fractions": [0.3, 0.7]}
    s = Subject(muscles=given, seat=seat)
    given["knee_flexors"]["u_sat"] = 0.9
    seat["point_fractions"].append(0.9)
    assert s.muscles["knee_flexors"]["u_sat"] == 0.5
    assert s.seat["point_fractions"] == (0.3, 0.7)
    with pytest.raises(TypeError):
        s.muscles["knee_flexors"]["u_sat"] = 0.6  # type: ignore[index]
    with pytest.raises(TypeError):
        s.seat["stiffness"] = 1.0  # type: ignore[index]


def test_electrodes_are_stored_in_canonical_order():
    s = Subject(electrodes=["ankle_plantarflexors", "knee_extensors", "hip_flexors"])
    assert s.electrodes == ("hip_flexors", "knee_extensors", "ankle_plantarflexors")
    assert Subject(electrodes=("knee_flexors",)).electrodes == ("knee_flexors",)


def test_seat_overrides():
    s = Subject(seat={"stiffness": 2.0e4, "point_fractions": [0.25, 0.5, 1], "plane_height": -0.4})
    p = s.seat_parameters()
    assert p.stiffness == 2.0e4
    assert p.point_fractions == (0.25, 0.5, 1.0)
    assert p.plane_height == -0.4
    assert (p.damping, p.smoothing, p.thigh_radius) == (300.0, 1.0e-3, 0.07)


# ---------------------------------------------------------------- subject files





def test_pickle_and_hash_distinguish_the_new_fields():
    base = Subject(muscles={"all": {"fes_fraction": 0.4}}, electrodes=["knee_extensors"])
    assert pickle.loads(pickle.dumps(base)) == base
    others = [
        Subject(muscles={"all": {"fes_fraction": 0.5}}, electrodes=["knee_extensors"]),
        Subject(muscles={"all": {"fes_fraction": 0.4}}, electrodes=["knee_flexors"]),
        Subject(muscles={"all": {"fes_fraction": 0.4}}, electrodes=["knee_extensors"],
                seat={"damping": 0.0}),
    ]
    for other in others:
        assert other != base
    assert len({hash(base), *map(hash, others)}) == 4








@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({"muscles": {"knee_extensors": {"weight": 1.0}}}, "unknown override 'weight'"),
        ({"muscles": {"knee_extensors": 0.4}}, "muscles.knee_extensors must be a table"),
        ({"muscles": [("all", {})]}, "muscles must be a mapping"),
        ({"muscles": {"all": {"c3": 4.0}}}, "muscles.all.optimal_angle_deg must lie within"),
        ({"electrodes": "knee_extensors"}, "electrodes.groups must be a list"),
        ({"electrodes": ["knee_flexors", "knee_flexors"]}, "at most once"),
        ({"seat": {"stiff": 1.0}}, "seat has unknown override 'stiff'"),
        ({"seat": {"point_fractions": []}}, "seat.point_fractions must be a non-empty list"),
        ({"seat": {"smoothing": 0.0}}, "seat.smoothing_m must be a finite number > 0 m"),
    ],
)
def test_invalid_python_overrides(kwargs, expected):
    with pytest.raises(SubjectError) as info:
        Subject(source="test dict", **kwargs)
    assert expected in str(info.value)
    assert str(info.value).endswith("(test dict)")
