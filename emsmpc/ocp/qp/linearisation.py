"""The dynamics' linearisation over the horizon, one interval's Function mapped N times.

RTI needs, at every sample, the value and the Jacobian of each interval's dynamics:
x_end and the collocation residuals of :attr:`Transcription.stage_dynamics` with respect
to (x_k, u_k, z_k). Differentiating the whole horizon's constraint vector (one SX
Function over all of w) gives the same numbers but builds and evaluates a graph N times
the size; here one interval's Jacobian is built once, mapped over the N intervals
(``Function.map``, a loop inside CasADi), and compiled to C (:mod:`emsmpc.codegen`,
cached, so the compiler runs once per machine; without a compiler it runs in the VM).

Arguments and results pass through fixed numpy buffers bound with
``Function.buffer()``: CasADi's numpy <-> DM conversion (~0.1 us per number) would
otherwise cost more than the compiled evaluation (measured on L5: 0.29 ms in, 1.3 ms out,
against 0.43 ms for the evaluation itself).
"""

from __future__ import annotations

from enum import Enum

import casadi as ca
import numpy as np

from emsmpc.codegen import CompiledFunction, compiled, function_name
from emsmpc.errors import ConfigError, parse_choice
from emsmpc.ocp.transcription import Transcription


class Linearisation(str, Enum):
    """How the receding-horizon QP linearises the dynamics every sample.

    COMPILED: one interval's Jacobian mapped over the horizon in generated C (compiled
    once per machine, cached; in CasADi's VM where no C compiler works, and it says so).
    VM: the same mapped Function in CasADi's virtual machine.
    HORIZON: the Jacobian of the whole constraint vector, one SX Function (the reference
    route the other two are tested against).
    """

    COMPILED = "compiled"
    VM = "vm"
    HORIZON = "horizon"


class StageLinearisation:
    """Values and dense Jacobian blocks of every interval's dynamics at a w.

    Args:
        tr: the transcription (collocation or multiple shooting).
        mode: :attr:`Linearisation.COMPILED` (C, falling back to the VM where no compiler
            works; see :attr:`status`) or :attr:`Linearisation.VM`.

    Attributes:
        status: how the mapped Function runs ("compiled", "cached", or why in the VM).
        is_compiled: whether it runs as generated C.
        compile_time_s: s in the C compiler at construction (0 when cached).
    """

    def __init__(self, tr: Transcription, mode: Linearisation | str = Linearisation.COMPILED
                 ) -> None:
        mode = parse_choice(Linearisation, mode, "linearisation")
        if mode is Linearisation.HORIZON:
            raise ConfigError("StageLinearisation is the per-interval route: mode must be "
                              "'compiled' or 'vm', got 'horizon'")
        dyn = tr.stage_dynamics
        m = tr.problem.model
        nx, nu, N = m.nx, m.nu, tr.N
        nz = dyn.size1_in(2)
        self.N, self.nx, self.nu, self.nz = N, nx, nu, nz
        x, u, z, p = (ca.SX.sym(n, dyn.size1_in(i)) for i, n in enumerate("xuzp"))
        x_end, res = dyn(x, u, z, p)
        J = ca.jacobian(ca.vertcat(x_end, res), ca.vertcat(x, u, z))
        # d(x_end, res)/dp, dense: how the QP's gaps move with the parameters (the
        # disturbance estimate that arrives with the measurement, after preparation).
        self.n_p = p.numel()
        Jp = ca.densify(ca.jacobian(ca.vertcat(x_end, res), p))
        # One dense output per interval: x_end, residuals, then J's structural nonzeros,
        # then Jp row-major.
        out = ca.vertcat(x_end, res, *J.nonzeros(), ca.vec(Jp.T))
        stage = ca.Function(function_name("rti_stage_lin", tr.problem.name.lower()),
                            [x, u, z, p], [out])
        # The interval's Function is compiled, not the map: one library per model,
        # whatever the horizon.
        c = compiled(stage) if mode is Linearisation.COMPILED else CompiledFunction(stage, "vm")
        self.status, self.compile_time_s = c.status, c.compile_time_s
        self.is_compiled = c.is_compiled
        self.function = c.function.map(f"{stage.name()}_map{N}", "serial", N, [3], [])
        nv = nx + nu + nz
        self._n_jac = J.nnz()
        self._n_out = nx + nz + J.nnz() + (nx + nz) * self.n_p
        # Where each nonzero of J goes in the dense (nx + nz, nv) block (row-major).
        sp_J = J.sparsity()
        self._dense_pos = np.asarray(sp_J.row()) * nv + np.repeat(
            np.arange(nv), np.diff(np.asarray(sp_J.colind())))
        self._nv = nv
        # Gather maps from w to the stacked stage inputs (stage-major = column-major).
        self._x_pos = tr.x_idx[:, :N].T.ravel()
        self._u_pos = tr.u_idx.T.ravel()
        self._z_pos = tr.xc_idx.T.ravel() if tr.xc_idx is not None else np.zeros(0, int)
        self._p_slice = tr.p_layout["p"]
        self._bufs = [np.zeros(nx * N), np.zeros(nu * N), np.zeros(nz * N),
                      np.zeros(dyn.size1_in(3))]
        self._res = np.zeros(self._n_out * N)
        self._fb, self._eval = self.function.buffer()
        for i, b in enumerate(self._bufs):
            self._fb.set_arg(i, memoryview(b))
        self._fb.set_res(0, memoryview(self._res))
        self._dense = np.zeros((N, (nx + nz) * nv))

    def __call__(
        self, w: np.ndarray, P: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x_end (N, nx), res (N, nz), J_end (N, nx, nv), J_res (N, nz, nv)) at w, P,
        nv = nx + nu + nz, the Jacobians with respect to (x_k, u_k, z_k). The arrays are
        views of this object's buffers: the next call overwrites them."""
        bx, bu, bz, bp = self._bufs
        np.take(w, self._x_pos, out=bx)
        np.take(w, self._u_pos, out=bu)
        if bz.size:
            np.take(w, self._z_pos, out=bz)
        bp[:] = P[self._p_slice]
        self._eval()
        if self._fb.ret() != 0:
            raise RuntimeError(f"{self.function.name()} returned {self._fb.ret()}")
        nx, nz, N = self.nx, self.nz, self.N
        out = self._res.reshape(N, self._n_out)
        first = nx + nz + self._n_jac
        self._dense[:, self._dense_pos] = out[:, nx + nz:first]
        J = self._dense.reshape(N, nx + nz, self._nv)
        self._Jp = out[:, first:].reshape(N, nx + nz, self.n_p)
        self.last = (out[:, :nx], out[:, nx:nx + nz], J[:, :nx], J[:, nx:])
        return self.last

    def parameter_jacobians(self) -> tuple[np.ndarray, np.ndarray]:
        """(d x_end/dp (N, nx, np), d res/dp (N, nz, np)) of the last call (views)."""
        return self._Jp[:, :self.nx], self._Jp[:, self.nx:]
