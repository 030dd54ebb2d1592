"""Synthetic IMUs on the simulated leg: orientations and gyro rates from the true state.

Each IMU i sits on a segment with a fixed mounting rotation R_segment_sensor (drawn once
from the seed, up to ``mounting_spread_deg`` from the segment's axes; the inverse
kinematics does not know it until it calibrates). The pelvis IMU's z axis stays in the
sagittal plane, pointing forward: the heading correction relies on it (a heading error
at calibration is not a rotation the IK can absorb later: it turns each sensor's
placement about its segment). At time t, with the leg at (q, qd):

    R_ground_sensor = Ry(psi_i(t) + m_i(t)) R_ground_segment(q) R_segment_sensor E_i(t)
    R_data          = (Ry(yaw_0) R_s2o)^T R_ground_sensor          (what the IMU reports)
    omega_sensor    = R_ground_sensor^T omega_ground_segment(q, qd) + e_omega

with psi_i(t) = A_i sin(2 pi t / T_i + phi_i) a slow heading drift of each sensor (A_i up
to ``heading_drift_deg``, T_i in 20-60 s: the magnetometer-aided heading of a real IMU
wanders by a few degrees), m_i(t) the heading error of an optional magnetic disturbance
episode (a raised-cosine bump on one sensor), E_i(t) a random rotation of RMS angle
``orientation_noise_deg`` (white), yaw_0 a random heading of the data's world (magnetic
north is anywhere) and R_s2o the sensor-to-OpenSim rotation of the data's convention
(Z up by default). The pelvis stays upright (the seated trunk). The noise statistics are
in :class:`~emsmpc.sim.scenario.ImuNoise`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np
from scipy.spatial.transform import Rotation

from emsmpc.checks import integer
from emsmpc.codegen import BufferedFunction
from emsmpc.models.kinematics import frame_transforms
from emsmpc.models.leg import LegModel
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.opensim_frames import PELVIS_AXES_IN_OPENSIM, SAGITTAL_MIRROR, imu_label
from emsmpc.models.posture import Posture
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.sensing.imu_setup import (
    calibrate,
    quaternions_from_rotations,
    rotations_from_quaternions,
    segment_angular_jacobians,
    segment_frames,
    sensor_to_opensim_matrix,
)
from emsmpc.sensing.imu_stream import ImuJointAngles
from emsmpc.sensing.measurement import Measurement
from emsmpc.sim.scenario import ImuNoise, NoiseCase
from emsmpc.sim.sensors import BIAS_PERIOD_RANGE_S

#: Flips a mirrored sensor frame's x axis so that it is right-handed again.
LEFT_SENSOR_FLIP = np.diag([-1.0, 1.0, 1.0])
#: The four IMUs of the seed's plan, OpenSense's lower-body set for one leg.
DEFAULT_SEGMENTS: tuple[str, ...] = ("pelvis", "thigh", "shank", "foot")
#: Length of the static calibration trial the closed loop records, s, and its rate, Hz.
STATIC_TRIAL_S, STATIC_RATE_HZ = 1.0, 100.0


def _ry(angle: np.ndarray) -> np.ndarray:
    """(m, 3, 3) rotations about ground Y (vertical) by angle (m,) rad."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((np.size(angle), 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    return R


