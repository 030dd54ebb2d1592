"""Controllers: the protocol, NMPC, real-time iteration, estimation, the safety layer.

Controllers orchestrate compiled Functions and the QP of :mod:`emsmpc.ocp`: estimate,
plan, fall back, limit. They define no physics and build no QPs.

    ctrl = RtiController(problem)
    ctrl.reset(problem.x0)
    cmd = ctrl.step(t, Measurement(t, q, qd))   # Command: u (safety-limited), status, why
"""

from emsmpc.controllers.base import (
    Command,
    Controller,
    Event,
    FallbackReason,
    Measurement,
    Status,
)
from emsmpc.controllers.comfort import ComfortSettings, ThresholdHold, reciprocal_bounds
from emsmpc.controllers.delay_estimation import DelayEstimation, OnlineDelayEstimator
from emsmpc.controllers.estimation import (
    NOMINAL_SENSOR_NOISE_DEG,
    DisturbanceEKF,
    EstimateResult,
)
from emsmpc.controllers.nmpc import NmpcController
from emsmpc.controllers.receding import Drive, Plan, RecedingHorizonController
from emsmpc.controllers.rti import RtiController
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits

__all__ = [
    "NOMINAL_SENSOR_NOISE_DEG",
    "ComfortSettings",
    "Command",
    "Controller",
    "DelayEstimation",
    "DisturbanceEKF",
    "Drive",
    "EstimateResult",
    "Event",
    "FallbackReason",
    "Measurement",
    "NmpcController",
    "OnlineDelayEstimator",
    "Plan",
    "RecedingHorizonController",
    "RtiController",
    "SafetyLayer",
    "SafetyLimits",
    "Status",
    "ThresholdHold",
    "reciprocal_bounds",
]
