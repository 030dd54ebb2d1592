"""Integrators of the leg ODE over one interval, and how many substeps RK4 needs.

Everything that turns ``model.ode(x, u, p)`` into a discrete step lives here, once:

* :func:`rk4`: ``substeps`` explicit RK4 steps over dt (multiple shooting, the
  estimator's prediction);
* :func:`collocation_interval`: the residuals and the end state of one direct-collocation
  interval (Radau or Legendre points, degree d), from :func:`collocation_matrices`;
* :func:`stiffness` -> :func:`stable_substeps`: the one stiffness estimate of a problem
  (the largest |eigenvalue| of d xdot / dx along its reference) and the smallest RK4
  substep count stable for it. K1 measures ~59 1/s (one substep at 20 ms); L5 ~3700 1/s
  (the seat's 5e4 N/m under a light thigh and the ankle velocity damped by the active
  ankle muscles' force-velocity slope on the light foot), which needs 30.

RK4 is stable on the negative real axis while |lambda| h <= 2.785; the margin used is
:data:`RK4_STABILITY_MARGIN`.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from emsmpc.models.leg import LegModel
from emsmpc.ocp.problems import Problem

RK4_STABILITY_MARGIN = 2.5  # |lambda h| allowed per substep (RK4 limit 2.785 on the real axis)
#: Activation levels (and intensities) at which :func:`stiffness` evaluates the Jacobian.
STIFFNESS_LEVELS = (0.0, 0.5, 1.0)


def _rk4_step(model: LegModel, x: ca.SX, u: ca.SX, p: ca.SX, h: float | ca.SX) -> ca.SX:
    """One classical RK4 step of length h (s; a number or a symbol) from x."""
    k1 = model.ode(x, u, p)
    k2 = model.ode(x + h / 2 * k1, u, p)
    k3 = model.ode(x + h / 2 * k2, u, p)
    k4 = model.ode(x + h * k3, u, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4(model: LegModel, dt: float, substeps: int) -> ca.Function:
    """SX Function ``rk4(x, u, p) -> x_next``: ``substeps`` RK4 steps over dt (s)."""
    x, u, p = (ca.SX.sym(s, n) for s, n in (("x", model.nx), ("u", model.nu),
                                             ("p", model.np_)))
    xk = x
    for _ in range(substeps):
        xk = _rk4_step(model, xk, u, p, dt / substeps)
    return ca.Function("rk4", [x, u, p], [xk], ["x", "u", "p"], ["x_next"])


def rk4_step(model: LegModel) -> ca.Function:
    """SX Function ``rk4_step(x, u, p, h) -> x_next``: one RK4 step whose length h (s)
    is an input (for intervals whose duration changes at run time)."""
    x, u, p = (ca.SX.sym(s, n) for s, n in (("x", model.nx), ("u", model.nu),
                                             ("p", model.np_)))
    h = ca.SX.sym("h")
    return ca.Function("rk4_step", [x, u, p, h], [_rk4_step(model, x, u, p, h)],
                       ["x", "u", "p", "h"], ["x_next"])


def _lagrange_basis(nodes: np.ndarray, j: int) -> np.poly1d:
    """The Lagrange polynomial that is 1 at nodes[j] and 0 at the other nodes."""
    basis = np.poly1d([1.0])
    for r, t in enumerate(nodes):
        if r != j:
            basis *= np.poly1d([1.0, -t]) / (nodes[j] - t)
    return basis


def collocation_matrices(degree: int, points: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tau (d+1,), C (d+1, d+1), B (d,)): points with tau_0 = 0; C[j, r] the derivative of
    Lagrange basis j (over all d+1 points) at tau_r; B[j] the quadrature weight of
    collocation point j+1, the integral over [0, 1] of the Lagrange basis on the d
    collocation points, so that x(1) = x(0) + h sum_j B_j f(x_j) once the collocation
    equations hold (the polynomial's derivative is that degree d-1 interpolant)."""
    tau = np.array([0.0, *ca.collocation_points(degree, points)])
    C = np.zeros((degree + 1, degree + 1))
    for j in range(degree + 1):
        C[j] = np.polyder(_lagrange_basis(tau, j))(tau)
    B = np.zeros(degree)
    for j in range(degree):
        integral = np.polyint(_lagrange_basis(tau[1:], j))
        B[j] = integral(1.0) - integral(0.0)
    return tau, C, B


def collocation_interval(
    model: LegModel, dt: float, degree: int, points: str = "radau"
) -> ca.Function:
    """SX Function ``collocation_interval(x, u, z, p) -> (x_end, residuals)`` of one
    interval of length dt (s): z (d nx,) the states at the d collocation points, the
    residuals (d nx,) sum_j C[j, r] x_j - dt f(x_r, u, p) (zero on a solution), and the
    end state by quadrature of the collocated slopes, x + dt sum_j B_j f(x_j).

    The quadrature form equals the polynomial's end value once the residuals vanish, and
    makes x_end an explicit function of the interval's (x, u, z), the form fatrop's stage
    detection expects (the polynomial form makes Radau's x_end = z_d look like a new stage
    to it)."""
    nx = model.nx
    xs, us, ps = (ca.SX.sym(n, k) for n, k in (("x", nx), ("u", model.nu), ("p", model.np_)))
    z = ca.SX.sym("z", degree * nx)
    _, C, B = collocation_matrices(degree, points)
    states = [xs] + [z[j * nx : (j + 1) * nx] for j in range(degree)]
    residuals, slopes = [], []
    for r in range(1, degree + 1):
        f_r = model.ode(states[r], us, ps)
        slopes.append(f_r)
        residuals.append(sum(C[j, r] * states[j] for j in range(degree + 1)) - dt * f_r)
    x_end = xs + dt * sum(B[j] * slopes[j] for j in range(degree))
    return ca.Function("collocation_interval", [xs, us, z, ps],
                       [x_end, ca.vertcat(*residuals)], ["x", "u", "z", "p"],
                       ["x_end", "residuals"])


def stiffness(problem: Problem, samples: int = 40) -> float:
    """1/s, the largest |eigenvalue| of d xdot/dx (nominal p) at ``samples`` points of one
    period of the problem's reference, with every activation and intensity at each of
    :data:`STIFFNESS_LEVELS` (fitness, where modelled, at 1)."""
    m = problem.model
    x, u = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
    A = ca.Function("A", [x, u], [ca.jacobian(m.ode(x, u, ca.DM(m.p_nominal)), x)])
    period = getattr(problem.reference, "period", 1.0)
    t = np.linspace(0.0, period, samples)
    q, qd, _ = problem.reference(t)
    worst = 0.0
    for i in range(samples):
        for a in STIFFNESS_LEVELS:
            xs = m.state(q[i], qd[i], a)
            ev = np.linalg.eigvals(np.array(A(xs, np.full(m.nu, a))))
            worst = max(worst, float(np.abs(ev).max()))
    return worst


def stable_substeps(stiffness_per_s: float, dt: float) -> int:
    """The smallest RK4 substep count M with stiffness * dt / M <= RK4_STABILITY_MARGIN."""
    return max(1, math.ceil(stiffness_per_s * dt / RK4_STABILITY_MARGIN))


def default_substeps(problem: Problem) -> int:
    """The RK4 substeps per interval that are stable along the problem's reference."""
    return stable_substeps(stiffness(problem), problem.dt)


__all__ = [
    "RK4_STABILITY_MARGIN",
    "STIFFNESS_LEVELS",
    "collocation_interval",
    "collocation_matrices",
    "default_substeps",
    "rk4",
    "stable_substeps",
    "stiffness",
]
