"""Models: anthropometry, subject, kinematic chain, kinematics, dynamics, actuation, the ODE.

Produces CasADi Functions; knows nothing of horizons, costs or solvers.

- :class:`Subject`: a person (de Leva 1996 segments, ranges of motion, muscles,
  electrodes, seat); files are read by :func:`emsmpc.io.subject_files.load_subject`.
- :class:`LowerLimb`: the 5-DoF rigid leg (modified DH chain, forward kinematics,
  Jacobians, D(q), C(q, qd), g(q), inverse and forward dynamics). Its numeric helpers
  return numpy arrays; the CasADi Function behind each is its ``.function``.
- :class:`LegModel`: the FES-driven leg as one ODE ``leg_ode(x, u, p) -> xdot`` (joints
  optionally locked; recruitment, activation, torque, passive moments, seat, fatigue).
"""

from emsmpc.models.chain import DHRow, KinematicChain, LinkInertia, leg5_chain, paper_leg5_chain
from emsmpc.models.leg import LegModel, Recruitment
from emsmpc.models.lower_limb import BiasMethod, LowerLimb, SolveMethod
from emsmpc.models.muscle import (
    MUSCLE_GROUP_NAMES,
    MUSCLE_GROUPS,
    DeviceProfile,
    MuscleGroupParameters,
    default_muscle_parameters,
)
from emsmpc.models.numeric import NumericFunction
from emsmpc.models.passive import PassiveParameters
from emsmpc.models.posture import Posture
from emsmpc.models.seat import SeatParameters
from emsmpc.models.subject import JOINT_NAMES, EmgChannel, Subject

__all__ = [
    "JOINT_NAMES",
    "MUSCLE_GROUPS",
    "MUSCLE_GROUP_NAMES",
    "BiasMethod",
    "DHRow",
    "DeviceProfile",
    "EmgChannel",
    "KinematicChain",
    "LegModel",
    "LinkInertia",
    "LowerLimb",
    "MuscleGroupParameters",
    "NumericFunction",
    "PassiveParameters",
    "Posture",
    "Recruitment",
    "SeatParameters",
    "SolveMethod",
    "Subject",
    "default_muscle_parameters",
    "leg5_chain",
    "paper_leg5_chain",
]
