"""The closed-loop scenario: the documented test settings, validated once."""

from __future__ import annotations

import math

import pytest

from emsmpc.controllers.estimation import NOMINAL_SENSOR_NOISE_DEG
from emsmpc.errors import ConfigError
from emsmpc.ocp import problems
from emsmpc.ocp.reachability import DEFAULT_STRENGTH_SCALE
from emsmpc.sim.scenario import (
    IMU_NOISE,
    MAX_DURATION_S,
    NOMINAL_NOISE,
    ClosedLoopSettings,
    NoiseCase,
)


def test_default_closed_loop_is_the_documented_one():
    c = ClosedLoopSettings()
    assert c.duration == 20.0
    assert c.plant_output_dt == pytest.approx(1e-3)  # 1 kHz
    assert c.plant_strength_scale == pytest.approx(0.8)  # every T_max 20 % lower
    assert c.plant_fatigue is True
    assert c.noise is NOMINAL_NOISE
    assert (c.noise.q_noise_deg, c.noise.qd_noise_deg_s) == (0.5, 5.0)
    assert (c.noise.bias_max_deg, c.noise.delay_s) == (0.0, 0.0)
    assert c.plant_recruitment == "piecewise"
    # One number each: the estimator's default noise is the nominal case's, the check's
    # default strength the plant's.
    assert (c.noise.q_noise_deg, c.noise.qd_noise_deg_s) == NOMINAL_SENSOR_NOISE_DEG
    assert c.plant_strength_scale == DEFAULT_STRENGTH_SCALE


def test_imu_noise_case():
    assert IMU_NOISE.q_noise_deg == 3.0
    assert IMU_NOISE.bias_max_deg == 3.0
    assert IMU_NOISE.delay_s == pytest.approx(0.025)
    loop = ClosedLoopSettings(noise="imu")
    assert loop.noise is IMU_NOISE
    assert (IMU_NOISE.q_std, IMU_NOISE.qd_std) == (math.radians(3.0), math.radians(5.0))


def test_a_problem_holds_no_closed_loop_settings():
    assert not hasattr(problems.k1(), "closed_loop")
    with pytest.raises(ConfigError, match="ClosedLoopSettings"):
        problems.k1(noise="imu")
    with pytest.raises(ConfigError, match="ClosedLoopSettings"):
        problems.l5(duration=3.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"noise": "bogus"}, "noise"), ({"duration": 0.0}, "duration"),
     ({"duration": 2 * MAX_DURATION_S}, "duration"), ({"duration": math.nan}, "duration"),
     ({"plant_strength_scale": -0.8}, "plant_strength_scale"),
     ({"plant_output_dt": 0.0}, "plant_output_dt"), ({"plant_fatigue": 1}, "plant_fatigue"),
     ({"plant_recruitment": "linear"}, "plant_recruitment")],
)
def test_invalid_settings_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=rf"\b{field}\b"):
        ClosedLoopSettings(**kwargs)


def test_noise_levels_are_checked():
    with pytest.raises(ConfigError, match="q_noise_deg"):
        NoiseCase("bad", q_noise_deg=-1.0, qd_noise_deg_s=5.0)
    with pytest.raises(ConfigError, match=r"noise must be a NoiseCase or one of \['nominal'"):
        ClosedLoopSettings(noise="bogus")


def test_non_noise_case_object_is_rejected():
    with pytest.raises(ConfigError, match="noise"):
        ClosedLoopSettings(noise=42)
