"""Sensing: raw signals -> what a controller reads.

IMU orientations (OpenSense conventions) -> calibration -> inverse kinematics on our
chain -> joint angles and rates as a :class:`~emsmpc.controllers.base.Measurement`.
Uses the model's forward kinematics, never a controller; files are read in
:mod:`emsmpc.io`.

- :func:`calibrate` / :class:`ImuCalibration`: each sensor's rotation to its segment
  from a static trial, the sensor-to-OpenSim rotation and the heading correction.
- :class:`ImuInverseKinematics`: the per-frame weighted orientation fit (compiled CasADi).
- :class:`ImuJointAngles`: one frame at a time, for streams and file replay.
"""

from emsmpc.sensing.imu_ik import IkResult, ImuInverseKinematics
from emsmpc.sensing.imu_setup import (
    DEFAULT_BASE_IMU,
    DEFAULT_HEADING_AXIS,
    DEFAULT_SENSOR_TO_OPENSIM,
    QUATERNION_NORM_TOLERANCE,
    SEATED_POSE_DEG,
    ImuCalibration,
    calibrate,
    quaternions_from_rotations,
    rotations_from_quaternions,
    segment_rotations,
    sensor_to_opensim_matrix,
)
from emsmpc.sensing.imu_stream import ImuFrame, ImuJointAngles
from emsmpc.sensing.measurement import Measurement

__all__ = [
    "DEFAULT_BASE_IMU",
    "DEFAULT_HEADING_AXIS",
    "DEFAULT_SENSOR_TO_OPENSIM",
    "QUATERNION_NORM_TOLERANCE",
    "SEATED_POSE_DEG",
    "IkResult",
    "ImuCalibration",
    "ImuFrame",
    "ImuInverseKinematics",
    "ImuJointAngles",
    "Measurement",
    "calibrate",
    "quaternions_from_rotations",
    "rotations_from_quaternions",
    "segment_rotations",
    "sensor_to_opensim_matrix",
]
