"""Recursive Newton-Euler inverse dynamics (O(n)) of a :class:`KinematicChain`, in SX.

An independent route to the torques of the Lagrangian in ``lagrange.py``:
the tests check the two against each other and against Pinocchio. It is
also the compact one: C(q, qd) qd + g(q) by recursion is a few hundred
scalar operations where the Lagrangian form (derivatives of D) is thousands,
so forward dynamics uses it for the bias torque (see
``benchmarks/model_eval.py``).

Craig's outward/inward recursion, with every vector of link i expressed in
frame {i}; joint i turns about z_i with theta_i = sign_i q_i + offset_i. The
base accelerates at -g so gravity needs no separate term.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from emsmpc.models.chain import KinematicChain
from emsmpc.models.kinematics import dh_transform


def rnea(
    chain: KinematicChain, gravity: np.ndarray, q: ca.SX, qd: ca.SX, qdd: ca.SX
) -> ca.SX:
    """(n, 1) N m, joint torques tau = D qdd + C qd + g (no external forces).

    Args:
        chain: the kinematic chain with its link inertias.
        gravity: (3,) m/s^2, gravity in {0}.
        q, qd, qdd: (n, 1) rad, rad/s, rad/s^2 (SX, or numbers).
    """
    n = chain.n
    z = ca.DM([0.0, 0.0, 1.0])
    B = chain.base_matrix
    # State of the frame before the first row: at rest, accelerating at -g.
    w = ca.DM.zeros(3, 1)
    wd = ca.DM.zeros(3, 1)
    a = ca.DM(B[:3, :3].T @ (-np.asarray(gravity, dtype=float))).reshape((3, 1))
    rots, offsets, forces, moments = [], [], [], []
    for i, (row, link) in enumerate(zip(chain.joints, chain.links, strict=True)):
        T = dh_transform(row, q[i])
        R, p = T[:3, :3], T[:3, 3]  # frame {i} in {i-1}
        Rt = R.T
        s = row.sign
        # linear acceleration of origin i uses the parent's angular motion
        a = Rt @ (a + ca.cross(wd, p) + ca.cross(w, ca.cross(w, p)))
        w_par = Rt @ w
        w = w_par + s * qd[i] * z
        wd = Rt @ wd + ca.cross(w_par, s * qd[i] * z) + s * qdd[i] * z
        c = ca.DM(np.asarray(link.com, dtype=float).reshape(3, 1))
        Ic = ca.DM(link.inertia_matrix)
        ac = a + ca.cross(wd, c) + ca.cross(w, ca.cross(w, c))
        forces.append(link.mass * ac)
        moments.append(Ic @ wd + ca.cross(w, Ic @ w))
        rots.append(R)
        offsets.append(p)
    tau = [None] * n
    f = ca.DM.zeros(3, 1)
    m = ca.DM.zeros(3, 1)
    for i in reversed(range(n)):
        c = ca.DM(np.asarray(chain.links[i].com, dtype=float).reshape(3, 1))
        if i + 1 < n:
            R1, p1 = rots[i + 1], offsets[i + 1]
            f_child = R1 @ f
            m = moments[i] + R1 @ m + ca.cross(c, forces[i]) + ca.cross(p1, f_child)
            f = f_child + forces[i]
        else:
            m = moments[i] + ca.cross(c, forces[i])
            f = forces[i]
        tau[i] = chain.joints[i].sign * m[2]
    return ca.vertcat(*tau)


def _skew(v: ca.SX) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
    )


def _crm(v: ca.SX) -> ca.SX:
    """(6, 6) spatial cross product for motion vectors [w; v] (Featherstone's crm)."""
    w, lin = _skew(v[:3]), _skew(v[3:])
    return ca.vertcat(ca.horzcat(w, ca.SX.zeros(3, 3)), ca.horzcat(lin, w))


def _ldl_solve(A: ca.SX, b: ca.SX) -> ca.SX:
    """x with A x = b for a small symmetric positive definite A (m, m), by an unpivoted
    LDL' written out (fewer nodes than CasADi's QR ``solve`` for m = 3)."""
    n = A.shape[0]
    L = [[0.0] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        d[j] = A[j, j] - sum(L[j][k] * L[j][k] * d[k] for k in range(j))
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] * d[k] for k in range(j))) / d[j]
    y = [None] * n
    for i in range(n):
        y[i] = b[i] - sum(L[i][k] * y[k] for k in range(i))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = y[i] / d[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))
    return ca.vertcat(*x)


