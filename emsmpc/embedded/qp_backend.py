"""The compiled C step as the QP of emsmpc's Python RTI controller, or of each iteration
of the converged NMPC's Gauss-Newton SQP.

:func:`use_c_step` builds a controller's C step (:mod:`emsmpc.embedded.c_step`) and puts
a :class:`CStepQp` in place of its :class:`~emsmpc.ocp.qp.RtiQp` (the SQP's QP for an
:class:`~emsmpc.controllers.nmpc.NmpcController`, with the range of motion kept). The
controller keeps everything else: the trajectory it shifts, the state and disturbance
estimator, the delay compensation, the output map, the comfort module, the safety
layer, the fallbacks.
Per sample it hands the C step the linearisation point and parameters it would have
given RtiQp (``emsmpc_rti_prepare_at``), and takes back the QP's step on the whole
decision vector. The linearisation, the condensing and the QP solve (DAQP, or HPIPM's
interior point with a tuned BLASFEO) then run in C, with the processor-tuned libraries
where they are installed.

The C step's own output map runs too; its result is not used (the controller's
pipeline decides the stimulation, from the same plan).
"""

from __future__ import annotations

import time

import numpy as np

from emsmpc.controllers.nmpc import NmpcController
from emsmpc.controllers.rti import RtiController
from emsmpc.embedded.c_step import STATUS, BuiltStep, CStep, build
from emsmpc.embedded.libraries import Libraries
from emsmpc.embedded.step_functions import StepFunctions
from emsmpc.errors import ConfigError
from emsmpc.ocp.qp.rti_qp import PreparedQp, QpStep, RtiQp
from emsmpc.ocp.qp.sqp import GaussNewtonSqp


class CStepQp:
    """:class:`~emsmpc.ocp.qp.RtiQp`'s interface (prepare, feedback, step, reset) on the
    compiled C step. It holds one prepared QP at a time, as the C step does.

    Args:
        python_qp: the :class:`~emsmpc.ocp.qp.RtiQp` it replaces (its transcription;
            what the controller reports about its build).
        built: the compiled step (:func:`~emsmpc.embedded.c_step.build` of the
            controller's :class:`StepFunctions`).
        fns: those StepFunctions.
    """

    def __init__(self, python_qp: RtiQp, built: BuiltStep, fns: StepFunctions) -> None:
        self._python = python_qp
        self.tr = python_qp.tr
        self.built, self.dims = built, fns.dims
        self._lay = self.tr.p_layout
        self._c = self._new_state()
        self._last: PreparedQp | None = None
        self.condensed = True

    def _new_state(self) -> CStep:
        return CStep(self.built, self.dims, np.zeros(self.dims.n_w))

    # What the controller reports (RtiController.info): the generated linearisation is
    # the C step's; these say how the Python one was built, for comparison.
    @property
    def linearisation(self):
        return self._python.linearisation

    @property
    def linearisation_status(self) -> str:
        """"c-step" and how it was built (the run summary names it)."""
        return f"c-step (QP by {self.built.qp}; {self.built.libraries.label})"

    @property
    def compile_fell_back(self) -> bool:
        return False

    @property
    def compile_time_s(self) -> float:
        return self.built.compile_time_s

    @property
    def n_v(self) -> int:
        return self._python.n_v

    def reset(self) -> None:
        """Forget the warm start: a fresh C state (allocates; not in the loop)."""
        self._c.close()
        self._c = self._new_state()
        self._last = None

    def prepare(self, w: np.ndarray, P: np.ndarray, *, presolve: bool = True) -> PreparedQp:
        """Linearise and condense at w (n_w,) for P in C (``presolve`` is the C step's
        own: DAQP always solves at the predicted state, the IPM never)."""
        t0 = time.perf_counter()
        lay, N, nq = self._lay, self.dims.N, self.dims.nq
        w = np.asarray(w, float)
        q_ref = np.asarray(P[lay["q_ref"]], float).reshape(N + 1, nq)
        qd_ref = np.asarray(P[lay["qd_ref"]], float).reshape(N + 1, nq)
        p = np.asarray(P[lay["p"]], float).copy()
        status = self._c.prepare_at(w, P[lay["u_prev"]], q_ref, qd_ref, p)
        x0 = np.asarray(P[lay["x0"]], float).copy()
        empty = np.zeros(0)
        # g NaN marks a preparation that failed (a singular collocation block, a
        # Hessian not positive definite): the feedback then reports it not finite.
        g = empty if status == 0 else np.full(1, np.nan)
        self._last = PreparedQp(w.copy(), g, empty, empty, None, x0,
                                time.perf_counter() - t0, p)
        return self._last

    def feedback(self, prepared: PreparedQp, x0: np.ndarray, p: np.ndarray | None = None,
                 u_upper: np.ndarray | None = None,
                 x_gradient: np.ndarray | None = None) -> QpStep:
        """Solve the prepared QP in C with the initial state x0 (nx,) and the model
        parameters p (np,; default the preparation's); the step on the whole decision
        vector."""
        if u_upper is not None or x_gradient is not None:
            raise ConfigError("the C step has no reciprocal bounds or co-activation cost "
                              "(u_upper, x_gradient)")
        if prepared is not self._last:
            raise RuntimeError("the C step holds only its last prepared QP: prepare again")
        self._last = None
        n_w = self.tr.n_w
        if prepared.g.size and not np.all(np.isfinite(prepared.g)):
            return QpStep(np.zeros(n_w), False, "C step: " + STATUS[3], finite=False,
                          prep_time_s=prepared.prep_time_s)
        t0 = time.perf_counter()
        p = prepared.p if p is None else p
        _, status = self._c.feedback(x0, p)
        ok = status == 0
        dw = self._c.step_from(prepared.w) if ok else np.zeros(n_w)
        ok = ok and bool(np.all(np.isfinite(dw)))
        text = f"C step: {STATUS.get(status, status)} (solver exit {self._c.exitflag})"
        return QpStep(dw, ok, text, status != 3, self._c.iterations, prepared.prep_time_s,
                      time.perf_counter() - t0)

    def step(self, w: np.ndarray, P: np.ndarray) -> QpStep:
        """Linearise at w for P and solve with P's own x0 and parameters."""
        lay = self._lay
        return self.feedback(self.prepare(w, P), P[lay["x0"]], P[lay["p"]])


