"""The closed-loop test around a problem: plant mismatch, sensor noise, length.

A :class:`~emsmpc.ocp.problems.Problem` is the optimal-control problem only; what the
simulated bench does around it is described here, as inert data:

    settings = ClosedLoopSettings(noise="imu", duration=10.0)
    trace = closed_loop(problem, controller, settings)

The defaults are the reference closed-loop test (docs/problems.md): the plant is the
same leg model with every T_max 20 % lower, fatigue in the plant only (the model the
controller uses has none unless the problem turns it on), Veltink's piecewise-linear
recruitment instead of the model's smooth curve, integrated by CVODES with a 1 kHz
output grid, for 20 s; the controller reads q and qd with the nominal sensor noise. The
IMU-realistic case adds 3 deg RMS, a slowly drifting bias of up to 3 deg per joint
(OpenSense reports 3-6 deg RMS against optical motion capture, Al Borno et al. 2022;
OpenSenseRT 4.4 deg, Slade et al. 2022) and a 25 ms stimulation-to-activation delay in
the plant (Riener & Fuhr 1998).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from emsmpc.checks import non_negative, number, positive
from emsmpc.controllers.estimation import NOMINAL_SENSOR_NOISE_DEG
from emsmpc.errors import ConfigError
from emsmpc.models.opensim_frames import SEGMENTS
from emsmpc.ocp.reachability import DEFAULT_STRENGTH_SCALE

#: Longest closed-loop run the tools accept, s: a run stores its plant trajectory on the
#: 1 kHz grid (L5: about 0.3 MB per simulated second), so an hour is ~1 GB.
MAX_DURATION_S = 3600.0
#: Why, in the words of an error message.
MAX_DURATION_WHY = (" (a run keeps its plant trajectory on the 1 kHz grid in memory: an hour "
                    "of L5 is about 1 GB)")


@dataclass(frozen=True)
class NoiseCase:
    """A sensor model of the closed-loop test: Gaussian noise plus a drifting bias.

    Attributes:
        name: label ("nominal", "imu").
        q_noise_deg: deg, standard deviation of the noise on q.
        qd_noise_deg_s: deg/s, standard deviation on qd.
        bias_max_deg: deg, largest |bias| per joint (a slow sinusoidal drift).
        delay_s: s, stimulation-to-activation delay of the plant.
    """

    name: str
    q_noise_deg: float
    qd_noise_deg_s: float
    bias_max_deg: float = 0.0
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        for name, unit in (("q_noise_deg", "deg"), ("qd_noise_deg_s", "deg/s"),
                           ("bias_max_deg", "deg"), ("delay_s", "s")):
            object.__setattr__(self, name, non_negative(getattr(self, name), name, unit))

    @property
    def q_std(self) -> float:
        """rad, the noise standard deviation on q (what an estimator should assume)."""
        return math.radians(self.q_noise_deg)

    @property
    def qd_std(self) -> float:
        """rad/s, the noise standard deviation on qd."""
        return math.radians(self.qd_noise_deg_s)


#: Sensor noise 0.5 deg and 5 deg/s (the reference closed-loop test).
NOMINAL_NOISE = NoiseCase("nominal", *NOMINAL_SENSOR_NOISE_DEG)
#: IMU-realistic: 3 deg RMS, a bias drifting up to 3 deg, and a 25 ms plant delay.
IMU_NOISE = NoiseCase("imu", q_noise_deg=3.0, qd_noise_deg_s=5.0, bias_max_deg=3.0,
                      delay_s=0.025)
NOISE_CASES: Mapping[str, NoiseCase] = {c.name: c for c in (NOMINAL_NOISE, IMU_NOISE)}


def noise_case(value: NoiseCase | str) -> NoiseCase:
    """A NoiseCase from itself or its name, or ConfigError naming the allowed names."""
    if isinstance(value, NoiseCase):
        return value
    if isinstance(value, str) and value in NOISE_CASES:
        return NOISE_CASES[value]
    raise ConfigError(f"noise must be a NoiseCase or one of {list(NOISE_CASES)}, got {value!r}")


@dataclass(frozen=True)
class MagneticDisturbance:
    """A heading error on one IMU for a while (a magnetic field near the sensor: a
    wheelchair frame, a stimulator cable): a raised-cosine bump of ``peak_deg`` about the
    vertical from ``start_s`` over ``duration_s`` on the IMU of ``segment``."""

    start_s: float
    duration_s: float
    peak_deg: float
    segment: str = "shank"

    def __post_init__(self) -> None:
        non_negative(self.start_s, "start_s", "s")
        positive(self.duration_s, "duration_s", "s")
        number(self.peak_deg, "peak_deg", "deg")
        if self.segment not in SEGMENTS:
            raise ConfigError(f"segment must be one of {list(SEGMENTS)}, got {self.segment!r}")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class ImuNoise:
    """The synthetic IMUs of ``sensing="imu"`` (:mod:`emsmpc.sim.imu_sensors`).

    Defaults: 2 deg RMS orientation noise (the static accuracy IMU vendors state for
    roll and pitch is 0.5-1 deg, heading 1-2 deg; 2 deg covers soft-tissue motion too),
    gyro noise 0.5 deg/s RMS (MEMS gyros: ~0.01 deg/s/sqrt(Hz) over a 100 Hz band is
    0.1 deg/s, plus bias instability), a heading drift of up to 3 deg per sensor, and
    mountings up to 30 deg off the segment axes (the calibration must find them).

    Attributes:
        orientation_noise_deg: deg, RMS angle of the white orientation error per sample.
        gyro_noise_deg_s: deg/s, standard deviation of the gyro noise per axis.
        heading_drift_deg: deg, the largest slow heading drift of a sensor.
        mounting_spread_deg: deg, the largest angle of a sensor's mounting rotation.
        magnetic: an optional :class:`MagneticDisturbance` episode.
        gyro: whether the IK gets the gyro rates (else joint rates come from a filter).
        sensor_to_opensim: rad, the data's world convention (space-fixed X-Y-Z angles
            to OpenSim's ground; OpenSense's (-pi/2, 0, 0) for Z-up data).
        estimator_std: (rad, rad/s), the joint-angle and rate noise the controller's
            estimator assumes: 1.5 deg and 1 deg/s, what the IK gives for the defaults
            (measured: 1.4-2.8 deg and 0.7-1.3 deg/s RMS per joint,
            ``tests/sim/test_imu_sensors.py``).
    """

    orientation_noise_deg: float = 2.0
    gyro_noise_deg_s: float = 0.5
    heading_drift_deg: float = 3.0
    mounting_spread_deg: float = 30.0
    magnetic: MagneticDisturbance | None = None
    gyro: bool = True
    sensor_to_opensim: tuple[float, float, float] = (-math.pi / 2, 0.0, 0.0)
    estimator_std: tuple[float, float] = (math.radians(1.5), math.radians(1.0))

    def __post_init__(self) -> None:
        for name, unit in (("orientation_noise_deg", "deg"), ("gyro_noise_deg_s", "deg/s"),
                           ("heading_drift_deg", "deg"), ("mounting_spread_deg", "deg")):
            object.__setattr__(self, name, non_negative(getattr(self, name), name, unit))
        if self.magnetic is not None and not isinstance(self.magnetic, MagneticDisturbance):
            raise ConfigError(f"magnetic must be a MagneticDisturbance or None, got "
                              f"{self.magnetic!r}")
        if not isinstance(self.gyro, bool):
            raise ConfigError(f"gyro must be True or False, got {self.gyro!r}")


#: How the closed loop measures the leg: a joint-angle sensor, or IMUs through the IK.
SENSING_KINDS: tuple[str, ...] = ("joint", "imu")


@dataclass(frozen=True)
class ClosedLoopSettings:
    """The closed-loop test of a problem.

    Attributes:
        duration: s, simulated time, in (0, :data:`MAX_DURATION_S`].
        plant_output_dt: s, the plant's output grid (1 kHz); the sample time must be a
            whole multiple of it.
        plant_strength_scale: the plant's strength relative to the model (0.8: every
            T_max 20 % lower).
        plant_fatigue: fatigue states in the plant (Riener's fitness), whether or not
            the controller's model has them: the mismatch of a fatiguing muscle.
        plant_recruitment: the plant's recruitment curve ("piecewise": Veltink's
            piecewise-linear curve; "smooth": the model's own).
        noise: the sensor case, a :class:`NoiseCase` or its name ("nominal", "imu"); with
            ``sensing="imu"`` only its delay (the plant's) and name are used.
        sensing: "joint" (the noise case's joint sensor) or "imu" (synthetic IMUs,
            calibration on a static trial at the start pose, IMU inverse kinematics).
        imu: the synthetic IMUs of ``sensing="imu"``.
        plant_delay_s: s, the plant's stimulation-to-activation delay (electromechanical
            delay); None: the noise case's (0, or 25 ms for "imu").
        compute_latency: when a command reaches the plant after its sample starts: 0.0
            (at once, as if computing took no time), a number of seconds (a fixed
            latency), or "measured" (each command's own measurement-to-command time).
        volitional: the subject's own activity
            (:class:`~emsmpc.sim.volitional.VolitionalActivity`, any number).
        emg: give the controller the volitional activation an EMG path measures
            (synthetic EMG with pulse artefacts through the online EMG processing).
    """

    duration: float = 20.0
    plant_output_dt: float = 1e-3
    plant_strength_scale: float = DEFAULT_STRENGTH_SCALE
    plant_fatigue: bool = True
    plant_recruitment: str = "piecewise"
    noise: NoiseCase | str = NOMINAL_NOISE
    sensing: str = "joint"
    imu: ImuNoise = ImuNoise()
    plant_delay_s: float | None = None
    compute_latency: float | str = 0.0
    volitional: tuple = ()
    emg: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "volitional", tuple(self.volitional))
        if not isinstance(self.emg, bool):
            raise ConfigError(f"emg must be True or False, got {self.emg!r}")
        if self.plant_delay_s is not None:
            set_(self, "plant_delay_s", non_negative(self.plant_delay_s, "plant_delay_s", "s"))
        if self.compute_latency != "measured":
            if isinstance(self.compute_latency, str):
                raise ConfigError("compute_latency must be a number of seconds >= 0 or "
                                  f"'measured', got {self.compute_latency!r}")
            set_(self, "compute_latency",
                 non_negative(self.compute_latency, "compute_latency", "s"))
        if self.sensing not in SENSING_KINDS:
            raise ConfigError(f"sensing must be one of {list(SENSING_KINDS)}, got "
                              f"{self.sensing!r}")
        if not isinstance(self.imu, ImuNoise):
            raise ConfigError(f"imu must be an ImuNoise, got {self.imu!r}")
        set_(self, "duration", positive(
            self.duration, "duration", "s", upper=MAX_DURATION_S, note=MAX_DURATION_WHY))
        set_(self, "plant_output_dt", positive(self.plant_output_dt, "plant_output_dt", "s"))
        set_(self, "plant_strength_scale",
             positive(self.plant_strength_scale, "plant_strength_scale"))
        if not isinstance(self.plant_fatigue, bool):
            raise ConfigError(f"plant_fatigue must be True or False, got {self.plant_fatigue!r}")
        if self.plant_recruitment not in ("piecewise", "smooth"):
            raise ConfigError("plant_recruitment must be one of ['piecewise', 'smooth'], "
                              f"got {self.plant_recruitment!r}")
        set_(self, "noise", noise_case(self.noise))


__all__ = [
    "IMU_NOISE",
    "MAX_DURATION_S",
    "MAX_DURATION_WHY",
    "NOISE_CASES",
    "NOMINAL_NOISE",
    "SENSING_KINDS",
    "ClosedLoopSettings",
    "ImuNoise",
    "MagneticDisturbance",
    "NoiseCase",
    "noise_case",
]