def _massless(link) -> bool:
    return link.mass == 0.0 and not np.any(link.inertia_matrix)


def aba(
    chain: KinematicChain, gravity: np.ndarray, q: ca.SX, qd: ca.SX, tau: ca.SX
) -> ca.SX:
    """(n, 1) rad/s^2, forward dynamics by Featherstone's articulated-body algorithm (O(n)).

    Spatial vectors are [angular; linear] in link coordinates; the base
    accelerates at -g. Checked against the Lagrangian route and Pinocchio.

    Leading massless links (the leg's hip: frames {1} and {2} carry no mass between the
    three intersecting hip axes) are not treated one joint at a time: the rows up to the
    first link with mass form one multi-degree-of-freedom joint, whose motion subspace
    S_h (6 x m) is the rows' axes carried into that link's frame, and
    qdd_h = (S_h' I_A S_h)^-1 (tau_h - S_h' (I_A (a_parent + c_h) + p_A)), solved by a
    small LDL'. This skips the articulated inertias of the massless links, two dense
    6 x 6 congruences (measured on the leg: forward dynamics 837 -> 734 SX instructions,
    its Jacobian 7991 -> 6897).
    """
    n = chain.n
    B = chain.base_matrix
    a0 = ca.vertcat(ca.DM.zeros(3, 1), ca.DM(B[:3, :3].T @ (-np.asarray(gravity, float))))
    m = 0  # rows 0..m form the root joint
    while m < n - 1 and _massless(chain.links[m]):
        m += 1
    Xs, Ss, cs, IA, pA = [], [], [], [], []
    v_par = ca.SX.zeros(6, 1)
    for i, (row, link) in enumerate(zip(chain.joints, chain.links, strict=True)):
        T = dh_transform(row, q[i])
        Rt, p = T[:3, :3].T, T[:3, 3]
        X = ca.vertcat(ca.horzcat(Rt, ca.SX.zeros(3, 3)), ca.horzcat(-Rt @ _skew(p), Rt))
        S = ca.DM([0, 0, row.sign, 0, 0, 0])
        v = X @ v_par + S * qd[i]
        cx = _skew(ca.DM(np.asarray(link.com, float)))
        mass = link.mass
        I6 = ca.vertcat(
            ca.horzcat(ca.DM(link.inertia_matrix) + mass * cx @ cx.T, mass * cx),
            ca.horzcat(mass * cx.T, mass * ca.DM.eye(3)),
        )
        Xs.append(X)
        Ss.append(S)
        cs.append(_crm(v) @ S * qd[i])
        IA.append(I6)
        pA.append(-_crm(v).T @ I6 @ v)  # v x* I v, with crf = -crm'
        v_par = v
    U, d, u = [None] * n, [None] * n, [None] * n
    for i in reversed(range(m + 1, n)):
        S = Ss[i]
        U[i] = IA[i] @ S
        d[i] = ca.dot(S, U[i])
        u[i] = tau[i] - ca.dot(S, pA[i])
        Ia = IA[i] - U[i] @ U[i].T / d[i]
        pa = pA[i] + Ia @ cs[i] + U[i] * u[i] / d[i]
        IA[i - 1] = IA[i - 1] + Xs[i].T @ Ia @ Xs[i]
        pA[i - 1] = pA[i - 1] + Xs[i].T @ pa
    # The root joint: rows 0..m, in link m's frame.
    cols: list = []
    a_base, c_h = a0, ca.SX.zeros(6, 1)
    for k in range(m + 1):
        a_base = Xs[k] @ a_base
        c_h = Xs[k] @ c_h + cs[k]
        cols = [Xs[k] @ c for c in cols] + [Ss[k]]
    S_h = ca.horzcat(*cols)
    if m == 0:
        qdd_h = (tau[0] - ca.dot(S_h, IA[0] @ (a_base + c_h) + pA[0])) / ca.dot(S_h, IA[0] @ S_h)
    else:
        qdd_h = _ldl_solve(S_h.T @ IA[m] @ S_h,
                           tau[: m + 1] - S_h.T @ (IA[m] @ (a_base + c_h) + pA[m]))
    qdd = [qdd_h[k] for k in range(m + 1)]
    a_par = a_base + c_h + S_h @ qdd_h
    for i in range(m + 1, n):
        a = Xs[i] @ a_par + cs[i]
        qdd_i = (u[i] - ca.dot(U[i], a)) / d[i]
        a_par = a + Ss[i] * qdd_i
        qdd.append(qdd_i)
    return ca.vertcat(*qdd)
