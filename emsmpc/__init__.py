"""emsmpc: optimal control and MPC of electrical muscle stimulation for the lower limb.

The main tasks without deep imports::

    import emsmpc as em
    leg = em.LowerLimb(em.Subject(mass=75.0, height=1.75))      # the rigid 5-DoF leg
    problem = em.problems.k1()                                   # or l5(), chain(...)
    solution = em.optimize(problem)                              # offline
    ctrl = em.RtiController(problem)                             # the MPC loop
    trace = em.closed_loop(problem, ctrl)                        # against the test plant
    angles = em.ImuJointAngles(leg, calibration)                 # IMUs -> Measurement
    emg = em.EmgActivation(subject.emg, fs_hz)                   # EMG -> activation

Data flows one way: ``models`` -> ``ocp`` -> ``sensing`` -> ``controllers`` -> ``sim`` ->
``io`` / CLI / benchmarks; each subpackage's ``__init__`` lists its public names.
"""

from emsmpc.controllers import (
    ComfortSettings,
    Command,
    DelayEstimation,
    DisturbanceEKF,
    FallbackReason,
    Measurement,
    NmpcController,
    RtiController,
    SafetyLimits,
    Status,
)
from emsmpc.errors import (
    ConfigError,
    EmsmpcError,
    ModelError,
    PlantError,
    SubjectError,
)
from emsmpc.io import load_reference, load_subject
from emsmpc.models import DeviceProfile, LegModel, LowerLimb, Subject
from emsmpc.ocp import (
    OfflineOptimizer,
    Problem,
    Solution,
    check_reachability,
    optimize,
    problems,
)
from emsmpc.sensing import EmgActivation, ImuCalibration, ImuJointAngles, calibrate
from emsmpc.sim import ClosedLoopSettings, ClosedLoopTrace, Plant, closed_loop

__version__ = "0.1.0"

__all__ = [
    "ClosedLoopSettings",
    "ClosedLoopTrace",
    "ComfortSettings",
    "Command",
    "ConfigError",
    "DelayEstimation",
    "DeviceProfile",
    "DisturbanceEKF",
    "EmgActivation",
    "EmsmpcError",
    "FallbackReason",
    "ImuCalibration",
    "ImuJointAngles",
    "LegModel",
    "LowerLimb",
    "Measurement",
    "ModelError",
    "NmpcController",
    "OfflineOptimizer",
    "Plant",
    "PlantError",
    "Problem",
    "RtiController",
    "SafetyLimits",
    "Solution",
    "Status",
    "Subject",
    "SubjectError",
    "__version__",
    "calibrate",
    "check_reachability",
    "closed_loop",
    "load_reference",
    "load_subject",
    "optimize",
    "problems",
]
