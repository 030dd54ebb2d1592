"""The per-frame IMU path: bad frames give invalid Measurements, rates without gyros."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from imu_helpers import EXACT, SEATED, calibrated

from emsmpc.sensing import ImuJointAngles
from emsmpc.sim.imu_sensors import ImuSensorModel


@pytest.fixture(scope="module")
def setup(limb):
    sensors = ImuSensorModel(limb, EXACT, seed=11)
    return sensors, calibrated(limb, sensors)


def test_a_bad_frame_is_an_invalid_measurement_and_the_next_good_one_is_exact(limb, setup):
    sensors, cal = setup
    angles = ImuJointAngles(limb, cal)
    q = np.radians([80.0, 5.0, 5.0, 60.0, 5.0])
    good, _ = sensors.sample(0.0, q)
    assert np.abs(angles.update(0.0, good).q - q).max() < 1e-9
    nan = good.copy()
    nan[2, 1] = np.nan
    long = good.copy()
    long[1] *= 1.5
    for t, frame, why in ((0.01, nan, "tibia_r_imu is not finite"),
                          (0.02, long, "femur_r_imu quaternion norm 1.5 is not 1"),
                          (0.0, good, "does not advance"),
                          (math.nan, good, "time stamp"),
                          (0.03, good[:3], r"quaternions must be \(4, 4\)")):
        m = angles.update(t, frame)
        assert np.all(np.isnan(m.q)) and np.all(np.isnan(m.qd))
        assert re.search(why, angles.fault), angles.fault
    q2 = q + np.radians([2.0, -1.0, 1.0, -3.0, 1.0])
    frame, _ = sensors.sample(0.05, q2)
    m = angles.update(0.05, frame)
    assert angles.fault == ""
    assert np.abs(m.q - q2).max() < 1e-9


def test_without_gyros_the_rate_filter_follows_a_steady_motion(limb, setup):
    """A knee flexing at a constant 1 rad/s (other joints still), no gyro: the filtered
    backward difference settles on 1 rad/s to 1e-6 within 0.5 s at 100 Hz."""
    sensors, cal = setup
    angles = ImuJointAngles(limb, cal, velocity="filter")
    t = np.arange(0.0, 1.0, 0.01)
    q = np.tile(np.radians([90.0, 0.0, 0.0, 30.0, 0.0]), (t.size, 1))
    q[:, 3] += 1.0 * t
    qd = np.zeros_like(q)
    qd[:, 3] = 1.0
    quats, gyro = sensors.record(t, q, qd)
    rates = np.array([angles.update(t[k], quats[k], gyro[k]).qd for k in range(t.size)])
    assert angles.velocity_source == "filter"
    assert np.abs(rates[t > 0.5] - qd[t > 0.5]).max() < 1e-6
    gyro_angles = ImuJointAngles(limb, cal)
    rates_g = np.array([gyro_angles.update(t[k], quats[k], gyro[k]).qd for k in range(t.size)])
    assert gyro_angles.velocity_source == "gyro"
    assert np.abs(rates_g - qd).max() < 1e-9  # the gyros give the rate at once


def test_velocity_option_is_checked(limb, setup):
    _, cal = setup
    with pytest.raises(Exception, match=r"velocity must be one of \['auto', 'gyro', 'filter'\]"):
        ImuJointAngles(limb, cal, velocity="magic")
    angles = ImuJointAngles(limb, cal, velocity="gyro")
    frame, _ = setup[0].sample(0.0, SEATED)
    assert np.all(np.isnan(angles.update(0.0, frame).q))
    assert "no gyro rates" in angles.fault
