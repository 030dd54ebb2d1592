"""Optimal-control layer: problems, references, costs, integrators, transcriptions, the
receding-horizon QP, NLP solvers, offline optimisation, solutions, reachability.

Takes CasADi Functions from :mod:`emsmpc.models`; never imports controllers, sim or io.

    from emsmpc.ocp import problems, optimize
    sol = optimize(problems.k1())
"""

from emsmpc.ocp import problems
from emsmpc.ocp.costs import TrackingCost, tracking_cost
from emsmpc.ocp.integrators import collocation_interval, default_substeps, rk4, stiffness
from emsmpc.ocp.offline import (
    InitialGuess,
    OfflineDefaults,
    OfflineOptimizer,
    offline_defaults,
    optimize,
)
from emsmpc.ocp.problems import ControllerSettings, Problem
from emsmpc.ocp.qp import Linearisation, QpStep, RtiQp
from emsmpc.ocp.reachability import ReachabilityReport, check_reachability
from emsmpc.ocp.references import (
    Reference,
    SampledReference,
    ViaPoseReference,
    sampled_reference_deg,
    via_pose_reference_deg,
)
from emsmpc.ocp.solution import Solution
from emsmpc.ocp.solvers import (
    FatropOptions,
    IpoptOptions,
    NlpResult,
    NlpSolver,
    SqpOptions,
    solver_options,
)
from emsmpc.ocp.transcription import (
    Scheme,
    Transcription,
    TranscriptionOptions,
    default_transcription,
    transcribe,
)

__all__ = [
    "ControllerSettings",
    "FatropOptions",
    "InitialGuess",
    "IpoptOptions",
    "Linearisation",
    "NlpResult",
    "NlpSolver",
    "OfflineDefaults",
    "OfflineOptimizer",
    "Problem",
    "QpStep",
    "ReachabilityReport",
    "Reference",
    "RtiQp",
    "SampledReference",
    "Scheme",
    "Solution",
    "SqpOptions",
    "TrackingCost",
    "Transcription",
    "TranscriptionOptions",
    "ViaPoseReference",
    "check_reachability",
    "collocation_interval",
    "default_substeps",
    "default_transcription",
    "offline_defaults",
    "optimize",
    "problems",
    "rk4",
    "sampled_reference_deg",
    "solver_options",
    "stiffness",
    "tracking_cost",
    "transcribe",
    "via_pose_reference_deg",
]