def use_c_step(ctrl: RtiController | NmpcController, libs: Libraries | None = None,
               qp: str = "auto") -> BuiltStep:
    """Build ``ctrl``'s C step (cached once per machine) and make it ctrl's QP; returns
    the build. ``ctrl``: an RTI controller, or an NMPC controller with the Gauss-Newton
    SQP (each of its iterations is then one C step, the range of motion kept as bounded
    states). ``libs``, ``qp``: as :func:`~emsmpc.embedded.c_step.build`. The controller's
    name becomes ``rti-c-<daqp|hpipm>`` or ``nmpc-gn-c-<daqp|hpipm>``.

    Raises:
        ConfigError: what the C step does not cover (:class:`StepFunctions`; an NMPC
            controller with another solver).
        RuntimeError: no C compiler, or the compile failed.
    """
    sqp = isinstance(ctrl, NmpcController)
    if sqp and not isinstance(ctrl.solver, GaussNewtonSqp):
        raise ConfigError(f"the C step iterates the Gauss-Newton SQP; this NMPC solves with "
                          f"{ctrl.solver.name}")
    python_qp = ctrl.solver.qp if sqp else getattr(ctrl, "qp_problem", None)
    if isinstance(python_qp, CStepQp):
        raise ConfigError("ctrl already runs a C step")
    fns = StepFunctions(ctrl, rom_bounds=sqp, p_sensitivity=not sqp)
    built = build(fns, libs=libs, qp=qp)
    c_qp = CStepQp(python_qp, built, fns)
    if sqp:
        ctrl.solver.qp = c_qp
        ctrl.name = f"nmpc-gn-c-{built.qp}"
    else:
        ctrl.qp_problem = c_qp
        ctrl.name = f"rti-c-{built.qp}"
    return built


__all__ = ["CStepQp", "use_c_step"]
