"""The bench around a controller: the closed-loop scenario, the plant, sensors, the loop.

    trace = closed_loop(problem, controller, ClosedLoopSettings(noise="imu"))
    print(trace.metrics["rmse_deg"], trace.metrics["verdict"])
"""

from emsmpc.sim.closed_loop import ClosedLoopTrace, closed_loop, metrics
from emsmpc.sim.emg_sensors import SyntheticEmg, SyntheticEmgSettings
from emsmpc.sim.imu_sensors import ImuMeasurement, ImuSensorModel
from emsmpc.sim.plant import Plant, PlantStep
from emsmpc.sim.scenario import (
    IMU_NOISE,
    NOISE_CASES,
    NOMINAL_NOISE,
    ClosedLoopSettings,
    ImuNoise,
    MagneticDisturbance,
    NoiseCase,
)
from emsmpc.sim.sensors import JointSensor

__all__ = [
    "IMU_NOISE",
    "NOISE_CASES",
    "NOMINAL_NOISE",
    "ClosedLoopSettings",
    "ClosedLoopTrace",
    "ImuMeasurement",
    "ImuNoise",
    "ImuSensorModel",
    "JointSensor",
    "MagneticDisturbance",
    "NoiseCase",
    "Plant",
    "PlantStep",
    "SyntheticEmg",
    "SyntheticEmgSettings",
    "closed_loop",
    "metrics",
]
