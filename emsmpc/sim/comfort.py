"""How bearable a stimulation is: threshold switching, co-contraction, delivered charge.

    rate = threshold_switches(trace.u, trace.thresholds, dt)        # (nu,) 1/s
    pairs = antagonist_pairs(trace.group_names)                       # [(joint, i, j)]
    cci = co_contraction_index(trace.a[:, i], trace.a[:, j])          # 0..1
    pooled = pooled_co_contraction_index(trace.a, pairs)              # all pairs
    q = charge_per_minute_uc(trace.u_applied, trace.t, trace.device)  # (nu,) uC/min

Pure numpy on arrays of a closed-loop trace (no trace object needed). Definitions:

Threshold switches (1/s, per channel)
    A channel is *on* at a sample when its command u >= u_thr, the intensity below which
    the recruitment curve recruits nothing (``MuscleGroupParameters.u_thr``; the plant's
    piecewise Veltink curve r = clip((u - u_thr)/(u_sat - u_thr), 0, 1) is 0 for
    u <= u_thr). A *switch* is a change of that on/off state between two consecutive
    samples, either way (below -> at-or-above, or back). The rate is the number of
    switches divided by the duration K dt of the K samples. Rationale: each onset of
    recruitment is a felt twitch, and each offset a release; a controller that dithers
    across the threshold every few samples (chattering) is uncomfortable however small
    its tracking error. The state before the first sample is not counted (a run that
    starts on at sample 0 has no switch there).

Co-contraction index (dimensionless, per antagonist pair)
    CCI = 2 sum_i min(a1_i, a2_i) / sum_i (a1_i + a2_i) over the samples of the two
    groups' activations (on a uniform grid the same as the ratio of the time integrals):
    the overlapping area of the two activation curves relative to their mean area, in the
    manner of Falconer & Winter (1985), who quantified antagonist co-activation from the
    common area of the agonist and antagonist EMG. 0: never active together; 1: identical
    activations; 0 when both are zero throughout (no co-contraction). Activations at or
    below 1e-6 (``floor``) count as 0: the plant's integrator leaves unstimulated groups
    at +-1e-28 or so, and the ratio of two such noise floors would be meaningless (it
    can even be negative). Co-contraction stiffens a joint at the cost of charge and
    fatigue for no net torque.

Charge per minute (uC/min, per channel)
    Each pulse delivers Q(u) = I(u) PW(u), the charge of *one phase* of the biphasic
    pulse (:func:`~emsmpc.models.muscle.charge_per_phase_uC`; the same quantity as
    ``Command.charge_uc`` and the safety layer's ``max_charge_uc``), at the device's
    frequency f (Hz). On the plant's output grid t (M,), u_applied[i] is held over
    (t[i-1], t[i]], so the charge is sum_{i >= 1} Q(u_applied[i]) f (t[i] - t[i-1]): the
    pulse rate times the interval, a rate count (not the times of single pulses). u = 0
    delivers no charge. Divided by the duration (t[-1] - t[0]) / 60 min. ``phases=2``
    counts both phases of a symmetric biphasic pulse (twice the value; the net charge of
    a balanced pulse is zero).
"""

from __future__ import annotations

import numpy as np

from emsmpc.models.muscle import DeviceProfile, charge_per_phase_uC
from emsmpc.models.muscle import antagonist_pairs as muscle_antagonist_pairs
from emsmpc.models.subject import JOINT_NAMES


def threshold_switches(u: np.ndarray, thresholds: np.ndarray, dt: float) -> np.ndarray:
    """Switches per second of each channel across its recruitment threshold.

    Args:
        u: (K, nu) commanded intensities in [0, 1], one row per controller sample (held
            for ``dt``).
        thresholds: (nu,) the threshold intensity u_thr of each channel (NaN: unknown,
            that channel's rate is NaN).
        dt: s, > 0, the sample time.

    Returns:
        (nu,) 1/s: the number of changes of the state ``u >= threshold`` between
        consecutive samples, divided by K * dt; zeros for K = 0.
    """
    u = np.atleast_2d(np.asarray(u, dtype=float))
    thr = np.asarray(thresholds, dtype=float).reshape(-1)
    if u.shape[1] != thr.size:
        raise ValueError(f"u has {u.shape[1]} channels, thresholds {thr.size}")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    K = u.shape[0]
    if K == 0:
        return np.zeros(thr.size)
    on = u >= thr[None, :]
    count = np.sum(on[1:] != on[:-1], axis=0).astype(float)
    return np.where(np.isnan(thr), np.nan, count / (K * dt))


