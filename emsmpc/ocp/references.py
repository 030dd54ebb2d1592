"""Exercise references: minimum-jerk moves between via-poses, with holds, repeated.

A :class:`ViaPoseReference` starts at a pose and visits targets; each move takes
``duration`` seconds along the minimum-jerk profile (Flash & Hogan 1985)

    q(t) = q_a + (q_b - q_a) s(tau),  s = 10 tau^3 - 15 tau^4 + 6 tau^5,  tau = t / T,

which starts and ends at rest with zero acceleration, and is followed by a hold of
``hold`` seconds at the target. A repeated reference must end where it starts; it is
then periodic with the sum of all durations and holds. Angles in rad, times in s.

A :class:`SampledReference` holds samples q(t_k) (e.g. read from a file by
:mod:`emsmpc.io.opensim`) and interpolates them with a C2 cubic spline: clamped
(zero velocity) at both ends, so that it joins the holds outside the samples without
a jump in qd_ref, or periodic when the reference repeats. Read from a file, it carries a
:class:`SampleOrigin` (line, column, value as written of every sample), so that its
range-of-motion check names the file's own offending sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.interpolate import CubicSpline

from emsmpc.checks import time_fault
from emsmpc.errors import ConfigError, describe_source


class Reference(Protocol):
    """What every exercise reference provides (angles rad, times s)."""

    joint_names: tuple[str, ...]

    def __call__(self, t: float | Sequence[float] | np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, qd, qdd) at times t: each (len(t), n), or (n,) for a scalar t."""
        ...

    def check_within(
        self, q_min: Sequence[float], q_max: Sequence[float], resolution: float = 0.01
    ) -> None:
        """Raise ConfigError naming joint, time, angle and the allowed range (q_min,
        q_max (n,) rad) if q_ref leaves it; sampled every ``resolution`` s."""
        ...


def _times(t: float | Sequence[float] | np.ndarray) -> tuple[np.ndarray, bool]:
    """(t as a flat float array, whether t was a scalar); ConfigError if not finite."""
    t_arr = np.asarray(t, dtype=float)
    scalar = t_arr.ndim == 0
    t_arr = np.atleast_1d(t_arr).ravel()
    if not np.all(np.isfinite(t_arr)):
        raise ConfigError("reference time must be finite")
    return t_arr, scalar


def _check_resolution(resolution: float) -> None:
    if not (math.isfinite(resolution) and resolution > 0):
        raise ConfigError(f"resolution must be a finite number > 0 s, got {resolution!r}")


class _Sampled:
    """What every reference derives from its ``__call__``."""

    def sample(self, t0: float, dt: float, count: int) -> tuple[np.ndarray, ...]:
        """(q, qd, qdd) on the grid t0 + k dt, k = 0..count-1; each (count, n)."""
        return self(t0 + dt * np.arange(count))  # type: ignore[operator]


@dataclass(frozen=True)
class Move:
    """One minimum-jerk move to ``target`` (n,) rad over ``duration`` s, then a hold (s)."""

    target: tuple[float, ...]
    duration: float
    hold: float = 0.0


@dataclass(frozen=True)
class ViaPoseReference(_Sampled):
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
        if self.repeat and not np.allclose(moves[-1].target, self.start, rtol=0.0, atol=1e-12):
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
        t_arr, scalar = _times(t)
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

    def check_within(
        self, q_min: Sequence[float], q_max: Sequence[float], resolution: float = 0.01
    ) -> None:
        """ConfigError naming the joint, time and bound if q_ref leaves [q_min, q_max]."""
        _check_resolution(resolution)
        t = np.arange(0.0, self.period + resolution, resolution)
        q, _, _ = self(t)
        _check_samples_within(self.joint_names, t, q, q_min, q_max)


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


#: rad, how far past a bound an angle may be before it counts as outside (round-off).
BOUND_TOLERANCE = 1e-12


