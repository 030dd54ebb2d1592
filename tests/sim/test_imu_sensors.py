"""Synthetic IMUs through the IK: the accuracy with noise and drift, a magnetic episode,
and the closed loop through IMUs."""

from __future__ import annotations

import numpy as np
import pytest
from imu_helpers import SEATED, calibrated

from emsmpc import problems
from emsmpc.controllers import RtiController
from emsmpc.models import LowerLimb
from emsmpc.sensing import ImuJointAngles
from emsmpc.sim import closed_loop
from emsmpc.sim.imu_sensors import ImuSensorModel
from emsmpc.sim.scenario import IMU_NOISE, ClosedLoopSettings, ImuNoise, MagneticDisturbance

SAGITTAL = [2, 3, 4]  # hip flexion, knee, ankle


def _seated_motion(duration: float = 20.0, rate: float = 100.0):
    """Every joint moving (0.13-0.3 Hz), around a seated pose, in the RoM."""
    t = np.arange(0.0, duration, 1.0 / rate)
    A = np.radians([10.0, 4.0, 5.0, 30.0, 10.0])
    f = np.array([0.2, 0.17, 0.13, 0.25, 0.3])
    q0 = np.radians([80.0, 5.0, 0.0, 60.0, 0.0])
    arg = 2 * np.pi * f * t[:, None]
    return t, q0 + A * np.sin(arg), A * 2 * np.pi * f * np.cos(arg)


def _ik_errors(noise: ImuNoise, seed: int, velocity: str = "auto"):
    limb = LowerLimb()
    sensors = ImuSensorModel(limb, noise, seed=seed)
    angles = ImuJointAngles(limb, calibrated(limb, sensors, SEATED), velocity=velocity)
    t, q, qd = _seated_motion()
    quats, gyro = sensors.record(t, q, qd)
    est = [angles.update(t[k], quats[k], gyro[k]) for k in range(t.size)]
    eq = np.degrees(np.sqrt(np.mean((np.array([m.q for m in est]) - q) ** 2, axis=0)))
    eqd = np.degrees(np.sqrt(np.mean((np.array([m.qd for m in est]) - qd) ** 2, axis=0)))
    return t, np.array([m.q for m in est]) - q, eq, eqd


@pytest.mark.parametrize("seed", [0, 1])
def test_two_degree_noise_and_heading_drift_stay_within_two_degrees_sagittal(seed):
    """2 deg RMS orientation noise on each of four IMUs at 100 Hz, heading drift up to
    3 deg per sensor, 20 s of motion: per-joint RMS error measured at 1.4-1.9 deg, up to
    2.8 deg on the out-of-plane hip joints (they carry the heading drift), rates
    0.7-1.3 deg/s with the gyros; the sagittal joints stay within 2 deg."""
    _, _, eq, eqd = _ik_errors(ImuNoise(), seed)
    assert np.all(eq[SAGITTAL] <= 2.0), eq
    assert np.all(eq <= 3.0), eq
    assert np.all(eq > 0.3), eq  # the noise is really there
    assert np.all(eqd <= 2.0), eqd
    q_std, qd_std = ImuNoise().estimator_std  # what the controller is told
    assert np.degrees(q_std) == pytest.approx(np.sqrt(np.mean(eq**2)), rel=0.3)
    assert np.degrees(qd_std) == pytest.approx(np.sqrt(np.mean(eqd**2)), rel=0.6)


def test_rates_without_gyros_come_from_the_filter_and_are_noisier():
    _, _, _, eqd = _ik_errors(ImuNoise(), 0, velocity="filter")
    _, _, _, eqd_gyro = _ik_errors(ImuNoise(), 0)
    assert np.all(eqd > 3 * eqd_gyro)
    assert np.all(eqd < 40.0)  # ~18 deg/s measured at a 6 Hz cut-off


def test_a_magnetic_episode_on_the_shank_hurts_the_hip_not_the_sagittal_joints():
    """A 25 deg heading error on the shank IMU for 5 s: the out-of-plane hip error grows
    during the episode; the sagittal joints hardly notice (a heading error is a rotation
    about the vertical, which they do not measure in the seated pose)."""
    ep = MagneticDisturbance(start_s=8.0, duration_s=5.0, peak_deg=25.0, segment="shank")
    t, err_clean, _, _ = _ik_errors(ImuNoise(), 0)
    _, err_mag, _, _ = _ik_errors(ImuNoise(magnetic=ep), 0)
    during = (t > 9.5) & (t < 11.5)
    hip_clean = np.degrees(np.sqrt(np.mean(err_clean[during][:, :2] ** 2)))
    hip_mag = np.degrees(np.sqrt(np.mean(err_mag[during][:, :2] ** 2)))
    sag_mag = np.degrees(np.sqrt(np.mean(err_mag[during][:, SAGITTAL] ** 2)))
    assert hip_mag > hip_clean + 1.0
    assert sag_mag < 2.5
    outside = t < 7.9
    assert np.allclose(err_mag[outside], err_clean[outside])


@pytest.mark.slow
@pytest.mark.parametrize(("name", "duration", "bound"), [("k1", 20.0, 2.0), ("l5", 6.0, 3.0)])
def test_the_closed_loop_through_imus_tracks(name, duration, bound):
    """Plant -> synthetic IMUs -> calibration -> IK -> estimator -> RTI, the IMU case
    (25 ms plant delay, compensated; plant 20 % weaker): K1 RMSE <= 2 deg, L5 worst
    joint <= 3 deg."""
    problem = getattr(problems, name)()
    ctrl = RtiController(problem, sensor_std=ImuNoise().estimator_std,
                         delay_s=IMU_NOISE.delay_s)
    trace = closed_loop(problem, ctrl, ClosedLoopSettings(noise="imu", sensing="imu",
                                                          duration=duration))
    m = trace.metrics
    assert m["verdict"] == "ok", m["verdict_reasons"]
    assert max(m["rmse_deg"].values()) <= bound, m["rmse_deg"]
    # the measurement really came through the IK: not the plant's state plus Gaussian noise
    assert trace.noise == "imu"
    q_true = np.array([np.interp(trace.t_s, trace.t, trace.q[:, j])
                       for j in range(trace.q.shape[1])]).T
    err = np.degrees(np.abs(trace.q_meas - q_true))
    assert 0.1 < np.sqrt(np.mean(err**2)) < 3.0
