"""IMU frames in, the controller's Measurement out: one frame at a time.

:class:`ImuJointAngles` is the per-frame path a live source and a file replay share:

    angles = ImuJointAngles(limb, calibration, locked=problem.model.locked)
    meas = angles.update(t, quaternions, gyro)   # -> Measurement(t, q, qd) of the free joints

Each frame: the quaternions (m, 4; w, x, y, z, in the data's world) are checked, turned
into segment orientations in ground with the calibration, and fitted by the IMU
inverse kinematics warm-started from the previous frame. Joint rates come from the
gyroscopes when the frame has them (rad/s in each sensor's frame), else from a causal
filter: the backward difference of successive angles through a causal second-order
Butterworth low-pass (scipy's design, its state carried from frame to frame;
``velocity_cutoff_hz``). :attr:`ImuJointAngles.velocity_source` says which.

A frame with a NaN, a quaternion of norm far from 1 or a time stamp that does not
advance gives an invalid Measurement (NaN angles: the controllers already ramp down on
it) and keeps the previous warm start; :attr:`ImuJointAngles.fault` says why.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal

from emsmpc.checks import positive
from emsmpc.errors import ConfigError
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.sensing.imu_ik import IkResult, ImuInverseKinematics
from emsmpc.sensing.imu_setup import (
    QUATERNION_NORM_TOLERANCE,
    ImuCalibration,
)
from emsmpc.sensing.measurement import Measurement

#: Cut-off of the causal rate filter used without gyroscopes, Hz: the exercises move
#: below 1 Hz; at 6 Hz the filter's group delay is ~40 ms and 2 deg of angle noise at
#: 100 Hz leave ~18 deg/s of rate error (a gyro gives ~1 deg/s: prefer it).
DEFAULT_VELOCITY_CUTOFF_HZ = 6.0
#: Order of the Butterworth low-pass on the backward difference of the angles.
RATE_FILTER_ORDER = 2
VELOCITY_SOURCES = ("auto", "gyro", "filter")


@dataclass(frozen=True)
class ImuFrame:
    """One sample of the IMUs: t (s), quaternions (m, 4) w, x, y, z in the data's
    world, and gyro (m, 3) rad/s in each sensor's frame, or None."""

    t: float
    quaternions: np.ndarray
    gyro: np.ndarray | None = None


