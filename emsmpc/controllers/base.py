"""The controller protocol and the command every controller returns.

A controller is built once from a problem, then driven by its owner's loop:

    ctrl.reset(x0)
    for k in range(K):
        cmd = ctrl.step(t_k, Measurement(t_meas, q, qd))   # -> Command; never raises
        stimulator.apply(cmd.u)                # cmd.u is already safety-limited

``Command.u`` is always inside the safety limits (see :mod:`emsmpc.controllers.safety`);
``status`` says what happened and ``fallback_reason`` why, when the controller did not
use its fresh solution; ``event`` names a moment worth a line of the session log that is
no fallback (the first valid measurement after a gap).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np

from emsmpc.sensing.measurement import Measurement  # re-exported: the controller's input


class Status(str, Enum):
    """What a step produced."""

    OK = "ok"  # a fresh, valid solution was applied
    FALLBACK_SHIFTED = "fallback_shifted"  # the previous plan, shifted by one sample
    FALLBACK_RAMP = "fallback_ramp"  # stimulation ramping to zero
    STOPPED = "stopped"  # groups pushing a joint beyond its RoM were stopped


class FallbackReason(str, Enum):
    """Why a step did not use a fresh solution (None when it did)."""

    SOLVER_FAILED = "solver_failed"
    DEADLINE_MISSED = "deadline_missed"
    INVALID_MEASUREMENT = "invalid_measurement"
    STALE_MEASUREMENT = "stale_measurement"
    ROM_EXCEEDED = "rom_exceeded"
    #: The linearisation or the QP data was not finite (NaN, inf): the step ramps down
    #: rather than take the shifted plan, which was planned along the same trajectory.
    NOT_FINITE = "not_finite"


class Event(str, Enum):
    """A moment in the loop the session log should show, whatever the status."""

    #: The first valid measurement after one or more rejected (or unusable) samples:
    #: the estimator corrected its prediction, or re-initialised q, qd from the
    #: measurement after a gap in which it held the estimate (the message says which);
    #: after such a gap the controller also drops its plan and its warm start.
    REENTRY = "reentry"


@dataclass(frozen=True)
class Command:
    """One sample's output.

    Attributes:
        u: (nu,) stimulation intensity in [0, 1], already safety-limited.
        status: see :class:`Status`.
        fallback_reason: see :class:`FallbackReason`, or None.
        solve_time_s: s, wall time of the solver in this step (0 if none ran).
        prep_time_s, feedback_time_s: s, RTI's preparation and feedback phases (the
            preparation ran before the measurement when the loop called ``prepare``).
        latency_s: s, wall time from the call of ``step`` (the measurement in hand) to
            this command: what sits between measurement and stimulation.
        iterations: solver iterations in this step.
        message: free text (the solver's status, a measurement problem...).
        event: see :class:`Event`, or None.
        limited: (nu,) bool, which channels the safety layer changed.
        current_ma, pulse_width_us, charge_uc: (nu,) the command in device units.
    """

    u: np.ndarray
    status: Status = Status.OK
    fallback_reason: FallbackReason | None = None
    solve_time_s: float = 0.0
    prep_time_s: float = 0.0
    feedback_time_s: float = 0.0
    latency_s: float = 0.0
    iterations: int = 0
    message: str = ""
    limited: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    current_ma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pulse_width_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    charge_uc: np.ndarray = field(default_factory=lambda: np.zeros(0))
    event: Event | None = None


class Controller(Protocol):
    """What the closed-loop runner and a user's own loop need."""

    def reset(self, x0: np.ndarray) -> None:
        """Start (or restart) from the state estimate x0 (model.nx,)."""
        ...

    def step(self, t: float, measurement: Measurement) -> Command:
        """The command for time t (s) from a measurement of q and qd."""
        ...
