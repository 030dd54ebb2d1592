"""Direct transcriptions of a problem into one parametric NLP, built once.

Two schemes from the same description (model ODE, cost, bounds):

* Multiple shooting (``"ms"``): x_{k+1} = F(x_k, u_k), F = M explicit RK4 substeps over
  dt (:func:`~emsmpc.ocp.integrators.rk4`). M defaults to the substeps that are stable
  along the reference (:func:`~emsmpc.ocp.integrators.default_substeps`): K1 1, L5 30,
  so collocation is the better choice there.
* Direct collocation (``"collocation"``): on each interval a degree-d polynomial through
  x_k and d collocation states, Radau (default, stiffly accurate and L-stable) or
  Legendre points; the ODE holds at the collocation points, continuity at the ends
  (:func:`~emsmpc.ocp.integrators.collocation_interval`).

Decision variables are ordered stage by stage, w = [x_0, v_0, u_0, (X^c_0), x_1, v_1,
u_1, ..., x_N, v_N], and the constraints likewise: per stage k the gap x_{k+1} - x_end,k,
v_{k+1} - u_k, then stage k's path constraints (for k = 0 first x_0 - x0, v_0 - u_prev;
the collocation residuals), then stage N's (periodicity). v_k is the previous
control lifted into the stage state, so the smoothness term du_k = u_k - v_k lives in
one stage: the cost and constraints then couple only neighbouring stages through the
dynamics, which is the optimal-control structure fatrop (and a Riccati-based QP)
exploits. The NLP is parametric in

    P = [x0 (nx), q_ref (nq, N+1), qd_ref (nq, N+1), u_prev (nu), p (np)]   (column-major)

so one build serves every start state, reference window, previous control and model
parameter. The stage Function is SX (the ODE inlined), mapped over the horizon.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import casadi as ca
import numpy as np

from emsmpc.checks import integer, positive
from emsmpc.errors import ConfigError, parse_choice
from emsmpc.models.leg import LegModel
from emsmpc.models.muscle import muscle_group
from emsmpc.ocp.costs import TrackingCost, tracking_cost
from emsmpc.ocp.integrators import collocation_interval, default_substeps, rk4
from emsmpc.ocp.problems import Problem


class Scheme(str, Enum):
    """Transcription scheme."""

    MULTIPLE_SHOOTING = "ms"
    COLLOCATION = "collocation"


#: Above this many RK4 substeps per interval, collocation is the default transcription.
MAX_DEFAULT_SUBSTEPS = 4


def default_transcription(problem: Problem) -> TranscriptionOptions:
    """Multiple shooting when a few RK4 substeps are stable along the reference (K1: 1),
    Radau collocation otherwise (L5: 30 would be needed)."""
    if default_substeps(problem) <= MAX_DEFAULT_SUBSTEPS:
        return TranscriptionOptions(scheme=Scheme.MULTIPLE_SHOOTING)
    return TranscriptionOptions(scheme=Scheme.COLLOCATION)


#: Radau degree of the controllers' collocation: on L5 degree 2 (order 3) tracked as
#: degree 3 did (closed-loop RMSE within 0.02 deg per joint, 4 s) at 55 % of the
#: linearisation time (7.4 against 13.5 ms per RTI step).
CONTROLLER_DEGREE = 2


def controller_transcription(problem: Problem) -> TranscriptionOptions:
    """:func:`default_transcription` for a receding-horizon controller: the same scheme,
    collocation at degree :data:`CONTROLLER_DEGREE`."""
    opts = default_transcription(problem)
    if opts.scheme is Scheme.COLLOCATION:
        return TranscriptionOptions(scheme=Scheme.COLLOCATION, degree=CONTROLLER_DEGREE)
    return opts


@dataclass(frozen=True)
class TranscriptionOptions:
    """How to transcribe.

    Attributes:
        scheme: "ms" or "collocation".
        substeps: RK4 substeps per interval (ms only); None = :func:`default_substeps`.
        degree: collocation polynomial degree (collocation only), 1..9.
        points: "radau" or "legendre" (collocation only).
        periodic: add q_N = q_0 (cyclic exercises).
        qd_max: rad/s, optional bound |qd| <= qd_max on every joint.
    """

    scheme: Scheme | str = Scheme.MULTIPLE_SHOOTING
    substeps: int | None = None
    degree: int = 3
    points: str = "radau"
    periodic: bool = False
    qd_max: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "scheme", parse_choice(Scheme, self.scheme, "transcription"))
        if self.substeps is not None:
            integer(self.substeps, "substeps", low=1)
        integer(self.degree, "degree", low=1, high=9)
        if self.points not in ("radau", "legendre"):
            raise ConfigError(f"points must be 'radau' or 'legendre', got {self.points!r}")
        if self.qd_max is not None:
            positive(self.qd_max, "qd_max", "rad/s")


@dataclass
class Transcription:
    """A built parametric NLP: symbols, bounds, and index maps back to trajectories.

    Attributes:
        nlp: dict with x (w), p (P), f, g (MX).
        lbw, ubw, lbg, ubg: bounds (numpy).
        N, dt: horizon and interval.
        x_idx (nx, N+1), u_idx (nu, N), v_idx (nu, N+1) (previous control),
            xc_idx (d nx, N) or None: positions in w.
        terms: Function P, w -> the cost terms (q, qd, u, du tracking, terminal).
        build_time_s: s.
        equality: (ng,) bool, which constraints are equalities (for fatrop).
        stages: the stage structure {N, nx, nu, ng} (lists per stage) for fatrop.
        g_gap_idx (nx + nu, N), g_path_idx (d nx, N) or None, g_init_idx (nx + nu,):
            rows of g: the gaps x_{k+1} - x_end and v_{k+1} - u_k, the collocation
            residuals, and x_0 - x0, v_0 - u_prev.
        stage_dynamics: SX Function (x (nx,), u (nu,), z (d nx,), p (np,)) -> (x_end
            (nx,), residuals (d nx,)) of one interval, z the collocation states (empty for
            multiple shooting, whose residuals are empty too): the gap rows of g are
            x_{k+1} - x_end, the path rows the residuals.
    """

    problem: Problem
    options: TranscriptionOptions
    cost: TrackingCost
    N: int
    nlp: dict = field(repr=False)
    lbw: np.ndarray = field(repr=False)
    ubw: np.ndarray = field(repr=False)
    lbg: np.ndarray = field(repr=False)
    ubg: np.ndarray = field(repr=False)
    x_idx: np.ndarray = field(repr=False)
    u_idx: np.ndarray = field(repr=False)
    v_idx: np.ndarray = field(repr=False)
    xc_idx: np.ndarray | None = field(repr=False)
    terms: ca.Function = field(repr=False)
    equality: np.ndarray = field(repr=False)
    stages: dict = field(repr=False, default_factory=dict)
    stage_dynamics: ca.Function | None = field(repr=False, default=None)
    g_gap_idx: np.ndarray | None = field(repr=False, default=None)
    g_path_idx: np.ndarray | None = field(repr=False, default=None)
    g_init_idx: np.ndarray | None = field(repr=False, default=None)
    substeps: int | None = None
    build_time_s: float = 0.0

    @property
    def dt(self) -> float:
        return self.problem.dt

    @property
    def n_w(self) -> int:
        return int(self.lbw.size)

    @property
    def p_layout(self) -> dict[str, slice]:
        """Slices of P (:func:`parameter_layout`)."""
        m = self.problem.model
        return parameter_layout(m.nx, m.nq, m.nu, m.np_, self.N)

    def parameters(
        self,
        x0: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        u_prev: np.ndarray | None = None,
        p: np.ndarray | None = None,
    ) -> np.ndarray:
        """P from x0 (nx,), q_ref and qd_ref (N+1, nq) rad and rad/s, u_prev (nu,), p (np,)."""
        m = self.problem.model
        N = self.N
        q_ref, qd_ref = np.asarray(q_ref, float), np.asarray(qd_ref, float)
        for name, arr in (("q_ref", q_ref), ("qd_ref", qd_ref)):
            if arr.shape != (N + 1, m.nq):
                raise ConfigError(f"{name} must have shape ({N + 1}, {m.nq}), got {arr.shape}")
        parts = {"x0": x0, "q_ref": q_ref, "qd_ref": qd_ref,
                 "u_prev": np.zeros(m.nu) if u_prev is None else u_prev,
                 "p": m.p_nominal if p is None else p}
        lay = self.p_layout
        P = np.empty(lay["p"].stop)
        for name, value in parts.items():
            flat = np.asarray(value, float).ravel()
            n = lay[name].stop - lay[name].start
            if flat.size != n:
                raise ConfigError(f"{name} must have {n} entries, got {flat.size}")
            P[lay[name]] = flat  # q_ref, qd_ref: stage-major, as the NLP reads them
        return P

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x (N+1, nx), u (N, nu)) from a decision vector."""
        w = np.asarray(w, float).ravel()
        return w[self.x_idx].T.copy(), w[self.u_idx].T.copy()

    def _shift_columns(self, vec: np.ndarray, idx: np.ndarray | None) -> None:
        if idx is not None and idx.shape[1] > 1:
            vec[idx[:, :-1]] = vec[idx[:, 1:]]

    def shift(
        self, w: np.ndarray, lam_g: np.ndarray | None = None, lam_w: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Warm start for the next sample: every stage takes the values of the one after
        it (the last stage keeps its own), primal and dual; the initial-state rows keep
        their multipliers."""
        w = np.array(w, dtype=float)
        for idx in (self.x_idx, self.v_idx, self.u_idx, self.xc_idx):
            self._shift_columns(w, idx)
        out_g = out_w = None
        if lam_g is not None:
            out_g = np.array(lam_g, dtype=float)
            for idx in (self.g_gap_idx, self.g_path_idx):
                self._shift_columns(out_g, idx)
        if lam_w is not None:
            out_w = np.array(lam_w, dtype=float)
            for idx in (self.x_idx, self.v_idx, self.u_idx, self.xc_idx):
                self._shift_columns(out_w, idx)
        return w, out_g, out_w

    def reference_guess(
        self,
        x0: np.ndarray,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        u: np.ndarray | None = None,
    ) -> np.ndarray:
        """A decision vector starting at x0 (nx,) and then on the reference (q_ref, qd_ref
        (N+1, nq)), the other states held at x0's, every control u (nu,) (default 0),
        clipped into the bounds."""
        m = self.problem.model
        x0 = np.asarray(x0, float)
        u = np.zeros(m.nu) if u is None else np.asarray(u, float)
        x = np.tile(x0, (self.N + 1, 1))
        x[1:, : m.nq] = np.asarray(q_ref)[1:]
        x[1:, m.nq : 2 * m.nq] = np.asarray(qd_ref)[1:]
        return np.clip(self.pack(x, np.tile(u, (self.N, 1)), u), self.lbw, self.ubw)

    def pack(
        self, x: np.ndarray, u: np.ndarray, u_prev: np.ndarray | None = None
    ) -> np.ndarray:
        """A decision vector from x (N+1, nx), u (N, nu) and the control before u[0]
        (default zero); collocation states are set to the interval's start state."""
        w = np.zeros(self.n_w)
        u = np.asarray(u, float)
        nu = u.shape[1]
        u_prev = np.zeros(nu) if u_prev is None else np.asarray(u_prev, float)
        w[self.x_idx] = np.asarray(x, float).T
        w[self.u_idx] = u.T
        w[self.v_idx] = np.vstack([u_prev, u]).T
        if self.xc_idx is not None:
            d = self.xc_idx.shape[0] // self.problem.model.nx
            w[self.xc_idx] = np.tile(np.asarray(x, float)[:-1].T, (d, 1))
        return w


def parameter_layout(nx: int, nq: int, nu: int, np_: int, N: int) -> dict[str, slice]:
    """Where each part of the parameter vector P lies: x0 (nx), q_ref and qd_ref ((N+1)
    nq each, stage-major), u_prev (nu), p (np)."""
    sizes = {"x0": nx, "q_ref": nq * (N + 1), "qd_ref": nq * (N + 1), "u_prev": nu, "p": np_}
    out, off = {}, 0
    for name, n in sizes.items():
        out[name] = slice(off, off + n)
        off += n
    return out


def effort_matrix(model: LegModel, R: float, C: float) -> np.ndarray:
    """(nu, nu) R I plus C / 2 on the off-diagonal of each antagonist pair (two groups
    of one joint): u' R u then holds C u_a u_b, the co-activation cost."""
    W = R * np.eye(model.nu)
    if C == 0.0:  # (any model: the pairs are looked up only when needed)
        return W
    joints = [muscle_group(g).joint for g in model.stimulated]
    for a in range(model.nu):
        for b in range(a + 1, model.nu):
            if joints[a] == joints[b]:
                W[a, b] = W[b, a] = 0.5 * C
    return W


def transcribe(
    problem: Problem,
    N: int | None = None,
    options: TranscriptionOptions | None = None,
    cost: TrackingCost | None = None,
) -> Transcription:
    """Build the NLP of ``problem`` over N intervals of problem.dt (default problem.N)."""
    t0 = time.perf_counter()
    opts = options or TranscriptionOptions()
    m = problem.model
    s = problem.settings
    N = s.N if N is None else N
    integer(N, "N", low=1)
    cost = cost or tracking_cost(m.nq, m.nu, s.Wq, s.Wv, effort_matrix(m, s.R, s.C), s.S,
                                 s.terminal_factor, s.L1)
    nx, nu, nq = m.nx, m.nu, m.nq
    dt = problem.dt
    collocation = opts.scheme is Scheme.COLLOCATION
    d = opts.degree if collocation else 0
    nxc = d * nx

    # Stage-wise layout of w: [x_k, v_k, u_k, xc_k] for k < N, then [x_N, v_N].
    stage_len = nx + 2 * nu + nxc
    base = np.arange(N + 1) * stage_len
    x_idx = base + np.arange(nx)[:, None]
    v_idx = base + nx + np.arange(nu)[:, None]
    u_idx = base[:N] + nx + nu + np.arange(nu)[:, None]
    xc_idx = base[:N] + nx + 2 * nu + np.arange(nxc)[:, None] if collocation else None
    n_w = N * stage_len + nx + nu

    w = ca.MX.sym("w", n_w)
    lay = parameter_layout(nx, nq, nu, m.np_, N)
    P = ca.MX.sym("P", lay["p"].stop)
    x0 = P[lay["x0"]]
    q_ref = ca.reshape(P[lay["q_ref"]], nq, N + 1)
    qd_ref = ca.reshape(P[lay["qd_ref"]], nq, N + 1)
    u_prev = P[lay["u_prev"]]
    p_mod = P[lay["p"]]

    X = _take(w, x_idx)
    U = _take(w, u_idx)
    V = _take(w, v_idx)
    XC = _take(w, xc_idx) if collocation else None

    xs, us, ps = (ca.SX.sym(n, k) for n, k in (("x", nx), ("u", nu), ("p", m.np_)))
    up = ca.SX.sym("u_prev", nu)
    qr, qdr = ca.SX.sym("q_ref", nq), ca.SX.sym("qd_ref", nq)
    l_k, l_terms = cost.stage(xs[:nq], xs[nq : 2 * nq], us, us - up, qr, qdr)
    substeps = None
    if collocation:
        xcs = ca.SX.sym("xc", nxc)
        dynamics = collocation_interval(m, dt, d, opts.points)
        x_end, residuals = dynamics(xs, us, xcs, ps)
        stage = ca.Function(
            "stage", [xs, us, xcs, ps, up, qr, qdr],
            [x_end, residuals, l_k, ca.vertcat(*l_terms)],
        )
        x_end_all, res_all, l_all, terms_all = stage.map(N)(
            X[:, :N], U, XC, ca.repmat(p_mod, 1, N), V[:, :N], q_ref[:, :N], qd_ref[:, :N],
        )
        gaps = X[:, 1:] - x_end_all
        dyn = ca.reshape(ca.vertcat(gaps, V[:, 1:] - U, res_all), -1, 1)
    else:
        substeps = opts.substeps or default_substeps(problem)
        F = rk4(m, dt, substeps)
        dynamics = ca.Function("stage_dynamics", [xs, us, ca.SX.sym("z", 0), ps],
                               [F(xs, us, ps), ca.SX(0, 1)], ["x", "u", "z", "p"],
                               ["x_end", "residuals"])
        stage = ca.Function(
            "stage", [xs, us, ps, up, qr, qdr],
            [F(xs, us, ps), l_k, ca.vertcat(*l_terms)],
        )
        x_next, l_all, terms_all = stage.map(N)(
            X[:, :N], U, ca.repmat(p_mod, 1, N), V[:, :N], q_ref[:, :N], qd_ref[:, :N],
        )
        dyn = ca.reshape(ca.vertcat(X[:, 1:] - x_next, V[:, 1:] - U), -1, 1)

    xN = X[:, N]
    terminal = cost.terminal(xN[:nq], xN[nq : 2 * nq], q_ref[:, N], qd_ref[:, N])
    J = ca.sum2(l_all) + terminal
    # fatrop's order: per stage k the gap to k+1, then stage k's path constraints (for
    # k = 0 these start with the initial-state constraints), then stage N's.
    ns = nx + nu
    g_parts = [dyn[:ns], X[:, 0] - x0, V[:, 0] - u_prev, dyn[ns:]]
    g_init_idx = np.arange(ns, 2 * ns)  # the initial-state rows, after stage 0's gap
    n_eq = nx + nu + dyn.shape[0]
    lbg, ubg, equality = [np.zeros(n_eq)], [np.zeros(n_eq)], [np.ones(n_eq, bool)]
    ng_last = 0
    if opts.periodic:
        g_parts.append(X[:nq, N] - X[:nq, 0])
        lbg.append(np.zeros(nq))
        ubg.append(np.zeros(nq))
        equality.append(np.ones(nq, bool))
        ng_last = nq
    g = ca.vertcat(*g_parts)
    block = np.arange(N) * (ns + nxc)

    def g_row(i: np.ndarray) -> np.ndarray:  # row of dyn -> row of g (init rows inserted)
        return np.where(i < ns, i, i + ns)

    g_gap_idx = g_row(block + np.arange(ns)[:, None])
    g_path_idx = g_row(block + ns + np.arange(nxc)[:, None]) if nxc else None
    stages = {
        "N": N,
        "nx": [ns] * (N + 1),
        "nu": [nu + nxc] * N + [0],
        "ng": [ns + nxc] + [nxc] * (N - 1) + [ng_last],
    }

    # Bounds: the model's state bounds with the problem's RoM on q, optional |qd|, u in
    # [u_min, u_max].
    x_lb, x_ub = problem.x_min, problem.x_max
    if opts.qd_max is not None:
        x_lb[nq : 2 * nq] = -opts.qd_max
        x_ub[nq : 2 * nq] = opts.qd_max
    lbw, ubw = np.empty(n_w), np.empty(n_w)
    lbw[x_idx] = x_lb[:, None]
    ubw[x_idx] = x_ub[:, None]
    lbw[u_idx] = problem.u_min[:, None]
    ubw[u_idx] = problem.u_max[:, None]
    lbw[v_idx] = problem.u_min[:, None]
    ubw[v_idx] = problem.u_max[:, None]
    if collocation:
        lbw[xc_idx] = np.tile(x_lb, d)[:, None]
        ubw[xc_idx] = np.tile(x_ub, d)[:, None]

    terms = ca.Function(
        "cost_terms", [w, P], [ca.vertcat(ca.sum2(terms_all), terminal)], ["w", "P"], ["terms"]
    )
    return Transcription(
        problem=problem, options=opts, cost=cost, N=N,
        nlp={"x": w, "p": P, "f": J, "g": g},
        lbw=lbw, ubw=ubw, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg),
        x_idx=x_idx, u_idx=u_idx, v_idx=v_idx, xc_idx=xc_idx, terms=terms,
        equality=np.concatenate(equality), stages=stages, substeps=substeps,
        stage_dynamics=dynamics,
        g_gap_idx=g_gap_idx, g_path_idx=g_path_idx, g_init_idx=g_init_idx,
        build_time_s=time.perf_counter() - t0,
    )


def _take(w: ca.MX, idx: np.ndarray) -> ca.MX:
    """The (rows, cols) MX block of w at the integer index matrix idx."""
    rows, cols = idx.shape
    return ca.reshape(w[ca.DM(idx.T.ravel().tolist())], rows, cols)
