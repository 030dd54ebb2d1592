"""The RTI step of an :class:`~emsmpc.controllers.rti.RtiController` as CasADi Functions
that generate C with no Python and no BLAS.

The Python controller builds each sample's QP with numpy and BLAS
(:mod:`emsmpc.ocp.qp.dense`); a target without Python needs the same numbers from
generated C. :class:`StepFunctions` builds them as MX graphs from the transcription
itself (its dynamics, cost and bounds), one Function per phase:

* ``prepare`` (before the measurement): the previous solution shifted by one stage and
  clipped into the bounds, the parameters of the horizon (reference window, previous
  recruitment, disturbance estimate), every interval's dynamics linearised and its
  collocation states eliminated (a QR solve per interval), the forward recursion that
  writes every state as an affine function of the controls' step du, and from it the
  dense QP of DAQP (:mod:`emsmpc.ocp.qp.daqp_solver`'s form): Hc, fc, Gamma_a, the
  bounds, their sensitivities to the initial state and to the disturbance, and the map
  from (d_x0, d_p, 1, du) to the whole decision vector's step;
* ``feedback`` (after it): the linear term and the bounds moved by the new state and
  disturbance estimates (the estimate clipped into the states' bounds);
* ``expand``: the decision vector after the step (the next ``prepare`` shifts it);
* ``output``: the first control's recruitment -> stimulation intensity (the piecewise
  curve's inverse), the controller's threshold hold (when it has one), bounded by the
  safety layer's static ceiling and rate limit, NaN -> 0; and ``drive``, its inverse
  for the next horizon's previous control.

Not in the generated step (the caller's, in C): the state estimator, the delay
compensation, the comfort terms of the QP (reciprocal bounds, co-activation cost) and
the safety layer's range-of-motion guard on the raw measurement.

These are the Python route's numbers by another construction (tested against it), not
a copy of its code: the numpy route uses BLAS (dsyrk, Cholesky), which generated C
does not have. The QP solve itself is DAQP's C library (see :mod:`emsmpc.embedded.c_step`).

Shapes: N stages, nx states, nu controls, nz collocation states per interval, np model
parameters, n = N nu controls of the dense QP, m bounded-state rows, n_w decision
variables.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from emsmpc.controllers.rti import RtiController
from emsmpc.errors import ConfigError
from emsmpc.models.leg import RECRUITMENT_ZERO, Recruitment


@dataclass(frozen=True)
class StepDims:
    """The sizes of the generated step (module docstring)."""

    N: int
    nx: int
    nu: int
    nq: int
    nz: int
    np_: int
    n: int
    m: int
    n_w: int
    n_cols: int  # columns of the expansion map: nx + np + 1 + n


class StepFunctions:
    """The generated step's Functions for an RTI controller (module docstring).

    Args:
        ctrl: an :class:`~emsmpc.controllers.rti.RtiController` planning the recruitment
            (the default drive) with the piecewise or direct output curve.

    Raises:
        ConfigError: a drive, curve or cost the generated step does not cover.
    """

    def __init__(self, ctrl: RtiController) -> None:
        if not isinstance(ctrl, RtiController):
            raise ConfigError(f"ctrl must be an RtiController, got {type(ctrl).__name__}")
        curve = ctrl.response.recruitment
        if ctrl.drive.value != "recruitment" or curve not in (Recruitment.PIECEWISE,
                                                              Recruitment.DIRECT):
            raise ConfigError("the generated step plans the recruitment (drive='recruitment') "
                              "with the 'piecewise' or 'direct' curve, got drive="
                              f"{ctrl.drive.value!r}, recruitment={curve.value!r}")
        if ctrl.reciprocal or ctrl.coactivation > 0:
            raise ConfigError("the generated step has no comfort terms: build the controller "
                              "without reciprocal bounds and with coactivation=0")
        if ctrl.qp_problem.condensed is False:
            raise ConfigError("the generated step eliminates the collocation states: "
                              "build the controller with condense=True")
        tr = ctrl.transcription
        self.tr = tr
        m = tr.problem.model
        N, nx, nu, nq = tr.N, m.nx, m.nu, m.nq
        dyn = tr.stage_dynamics
        nz, n_p = dyn.size1_in(2), dyn.size1_in(3)
        n = N * nu
        lay = tr.p_layout
        self._check_rows(tr, nx, nu, nz)

        # -- bounds the QP keeps (RtiQp's rule: no range-of-motion rows for RTI) --------
        lbw, ubw = tr.lbw.copy(), tr.ubw.copy()
        lbw[tr.x_idx[:nq]], ubw[tr.x_idx[:nq]] = -np.inf, np.inf
        x_rows = tr.x_idx[:, 1:].T.ravel()  # dX = (dx_1, ..., dx_N), stage-major
        lx, hx = lbw[x_rows], ubw[x_rows]
        a_rows = np.flatnonzero(np.isfinite(lx) | np.isfinite(hx))
        u_rows = tr.u_idx.T.ravel()
        self.dims = StepDims(N, nx, nu, nq, nz, n_p, n, int(a_rows.size), tr.n_w,
                             nx + n_p + 1 + n)

        # -- one interval: dynamics, Jacobians, collocation states eliminated -----------
        self.stage = self._stage_function(dyn, nx, nu, nz, n_p)
        stages = self.stage.map("emsmpc_stages", "serial", N, [3], [])

        # -- prepare ----------------------------------------------------------------------
        w_sol = ca.MX.sym("w_sol", tr.n_w)
        q_ref = ca.MX.sym("q_ref", nq, N + 1)  # column k: stage k (C: row-major (N+1, nq))
        qd_ref = ca.MX.sym("qd_ref", nq, N + 1)
        r_prev = ca.MX.sym("r_prev", nu)
        p_pred = ca.MX.sym("p", n_p)
        shift_src = np.rint(tr.shift(np.arange(tr.n_w, dtype=float))[0]).astype(int)
        w = ca.fmin(ca.fmax(w_sol[shift_src.tolist()], tr.lbw), tr.ubw)
        x0_pred = w[tr.x_idx[:, 0].tolist()]
        P = ca.MX.zeros(lay["p"].stop)
        P[lay["x0"]] = x0_pred
        P[lay["q_ref"]] = ca.vec(q_ref)
        P[lay["qd_ref"]] = ca.vec(qd_ref)
        P[lay["u_prev"]] = r_prev
        P[lay["p"]] = p_pred

        def at(idx: np.ndarray) -> ca.MX:  # (rows, N) of w
            return ca.reshape(w[idx.T.ravel().tolist()], idx.shape[0], idx.shape[1])

        X_w = at(tr.x_idx)
        U_w = at(tr.u_idx)
        Z_w = at(tr.xc_idx) if nz else ca.MX(0, N)
        AB, c0, S, Mz = stages(X_w[:, :N], U_w, Z_w, p_pred)
        nxu = nx + nu
        # Forward recursion, columns [d_x0 | d_p | 1 | du]: the rows of dx_{k+1}.
        m0 = nx + n_p + 1
        n_cols = m0 + n
        Xk = ca.horzcat(ca.MX.eye(nx), ca.MX(nx, n_cols - nx))
        # dx_0 at the predicted state: zero (x0_pred is w's x_0), so the constant column
        # of X_0 is zero and d_x0 is the feedback's whole change.
        X_rows = []
        for k in range(N):
            A_k = AB[:, k * nxu : k * nxu + nx]
            B_k = AB[:, k * nxu + nx : (k + 1) * nxu]
            width = m0 + k * nu
            head = ca.mtimes(A_k, Xk[:, :width])
            const = ca.MX(nx, m0)
            const[:, nx : nx + n_p] = S[:, k * n_p : (k + 1) * n_p]
            const[:, m0 - 1] = c0[:, k] - X_w[:, k + 1]
            head = head + ca.horzcat(const, ca.MX(nx, width - m0))
            Xk = ca.horzcat(head, B_k, ca.MX(nx, n_cols - width - nu))
            X_rows.append(Xk)
        T_x = ca.vertcat(*X_rows)  # (N nx, n_cols): dx_1..N
        # (v, u) rows: v_0 = r_prev (constant), v_{k+1} = u_k + du_k (the rate rows), u_k.
        e_u = np.zeros((n, n_cols))
        e_u[np.arange(n), m0 + np.arange(n)] = 1.0
        T_u = ca.MX(ca.DM(e_u))
        T_v0 = ca.horzcat(ca.MX(nu, m0 - 1), r_prev - w[tr.v_idx[:, 0].tolist()],
                          ca.MX(nu, n))
        v_next = ca.vec(U_w) - w[tr.v_idx[:, 1:].T.ravel().tolist()]
        T_v = ca.vertcat(T_v0, T_u + ca.horzcat(ca.MX(n, m0 - 1), v_next, ca.MX(n, n)))
        T_x0 = ca.MX(ca.DM(np.hstack([np.eye(nx), np.zeros((nx, n_cols - nx))])))

        # -- the cost in these columns: f(w + dw) = f(w) + grad' dw + 1/2 dw' H dw ------
        w_s, P_s = tr.nlp["x"], tr.nlp["p"]
        grad_fun = ca.Function("grad", [w_s, P_s], [ca.gradient(tr.nlp["f"], w_s)])
        H_fun = ca.Function("H", [w_s, P_s], [ca.hessian(tr.nlp["f"], w_s)[0]]).expand()
        H = H_fun(np.zeros(tr.n_w), np.zeros(P_s.shape[0]))
        rows = np.concatenate([tr.x_idx[:, 0], x_rows, tr.v_idx.T.ravel(), u_rows])
        if tr.xc_idx is not None and np.any(
                np.asarray(ca.DM(H)[tr.xc_idx.ravel().tolist(), :].nonzeros()) != 0):
            raise ConfigError("the cost must not depend on the collocation states")
        T = ca.vertcat(T_x0, T_x, T_v, T_u)  # (len(rows), n_cols)
        H_r = ca.sparsify(ca.DM(H)[rows.tolist(), rows.tolist()])
        grad = grad_fun(w, P)[rows.tolist()]
        used = np.flatnonzero(np.diff(np.asarray(H_r.sparsity().colind())) > 0)
        T_h = T[used.tolist(), :]
        HT = ca.mtimes(H_r[used.tolist(), used.tolist()], T_h)
        T_du = T_h[:, m0:]
        Hc = ca.mtimes(T_du.T, HT[:, m0:])
        f = ca.mtimes(T[:, m0:].T, grad) + ca.mtimes(T_du.T, HT[:, m0 - 1])
        F_x = ca.mtimes(T_du.T, HT[:, :nx])
        F_p = ca.mtimes(T_du.T, HT[:, nx : nx + n_p])
        Ga = T_x[a_rows.tolist(), :]
        wa = w[x_rows[a_rows].tolist()]
        la = lx[a_rows] - wa - Ga[:, m0 - 1]
        ha = hx[a_rows] - wa - Ga[:, m0 - 1]
        lu = tr.lbw[u_rows] - ca.vec(U_w)
        hu = tr.ubw[u_rows] - ca.vec(U_w)
        # -- the whole decision vector's step: the kept rows and the collocation states --
        W = ca.MX(tr.n_w, n_cols)
        W[rows.tolist(), :] = T
        if nz:
            for k in range(N):
                dxu = ca.vertcat(T_x0 if k == 0 else X_rows[k - 1], T_u[k * nu:(k + 1) * nu, :])
                Mk = Mz[:, k * (1 + nxu) : (k + 1) * (1 + nxu)]
                dz = -ca.mtimes(Mk[:, 1:], dxu)
                dz[:, m0 - 1] -= Mk[:, 0]
                W[tr.xc_idx[:, k].tolist(), :] = dz
        d = ca.densify
        self.prepare = ca.Function(
            "emsmpc_prepare", [w_sol, q_ref, qd_ref, r_prev, p_pred],
            # A as DAQP reads it: row-major (m, n), i.e. CasADi's column-major A'.
            [w, d(Hc), d(f), d(Ga[:, m0:].T), d(la), d(ha), d(lu), d(hu), d(F_x), d(F_p),
             d(Ga[:, :nx]), d(Ga[:, nx : nx + n_p]), W, x0_pred],
            ["w_sol", "q_ref", "qd_ref", "r_prev", "p"],
            ["w", "H", "f", "A", "la", "ha", "lu", "hu", "F_x", "F_p", "A_x", "A_p", "W",
             "x0_pred"])
        self.W_sparsity = W.sparsity()

        # -- feedback -----------------------------------------------------------------------
        f_s, la_s, ha_s = ca.MX.sym("f", n), ca.MX.sym("la", self.dims.m), ca.MX.sym(
            "ha", self.dims.m)
        Fx_s, Fp_s = ca.MX.sym("F_x", n, nx), ca.MX.sym("F_p", n, n_p)
        Ax_s, Ap_s = ca.MX.sym("A_x", self.dims.m, nx), ca.MX.sym("A_p", self.dims.m, n_p)
        x0p_s, p0_s = ca.MX.sym("x0_pred", nx), ca.MX.sym("p_pred", n_p)
        x_hat, p_hat = ca.MX.sym("x_hat", nx), ca.MX.sym("p_hat", n_p)
        x_in = ca.fmin(ca.fmax(x_hat, tr.problem.x_min), tr.problem.x_max)
        dx0, dp = x_in - x0p_s, p_hat - p0_s
        shift = ca.mtimes(Ax_s, dx0) + ca.mtimes(Ap_s, dp)
        self.feedback = ca.Function(
            "emsmpc_feedback", [f_s, Fx_s, Fp_s, la_s, ha_s, Ax_s, Ap_s, x0p_s, p0_s, x_hat,
                                p_hat],
            [f_s + ca.mtimes(Fx_s, dx0) + ca.mtimes(Fp_s, dp), la_s - shift, ha_s - shift,
             ca.vertcat(dx0, dp)],
            ["f", "F_x", "F_p", "la", "ha", "A_x", "A_p", "x0_pred", "p_pred", "x_hat",
             "p_hat"], ["f_fb", "la_fb", "ha_fb", "d"])

        # -- expand ---------------------------------------------------------------------------
        W_s = ca.MX.sym("W", self.W_sparsity)
        w_lin, d_s, du_s = ca.MX.sym("w", tr.n_w), ca.MX.sym("d", nx + n_p), ca.MX.sym("du", n)
        self.expand = ca.Function(
            "emsmpc_expand", [w_lin, W_s, d_s, du_s],
            [w_lin + ca.mtimes(W_s, ca.vertcat(d_s, 1.0, du_s))],
            ["w", "W", "d", "du"], ["w_next"])

        # -- output map and its inverse ------------------------------------------------------
        resp = ctrl.response
        cap = np.asarray(ctrl.safety.u_cap, float)
        du_max = float(ctrl.safety.limits.du_max)
        r = ca.MX.sym("r", nu)
        prev = ca.MX.sym("u_prev", nu)
        r_unit = ca.if_else(r > 0, ca.fmin(r, 1.0), 0.0)  # NaN > 0 is false: NaN -> 0
        if curve is Recruitment.PIECEWISE:
            thr = np.array([resp.muscles[g].u_thr for g in resp.stimulated])
            sat = np.array([resp.muscles[g].u_sat for g in resp.stimulated])
            stim = ca.if_else(r_unit > RECRUITMENT_ZERO, thr + r_unit * (sat - thr), 0.0)
            u_s = ca.MX.sym("u", nu)
            u_unit = ca.if_else(u_s > 0, ca.fmin(u_s, 1.0), 0.0)
            drive = ca.fmin(ca.fmax((u_unit - thr) / (sat - thr), 0.0), 1.0)
        else:
            stim = r_unit
            u_s = ca.MX.sym("u", nu)
            drive = ca.if_else(u_s > 0, ca.fmin(u_s, 1.0), 0.0)
        # The safety layer's static limit: non-finite -> 0 (inf - inf is NaN), [0, cap].
        prev_ok = ca.fmin(ca.fmax(ca.if_else(prev - prev == 0, prev, 0.0), 0.0), cap)
        # The threshold hold (controllers.comfort.ThresholdHold), its state as (on, idle):
        # a channel turns on above its onset level and off hold_s after its last such
        # request; while on it gets at least u_thr.
        on, idle = ca.MX.sym("on", nu), ca.MX.sym("idle", nu)
        hold = ctrl.comfort
        if hold is not None:
            strong = stim > hold.onset
            idle_next = ca.if_else(strong, 0.0, idle + hold.dt)
            on_next = ca.logic_or(strong, ca.logic_and(on, idle_next < hold.hold_s - 1e-9))
            stim = ca.if_else(on_next, ca.fmax(stim, hold.thr), 0.0)
        else:
            on_next, idle_next = on, idle
        out = ca.fmin(ca.fmin(ca.fmax(ca.if_else(stim - stim == 0, stim, 0.0), 0.0), cap),
                      prev_ok + du_max)
        self.output = ca.Function("emsmpc_output", [r, prev, on, idle],
                                  [out, on_next, idle_next],
                                  ["r", "u_prev", "on", "idle"], ["u", "on_next", "idle_next"])
        self.drive = ca.Function("emsmpc_drive", [u_s], [drive], ["u"], ["r"])
        self.u_first = tr.u_idx[:, 0].copy()  # where u_0 sits in w
        self.u_cap = cap  # (nu,) the safety layer's ceiling
        self.ramp_rate = float(ctrl.safety.limits.ramp_rate)

    @staticmethod
    def _check_rows(tr, nx: int, nu: int, nz: int) -> None:
        """The generated step expects exactly the gap, rate, collocation and initial-state
        rows, all equalities (the receding-horizon NLP of a transcription)."""
        expected = tr.N * (nx + nu + nz) + nx + nu
        if tr.lbg.size != expected or not np.array_equal(tr.lbg, tr.ubg):
            raise ConfigError("the generated step needs the receding-horizon NLP's rows only "
                              f"(gaps, rates, collocation, initial state: {expected}); got "
                              f"{tr.lbg.size}")
        if tr.options.periodic:
            raise ConfigError("the generated step is for the receding-horizon (non-periodic) "
                              "NLP")

    @staticmethod
    def _stage_function(dyn: ca.Function, nx: int, nu: int, nz: int, n_p: int) -> ca.Function:
        """One interval: (x, u, z, p) -> ([A B] (nx, nx+nu), c0 (nx,), S (nx, np),
        Mz (nz, 1+nx+nu)). With the collocation states eliminated through the residuals
        R(x, u, z) = 0 (their Jacobian R_z solved by QR, not inlined):
        dx_{k+1} = [A B] (dx, du) + S dp + c0 - x_{k+1}, dz = -(Mz[:, 0] + Mz[:, 1:] (dx, du))."""
        x, u, z, p = (ca.SX.sym(s, k) for s, k in zip("xuzp", (nx, nu, nz, n_p), strict=True))
        x_end, res = dyn(x, u, z, p)
        xuz = ca.vertcat(x, u, z)
        lin = ca.Function("emsmpc_stage_lin", [x, u, z, p],
                          [x_end, res, ca.jacobian(x_end, xuz), ca.jacobian(res, xuz),
                           ca.jacobian(x_end, p), ca.jacobian(res, p)])
        xm, um, zm, pm = (ca.MX.sym(s, k) for s, k in zip("xuzp", (nx, nu, nz, n_p),
                                                            strict=True))
        xe, r, Je, Jr, Jep, Jrp = lin(xm, um, zm, pm)
        nxu = nx + nu
        if nz:
            rhs = ca.horzcat(r, Jr[:, :nxu], Jrp)
            M = ca.solve(ca.densify(Jr[:, nxu:]), ca.densify(rhs), "qr")
            Jz = Je[:, nxu:]
            AB = Je[:, :nxu] - ca.mtimes(Jz, M[:, 1 : 1 + nxu])
            c0 = xe - ca.mtimes(Jz, M[:, 0])
            S = Jep - ca.mtimes(Jz, M[:, 1 + nxu :])
            Mz = M[:, : 1 + nxu]
        else:
            AB, c0, S, Mz = Je[:, :nxu], xe, Jep, ca.MX(0, 1 + nxu)
        d = ca.densify
        return ca.Function("emsmpc_stage", [xm, um, zm, pm], [d(AB), d(c0), d(S), d(Mz)],
                           ["x", "u", "z", "p"], ["AB", "c0", "S", "Mz"])


__all__ = ["StepDims", "StepFunctions"]
