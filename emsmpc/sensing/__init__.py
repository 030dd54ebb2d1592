"""Sensing: raw signals -> what a controller reads.

IMU orientations (OpenSense conventions) -> calibration -> inverse kinematics on our
chain -> joint angles and rates as a :class:`~emsmpc.controllers.base.Measurement`.
Uses the model's forward kinematics, never a controller; files are read in
:mod:`emsmpc.io`.

- :func:`calibrate` / :class:`ImuCalibration`: each sensor's rotation to its segment
  from a static trial, the sensor-to-OpenSim rotation and the heading correction.
- :class:`ImuInverseKinematics`: the per-frame weighted orientation fit (compiled CasADi).
- :class:`ImuJointAngles`: one frame at a time, for streams and file replay.

EMG -> excitation -> activation, CEINMS-style (:mod:`emsmpc.sensing.emg`):

- :func:`process_emg`: a whole recording (zero-phase envelope) -> :class:`EmgResult`.
- :class:`EmgActivation`: a stream, causal, ``update(t, samples, pulses) ->``
  :class:`EmgEstimate` (volitional activation per muscle group).
- the stages: :class:`PulseArtefactFilter` (blanking, pulse-interval templates),
  :class:`OnlineEnvelope` / :func:`envelope_offline`, :class:`ActivationDynamics` /
  :func:`activation_offline` (CEINMS's recursion and shape, :class:`ActivationParameters`).
"""

from emsmpc.sensing.emg import (
    EmgActivation,
    EmgBlock,
    EmgEstimate,
    EmgResult,
    EmgSettings,
    process_emg,
)
from emsmpc.sensing.emg_activation import (
    ActivationDynamics,
    ActivationParameters,
    ActivationSamples,
    activation_offline,
    activation_shape,
)
from emsmpc.sensing.emg_artefacts import (
    ArtefactSettings,
    PulseArtefactFilter,
    pulse_train,
    pulses_from_commands,
)
from emsmpc.sensing.emg_filters import (
    MIN_SAMPLE_RATE_HZ,
    EnvelopeSettings,
    OnlineEnvelope,
    envelope_offline,
)
from emsmpc.sensing.imu_ik import IkResult, ImuInverseKinematics
from emsmpc.sensing.imu_setup import (
    CALIBRATION_POSES,
    DEFAULT_BASE_IMU,
    DEFAULT_HEADING_AXIS,
    DEFAULT_SENSOR_TO_OPENSIM,
    QUATERNION_NORM_TOLERANCE,
    SEATED_POSE_DEG,
    CalibrationPose,
    ImuCalibration,
    calibrate,
    detect_posture,
    quaternions_from_rotations,
    rotations_from_quaternions,
    segment_rotations,
    sensor_to_opensim_matrix,
)
from emsmpc.sensing.imu_stream import ImuFrame, ImuJointAngles
from emsmpc.sensing.measurement import Measurement

__all__ = [
    "CALIBRATION_POSES",
    "DEFAULT_BASE_IMU",
    "DEFAULT_HEADING_AXIS",
    "DEFAULT_SENSOR_TO_OPENSIM",
    "MIN_SAMPLE_RATE_HZ",
    "QUATERNION_NORM_TOLERANCE",
    "SEATED_POSE_DEG",
    "ActivationDynamics",
    "ActivationParameters",
    "ActivationSamples",
    "ArtefactSettings",
    "CalibrationPose",
    "EmgActivation",
    "EmgBlock",
    "EmgEstimate",
    "EmgResult",
    "EmgSettings",
    "EnvelopeSettings",
    "IkResult",
    "ImuCalibration",
    "ImuFrame",
    "ImuInverseKinematics",
    "ImuJointAngles",
    "Measurement",
    "OnlineEnvelope",
    "PulseArtefactFilter",
    "activation_offline",
    "activation_shape",
    "calibrate",
    "detect_posture",
    "envelope_offline",
    "process_emg",
    "pulse_train",
    "pulses_from_commands",
    "quaternions_from_rotations",
    "rotations_from_quaternions",
    "segment_rotations",
    "sensor_to_opensim_matrix",
]