def co_contraction_index(a1: np.ndarray, a2: np.ndarray, floor: float = 1e-6) -> float:
    """2 sum(min(a1, a2)) / sum(a1 + a2) of two activations (M,) on one uniform grid.

    Dimensionless in [0, 1]: 0 no overlap, 1 identical; 0 when both are all zero.
    Values <= ``floor`` (dimensionless activation, default 1e-6; also NaN) count as 0.
    """
    a1 = np.asarray(a1, dtype=float).reshape(-1)
    a2 = np.asarray(a2, dtype=float).reshape(-1)
    if a1.shape != a2.shape:
        raise ValueError(f"activations differ in length: {a1.size} and {a2.size}")
    a1 = np.where(a1 > floor, a1, 0.0)
    a2 = np.where(a2 > floor, a2, 0.0)
    total = float(np.sum(a1 + a2))
    if total == 0.0:
        return 0.0
    return float(2.0 * np.sum(np.minimum(a1, a2)) / total)


def pooled_co_contraction_index(a: np.ndarray, pairs: list[tuple[object, int, int]],
                                floor: float = 1e-6) -> float:
    """The co-contraction index of all antagonist pairs taken together.

    2 sum_pairs sum_i min(a_p, a_q) / sum_pairs sum_i (a_p + a_q): the co-contracted share
    of all the activation, in which a pair weighs by how much it is activated (the mean
    of the per-pair indices weighs a pair barely used, where two small activations
    overlap in proportion, as much as the most used one).

    Args:
        a: (M, n) activations of n groups on one uniform grid.
        pairs: (label, i, j) with i, j column indices of a (:func:`antagonist_pairs`).
        floor: as in :func:`co_contraction_index`.

    Returns:
        The index in [0, 1]; 0 for no pairs or no activation.
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    if not pairs:
        return 0.0
    first = np.concatenate([a[:, i] for _, i, _ in pairs])
    second = np.concatenate([a[:, j] for _, _, j in pairs])
    return co_contraction_index(first, second, floor)


def antagonist_pairs(group_names: tuple[str, ...] | list[str]) -> list[tuple[str, int, int]]:
    """:func:`emsmpc.models.muscle.antagonist_pairs` with the joint's name: (joint name,
    index of the group pushing +q, index of the group pushing -q)."""
    return [(JOINT_NAMES[j], a, b) for j, a, b in muscle_antagonist_pairs(group_names)]


def charge_per_minute_uc(
    u_applied: np.ndarray, t: np.ndarray, device: DeviceProfile, phases: int = 1
) -> np.ndarray:
    """uC per minute delivered on each channel.

    Args:
        u_applied: (M, nu) intensities in [0, 1] on the grid ``t``; row i was applied
            over (t[i-1], t[i]] (row 0 only marks the start).
        t: (M,) s, increasing.
        device: the stimulator: u -> (mA, us), and its frequency_hz.
        phases: 1 (default) counts one phase per pulse, the charge per phase I * PW as
            ``Command.charge_uc``; 2 both phases of a symmetric biphasic pulse.

    Returns:
        (nu,) uC/min: sum_i Q(u_applied[i]) * frequency_hz * (t[i] - t[i-1]) * phases over
        i >= 1, divided by (t[-1] - t[0]) / 60; zeros for a grid of under two points.
    """
    u = np.atleast_2d(np.asarray(u_applied, dtype=float))
    t = np.asarray(t, dtype=float).reshape(-1)
    if u.shape[0] != t.size:
        raise ValueError(f"u_applied has {u.shape[0]} rows, t {t.size}")
    if phases not in (1, 2):
        raise ValueError(f"phases must be 1 or 2, got {phases!r}")
    nu = u.shape[1]
    if t.size < 2 or not t[-1] > t[0]:
        return np.zeros(nu)
    held = np.clip(np.nan_to_num(u[1:], nan=0.0), 0.0, 1.0)
    q = np.asarray(charge_per_phase_uC(held.reshape(-1), device), dtype=float).reshape(held.shape)
    q = np.where(held > 0, q, 0.0)  # u = 0 delivers nothing, whatever the mode
    total = phases * device.frequency_hz * np.sum(q * np.diff(t)[:, None], axis=0)
    return total / ((t[-1] - t[0]) / 60.0)


__all__ = [
    "antagonist_pairs",
    "charge_per_minute_uc",
    "co_contraction_index",
    "pooled_co_contraction_index",
    "threshold_switches",
]
