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
