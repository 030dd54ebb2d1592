"""Calibration poses by name: seated, standing, supine, and the pose told from the trial.

The synthetic data here are written by hand (not by ``ImuSensorModel``, whose pelvis is
always upright) so that the pelvis can lie on its back: each sensor's orientation in
OpenSim's ground is the model's segment frame (our forward kinematics, the pelvis frame
{0} at the pose's attitude) times a random mounting, turned into a Z-up world with a
random heading. What is asserted: the IK recovers the motion exactly after a calibration
in the right pose, the wrong pose gives wrong angles (so the pose matters), and the
pose is told from gravity in the pelvis IMU where it can be.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emsmpc.errors import ConfigError
from emsmpc.models import LowerLimb
from emsmpc.sensing import (
    CALIBRATION_POSES,
    ImuInverseKinematics,
    ImuJointAngles,
    calibrate,
    quaternions_from_rotations,
    segment_rotations,
    sensor_to_opensim_matrix,
)
from emsmpc.sensing.imu_setup import DEFAULT_SENSOR_TO_OPENSIM

LABELS = ("pelvis_imu", "femur_r_imu", "tibia_r_imu", "calcn_r_imu")
SEGS = ("pelvis", "thigh", "shank", "foot")
DEG = math.pi / 180.0


def _mountings(rng: np.random.Generator, pelvis_axis_along: np.ndarray,
               axis: str) -> np.ndarray:
    """(4, 3, 3) R_segment_sensor: random, except that the pelvis IMU's ``axis`` lies along
    ``pelvis_axis_along`` (a unit vector in {0}), as the heading correction needs."""
    M = Rotation.random(4, random_state=rng.integers(1 << 31)).as_matrix()
    k = "xyz".index(axis)
    a = M[0][:, k]
    # the rotation taking the sensor's axis onto the wanted direction, applied in {0}
    fix, _ = Rotation.align_vectors(pelvis_axis_along[None], a[None])
    M[0] = fix.as_matrix() @ M[0]
    return M


def _data(limb: LowerLimb, qs: np.ndarray, posture: str, mount: np.ndarray,
          heading_rad: float) -> np.ndarray:
    """(K, 4, 3, 3) sensor orientations in a Z-up world for the poses qs (K, 5) rad."""
    ground_0 = CALIBRATION_POSES[posture].ground_0
    S = sensor_to_opensim_matrix(DEFAULT_SENSOR_TO_OPENSIM)
    H = Rotation.from_rotvec([0.0, heading_rad, 0.0]).as_matrix()  # about ground Y
    out = []
    for q in np.atleast_2d(qs):
        R_g = segment_rotations(limb, SEGS, q, ground_0) @ mount
        out.append(S.T @ H @ R_g)
    return np.array(out)


def _hip_circles(q0: np.ndarray, n: int = 60) -> np.ndarray:
    """(n, 5) rad: hip circles up to 40 deg (flexion and abduction together, rotation
    too), the knee and ankle moving, about the pose q0."""
    s = np.linspace(0.0, 2 * np.pi, n)
    q = np.tile(q0, (n, 1))
    q[:, 0] += 40 * DEG * np.sin(s) ** 2 if q0[0] == 0 else 10 * DEG * np.sin(s)
    q[:, 1] += 30 * DEG * np.abs(np.sin(s))
    q[:, 2] += 25 * DEG * np.cos(s)
    q[:, 3] += 30 * DEG * (1 - np.cos(s))
    q[:, 4] += 10 * DEG * np.sin(2 * s)
    return q


def _recover(limb, cal, qs, data) -> float:
    """Largest |q_fit - q| in deg over the frames."""
    angles = ImuJointAngles(limb, cal, compile=False)
    quats = quaternions_from_rotations(data)
    err = 0.0
    for k, q in enumerate(qs):
        meas = angles.update(0.01 * k, quats[k])
        err = max(err, float(np.degrees(np.abs(meas.q - q)).max()))
    return err


@pytest.mark.parametrize(("posture", "axis", "along"), [
    ("standing", "z", np.array([0.0, 0.0, 1.0])),  # the pelvis IMU's z forward (anterior)
    ("seated", "x", np.array([0.0, 0.0, 1.0])),
    ("supine", "y", np.array([-1.0, 0.0, 0.0])),  # its y toward the feet (-x0)
])
def test_each_pose_calibrates_and_the_ik_recovers_hip_circles(limb, posture, axis, along):
    rng = np.random.default_rng(11)
    mount = _mountings(rng, along, axis)
    pose = CALIBRATION_POSES[posture]
    static = _data(limb, pose.q, posture, mount, heading_rad=0.7)
    cal = calibrate(limb, LABELS, static, posture=posture, base_heading_axis=axis)
    assert cal.posture == posture and cal.posture_reason == "given"
    np.testing.assert_allclose(cal.pose, pose.q)
    np.testing.assert_allclose(cal.segment_sensor, mount, atol=1e-12)
    qs = _hip_circles(pose.q)
    assert np.all(qs >= limb.q_min) and np.all(qs <= limb.q_max)
    assert _recover(limb, cal, qs, _data(limb, qs, posture, mount, 0.7)) < 1e-6


def test_supine_pelvis_angles_start_the_fit_lying():
    """OpenSim's pelvis coordinates of the supine attitude: tilt 90 deg, list and
    rotation 0 (inside the IK's bounds, away from the Z-X-Y sequence's singularity)."""
    limb = LowerLimb(posture="supine")
    ik = ImuInverseKinematics(limb, SEGS, compile=False)
    x0 = ik.initial_x(np.zeros(5), CALIBRATION_POSES["supine"].ground_0)
    np.testing.assert_allclose(np.degrees(x0[:3]), [90.0, 0.0, 0.0], atol=1e-12)


def test_the_wrong_pose_gives_wrong_angles(limb):
    """A standing trial calibrated as seated: the hip circles come out tens of degrees
    off (the calibration pose is not a detail)."""
    rng = np.random.default_rng(5)
    mount = _mountings(rng, np.array([0.0, 0.0, 1.0]), "z")
    static = _data(limb, np.zeros(5), "standing", mount, 0.2)
    wrong = calibrate(limb, LABELS, static, posture="seated")
    qs = _hip_circles(np.zeros(5))
    assert _recover(limb, wrong, qs, _data(limb, qs, "standing", mount, 0.2)) > 30.0


def test_auto_takes_an_upright_pelvis_as_seated_and_says_why(limb):
    rng = np.random.default_rng(6)
    mount = _mountings(rng, np.array([0.3, 0.0, 1.0]) / math.hypot(0.3, 1.0), "z")  # x0 up
    static = _data(limb, CALIBRATION_POSES["standing"].q, "standing", mount, 1.0)
    cal = calibrate(limb, LABELS, static)  # posture="auto"
    assert cal.posture == "seated"
    assert "cannot tell seated from standing" in cal.posture_reason
    assert "17 deg from horizontal" in cal.posture_reason  # atan(0.3): the IMU tilted up
    np.testing.assert_allclose(cal.pose, CALIBRATION_POSES["seated"].q)
    # given angles keep the upright pelvis and say so
    cal = calibrate(limb, LABELS, static, pose=np.zeros(5))
    assert "the leg's pose given (0, 0, 0, 0, 0 deg)" in cal.posture_reason


def test_auto_tells_a_lying_pelvis_and_asks_for_the_feet_axis(limb):
    rng = np.random.default_rng(7)
    # supine, the pelvis IMU's z along the anterior axis z0, which points up when lying
    mount = _mountings(rng, np.array([0.0, 0.0, 1.0]), "z")
    static = _data(limb, np.zeros(5), "supine", mount, 0.4)
    with pytest.raises(ConfigError, match=r"looks supine: the base IMU's z axis .* points "
                                          r"up \(0 deg from vertical\).*toward the feet"):
        calibrate(limb, LABELS, static)
    # prone: the same IMU facing down
    flipped = static.copy()
    S = sensor_to_opensim_matrix(DEFAULT_SENSOR_TO_OPENSIM)
    flip = S.T @ np.diag([1.0, -1.0, -1.0]) @ S  # 180 deg about ground X
    flipped[:, 0] = flip @ static[:, 0]
    with pytest.raises(ConfigError, match="looks prone"):
        calibrate(limb, LABELS, flipped)
    # supine given, but the heading axis is the one that points up: the message says
    # which axis the pose needs
    with pytest.raises(ConfigError, match=r"in the supine pose it must point toward the feet"):
        calibrate(limb, LABELS, static, posture="supine", base_heading_axis="z")


def test_bad_posture_names_are_refused(limb):
    static = _data(limb, np.zeros(5), "standing", np.tile(np.eye(3), (4, 1, 1)), 0.0)
    with pytest.raises(ConfigError, match=r"posture must be one of \['auto', 'seated', "
                                          r"'standing', 'supine'\], got 'lying'"):
        calibrate(limb, LABELS, static, posture="lying")
