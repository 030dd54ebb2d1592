"""Models: anthropometry, subject, kinematic chain, kinematics, Lagrangian dynamics.

Produces CasADi Functions; knows nothing of horizons, costs or solvers.
"""

from emsmpc.models.chain import DHRow, KinematicChain, LinkInertia, leg5_chain
from emsmpc.models.lower_limb import BiasMethod, LowerLimb, SolveMethod
from emsmpc.models.posture import Posture
from emsmpc.models.subject import JOINT_NAMES, Subject

__all__ = [
    "JOINT_NAMES",
    "BiasMethod",
    "DHRow",
    "KinematicChain",
    "LinkInertia",
    "LowerLimb",
    "Posture",
    "SolveMethod",
    "Subject",
    "leg5_chain",
]
