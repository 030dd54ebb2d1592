"""IMU inverse kinematics: exact recovery, bounds, locks, rates, the left leg."""

from __future__ import annotations

import math

import numpy as np
import pytest
from imu_helpers import EXACT, SEATED, calibrated

from emsmpc import problems
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.sensing import (
    ImuInverseKinematics,
    ImuJointAngles,
    rotations_from_quaternions,
    segment_rotations,
)
from emsmpc.sim.imu_sensors import ImuSensorModel

SEGS = ("pelvis", "thigh", "shank", "foot")


@pytest.fixture(scope="module")
def ik(limb):
    return ImuInverseKinematics(limb, SEGS)


def test_random_poses_in_the_rom_are_recovered_from_a_cold_start(limb, ik):
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(limb.q_min, limb.q_max)
        res = ik.solve(segment_rotations(limb, SEGS, q), ik.initial_x())
        assert res.converged
        assert np.abs(res.q - q).max() < 1e-9
        assert res.rms_error_deg < 1e-6


def test_a_rotated_pelvis_is_found_with_the_joints(limb, ik):
    """A common rotation of every segment (the trunk leaning, a heading) is the pelvis's."""
    from emsmpc.models.opensim_frames import pelvis_rotation

    q = np.radians([70.0, 5.0, 10.0, 40.0, -10.0])
    P = pelvis_rotation(0.2, -0.1, 0.5)
    res = ik.solve(P @ segment_rotations(limb, SEGS, q), ik.initial_x())
    assert np.abs(res.x[:3] - [0.2, -0.1, 0.5]).max() < 1e-9
    assert np.abs(res.q - q).max() < 1e-9


def test_a_pose_beyond_the_rom_stops_at_the_bound(limb, ik):
    """A measured knee hyperextension of 10 deg: the fit holds the knee at 0 (its lower
    bound) and shares the 10 deg between the thigh (hip flexion 80 measured) and the
    shank and foot (90 in the sagittal plane): hip flexion lands in between, the
    out-of-plane joints stay at 0."""
    q = np.radians([80.0, 0.0, 0.0, -10.0, 5.0])
    res = ik.solve(segment_rotations(limb, SEGS, q), ik.initial_x())
    assert res.converged
    assert res.q[3] == pytest.approx(limb.q_min[3], abs=1e-12)
    assert np.all(res.x >= ik.lo) and np.all(res.x <= ik.hi)
    assert 80.5 < math.degrees(res.q[0]) < 89.5
    assert np.abs(np.degrees(res.q[[1, 2]])).max() < 1e-6
    assert res.rms_error_deg > 1.0


def _exercise_motion(problem, duration: float, rate: float = 100.0):
    """Full-leg (t, q, qd) of a problem's exercise (locked joints at their angles)."""
    t = np.arange(0.0, duration, 1.0 / rate)
    q_ref, qd_ref, _ = problem.reference(t)
    free = [JOINT_NAMES.index(j) for j in problem.model.free_joints]
    q = np.tile([problem.model.locked.get(j, 0.0) for j in JOINT_NAMES], (t.size, 1))
    qd = np.zeros_like(q)
    q[:, free], qd[:, free] = q_ref, qd_ref
    return t, q, qd


@pytest.mark.parametrize("name", ["k1", "l5"])
def test_the_exercises_are_recovered_to_1e_6_rad_after_calibration(limb, name):
    """Noise-free IMUs with unknown mountings on the K1 and L5 exercises: calibration on a
    seated static trial, then every frame's free joints (and, with the gyros, their
    rates) to 1e-6 rad; K1's locked joints stay at their angles."""
    problem = getattr(problems, name)()
    sensors = ImuSensorModel(problem.model.limb, EXACT, seed=7)
    cal = calibrated(problem.model.limb, sensors)
    angles = ImuJointAngles(problem.model.limb, cal, locked=problem.model.locked)
    assert angles.free_joints == problem.model.free_joints
    t, q, qd = _exercise_motion(problem, 4.0)
    quats, gyro = sensors.record(t, q, qd)
    free = [JOINT_NAMES.index(j) for j in problem.model.free_joints]
    worst_q = worst_qd = 0.0
    for k in range(t.size):
        m = angles.update(t[k], quats[k], gyro[k])
        worst_q = max(worst_q, np.abs(m.q - q[k, free]).max())
        worst_qd = max(worst_qd, np.abs(m.qd - qd[k, free]).max())
        assert angles.last.converged
    assert angles.velocity_source == "gyro"
    assert worst_q < 1e-6
    assert worst_qd < 1e-6


