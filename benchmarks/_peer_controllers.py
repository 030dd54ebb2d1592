"""Two peer optimisers behind emsmpc's receding-horizon loop, for ``benchmarks/peers.py``.

Both are :class:`~emsmpc.controllers.receding.RecedingHorizonController` subclasses that
implement only :meth:`_plan` and :meth:`_reset_solver`: the state/disturbance estimator,
the fallbacks (shifted plan, ramp-down), the RoM guard and the safety limiter are the
base class's, exactly those of emsmpc's own controllers. Only the optimiser differs.

Both solve the horizon problem emsmpc's NMPC solves, the planning problem
``planning_problem(problem, "recruitment")``:

- controls r (nu,), the recruited fraction per group, in [pp.u_min, pp.u_max];
- the ODE ``pp.model.ode(x, r, p)`` (the DIRECT-recruitment variant of the model), p the
  model parameter vector (np,) that carries the estimated disturbance torque (p_hat of the
  EKF, set every sample), constant over the horizon;
- N = problem.N intervals of dt = problem.dt (s);
- stage cost, k = 0..N-1 (q in rad, qd in rad/s):
  (q_k - q_ref,k)' Wq (q_k - q_ref,k) + (qd_k - qd_ref,k)' Wv (qd_k - qd_ref,k)
  + r_k' R r_k + (r_k - r_{k-1})' S (r_k - r_{k-1}),  r_{-1} = u_prev (the recruitment of
  the stimulation applied in the last sample);
  terminal cost terminal_factor x the state terms at stage N; the weights are those of
  :func:`emsmpc.ocp.costs.tracking_cost` from ``problem.settings``;
- x_0 = x_hat; x_k in [problem.x_min, problem.x_max] for k = 1..N (RoM on q, activation
  in [0, 1], qd free).

Peers:

* :class:`DoMpcController` -- do-mpc's ``MPC`` with its defaults: orthogonal collocation
  (Radau, degree 2, one finite element per interval), Ipopt with MUMPS. Mapping: state
  ``x`` (nx,), input ``r`` (nu,), time-varying parameters ``q_ref`` and ``qd_ref`` (nq,)
  per stage (the reference window, N+1 values) and ``p`` (np,) (p_hat, the same value at
  every stage); ``lterm`` = the q, qd and R terms, ``mterm`` = the terminal cost,
  ``rterm`` = du' S du (do-mpc's own rate term: at k = 0 it is taken against its
  ``_u_prev`` parameter, which is set from ``mpc.u0``; we set ``mpc.u0 = u_prev`` before
  every ``make_step``, so the first stage's rate term is against the applied control,
  exactly as in emsmpc). Bounds: ``bounds`` on x and r. do-mpc's ``bounds`` leave the
  last interval (x_N and its collocation points) unbounded; ``use_terminal_bounds``
  bounds x_N, and the last interval's collocation points are bounded through the public
  ``lb_opt_x`` / ``ub_opt_x`` after ``setup`` (emsmpc bounds every collocation state).
  With those the problem is the same as emsmpc's on L5 (emsmpc's controllers use Radau
  degree 2 there too); on K1 emsmpc uses multiple shooting with one RK4 step per
  interval, do-mpc collocation: the same continuous problem, another discretisation.
  Warm start: do-mpc's own (the previous solution, unshifted; it also passes the
  previous multipliers, which Ipopt ignores at its default ``warm_start_init_point=no``).
  Cold start (first step, after a failure): ``set_initial_guess`` with x0 = x_hat,
  u0 = u_prev at every stage.
* :class:`OptiMsController` -- what a user writes by hand with ``casadi.Opti``: multiple
  shooting, x_{k+1} = F(x_k, r_k, p) with F = M explicit RK4 substeps of the ODE over dt
  (M = :func:`emsmpc.ocp.integrators.default_substeps` of the planning problem: K1 1,
  L5 30), the same cost and bounds (as Opti constraints), Ipopt with its defaults, built
  once with ``opti.parameter`` for x0, the reference window, u_prev and p. Warm start:
  the previous solution shifted by one stage (the last stage repeated), x_0 set to x_hat;
  primal only. Cold start as for do-mpc.

Both: Ipopt's output is silenced, and ``ipopt.max_wall_time`` is set to the controller's
deadline (s; the benchmark's relaxed 10 s), because a solve that takes longer is
discarded by the base class anyway (deadline fallback): it only bounds the run time.
After a failed solve the next one starts cold (emsmpc's NMPC does the same).
Per step they record the solver's own wall time (``t_wall_total`` of Ipopt's stats, s),
iterations and status, in :attr:`solver_log`.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import casadi as ca
import numpy as np

from emsmpc.controllers.receding import Plan, RecedingHorizonController, planning_problem
from emsmpc.ocp.costs import TrackingCost, tracking_cost
from emsmpc.ocp.integrators import default_substeps
from emsmpc.ocp.problems import Problem

#: Ipopt's console output off (the option set the brief and do-mpc's docs give).
QUIET_IPOPT = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"}
#: Keep CasADi's timers on without printing them (``t_wall_total`` in the stats).
RECORD_TIME = {"record_time": True}


def import_do_mpc() -> Any:
    """``import do_mpc`` without its warnings about optional features (ONNX, OPC UA,
    PyTorch) that the benchmark does not use."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc
    return do_mpc