class ImuSensorModel:
    """Seeded synthetic IMUs on a leg (module docstring).

    Args:
        limb: the true leg (its forward kinematics place the segments).
        noise: the sensor statistics.
        segments: the segments that carry an IMU.
        side: "r" or "l": a left leg's data are the mirror image of the right leg's.
        seed: of the mounting, drift, world heading and noise.
    """

    def __init__(self, limb: LowerLimb, noise: ImuNoise | None = None, *,
                 segments: Sequence[str] = DEFAULT_SEGMENTS, side: str = "r",
                 seed: int = 0) -> None:
        integer(seed, "seed", low=0)
        self.limb = limb
        self.noise = noise or ImuNoise()
        self.segments = tuple(segments)
        self.side = side
        self.labels = tuple(imu_label(s, side) for s in self.segments)
        m = self.m = len(self.segments)
        rng = self._rng = np.random.default_rng(seed)
        spread = math.radians(self.noise.mounting_spread_deg)
        axes = Rotation.random(m, random_state=rng).apply([1.0, 0.0, 0.0])
        angles = rng.uniform(0.0, spread, m)
        mount = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
        if "pelvis" in self.segments:
            # The heading correction takes the pelvis IMU's z axis for forward (OpenSense's
            # base_heading_axis): it may tilt in the sagittal plane and roll about itself,
            # but its heading is the pelvis's, as a clinician places it.
            a, b = rng.uniform(-spread, spread, 2)
            mount[self.segments.index("pelvis")] = Rotation.from_euler("YZ", [b, a]).as_matrix()
        self.segment_sensor = mount
        amp = math.radians(self.noise.heading_drift_deg)
        self.drift_amplitude = amp * rng.uniform(0.5, 1.0, m)
        self.drift_period = rng.uniform(*BIAS_PERIOD_RANGE_S, m)
        self.drift_phase = rng.uniform(0.0, 2 * math.pi, m)
        self.world_yaw = rng.uniform(-math.pi, math.pi)
        self.data_from_ground = (
            _ry(np.array([self.world_yaw]))[0] @ sensor_to_opensim_matrix(
                self.noise.sensor_to_opensim)).T
        self._kin = self._kinematics_function()

    def heading_error(self, t: float) -> np.ndarray:
        """(m,) rad, each sensor's heading error at t: drift plus the magnetic episode."""
        psi = self.drift_amplitude * np.sin(2 * math.pi * t / self.drift_period
                                            + self.drift_phase)
        ep = self.noise.magnetic
        if ep is not None and ep.segment in self.segments and ep.start_s <= t <= ep.end_s:
            phase = (t - ep.start_s) / ep.duration_s
            psi[self.segments.index(ep.segment)] += (
                math.radians(ep.peak_deg) * 0.5 * (1 - math.cos(2 * math.pi * phase)))
        return psi

    def _kinematics_function(self) -> BufferedFunction:
        """(q (5), qd (5)) -> (R_ground_segment (9m, column-major per sensor), the
        segments' angular velocities in ground (3m)), exact, right leg; SX, built once
        (the mountings multiply in numpy: :attr:`segment_sensor` may be changed)."""
        q, qd = ca.SX.sym("q", 5), ca.SX.sym("qd", 5)
        chain = self.limb.chain
        poses = frame_transforms(chain, q)
        M = ca.DM(PELVIS_AXES_IN_OPENSIM)
        rots = segment_frames(M, poses, self.segments)
        jac = segment_angular_jacobians(chain, poses, self.segments)
        w = [ca.SX.zeros(3) if J is None else M @ J @ qd for J in jac]
        return BufferedFunction(ca.Function(
            "imu_truth", [q, qd], [ca.vertcat(*map(ca.vec, rots)), ca.vertcat(*w)]))

    def _truth(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m, 3, 3) exact sensor orientations and (m, 3) angular velocities in ground."""
        R, w = self._kin(q, qd)
        R = R.reshape(self.m, 3, 3).transpose(0, 2, 1) @ self.segment_sensor
        w = w.reshape(self.m, 3)
        if self.side == "l":
            # A left leg moves as the right leg's mirror image; its sensors are
            # right-handed frames, so the mirrored frame has one axis flipped back (x:
            # each sensor's z, the pelvis IMU's forward axis among them, stays the mirror
            # of the right's). An angular velocity is an axial vector: -S omega.
            return SAGITTAL_MIRROR @ R @ LEFT_SENSOR_FLIP, -w @ SAGITTAL_MIRROR
        return R.copy(), w.copy()

    def true_orientations(self, q: np.ndarray) -> np.ndarray:
        """(m, 3, 3) the sensors' exact orientations in OpenSim's ground at the full
        pose q (5,) rad (a left leg mirrored)."""
        return self._truth(np.asarray(q, dtype=float), np.zeros(5))[0]

    def sample(self, t: float, q: np.ndarray, qd: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """One frame at the full pose q (5,) rad and rates qd (5,) rad/s: quaternions
        (m, 4) in the data's world (w, x, y, z) and gyro rates (m, 3) rad/s."""
        quats, gyro = self.record(np.array([t]), np.asarray(q, float)[None],
                                  None if qd is None else np.asarray(qd, float)[None])
        return quats[0], gyro[0]

    def record(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Frames at times t (K,) s of poses q (K, 5) rad and rates qd (K, 5) rad/s:
        quaternions (K, m, 4) and gyro rates (K, m, 3) (zero without qd)."""
        t = np.asarray(t, dtype=float)
        K, m = t.size, self.m
        R_true, w_g = np.zeros((K, m, 3, 3)), np.zeros((K, m, 3))
        for k in range(K):
            R_true[k], w_g[k] = self._truth(q[k], np.zeros(5) if qd is None else qd[k])
        psi = np.array([self.heading_error(tk) for tk in t])
        R = _ry(psi.ravel()).reshape(K, m, 3, 3) @ R_true
        sigma = math.radians(self.noise.orientation_noise_deg) / math.sqrt(3.0)
        if sigma > 0:
            E = Rotation.from_rotvec(self._rng.normal(0.0, sigma, (K * m, 3))).as_matrix()
            R = R @ E.reshape(K, m, 3, 3)
        quats = quaternions_from_rotations(self.data_from_ground @ R)
        gyro = np.zeros((K, m, 3))
        if qd is not None:
            gyro = np.einsum("kmji,kmj->kmi", R_true, w_g)  # R_true^T omega: sensor frame
            gs = math.radians(self.noise.gyro_noise_deg_s)
            if gs > 0:
                gyro += self._rng.normal(0.0, gs, gyro.shape)
        return quats, gyro

    def static_trial(self, pose: np.ndarray, duration_s: float = STATIC_TRIAL_S,
                     rate_hz: float = STATIC_RATE_HZ, t0: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray]:
        """A still leg at the full pose (5,) rad: times (K,) and quaternions (K, m, 4)."""
        t = t0 + np.arange(max(1, round(duration_s * rate_hz))) / rate_hz
        quats, _ = self.record(t, np.tile(np.asarray(pose, float), (t.size, 1)))
        return t, quats


class ImuMeasurement:
    """The closed loop's IMU path: synthetic IMUs on the plant -> calibration from a
    static trial at the start pose -> IMU inverse kinematics -> Measurement.

    ``measure(t, q, qd)`` takes the plant's free-joint state like the joint sensor; the
    static trial is recorded (in the 1 s before t = 0) when the loop starts.

    Args:
        model: the plant's leg model (its locks; its limb is the true leg).
        imu: the sensor statistics.
        case: the loop's noise case (its name labels the trace; its delay is the plant's).
        seed: of the IMUs.
    """

    kind = "imu"

    def __init__(self, model: LegModel, imu: ImuNoise, case: NoiseCase, seed: int = 0) -> None:
        self.model = model
        self.noise = case
        self.imu = imu
        self.sensors = ImuSensorModel(model.limb, imu, seed=seed)
        self._free = [JOINT_NAMES.index(j) for j in model.free_joints]
        self._locked = np.array([model.locked.get(j, 0.0) for j in JOINT_NAMES])
        self.angles: ImuJointAngles | None = None
        self.pose: np.ndarray | None = None

    def _full(self, qf: np.ndarray) -> np.ndarray:
        q = self._locked.copy()
        q[self._free] = qf
        return q

    def start(self, q_free: np.ndarray) -> None:
        """Calibrate on a static trial with the free joints at q_free (rad)."""
        pose = self._full(np.asarray(q_free, float))
        _, quats = self.sensors.static_trial(pose, t0=-STATIC_TRIAL_S)
        # The synthetic sensors hold the pelvis upright whatever the model's posture: the
        # pose is given, and so is the upright attitude (no telling it from the trial).
        upright = "seated" if self.model.posture is Posture.SEATED else "standing"
        cal = calibrate(self.model.limb, self.sensors.labels, rotations_from_quaternions(quats),
                        pose=pose, posture=upright,
                        sensor_to_opensim=self.imu.sensor_to_opensim,
                        source="static trial at the start pose")
        if self.angles is None:
            self.angles = ImuJointAngles(self.model.limb, cal, locked=self.model.locked)
        else:
            self.angles.calibration = cal
        self.angles.reset(pose)
        self.pose = pose

    def measure(self, t: float, q: np.ndarray, qd: np.ndarray) -> Measurement:
        if self.angles is None:
            self.start(q)
        assert self.angles is not None
        quats, gyro = self.sensors.sample(t, self._full(q), self._full_rate(qd))
        return self.angles.update(t, quats, gyro if self.imu.gyro else None)

    def _full_rate(self, qd: np.ndarray) -> np.ndarray:
        out = np.zeros(len(JOINT_NAMES))
        out[self._free] = qd
        return out


__all__ = ["DEFAULT_SEGMENTS", "ImuMeasurement", "ImuSensorModel"]
