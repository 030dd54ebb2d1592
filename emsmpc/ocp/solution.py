"""The result of an optimal-control solve, always with a status.

A :class:`Solution` is complete whether the solve succeeded or not: trajectories of the
last iterate, torques split by source, cost terms, timings, and ``status`` /
``success`` saying what the solver reported. Angles rad, rates rad/s, torques N m,
times s; ``*_deg`` helpers at the edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from emsmpc.models.muscle import DeviceProfile

COST_TERM_NAMES = ("tracking_q", "tracking_qd", "effort", "smoothness", "terminal")


@dataclass(frozen=True)
class Solution:
    """Trajectories and diagnostics of one solve.

    Attributes:
        problem: problem name ("K1", "L5").
        joint_names: (nq,) free joints; group_names: (nu,) stimulated groups.
        t: (N+1,) s, node times.
        x: (N+1, nx) states; u: (N, nu) intensities (u[k] held on [t_k, t_{k+1})).
        q, qd: (N+1, nq) rad, rad/s; a: (N+1, nu) activations; fit: (N+1, nu) or None.
        q_ref, qd_ref: (N+1, nq) the reference on the grid.
        tau_muscle, tau_passive, tau_seat: (N+1, nq) N m at the nodes (u[N-1] at t_N).
        tau_gravity: (N+1, nq) N m, gravity's torque -g(q) at the nodes (empty if unknown).
        q_min, q_max: (nq,) rad, the bounds used.
        cost_terms: name -> value, see :data:`COST_TERM_NAMES`; objective: their sum.
        solver, transcription: names; status: the solver's text; success: bool.
        iterations: solver iterations; build_time_s, solve_time_s: s.
        device: the stimulator profile that maps u to mA and us (None if unknown).
        w, lam_g, lam_w: the raw primal and dual vectors (for warm starts).
    """

    problem: str
    joint_names: tuple[str, ...]
    group_names: tuple[str, ...]
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    a: np.ndarray
    fit: np.ndarray | None
    q_ref: np.ndarray
    qd_ref: np.ndarray
    tau_muscle: np.ndarray
    tau_passive: np.ndarray
    tau_seat: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    cost_terms: dict[str, float]
    objective: float
    solver: str
    transcription: str
    status: str
    success: bool
    iterations: int
    build_time_s: float
    solve_time_s: float
    tau_gravity: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    device: DeviceProfile | None = None
    w: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    lam_g: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    lam_w: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    @property
    def N(self) -> int:
        return int(self.u.shape[0])

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else float("nan")

    def rmse_deg(self) -> dict[str, float]:
        """deg, root-mean-square tracking error per joint over the nodes."""
        err = np.sqrt(np.mean((self.q - self.q_ref) ** 2, axis=0))
        return {j: math.degrees(float(e)) for j, e in zip(self.joint_names, err, strict=True)}

    def peak_error_deg(self) -> dict[str, float]:
        """deg, largest |q - q_ref| per joint."""
        err = np.abs(self.q - self.q_ref).max(axis=0)
        return {j: math.degrees(float(e)) for j, e in zip(self.joint_names, err, strict=True)}

    def total_stimulation(self) -> float:
        """s, the integral of sum_k u_k over time (u held per interval)."""
        return float(np.sum(self.u) * self.dt)

    def rom_violation_deg(self) -> float:
        """deg, the largest excursion of q beyond [q_min, q_max] (0 if inside)."""
        over = np.maximum(self.q - self.q_max, 0.0).max(initial=0.0)
        under = np.maximum(self.q_min - self.q, 0.0).max(initial=0.0)
        return math.degrees(float(max(over, under)))

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary with units in the key names."""
        return {
            "problem": self.problem,
            "solver": self.solver,
            "transcription": self.transcription,
            "status": self.status,
            "success": self.success,
            "iterations": self.iterations,
            "N": self.N,
            "dt_s": self.dt,
            "duration_s": float(self.t[-1] - self.t[0]),
            "objective": self.objective,
            "cost_terms": dict(self.cost_terms),
            "rmse_deg": self.rmse_deg(),
            "peak_error_deg": self.peak_error_deg(),
            "total_stimulation_s": self.total_stimulation(),
            "max_u": {g: float(v) for g, v in zip(self.group_names, self.u.max(axis=0),
                                                  strict=True)},
            "rom_violation_deg": self.rom_violation_deg(),
            "build_time_s": self.build_time_s,
            "solve_time_s": self.solve_time_s,
        }

    def text(self) -> str:
        """A few lines for the terminal."""
        rmse = ", ".join(f"{j} {v:.2f}" for j, v in self.rmse_deg().items())
        return "\n".join([
            f"{self.problem} {self.transcription} / {self.solver}: {self.status} "
            f"({'success' if self.success else 'FAILED'}), {self.iterations} iterations",
            f"  tracking RMSE (deg): {rmse}",
            f"  objective {self.objective:.6g}; total stimulation "
            f"{self.total_stimulation():.3f} s; max u {self.u.max():.3f}; "
            f"RoM violation {self.rom_violation_deg():.3g} deg",
            f"  build {self.build_time_s:.2f} s, solve {self.solve_time_s:.2f} s",
        ])
