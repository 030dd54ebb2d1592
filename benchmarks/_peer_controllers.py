"""Three peer optimisers behind emsmpc's receding-horizon loop, for ``benchmarks/peers.py``.

All are :class:`~emsmpc.controllers.receding.RecedingHorizonController` subclasses that
implement only :meth:`_plan` and :meth:`_reset_solver`: the state/disturbance estimator,
the fallbacks (shifted plan, ramp-down), the RoM guard and the safety limiter are the
base class's, exactly those of emsmpc's own controllers. Only the optimiser differs.

All solve the horizon problem emsmpc's NMPC solves, the planning problem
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
* :class:`AcadosController` -- acados's real-time iteration (SQP_RTI, Gauss-Newton,
  partial condensing HPIPM), the previous control as extra states for the rate term;
  integrator by stiffness (L5: IRK Radau IIA = emsmpc's Radau collocation; K1: emsmpc's
  RK4 step as discrete dynamics). Optional: needs ``pip install -e .[acados]``
  (:mod:`_acados` sets it up); see the class.

The two Ipopt peers: Ipopt's output is silenced, and ``ipopt.max_wall_time`` is set to
the controller's deadline (s; the benchmark's relaxed 10 s), because a solve that takes
longer is discarded by the base class anyway (deadline fallback): it only bounds the run
time. After a failed solve the next one starts cold (emsmpc's NMPC does the same). Per
step they record the solver's own wall time (``t_wall_total`` of Ipopt's stats, s),
iterations and status, in :attr:`solver_log`.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import time
import warnings
from typing import Any

import casadi as ca
import numpy as np

from emsmpc.controllers.receding import Plan, RecedingHorizonController, planning_problem
from emsmpc.ocp.costs import TrackingCost, tracking_cost
from emsmpc.ocp.integrators import default_substeps, rk4
from emsmpc.ocp.problems import Problem
from emsmpc.ocp.transcription import Scheme, controller_transcription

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


#: acados IRK: the previous control s is a state with s' = LAG_RATE / dt (r - s). Radau
#: IIA's stability function is ~2 / (h lambda) for large h lambda (L-stable), so over one
#: interval s_{k+1} = r_k + O(2 / LAG_RATE) (s_k - r_k): 2e-6 of the rate, an exact
#: "u_prev as state" to that accuracy (measured in ``benchmarks/peers.py``'s agreement).
LAG_RATE = 1e6
#: acados ERK (classical RK4, M steps per interval): s' = RK4_LAG / h (r - s) with h = dt / M
#: puts h lambda at the minimum of RK4's stability polynomial on the real axis,
#: R(-1.596) = 0.270, so s_{k+1} = r_k + 0.270^M (s_k - r_k): exact to 1e-17 for L5's
#: M = 30 (and stable: RK4's limit is 2.785).
RK4_LAG = 1.596
#: Solver options the peer sets unless ``options`` says otherwise: HPIPM's SPEED_ABS mode
#: (absolute tolerances only). Measured on L5 (2 x 2 s, interleaved, loaded machine):
#: time_qp median 2.0 ms against 3.8 (BALANCE, acados's default) and 3.0 (SPEED), the
#: worst joint's RMSE equal to 1e-5 deg.
DEFAULT_OPTIONS = {"hpipm_mode": "SPEED_ABS"}
#: SQP-RTI iterations of a cold start (first step, after a failure): emsmpc's RTI starts
#: from a converged NLP solve too.
COLD_ITERATIONS = 20


class AcadosController(_PeerBase):
    """acados real-time iteration (SQP_RTI, Gauss-Newton, HPIPM) on the planning problem.

    The same horizon problem as the other peers (see the module docstring), mapped to
    acados's OCP form with extra states, x_aug = [x, s, d] (nx + nu + nq,): the previous
    control s_k = r_{k-1}, s_0 = u_prev, so that the rate term is a stage term; and the
    disturbance torque d (the entries of p that the estimator moves every sample),
    constant over the horizon, d_0 = p_hat's, so that the feedback phase takes the new
    estimate through x0 (to first order, as emsmpc's RTI takes it; with d as a
    parameter set in the preparation the estimate lagged one sample: L5 RMSE 1.18
    against 0.78 deg over 1 s, measured). The other entries of p are parameters:

    - cost LINEAR_LS, y = [q, qd, r, r - s] (2 nq + 2 nu,), W = 2 blkdiag(Wq, Wv, R, S) / dt
      (acados takes 1/2 ||y - y_ref||^2_W scaled by the interval dt, so the objective
      equals emsmpc's); terminal y_e = [q, qd], W_e = 2 terminal_factor blkdiag(Wq, Wv);
      yref per stage from the reference window (``solver.set(k, "yref", ...)``);
    - p (np,) = p_hat at every stage (``solver.set(k, "p", ...)``), its disturbance
      entries unused (d replaces them);
    - x bounds on the finite entries of [x_min, x_max] (RoM on q, activations) for
      k = 1..N (``idxbx`` and ``idxbx_e``), r bounds for k = 0..N-1, x_aug,0 = [x_hat,
      u_prev, d_hat] through the stage-0 bounds.

    Integrators (``integrator``):

    - "IRK": acados's implicit Runge-Kutta on the continuous ODE, Gauss-Radau IIA with
      ``stages`` stages and one step per interval, which is emsmpc's Radau collocation
      of degree ``stages`` (the L5 controllers' discretisation: stiff, ~3700 1/s); s
      follows r through the fast lag :data:`LAG_RATE` (exact to 2e-6 of the rate);
    - "ERK": acados's explicit RK4 (4 stages) with ``substeps`` steps per interval on
      the continuous ODE (default ``default_substeps``: L5 30, for stability); s follows
      r through the lag :data:`RK4_LAG` (exact to 0.27^substeps of the rate, so only for
      substeps >= 10);
    - "DISCRETE": a discrete model x_{k+1} = F(x_k, r_k, p) with F = ``substeps``
      classical RK4 steps (emsmpc's :func:`~emsmpc.ocp.integrators.rk4`, the same
      numbers as acados's ERK) and s_{k+1} = r_k exactly. The Jacobian is generated
      from the whole F: fine for K1's one substep, not for L5's 30 (57 MB of C for
      the Jacobian, measured; gcc did not finish);
    - "auto" (default): the discretisation emsmpc's own controllers use
      (:func:`~emsmpc.ocp.transcription.controller_transcription`): K1 DISCRETE with
      one RK4 step (emsmpc's multiple shooting), L5 IRK (emsmpc's Radau collocation).

    One SQP_RTI iteration per sample, split as emsmpc's RTI splits it when the loop calls
    :meth:`prepare` after sending a command (``emsmpc.sim.closed_loop`` does): the
    preparation (``rti_phase`` 1: linearise, condense) then, and only the feedback
    (``rti_phase`` 2: x0 and the QP) inside :meth:`step`; without :meth:`prepare`, both
    in one ``solve`` (``rti_phase`` 0). Warm start: the previous solution shifted by one
    stage (``shift``; else the unshifted one, acados's default). Cold starts (first
    step, after a failure): :data:`COLD_ITERATIONS` RTI iterations from x_hat and u_prev
    at every stage.

    The generated solver is cached (``<emsmpc cache>/acados/<model>``, keyed by a hash of
    everything it is built from) and loaded without code generation or make when it
    exists. Per step :attr:`solver_log` holds acados's own timers of the whole iteration
    (s: ``time_tot_s``, ``time_lin_s``, ``time_sim_s``, ``time_qp_s``, both phases),
    ``solver_wall_s`` (acados's time inside :meth:`step`), ``prep_wall_s`` and
    ``call_wall_s`` (the preparation and the step's call, wall time), the QP iterations
    and the status.

    Args:
        problem: the reference problem (K1, L5); N, dt and weights from its settings.
        deadline_s: s, the base class's deadline.
        integrator: "auto", "IRK", "ERK" or "DISCRETE" (see above).
        stages: IRK stages (Radau IIA), default the controllers' collocation degree.
        substeps: ERK, DISCRETE: RK4 steps per interval, default ``default_substeps``.
        qp_solver: acados's ``qp_solver`` (PARTIAL_CONDENSING_HPIPM, FULL_CONDENSING_HPIPM,
            FULL_CONDENSING_QPOASES, ...).
        cond_n: partial condensing horizon (``qp_solver_cond_N``), default N (no
            condensing: HPIPM's Riccati on the full horizon).
        shift: shift the previous solution by one stage before each solve.
        options: more ``ocp.solver_options`` attributes, set as given (e.g.
            ``{"hpipm_mode": "BALANCE", "sim_method_newton_iter": 1}``), over
            :data:`DEFAULT_OPTIONS` (HPIPM solvers only).
        **kwargs: estimator, safety, offset_free (see the base class).
    """

    name = "acados"

    def __init__(self, problem: Problem, deadline_s: float = 10.0, integrator: str = "auto",
                 stages: int | None = None, substeps: int | None = None,
                 qp_solver: str = "PARTIAL_CONDENSING_HPIPM", cond_n: int | None = None,
                 shift: bool = True, options: dict[str, Any] | None = None,
                 **kwargs: Any) -> None:
        from _acados import acados_template, package_dir
        from _acados import version as acados_version

        from emsmpc.codegen import cache_dir

        at = acados_template()
        self._setup_common(problem)
        pp, c = self.pp, self.cost
        if c.L1 is not None:
            raise ValueError("the acados peer maps quadratic costs only (L1 is set)")
        m = pp.model
        nx, nu, nq, N, dt = m.nx, m.nu, m.nq, problem.N, problem.dt
        tr = controller_transcription(pp)
        if integrator == "auto":
            integrator = "IRK" if tr.scheme is Scheme.COLLOCATION else "DISCRETE"
        if integrator not in ("IRK", "ERK", "DISCRETE"):
            raise ValueError(f"integrator must be 'auto', 'IRK', 'ERK' or 'DISCRETE', got "
                             f"{integrator!r}")
        self.integrator = integrator
        self.stages = int(stages or tr.degree) if integrator == "IRK" else None
        self.substeps = (int(substeps or default_substeps(pp)) if integrator != "IRK"
                         else None)
        if integrator == "ERK" and self.substeps < 10:
            raise ValueError("ERK's rate state is exact to 0.27^substeps: use substeps >= 10 "
                             "or DISCRETE")
        self.qp_solver, self.shift = qp_solver, shift
        self.cond_n = int(cond_n or N)
        # The disturbance torque (the entries of p the estimator moves every sample) as
        # constant states d, so that the feedback phase takes the new estimate through
        # x0, to first order as emsmpc's RTI does; the rest of p stays a parameter.
        self.d_slice = slice(m.n_stim, m.n_stim + nq)
        nd = nq
        self.nx_aug, self.ny = nx + nu + nd, 2 * nq + 2 * nu

        xs, s = ca.SX.sym("x", nx), ca.SX.sym("r_prev", nu)
        d = ca.SX.sym("tau_dist", nd)
        r, p = ca.SX.sym("r", nu), ca.SX.sym("p", m.np_)
        p_eff = ca.vertcat(p[: m.n_stim], d, p[m.n_stim + nq :])
        ode = m.ode(xs, r, p_eff)
        model = at.AcadosModel()
        model.x, model.u, model.p = ca.vertcat(xs, s, d), r, p
        if integrator == "DISCRETE":
            model.disc_dyn_expr = ca.vertcat(rk4(m, dt, self.substeps)(xs, r, p_eff), r, d)
        else:
            lag = LAG_RATE / dt if integrator == "IRK" else RK4_LAG * self.substeps / dt
            f = ca.vertcat(ode, lag * (r - s), ca.SX.zeros(nd))
            model.xdot = ca.SX.sym("xdot", self.nx_aug)
            model.f_expl_expr, model.f_impl_expr = f, model.xdot - f

        x_lo, x_hi = pp.x_min, pp.x_max
        fin = np.flatnonzero(np.isfinite(x_lo) & np.isfinite(x_hi))  # q and activations
        Wq, Wv, R, S = (np.atleast_2d(np.asarray(W, float)) for W in (c.Wq, c.Wv, c.R, c.S))
        W = 2.0 * _blkdiag(Wq, Wv, R, S) / dt
        W_e = 2.0 * c.terminal_factor * _blkdiag(Wq, Wv)
        Vx = np.zeros((self.ny, self.nx_aug))
        Vx[: 2 * nq, : 2 * nq] = np.eye(2 * nq)
        Vx[2 * nq + nu :, nx : nx + nu] = -np.eye(nu)
        Vu = np.zeros((self.ny, nu))
        Vu[2 * nq : 2 * nq + nu] = np.eye(nu)
        Vu[2 * nq + nu :] = np.eye(nu)
        Vx_e = np.zeros((2 * nq, self.nx_aug))
        Vx_e[:, : 2 * nq] = np.eye(2 * nq)

        # Everything the generated code depends on -> its cache key.
        fingerprint = {
            # the installation too: the generated json names its library folder
            "problem": problem.name, "acados": [acados_version(), str(package_dir())],
            "N": N, "dt": dt,
            "integrator": integrator, "stages": self.stages, "substeps": self.substeps,
            "lag": [LAG_RATE, RK4_LAG], "qp_solver": qp_solver, "cond_n": self.cond_n,
            "options": {**(DEFAULT_OPTIONS if "HPIPM" in qp_solver else {}), **(options or {})},
            "W": W.tolist(), "W_e": W_e.tolist(), "fin": fin.tolist(),
            "x_lo": x_lo[fin].tolist(), "x_hi": x_hi[fin].tolist(),
            "u": [pp.u_min.tolist(), pp.u_max.tolist()],
            "ode": hashlib.sha256(ca.Function("f", [xs, r, d, p], [ode]).serialize().encode())
            .hexdigest(),
        }
        key = hashlib.sha256(json.dumps(fingerprint, sort_keys=True).encode()).hexdigest()[:12]
        model.name = f"emsmpc_{problem.name.lower()}_{integrator.lower()}_{key}"
        export = cache_dir() / "acados" / model.name
        self.export_dir = export

        ocp = at.AcadosOcp()
        ocp.model = model
        ocp.dims.N = N
        ocp.parameter_values = np.asarray(m.p_nominal, float)
        ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
        ocp.cost.W, ocp.cost.Vx, ocp.cost.Vu = W, Vx, Vu
        ocp.cost.yref = np.zeros(self.ny)
        ocp.cost.W_e, ocp.cost.Vx_e, ocp.cost.yref_e = W_e, Vx_e, np.zeros(2 * nq)
        cons = ocp.constraints
        cons.x0 = np.concatenate([problem.x0, np.zeros(nu), m.p_nominal[self.d_slice]])
        cons.idxbx, cons.lbx, cons.ubx = fin, x_lo[fin], x_hi[fin]
        cons.idxbx_e, cons.lbx_e, cons.ubx_e = fin, x_lo[fin], x_hi[fin]
        cons.idxbu, cons.lbu, cons.ubu = np.arange(nu), pp.u_min, pp.u_max
        o = ocp.solver_options
        o.tf = N * dt
        o.nlp_solver_type, o.hessian_approx = "SQP_RTI", "GAUSS_NEWTON"
        o.qp_solver = qp_solver
        if qp_solver.startswith("PARTIAL"):
            o.qp_solver_cond_N = self.cond_n
        o.qp_solver_iter_max = 100
        o.print_level = 0
        if integrator == "DISCRETE":
            o.integrator_type = "DISCRETE"
        elif integrator == "ERK":
            o.integrator_type = "ERK"
            o.sim_method_num_stages, o.sim_method_num_steps = 4, self.substeps
        else:
            o.integrator_type = "IRK"
            o.collocation_type = "GAUSS_RADAU_IIA"
            o.sim_method_num_stages, o.sim_method_num_steps = self.stages, 1
        self.options = {**(DEFAULT_OPTIONS if "HPIPM" in qp_solver else {}), **(options or {})}
        for k, v in self.options.items():
            setattr(o, k, v)
        ocp.code_export_directory = str(export)
        json_file = export / "ocp.json"
        lib = export / f"libacados_ocp_solver_{model.name}.so"
        self.cached = lib.exists() and json_file.exists()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):  # the template's notices
            self.solver = at.AcadosOcpSolver(ocp, json_file=str(json_file),
                                             build=not self.cached, generate=not self.cached,
                                             verbose=False)
        self.codegen_build_s = 0.0 if self.cached else time.perf_counter() - t0
        self.glue = _AcadosGlue(self.solver, N, self.nx_aug, nu, self.ny, nq, m.np_)
        self.n_w = (N + 1) * self.nx_aug + N * nu
        self.n_g = (N + 1) * self.nx_aug
        super().__init__(problem, deadline_s=deadline_s, **kwargs)

    def objective(self) -> float:
        """acados's cost at its current iterate (emsmpc's objective, see above)."""
        return float(self.solver.get_cost())

    def _reset_solver(self) -> None:
        self._cold = True
        self._prepared: tuple[float, float, np.ndarray] | None = None
        self._guess_ready = False

    def _set_window(self, t: float, p: np.ndarray) -> None:
        """References of the window from t (s) and p (np,) at every stage."""
        N, nq = self.N, self.pp.model.nq
        q_ref, qd_ref = self.reference_window(t)
        self.glue.yref[:, :nq], self.glue.yref[:, nq : 2 * nq] = q_ref[:N], qd_ref[:N]
        self.glue.set_yref(q_ref[N], qd_ref[N])
        self.glue.set_params(p)

    def _shift_guess(self) -> None:
        """The previous solution (in glue.x, glue.u) shifted by one stage -> acados."""
        g = self.glue
        if self.shift:
            g.x[:-1], g.u[:-1] = g.x[1:].copy(), g.u[1:].copy()
            g.put_iterate()
        self._guess_ready = True

    def prepare(self, t: float) -> float:
        """acados's preparation phase (``rti_phase`` 1) for the sample at t (s), after
        the last command went out, as emsmpc's RTI does: references of the window from
        t + delay, p = the last sample's disturbance estimate (the new one arrives with
        the measurement; acados's feedback phase cannot take it, emsmpc's takes it to
        first order), the shifted guess, then linearise and condense. The feedback phase
        (rti_phase 2: x0, the QP) runs in :meth:`step`. Returns the wall time, s (0 when
        a cold start is due: then :meth:`step` does everything)."""
        if self._cold:
            self._prepared = None
            return 0.0
        t0 = time.perf_counter()
        t_plan = t + self.delay_estimate_s
        p = self.estimator.p if self.offset_free else self.pp.model.p_nominal
        self._set_window(t_plan, np.asarray(p, float))
        self._shift_guess()
        g = self.glue
        g.set_phase(1)
        status = g.solve()
        times = g.times()
        g.set_phase(0)
        elapsed = time.perf_counter() - t0
        self._prepared = (t_plan, elapsed, times) if status == 0 else None
        return elapsed if status == 0 else 0.0

    def _plan(self, t: float, x_hat: np.ndarray, p_hat: np.ndarray, u_prev: np.ndarray) -> Plan:
        g = self.glue
        prepared, self._prepared = self._prepared, None
        t0 = time.perf_counter()
        early = prepared is not None and abs(prepared[0] - t) <= 1e-9 * max(1.0, abs(t))
        times = np.zeros(4)
        if early:
            g.set_x0(np.concatenate([x_hat, u_prev, p_hat[self.d_slice]]))
            g.set_phase(2)
            status = g.solve()
            g.set_phase(0)
            # Each phase sets its own timers and leaves the others as they were:
            # preparation time_tot, time_lin, time_sim; feedback time_tot, time_qp.
            fb, pr = g.times(), prepared[2]
            times = np.array([pr[0] + fb[0], pr[1], pr[2], fb[3]])
            iterations = 1
        else:
            self._set_window(t, np.asarray(p_hat, float))
            g.set_x0(np.concatenate([x_hat, u_prev, p_hat[self.d_slice]]))
            if self._cold:
                self.solver.reset()
                g.x[:] = g.x0
                g.u[:] = u_prev
                g.put_iterate()
                iterations = COLD_ITERATIONS
            else:
                if not self._guess_ready:
                    self._shift_guess()
                iterations = 1
            status = 0
            for _ in range(iterations):
                status = g.solve()
                times += g.times()
                if status != 0:
                    break
        self._guess_ready = False
        g.take_iterate()
        wall = time.perf_counter() - t0
        ok = status == 0 and bool(np.all(np.isfinite(g.u)) and np.all(np.isfinite(g.x)))
        message = "ok" if ok else f"acados status {status}"
        prep_wall = prepared[1] if early else 0.0
        self.solver_log.append({
            "solver_wall_s": float(times[0]) - (float(prepared[2][0]) if early else 0.0),
            "time_tot_s": float(times[0]), "time_lin_s": float(times[1]),
            "time_sim_s": float(times[2]), "time_qp_s": float(times[3]),
            "prep_wall_s": prep_wall, "call_wall_s": wall, "prepared_early": early,
            "iterations": iterations, "qp_iterations": g.last_qp_iterations(),
            "status": message, "success": ok})
        self._cold = not ok
        return Plan(u=g.u.copy(), success=ok, message=message, iterations=iterations,
                    prep_time_s=prep_wall, feedback_time_s=wall if early else 0.0,
                    prepared_early=early)


class _AcadosGlue:
    """The few acados C calls of a step, with their arguments prepared once.

    ``AcadosOcpSolver.set``/``get`` look the C function up, set its argument types and
    query the field's dimension on every call (~25 us each, ~160 calls per step: 4 ms of
    the K1 step measured, against 0.7 ms inside acados). These are the same C functions
    (``ocp_nlp_cost_model_set``, ``ocp_nlp_constraints_model_set``, ``ocp_nlp_out_set``
    / ``_get``, ``<model>_acados_update_params`` / ``_solve``, ``ocp_nlp_get``), called
    with ctypes objects built once that point into preallocated arrays.

    Arrays: x (N+1, nx_aug), u (N, nu): the iterate taken from / put into acados; yref
    (N, ny) the stage references (the r and r - s entries stay 0), yref_e (2 nq,);
    x0 (nx_aug,); p (np,).
    """

    def __init__(self, solver: Any, N: int, nx_aug: int, nu: int, ny: int, nq: int,
                 n_p: int) -> None:
        from ctypes import byref, c_char_p, c_int, c_void_p

        lib, name = solver.shared_lib, solver.model_name
        self.solver, self.N, self.nq = solver, N, nq
        cfg, dims = c_void_p(solver.nlp_config), c_void_p(solver.nlp_dims)
        nlp_in, out = c_void_p(solver.nlp_in), c_void_p(solver.nlp_out)
        self._capsule = c_void_p(solver.capsule)
        stage = [c_int(k) for k in range(N + 1)]
        field = {k: c_char_p(k.encode()) for k in ("x", "u", "yref", "lbx", "ubx")}
        self.x, self.u = np.zeros((N + 1, nx_aug)), np.zeros((N, nu))
        self.yref, self.yref_e = np.zeros((N, ny)), np.zeros(2 * nq)
        self.x0, self.p = np.zeros(nx_aug), np.zeros(n_p)
        self._stats = np.zeros(4)

        def ptr(a: np.ndarray, k: int | None = None) -> c_void_p:
            return c_void_p(a.ctypes.data + (0 if k is None else k * a.strides[0]))

        cost_set, cons_set = lib.ocp_nlp_cost_model_set, lib.ocp_nlp_constraints_model_set
        out_set, out_get = lib.ocp_nlp_out_set, lib.ocp_nlp_out_get
        for f in (cost_set, cons_set, out_set, out_get):
            f.argtypes = None  # the arguments below are ctypes objects already
        self._yref = [(cost_set, (cfg, dims, nlp_in, stage[k], field["yref"],
                                  ptr(self.yref, k))) for k in range(N)]
        self._yref.append((cost_set, (cfg, dims, nlp_in, stage[N], field["yref"],
                                      ptr(self.yref_e))))
        self._x0 = [(cons_set, (cfg, dims, nlp_in, stage[0], field[b], ptr(self.x0)))
                    for b in ("lbx", "ubx")]
        params = getattr(lib, f"{name}_acados_update_params")
        params.argtypes = None
        self._params = [(params, (self._capsule, stage[k], ptr(self.p), c_int(n_p)))
                        for k in range(N + 1)]

        def iterate(f: Any) -> list[tuple[Any, tuple]]:
            return ([(f, (cfg, dims, out, stage[k], field["x"], ptr(self.x, k)))
                     for k in range(N + 1)]
                    + [(f, (cfg, dims, out, stage[k], field["u"], ptr(self.u, k)))
                       for k in range(N)])

        self._put, self._take = iterate(out_set), iterate(out_get)
        self._solve = getattr(lib, f"{name}_acados_solve")
        self._solve.argtypes, self._solve.restype = [c_void_p], c_int
        get = lib.ocp_nlp_get
        get.argtypes = None
        sol = c_void_p(solver.nlp_solver)
        self._times = [(get, (cfg, sol, c_char_p(k.encode()), ptr(self._stats[i:])))
                       for i, k in enumerate(("time_tot", "time_lin", "time_sim", "time_qp"))]
        opts_set = lib.ocp_nlp_solver_opts_set
        opts_set.argtypes = None
        self._phase_values = [c_int(i) for i in range(3)]
        self._phase = [(opts_set, (cfg, c_void_p(solver.nlp_opts), c_char_p(b"rti_phase"),
                                   byref(v))) for v in self._phase_values]
        # acados's statistics table, as get_stats("qp_iter") reads it: (stat_n + 1,
        # min(stat_m, sqp_iter + 1)) row-major; row 2 the QP iterations under SQP_RTI.
        self._ints = np.zeros(3, dtype=np.int64)
        for i, k in enumerate(("stat_m", "stat_n")):
            get(cfg, sol, c_char_p(k.encode()), ptr(self._ints[i:]))
        self._table = np.zeros(int(self._ints[0]) * (int(self._ints[1]) + 1))
        self._sqp_iter = (get, (cfg, sol, c_char_p(b"sqp_iter"), ptr(self._ints[2:])))
        self._statistics = (get, (cfg, sol, c_char_p(b"statistics"), ptr(self._table)))

    def set_phase(self, phase: int) -> None:
        """``rti_phase``: 0 both (one whole RTI iteration), 1 preparation, 2 feedback."""
        f, args = self._phase[phase]
        f(*args)

    @staticmethod
    def _call(calls: list[tuple[Any, tuple]]) -> None:
        for f, args in calls:
            f(*args)

    def set_yref(self, q_ref_n: np.ndarray, qd_ref_n: np.ndarray) -> None:
        """Stage references from :attr:`yref`; terminal [q_ref_N, qd_ref_N] (rad, rad/s)."""
        self.yref_e[: self.nq], self.yref_e[self.nq :] = q_ref_n, qd_ref_n
        self._call(self._yref)

    def set_params(self, p: np.ndarray) -> None:
        """p (np,) at every stage."""
        self.p[:] = p
        self._call(self._params)

    def set_x0(self, x0: np.ndarray) -> None:
        """The stage-0 bounds lbx = ubx = x0 (nx_aug,)."""
        self.x0[:] = x0
        self._call(self._x0)

    def put_iterate(self) -> None:
        """:attr:`x`, :attr:`u` -> acados's iterate."""
        self._call(self._put)

    def take_iterate(self) -> None:
        """acados's iterate -> :attr:`x`, :attr:`u`."""
        self._call(self._take)

    def solve(self) -> int:
        """One acados solve (one SQP_RTI iteration); its status (0 = success)."""
        return int(self._solve(self._capsule))

    def times(self) -> np.ndarray:
        """acados's timers of the last solve (s): time_tot, time_lin, time_sim, time_qp."""
        self._call(self._times)
        return self._stats.copy()

    def last_qp_iterations(self) -> int:
        """QP solver iterations of the last solve (acados's statistics table)."""
        self._call([self._sqp_iter, self._statistics])
        m, n = int(self._ints[0]), int(self._ints[1])
        cols = min(m, int(self._ints[2]) + 1)
        return int(self._table[: (n + 1) * cols].reshape(n + 1, cols)[2].sum())


def _blkdiag(*blocks: np.ndarray) -> np.ndarray:
    """The block-diagonal matrix of square blocks."""
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        out[i : i + b.shape[0], i : i + b.shape[0]] = b
        i += b.shape[0]
    return out
