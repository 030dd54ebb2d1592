"""Real-time iteration: one Gauss-Newton SQP step per sample, QP solved by OSQP.

The horizon NLP (the same transcription as NMPC, planned in the recruited fraction r,
see :func:`~emsmpc.controllers.receding.planning_problem`) has a quadratic cost, so its
Hessian is exact, constant and is the Gauss-Newton Hessian. Each sample:

* preparation (needs no new measurement): shift the previous solution by one stage,
  evaluate every interval's dynamics and their Jacobian there (one interval's Function,
  compiled to C and mapped over the horizon: :mod:`emsmpc.controllers.linearisation`)
  and the cost gradient (affine in w and the parameters); for collocation, eliminate
  the collocation states interval by interval (:mod:`emsmpc.controllers.condensing`),
  which leaves the QP of a multiple-shooting problem; write the values into the QP
  matrix (fixed sparsity);
* feedback: solve the QP with OSQP (set up once, warm-started) and apply u_0 of the
  new iterate. The new state estimate enters only the initial-state rows x_0 - x0,
  which are linear in x0, so linearising before or after the measurement gives the
  same QP; the reported split times the linearisation (preparation) and the QP
  (feedback).

QP: min 1/2 dw' H dw + grad' dw  s.t.  lbg - g <= J dw <= ubg - g,  lbw - w <= dw <= ubw - w,
passed to OSQP as A = [J; I] (the identity rows carry the variable bounds). Other QP
solvers: ``qp="hpipm"`` (CasADi's interface with the stage structure; multiple shooting
only) or a qpsolvers backend by name (``"proxqp"``, ``"daqp"``, ``"piqp"`` ...), one call
per sample with the same matrices (qpsolvers keeps no state between calls).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from emsmpc.controllers.condensing import StageCondenser
from emsmpc.controllers.linearisation import StageLinearisation
from emsmpc.controllers.receding import Plan, RecedingHorizonController, planning_problem
from emsmpc.errors import ConfigError
from emsmpc.ocp.problems import Problem
from emsmpc.ocp.solvers import IpoptOptions, NlpSolver
from emsmpc.ocp.transcription import (
    TranscriptionOptions,
    controller_transcription,
    transcribe,
)


def _csc(M: ca.DM) -> sp.csc_matrix:
    """A CasADi DM as a scipy CSC matrix with the same sparsity."""
    spars = M.sparsity()
    return sp.csc_matrix(
        (np.asarray(M.nonzeros(), float), np.asarray(spars.row()), np.asarray(spars.colind())),
        shape=spars.shape,
    )


#: Largest primal residual of an OSQP iterate stopped at its iteration limit that is
#: still used (rad, rad/s and activation units of the constraints).
MAX_ACCEPTED_RESIDUAL = 1e-3
#: See :class:`RtiController`'s ``linearisation``.
LINEARISATIONS = ("compiled", "vm", "horizon")


class RtiController(RecedingHorizonController):
    """RTI with OSQP (default) or any qpsolvers backend.

    Args:
        problem: the reference problem.
        qp: "osqp" (set up once, updated each sample) or a qpsolvers solver name.
        transcription: default :func:`controller_transcription` (scheme by measured stiffness).
        osqp_settings: extra OSQP settings (eps_abs, max_iter, ...).
        condense: eliminate collocation states before the QP (:mod:`condensing`);
            False keeps the full QP, linearised over the whole horizon.
        linearisation: how the dynamics are linearised each sample: "compiled" (default;
            one interval's Jacobian mapped over the horizon in generated C, cached, in
            the VM where no C compiler works), "vm" (the same Function in CasADi's VM),
            or "horizon" (the Jacobian of the whole constraint vector, one SX Function).
        drive: what the QP plans, "recruitment" (default) or "stimulation"
            (:func:`~emsmpc.controllers.receding.planning_problem`).
        **kwargs: estimator, safety, deadline_s, offset_free (see the base class).
    """

    name = "rti"

    def __init__(
        self,
        problem: Problem,
        qp: str = "osqp",
        transcription: TranscriptionOptions | None = None,
        osqp_settings: dict | None = None,
        drive: str = "recruitment",
        condense: bool = True,
        linearisation: str = "compiled",
        **kwargs: object,
    ) -> None:
        if linearisation not in LINEARISATIONS:
            raise ConfigError(f"linearisation must be one of {list(LINEARISATIONS)}, "
                              f"got {linearisation!r}")
        if qp not in ("osqp", "hpipm"):
            import qpsolvers

            if qp not in qpsolvers.available_solvers:
                raise ConfigError(
                    f"qp must be 'osqp', 'hpipm' or one of the installed qpsolvers "
                    f"backends {sorted(qpsolvers.available_solvers)}, got {qp!r}"
                )
        plan_problem = planning_problem(problem, drive)
        tr = transcribe(plan_problem, problem.N,
                        transcription or controller_transcription(plan_problem))
        self.transcription = tr
        self.qp = qp
        self.name = f"rti-{qp}"
        w, P = tr.nlp["x"], tr.nlp["p"]
        f, g = tr.nlp["f"], tr.nlp["g"]
        lin = ca.Function("rti_linearise", [w, P],
                          [g, ca.jacobian(g, w), ca.gradient(f, w)], ["w", "P"],
                          ["g", "J", "grad"])
        if not condense:
            linearisation = "horizon"
        self.linearisation = linearisation
        # The whole-horizon Function: the hot path only for "horizon" (then expanded to
        # SX, measured 2.4x faster than MX on L5); otherwise used once, at build.
        self._lin = lin.expand() if linearisation == "horizon" else lin
        H = ca.Function("H", [w, P], [ca.hessian(f, w)[0]]).expand()
        n_w, n_p = tr.n_w, P.shape[0]
        H_full = _csc(H(np.zeros(n_w), np.zeros(n_p)))  # constant: quadratic cost
        J_sp = self._lin.sparsity_out("J")
        colind = np.asarray(J_sp.colind())
        # Collocation states are eliminated interval by interval (condensing.py); the
        # QP then has the multiple-shooting structure and size.
        self.condensed = condense
        self._stage_lin: StageLinearisation | None = None
        if self.condensed:
            cols = np.repeat(np.arange(n_w), np.diff(colind))  # CasADi's nonzeros are CSC
            self._condenser = StageCondenser(tr, np.asarray(J_sp.row()), cols)
            J_pattern = self._condenser.sparsity
            self._kept, self._rows = self._condenser.kept, self._condenser.rows
            if tr.xc_idx is not None and np.any(H_full[tr.xc_idx.ravel()].data != 0):
                raise ConfigError("the cost must not depend on the collocation states")
            if linearisation != "horizon":
                self._stage_lin = StageLinearisation(tr, linearisation)
                self._setup_stage_route(tr, H_full)
        else:
            self._condenser = None
            J_pattern = sp.csc_matrix((np.ones(J_sp.nnz()), np.asarray(J_sp.row()), colind),
                                      shape=J_sp.shape)
            self._kept, self._rows = np.arange(n_w), np.arange(J_sp.size1())
        self._H = H_full[self._kept][:, self._kept].tocsc()
        self._n_g = J_pattern.shape[0]
        n_v = self._kept.size
        self._n_v = n_v
        # A = [J; I] with fixed sparsity; the positions of J's and I's values in A.data.
        J_tag = J_pattern.copy()
        J_tag.data = np.arange(1, J_pattern.nnz + 1, dtype=float)
        A_tag = sp.vstack([J_tag, sp.diags(-np.arange(1, n_v + 1, dtype=float))], format="csc")
        A_tag.sort_indices()
        tags = A_tag.data.astype(int)
        self._J_pos = np.empty(J_pattern.nnz, int)
        self._J_pos[tags[tags > 0] - 1] = np.flatnonzero(tags > 0)
        self._I_pos = np.empty(n_v, int)
        self._I_pos[-tags[tags < 0] - 1] = np.flatnonzero(tags < 0)
        self._Ax = np.zeros(A_tag.nnz)
        self._Ax[self._I_pos] = 1.0
        self._A = A_tag.copy()
        self._A.data[:] = self._Ax
        self._J_pattern = J_pattern  # sorted CSC; the QP's J values come in its order
        self._lbg, self._ubg = tr.lbg[self._rows], tr.ubg[self._rows]
        # Tolerances 1e-3: the next sample's QP refines the linearisation anyway. Measured
        # against 1e-4: K1 20 s RMSE 0.994 vs 0.995 deg; L5 the same to 0.01 deg per
        # joint, with the OSQP time per step 8.8 instead of 20.8 ms (median).
        # Termination checked every 5 iterations instead of 25: the warm-started QPs
        # converge in 15-50 (measured closed-loop feedback median: K1 0.70 -> 0.51 ms,
        # L5 8.7 -> 7.3 ms, RMSE unchanged to 0.02 deg). No Ruiz scaling: on the 100 QPs
        # of a 2 s L5 loop it took 45 instead of 35 ADMM iterations (median), and in the
        # closed loop the L5 step went 11.3 -> 6.4 ms median, 21.8 -> 10.6 ms p99, K1
        # 1.09 -> 0.94 ms, with the same RMSE per joint to 0.01 deg.
        self._settings = {"eps_abs": 1e-3, "eps_rel": 1e-3, "max_iter": 1000, "verbose": False,
                          "polishing": False, "warm_starting": True, "check_termination": 5,
                          "scaling": 0,
                          **(osqp_settings or {})}
        if qp == "hpipm":
            if tr.xc_idx is not None and self.condensed:
                # Measured on L5 (3 s closed loop): 44 of 150 condensed collocation QPs
                # failed in CasADi's HPIPM interface where OSQP solves them, and a solve
                # took 1.3 ms per interior-point iteration (17 ms median); not offered.
                raise ConfigError("qp='hpipm' is for multiple-shooting transcriptions; "
                                  "use qp='osqp' with collocation")
            self._hpipm = self._build_hpipm(tr)
        # The QP drops the RoM bounds on q. In a full-step linearised QP they make it
        # infeasible whenever the linear prediction crosses them for every u (measured on
        # K1 with a cold start). The RoM is enforced instead by the reference check before
        # a run, the NMPC's hard bounds, and the safety layer's RoM guard on every output.
        # Activation bounds stay: without them the tangent of the recruitment curve lets
        # the prediction use negative activation (measured: RMSE 7 deg instead of ~1).
        lbw, ubw = tr.lbw.copy(), tr.ubw.copy()
        m = problem.model
        lbw[tr.x_idx[: m.nq]], ubw[tr.x_idx[: m.nq]] = -np.inf, np.inf
        if tr.xc_idx is not None:
            for j in range(tr.xc_idx.shape[0] // m.nx):
                rows = tr.xc_idx[j * m.nx : j * m.nx + m.nq]
                lbw[rows], ubw[rows] = -np.inf, np.inf
        self._lbw, self._ubw = lbw[self._kept], ubw[self._kept]
        # A converged NLP solve initialises the linearisation trajectory at reset.
        self._init_solver = NlpSolver(tr, IpoptOptions(expand=True, tol=1e-6))
        super().__init__(problem, drive=drive, **kwargs)

    def _setup_stage_route(self, tr, H_full: sp.csc_matrix) -> None:
        """Constants of the stage-block route: the cost gradient is affine in (w, P)
        (quadratic cost), grad = H w + G P + c; the kept rows' constant Jacobian entries
        from the whole-horizon Jacobian, checked equal at two points."""
        w, P = tr.nlp["x"], tr.nlp["p"]
        grad = ca.gradient(tr.nlp["f"], w)
        GP = ca.Function("GP", [w, P], [ca.jacobian(grad, P), grad]).expand()
        n_w, n_p = tr.n_w, P.shape[0]
        G, c0 = GP(np.zeros(n_w), np.zeros(n_p))
        kept = self._kept
        self._grad_H = H_full[kept].tocsr()
        self._grad_G = _csc(G)[kept].tocsr()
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

    def _reset_solver(self) -> None:
        self._w: np.ndarray | None = None
        self._osqp = None

    def _initialise(self, x0: np.ndarray) -> None:
        """Solve the horizon NLP to convergence at the start state before the loop begins
        (Ipopt, no deadline), so the first real-time step linearises along a good
        trajectory. From a cold guess at u = 0 the linearised recruitment has almost no
        slope below threshold and OSQP hit its iteration limit on the first QP."""
        tr, m = self.transcription, self.problem.model
        q_ref, qd_ref = self.reference_window(0.0)
        u0 = np.zeros(m.nu)
        P = tr.parameters(x0, q_ref, qd_ref, u0, m.p_nominal)
        res = self._init_solver.solve(P, tr.reference_guess(x0, q_ref, qd_ref, u0))
        if res.success:
            # One untimed QP at the optimum sets OSQP up and warms its iterates (a cold
            # OSQP needed > 1000 iterations on this QP, a warm one ~50).
            self._qp_step(res.w, P)
            self._w = res.w

    def _build_hpipm(self, tr) -> ca.Function:
        """CasADi's HPIPM interface with the QP's stage structure (Riccati recursion):
        per stage the state (x_k, v_k), the control u_k (and, uncondensed, X^c_k)."""
        st = tr.stages
        if self.condensed:
            ns, nu = tr.problem.model.nx + tr.problem.model.nu, tr.problem.model.nu
            structure = {"N": tr.N, "nx": [ns] * (tr.N + 1), "nu": [nu] * tr.N + [0],
                         "ng": [ns] + [0] * (tr.N - 1) + [st["ng"][-1]]}
        else:
            structure = {"N": st["N"], "nx": st["nx"], "nu": st["nu"],
                         "ng": st["ng"]}
        H = self._H.tocoo()
        self._H_dm = ca.DM(ca.Sparsity.triplet(*H.shape, H.row.tolist(), H.col.tolist()),
                           H.data)
        J = self._J_pattern
        self._J_sparsity = ca.Sparsity(*J.shape, J.indptr.tolist(), J.indices.tolist())
        return ca.conic("rti_qp", "hpipm", {"h": self._H_dm.sparsity(), "a": self._J_sparsity},
                        {**structure, "error_on_fail": False,
                         "hpipm": {"res_g_max": 1e-6, "res_b_max": 1e-8, "res_d_max": 1e-8,
                                   "res_m_max": 1e-8, "iter_max": 100}})

    def _solve_hpipm(self, q, J_values, lo, hi):
        n_g = self._n_g
        J = ca.DM(self._J_sparsity, J_values)
        res = self._hpipm(h=self._H_dm, g=q, a=J, lba=lo[:n_g], uba=hi[:n_g],
                          lbx=lo[n_g:], ubx=hi[n_g:])
        stats = self._hpipm.stats()
        ok = bool(stats.get("success", False))
        dv = np.asarray(res["x"], float).ravel()
        return dv, str(stats.get("return_status", "")), ok, int(stats.get("iter_count", 0))

    def _setup_osqp(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        self._osqp = osqp.OSQP()
        self._osqp.setup(sp.triu(self._H, format="csc"), q, self._A.copy(), lo, hi,
                         **self._settings)

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        tr = self.transcription
        t0 = time.perf_counter()
        q_ref, qd_ref = self.reference_window(t)
        if self._w is None:
            w = tr.reference_guess(x_hat, q_ref, qd_ref, u_prev)
        else:
            w = np.clip(tr.shift(self._w)[0], tr.lbw, tr.ubw)
        return self._qp_step(w, tr.parameters(x_hat, q_ref, qd_ref, u_prev, p_hat), t0)

    def _qp_step(self, w: np.ndarray, P: np.ndarray, t0: float | None = None) -> Plan:
        """One Gauss-Newton QP at the linearisation point w for parameters P."""
        tr = self.transcription
        t0 = time.perf_counter() if t0 is None else t0
        M = None
        if self._stage_lin is not None:
            blocks = self._stage_lin(w, P)
            q = self._grad_H @ w + self._grad_G @ P + self._grad_c
            try:
                g, J_values, M = self._condenser.condense_stages(w, P, *blocks)
            except np.linalg.LinAlgError:
                g, J_values = np.full(self._n_g, np.nan), np.full(self._J_pos.size, np.nan)
        else:
            g, J, grad = self._lin(w, P)
            g = np.asarray(g, float).ravel()
            J_values = np.asarray(J.nonzeros(), float)
            q = np.asarray(grad, float).ravel()[self._kept]
            if self._condenser is not None:
                try:
                    g, J_values, M = self._condenser.condense(g, J_values)
                except np.linalg.LinAlgError:
                    J_values = np.full(self._J_pos.size, np.nan)
        self._Ax[self._J_pos] = J_values
        w_v = w[self._kept]
        lo = np.concatenate([self._lbg - g, self._lbw - w_v])
        hi = np.concatenate([self._ubg - g, self._ubw - w_v])
        t1 = time.perf_counter()
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(self._Ax))
                and np.all(np.isfinite(q)) and np.all(lo <= hi)):
            # OSQP would reject the update and silently solve its previous QP. Start the
            # next linearisation afresh from the estimate instead.
            self._w = None
            _, u = tr.unpack(w)
            return Plan(u=u, success=False, message="linearisation not finite",
                        prep_time_s=t1 - t0)
        if self.qp == "osqp":
            if self._osqp is None:
                self._A.data[:] = self._Ax
                self._setup_osqp(q, lo, hi)
            else:
                self._osqp.update(q=q, l=lo, u=hi, Ax=self._Ax)
            res = self._osqp.solve(raise_error=False)  # a failure is a status here
            status = str(res.info.status)
            S = osqp.SolverStatus
            # Solved (or solved inaccurate), or stopped at the iteration limit with an
            # iterate whose constraint residual is small: ADMM's iterates converge slowly
            # in the tail, and discarding a near-feasible one starts a spiral of ramp-downs
            # and worse linearisations (measured on K1).
            ok = res.x is not None and (
                res.info.status_val in (S.OSQP_SOLVED, S.OSQP_SOLVED_INACCURATE)
                or (res.info.status_val == S.OSQP_MAX_ITER_REACHED
                    and res.info.prim_res < MAX_ACCEPTED_RESIDUAL)
            )
            dv = np.asarray(res.x, float) if ok else np.zeros(self._n_v)
            iters = int(res.info.iter)
        elif self.qp == "hpipm":
            dv, status, ok, iters = self._solve_hpipm(q, J_values, lo, hi)
        else:
            dv, status, ok, iters = self._solve_qpsolvers(q, J_values, g, w_v)
        ok = ok and bool(np.all(np.isfinite(dv)))
        dw = np.zeros(tr.n_w)
        if ok:
            dw[self._kept] = dv
            if M is not None and M.shape[1]:
                cond = self._condenser
                dw[cond.z_cols] = cond.collocation_step(M, dw[cond.xu_cols])
        t2 = time.perf_counter()
        # On failure keep linearising along the shifted trajectory and keep OSQP's warm
        # start: restarting from a cold guess makes the next QPs fail too (measured).
        self._w = w + dw if ok else w
        _, u = tr.unpack(w + dw)
        return Plan(u=u, success=ok, message=status, iterations=iters,
                    prep_time_s=t1 - t0, feedback_time_s=t2 - t1)

    def _solve_qpsolvers(self, q, J_values, g, w_v):
        import qpsolvers

        pat = self._J_pattern
        J = sp.csc_matrix((J_values, pat.indices, pat.indptr), shape=pat.shape)
        dv = qpsolvers.solve_qp(self._H, q, A=J, b=self._ubg - g, lb=self._lbw - w_v,
                                ub=self._ubw - w_v, solver=self.qp)
        if dv is None:
            return np.zeros(self._n_v), "failed", False, 0
        return np.asarray(dv, float), "solved", True, 0
