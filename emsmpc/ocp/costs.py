"""Cost weights with shape checks: tracking (Wq, Wv), effort (R), smoothness (S), terminal.

A weight is a float (times the identity), a vector (the diagonal) or a square matrix;
anything else raises ConfigError naming the weight and the expected shape. Stage cost

    l_k = e_q' Wq e_q + e_v' Wv e_v + u_k' R u_k + L1' u_k + du_k' S du_k,
    du_k = u_k - u_{k-1}

with e_q = q_k - q_ref,k, e_v = qd_k - qd_ref,k (rad, rad/s); terminal cost
terminal_factor * (e_q' Wq e_q + e_v' Wv e_v) at stage N.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from emsmpc.errors import ConfigError


def weight_matrix(value: object, n: int, name: str) -> np.ndarray:
    """(n, n) symmetric positive semi-definite weight from a float, (n,) or (n, n)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        W = float(arr) * np.eye(n)
    elif arr.shape == (n,):
        W = np.diag(arr)
    elif arr.shape == (n, n):
        W = arr.copy()
    else:
        raise ConfigError(
            f"weight {name} must be a float, ({n},) or ({n}, {n}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(W)):
        raise ConfigError(f"weight {name} must be finite")
    if not np.allclose(W, W.T, atol=1e-12 * (1 + np.abs(W).max())):
        raise ConfigError(f"weight {name} must be symmetric")
    if np.linalg.eigvalsh(W).min() < -1e-12 * (1 + np.abs(W).max()):
        raise ConfigError(f"weight {name} must be positive semi-definite")
    return W


@dataclass(frozen=True)
class TrackingCost:
    """Weight matrices of the tracking cost (see the module docstring).

    Build with :func:`tracking_cost`. Shapes: Wq, Wv (nq, nq); R, S (nu, nu).
    """

    Wq: np.ndarray
    Wv: np.ndarray
    R: np.ndarray
    S: np.ndarray
    terminal_factor: float
    L1: np.ndarray | None = None  # (nu,) linear effort weights (controls are >= 0)

    def stage(self, q, qd, u, du, q_ref, qd_ref):
        """Symbolic stage cost l_k, and its four terms (tracking q, qd, effort, smoothness)."""
        eq, ev = q - q_ref, qd - qd_ref
        terms = (
            ca.bilin(ca.DM(self.Wq), eq, eq),
            ca.bilin(ca.DM(self.Wv), ev, ev),
            ca.bilin(ca.DM(self.R), u, u)
            + (ca.dot(ca.DM(self.L1), u) if self.L1 is not None else 0),
            ca.bilin(ca.DM(self.S), du, du),
        )
        return terms[0] + terms[1] + terms[2] + terms[3], terms

    def terminal(self, q, qd, q_ref, qd_ref):
        """Symbolic terminal cost."""
        eq, ev = q - q_ref, qd - qd_ref
        return self.terminal_factor * (
            ca.bilin(ca.DM(self.Wq), eq, eq) + ca.bilin(ca.DM(self.Wv), ev, ev)
        )


def tracking_cost(
    nq: int,
    nu: int,
    Wq: object = 100.0,
    Wv: object = 1.0,
    R: object = 1.0,
    S: object = 10.0,
    terminal_factor: float = 10.0,
    L1: object = 0.0,
) -> TrackingCost:
    """The tracking cost of docs/problems.md by default; each weight float/(n,)/(n, n);
    L1 a float or (nu,) of linear effort weights >= 0."""
    lin = np.broadcast_to(np.asarray(L1, dtype=float), (nu,)).copy()
    if not np.all(np.isfinite(lin)) or np.any(lin < 0):
        raise ConfigError(f"weight L1 must be finite and >= 0, got {L1!r}")
    if not (np.isfinite(terminal_factor) and terminal_factor >= 0):
        raise ConfigError(f"terminal_factor must be a finite number >= 0, got {terminal_factor!r}")
    return TrackingCost(
        Wq=weight_matrix(Wq, nq, "Wq"),
        Wv=weight_matrix(Wv, nq, "Wv"),
        R=weight_matrix(R, nu, "R"),
        S=weight_matrix(S, nu, "S"),
        terminal_factor=float(terminal_factor),
        L1=lin if np.any(lin) else None,
    )