class ImuJointAngles:
    """Calibrated IMU frames -> Measurement of the free joints (module docstring).

    Args:
        limb: the leg model.
        calibration: the sensors' placement (:func:`~emsmpc.sensing.imu_setup.calibrate`).
        locked: joint name -> angle (rad) held fixed (the problem model's locks).
        weights: per-IMU weights of the fit (in the calibration's label order).
        velocity: "auto" (gyro when a frame has it, else the filter), "gyro" or "filter".
        velocity_cutoff_hz: the rate filter's cut-off.
        compile: generate C for the solver's Functions.
    """

    def __init__(
        self,
        limb: LowerLimb,
        calibration: ImuCalibration,
        *,
        locked: Mapping[str, float] | None = None,
        weights: Sequence[float] | None = None,
        velocity: str = "auto",
        velocity_cutoff_hz: float = DEFAULT_VELOCITY_CUTOFF_HZ,
        compile: bool = True,
    ) -> None:
        if velocity not in VELOCITY_SOURCES:
            raise ConfigError(f"velocity must be one of {list(VELOCITY_SOURCES)}, got {velocity!r}")
        self.calibration = calibration
        self.ik = ImuInverseKinematics(limb, calibration.segments, locked=locked,
                                       weights=weights, compile=compile)
        self.velocity = velocity
        self.cutoff_hz = positive(velocity_cutoff_hz, "velocity_cutoff_hz", "Hz")
        self.free_joints = self.ik.free_joints
        self.m = len(calibration.labels)
        self.reset()

    def reset(self, q: Sequence[float] | None = None) -> None:
        """Forget the past; warm-start from the full pose q (5,) rad (default the
        calibration pose)."""
        self._x = self.ik.initial_x(self.calibration.pose if q is None else q,
                                    self.calibration.ground_0)
        self._t: float | None = None
        self._q_prev: np.ndarray | None = None
        self._qd = np.zeros(self.ik.nf)
        self._sos: np.ndarray | None = None
        self._zi: np.ndarray | None = None
        self.fault = ""
        self.velocity_source = ""
        self.last: IkResult | None = None

    def _invalid(self, t: float, why: str) -> Measurement:
        self.fault = why
        nan = np.full(self.ik.nf, np.nan)
        return Measurement(float(t), nan, nan.copy())

    def update(self, t: float, quaternions: np.ndarray,
               gyro: np.ndarray | None = None) -> Measurement:
        """The Measurement of one frame (invalid, with :attr:`fault` set, for a bad one)."""
        self.fault = ""
        qs = np.asarray(quaternions, dtype=float)
        try:
            t = float(t)
        except (TypeError, ValueError):
            return self._invalid(math.nan, f"time stamp {t!r} is not a number")
        if not math.isfinite(t):
            return self._invalid(t, f"time stamp {t!r}")
        if qs.shape != (self.m, 4):
            return self._invalid(t, f"quaternions must be ({self.m}, 4), got {qs.shape}")
        if not np.all(np.isfinite(qs)):
            i = int(np.argmax(~np.all(np.isfinite(qs), axis=1)))
            return self._invalid(t, f"{self.calibration.labels[i]} is not finite")
        norm = np.linalg.norm(qs, axis=1)
        bad = np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE
        if np.any(bad):
            i = int(np.argmax(bad))
            return self._invalid(t, f"{self.calibration.labels[i]} quaternion norm {norm[i]:.4g} "
                                    f"is not 1 within {QUATERNION_NORM_TOLERANCE:g}")
        if self._t is not None and t <= self._t:
            return self._invalid(t, f"time {t:g} s does not advance past {self._t:g} s")
        w = None
        if gyro is not None and self.velocity != "filter":
            w = np.asarray(gyro, dtype=float)
            if w.shape != (self.m, 3) or not np.all(np.isfinite(w)):
                return self._invalid(t, f"gyro rates must be ({self.m}, 3) finite, got {w!r}")
        elif self.velocity == "gyro":
            return self._invalid(t, "velocity='gyro' but the frame has no gyro rates")
        cal = self.calibration
        Rhat, omega = self.ik.prepare_frame(qs, cal.world, cal.segment_sensor, w,
                                            left=cal.side == "l")
        res = self.ik.solve(Rhat, self._x)
        self.last = res
        self._x = res.x
        q = res.x[3:].copy()
        if w is not None:
            qd = self.ik.joint_rates(res.x, omega)
            self.velocity_source = "gyro"
        else:
            qd = self._filtered_rate(t, q)
            self.velocity_source = "filter"
        self._t, self._q_prev, self._qd = float(t), q, qd
        return Measurement(float(t), q, qd.copy())

    def _filtered_rate(self, t: float, q: np.ndarray) -> np.ndarray:
        if self._q_prev is None or self._t is None:
            return np.zeros_like(q)
        dt = t - self._t
        raw = (q - self._q_prev) / dt
        if self._sos is None:
            # Designed once, for the rate of the first two frames (a stream's nominal rate).
            nyquist = 0.5 / dt
            cutoff = min(self.cutoff_hz, 0.9 * nyquist)
            self._sos = signal.butter(RATE_FILTER_ORDER, cutoff, fs=1.0 / dt, output="sos")
            self._zi = signal.sosfilt_zi(self._sos)[:, :, None] * raw[None, None, :]
        out, self._zi = signal.sosfilt(self._sos, raw[None, :], axis=0, zi=self._zi)
        return out[0]


__all__ = ["DEFAULT_VELOCITY_CUTOFF_HZ", "VELOCITY_SOURCES", "ImuFrame", "ImuJointAngles"]
