"""Stimulation a person can bear: no twitching on and off at the recruitment threshold,
no antagonists fighting each other.

Threshold hold (:class:`ThresholdHold`)
    Below its recruitment threshold u_thr a channel recruits nothing; each crossing of
    the threshold from 0 is a felt twitch. An optimiser that corrects small errors
    sends small requests, and small requests leave and re-enter recruitment every few
    samples (measured: 3 to 22 switches per second per channel on K1 and L5). The hold
    keeps a channel that was in use *at* its threshold instead of dropping it to 0:
    recruitment there is still zero (the calibrated piecewise curve, r(u_thr) = 0), so
    the muscle does exactly what the plan asked for, but the current does not jump. A
    channel turns ON when a request recruits at least ``onset`` of its range and OFF
    only after no such request has come for ``hold_s``; so it switches at most
    2 / hold_s times per second when it is used at all. While ON every request passes
    (never below u_thr); while OFF, requests recruiting less than ``onset`` are not
    sent (with onset = 0 the motion is exactly the plan's). The price is charge: a held
    channel delivers the threshold charge every pulse (in the closed-loop summary).

    The hold is exact only when the controller's output map and estimator use the
    piecewise curve (``recruitment="piecewise"``): with the smooth curve u_thr already
    recruits a few per cent, and holding there would be a torque the model does not
    expect. The controllers refuse that combination.

Reciprocal inhibition (:func:`reciprocal_bounds`, RTI only)
    The spinal cord inhibits a muscle's antagonist while it contracts; an optimiser does
    not, and co-activates pairs whenever that buys a little tracking (e.g. braking with
    the antagonist while the agonist's activation decays). With ``reciprocal=True`` the
    RTI controller bounds, stage by stage, one group of every antagonist pair to zero:
    the one the previous plan (shifted by a sample, the linearisation point) used less.
    The QP stays convex (only bounds change, no rebuild); a side the previous plan did
    not use at a stage (both zero) is free again, so the plan can reverse in one sample.

Co-activation cost (:func:`coactivation_gradient`, RTI only)
    Most co-contraction left after the hold and the bounds is in the activations, not in
    the commands: an agonist's activation decays for a few hundred ms after its last
    pulse, and the antagonist starts while it does (at every reversal, and whenever
    sensor noise makes the plan reverse for a sample or two). With ``coactivation = c``
    the RTI QP adds c sum_k a_i(k) a_j(k) over the horizon's nodes for every pair
    (i, j), an activation-product cost in the same units as the stage cost (summed per
    node, as the stage cost is). The product is not convex, so the QP takes its exact
    gradient at the linearisation point (c a_j on a_i, c a_i on a_j) and leaves its
    indefinite Hessian out: the QP stays convex, its matrices are untouched, and the
    gradient moves with the plan from sample to sample (as RTI's own linearisation
    does). It acts ahead along the horizon: the plan ends the outgoing agonist earlier
    and starts the incoming one once the other has decayed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emsmpc.checks import non_negative
from emsmpc.errors import ConfigError
from emsmpc.models.leg import RECRUITMENT_ZERO

#: Recruitment below which a stage's use of a group counts as none (reciprocal bounds):
#: the output map's own zero (:data:`~emsmpc.models.leg.RECRUITMENT_ZERO`).
RECIPROCAL_TOLERANCE = RECRUITMENT_ZERO


@dataclass(frozen=True)
class ComfortSettings:
    """How the controller keeps the stimulation bearable.

    Attributes:
        hold_s: s, >= 0, how long a channel stays at its threshold after its last
            recruiting request (0: no hold, the request passes through).
        onset: recruitment in [0, 1): the least a request must recruit to switch an
            unused channel on or to restart its hold; smaller requests to a channel that
            is off are not sent (0: any recruiting request). The default 0.05 keeps
            channels the plan barely uses off (measured on L5: charge 195 -> 147
            mC/min at 0.47 -> 0.51 deg worst-joint RMSE).
        reciprocal: bound one group of each antagonist pair to zero per stage
            (RTI controllers only).
        coactivation: >= 0, the weight c of the co-activation cost c sum_k a_i a_j of
            every antagonist pair over the horizon (RTI controllers only; 0: none).
            Measured (nominal noise, plant 20 % weaker, with ``reciprocal``): c = 300
            cut the co-contraction index of K1 from 0.070 to 0.012 (0.49 -> 0.54 deg)
            and the mean over L5's pairs from 0.26 to 0.070 (0.51 -> 0.65 deg); c =
            1000: K1 0.007 (0.65 deg), L5 0.036 (0.80 deg).
    """

    hold_s: float = 2.0
    onset: float = 0.05
    reciprocal: bool = False
    coactivation: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "hold_s", non_negative(self.hold_s, "hold_s", "s"))
        object.__setattr__(self, "coactivation",
                           non_negative(self.coactivation, "coactivation"))
        if not (isinstance(self.onset, int | float) and 0.0 <= self.onset < 1.0):
            raise ConfigError(f"onset must be a recruitment in [0, 1), got {self.onset!r}")
        if not isinstance(self.reciprocal, bool):
            raise TypeError(f"reciprocal must be True or False, got {self.reciprocal!r}")


class ThresholdHold:
    """Per-channel hold at the recruitment threshold (module docstring).

    Args:
        thresholds: (nu,) u_thr per channel, intensities in [0, 1].
        dt: s, sample time (one :meth:`apply` per sample).
        hold_s: s, how long an unused channel stays at its threshold.
        onset_levels: (nu,) the intensity a request must exceed to switch a channel on
            or restart its hold (default the thresholds: any recruiting request).
    """

    def __init__(self, thresholds: np.ndarray, dt: float, hold_s: float,
                 onset_levels: np.ndarray | None = None) -> None:
        self.thr = np.asarray(thresholds, dtype=float).reshape(-1)
        self.onset = self.thr if onset_levels is None else np.maximum(
            np.asarray(onset_levels, dtype=float).reshape(-1), self.thr)
        self.dt = float(dt)
        self.hold_s = float(hold_s)
        self.reset()

    def reset(self) -> None:
        self.on = np.zeros(self.thr.size, dtype=bool)
        self._idle = np.zeros(self.thr.size)  # s since the last recruiting request

    def apply(self, u: np.ndarray) -> np.ndarray:
        """The output (nu,) for the requests u (nu,) of this sample (advances by dt):
        the request where it recruits, u_thr on a held channel, 0 on one that is off."""
        u = np.asarray(u, dtype=float).reshape(-1)
        strong = u > self.onset
        self._idle = np.where(strong, 0.0, self._idle + self.dt)
        # The idle time counts this sample: a hold of k samples keeps k - 1 more.
        self.on = strong | (self.on & (self._idle < self.hold_s - 1e-9))
        return np.where(self.on, np.maximum(u, self.thr), 0.0)


def reciprocal_bounds(U: np.ndarray, pairs: list[tuple[str, int, int]],
                      tolerance: float = RECIPROCAL_TOLERANCE) -> np.ndarray:
    """Which stage controls to bound to zero so that no antagonist pair is co-recruited.

    Args:
        U: (nu, N) the recruitment the previous plan gives each group at each stage.
        pairs: (joint, i, j) antagonist pairs, indices into the groups
            (:func:`~emsmpc.models.muscle.antagonist_pairs`).
        tolerance: recruitment difference below which neither side leads (both free).

    Returns:
        (nu, N) bool, True where the control must be 0.
    """
    U = np.asarray(U, dtype=float)
    off = np.zeros(U.shape, dtype=bool)
    for _, i, j in pairs:
        off[j] |= U[i] > U[j] + tolerance
        off[i] |= U[j] > U[i] + tolerance
    return off


def coactivation_gradient(A: np.ndarray, pairs: list[tuple[str, int, int]],
                          weight: float) -> np.ndarray:
    """The gradient of the co-activation cost weight * sum_k A[i, k] A[j, k] over the
    antagonist pairs (i, j), at the activations A.

    Args:
        A: (n_a, K) activations of the stimulated groups at K nodes (dimensionless).
        pairs: (joint, i, j) antagonist pairs, indices into A's rows.
        weight: >= 0, the cost weight c.

    Returns:
        (n_a, K): c A[j] in row i and c A[i] in row j for every pair (summed when a group
        is in several pairs); zeros for groups in no pair.
    """
    A = np.asarray(A, dtype=float)
    G = np.zeros_like(A)
    if pairs:
        i = np.array([p[1] for p in pairs])
        j = np.array([p[2] for p in pairs])
        np.add.at(G, i, weight * A[j])
        np.add.at(G, j, weight * A[i])
    return G


__all__ = [
    "RECIPROCAL_TOLERANCE",
    "ComfortSettings",
    "ThresholdHold",
    "coactivation_gradient",
    "reciprocal_bounds",
]
