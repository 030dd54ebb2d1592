"""Offline trajectory optimisation: the whole exercise as one NLP.

    from emsmpc.ocp import problems
    from emsmpc.ocp.offline import OfflineOptimizer
    opt = OfflineOptimizer(problems.k1())          # build once (transcription + solver)
    sol = opt.solve()                              # Solution, with status
    sol2 = opt.solve(warm_start=sol)               # reuse primal and dual values

The horizon covers ``duration`` seconds on the problem's grid dt. The defaults, the same
for this module and ``emsmpc optimize`` (:func:`offline_defaults`): the transcription by
the problem's measured stiffness (multiple shooting for K1, Radau collocation for L5),
Ipopt, and one period of the reference unless the NLP would exceed
:data:`DEFAULT_STATE_INTERVALS` (L5: the first 2.5 s of its 11.5 s period). The initial
guess is the reference itself (q, qd on the reference, no activation, no stimulation) or,
with ``initial_guess="simulate"``, the model run from x0 with no stimulation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from enum import Enum

import casadi as ca
import numpy as np

from emsmpc.errors import ConfigError, parse_choice
from emsmpc.ocp.problems import Problem, samples_for
from emsmpc.ocp.solution import COST_TERM_NAMES, Solution
from emsmpc.ocp.solvers import IpoptOptions, NlpSolver, SolverOptions
from emsmpc.ocp.transcription import (
    Transcription,
    TranscriptionOptions,
    default_transcription,
    transcribe,
)


class InitialGuess(str, Enum):
    """Where an offline solve starts: on the reference (q, qd on it, no activation, no
    stimulation) or an unstimulated simulation of the model from x0."""

    REFERENCE = "reference"
    SIMULATE = "simulate"


#: Default budget of an offline NLP, in state-intervals (nx x N): one reference period when
#: it fits (K1: 4 x 250 = 1000), else the first budget / nx intervals. 2500 gives L5
#: (nx 20) 125 intervals, 2.5 s: measured 94 s and 1.2 GB with Ipopt on 2 cores (36 s of
#: it expanding the NLP to SX, 92 iterations), where its full 11.5 s period takes many
#: minutes.
DEFAULT_STATE_INTERVALS = 2500


@dataclass(frozen=True)
class OfflineDefaults:
    """What an offline solve uses unless told otherwise (:func:`offline_defaults`).

    Attributes:
        transcription: :func:`~emsmpc.ocp.transcription.default_transcription`.
        solver: "ipopt" (MUMPS with METIS: L5 over 1 s 4.2 s, against fatrop's 5.5 s).
        duration: s, the horizon.
        note: why the horizon is shorter than the reference's period, or "".
    """

    transcription: TranscriptionOptions
    solver: str
    duration: float
    note: str = ""


def offline_defaults(problem: Problem) -> OfflineDefaults:
    """The defaults of an offline solve of ``problem`` (see the module docstring)."""
    period = float(getattr(problem.reference, "period", 5.0))
    n_period = samples_for(period, problem.dt)
    n_max = max(1, DEFAULT_STATE_INTERVALS // problem.model.nx)
    note = ""
    duration = period
    if n_period > n_max:
        duration = n_max * problem.dt
        note = (f"{problem.name} optimises the first {duration:g} s by default; the full "
                f"{period:g} s exercise works but takes minutes (duration={period:g})")
    return OfflineDefaults(default_transcription(problem), "ipopt", duration, note)


#: Longest offline horizon, s: an NLP over 15 000 intervals already needs hours of Ipopt
#: and gigabytes (L5 collocation: ~80 variables per interval).
MAX_OFFLINE_DURATION_S = 300.0


def horizon_for(problem: Problem, duration: float | None, field: str = "duration") -> int:
    """Intervals covering ``duration`` s (default: one reference period, else 5 s), by
    the rule of :func:`~emsmpc.ocp.problems.samples_for` (at least one sample, rounded to
    whole samples, at most :data:`MAX_OFFLINE_DURATION_S`); errors name ``field``."""
    if duration is None:
        duration = float(getattr(problem.reference, "period", 5.0))
    return samples_for(duration, problem.dt, field, MAX_OFFLINE_DURATION_S,
                       " (one NLP over the whole horizon: longer ones need hours of solver "
                       "time and gigabytes)")


class OfflineOptimizer:
    """Transcription and solver of one problem over a fixed horizon, built once.

    Args:
        problem: the reference problem.
        duration: s, horizon length (default :func:`offline_defaults`: one period of the
            reference, L5 its first 2.5 s).
        transcription: how to transcribe (default :func:`offline_defaults`: by the
            problem's stiffness, multiple shooting for K1, collocation for L5).
        solver: solver options (default Ipopt).
    """

    def __init__(
        self,
        problem: Problem,
        duration: float | None = None,
        transcription: TranscriptionOptions | None = None,
        solver: SolverOptions | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.problem = problem
        defaults = offline_defaults(problem) if duration is None or transcription is None \
            else None
        self.N = horizon_for(problem, defaults.duration if duration is None else duration)
        self.transcription: Transcription = transcribe(
            problem, self.N, defaults.transcription if transcription is None else transcription)
        self.solver = NlpSolver(self.transcription, solver or IpoptOptions())
        m = problem.model
        xs, us = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu)
        out = m.outputs(x=xs, u=us, p=ca.DM(m.p_nominal))
        self._torques = ca.Function(
            "node_torques", [xs, us],
            [out["tau_muscle"], out["tau_passive"], out["tau_seat"], out["tau_gravity"]]
        ).map(self.N + 1)
        self.build_time_s = time.perf_counter() - t0

    def reference_window(self, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t (N+1,), q_ref, qd_ref (N+1, nq)) from t0; a sampled reference that ends
        before the horizon does is a ConfigError naming both times."""
        t = t0 + self.problem.dt * np.arange(self.N + 1)
        check = getattr(self.problem.reference, "check_covers", None)
        if check is not None:
            check(float(t[0]), float(t[-1]))
        q, qd, _ = self.problem.reference(t)
        return t, q, qd

    def initial_guess(
        self, how: InitialGuess | str, x0: np.ndarray, t0: float = 0.0
    ) -> np.ndarray:
        """A decision vector: on the reference or an unstimulated run (:class:`InitialGuess`)."""
        tr, m = self.transcription, self.problem.model
        how = parse_choice(InitialGuess, how, "initial_guess")
        _, q, qd = self.reference_window(t0)
        if how is InitialGuess.REFERENCE:
            return tr.reference_guess(x0, q, qd)
        xs = ca.SX.sym("x", m.nx)
        ode = m.ode(xs, ca.DM.zeros(m.nu), ca.DM(m.p_nominal))
        grid = list(self.problem.dt * np.arange(1, self.N + 1))
        sim = ca.integrator("guess", "cvodes", {"x": xs, "ode": ode}, 0.0, grid)
        traj = np.array(sim(x0=x0)["xf"], dtype=float).T
        x = np.clip(np.vstack([x0, traj]), tr.lbw[tr.x_idx].T, tr.ubw[tr.x_idx].T)
        return tr.pack(x, np.zeros((self.N, m.nu)))

    def solve(
        self,
        x0: np.ndarray | None = None,
        t0: float = 0.0,
        *,
        warm_start: Solution | None = None,
        initial_guess: InitialGuess | str = InitialGuess.REFERENCE,
        p: np.ndarray | None = None,
    ) -> Solution:
        """Solve from state x0 (default the problem's) at reference time t0 (s), from the
        warm start of an earlier Solution or the ``initial_guess``
        (:class:`InitialGuess`); ``p`` the model parameters (default nominal)."""
        initial_guess = parse_choice(InitialGuess, initial_guess, "initial_guess")
        pr, tr = self.problem, self.transcription
        x0 = pr.x0 if x0 is None else np.asarray(x0, float)
        t, q_ref, qd_ref = self.reference_window(t0)
        P = tr.parameters(x0, q_ref, qd_ref, None, p)
        if warm_start is not None:
            if warm_start.w.shape != (tr.n_w,):
                raise ConfigError(
                    f"warm start has {warm_start.w.size} variables, this problem {tr.n_w}"
                )
            res = self.solver.solve(P, warm_start.w, warm_start.lam_g, warm_start.lam_w)
        else:
            res = self.solver.solve(P, self.initial_guess(initial_guess, x0, t0))
        return self._solution(res, t, q_ref, qd_ref, P)

    def _solution(self, res, t, q_ref, qd_ref, P) -> Solution:
        pr, tr, m = self.problem, self.transcription, self.problem.model
        x, u = tr.unpack(res.w)
        u_nodes = np.vstack([u, u[-1:]])
        tau_m, tau_p, tau_s, tau_g = (
            np.array(v, dtype=float).T.reshape(self.N + 1, m.nq)
            for v in self._torques(x.T, u_nodes.T)
        )
        terms = np.array(tr.terms(res.w, P), dtype=float).ravel()
        sl = m.slices()
        return Solution(
            problem=pr.name,
            joint_names=m.free_joints,
            group_names=m.stimulated,
            t=t,
            x=x,
            u=u,
            q=x[:, sl["q"]],
            qd=x[:, sl["qd"]],
            a=x[:, sl["a"]],
            fit=x[:, sl["fit"]] if "fit" in sl else None,
            q_ref=q_ref,
            qd_ref=qd_ref,
            tau_muscle=tau_m,
            tau_passive=tau_p,
            tau_seat=tau_s,
            tau_gravity=tau_g,
            device=m.device,
            q_min=pr.q_min,
            q_max=pr.q_max,
            cost_terms={n: float(v) for n, v in zip(COST_TERM_NAMES, terms, strict=True)},
            objective=res.objective,
            solver=self.solver.name,
            transcription=tr.options.scheme.value,
            status=res.status,
            success=res.success,
            iterations=res.iterations,
            build_time_s=self.build_time_s,
            solve_time_s=res.solve_time_s,
            w=res.w,
            lam_g=res.lam_g,
            lam_w=res.lam_w,
        )


def optimize(
    problem: Problem,
    duration: float | None = None,
    transcription: TranscriptionOptions | None = None,
    solver: SolverOptions | None = None,
    **solve_kwargs: object,
) -> Solution:
    """Build and solve once: ``OfflineOptimizer(...).solve(**solve_kwargs)``."""
    return OfflineOptimizer(problem, duration, transcription, solver).solve(**solve_kwargs)


__all__ = [
    "DEFAULT_STATE_INTERVALS",
    "MAX_OFFLINE_DURATION_S",
    "InitialGuess",
    "OfflineDefaults",
    "OfflineOptimizer",
    "horizon_for",
    "offline_defaults",
    "optimize",
]