def _bounds(
    joint_names: Sequence[str], q_min: Sequence[float], q_max: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """q_min and q_max as (n,) float arrays (rad), or ConfigError if not one per joint."""
    lo, hi = np.asarray(q_min, float).ravel(), np.asarray(q_max, float).ravel()
    n = len(joint_names)
    if lo.shape != (n,) or hi.shape != (n,):
        raise ConfigError(
            f"q_min and q_max must give {n} bounds (rad), one per joint {list(joint_names)}; "
            f"got {lo.size} and {hi.size}"
        )
    return lo, hi


def _first_outside(
    q: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[int, int, str] | None:
    """(row k, joint j, "below" or "above") of the earliest row of q (K, n) rad outside
    [lo, hi] (the first such joint in that row), or None if every row is inside."""
    below = q < lo - BOUND_TOLERANCE
    above = q > hi + BOUND_TOLERANCE
    bad = below | above
    if not np.any(bad):
        return None
    k = int(np.argmax(bad.any(axis=1)))
    j = int(np.argmax(bad[k]))
    return k, j, "below" if below[k, j] else "above"


def _allowed(lo: float, hi: float) -> str:
    """How messages give a joint's range of motion (lo, hi rad): 'allowed A deg to B deg'."""
    return f"allowed {math.degrees(lo):.2f} deg to {math.degrees(hi):.2f} deg"


def _as_written(value: float) -> str:
    """A number read from a file, as the shortest text that reads back to it ('0.05',
    '400', '89.992478'): the file's own value, without trailing zeros."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _check_samples_within(
    joint_names: Sequence[str],
    t: np.ndarray,
    q: np.ndarray,
    q_min: Sequence[float],
    q_max: Sequence[float],
    source: str | None = None,
) -> None:
    """ConfigError naming the joint, the earliest time, the angle and the range where q
    leaves [q_min, q_max].

    t (K,) s, q (K, n) rad, q_min and q_max (n,) rad; ``source`` (e.g. "file knee.csv")
    is added to the message.
    """
    lo, hi = _bounds(joint_names, q_min, q_max)
    found = _first_outside(q, lo, hi)
    if found is None:
        return
    k, j, word = found
    raise ConfigError(
        f"reference for {joint_names[j]}{describe_source(source)} is {word} its range of "
        f"motion at t = {t[k]:.2f} s: {math.degrees(q[k, j]):.2f} deg, {_allowed(lo[j], hi[j])}"
    )


#: Units a :class:`SampleOrigin` column may be written in.
ORIGIN_UNITS: tuple[str, ...] = ("deg", "rad")


@dataclass(frozen=True, eq=False)
class SampleOrigin:
    """Where each sample of a :class:`SampledReference` stands in the file it was read
    from; only for messages (the reference's own ``t`` and ``q`` are what it computes
    with).

    Attributes:
        lines: (K,) the file line (1-based) of each sample.
        columns: (n,) the file's column label of each joint.
        written: (K, n) each angle as the file gives it, in its column's unit and the
            file's sign convention.
        units: (n,) the unit of each column as written: "deg" or "rad".
        signs: (n,) +1 or -1: our angle = sign x the written one (after the unit).
    """

    lines: np.ndarray
    columns: tuple[str, ...]
    written: np.ndarray
    units: tuple[str, ...]
    signs: tuple[int, ...]

    def __post_init__(self) -> None:
        lines = np.array(self.lines, dtype=int).ravel()
        written = np.array(self.written, dtype=float)
        if written.ndim == 1:
            written = written[:, None]
        columns, units = tuple(self.columns), tuple(self.units)
        signs = tuple(int(s) for s in self.signs)
        n = len(columns)
        if written.shape != (lines.size, n) or len(units) != n or len(signs) != n:
            raise ConfigError(
                f"a sample origin needs written (K, n) = ({lines.size}, {n}) for {lines.size} "
                f"lines and the columns {list(columns)}, and one unit and sign per column; got "
                f"written {written.shape}, {len(units)} unit(s), {len(signs)} sign(s)"
            )
        bad_units = [u for u in units if u not in ORIGIN_UNITS]
        if bad_units:
            raise ConfigError(
                f"sample origin units must be among {list(ORIGIN_UNITS)}, got {bad_units}"
            )
        if any(s not in (1, -1) for s in signs):
            raise ConfigError(f"sample origin signs must be +1 or -1, got {list(signs)}")
        lines.setflags(write=False)
        written.setflags(write=False)
        object.__setattr__(self, "lines", lines)
        object.__setattr__(self, "columns", columns)
        object.__setattr__(self, "written", written)
        object.__setattr__(self, "units", units)
        object.__setattr__(self, "signs", signs)

    def select(self, cols: Sequence[int]) -> SampleOrigin:
        """The origin of the joints at the indices ``cols``, in that order."""
        return SampleOrigin(
            self.lines, tuple(self.columns[c] for c in cols), self.written[:, list(cols)],
            tuple(self.units[c] for c in cols), tuple(self.signs[c] for c in cols),
        )

    def value_text(self, k: int, j: int) -> str:
        """Sample k of joint j as messages give it: in deg, and as written when the file
        writes it otherwise (in rad, or with the other sign)."""
        written, unit, sign = float(self.written[k, j]), self.units[j], self.signs[j]
        if unit == "deg":
            ours = f"{_as_written(sign * written)} deg"
        else:
            ours = f"{math.degrees(sign * written):.6g} deg"
        if unit == "deg" and sign == 1:
            return ours
        return f"{ours} ({_as_written(written)} {unit} as written)"


#: rad, how far apart the first and last pose of a repeated sampled reference may be.
REPEAT_TOLERANCE = 1e-9
#: s, how far past its last sample a non-repeating reference may be asked to reach.
COVER_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class SampledReference(_Sampled):
    """q_ref(t), qd_ref(t), qdd_ref(t) interpolated from samples (angles rad, times s).

    Interpolation: a cubic spline through every sample (it reproduces them exactly),
    C2 between the first and the last sample; qd_ref and qdd_ref are its first and second
    derivatives. Boundary conditions:

    - ``repeat=False``: *clamped* (qd = 0 at the first and last sample). Outside
      [t[0], t[-1]] the end poses are held with zero velocity and acceleration, so q_ref and
      qd_ref are continuous everywhere (qdd_ref may jump at the two ends). Chosen over
      'not-a-knot' because the reference velocity is tracked by the controller: a
      'not-a-knot' spline ends with the data's last slope and qd_ref would jump to zero
      where the hold starts. The price: a file that does not start and end at rest is
      bent to rest within its first and last few samples (the clamping's effect decays by
      about 0.27 per sample interval).
    - ``repeat=True``: *periodic* (q, qd, qdd continuous across the wrap), period
      t[-1] - t[0]; the first and last pose must agree within :data:`REPEAT_TOLERANCE` rad
      (the last is then set to the first). Times outside one period wrap.

    Attributes:
        joint_names: names of the n joints the reference gives.
        t: (K,) s, sample times, finite and strictly increasing, K >= 2.
        q: (K, n) rad, the samples (a (K,) array is accepted for n = 1).
        repeat: periodic (True) or held at the ends (False).
        source: where the samples come from (e.g. "file knee.csv"), for messages.
        origin: line, column and written value of every sample in that file (a reader
            gives it), for messages; None for samples that come from no file.
    """

    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    repeat: bool = False
    source: str | None = None
    origin: SampleOrigin | None = None
    _spline: CubicSpline = field(init=False, repr=False)

    def __post_init__(self) -> None:
        where = describe_source(self.source)
        names = tuple(self.joint_names)
        if not names or not all(isinstance(j, str) and j for j in names):
            raise ConfigError(f"joint_names must be non-empty names, got {self.joint_names!r}")
        if len(set(names)) != len(names):
            dup = sorted({j for j in names if names.count(j) > 1})
            raise ConfigError(f"joint_names must be distinct, got {dup} twice{where}")
        n = len(names)
        t = np.array(self.t, dtype=float)
        q = np.array(self.q, dtype=float)
        if t.ndim != 1:
            raise ConfigError(f"t must be a 1-D array of times (s), got shape {t.shape}{where}")
        if t.size < 2:
            raise ConfigError(
                f"a sampled reference needs at least 2 samples, got {t.size}{where}"
            )
        if q.ndim == 1 and n == 1:
            q = q[:, None]
        if q.shape != (t.size, n):
            raise ConfigError(
                f"q must have shape (K, n) = ({t.size}, {n}) for {t.size} times and the joints "
                f"{list(names)}, got {q.shape}{where}"
            )
        _check_times(t, where)
        if self.origin is not None:
            if not isinstance(self.origin, SampleOrigin):
                raise ConfigError(
                    f"origin must be a SampleOrigin or None, got {type(self.origin).__name__}"
                )
            if self.origin.written.shape != q.shape:
                raise ConfigError(
                    f"origin must describe the {q.shape[0]} samples of the {n} joints "
                    f"{list(names)}, got written values of shape {self.origin.written.shape}"
                    f"{where}"
                )
        bad = ~np.isfinite(q)
        if np.any(bad):
            k = int(np.argmax(bad.any(axis=1)))
            j = int(np.argmax(bad[k]))
            raise ConfigError(
                f"reference for {names[j]}{where} is {q[k, j]} at t = {t[k]:g} s (sample {k}); "
                "every angle must be finite"
            )
        if self.repeat:
            gap = np.abs(q[-1] - q[0])
            if np.any(gap > REPEAT_TOLERANCE):
                j = int(np.argmax(gap))
                raise ConfigError(
                    f"a repeated reference must end at its start pose: {names[j]}{where} is "
                    f"{math.degrees(q[0, j]):.6g} deg at t = {t[0]:g} s and "
                    f"{math.degrees(q[-1, j]):.6g} deg at t = {t[-1]:g} s (allowed difference "
                    f"{REPEAT_TOLERANCE:g} rad)"
                )
            q[-1] = q[0]
        t.setflags(write=False)
        q.setflags(write=False)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "repeat", bool(self.repeat))
        bc = "periodic" if self.repeat else "clamped"
        object.__setattr__(self, "_spline", CubicSpline(t, q, axis=0, bc_type=bc))

    @property
    def n(self) -> int:
        return len(self.joint_names)

    @property
    def start_time(self) -> float:
        """s, the first sample's time."""
        return float(self.t[0])

    @property
    def end_time(self) -> float:
        """s, the last sample's time."""
        return float(self.t[-1])

    @property
    def period(self) -> float:
        """s, t[-1] - t[0]: the period of a repeated reference, else the sampled span."""
        return float(self.t[-1] - self.t[0])

    def __call__(self, t: float | Sequence[float] | np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, qd, qdd) at times t (s): each (len(t), n) (or (n,) for a scalar t); rad."""
        t_arr, scalar = _times(t)
        t0, t1 = self.start_time, self.end_time
        if self.repeat:
            tt = t0 + np.mod(t_arr - t0, self.period)
        else:
            tt = np.clip(t_arr, t0, t1)
        q = self._spline(tt)
        qd = self._spline(tt, 1)
        qdd = self._spline(tt, 2)
        if not self.repeat:
            held = (t_arr < t0) | (t_arr > t1)
            qd[held] = 0.0
            qdd[held] = 0.0
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd

    def check_within(
        self, q_min: Sequence[float], q_max: Sequence[float], resolution: float = 0.01
    ) -> None:
        """ConfigError naming the joint, time, angle and range if q_ref leaves
        [q_min, q_max] (rad, (n,) each).

        First the samples themselves: the earliest sample outside is named as given
        (its time and angle as the file writes them, its line and column when read from
        a file). Then, all samples inside, the spline every ``resolution`` s between the
        first and the last sample, which may overshoot them: named at the interpolated
        time, with the two samples around it. The holds outside repeat the end poses.
        """
        _check_resolution(resolution)
        lo, hi = _bounds(self.joint_names, q_min, q_max)
        self._check_samples(lo, hi)
        grid = np.arange(self.start_time, self.end_time, resolution)
        q, _, _ = self(grid)
        found = _first_outside(q, lo, hi)
        if found is None:
            return
        k, j, word = found
        after = int(np.searchsorted(self.t, grid[k], side="right"))
        a, b = max(after - 1, 0), min(after, self.t.size - 1)
        raise ConfigError(
            f"reference for {self.joint_names[j]}{describe_source(self.source)} is {word} its "
            f"range of motion at t = {grid[k]:.2f} s, where the spline between the samples at "
            f"{self._sample_place(a)} and {self._sample_place(b)} overshoots them: "
            f"{math.degrees(q[k, j]):.2f} deg, {_allowed(lo[j], hi[j])} (the samples are "
            "inside; sample more densely or smooth the data)"
        )

    def _sample_place(self, k: int) -> str:
        """Sample k as messages name it: 't = 0.05 s (line 3)', or '(sample 1)'."""
        if self.origin is not None:
            return f"t = {_as_written(self.t[k])} s (line {self.origin.lines[k]})"
        return f"t = {self.t[k]:g} s (sample {k})"

    def _check_samples(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """ConfigError naming the earliest sample outside [lo, hi] (rad, (n,) each)."""
        found = _first_outside(self.q, lo, hi)
        if found is None:
            return
        k, j, word = found
        name = self.joint_names[j]
        outside = int(np.sum((self.q[:, j] < lo[j] - BOUND_TOLERANCE)
                             | (self.q[:, j] > hi[j] + BOUND_TOLERANCE)))
        more = f"; first of {outside} samples outside" if outside > 1 else ""
        origin = self.origin
        if origin is not None:
            where = (f"t = {_as_written(self.t[k])} s (line {origin.lines[k]}, column "
                     f"{origin.columns[j]}{more})")
            value = origin.value_text(k, j)
        else:
            where = f"t = {self.t[k]:g} s (sample {k}{more})"
            value = f"{math.degrees(self.q[k, j]):.6g} deg"
        raise ConfigError(
            f"reference for {name}{describe_source(self.source)} is {word} its range of "
            f"motion at {where}: {value}, {_allowed(lo[j], hi[j])}"
        )

    def covers(self, t_end: float) -> bool:
        """True if the reference is defined from its samples up to t_end (s): always when
        it repeats, else when t_end <= t[-1] (within :data:`COVER_TOLERANCE`)."""
        return self.repeat or float(t_end) <= self.end_time + COVER_TOLERANCE

    def check_covers(self, t0: float, t_end: float) -> None:
        """ConfigError if a horizon from t0 to t_end (s; callers pass t0 + N dt) runs past
        the last sample of a non-repeating reference."""
        if not (math.isfinite(t0) and math.isfinite(t_end)) or t_end < t0:
            raise ConfigError(
                f"the horizon must run from t0 to t_end >= t0 (finite, s), got t0 = {t0!r}, "
                f"t_end = {t_end!r}"
            )
        if not self.covers(t_end):
            raise ConfigError(
                f"reference for {', '.join(self.joint_names)}{describe_source(self.source)} "
                f"ends at {self.end_time:g} s, shorter than the horizon needs ({t_end:g} s, "
                f"from t0 = {t0:g} s); give a longer reference or repeat=True"
            )

    def select(self, joint_names: Sequence[str]) -> SampledReference:
        """The reference of a subset of the joints, in the order of ``joint_names``."""
        wanted = tuple(joint_names)
        if not wanted:
            raise ConfigError(f"select needs at least one joint of {list(self.joint_names)}")
        missing = [j for j in wanted if j not in self.joint_names]
        if missing:
            raise ConfigError(
                f"the reference{describe_source(self.source)} has no joint(s) {missing}; it "
                f"has {list(self.joint_names)}"
            )
        cols = [self.joint_names.index(j) for j in wanted]
        origin = self.origin.select(cols) if self.origin is not None else None
        return SampledReference(wanted, self.t, self.q[:, cols], self.repeat, self.source,
                                origin)


def sampled_reference_deg(
    joint_names: Sequence[str],
    t: Sequence[float] | np.ndarray,
    q_deg: Sequence[Sequence[float]] | np.ndarray,
    repeat: bool = False,
    source: str | None = None,
) -> SampledReference:
    """Build a :class:`SampledReference` from degree-valued samples q_deg (K, n), t (K,) s."""
    return SampledReference(
        tuple(joint_names), np.asarray(t, float), np.radians(np.asarray(q_deg, float)),
        repeat=repeat, source=source,
    )


def _check_times(t: np.ndarray, where: str = "") -> None:
    """ConfigError naming the first non-finite or non-increasing sample time (s)."""
    fault = time_fault(t)
    if fault is not None and fault[0] == "not finite":
        k = fault[1]
        raise ConfigError(f"time must be finite, got t[{k}] = {t[k]}{where}")
    if fault is not None:
        k = fault[1]
        raise ConfigError(
            f"time must be strictly increasing: t[{k}] = {t[k]:g} s is not after "
            f"t[{k - 1}] = {t[k - 1]:g} s{where}"
        )


@dataclass(frozen=True)
class RestMove(_Sampled):
    """A move to rest from a moving leg: the quintic from (q0, qd0, qdd = 0) to
    (rest, 0, 0) over ``duration`` s, then the rest pose held (the end of a session).

    With qd0 = 0 it is the minimum-jerk move of :class:`ViaPoseReference`; with a moving
    leg it starts at the leg's speed, so the controller does not brake the leg to a
    standstill before lowering it. Build it with :func:`rest_move`.

    Attributes:
        joint_names: names of the n joints.
        q0, qd0: (n,) rad, rad/s, where the move starts and how fast the leg moves there.
        rest: (n,) rad, the rest pose it ends at.
        duration: s, > 0.
    """

    joint_names: tuple[str, ...]
    q0: tuple[float, ...]
    qd0: tuple[float, ...]
    rest: tuple[float, ...]
    duration: float
    repeat: bool = False

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        for name in ("q0", "qd0", "rest"):
            object.__setattr__(self, name, _pose(getattr(self, name), n, name))
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(f"duration must be a finite number > 0 s, got {self.duration!r}")

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def _coefficients(self) -> np.ndarray:
        """(3, n) c3, c4, c5 of q(tau) = q0 + qd0 T tau + c3 tau^3 + c4 tau^4 + c5 tau^5."""
        T = self.duration
        q0, v0, q1 = (np.asarray(v) for v in (self.q0, self.qd0, self.rest))
        # At tau = 1: position q1, velocity 0, acceleration 0 (rows: c3 + c4 + c5, the
        # first and the second derivative in tau).
        M = np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]])
        rhs = np.vstack([q1 - q0 - v0 * T, -v0 * T, np.zeros_like(q0)])
        return np.linalg.solve(M, rhs)

    def __call__(self, t: float | Sequence[float] | np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, qd, qdd) at times t (s) from the move's start: each (len(t), n) (or (n,)
        for a scalar t); before 0 the start pose, after ``duration`` the rest pose."""
        t_arr, scalar = _times(t)
        T = self.duration
        tau = np.clip(t_arr / T, 0.0, 1.0)[:, None]
        c3, c4, c5 = self._coefficients()
        v0T = np.asarray(self.qd0) * T
        q = np.asarray(self.q0) + v0T * tau + c3 * tau**3 + c4 * tau**4 + c5 * tau**5
        qd = (v0T + 3 * c3 * tau**2 + 4 * c4 * tau**3 + 5 * c5 * tau**4) / T
        qdd = (6 * c3 * tau + 12 * c4 * tau**2 + 20 * c5 * tau**3) / T**2
        moving = ((t_arr >= 0.0) & (t_arr <= T))[:, None]
        qd, qdd = np.where(moving, qd, 0.0), np.where(moving, qdd, 0.0)
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd

    def peak_speed(self, resolution: float = 0.005) -> np.ndarray:
        """(n,) rad/s, the largest |qd| of the move per joint (sampled)."""
        t = np.arange(0.0, self.duration + resolution, resolution)
        return np.max(np.abs(self(t)[1]), axis=0)

    def check_within(
        self, q_min: Sequence[float], q_max: Sequence[float], resolution: float = 0.01
    ) -> None:
        """ConfigError naming the joint, time and bound if the move leaves [q_min, q_max]."""
        _check_resolution(resolution)
        t = np.arange(0.0, self.duration + resolution, resolution)
        _check_samples_within(self.joint_names, t, self(t)[0], q_min, q_max)


def rest_move(
    joint_names: Sequence[str],
    q0: Sequence[float],
    qd0: Sequence[float],
    rest: Sequence[float],
    *,
    peak_speed: float = 0.8,
    min_duration: float = 1.0,
    q_min: Sequence[float] | None = None,
    q_max: Sequence[float] | None = None,
) -> RestMove:
    """The :class:`RestMove` from (q0, qd0) to ``rest`` (all (n,) rad, rad/s).

    Its duration is the shortest (at least ``min_duration`` s) whose peak joint speed is
    at most ``peak_speed`` rad/s (a minimum-jerk move peaks at 1.875 times its mean
    speed); with the range of motion (q_min, q_max (n,) rad) given, the move must also
    stay inside it. The leg's own speed qd0 counts: a longer move carries it further, so
    durations from a quarter to 15 times the speed-based one are tried. If none stays
    inside the range of motion, the move starts at rest (qd0 = 0: a minimum-jerk move
    between two poses inside the range never leaves it) and the controller brakes the
    leg first."""
    if not (math.isfinite(peak_speed) and peak_speed > 0):
        raise ConfigError(f"peak_speed must be a finite number > 0 rad/s, got {peak_speed!r}")
    if not (math.isfinite(min_duration) and min_duration > 0):
        raise ConfigError(f"min_duration must be a finite number > 0 s, got {min_duration!r}")
    names, q0, qd0, rest = tuple(joint_names), tuple(q0), tuple(qd0), tuple(rest)
    dq = np.abs(np.asarray(rest, float) - np.asarray(q0, float))
    T0 = max(min_duration, float(np.max(1.875 * dq / peak_speed, initial=0.0)))
    inside = []
    for k in range(-6, 13):
        T = T0 * 1.25**k
        if T < min_duration - 1e-12:
            continue
        move = RestMove(names, q0, qd0, rest, T)
        if q_min is not None and not _inside(move, q_min, q_max):
            continue
        if move.peak_speed().max() <= peak_speed * (1 + 1e-9):
            return move
        inside.append(move)
    if inside:  # inside the range, but the leg is too fast for the speed bound
        return min(inside, key=lambda m: float(m.peak_speed().max()))
    return RestMove(names, q0, tuple(0.0 for _ in q0), rest, T0)


def _inside(move: RestMove, q_min: Sequence[float], q_max: Sequence[float] | None) -> bool:
    t = np.arange(0.0, move.duration + 0.01, 0.01)
    q = move(t)[0]
    return bool(np.all(q >= np.asarray(q_min) - 1e-9) and np.all(q <= np.asarray(q_max) + 1e-9))
