"""Forward kinematics and geometric Jacobians of a :class:`KinematicChain`, in CasADi SX.

All functions take a symbolic (or numeric) joint vector and return CasADi
expressions; :class:`emsmpc.models.lower_limb.LowerLimb` wraps them in named
Functions built once.

Geometric Jacobian of a point p_e fixed in link k, expressed in {0}, linear
rows first: column i (for i <= k) is

    J_i = sign_i * [z_i x (p_e - p_i); z_i],

with z_i and p_i the axis and origin of frame {i}. This is the modified-DH
form (joint i turns about z_i); the paper's z_{i-1} form belongs to standard
DH and is wrong for these frames. ``sign_i`` is d theta_i / d q_i.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from emsmpc.models.chain import DHRow, KinematicChain

Sym = ca.SX | ca.MX | ca.DM


def _exact_trig(angle: float) -> tuple[float, float]:
    """cos and sin of a constant, snapped to exact 0 and +-1 so SX stays sparse."""
    c, s = math.cos(angle), math.sin(angle)
    c = round(c) if abs(c - round(c)) < 1e-12 else c
    s = round(s) if abs(s - round(s)) < 1e-12 else s
    return float(c), float(s)


def dh_transform(row: DHRow, qi: Sym | float) -> ca.SX:
    """(4, 4) transform from frame {i-1} to frame {i} for joint value ``qi`` (rad)."""
    ca_, sa = _exact_trig(row.alpha)
    theta = row.sign * qi + row.theta_offset
    ct, st = ca.cos(theta), ca.sin(theta)
    # RotX(alpha) TransX(a) RotZ(theta) TransZ(d), written out (Craig eq. 3.6).
    return ca.vertcat(
        ca.horzcat(ct, -st, 0, row.a),
        ca.horzcat(st * ca_, ct * ca_, -sa, -sa * row.d),
        ca.horzcat(st * sa, ct * sa, ca_, ca_ * row.d),
        ca.horzcat(0, 0, 0, 1),
    )


def fixed_transform(row: DHRow) -> np.ndarray:
    """(4, 4) constant transform of a row at q = 0 (a fixed row, or a joint's origin)."""
    return np.array(ca.evalf(dh_transform(row, 0.0)))


def frame_transforms(chain: KinematicChain, q: Sym) -> list[ca.SX]:
    """Poses of frames {1}..{n+1} in {0}: a list of n + 1 (4, 4) expressions."""
    T = ca.SX(chain.base_matrix) if isinstance(q, ca.SX) else ca.DM(chain.base_matrix)
    poses = []
    for i, row in enumerate(chain.joints):
        T = T @ dh_transform(row, q[i])
        poses.append(T)
    poses.append(T @ dh_transform(chain.tip, 0.0))
    return poses


def point_position(T: Sym, point: Sym | np.ndarray) -> Sym:
    """(3, 1) position in {0} of a point given (3,) in the frame of pose ``T``."""
    if not isinstance(point, (ca.SX, ca.MX)):
        point = ca.DM(np.asarray(point, dtype=float).reshape(3, 1))
    return T[:3, :3] @ point + T[:3, 3]


def point_jacobian(
    chain: KinematicChain, poses: list[Sym], frame: int, p_e: Sym
) -> ca.SX:
    """(6, n) geometric Jacobian of point ``p_e`` (in {0}) fixed in frame ``frame`` (1..n+1).

    Columns of joints beyond the carrying frame are zero. Linear rows 0-2,
    angular rows 3-5, both in {0}.
    """
    n = chain.n
    last = min(frame, n)  # the tip frame {n+1} moves with joint n
    cols = []
    for i in range(n):
        if i < last:
            Ti = poses[i]
            z = Ti[:3, 2]
            p = Ti[:3, 3]
            s = chain.joints[i].sign
            cols.append(s * ca.vertcat(ca.cross(z, p_e - p), z))
        else:
            cols.append(ca.SX.zeros(6, 1) if isinstance(p_e, ca.SX) else ca.DM.zeros(6, 1))
    return ca.horzcat(*cols)
