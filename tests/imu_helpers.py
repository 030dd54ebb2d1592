"""Helpers of the IMU tests: exact synthetic IMUs and a calibration on a static trial."""

from __future__ import annotations

import numpy as np

from emsmpc.models import LowerLimb
from emsmpc.sensing import ImuCalibration, calibrate, rotations_from_quaternions
from emsmpc.sim.imu_sensors import ImuSensorModel
from emsmpc.sim.scenario import ImuNoise

#: Synthetic IMUs with no noise and no drift (mountings still random and unknown).
EXACT = ImuNoise(orientation_noise_deg=0.0, gyro_noise_deg_s=0.0, heading_drift_deg=0.0)
#: The seated pose (hip 90, knee 90), rad.
SEATED = np.radians([90.0, 0.0, 0.0, 90.0, 0.0])


def calibrated(limb: LowerLimb, sensors: ImuSensorModel, pose: np.ndarray = SEATED,
               **kw) -> ImuCalibration:
    """The calibration of ``sensors`` on a 1 s static trial at ``pose``."""
    _, quats = sensors.static_trial(pose, t0=-1.0)
    return calibrate(limb, sensors.labels, rotations_from_quaternions(quats), pose=pose,
                     side=sensors.side, **kw)
