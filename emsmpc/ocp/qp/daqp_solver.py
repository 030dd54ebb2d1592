"""DAQP on the dense QP in the controls, set up in the preparation phase.

DAQP (Arnström, Bemporad, Axehill, IEEE TAC 2022) is a dual active-set solver for dense
QPs. Its set-up factors the Hessian and scales the constraints by the factor; a solve
with a new linear term and new bounds then reuses both and starts from the last active
set. :class:`DaqpDense` splits those two halves across RTI's phases: :meth:`load` (the
linearisation's Hc and Gamma_a, :mod:`~emsmpc.ocp.qp.dense`) runs before the measurement,
:meth:`solve` (the linear term and the bounds the measurement moved) after it.

The activation rows are soft constraints (DAQP's quadratic penalty, weight 1e6 on the
violation): a linearised activation can cross 0 where the nonlinear one cannot (the
time constant switches at r = a), and with reciprocal bounds forcing a group's r to 0
such QPs were infeasible, 1 % of K1's samples fell back and the knee's RMSE rose from
0.53 to 0.70 deg; soft, no sample falls back and the RMSE is OSQP's (0.53 deg), whose
tolerance of 1e-3 had absorbed the same infeasibility.

Measured on L5's QP (250 controls, 260 activation rows; 150 QPs of a closed loop, 2
cores): DAQP's own set-up with a new Hc and Gamma_a took 5.6-10 ms, the least-distance
form by LAPACK and BLAS plus DAQP's set-up on it about 2 ms; a warm-started solve 0.7
ms from the active set of the previous QP, about 1.3 ms (24 iterations, median) from
the one solved at the predicted state: the disturbance estimate's change between the
phases moves the active set the most (18 iterations when only it changes, 12 when only
the state does).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla
from threadpoolctl import ThreadpoolController

from emsmpc.ocp.qp.backends import QpSolution
from emsmpc.ocp.qp.dense import DenseQp

#: DAQP's constraint type of a soft row.
SOFT = 8

#: DAQP's value for an absent bound.
INFINITY = 1e30

#: DAQP settings: its defaults, with more iterations allowed (a cold start on L5 took up
#: to 120) and without the proximal term, since Hc is positive definite (the controls'
#: own weights). The soft rows' rho (penalty 1/rho on the violation) and the pivot
#: tolerance are DAQP 0.11's defaults, stated because older releases differ (the C step,
#: :mod:`emsmpc.embedded`, sets the same in the C library of the casadi wheel).
DAQP_SETTINGS: dict[str, float] = {"iter_limit": 2000, "eps_prox": 0.0, "rho_soft": 1e-6,
                                   "pivot_tol": 1e-8}


_BLAS: list[ThreadpoolController] = []


def one_blas_thread() -> Any:
    """A context in which BLAS and LAPACK run on one thread. On matrices of a few
    hundred rows OpenBLAS's threads cost more than they give: L5's 250 x 250 Cholesky
    took 0.5 ms on one thread and 1.2-13 ms on two (2-core machine, in the loop); and a
    real-time loop should not wake threads on the other core. About 30 us to enter."""
    if not _BLAS:  # inspecting the loaded libraries takes milliseconds: once
        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


class DaqpDense:
    """One DAQP workspace for a dense QP of a fixed size, reused every sample.

    DAQP works on the least-distance form of a QP: with Hc = R' R (Cholesky), y = R du
    turns the cost into 1/2 |y|^2 + (R^-T f)' y and every constraint row c into c R^-1
    (the controls' bounds become the rows of R^-1). DAQP computes that form itself in
    plain loops at every set-up (10 ms on L5's 250 controls); here it is computed with
    LAPACK and BLAS (Cholesky, triangular inverse, triangular product: about 1.5 ms)
    and DAQP is given the identity as Hessian, whose set-up is cheap.

    Args:
        settings: DAQP settings overriding :data:`DAQP_SETTINGS`.
    """

    name = "daqp"

    def __init__(self, settings: dict | None = None) -> None:
        import daqp

        self._daqp = daqp
        self.settings = {**DAQP_SETTINGS, **(settings or {})}
        self._model = None
        self._model_shape: tuple[int, int] | None = None
        self._R_inv: np.ndarray | None = None
        self.loaded: DenseQp | None = None

    def reset(self) -> None:
        """Forget the workspace and its active set."""
        self._model = None
        self.loaded = None

    def load(self, qp: DenseQp) -> None:
        """Factor qp's Hessian, form its least-distance constraint rows and give them,
        with qp's linear term and bounds, to the workspace (the preparation phase).
        Raises numpy's LinAlgError when Hc is not positive definite."""
        try:
            R = sla.cholesky(qp.H_upper, lower=False, check_finite=False)
        except sla.LinAlgError as exc:
            raise np.linalg.LinAlgError(f"dense QP Hessian not positive definite: {exc}") \
                from None
        R_inv, info = sla.lapack.dtrtri(R, lower=0)
        if info != 0:
            raise np.linalg.LinAlgError("dense QP Hessian singular")
        rows = np.vstack([R_inv, sla.blas.dtrmm(1.0, R_inv, qp.A, side=1)])
        n = qp.n
        self._bu = np.empty(rows.shape[0])
        self._bl = np.empty(rows.shape[0])
        bu, bl = self._bounds(qp.lu, qp.hu, qp.la, qp.ha, n)
        f = R_inv.T @ qp.f
        if self._model is None or self._model_shape != rows.shape:
            self._model = self._daqp.Model()
            self._model.settings = self.settings
            self._model_shape = rows.shape
            # The controls' bounds are hard; the activation rows soft (module docstring).
            sense = np.concatenate([np.zeros(n, np.int32),
                                    np.full(rows.shape[0] - n, SOFT, np.int32)])
            flag, _ = self._model.setup(np.eye(rows.shape[1]), f, rows, bu, bl, sense)
        else:
            flag = self._model.update(f=f, A=rows, bupper=bu, blower=bl)
        if flag < 0:
            self.reset()
            raise np.linalg.LinAlgError(f"DAQP set-up failed (exit flag {flag})")
        self._R_inv = R_inv
        self.loaded = qp

    def _bounds(self, lu: np.ndarray, hu: np.ndarray, la: np.ndarray, ha: np.ndarray,
                n: int) -> tuple[np.ndarray, np.ndarray]:
        """The workspace's upper and lower bounds [du; Gamma_a du], in its buffers."""
        bu, bl = self._bu, self._bl
        np.clip(hu, -INFINITY, INFINITY, out=bu[:n])
        np.clip(ha, -INFINITY, INFINITY, out=bu[n:])
        np.clip(lu, -INFINITY, INFINITY, out=bl[:n])
        np.clip(la, -INFINITY, INFINITY, out=bl[n:])
        return bu, bl

    def solve(self, f: np.ndarray | None = None, lu: np.ndarray | None = None,
              hu: np.ndarray | None = None, la: np.ndarray | None = None,
              ha: np.ndarray | None = None) -> QpSolution:
        """Solve the loaded QP with the linear term f (n,) and bounds on du (n,) and on
        Gamma_a du (m,) given here (the loaded ones where None), warm-started from the
        last active set."""
        qp = self.loaded
        if qp is None or self._model is None or self._R_inv is None:
            raise RuntimeError("load() a QP first")
        R_inv = self._R_inv
        n = qp.n
        if f is not None or lu is not None or hu is not None or la is not None or ha is not None:
            bu, bl = self._bounds(qp.lu if lu is None else lu, qp.hu if hu is None else hu,
                                  qp.la if la is None else la, qp.ha if ha is None else ha, n)
            self._model.update(f=R_inv.T @ (qp.f if f is None else f), bupper=bu, blower=bl)
        y, _, flag, info = self._model.solve()
        ok = flag > 0 and y is not None
        du = R_inv @ np.asarray(y, float) if ok else np.zeros(n)
        return QpSolution(du, _STATUS.get(int(flag), f"exit flag {int(flag)}"), bool(ok),
                          int(info.get("iterations", 0)))


_STATUS = {1: "solved", 2: "solved (soft constraints)", -1: "infeasible",
           -2: "cycling", -3: "unbounded", -4: "iteration limit", -5: "non convex",
           -6: "overdetermined initial active set"}

__all__ = ["DAQP_SETTINGS", "INFINITY", "DaqpDense", "one_blas_thread"]