def _cost(problem: Problem) -> TrackingCost:
    """The weights emsmpc's transcription uses for this problem."""
    m, s = problem.model, problem.settings
    return tracking_cost(m.nq, m.nu, s.Wq, s.Wv, s.R, s.S, s.terminal_factor)


class _PeerBase(RecedingHorizonController):
    """What both peers share: the planning problem, the weights, the solver log."""

    def _setup_common(self, problem: Problem) -> None:
        self.pp = planning_problem(problem, "recruitment")
        self.cost = _cost(self.pp)
        self.solver_log: list[dict[str, Any]] = []

    def _log(self, stats: dict[str, Any], wall_s: float) -> tuple[bool, str, int]:
        ok = bool(stats.get("success", False))
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        self.solver_log.append({"solver_wall_s": float(stats.get("t_wall_total", np.nan)),
                                "call_wall_s": wall_s, "iterations": iters,
                                "status": status, "success": ok})
        return ok, status, iters


class DoMpcController(_PeerBase):
    """do-mpc's MPC (orthogonal collocation + Ipopt) on the planning problem.

    Args:
        problem: the reference problem (K1, L5); N, dt and weights from its settings.
        deadline_s: s, the base class's deadline, also Ipopt's ``max_wall_time``.
        **kwargs: estimator, safety, offset_free (see the base class).
    """

    name = "do-mpc"

    def __init__(self, problem: Problem, deadline_s: float = 10.0, **kwargs: Any) -> None:
        do_mpc = import_do_mpc()
        self._setup_common(problem)
        pp, c = self.pp, self.cost
        m = pp.model
        nq, N = m.nq, problem.N
        model = do_mpc.model.Model("continuous", "SX")
        x = model.set_variable("_x", "x", shape=(m.nx, 1))
        r = model.set_variable("_u", "r", shape=(m.nu, 1))
        q_ref = model.set_variable("_tvp", "q_ref", shape=(nq, 1))
        qd_ref = model.set_variable("_tvp", "qd_ref", shape=(nq, 1))
        p = model.set_variable("_tvp", "p", shape=(m.np_, 1))
        model.set_rhs("x", m.ode(x, r, p))
        model.setup()

        mpc = do_mpc.controller.MPC(model)
        st = mpc.settings
        st.n_horizon = N
        st.t_step = problem.dt
        st.store_full_solution = False
        st.use_terminal_bounds = True  # bound x_N too (emsmpc does)
        st.nlpsol_opts = {**QUIET_IPOPT, **RECORD_TIME,
                          "ipopt.max_wall_time": float(deadline_s)}
        eq, ev = x[:nq] - q_ref, x[nq : 2 * nq] - qd_ref
        lterm = ca.bilin(ca.DM(c.Wq), eq, eq) + ca.bilin(ca.DM(c.Wv), ev, ev) + ca.bilin(
            ca.DM(c.R), r, r)
        mterm = c.terminal(x[:nq], x[nq : 2 * nq], q_ref, qd_ref)
        mpc.set_objective(lterm=lterm, mterm=mterm)
        du = model.u["r"] - mpc.u_prev["r"]
        mpc.set_rterm(rterm=ca.bilin(ca.DM(c.S), du, du))
        x_lo, x_hi = pp.x_min, pp.x_max
        mpc.bounds["lower", "_x", "x"] = x_lo
        mpc.bounds["upper", "_x", "x"] = x_hi
        mpc.bounds["lower", "_u", "r"] = pp.u_min
        mpc.bounds["upper", "_u", "r"] = pp.u_max
        self._tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda _t: self._tvp)
        with warnings.catch_warnings():  # casadi 3.8's notice on do-mpc's np.any(DM)
            warnings.simplefilter("ignore", FutureWarning)
            mpc.setup()
        # The last interval's collocation points ('_x', N, 0, :-1): bounded like the others.
        n_points = len(mpc.opt_x["_x", N, 0])
        for i in range(n_points - 1):
            mpc.lb_opt_x["_x", N, 0, i] = x_lo
            mpc.ub_opt_x["_x", N, 0, i] = x_hi
        self.mpc = mpc
        self._f = ca.Function("f", [mpc.nlp["x"], mpc.nlp["p"]], [mpc.nlp["f"]])
        self.n_w = int(mpc.n_opt_x)
        self.n_g = int(mpc.n_opt_lagr)
        super().__init__(problem, deadline_s=deadline_s, **kwargs)

    def _reset_solver(self) -> None:
        self._cold = True

    def objective(self) -> float:
        """The NLP objective at do-mpc's last iterate."""
        return float(self._f(self.mpc.opt_x_num, self.mpc.opt_p_num))

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        mpc, N = self.mpc, self.N
        q_ref, qd_ref = self.reference_window(t)
        for k in range(N + 1):
            self._tvp["_tvp", k, "q_ref"] = q_ref[k]
            self._tvp["_tvp", k, "qd_ref"] = qd_ref[k]
            self._tvp["_tvp", k, "p"] = p_hat
        if self._cold:
            mpc.x0 = x_hat
            mpc.u0 = u_prev
            mpc.set_initial_guess()
        mpc.u0 = u_prev  # do-mpc's _u_prev: the rate term's first stage
        t0 = time.perf_counter()
        mpc.make_step(np.asarray(x_hat, float).reshape(-1, 1))
        ok, status, iters = self._log(mpc.solver_stats, time.perf_counter() - t0)
        u = np.array(ca.horzcat(*mpc.opt_x_num["_u", :, 0]), dtype=float).T
        self._cold = not ok
        return Plan(u=u, success=ok, message=status, iterations=iters)


