"""Eliminating the collocation states from a real-time-iteration QP.

A collocation transcription carries d nx collocation states z_k per interval. In the
Gauss-Newton QP they appear only in their own interval: the collocation residual rows
of stage k (R_k = 0) and the gap rows x_{k+1} - x_end,k, and the cost does not depend
on them. Linearised at the current iterate,

    r_k + R_xu dxu_k + R_z dz_k = 0   =>   dz_k = -R_z^-1 (r_k + R_xu dxu_k),

with dxu_k = (dx_k, du_k), so the gap rows become

    (g_k - G_z R_z^-1 r_k) + (G_xu - G_z R_z^-1 R_xu) dxu_k + dx_{k+1} = 0:

the QP of a multiple-shooting problem with one dense (nx, nx + nu) block per stage. This
is exactly the full QP with the collocation states' own bounds dropped, solved in
(nx + 2 nu)(N + 1) instead of (nx + 2 nu + d nx) N + ... variables (L5 at Radau
degree 2: 1030 instead of 2030), with a batched (N, d nx, d nx) solve to do it. After
the QP, dz is recovered from M = R_z^-1 [r, R_xu] of the same solve. acados condenses
its implicit integrators the same way.

Multiple shooting is the case d = 0: nothing to eliminate, the same dense gap blocks.

The QP data come either from the whole horizon's g and Jacobian (:meth:`condense`) or
from the per-interval blocks of :class:`~emsmpc.ocp.qp.linearisation.StageLinearisation`
(:meth:`condense_stages`), which skips the horizon-sized Jacobian altogether.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from emsmpc.ocp.transcription import Transcription


class StageCondenser:
    """Fixed index maps from the full QP's Jacobian to the condensed one, built once.

    Args:
        tr: a transcription (collocation, or multiple shooting: nothing eliminated).
        J_row, J_col: (nnz,) the row and column of each nonzero of d g / d w, in the
            order the linearisation Function returns its values.

    Attributes:
        kept: (n_c,) positions in w of the condensed variables (all but the collocation
            states), in w's order.
        rows: (m_c,) rows of g kept (all but the collocation residuals), in g's order.
        sparsity: scipy CSC (m_c, n_c) pattern of the condensed Jacobian; its data is
            filled by :meth:`condense` in CSC order.
    """

    def __init__(self, tr: Transcription, J_row: np.ndarray, J_col: np.ndarray) -> None:
        if tr.options.periodic:
            raise ValueError("condensing is for the receding-horizon (non-periodic) NLP")
        m = tr.problem.model
        nx, nu, N = m.nx, m.nu, tr.N
        self.N, self.nx, self.nu = N, nx, nu
        empty = np.zeros((N, 0), int)
        z_cols = tr.xc_idx.T if tr.xc_idx is not None else empty  # (N, nz)
        xu_cols = np.vstack([tr.x_idx[:, :N], tr.u_idx]).T  # (N, nx + nu)
        res_rows = tr.g_path_idx.T if tr.g_path_idx is not None else empty  # (N, nz)
        gap_rows = tr.g_gap_idx[:nx].T  # (N, nx)
        self.nz = z_cols.shape[1]
        n_w, n_g = tr.n_w, tr.lbg.size
        self._res_rows, self._gap_rows, self._z_cols = res_rows, gap_rows, z_cols
        self.kept = np.setdiff1d(np.arange(n_w), z_cols.ravel())
        self.rows = np.setdiff1d(np.arange(n_g), res_rows.ravel())
        col_new = np.full(n_w, -1)
        col_new[self.kept] = np.arange(self.kept.size)
        row_new = np.full(n_g, -1)
        row_new[self.rows] = np.arange(self.rows.size)

        # Which stage, and which position inside its blocks, each row and column has.
        stage_of_row = np.full(n_g, -1)
        pos_res = np.full(n_g, -1)
        pos_gap = np.full(n_g, -1)
        for k in range(N):
            stage_of_row[res_rows[k]] = k
            pos_res[res_rows[k]] = np.arange(self.nz)
            stage_of_row[gap_rows[k]] = k
            pos_gap[gap_rows[k]] = np.arange(nx)
        stage_of_col_z = np.full(n_w, -1)
        pos_z = np.full(n_w, -1)
        pos_xu = np.full((N, n_w), -1)
        for k in range(N):
            stage_of_col_z[z_cols[k]] = k
            pos_z[z_cols[k]] = np.arange(self.nz)
            pos_xu[k, xu_cols[k]] = np.arange(nx + nu)

        J_row, J_col = np.asarray(J_row), np.asarray(J_col)
        k_row = stage_of_row[J_row]
        is_res = pos_res[J_row] >= 0
        is_gap = pos_gap[J_row] >= 0
        is_z = pos_z[J_col] >= 0
        xu_pos = np.where(k_row >= 0, pos_xu[np.maximum(k_row, 0), J_col], -1)
        # Every nonzero of a residual row, and every z column entry, must lie in its own
        # interval's blocks; otherwise the elimination would not be stage-local.
        bad = (is_res & ~((is_z & (stage_of_col_z[J_col] == k_row)) | (xu_pos >= 0))) | (
            is_z & ~is_res & ~(is_gap & (stage_of_col_z[J_col] == k_row))
        )
        if np.any(bad):
            raise ValueError("the Jacobian couples collocation states across intervals")
        nz_, nxu = self.nz, nx + nu
        res_pos = (k_row * nz_ + pos_res[J_row])
        gap_pos = (k_row * nx + pos_gap[J_row])

        def block(sel: np.ndarray, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return np.flatnonzero(sel), flat[sel]  # (nonzero index, flat block position)

        self._Rz = block(is_res & is_z, res_pos * nz_ + pos_z[J_col])
        self._Rxu = block(is_res & ~is_z, res_pos * nxu + xu_pos)
        self._Gz = block(is_gap & is_z, gap_pos * nz_ + pos_z[J_col])
        self._Gxu = block(is_gap & (xu_pos >= 0), gap_pos * nxu + xu_pos)
        # Condensed pattern: the dense (nx, nx + nu) gap blocks plus every other nonzero
        # of a kept row and a kept column.
        direct = np.flatnonzero(~is_res & ~is_z & ~(is_gap & (xu_pos >= 0)))
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(nx), np.arange(nxu), indexing="ij")
        blk_rows = row_new[gap_rows[kk, ii]].ravel()
        blk_cols = col_new[xu_cols[kk, jj]].ravel()
        rows = np.concatenate([row_new[J_row[direct]], blk_rows])
        cols = np.concatenate([col_new[J_col[direct]], blk_cols])
        if np.any(rows < 0) or np.any(cols < 0):
            raise ValueError("condensed pattern refers to an eliminated row or column")
        order = sp.csc_matrix(
            (np.arange(1, rows.size + 1, dtype=float), (rows, cols)),
            shape=(self.rows.size, self.kept.size),
        )
        order.sort_indices()
        self._perm = order.data.astype(int) - 1  # CSC slot -> triplet position
        self._direct = direct
        self.sparsity = order
        self.xu_cols, self.z_cols = xu_cols, z_cols
        # Stage-block route (condense_stages): where the kept rows sit in g_c, and the
        # constant entries (+-1 of the gap, rate and initial-state rows), set once.
        lay = tr.p_layout
        self._c_gap_x = row_new[gap_rows]  # (N, nx)
        self._c_gap_v = row_new[tr.g_gap_idx[nx:].T]  # (N, nu)
        self._c_init = row_new[tr.g_init_idx]  # x_0 - x0, v_0 - u_prev
        self._w_x1 = tr.x_idx[:, 1:].T  # (N, nx)
        self._w_v1, self._w_u = tr.v_idx[:, 1:].T, tr.u_idx.T  # (N, nu)
        self._w_init = np.concatenate([tr.x_idx[:, 0], tr.v_idx[:, 0]])
        p_pos = np.arange(lay["p"].stop)
        self._p_init = np.concatenate([p_pos[lay["x0"]], p_pos[lay["u_prev"]]])
        self._direct_values: np.ndarray | None = None
        if np.any(self._c_gap_x < 0) or np.any(self._c_gap_v < 0) or np.any(self._c_init < 0):
            raise ValueError("a gap or initial-state row was eliminated")

    def set_constants(self, direct_values: np.ndarray) -> None:
        """Record the constant entries of the kept rows (:meth:`direct_values` of a full
        Jacobian) for :meth:`condense_stages`; the caller checks that they are constant."""
        self._direct_values = np.array(direct_values, float)

    def direct_values(self, J_values: np.ndarray) -> np.ndarray:
        """The entries :meth:`set_constants` records, from a full Jacobian's nonzeros."""
        return np.asarray(J_values, float)[self._direct]

    def condense(
        self, g: np.ndarray, J_values: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(g_c (m_c,), J_c values in CSC order, M (N, nz, 1 + nx + nu)) from g (n_g,) and
        the Jacobian's nonzeros at the current iterate; M = R_z^-1 [r, R_xu] per stage,
        what :meth:`collocation_step` needs. Raises numpy's LinAlgError if an R_z is
        singular."""
        N, nx, nu, nz = self.N, self.nx, self.nu, self.nz
        nxu = nx + nu
        Rz = np.zeros(N * nz * nz)
        Rz[self._Rz[1]] = J_values[self._Rz[0]]
        Rxu = np.zeros(N * nz * nxu)
        Rxu[self._Rxu[1]] = J_values[self._Rxu[0]]
        Gz = np.zeros(N * nx * nz)
        Gz[self._Gz[1]] = J_values[self._Gz[0]]
        Gxu = np.zeros(N * nx * nxu)
        Gxu[self._Gxu[1]] = J_values[self._Gxu[0]]
        Rz, Rxu = Rz.reshape(N, nz, nz), Rxu.reshape(N, nz, nxu)
        Gz, Gxu = Gz.reshape(N, nx, nz), Gxu.reshape(N, nx, nxu)
        r = g[self._res_rows]  # (N, nz)
        M, GzM = self._eliminate(Rz, Rxu, r, Gz)
        g_full = g.copy()
        g_full[self._gap_rows] -= GzM[:, :, 0]
        block = Gxu - GzM[:, :, 1:]
        trip = np.concatenate([J_values[self._direct], block.ravel()])
        return g_full[self.rows], trip[self._perm], M

    def _eliminate(self, Rz, Rxu, r, Gz) -> tuple[np.ndarray, np.ndarray]:
        """M = Rz^-1 [r, Rxu] and Gz M per stage (both (N, ., 1 + Rxu's columns))."""
        if self.nz == 0:
            cols = 1 + Rxu.shape[2]
            return np.zeros((self.N, 0, cols)), np.zeros((self.N, self.nx, cols))
        M = np.linalg.solve(Rz, np.concatenate([r[:, :, None], Rxu], axis=2))
        return M, Gz @ M

    def condense_stages(
        self, w: np.ndarray, P: np.ndarray, x_end: np.ndarray, res: np.ndarray,
        J_end: np.ndarray, J_res: np.ndarray, J_end_p: np.ndarray | None = None,
        J_res_p: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """As :meth:`condense`, from the per-interval blocks at w (n_w,) and P:
        x_end (N, nx), res (N, nz), and their Jacobians J_end (N, nx, nx + nu + nz) and
        J_res (N, nz, nx + nu + nz) with respect to (x_k, u_k, z_k). The gap rows are
        x_{k+1} - x_end, so their blocks are -J_end. With the parameter Jacobians
        J_end_p (N, nx, np) and J_res_p (N, nz, np), also S (N, nx, np), how the
        condensed gap rows x_{k+1} - x_end - Gz Rz^-1 res move with p: -(dx_end/dp +
        Gz Rz^-1 dres/dp), from the same solve with Rz (else None)."""
        if self._direct_values is None:
            raise RuntimeError("set_constants() first")
        nxu = self.nx + self.nu
        rhs = J_res[:, :, :nxu]
        with_p = J_end_p is not None and J_res_p is not None
        if with_p:
            rhs = np.concatenate([rhs, J_res_p], axis=2)
        M, GzM = self._eliminate(J_res[:, :, nxu:], rhs, res, -J_end[:, :, nxu:])
        S = -(J_end_p + GzM[:, :, 1 + nxu:]) if with_p else None
        M, GzM = M[:, :, :1 + nxu], GzM[:, :, :1 + nxu]
        g_c = np.empty(self.rows.size)
        g_c[self._c_gap_x] = w[self._w_x1] - x_end - GzM[:, :, 0]
        g_c[self._c_gap_v] = w[self._w_v1] - w[self._w_u]
        g_c[self._c_init] = w[self._w_init] - P[self._p_init]
        block = -J_end[:, :, :nxu] - GzM[:, :, 1:]
        trip = np.concatenate([self._direct_values, block.ravel()])
        return g_c, trip[self._perm], M, S

    @property
    def gap_rows_c(self) -> np.ndarray:
        """(N, nx) where each stage's gap rows x_{k+1} - x_end sit in the condensed g."""
        return self._c_gap_x

    @property
    def rate_rows_c(self) -> np.ndarray:
        """(N, nu) where each stage's rows v_{k+1} - u_k sit in the condensed g."""
        return self._c_gap_v

    @property
    def init_rows_c(self) -> np.ndarray:
        """(nx + nu,) where the rows x_0 - x0, v_0 - u_prev sit in the condensed g."""
        return self._c_init

    def collocation_step(self, M: np.ndarray, dxu: np.ndarray) -> np.ndarray:
        """dz (N, nz) from M of :meth:`condense` and dxu (N, nx + nu) per stage."""
        return -(M[:, :, 0] + np.einsum("kij,kj->ki", M[:, :, 1:], dxu))
