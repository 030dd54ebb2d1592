"""The RTI step of an :class:`~emsmpc.controllers.rti.RtiController` as CasADi Functions
that generate C with no Python, and the constants of its QP.

The Python controller builds each sample's QP with numpy and BLAS
(:mod:`emsmpc.ocp.qp.dense`); a target without Python needs the same QP from C.
:class:`StepFunctions` builds, from the transcription itself (its dynamics, cost and
bounds):

* ``stage_data`` (the preparation's generated part): the previous solution shifted by one
  stage and clipped into the bounds (or, with ``shift`` 0, the given point as it is),
  the horizon's parameters (reference window,
  previous recruitment, disturbance estimate), every interval's dynamics linearised, and
  the cost gradient:
  the Jacobians from which the C step eliminates the collocation states (LAPACK), which
  leaves dx_{k+1} = A_k dx_k + B_k du_k + S_k dp + c_k and dz_k = -(M_k[:, 0] +
  M_k[:, 1:] (dx_k, du_k)) on the multiple-shooting stages (x_k, v_k, u_k);
* :attr:`StepFunctions.cost_blocks`: the cost's constant Hessian as per-stage blocks
  (Q on (x_k, v_k), S between u_k and them, R on u_k), which the C step gives HPIPM;
* ``output``: the first control's recruitment -> stimulation intensity (the piecewise
  curve's inverse), the controller's threshold hold (when it has one), bounded by the
  safety layer's static ceiling and rate limit, NaN -> 0; and ``drive``, its inverse
  for the next horizon's previous control.

The C step (:mod:`emsmpc.embedded.c_step`) condenses that stage QP with HPIPM's
condensing (BLASFEO) and solves it with DAQP or HPIPM's interior point: the numbers of
the Python route by other code (tested against it).

Not in the generated step (the caller's, in C): the state estimator, the delay
compensation, the comfort terms of the QP (reciprocal bounds, co-activation cost) and
the safety layer's range-of-motion guard on the raw measurement.

Shapes: N stages, nx states, nu controls, nz collocation states per interval, np model
parameters, n = N nu controls of the dense QP, m bounded-state rows, n_w decision
variables.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from emsmpc.controllers.nmpc import NmpcController
from emsmpc.controllers.rti import RtiController
from emsmpc.embedded.limiter import limit_expr
from emsmpc.errors import ConfigError
from emsmpc.models.leg import RECRUITMENT_ZERO, Recruitment
from emsmpc.ocp.qp.sqp import GaussNewtonSqp


@dataclass(frozen=True)
class StepDims:
    """The sizes of the generated step (module docstring)."""

    N: int
    nx: int
    nu: int
    nq: int
    nz: int
    np_: int
    nps: int
    n: int
    m: int
    n_w: int


class StepFunctions:
    """The generated step's Functions for an RTI controller (module docstring).

    Args:
        ctrl: an :class:`~emsmpc.controllers.rti.RtiController` planning the recruitment
            (the default drive) with the piecewise or direct output curve, or an
            :class:`~emsmpc.controllers.nmpc.NmpcController` with the Gauss-Newton SQP
            (whose iterations are RTI's QP).
        rom_bounds: keep the range of motion on q_1..N as bounded states (soft, as the
            activation bounds): the SQP's QP keeps it, RTI's drops it.
        p_sensitivity: linearise in the model parameters too (S_k), so that the
            feedback can take a disturbance estimate other than the preparation's (RTI).
            The SQP prepares and solves each iteration with the same parameters and
            needs none: without them L5's stage has 31 Jacobian columns, not 56 (the
            C step's feedback then refuses a p_hat that differs from its preparation's).

    Raises:
        ConfigError: a drive, curve or cost the generated step does not cover.
    """

    def __init__(self, ctrl: RtiController | NmpcController, rom_bounds: bool = False,
                 p_sensitivity: bool = True) -> None:
        if isinstance(ctrl, RtiController):
            qp = ctrl.qp_problem
        elif isinstance(ctrl, NmpcController) and isinstance(ctrl.solver, GaussNewtonSqp):
            qp = ctrl.solver.qp  # the Gauss-Newton SQP iterates RTI's QP
        else:
            raise ConfigError("ctrl must be an RtiController or an NmpcController with the "
                              f"Gauss-Newton SQP, got {type(ctrl).__name__}")
        curve = ctrl.response.recruitment
        if ctrl.drive.value != "recruitment" or curve not in (Recruitment.PIECEWISE,
                                                              Recruitment.DIRECT):
            raise ConfigError("the generated step plans the recruitment (drive='recruitment') "
                              "with the 'piecewise' or 'direct' curve, got drive="
                              f"{ctrl.drive.value!r}, recruitment={curve.value!r}")
        if ctrl.reciprocal or ctrl.coactivation > 0:
            raise ConfigError("the generated step has no comfort terms: build the controller "
                              "without reciprocal bounds and with coactivation=0")
        if qp.condensed is False:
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

        # -- bounds the QP keeps (RtiQp's rule: no range-of-motion rows for RTI; the
        # SQP keeps them, ``rom_bounds``) ----------------------------------------------------
        lbw, ubw = tr.lbw.copy(), tr.ubw.copy()
        if not rom_bounds:
            lbw[tr.x_idx[:nq]], ubw[tr.x_idx[:nq]] = -np.inf, np.inf
        bounded = np.isfinite(lbw[tr.x_idx[:, 1:]]) | np.isfinite(ubw[tr.x_idx[:, 1:]])
        if not np.all(bounded == bounded[:, :1]):
            raise ConfigError("the generated step needs the same bounded states at every stage")
        self.x_bounded = np.flatnonzero(bounded[:, 0])  # which of x_1..N's entries
        self.lbw, self.ubw = lbw, ubw
        self.dims = StepDims(N, nx, nu, nq, nz, n_p, n_p if p_sensitivity else 0, n,
                             int(self.x_bounded.size) * N, tr.n_w)

        # -- one interval: its dynamics and Jacobians (the C step eliminates z) ----------
        self.stage = self._stage_function(dyn, nx, nu, nz, n_p, p_sensitivity)
        stages = self.stage.map("emsmpc_stages", "serial", N, [3], [])

        # -- the stage data: everything of the QP that the linearisation point decides --
        w_sol = ca.MX.sym("w_sol", tr.n_w)
        q_ref = ca.MX.sym("q_ref", nq, N + 1)  # column k: stage k (C: row-major (N+1, nq))
        qd_ref = ca.MX.sym("qd_ref", nq, N + 1)
        r_prev = ca.MX.sym("r_prev", nu)
        p_pred = ca.MX.sym("p", n_p)
        shift = ca.MX.sym("shift")  # 1: RTI's shift and clip; 0: linearise at w_sol itself
        shift_src = np.rint(tr.shift(np.arange(tr.n_w, dtype=float))[0]).astype(int)
        w = ca.if_else(shift, ca.fmin(ca.fmax(w_sol[shift_src.tolist()], tr.lbw), tr.ubw),
                       w_sol)
        P = ca.MX.zeros(lay["p"].stop)
        P[lay["x0"]] = w[tr.x_idx[:, 0].tolist()]
        P[lay["q_ref"]] = ca.vec(q_ref)
        P[lay["qd_ref"]] = ca.vec(qd_ref)
        P[lay["u_prev"]] = r_prev
        P[lay["p"]] = p_pred

        def at(idx: np.ndarray) -> ca.MX:  # (rows, N) of w
            return ca.reshape(w[idx.T.ravel().tolist()], idx.shape[0], idx.shape[1])

        X_w = at(tr.x_idx)
        E, Jz, Rz, F = stages(X_w[:, :N], at(tr.u_idx), at(tr.xc_idx) if nz else ca.MX(0, N),
                              p_pred)
        w_s, P_s = tr.nlp["x"], tr.nlp["p"]
        grad = ca.Function("grad", [w_s, P_s], [ca.gradient(tr.nlp["f"], w_s)])(w, P)
        self.stage_data = ca.Function(
            "emsmpc_stage_data", [w_sol, q_ref, qd_ref, r_prev, p_pred, shift],
            [w, E, Jz, Rz, F, grad],
            ["w_sol", "q_ref", "qd_ref", "r_prev", "p", "shift"],
            ["w", "E", "Jz", "Rz", "F", "grad"])

        # -- the cost's constant Hessian, stage by stage ----------------------------------
        H = ca.Function("H", [w_s, P_s], [ca.hessian(tr.nlp["f"], w_s)[0]]).expand()(
            np.zeros(tr.n_w), np.zeros(P_s.shape[0]))
        self.cost_blocks = self._cost_blocks(tr, sparse_dense(H), N, nx, nu)
        self.output, self.drive = self._output_map(ctrl, curve, nu)
        self.u_cap = np.asarray(ctrl.safety.u_cap, float)  # (nu,) the safety ceiling
        self.ramp_rate = float(ctrl.safety.limits.ramp_rate)

    @staticmethod
    def _output_map(ctrl: RtiController | NmpcController, curve: Recruitment,
                    nu: int) -> tuple[ca.Function, ca.Function]:
        """(output, drive): the planned recruitment r -> the stimulation sent, through the
        curve's inverse, the threshold hold and the safety layer's static ceiling and rate
        limit (what the Python controller's to_stimulation, comfort and limiter do); and
        the stimulation sent -> its recruitment (to_drive), the next horizon's u_prev."""
        resp = ctrl.response
        cap = np.asarray(ctrl.safety.u_cap, float)
        du_max = float(ctrl.safety.limits.du_max)
        r, prev, u = ca.MX.sym("r", nu), ca.MX.sym("u_prev", nu), ca.MX.sym("u", nu)
        r_unit = ca.if_else(r > 0, ca.fmin(r, 1.0), 0.0)  # NaN > 0 is false: NaN -> 0
        u_unit = ca.if_else(u > 0, ca.fmin(u, 1.0), 0.0)
        if curve is Recruitment.PIECEWISE:
            thr = np.array([resp.muscles[g].u_thr for g in resp.stimulated])
            sat = np.array([resp.muscles[g].u_sat for g in resp.stimulated])
            stim = ca.if_else(r_unit > RECRUITMENT_ZERO, thr + r_unit * (sat - thr), 0.0)
            drive = ca.fmin(ca.fmax((u_unit - thr) / (sat - thr), 0.0), 1.0)
        else:
            stim, drive = r_unit, u_unit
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

        out = limit_expr(stim, prev, cap, du_max)  # the safety layer's limiter
        output = ca.Function("emsmpc_output", [r, prev, on, idle], [out, on_next, idle_next],
                             ["r", "u_prev", "on", "idle"], ["u", "on_next", "idle_next"])
        return output, ca.Function("emsmpc_drive", [u], [drive], ["u"], ["r"])

    @staticmethod
    def _cost_blocks(tr, H: np.ndarray, N: int, nx: int, nu: int) -> dict[str, np.ndarray]:
        """The Hessian H (n_w, n_w) as HPIPM's stage blocks on s_k = (x_k, v_k) and u_k:
        Q (N+1, ns, ns), S (N, nu, ns), R (N, nu, nu), ns = nx + nu. Stage 0's s_0 is
        fixed (the estimate and the previous control), so its Q is unused and its S moves
        r_0 by S_0 ds_0. Raises ConfigError when the cost couples different stages."""
        s_idx = np.vstack([tr.x_idx, tr.v_idx])  # (ns, N+1)
        stage_of = np.full(tr.n_w, -1)
        for k in range(N + 1):
            stage_of[s_idx[:, k]] = k
            if k < N:
                stage_of[tr.u_idx[:, k]] = k
        i, j = np.nonzero(H)
        if np.any(stage_of[i] < 0) or np.any(stage_of[i] != stage_of[j]):
            raise ConfigError("the generated step needs a cost that is a sum of stage costs "
                              "on (x_k, v_k, u_k)")
        Q = np.stack([H[np.ix_(s_idx[:, k], s_idx[:, k])] for k in range(N + 1)])
        S = np.stack([H[np.ix_(tr.u_idx[:, k], s_idx[:, k])] for k in range(N)])
        R = np.stack([H[np.ix_(tr.u_idx[:, k], tr.u_idx[:, k])] for k in range(N)])
        return {"Q": Q, "S": S, "R": R}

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
    def _stage_function(dyn: ca.Function, nx: int, nu: int, nz: int, n_p: int,
                        p_sensitivity: bool = True) -> ca.Function:
        """One interval: (x, u, z, p) -> (E (nx, 1+nx+nu+nps), Jz (nx, nz), Rz (nz, nz),
        F (nz, 1+nx+nu+nps)), dense: E = [x_end, dx_end/d(x, u), dx_end/dp], Jz =
        dx_end/dz, Rz = dres/dz, F = [res, dres/d(x, u), dres/dp]; without
        ``p_sensitivity`` (nps = 0) no dp columns. The C step eliminates the collocation
        states with them (LAPACK's or BLASFEO's LU: M = Rz^-1 F, E - Jz M; CasADi's
        generated sparse QR took 6 ms of L5's 8 ms stage data)."""
        x, u, z, p = (ca.SX.sym(s, k) for s, k in zip("xuzp", (nx, nu, nz, n_p), strict=True))
        x_end, res = dyn(x, u, z, p)
        xu = ca.vertcat(x, u)
        E = ca.horzcat(x_end, ca.jacobian(x_end, xu))
        F = ca.horzcat(res, ca.jacobian(res, xu))
        if p_sensitivity:
            E, F = ca.horzcat(E, ca.jacobian(x_end, p)), ca.horzcat(F, ca.jacobian(res, p))
        d = ca.densify
        return ca.Function("emsmpc_stage", [x, u, z, p],
                           [d(E), d(ca.jacobian(x_end, z)), d(ca.jacobian(res, z)), d(F)],
                           ["x", "u", "z", "p"], ["E", "Jz", "Rz", "F"])


def sparse_dense(M: ca.DM) -> np.ndarray:
    """A CasADi DM as a dense numpy array."""
    return np.asarray(ca.DM(M).full(), float)


__all__ = ["StepDims", "StepFunctions", "sparse_dense"]
