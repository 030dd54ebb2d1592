"""The QP of one receding-horizon step: linearise at (w, P), condense, solve.

The horizon NLP of a transcription has a quadratic cost, so its Hessian is exact,
constant and is the Gauss-Newton Hessian. :class:`RtiQp` is built once per
transcription; each :meth:`RtiQp.step` at a linearisation point w and parameters P

* (preparation, needs no new measurement) evaluates every interval's dynamics and their
  Jacobian (one interval's Function, compiled to C and mapped over the horizon:
  :mod:`emsmpc.ocp.qp.linearisation`) and the cost gradient (affine in w and P); for
  collocation, eliminates the collocation states interval by interval
  (:mod:`emsmpc.ocp.qp.condensing`), which leaves the QP of a multiple-shooting problem;
* (feedback) solves the QP with a backend (:mod:`emsmpc.ocp.qp.backends`) and returns
  the step dw of the full decision vector.

With qp="daqp" (the default) the preparation goes further: the QP is condensed onto the
controls (:mod:`emsmpc.ocp.qp.dense`), factored for DAQP and solved once at the
predicted state (:mod:`emsmpc.ocp.qp.daqp_solver`); the feedback only moves its linear
term and bounds and continues from that active set.

The new state estimate enters only the initial-state rows x_0 - x0, which are linear in
x0, so linearising before or after the measurement gives the same QP: :meth:`RtiQp.prepare`
runs before the measurement (the real RTI split: after the previous command went out),
:meth:`RtiQp.feedback` patches those rows with the new x0 and solves.

QP: min 1/2 dv' H dv + grad' dv  s.t.  lbg - g <= J dv <= ubg - g,  lbw - w <= dv <= ubw - w,
over the kept variables v (all of w but the collocation states, when condensed).

Bounds the QP leaves out: the range of motion on q. In a full-step linearised QP they
make it infeasible whenever the linear prediction crosses them for every u (measured on
K1 from a cold start); a controller enforces the RoM instead (the reference check before
a run, the NMPC's hard bounds, and the safety layer's RoM guard on every output). An
SQP iterated to convergence from a warm start keeps them (``rom_bounds=True``,
:mod:`~emsmpc.ocp.qp.sqp`).
Activation bounds stay: without them the tangent of the recruitment curve lets the
prediction use negative activation (measured: RMSE 7 deg instead of ~1).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from emsmpc.errors import ConfigError, parse_choice
from emsmpc.ocp.qp.backends import (
    DEFAULT_QP,
    HpipmBackend,
    OsqpBackend,
    QpBackend,
    QpsolversBackend,
    QpStructure,
    check_qp_name,
)
from emsmpc.ocp.qp.condensing import StageCondenser
from emsmpc.ocp.qp.daqp_solver import DaqpDense, one_blas_thread
from emsmpc.ocp.qp.dense import ControlCondenser, DenseQp
from emsmpc.ocp.qp.linearisation import Linearisation, StageLinearisation
from emsmpc.ocp.transcription import Transcription


@dataclass(frozen=True, eq=False)
class PreparedQp:
    """The preparation phase's result (:meth:`RtiQp.prepare`): the linearisation point
    w, the QP's constraint values g, Jacobian values, gradient and condensing blocks M
    there, the x0 they were computed with, and the time it took (s)."""

    w: np.ndarray
    g: np.ndarray
    J_values: np.ndarray
    q: np.ndarray
    M: np.ndarray | None
    x0: np.ndarray
    prep_time_s: float
    p: np.ndarray | None = None  # the model parameters the linearisation used
    gap_sensitivity: np.ndarray | None = None  # (N, nx, np) d gaps / dp (stage route)
    dense: DenseQp | None = None  # qp="daqp": the QP condensed onto the controls


def csc(M: ca.DM) -> sp.csc_matrix:
    """A CasADi DM as a scipy CSC matrix with the same sparsity."""
    spars = M.sparsity()
    return sp.csc_matrix(
        (np.asarray(M.nonzeros(), float), np.asarray(spars.row()), np.asarray(spars.colind())),
        shape=spars.shape,
    )


@dataclass(frozen=True)
class QpStep:
    """What one :meth:`RtiQp.step` produced.

    Attributes:
        dw: (n_w,) the step of the full decision vector (zeros when not ``success``).
        success: the QP solved (or stopped near-feasible, OSQP) and dw is finite.
        status: the backend's status text (or why the QP was not solved).
        finite: False when the linearisation itself was not finite (NaN, inf, an
            inverted bound or a singular collocation block): no QP was solved, and a
            controller should restart its linearisation point.
        iterations: the backend's iterations.
        prep_time_s, feedback_time_s: s, linearisation and QP solve.
    """

    dw: np.ndarray
    success: bool
    status: str
    finite: bool = True
    iterations: int = 0
    prep_time_s: float = 0.0
    feedback_time_s: float = 0.0


class RtiQp:
    """The Gauss-Newton QP of a transcription's horizon NLP, built once.

    Args:
        tr: the transcription (receding-horizon: not periodic).
        qp: the backend: "daqp" (default: the QP condensed onto the controls, DAQP set up
            in :meth:`prepare`), "osqp" (the stage-structured QP, set up once and
            warm-started), "hpipm" (multiple shooting only) or a qpsolvers solver name
            (:func:`~emsmpc.ocp.qp.backends.qp_backend_names`).
        condense: eliminate collocation states before the QP; False keeps the full QP,
            linearised over the whole horizon.
        linearisation: see :class:`~emsmpc.ocp.qp.linearisation.Linearisation`.
        osqp_settings: OSQP settings overriding the measured defaults (qp="osqp").
        rom_bounds: keep the range of motion on q_1..N as QP rows (off for RTI, see the
            module docstring; on for an SQP iterated to convergence from a warm start,
            :mod:`~emsmpc.ocp.qp.sqp`).

    Attributes:
        kept: (n_v,) positions in w of the QP's variables.
        linearisation: the route used (HORIZON whenever ``condense`` is False).
        linearisation_status: how the stage Jacobian runs: "compiled" (built now),
            "cached", the reason it runs in CasADi's VM, or "vm"/"horizon" as asked.
        compile_time_s: s spent in the C compiler while building (0 when cached).
        compile_fell_back: generated C was asked for but the linearisation runs in
            CasADi's VM (no compiler, a failed compile, ``EMSMPC_NO_COMPILE``).
        backend: the QP solver object.
    """

    def __init__(
        self,
        tr: Transcription,
        qp: str = DEFAULT_QP,
        *,
        condense: bool = True,
        linearisation: Linearisation | str = Linearisation.COMPILED,
        osqp_settings: dict | None = None,
        rom_bounds: bool = False,
    ) -> None:
        check_qp_name(qp)
        linearisation = parse_choice(Linearisation, linearisation, "linearisation")
        if qp == "daqp" and not condense:
            raise ConfigError("qp='daqp' solves the QP condensed onto the controls; "
                              "it needs condense=True")
        if qp == "hpipm" and tr.xc_idx is not None and condense:
            # Measured on L5 (3 s closed loop): 44 of 150 condensed collocation QPs failed
            # in CasADi's HPIPM interface where OSQP solves them, and a solve took 1.3 ms
            # per interior-point iteration (17 ms median); not offered.
            raise ConfigError("qp='hpipm' is for multiple-shooting transcriptions; "
                              "use qp='osqp' with collocation")
        if not np.array_equal(tr.lbg, tr.ubg):
            raise ConfigError("the receding-horizon QP expects equality constraints only")
        self.tr = tr
        self.condensed = condense
        self.linearisation = Linearisation.HORIZON if not condense else linearisation
        w, P = tr.nlp["x"], tr.nlp["p"]
        f, g = tr.nlp["f"], tr.nlp["g"]
        lin = ca.Function("rti_linearise", [w, P],
                          [g, ca.jacobian(g, w), ca.gradient(f, w)], ["w", "P"],
                          ["g", "J", "grad"])
        horizon = self.linearisation is Linearisation.HORIZON
        # The whole-horizon Function: the hot path only for HORIZON (then expanded to SX,
        # measured 2.4x faster than MX on L5); otherwise used once, here.
        self._lin = lin.expand() if horizon else lin
        H = ca.Function("H", [w, P], [ca.hessian(f, w)[0]]).expand()
        n_w, n_p = tr.n_w, P.shape[0]
        H_full = csc(H(np.zeros(n_w), np.zeros(n_p)))  # constant: quadratic cost
        J_sp = self._lin.sparsity_out("J")
        colind = np.asarray(J_sp.colind())
        self._stage_lin: StageLinearisation | None = None
        self.linearisation_status = self.linearisation.value
        self.compile_time_s = 0.0
        self.compile_fell_back = False
        if condense:
            cols = np.repeat(np.arange(n_w), np.diff(colind))  # CasADi's nonzeros are CSC
            self._condenser: StageCondenser | None = StageCondenser(
                tr, np.asarray(J_sp.row()), cols)
            J_pattern = self._condenser.sparsity
            self.kept, self._rows = self._condenser.kept, self._condenser.rows
            if tr.xc_idx is not None and np.any(H_full[tr.xc_idx.ravel()].data != 0):
                raise ConfigError("the cost must not depend on the collocation states")
            if not horizon:
                self._stage_lin = StageLinearisation(tr, self.linearisation)
                self.linearisation_status = self._stage_lin.status
                self.compile_time_s = self._stage_lin.compile_time_s
                self.compile_fell_back = (self.linearisation is Linearisation.COMPILED
                                          and not self._stage_lin.is_compiled)
                self._setup_stage_route(H_full)
        else:
            self._condenser = None
            J_pattern = sp.csc_matrix((np.ones(J_sp.nnz()), np.asarray(J_sp.row()), colind),
                                      shape=J_sp.shape)
            self.kept, self._rows = np.arange(n_w), np.arange(J_sp.size1())
        J_pattern.sort_indices()
        self._J_pattern = J_pattern
        H_kept = H_full[self.kept][:, self.kept].tocsc()
        self.n_v, self.n_g = int(self.kept.size), int(J_pattern.shape[0])
        self._lbg, self._ubg = tr.lbg[self._rows], tr.ubg[self._rows]
        # Where the rows x_0 - x0 sit in the QP's g (the kept rows are sorted).
        self._init_rows = np.searchsorted(self._rows, tr.g_init_idx[: tr.problem.model.nx])
        assert np.array_equal(self._rows[self._init_rows], tr.g_init_idx[: tr.problem.model.nx])
        lbw, ubw = tr.lbw.copy(), tr.ubw.copy()
        m = tr.problem.model
        if not rom_bounds:
            lbw[tr.x_idx[: m.nq]], ubw[tr.x_idx[: m.nq]] = -np.inf, np.inf  # no RoM rows
        if tr.xc_idx is not None:
            for j in range(tr.xc_idx.shape[0] // m.nx):
                rows = tr.xc_idx[j * m.nx : j * m.nx + m.nq]
                lbw[rows], ubw[rows] = -np.inf, np.inf
        self._lbw, self._ubw = lbw[self.kept], ubw[self.kept]
        # Where each stage control u_k sits among the kept variables, (nu, N).
        self._u_pos = np.searchsorted(self.kept, tr.u_idx)
        assert np.array_equal(self.kept[self._u_pos], tr.u_idx)
        # Where each stage state x_k sits among the kept variables, (nx, N+1).
        self._x_pos = np.searchsorted(self.kept, tr.x_idx)
        assert np.array_equal(self.kept[self._x_pos], tr.x_idx)
        structure = QpStructure(H_kept, J_pattern, self._stage_structure() if qp == "hpipm"
                                else None)
        self.structure = structure
        self.backend: QpBackend | DaqpDense
        self._dense: ControlCondenser | None = None
        if qp == "daqp":
            cond = self._condenser
            self._dense = ControlCondenser(
                H_kept, J_pattern, self._x_pos, np.searchsorted(self.kept, tr.v_idx),
                self._u_pos, cond.init_rows_c, cond.gap_rows_c, cond.rate_rows_c,
                self._lbw, self._ubw)
            self.backend = DaqpDense()
        elif qp == "osqp":
            self.backend = OsqpBackend(structure, osqp_settings)
        elif qp == "hpipm":
            self.backend = HpipmBackend(structure)
        else:
            self.backend = QpsolversBackend(structure, qp)

    # -- construction ------------------------------------------------------------------

    def _setup_stage_route(self, H_full: sp.csc_matrix) -> None:
        """Constants of the stage-block route: the cost gradient is affine in (w, P)
        (quadratic cost), grad = H w + G P + c; the kept rows' constant Jacobian entries
        from the whole-horizon Jacobian, checked equal at two points."""
        tr = self.tr
        w, P = tr.nlp["x"], tr.nlp["p"]
        grad = ca.gradient(tr.nlp["f"], w)
        GP = ca.Function("GP", [w, P], [ca.jacobian(grad, P), grad]).expand()
        n_w, n_p = tr.n_w, P.shape[0]
        G, c0 = GP(np.zeros(n_w), np.zeros(n_p))
        kept = self.kept
        self._grad_H = H_full[kept].tocsr()
        self._grad_G = csc(G)[kept].tocsr()
        self._grad_c = np.asarray(c0, float).ravel()[kept]
        rng = np.random.default_rng(0)
        values = []
        for _ in range(2):
            wr = np.clip(rng.uniform(-1, 1, n_w), tr.lbw, tr.ubw)
            Pr = rng.uniform(-1, 1, n_p)
            values.append(self._condenser.direct_values(self._lin(wr, Pr)[1].nonzeros()))
        if not np.array_equal(values[0], values[1]):
            raise ConfigError("the gap, rate and initial-state rows must be affine in w "
                              "for the stage-block linearisation; use linearisation='horizon'")
        self._condenser.set_constants(values[0])

    def _stage_structure(self) -> dict:
        """HPIPM's stage structure of the QP's variables: per stage the state (x_k, v_k),
        the control u_k (and, uncondensed, the collocation states)."""
        tr = self.tr
        st = tr.stages
        if self.condensed:
            m = tr.problem.model
            ns, nu = m.nx + m.nu, m.nu
            return {"N": tr.N, "nx": [ns] * (tr.N + 1), "nu": [nu] * tr.N + [0],
                    "ng": [ns] + [0] * (tr.N - 1) + [st["ng"][-1]]}
        return {"N": st["N"], "nx": st["nx"], "nu": st["nu"], "ng": st["ng"]}

    # -- the step ----------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the backend's warm start."""
        self.backend.reset()

    def linearise(
        self, w: np.ndarray, P: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(g (n_g,), J's values in CSC order, grad (n_v,), M) at w (n_w,), P: the QP's
        constraint values, Jacobian and gradient on the kept variables; M the condensing
        blocks (None uncondensed). Non-finite entries (a singular collocation block)
        come back as NaN."""
        return self._linearise(w, P)[:4]

    def _linearise(self, w: np.ndarray, P: np.ndarray) -> tuple:
        """:meth:`linearise`'s four, and the gap rows' sensitivity to the model
        parameters (N, nx, np) on the stage route (else None)."""
        M = S = None
        if self._stage_lin is not None:
            blocks = self._stage_lin(w, P)
            q = self._grad_H @ w + self._grad_G @ P + self._grad_c
            try:
                g, J_values, M, S = self._condenser.condense_stages(
                    w, P, *blocks, *self._stage_lin.parameter_jacobians())
            except np.linalg.LinAlgError:
                g = np.full(self.n_g, np.nan)
                J_values = np.full(self._J_pattern.nnz, np.nan)
        else:
            g, J, grad = self._lin(w, P)
            g = np.asarray(g, float).ravel()
            J_values = np.asarray(J.nonzeros(), float)
            q = np.asarray(grad, float).ravel()[self.kept]
            if self._condenser is not None:
                try:
                    g, J_values, M = self._condenser.condense(g, J_values)
                except np.linalg.LinAlgError:
                    J_values = np.full(self._J_pattern.nnz, np.nan)
        return g, J_values, q, M, S

    def prepare(self, w: np.ndarray, P: np.ndarray, *, presolve: bool = True) -> PreparedQp:
        """The preparation phase: linearise and condense at w (n_w,) for P, before the
        measurement (P's x0 may be a placeholder: :meth:`feedback` replaces it). With
        qp="daqp" and ``presolve``, the QP is also solved at P's x0, so that the
        feedback starts from that active set (RTI: P's x0 is the predicted state; an SQP
        iterating at the same x0 skips it and starts from its last active set)."""
        t0 = time.perf_counter()
        g, J_values, q, M, S = self._linearise(w, P)
        x0 = np.asarray(P[self.tr.p_layout["x0"]], float).copy()
        p = np.asarray(P[self.tr.p_layout["p"]], float).copy()
        dense = None
        if self._dense is not None and _finite(g, J_values, q):
            # The dense QP and the solver's factorisations, before the measurement.
            try:
                with one_blas_thread():
                    dense = self._dense.condense(g, J_values, q, w[self.kept], S)
                    if not _finite(dense.H_upper, dense.f, dense.A):
                        raise np.linalg.LinAlgError("dense QP not finite")
                    self.backend.load(dense)
                    if presolve:
                        self.backend.solve()
            except np.linalg.LinAlgError:
                dense = None
                g = np.full_like(g, np.nan)
        return PreparedQp(w.copy(), g, J_values, q, M, x0, time.perf_counter() - t0, p, S,
                          dense)

    def feedback(self, prepared: PreparedQp, x0: np.ndarray,
                 p: np.ndarray | None = None, u_upper: np.ndarray | None = None,
                 x_gradient: np.ndarray | None = None) -> QpStep:
        """The feedback phase: the prepared QP with the initial state x0 (nx,) (only the
        initial-state rows x_0 - x0 change, linearly) and, when given, the model
        parameters p (np,) that arrived since the preparation (the disturbance estimate:
        the gap rows move by their sensitivity times the change, to first order),
        solved. ``u_upper`` (nu, N), when given, lowers the stage controls' upper bounds
        for this QP only (the lower of it and the transcription's); a bound below a
        control's lower bound is raised to it. ``x_gradient`` (nx, N+1), when given, is
        added to the cost gradient on the stage states x_k for this QP only (a linear
        cost term; the Hessian and the backend's matrices are unchanged)."""
        t0 = time.perf_counter()
        ubw = self._ubw
        if u_upper is not None:
            ubw = ubw.copy()
            pos = self._u_pos.ravel()
            ubw[pos] = np.maximum(np.minimum(ubw[pos], np.asarray(u_upper, float).ravel()),
                                  self._lbw[pos])
        if self._dense is not None:
            return self._feedback_dense(prepared, x0, p, ubw, x_gradient, t0)
        g = prepared.g.copy()
        g[self._init_rows] += prepared.x0 - np.asarray(x0, float)
        if p is not None and prepared.gap_sensitivity is not None:
            dp = np.asarray(p, float) - prepared.p
            if np.any(dp != 0.0):
                g[self._condenser.gap_rows_c] += np.einsum(
                    "kij,j->ki", prepared.gap_sensitivity, dp)
        w_v = prepared.w[self.kept]
        lo = np.concatenate([self._lbg - g, self._lbw - w_v])
        hi = np.concatenate([self._ubg - g, ubw - w_v])
        J_values, q, M = prepared.J_values, prepared.q, prepared.M
        if x_gradient is not None:
            q = q.copy()
            q[self._x_pos.ravel()] += np.asarray(x_gradient, float).ravel()
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(J_values))
                and np.all(np.isfinite(q)) and np.all(lo <= hi)):
            # OSQP would reject the update and silently solve its previous QP.
            return QpStep(np.zeros(self.tr.n_w), False, "linearisation not finite",
                          finite=False, prep_time_s=prepared.prep_time_s)
        sol = self.backend.solve(q, J_values, lo, hi)
        ok = sol.ok and bool(np.all(np.isfinite(sol.dv)))
        dw = np.zeros(self.tr.n_w)
        if ok:
            dw[self.kept] = sol.dv
            if M is not None and M.shape[1]:
                cond = self._condenser
                dw[cond.z_cols] = cond.collocation_step(M, dw[cond.xu_cols])
        return QpStep(dw, ok, sol.status, True, sol.iterations, prepared.prep_time_s,
                      time.perf_counter() - t0)

    def _feedback_dense(self, prepared: PreparedQp, x0: np.ndarray, p: np.ndarray | None,
                        ubw: np.ndarray, x_gradient: np.ndarray | None, t0: float) -> QpStep:
        """:meth:`feedback` for qp="daqp": the prepared dense QP's linear term and
        bounds moved by the new x0, p, control bounds and state gradient; DAQP's
        factorisations are the preparation's."""
        qp = prepared.dense
        if qp is None:
            return QpStep(np.zeros(self.tr.n_w), False, "linearisation not finite",
                          finite=False, prep_time_s=prepared.prep_time_s)
        if self.backend.loaded is not qp:  # another QP was prepared since
            self.backend.load(qp)
        d_x0 = np.asarray(x0, float) - prepared.x0
        f = qp.f + qp.f_x0 @ d_x0
        shift = qp.a_x0 @ d_x0
        d_p = None
        if p is not None and qp.f_p is not None:
            d_p = np.asarray(p, float) - prepared.p
            f += qp.f_p @ d_p
            shift += qp.a_p @ d_p
        if x_gradient is not None:
            # A linear cost on x_1..N: through dX = Gamma du + ... (x_0 is fixed).
            f = f + qp.Gamma.T @ np.asarray(x_gradient, float)[:, 1:].T.ravel()
        cols = self._dense.u_cols
        hu = ubw[cols] - prepared.w[self.kept][cols]
        sol = self.backend.solve(f, qp.lu, hu, qp.la - shift, qp.ha - shift)
        ok = sol.ok and bool(np.all(np.isfinite(sol.dv)))
        dw = np.zeros(self.tr.n_w)
        if ok:
            dw[self.kept] = self._dense.expand(qp, sol.dv, d_x0, d_p)
            M = prepared.M
            if M is not None and M.shape[1]:
                cond = self._condenser
                dw[cond.z_cols] = cond.collocation_step(M, dw[cond.xu_cols])
        return QpStep(dw, ok, sol.status, True, sol.iterations, prepared.prep_time_s,
                      time.perf_counter() - t0)

    def step(self, w: np.ndarray, P: np.ndarray) -> QpStep:
        """Linearise at w (n_w,) for parameters P and solve the QP (module docstring):
        :meth:`prepare` then :meth:`feedback` with P's own x0."""
        return self.feedback(self.prepare(w, P), P[self.tr.p_layout["x0"]])


def _finite(*arrays: np.ndarray) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


__all__ = ["PreparedQp", "QpStep", "RtiQp", "csc"]
