"""Exercise references: minimum-jerk moves between via-poses, with holds, repeated.

A :class:`ViaPoseReference` starts at a pose and visits targets; each move takes
``duration`` seconds along the minimum-jerk profile (Flash & Hogan 1985)

    q(t) = q_a + (q_b - q_a) s(tau),  s = 10 tau^3 - 15 tau^4 + 6 tau^5,  tau = t / T,

which starts and ends at rest with zero acceleration, and is followed by a hold of
``hold`` seconds at the target. A repeated reference must end where it starts; it is
then periodic with the sum of all durations and holds. Angles in rad, times in s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from emsmpc.errors import ConfigError


class Reference(Protocol):
    """What every exercise reference provides (angles rad, times s)."""

    joint_names: tuple[str, ...]

    def __call__(self, t: float | Sequence[float] | np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, qd, qdd) at times t: each (len(t), n), or (n,) for a scalar t."""
        ...

    def check_within(
        self, q_min: Sequence[float], q_max: Sequence[float], resolution: float = 0.01
    ) -> None:
        """Raise ConfigError naming joint, time and bound if q_ref leaves the range."""
        ...


@dataclass(frozen=True)
class Move:
    """One minimum-jerk move to ``target`` (n,) rad over ``duration`` s, then a hold (s)."""

    target: tuple[float, ...]
    duration: float
    hold: float = 0.0


@dataclass(frozen=True)
class ViaPoseReference:
    """q_ref(t), qd_ref(t), qdd_ref(t) from via-poses (see the module docstring).

    Attributes:
        joint_names: names of the n joints the reference gives.
        start: (n,) rad, the pose at t = 0.
        moves: the moves, in order.
        repeat: if True the sequence repeats (it must then end at ``start``);
            otherwise the last pose is held forever.
    """

    joint_names: tuple[str, ...]
    start: tuple[float, ...]
    moves: tuple[Move, ...]
    repeat: bool = True

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "start", _pose(self.start, n, "start"))
        moves = []
        for i, m in enumerate(self.moves):
            for name in ("duration", "hold"):
                val = getattr(m, name)
                ok = math.isfinite(val) and (val > 0 if name == "duration" else val >= 0)
                if not ok:
                    bound = "> 0" if name == "duration" else ">= 0"
                    raise ConfigError(f"moves[{i}].{name} must be {bound} s, got {val!r}")
            moves.append(Move(_pose(m.target, n, f"moves[{i}].target"), m.duration, m.hold))
        if not moves:
            raise ConfigError("a via-pose reference needs at least one move")
        object.__setattr__(self, "moves", tuple(moves))
        if self.repeat and not np.allclose(moves[-1].target, self.start, atol=1e-12):
            raise ConfigError(
                "a repeated reference must end at its start pose; last target "
                f"{np.degrees(moves[-1].target).round(3).tolist()} deg, start "
                f"{np.degrees(self.start).round(3).tolist()} deg"
            )

    @property
    def n(self) -> int:
        return len(self.joint_names)

    @property
    def period(self) -> float:
        """s, the duration of one pass through all moves and holds."""
        return float(sum(m.duration + m.hold for m in self.moves))

    def __call__(self, t: float | Sequence[float] | np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, qd, qdd) at times t (s): each (len(t), n) (or (n,) for a scalar t)."""
        t_arr = np.asarray(t, dtype=float)
        scalar = t_arr.ndim == 0
        t_arr = np.atleast_1d(t_arr)
        if not np.all(np.isfinite(t_arr)):
            raise ConfigError("reference time must be finite")
        tt = np.mod(t_arr, self.period) if self.repeat else np.maximum(t_arr, 0.0)
        q = np.tile(np.asarray(self.start), (tt.size, 1))
        qd = np.zeros_like(q)
        qdd = np.zeros_like(q)
        t0, pose = 0.0, np.asarray(self.start)
        for m in self.moves:
            target = np.asarray(m.target)
            tau = np.clip((tt - t0) / m.duration, 0.0, 1.0)
            s = tau**3 * (10 - 15 * tau + 6 * tau**2)
            ds = 30 * tau**2 * (1 - tau) ** 2 / m.duration
            dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / m.duration**2
            inside = (tt >= t0)[:, None]
            step = target - pose
            q = np.where(inside, pose + np.outer(s, step), q)
            qd = np.where(inside, np.outer(ds, step), qd)
            qdd = np.where(inside, np.outer(dds, step), qdd)
            t0 += m.duration + m.hold
            pose = target
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd

    def sample(self, t0: float, dt: float, count: int) -> tuple[np.ndarray, ...]:
        """(q, qd, qdd) on the grid t0 + k dt, k = 0..count-1; each (count, n)."""
        return self(t0 + dt * np.arange(count))

    def check_within(
        self, q_min: Sequence[float], q_max: Sequence[float], resolution: float = 0.01
    ) -> None:
        """ConfigError naming the joint, time and bound if q_ref leaves [q_min, q_max]."""
        t = np.arange(0.0, self.period + resolution, resolution)
        q, _, _ = self(t)
        lo, hi = np.asarray(q_min, float), np.asarray(q_max, float)
        for j, name in enumerate(self.joint_names):
            for bad, bound, word in ((q[:, j] < lo[j] - 1e-12, lo[j], "below"),
                                     (q[:, j] > hi[j] + 1e-12, hi[j], "above")):
                if np.any(bad):
                    k = int(np.argmax(bad))
                    raise ConfigError(
                        f"reference for {name} is {word} its range of motion at t = "
                        f"{t[k]:.2f} s: {math.degrees(q[k, j]):.2f} deg against the bound "
                        f"{math.degrees(bound):.2f} deg"
                    )


def via_pose_reference_deg(
    joint_names: Sequence[str],
    start_deg: Sequence[float],
    moves_deg: Sequence[tuple[Sequence[float], float, float]],
    repeat: bool = True,
) -> ViaPoseReference:
    """Build a reference from degree-valued poses: moves_deg = [(target_deg, duration, hold)]."""
    return ViaPoseReference(
        joint_names=tuple(joint_names),
        start=tuple(math.radians(v) for v in start_deg),
        moves=tuple(
            Move(tuple(math.radians(v) for v in target), float(d), float(h))
            for target, d, h in moves_deg
        ),
        repeat=repeat,
    )


def _pose(values: Sequence[float], n: int, name: str) -> tuple[float, ...]:
    arr = np.asarray(values, dtype=float).ravel()
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be {n} finite angles (rad), got {values!r}")
    return tuple(float(v) for v in arr)
