"""OpenSense's conventions: the sensor-to-OpenSim rotation, heading, calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from imu_helpers import EXACT, SEATED, calibrated
from scipy.spatial.transform import Rotation

from emsmpc.errors import ConfigError
from emsmpc.sensing import calibrate, sensor_to_opensim_matrix
from emsmpc.sensing.imu_setup import heading_rotation
from emsmpc.sim.imu_sensors import ImuSensorModel


def test_sensor_to_opensim_turns_z_up_data_y_up():
    """OpenSense's (-pi/2, 0, 0): the data's Z (up) is OpenSim's Y (up), X stays X."""
    R = sensor_to_opensim_matrix((-math.pi / 2, 0.0, 0.0))
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0], atol=1e-15)
    assert np.allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-15)


def test_sensor_to_opensim_is_space_fixed_xyz():
    """Space-fixed X, then Y, then Z (SimTK's SpaceRotationSequence): Rz(c) Ry(b) Rx(a)."""
    a, b, c = 0.3, -0.7, 1.1
    def rx(t): return Rotation.from_rotvec([t, 0, 0]).as_matrix()
    def ry(t): return Rotation.from_rotvec([0, t, 0]).as_matrix()
    def rz(t): return Rotation.from_rotvec([0, 0, t]).as_matrix()
    assert np.allclose(sensor_to_opensim_matrix((a, b, c)), rz(c) @ ry(b) @ rx(a), atol=1e-14)


@pytest.mark.parametrize("axis", ["x", "-x", "z", "-z"])
def test_heading_correction_points_the_base_axis_forward(axis):
    rng = np.random.default_rng(1)
    for _ in range(10):
        R = Rotation.random(random_state=rng).as_matrix()
        v = R[:, "xyz".index(axis[-1])] * (-1 if axis[0] == "-" else 1)
        if math.hypot(v[0], v[2]) < 0.2:
            continue
        H, _ = heading_rotation(R, axis)
        w = H @ v
        assert abs(w[2]) < 1e-12 and w[0] > 0  # along +X once projected
        assert np.allclose(H @ [0, 1, 0], [0, 1, 0])  # about the vertical


def test_calibration_finds_the_unknown_mountings(limb):
    """Noise-free static trial: the mounting of every sensor to 1e-12, whatever the
    world's heading (random in the synthetic data)."""
    sensors = ImuSensorModel(limb, EXACT, seed=4)
    cal = calibrated(limb, sensors)
    assert np.abs(cal.segment_sensor - sensors.segment_sensor).max() < 1e-12
    assert np.all(cal.residual_deg < 1e-9)
    assert cal.labels == sensors.labels


def test_calibration_inputs_are_checked(limb):
    sensors = ImuSensorModel(limb, EXACT, seed=4)
    _, quats = sensors.static_trial(SEATED)
    from emsmpc.sensing import rotations_from_quaternions

    R = rotations_from_quaternions(quats)
    with pytest.raises(ConfigError, match=r"knee_flexion = 160.0 deg is outside its range"):
        calibrate(limb, sensors.labels, R, pose=np.radians([90, 0, 0, 160, 0]))
    with pytest.raises(ConfigError, match=r"base IMU 'torso_imu' is not among"):
        calibrate(limb, sensors.labels, R, base_imu="torso_imu")
    with pytest.raises(ConfigError, match=r"'hand_imu' is on no segment of the r leg"):
        calibrate(limb, ("pelvis_imu", "hand_imu"), R[:, :2])
    up = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # x vertical
    with pytest.raises(ConfigError, match=r"x axis is within 6 deg of vertical"):
        heading_rotation(up, "x")
    with pytest.raises(ConfigError, match=r"base_heading_axis must be one of"):
        heading_rotation(up, "w")
    with pytest.raises(ConfigError, match=r"side must be one of \['r', 'l'\]"):
        calibrate(limb, sensors.labels, R, side="x")
    cal = calibrate(limb, sensors.labels, R, source="cal.sto")
    with pytest.raises(ConfigError, match=r"calibration \(cal.sto\) has"):
        cal.check_labels(("pelvis_imu", "femur_r_imu"), "file trial.sto")
