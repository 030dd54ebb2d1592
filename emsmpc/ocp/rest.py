"""The rest pose of an exercise: where the leg stays without stimulation.

A session's end lowers the leg to a pose where it stays when the stimulation is off;
otherwise switching off at the end sets the leg moving (the seated K1 shank, released at
the exercise's 90 deg start, swings between 70 and 90 deg about its rest near 80 deg,
the passive knee moments against gravity, peak 1.2 rad/s). That pose is the static
equilibrium of the free joints with no activation:

    tau_muscle(a = 0) + tau_passive(q) + tau_seat(q) - g(q) = 0,   qd = 0,

solved from the exercise's start pose within the range of motion (scipy's bounded
least squares on the model's own torques, the ``outputs`` Function).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from emsmpc.ocp.problems import Problem

__all__ = ["RestPose", "rest_pose"]


@dataclass(frozen=True)
class RestPose:
    """A rest pose and how well it rests.

    Attributes:
        q: (nq,) rad, the free joints' rest angles (within the range of motion).
        residual_nm: (nq,) N m, the net torque left there with no stimulation (about 0
            at an equilibrium; a joint held at a range-of-motion bound keeps the bound's
            torque).
        start: (nq,) rad, where the search began (the exercise's start pose).
    """

    q: np.ndarray
    residual_nm: np.ndarray
    start: np.ndarray

    @property
    def is_equilibrium(self) -> bool:
        """Whether every joint's residual torque is below 0.05 N m."""
        return bool(np.all(np.abs(self.residual_nm) < 0.05))


def rest_pose(problem: Problem, start: np.ndarray | None = None) -> RestPose:
    """The static equilibrium without stimulation nearest (in the solver's sense) to
    ``start`` (nq,) rad (default the problem's start pose x0), within [q_min, q_max]."""
    m = problem.model
    nq = m.nq
    q0 = np.asarray(problem.x0[:nq] if start is None else start, dtype=float).copy()
    lo, hi = np.asarray(problem.q_min, float), np.asarray(problem.q_max, float)
    q0 = np.clip(q0, lo, hi)
    p = m.p_nominal
    u = np.zeros(m.nu)

    def torque(q: np.ndarray) -> np.ndarray:
        out = m.outputs(m.state(q=q), u, p)
        return np.asarray(out[4], float).ravel() + np.asarray(out[9], float).ravel()

    res = least_squares(torque, q0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    return RestPose(q=res.x.copy(), residual_nm=torque(res.x), start=q0)
