"""Euler-Lagrange dynamics of a serial chain, derived symbolically in CasADi SX.

    D(q) qdd + C(q, qd) qd + g(q) = tau

- D(q) = sum_i  m_i Jv_i' Jv_i + Jw_i' (R_i I_i R_i') Jw_i, with Jv_i the
  linear Jacobian of link i's centre of mass and Jw_i its angular Jacobian,
  both in {0}; I_i is the inertia about the COM in link axes, so it is
  rotated into {0} by R_i (the paper's equation 15 places R_i wrongly).
- C(q, qd)_kj = sum_i c_ijk qd_i with the Christoffel symbols
  c_ijk = 1/2 (dD_kj/dq_i + dD_ki/dq_j - dD_ij/dq_k); with this choice
  Ddot - 2C is skew-symmetric.
- g(q) = dV/dq, V = -sum_i m_i g0 . p_ci with g0 the gravity vector in {0}.

For the hot path the product C qd is formed without the matrix C:
C qd = (d(D qd)/dq) qd - 1/2 d(qd' D qd)/dq, which costs two directional
derivatives instead of n^3 Christoffel symbols.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from emsmpc.models.chain import KinematicChain, LinkInertia
from emsmpc.models.kinematics import frame_transforms, point_jacobian, point_position


@dataclass(frozen=True)
class LagrangianTerms:
    """Symbolic dynamics of a chain: every field is an SX expression of ``q`` and ``qd``.

    Attributes:
        q, qd: (n, 1) symbols, rad and rad/s.
        D: (n, n) kg m^2, mass matrix.
        Cqd: (n, 1) N m, Coriolis and centrifugal torques C(q, qd) qd.
        g: (n, 1) N m, gravity torque dV/dq.
        T: kinetic energy, J.  V: potential energy, J (zero at p_ci = 0).
    """

    q: ca.SX
    qd: ca.SX
    D: ca.SX
    Cqd: ca.SX
    g: ca.SX
    T: ca.SX
    V: ca.SX


def com_jacobians(
    chain: KinematicChain, q: ca.SX
) -> list[tuple[LinkInertia, ca.SX, ca.SX, ca.SX, ca.SX]]:
    """Per massive link: (link, p_c (3,1), Jv (3,n), Jw (3,n), R (3,3)), all in {0}."""
    poses = frame_transforms(chain, q)
    out = []
    for i, link in enumerate(chain.links):
        if link.mass == 0.0 and not np.any(link.inertia_matrix):
            continue  # virtual links add nothing
        T = poses[i]
        pc = point_position(T, np.asarray(link.com))
        J = point_jacobian(chain, poses, i + 1, pc)
        out.append((link, pc, J[:3, :], J[3:, :], T[:3, :3]))
    return out


def mass_matrix_expr(chain: KinematicChain, q: ca.SX) -> ca.SX:
    """(n, n) mass matrix D(q), kg m^2 (for rad joints)."""
    n = chain.n
    D = ca.SX.zeros(n, n)
    for link, _pc, Jv, Jw, R in com_jacobians(chain, q):
        I0 = R @ ca.DM(link.inertia_matrix) @ R.T  # inertia rotated into {0}
        D += link.mass * (Jv.T @ Jv) + Jw.T @ I0 @ Jw
    # Exact symmetry: D is symmetric in exact arithmetic; keep it so numerically.
    return 0.5 * (D + D.T)


def potential_energy_expr(chain: KinematicChain, q: ca.SX, gravity: np.ndarray) -> ca.SX:
    """Gravitational potential energy, J, with ``gravity`` (3,) m/s^2 in {0}."""
    g0 = ca.DM(np.asarray(gravity, dtype=float).reshape(3, 1))
    V = ca.SX(0)
    for link, pc, _Jv, _Jw, _R in com_jacobians(chain, q):
        V -= link.mass * ca.dot(g0, pc)
    return V


def christoffel_coriolis(D: ca.SX, q: ca.SX, qd: ca.SX) -> ca.SX:
    """(n, n) C(q, qd) from the Christoffel symbols of D(q)."""
    n = q.shape[0]
    dD = [ca.jacobian(D[:, k], q) for k in range(n)]  # dD[k][j, i] = dD_jk / dq_i
    C = ca.SX.zeros(n, n)
    for k in range(n):
        for j in range(n):
            acc = 0
            for i in range(n):
                c_ijk = 0.5 * (dD[j][k, i] + dD[i][k, j] - dD[j][i, k])
                acc += c_ijk * qd[i]
            C[k, j] = acc
    return C


def lagrangian_terms(chain: KinematicChain, gravity: np.ndarray) -> LagrangianTerms:
    """Derive D, C qd, g, T and V of ``chain`` under ``gravity`` (3,) m/s^2 in {0}."""
    n = chain.n
    q = ca.SX.sym("q", n)
    qd = ca.SX.sym("qd", n)
    D = mass_matrix_expr(chain, q)
    V = potential_energy_expr(chain, q, gravity)
    g = ca.gradient(V, q)
    T = 0.5 * ca.dot(qd, D @ qd)
    Dqd = D @ qd
    Cqd = ca.jtimes(Dqd, q, qd) - ca.gradient(T, q)
    return LagrangianTerms(q=q, qd=qd, D=D, Cqd=Cqd, g=g, T=T, V=V)