class OptiMsController(_PeerBase):
    """A hand-written ``casadi.Opti`` NMPC: multiple shooting, RK4, Ipopt.

    Args:
        problem: the reference problem (K1, L5); N, dt and weights from its settings.
        deadline_s: s, the base class's deadline, also Ipopt's ``max_wall_time``.
        substeps: RK4 substeps per interval; default ``default_substeps`` of the planning
            problem.
        expand: Ipopt's ``expand`` (MX graph -> SX before solving).
        **kwargs: estimator, safety, offset_free (see the base class).
    """

    name = "opti-ms-ipopt"

    def __init__(self, problem: Problem, deadline_s: float = 10.0, substeps: int | None = None,
                 expand: bool = False, **kwargs: Any) -> None:
        self._setup_common(problem)
        pp, c = self.pp, self.cost
        m = pp.model
        nx, nu, nq, N = m.nx, m.nu, m.nq, problem.N
        self.substeps = substeps or default_substeps(pp)
        self.expand = expand

        # One interval: M classic RK4 steps with the control and p held.
        xs, us, ps = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", m.np_)
        h = problem.dt / self.substeps
        xe = xs
        for _ in range(self.substeps):
            k1 = m.ode(xe, us, ps)
            k2 = m.ode(xe + 0.5 * h * k1, us, ps)
            k3 = m.ode(xe + 0.5 * h * k2, us, ps)
            k4 = m.ode(xe + h * k3, us, ps)
            xe = xe + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        F = ca.Function("F", [xs, us, ps], [xe])

        opti = ca.Opti()
        X = opti.variable(nx, N + 1)
        U = opti.variable(nu, N)
        x0 = opti.parameter(nx)
        Qr = opti.parameter(nq, N + 1)
        Qdr = opti.parameter(nq, N + 1)
        up = opti.parameter(nu)
        p = opti.parameter(m.np_)
        Wq, Wv, R, S = (ca.DM(W) for W in (c.Wq, c.Wv, c.R, c.S))
        J = 0
        for k in range(N):
            eq, ev = X[:nq, k] - Qr[:, k], X[nq : 2 * nq, k] - Qdr[:, k]
            du = U[:, k] - (up if k == 0 else U[:, k - 1])
            J += ca.bilin(Wq, eq, eq) + ca.bilin(Wv, ev, ev) + ca.bilin(R, U[:, k], U[:, k])
            J += ca.bilin(S, du, du)
            opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], p))
        eq, ev = X[:nq, N] - Qr[:, N], X[nq : 2 * nq, N] - Qdr[:, N]
        J += c.terminal_factor * (ca.bilin(Wq, eq, eq) + ca.bilin(Wv, ev, ev))
        opti.minimize(J)
        opti.subject_to(X[:, 0] == x0)
        lo_u, hi_u = np.tile(pp.u_min[:, None], N), np.tile(pp.u_max[:, None], N)
        opti.subject_to(opti.bounded(lo_u, U, hi_u))
        x_lo, x_hi = pp.x_min, pp.x_max
        fin = np.flatnonzero(np.isfinite(x_lo) & np.isfinite(x_hi))  # q and activations
        opti.subject_to(opti.bounded(np.tile(x_lo[fin, None], N), X[fin.tolist(), 1:],
                                     np.tile(x_hi[fin, None], N)))
        opti.solver("ipopt", {"print_time": 0, "expand": expand, **RECORD_TIME},
                    {"print_level": 0, "sb": "yes", "max_wall_time": float(deadline_s)})
        self.opti, self.X, self.U = opti, X, U
        self._objective = float("nan")
        self._par = (x0, Qr, Qdr, up, p)
        self.n_w = int(opti.nx)
        self.n_g = int(opti.ng)
        super().__init__(problem, deadline_s=deadline_s, **kwargs)

    def objective(self) -> float:
        """The NLP objective at the last solve's iterate."""
        return self._objective

    def _reset_solver(self) -> None:
        self._x_prev: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        opti, X, U, N = self.opti, self.X, self.U, self.N
        x0, Qr, Qdr, up, p = self._par
        q_ref, qd_ref = self.reference_window(t)
        opti.set_value(x0, x_hat)
        opti.set_value(Qr, q_ref.T)
        opti.set_value(Qdr, qd_ref.T)
        opti.set_value(up, u_prev)
        opti.set_value(p, p_hat)
        if self._x_prev is None:
            xg, ug = np.tile(x_hat[:, None], N + 1), np.tile(u_prev[:, None], N)
        else:
            xg = np.hstack([self._x_prev[:, 1:], self._x_prev[:, -1:]])
            ug = np.hstack([self._u_prev[:, 1:], self._u_prev[:, -1:]])
            xg[:, 0] = x_hat
        opti.set_initial(X, xg)
        opti.set_initial(U, ug)
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
            value = sol.value
        except RuntimeError:  # Ipopt did not succeed: Opti raises; the iterate is in debug
            value = opti.debug.value
        ok, status, iters = self._log(opti.stats(), time.perf_counter() - t0)
        self._objective = float(value(opti.f))
        xs = np.asarray(value(X), float).reshape(X.shape)
        us = np.asarray(value(U), float).reshape(U.shape)
        if ok:
            self._x_prev, self._u_prev = xs, us
        else:
            self._reset_solver()
        return Plan(u=us.T.copy(), success=ok, message=status, iterations=iters)
