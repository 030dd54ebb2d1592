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

from emsmpc.checks import non_negative, positive
from emsmpc.controllers.estimation import NOMINAL_SENSOR_NOISE_DEG
from emsmpc.errors import ConfigError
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
        noise: the sensor case, a :class:`NoiseCase` or its name ("nominal", "imu").
    """

    duration: float = 20.0
    plant_output_dt: float = 1e-3
    plant_strength_scale: float = DEFAULT_STRENGTH_SCALE
    plant_fatigue: bool = True
    plant_recruitment: str = "piecewise"
    noise: NoiseCase | str = NOMINAL_NOISE

    def __post_init__(self) -> None:
        set_ = object.__setattr__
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
    "ClosedLoopSettings",
    "NoiseCase",
    "noise_case",
]
