"""QP solvers behind one interface: set up once with the pattern, then ``solve`` per sample.

The QP of a receding-horizon step (:mod:`emsmpc.ocp.qp.rti_qp`) is

    min 1/2 dv' H dv + q' dv   s.t.   lo <= A dv <= hi,   A = [J; I],

with H constant, J's sparsity fixed and only its values, q, lo and hi changing from
sample to sample. Every backend takes the same arguments and returns a
:class:`QpSolution`:

* :class:`OsqpBackend`: OSQP set up once, then ``update(q, l, u, Ax)`` and a warm-started
  solve (the default);
* :class:`HpipmBackend`: CasADi's HPIPM interface with the QP's stage structure (a
  Riccati recursion); multiple-shooting transcriptions only;
* :class:`QpsolversBackend`: any solver of the ``qpsolvers`` package by name (proxqp,
  daqp, piqp, clarabel, ...), one call per sample with the same matrices (qpsolvers keeps
  no state between calls).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from emsmpc.errors import ConfigError

#: RTI's QP solver unless told otherwise: DAQP on the QP condensed onto the controls,
#: set up in the preparation phase (:mod:`emsmpc.ocp.qp.daqp_solver`). Measured in one
#: run (benchmarks/mpc_step.py, 10 s closed loops, 2 cores): L5 step 1.66 ms median
#: against OSQP's 6.86, K1 0.22 against 0.64, the same RMSE to 0.01 deg; the preparation
#: costs more (L5 10.7 against 3.6 ms).
DEFAULT_QP = "daqp"

#: Largest primal residual of an OSQP iterate stopped at its iteration limit that is
#: still used (rad, rad/s and activation units of the constraints).
MAX_ACCEPTED_RESIDUAL = 1e-3

#: OSQP settings by measurement. Tolerances 1e-3: the next sample's QP refines the
#: linearisation anyway (against 1e-4: K1 20 s RMSE 0.994 vs 0.995 deg; L5 the same to
#: 0.01 deg per joint, with the OSQP time per step 8.8 instead of 20.8 ms median).
#: Termination checked every 5 iterations instead of 25: the warm-started QPs converge in
#: 15-50 (closed-loop feedback median K1 0.70 -> 0.51 ms, L5 8.7 -> 7.3 ms, RMSE unchanged
#: to 0.02 deg). No Ruiz scaling: on the 100 QPs of a 2 s L5 loop it took 45 instead of 35
#: ADMM iterations (median), and in closed loop the L5 step went 11.3 -> 6.4 ms median,
#: 21.8 -> 10.6 ms p99, K1 1.09 -> 0.94 ms, with the same RMSE per joint to 0.01 deg.
OSQP_SETTINGS: dict[str, object] = {
    "eps_abs": 1e-3, "eps_rel": 1e-3, "max_iter": 1000, "verbose": False,
    "polishing": False, "warm_starting": True, "check_termination": 5, "scaling": 0,
}


@dataclass(frozen=True)
class QpSolution:
    """One QP solve: dv (n_v,) the step (zeros when not ok), status text, ok, iterations."""

    dv: np.ndarray
    status: str
    ok: bool
    iterations: int = 0


class QpBackend(Protocol):
    """What :class:`~emsmpc.ocp.qp.rti_qp.RtiQp` needs of a QP solver."""

    name: str

    def solve(self, q: np.ndarray, J_values: np.ndarray, lo: np.ndarray,
              hi: np.ndarray) -> QpSolution:
        """Solve with gradient q (n_v,), J's values in its CSC order, and bounds lo, hi
        (n_g + n_v,) on [J dv; dv]."""
        ...

    def reset(self) -> None:
        """Forget the warm start."""
        ...


@dataclass(frozen=True)
class QpStructure:
    """The fixed parts of the QP every backend is set up with.

    Attributes:
        H: (n_v, n_v) scipy CSC, the constant Hessian.
        J_pattern: (n_g, n_v) scipy CSC with sorted indices, J's sparsity; J's values
            are passed in its ``data`` order.
        stages: for HPIPM, the stage structure {N, nx, nu, ng} of the variables, or None.
    """

    H: sp.csc_matrix
    J_pattern: sp.csc_matrix
    stages: dict | None = None

    @property
    def n_v(self) -> int:
        return int(self.H.shape[0])

    @property
    def n_g(self) -> int:
        return int(self.J_pattern.shape[0])


class OsqpBackend:
    """OSQP, set up once (at the first solve) and warm-started.

    Args:
        structure: the QP's fixed parts.
        settings: OSQP settings overriding :data:`OSQP_SETTINGS` (eps_abs, max_iter...).
    """

    name = "osqp"

    def __init__(self, structure: QpStructure, settings: dict | None = None) -> None:
        self.structure = structure
        self.settings = {**OSQP_SETTINGS, **(settings or {})}
        J = structure.J_pattern
        n_v = structure.n_v
        # A = [J; I] with fixed sparsity; where J's and I's values sit in A.data.
        J_tag = J.copy()
        J_tag.data = np.arange(1, J.nnz + 1, dtype=float)
        A_tag = sp.vstack([J_tag, sp.diags(-np.arange(1, n_v + 1, dtype=float))], format="csc")
        A_tag.sort_indices()
        tags = A_tag.data.astype(int)
        self._J_pos = np.empty(J.nnz, int)
        self._J_pos[tags[tags > 0] - 1] = np.flatnonzero(tags > 0)
        I_pos = np.empty(n_v, int)
        I_pos[-tags[tags < 0] - 1] = np.flatnonzero(tags < 0)
        self._Ax = np.zeros(A_tag.nnz)
        self._Ax[I_pos] = 1.0
        self._A = A_tag
        self._P = sp.triu(structure.H, format="csc")
        self._solver: osqp.OSQP | None = None

    def reset(self) -> None:
        self._solver = None

    def solve(self, q: np.ndarray, J_values: np.ndarray, lo: np.ndarray,
              hi: np.ndarray) -> QpSolution:
        self._Ax[self._J_pos] = J_values
        if self._solver is None:
            self._A.data[:] = self._Ax
            self._solver = osqp.OSQP()
            self._solver.setup(self._P, q, self._A.copy(), lo, hi, **self.settings)
        else:
            self._solver.update(q=q, l=lo, u=hi, Ax=self._Ax)
        res = self._solver.solve(raise_error=False)  # a failure is a status here
        S = osqp.SolverStatus
        # Solved (or solved inaccurate), or stopped at the iteration limit with an
        # iterate whose constraint residual is small: ADMM's iterates converge slowly in
        # the tail, and discarding a near-feasible one starts a spiral of ramp-downs and
        # worse linearisations (measured on K1).
        ok = res.x is not None and (
            res.info.status_val in (S.OSQP_SOLVED, S.OSQP_SOLVED_INACCURATE)
            or (res.info.status_val == S.OSQP_MAX_ITER_REACHED
                and res.info.prim_res < MAX_ACCEPTED_RESIDUAL)
        )
        dv = np.asarray(res.x, float) if ok else np.zeros(self.structure.n_v)
        return QpSolution(dv, str(res.info.status), bool(ok), int(res.info.iter))


class HpipmBackend:
    """CasADi's HPIPM interface (Riccati recursion over the stages); needs
    ``structure.stages``."""

    name = "hpipm"

    def __init__(self, structure: QpStructure) -> None:
        if structure.stages is None:
            raise ConfigError("the HPIPM backend needs the QP's stage structure")
        self.structure = structure
        H = structure.H.tocoo()
        self._H = ca.DM(ca.Sparsity.triplet(*H.shape, H.row.tolist(), H.col.tolist()),
                        H.data)
        J = structure.J_pattern
        self._J_sparsity = ca.Sparsity(*J.shape, J.indptr.tolist(), J.indices.tolist())
        self._solver = ca.conic(
            "rti_qp", "hpipm", {"h": self._H.sparsity(), "a": self._J_sparsity},
            {**structure.stages, "error_on_fail": False,
             "hpipm": {"res_g_max": 1e-6, "res_b_max": 1e-8, "res_d_max": 1e-8,
                       "res_m_max": 1e-8, "iter_max": 100}},
        )

    def reset(self) -> None:
        """HPIPM keeps no warm start here."""

    def solve(self, q: np.ndarray, J_values: np.ndarray, lo: np.ndarray,
              hi: np.ndarray) -> QpSolution:
        n_g = self.structure.n_g
        res = self._solver(h=self._H, g=q, a=ca.DM(self._J_sparsity, J_values),
                           lba=lo[:n_g], uba=hi[:n_g], lbx=lo[n_g:], ubx=hi[n_g:])
        stats = self._solver.stats()
        dv = np.asarray(res["x"], float).ravel()
        return QpSolution(dv, str(stats.get("return_status", "")),
                          bool(stats.get("success", False)), int(stats.get("iter_count", 0)))


class QpsolversBackend:
    """A solver of the ``qpsolvers`` package by name; no state between calls.

    The rows of J are the equalities of the step's QP (lo == hi there, which
    :class:`~emsmpc.ocp.qp.rti_qp.RtiQp` checks), passed as ``A x = b``; the variable
    bounds as lb, ub.
    """

    def __init__(self, structure: QpStructure, solver: str) -> None:
        import qpsolvers

        check_qp_name(solver)
        self.structure = structure
        self.name = solver
        self._qpsolvers = qpsolvers

    def reset(self) -> None:
        """Nothing to forget."""

    def solve(self, q: np.ndarray, J_values: np.ndarray, lo: np.ndarray,
              hi: np.ndarray) -> QpSolution:
        pat = self.structure.J_pattern
        n_g = self.structure.n_g
        J = sp.csc_matrix((J_values, pat.indices, pat.indptr), shape=pat.shape)
        dv = self._qpsolvers.solve_qp(self.structure.H, q, A=J, b=hi[:n_g], lb=lo[n_g:],
                                      ub=hi[n_g:], solver=self.name)
        if dv is None:
            return QpSolution(np.zeros(self.structure.n_v), "failed", False)
        return QpSolution(np.asarray(dv, float), "solved", True)


def qp_backend_names() -> list[str]:
    """The QP solver names a receding-horizon QP accepts on this machine."""
    import qpsolvers

    own = ["daqp", "osqp", "hpipm"]
    return [*own, *sorted(s for s in qpsolvers.available_solvers if s not in own)]


def check_qp_name(qp: object) -> str:
    """``qp`` if it names an available backend, else ConfigError listing them."""
    names = qp_backend_names()
    if qp not in names:
        raise ConfigError(f"qp must be 'daqp', 'osqp', 'hpipm' or one of the installed "
                          f"qpsolvers backends {names[3:]}, got {qp!r}")
    return str(qp)


__all__ = [
    "DEFAULT_QP",
    "MAX_ACCEPTED_RESIDUAL",
    "OSQP_SETTINGS",
    "HpipmBackend",
    "OsqpBackend",
    "QpBackend",
    "QpSolution",
    "QpStructure",
    "QpsolversBackend",
    "check_qp_name",
    "qp_backend_names",
]
