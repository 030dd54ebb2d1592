"""NLP solvers built once from a Transcription: Ipopt, fatrop, CasADi's sqpmethod.

Options are frozen dataclasses; raw CasADi/solver dicts only through the one ``raw``
field. An unknown keyword is a TypeError from the dataclass itself, a bad value a
ConfigError. :meth:`NlpSolver.solve` never raises on a failed solve: the result carries
the solver's status text and a success flag.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from emsmpc.codegen import function_name
from emsmpc.errors import ConfigError
from emsmpc.ocp.transcription import Transcription


@dataclass(frozen=True)
class IpoptOptions:
    """Ipopt (interior point, MUMPS). ``print_level`` 5 shows every iteration."""

    max_iter: int = 500
    tol: float = 1e-8
    acceptable_tol: float = 1e-6
    print_level: int = 0
    hessian: str = "exact"  # or "limited-memory"
    linear_solver: str = "mumps"
    #: MUMPS's fill-reducing ordering, 5 = METIS. Measured against Ipopt's automatic
    #: choice, one NMPC solve from 1 deg off the start (26 / 18 iterations either way):
    #: L5 1247 -> 618 ms, K1 41 -> 30 ms; AMD, AMF, SCOTCH, PORD, QAMD were all slower.
    mumps_pivot_order: int = 5
    expand: bool = True  # MX -> SX before solving (faster evaluation, longer build)
    raw: dict = field(default_factory=dict)

    name = "ipopt"

    def casadi_options(self, tr: Transcription) -> dict[str, Any]:
        if self.hessian not in ("exact", "limited-memory"):
            raise ConfigError(f"hessian must be 'exact' or 'limited-memory', got {self.hessian!r}")
        ipopt = {
            "max_iter": self.max_iter, "tol": self.tol, "acceptable_tol": self.acceptable_tol,
            "print_level": self.print_level, "hessian_approximation": self.hessian,
            "linear_solver": self.linear_solver, "sb": "yes",
        }
        if self.linear_solver == "mumps":
            ipopt["mumps_pivot_order"] = self.mumps_pivot_order
        return {"ipopt": {**ipopt, **self.raw}, "print_time": False, "expand": self.expand}


@dataclass(frozen=True)
class FatropOptions:
    """fatrop (structure-exploiting interior point). The transcription passes its stage
    structure (``structure_detection="manual"``: nx, nu, ng per stage)."""

    max_iter: int = 500
    tol: float = 1e-8
    print_level: int = 0
    expand: bool = True
    raw: dict = field(default_factory=dict)

    name = "fatrop"

    def casadi_options(self, tr: Transcription) -> dict[str, Any]:
        fatrop = {"max_iter": self.max_iter, "tol": self.tol, "print_level": self.print_level}
        return {
            "structure_detection": "manual",
            **tr.stages,
            "equality": [bool(v) for v in tr.equality],
            "fatrop": {**fatrop, **self.raw},
            "print_time": False,
            "expand": self.expand,
        }


@dataclass(frozen=True)
class SqpOptions:
    """CasADi's sqpmethod with a QP solver shipped in the casadi wheel (qrqp, qpoases,
    osqp, hpipm), exact Hessian with regularisation and a merit line search.

    Measured on K1 over 1 s (N = 50) from the reference guess: with the default 3
    line-search steps the second iterate leaves the region where the model is finite
    (NaN from the exponentials) and the solve stops; with 10 it converges in ~230
    iterations to Ipopt's optimum (1e-7 relative): qrqp 0.95 s, osqp 1.8 s, qpoases 33 s.
    """

    qpsol: str = "qrqp"
    max_iter: int = 500
    max_iter_ls: int = 10
    tol_pr: float = 1e-8
    tol_du: float = 1e-6
    expand: bool = True
    raw: dict = field(default_factory=dict)

    name = "sqp"

    def casadi_options(self, tr: Transcription) -> dict[str, Any]:
        if self.qpsol not in ("qpoases", "osqp", "hpipm", "qrqp"):
            raise ConfigError(
                f"qpsol must be one of ['qpoases', 'osqp', 'hpipm', 'qrqp'], got {self.qpsol!r}"
            )
        qp_opts: dict[str, Any] = {"error_on_fail": False}
        if self.qpsol == "qpoases":
            qp_opts.update({"printLevel": "none", "sparse": True})
        elif self.qpsol == "qrqp":
            qp_opts.update({"print_iter": False, "print_header": False})
        elif self.qpsol == "osqp":
            qp_opts.update({"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9,
                                     "max_iter": 20000, "polish": True}})
        opts = {
            "qpsol": self.qpsol, "qpsol_options": qp_opts, "max_iter": self.max_iter,
            "max_iter_ls": self.max_iter_ls,
            "tol_pr": self.tol_pr, "tol_du": self.tol_du, "print_time": False,
            "print_header": False, "print_iteration": False, "print_status": False,
            "convexify_strategy": "regularize", "expand": self.expand, "error_on_fail": False,
        }
        return {**opts, **self.raw}


SolverOptions = IpoptOptions | FatropOptions | SqpOptions
SOLVERS: dict[str, type] = {"ipopt": IpoptOptions, "fatrop": FatropOptions, "sqp": SqpOptions}


def solver_options(name: str, **kwargs: Any) -> SolverOptions:
    """Options for a solver by name ('ipopt', 'fatrop', 'sqp')."""
    if name not in SOLVERS:
        raise ConfigError(f"solver must be one of {list(SOLVERS)}, got {name!r}")
    return SOLVERS[name](**kwargs)


@dataclass(frozen=True)
class NlpResult:
    """One solve: w (n_w,), multipliers, objective, status text, success, iterations, s."""

    w: np.ndarray
    lam_g: np.ndarray
    lam_w: np.ndarray
    objective: float
    status: str
    success: bool
    iterations: int
    solve_time_s: float


class NlpSolver:
    """A CasADi nlpsol built once for a transcription; :meth:`solve` per call."""

    def __init__(self, tr: Transcription, options: SolverOptions | None = None) -> None:
        t0 = time.perf_counter()
        self.transcription = tr
        self.options = options or IpoptOptions()
        plugin = "sqpmethod" if self.options.name == "sqp" else self.options.name
        self._solver = ca.nlpsol(
            function_name(self.options.name, tr.problem.name), plugin, tr.nlp,
            self.options.casadi_options(tr),
        )
        self.build_time_s = time.perf_counter() - t0

    @property
    def name(self) -> str:
        return self.options.name

    def solve(
        self,
        P: np.ndarray,
        w0: np.ndarray,
        lam_g0: np.ndarray | None = None,
        lam_w0: np.ndarray | None = None,
    ) -> NlpResult:
        """Solve from w0 (and multipliers, if given) for the parameters P."""
        tr = self.transcription
        args = {"x0": w0, "p": P, "lbx": tr.lbw, "ubx": tr.ubw, "lbg": tr.lbg, "ubg": tr.ubg}
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        if lam_w0 is not None:
            args["lam_x0"] = lam_w0
        t0 = time.perf_counter()
        try:
            res = self._solver(**args)
            stats = self._solver.stats()
        except RuntimeError as exc:  # a solver that throws still gives a status
            return NlpResult(
                w=np.asarray(w0, float), lam_g=np.zeros(tr.lbg.size),
                lam_w=np.zeros(tr.n_w), objective=float("nan"),
                status=f"exception: {exc}".splitlines()[0], success=False, iterations=0,
                solve_time_s=time.perf_counter() - t0,
            )
        elapsed = time.perf_counter() - t0
        w = np.array(res["x"], dtype=float).ravel()
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(w)))
        status = str(stats.get("return_status", "unknown"))
        if self.options.name == "fatrop" and status.lstrip("-").isdigit():
            # fatrop reports a bare return code; 0 is success.
            status = "Solve_Succeeded" if status == "0" else f"fatrop_return_code_{status}"
        return NlpResult(
            w=w,
            lam_g=np.array(res["lam_g"], dtype=float).ravel(),
            lam_w=np.array(res["lam_x"], dtype=float).ravel(),
            objective=float(res["f"]),
            status=status,
            success=ok,
            iterations=int(stats.get("iter_count", -1)),
            solve_time_s=elapsed,
        )