def test_the_left_leg_is_the_mirror_of_the_right(limb):
    """Left-leg data (the sagittal mirror of the right's, OpenSim's convention) give the
    same joint angles and rates on our right-leg model."""
    right = ImuSensorModel(limb, EXACT, seed=5, side="r")
    left = ImuSensorModel(limb, EXACT, seed=5, side="l")
    assert left.labels == ("pelvis_imu", "femur_l_imu", "tibia_l_imu", "calcn_l_imu")
    out = {}
    for s in (right, left):
        cal = calibrated(limb, s)
        ang = ImuJointAngles(limb, cal)
        q = np.radians([75.0, 12.0, 8.0, 50.0, 10.0])
        qd = np.array([0.5, -0.2, 0.3, -1.0, 0.4])
        quats, gyro = s.sample(0.0, q, qd)
        m = ang.update(0.0, quats, gyro)
        out[s.side] = (m.q, m.qd)
        assert np.abs(m.q - q).max() < 1e-9 and np.abs(m.qd - qd).max() < 1e-9
    # and the two data sets differ (the mirror is not the identity)
    assert not np.allclose(right.true_orientations(SEATED), left.true_orientations(SEATED))


def test_joint_rates_from_gyros_agree_with_finite_differences_of_the_fit(limb, ik):
    """With exact gyros the rates equal the time derivative of the fitted angles
    (central differences of two fits 1e-6 s apart)."""
    sensors = ImuSensorModel(limb, EXACT, seed=2)
    q0 = np.radians([60.0, 10.0, 5.0, 70.0, 0.0])
    qd = np.array([1.0, -0.3, 0.4, -2.0, 1.5])
    h = 1e-6
    Rp = segment_rotations(limb, SEGS, q0 + h * qd)
    Rm = segment_rotations(limb, SEGS, q0 - h * qd)
    fd = (ik.solve(Rp, ik.initial_x(q0)).q - ik.solve(Rm, ik.initial_x(q0)).q) / (2 * h)
    cal = calibrated(limb, sensors)
    quats, gyro = sensors.sample(0.0, q0, qd)
    R = rotations_from_quaternions(quats)
    omega = np.einsum("mij,mj->mi", cal.world @ R, gyro)  # gyro rates in ground
    x = ik.solve(cal.segment_orientations(R), ik.initial_x(q0)).x
    assert np.abs(ik.joint_rates(x, omega) - fd).max() < 1e-6
    assert np.abs(fd - qd).max() < 1e-6


def test_weights_and_sensor_sets_are_checked(limb):
    with pytest.raises(Exception, match=r"IMU weights must be 4 finite numbers >= 0"):
        ImuInverseKinematics(limb, SEGS, weights=[1.0, -1.0, 1.0, 1.0])
    with pytest.raises(Exception, match=r"segments must be among"):
        ImuInverseKinematics(limb, ("pelvis", "arm"))
    with pytest.raises(Exception, match=r"locked joints \['elbow'\] are not joints"):
        ImuInverseKinematics(limb, SEGS, locked={"elbow": 0.0})


def test_a_down_weighted_sensor_matters_less(limb, ik):
    """A shank sensor 10 deg off about its segment's long axis: at weight 1e-3 the fit
    follows the other three sensors (every joint within 0.05 deg of the truth), at
    weight 1 it moves the joints by degrees towards the odd sensor."""
    from scipy.spatial.transform import Rotation

    q = np.radians([90.0, 0.0, 0.0, 90.0, 0.0])
    R = segment_rotations(limb, SEGS, q)
    R[2] = R[2] @ Rotation.from_rotvec([math.radians(10.0), 0.0, 0.0]).as_matrix()
    light = ImuInverseKinematics(limb, SEGS, weights=[1.0, 1.0, 1e-3, 1.0])
    err_light = np.degrees(np.abs(light.solve(R, light.initial_x()).q - q)).max()
    err_full = np.degrees(np.abs(ik.solve(R, ik.initial_x()).q - q)).max()
    assert err_light < 0.05 < 1.0 < err_full
