"""The QP of a receding-horizon step: linearisation, condensing, and the QP solvers.

:class:`RtiQp` is built once from a transcription; ``RtiQp.step(w, P)`` linearises the
horizon NLP at (w, P) (:mod:`~emsmpc.ocp.qp.linearisation`), eliminates the collocation
states (:mod:`~emsmpc.ocp.qp.condensing`) and solves the QP with a backend
(:mod:`~emsmpc.ocp.qp.backends`: OSQP, HPIPM or any qpsolvers solver, behind one
``solve()``). The real-time-iteration controller only orchestrates it.
"""

from emsmpc.ocp.qp.backends import (
    HpipmBackend,
    OsqpBackend,
    QpBackend,
    QpSolution,
    QpsolversBackend,
    QpStructure,
    qp_backend_names,
)
from emsmpc.ocp.qp.condensing import StageCondenser
from emsmpc.ocp.qp.linearisation import Linearisation, StageLinearisation
from emsmpc.ocp.qp.rti_qp import PreparedQp, QpStep, RtiQp

__all__ = [
    "HpipmBackend",
    "Linearisation",
    "OsqpBackend",
    "PreparedQp",
    "QpBackend",
    "QpSolution",
    "QpStep",
    "QpStructure",
    "QpsolversBackend",
    "RtiQp",
    "StageCondenser",
    "StageLinearisation",
    "qp_backend_names",
]
