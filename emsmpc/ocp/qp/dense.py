"""The step's QP condensed onto the controls, for a dense solver set up before the measurement.

After the collocation states are eliminated (:mod:`~emsmpc.ocp.qp.condensing`) the QP of
a receding-horizon step is that of a multiple-shooting problem over the stage states
x_k (nx), the previous controls v_k (nu) and the controls u_k (nu):

    dx_0 = x0 - w_x0,   dx_{k+1} = A_k dx_k + B_k du_k + c_k,
    dv_0 = -g_v0,       dv_{k+1} = du_k - g_vk,

so every state is an affine function of the N nu controls. :class:`ControlCondenser`
substitutes it (one forward recursion over the stages, its right-hand sides all at once):

    dX = Gamma du + Phi dx0 + Sigma dp + xc,

which leaves a dense QP in du alone,

    min 1/2 du' Hc du + fc' du   s.t.   lu <= du <= hu,   la <= Gamma_a du <= ha,

with the bounded states as the general rows (Gamma_a: their rows of Gamma; the
activations, and the range of motion when the QP keeps it) and the controls' own bounds
as simple bounds. The bounds of v_{k+1} are those of u_k
(the equality makes them the same variable), so they are not repeated.

Hc, Gamma_a and the constant parts of fc and of the bounds depend only on the
linearisation, so they are computed in RTI's preparation phase; the measurement moves
fc by (d fc / d dx0) dx0 and the activation bounds by Phi_a dx0, a few small products in
the feedback phase. The disturbance estimate p moves them in the same way through
Sigma, the gap rows' sensitivity to p carried along the recursion.

A dense QP of N nu variables suits an active-set solver that factors Hc and the
constraints once (DAQP: :mod:`~emsmpc.ocp.qp.daqp_solver`), here in the preparation
phase, and then solves with a new linear term and new bounds from the last active set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from emsmpc.errors import ConfigError


@dataclass(frozen=True, eq=False)
class DenseQp:
    """One step's QP in the controls (module docstring), at the x0 and p it was built with.

    Attributes:
        H_upper: (n, n) Hc's upper triangle (the lower is zero), n = N nu (controls
            stage-major: u_0, u_1, ...); :meth:`hessian` gives the whole matrix.
        f: (n,) fc.
        A: (m, n) Gamma_a, the activation states' rows.
        lu, hu: (n,) bounds of du; la, ha: (m,) of Gamma_a du.
        f_x0: (n, nx) d fc / d x0.  f_p: (n, np) d fc / d p, or None.
        a_x0: (m, nx) how Gamma_a du's offset moves with x0 (the bounds move by minus it).
        a_p: (m, np) the same for p, or None.
        Gamma: (N nx, n) dx_1..N by du; Phi: (N nx, nx) by dx0; Sigma: (N nx, np) or None.
        xc: (N nx,) dx_1..N at du = 0 with the built x0 and p.
        v0: (nu,) dv_0; gv: (N, nu) the offsets g_vk; dx0: (nx,) x0 - w_x0.
    """

    H_upper: np.ndarray
    f: np.ndarray
    A: np.ndarray
    lu: np.ndarray
    hu: np.ndarray
    la: np.ndarray
    ha: np.ndarray
    f_x0: np.ndarray
    f_p: np.ndarray | None
    a_x0: np.ndarray
    a_p: np.ndarray | None
    Gamma: np.ndarray
    Phi: np.ndarray
    Sigma: np.ndarray | None
    xc: np.ndarray
    v0: np.ndarray
    gv: np.ndarray
    dx0: np.ndarray

    @property
    def n(self) -> int:
        return int(self.H_upper.shape[0])

    def hessian(self) -> np.ndarray:
        """(n, n) Hc, the whole symmetric matrix."""
        U = self.H_upper
        return U + np.triu(U, 1).T


class ControlCondenser:
    """Fixed index maps from the stage-structured QP to the dense one, built once.

    Args:
        H: (n_v, n_v) scipy sparse, the constant Hessian on the kept variables.
        J_pattern: (n_g, n_v) scipy CSC with sorted indices, the condensed Jacobian's
            pattern (its values come in its ``data`` order).
        x_pos, v_pos: (nx, N+1), (nu, N+1) where each stage's x_k, v_k sit among the
            kept variables; u_pos (nu, N) the same for u_k.
        init_rows: (nx + nu,) the rows x_0 - x0, v_0 - u_prev of g.
        gap_x_rows: (N, nx), gap_v_rows (N, nu): the rows x_{k+1} - ..., v_{k+1} - u_k.
        lbw, ubw: (n_v,) the kept variables' bounds (inf where there is none).

    Every state of x_1..N with a finite bound becomes a general row (the activations;
    the range of motion too when the QP keeps it); x_0's bounds are not rows, x_0 is the
    measurement.

    Raises:
        ConfigError: the pattern is not that of a multiple-shooting QP (a gap row that
            touches variables outside its own and the next stage).
    """

    def __init__(self, H: sp.spmatrix, J_pattern: sp.csc_matrix, x_pos: np.ndarray,
                 v_pos: np.ndarray, u_pos: np.ndarray, init_rows: np.ndarray,
                 gap_x_rows: np.ndarray, gap_v_rows: np.ndarray, lbw: np.ndarray,
                 ubw: np.ndarray) -> None:
        nx, N1 = x_pos.shape
        nu, N = u_pos.shape
        self.nx, self.nu, self.N = nx, nu, N
        self.n = N * nu
        self._u_cols = u_pos.T.ravel()  # du's order among the kept variables
        self._x_cols = x_pos[:, 1:].T.ravel()  # dx_1..N, stage-major
        self._x0_cols = x_pos[:, 0]
        self._v_cols = v_pos.T.ravel()  # dv_0..N
        self._init_x, self._init_v = init_rows[:nx], init_rows[nx:]
        self._gap_x, self._gap_v = gap_x_rows, gap_v_rows
        n_v = H.shape[0]
        self._n_v = n_v
        # Where the blocks of the gap rows sit in J's data: J's row of x_{k+1} - ... has
        # +I on x_{k+1} and -[A_k B_k] on (x_k, u_k), nothing else.
        slot = np.full((J_pattern.shape[0], n_v), -1)
        J = J_pattern.tocsc()
        J.sort_indices()
        for c in range(n_v):
            lo, hi = J.indptr[c], J.indptr[c + 1]
            slot[J.indices[lo:hi], c] = np.arange(lo, hi)
        xu = np.concatenate([x_pos[:, :N], u_pos], axis=0)  # (nx + nu, N)
        self._AB_slots = np.stack([slot[gap_x_rows[k]][:, xu[:, k]] for k in range(N)])
        self._I_slots = np.stack([slot[gap_x_rows[k]][:, x_pos[:, k + 1]] for k in range(N)])
        counted = (np.count_nonzero(self._AB_slots >= 0)
                   + np.count_nonzero(self._I_slots >= 0))
        if counted != np.count_nonzero(slot[gap_x_rows.ravel()] >= 0):
            raise ConfigError("the dense QP needs a multiple-shooting structure: a gap row "
                              "touches variables outside its own and the next stage")
        self._AB_slots = np.where(self._AB_slots >= 0, self._AB_slots, J.nnz)  # -> 0.0
        self._I_slots = np.where(self._I_slots >= 0, self._I_slots, J.nnz)
        # The cost in the three groups: x (dense in du), o = (v, u) (a constant
        # selection of du), and the x_0 terms (moved by the measurement).
        H = sp.csr_matrix(H)
        xc_, oc = self._x_cols, np.concatenate([self._v_cols, self._u_cols])
        self._H_xx = H[xc_][:, xc_].tocsr()
        self._H_xo = H[xc_][:, oc].tocsr()
        self._H_oo = H[oc][:, oc].tocsr()
        self._H_x0 = H[xc_][:, self._x0_cols].tocsr()  # dx_1..N with dx_0
        self._H_o0 = H[oc][:, self._x0_cols].tocsr()
        # Only the weighted rows of dX enter Gamma' H_xx Gamma; a diagonal weight (the
        # tracking costs) makes it one symmetric rank-k product of the scaled rows.
        self._w_rows = np.flatnonzero(np.diff(self._H_xx.indptr) > 0)
        self._H_ww = self._H_xx[self._w_rows][:, self._w_rows].tocsr()
        d = self._H_ww.diagonal()
        self._sqrt_w = (np.sqrt(d) if (sp.diags(d) - self._H_ww).nnz == 0 and np.all(d >= 0)
                        else None)
        # Couplings of x with (v, u) and with x_0: none in the shipped costs; kept general.
        self._coupled = self._H_xo.nnz > 0 or self._H_x0.nnz > 0 or self._H_o0.nnz > 0
        self._H_ox = self._H_xo.T.tocsr()
        self._H_x0 = self._H_x0.toarray()  # (N nx, nx) and ((N + 1) nu + n, nx): small
        self._H_o0 = self._H_o0.toarray()
        # (v, u) = E du + e: v_0 = -g_v0, v_{k+1} = du_k - g_vk, u = du.
        E_v = sp.vstack([sp.csr_matrix((nu, self.n)),
                         sp.identity(self.n, format="csr")]).tocsr()
        self._E = sp.vstack([E_v, sp.identity(self.n, format="csr")]).tocsr()
        self._Hc_oo_upper = np.triu(np.asarray((self._E.T @ self._H_oo @ self._E).todense()))
        self._lu, self._hu = lbw[self._u_cols], ubw[self._u_cols]
        self._o_cols = oc
        self._checked = False
        # The bounded states: rows of dX with a finite bound (x_0's are the measurement's).
        lx, hx = lbw[self._x_cols], ubw[self._x_cols]
        self._a_rows = np.flatnonzero(np.isfinite(lx) | np.isfinite(hx))
        self._la, self._ha = lx[self._a_rows], hx[self._a_rows]
        self.m = int(self._a_rows.size)
        if N1 != N + 1:
            raise ConfigError("x_pos must have N + 1 stages")

    @property
    def u_cols(self) -> np.ndarray:
        """(N nu,) where du's entries sit among the kept variables."""
        return self._u_cols

    def _Et(self, r: np.ndarray) -> np.ndarray:
        """E' r for r (an array) on (v, u) (rows): v_{k+1} and u_k are both du_k; v_0 is
        fixed."""
        nv = self.nu * (self.N + 1)
        return r[self.nu:nv] + r[nv:]

    def _offset(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v0 (nu,), gv (N, nu)): dv_0 and the offsets of dv_{k+1} = du_k - g_vk."""
        return -g[self._init_v], g[self._gap_v]

    def condense(self, g: np.ndarray, J_values: np.ndarray, q: np.ndarray,
                 w: np.ndarray, gap_sensitivity: np.ndarray | None = None) -> DenseQp:
        """The dense QP at the linearisation whose constraint values are g (n_g,), J's
        values J_values, gradient q (n_v,), at w's kept values w (n_v,) (the bounds are
        on w + dv), with the gap rows' sensitivity to the parameters (N, nx, np) when
        the feedback will move them. Raises numpy's LinAlgError on a non-finite QP."""
        nx, nu, N, n = self.nx, self.nu, self.N, self.n
        vals = np.append(np.asarray(J_values, float), 0.0)
        if not self._checked:
            # The x_{k+1} coefficients are constants of the transcription: checked once.
            if not np.allclose(vals[self._I_slots], np.eye(nx), rtol=0, atol=1e-12):
                raise ConfigError("a gap row's x_{k+1} coefficient is not 1")
            self._checked = True
        AB = -vals[self._AB_slots]  # (N, nx, nx + nu): dx_{k+1} = A dx_k + B du_k + c
        A_k, B_k = AB[:, :, :nx], AB[:, :, nx:]
        c = -g[self._gap_x]  # (N, nx)
        n_p = 0 if gap_sensitivity is None else gap_sensitivity.shape[2]
        # One forward recursion for every right-hand side, columns [dx0 | dp | 1 | du]:
        # stage k's rows are zero in the columns of u_k, u_k+1, ..., so the product
        # runs over a prefix that grows by nu per stage (half the work of the full width).
        m0 = nx + n_p + 1
        cols = m0 + n
        X = np.zeros((N + 1, nx, cols))
        X[0, :, :nx] = np.eye(nx)
        for k in range(N):
            width = m0 + k * nu
            np.matmul(A_k[k], X[k, :, :width], out=X[k + 1, :, :width])
            X[k + 1, :, width:width + nu] = B_k[k]
            if n_p:
                X[k + 1, :, nx:nx + n_p] -= gap_sensitivity[k]  # g_x moves by S dp
            X[k + 1, :, m0 - 1] += c[k]
        X = X[1:].reshape(N * nx, cols)
        Phi, Gamma = X[:, :nx], X[:, m0:]
        Sigma = X[:, nx:nx + n_p] if n_p else None
        dx0 = -g[self._init_x]
        xc = X[:, m0 - 1] + Phi @ dx0  # with the x0 of this g
        v0, gv = self._offset(g)
        e = np.concatenate([v0, -gv.ravel(), np.zeros(n)])  # (v, u) at du = 0
        # Cost: 1/2 (dX' H_xx dX + 2 dX' H_xo o + o' H_oo o + 2 dX' H_x0 dx0 ...) + q' dv.
        Gw = Gamma[self._w_rows]
        # Only Hc's upper triangle is formed: the Cholesky reads no more.
        if self._sqrt_w is not None:
            Gs = self._sqrt_w[:, None] * Gw
            Hc = sla.blas.dsyrk(1.0, Gs, trans=1, lower=0)  # Gs' Gs, upper triangle
        else:
            Hc = np.triu(Gw.T @ (self._H_ww @ Gw))
        Hc += self._Hc_oo_upper
        qx, qo = q[self._x_cols], q[self._o_cols]
        # d/d du of the cost at du = 0, and how it moves with dx0 (xc moves by Phi dx0)
        # and with dp (by Sigma dp): Gamma' H_xx [xc Phi Sigma] + Gamma' q_x + E' (...).
        Xw = X[self._w_rows, :m0].copy()  # [Phi Sigma xc] on the weighted rows
        Xw[:, -1] = xc[self._w_rows]
        HXw = (self._sqrt_w**2)[:, None] * Xw if self._sqrt_w is not None else self._H_ww @ Xw
        GH = Gw.T @ HXw  # (n, nx + np + 1)
        f = GH[:, -1] + Gamma.T @ qx + self._Et(qo + self._H_oo @ e)
        f_x0 = GH[:, :nx]
        f_p = GH[:, nx:nx + n_p] if n_p else None
        if self._coupled:
            cross = self._Et(self._H_ox @ Gamma)  # E' H_ox Gamma
            Hc += np.triu(cross + cross.T)
            f = f + Gamma.T @ (self._H_xo @ e + self._H_x0 @ dx0) + self._Et(
                self._H_ox @ xc + self._H_o0 @ dx0)
            f_x0 = f_x0 + Gamma.T @ self._H_x0 + self._Et(self._H_ox @ Phi + self._H_o0)
            if Sigma is not None:
                f_p = f_p + self._Et(self._H_ox @ Sigma)
        wu, wx = w[self._u_cols], w[self._x_cols]
        a = self._a_rows
        return DenseQp(
            H_upper=Hc, f=np.asarray(f).ravel(), A=Gamma[a], lu=self._lu - wu, hu=self._hu - wu,
            la=self._la - wx[a] - xc[a], ha=self._ha - wx[a] - xc[a],
            f_x0=np.asarray(f_x0), f_p=None if f_p is None else np.asarray(f_p),
            a_x0=Phi[a], a_p=None if Sigma is None else Sigma[a], Gamma=Gamma, Phi=Phi,
            Sigma=Sigma, xc=xc, v0=v0, gv=gv, dx0=dx0)

    def expand(self, qp: DenseQp, du: np.ndarray, d_x0: np.ndarray,
               d_p: np.ndarray | None = None) -> np.ndarray:
        """dv (n_v,) on the kept variables from the controls' step du (n,), for the QP
        built at (x0, p) and solved at (x0 + d_x0, p + d_p)."""
        dX = qp.Gamma @ du + qp.xc + qp.Phi @ d_x0
        if d_p is not None and qp.Sigma is not None:
            dX += qp.Sigma @ d_p
        dv = np.empty(self._n_v)
        dv[self._x0_cols] = qp.dx0 + d_x0
        dv[self._x_cols] = dX
        dv[self._v_cols] = np.concatenate([qp.v0, (du.reshape(self.N, self.nu) - qp.gv).ravel()])
        dv[self._u_cols] = du
        return dv
