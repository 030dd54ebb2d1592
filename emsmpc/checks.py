"""The one set of number checks behind every validated setting.

Each returns the checked value (a float, an int or a float array) or raises the given
error class (default :class:`~emsmpc.errors.ConfigError`) with one line naming the
field, the value received and what is allowed, e.g.

    positive(-75.0, "subject.body_mass_kg", "kg", upper=500.0, error=SubjectError,
             source="subject file s01.toml")
    -> SubjectError: subject.body_mass_kg must be a finite number in (0, 500] kg,
       got -75.0 (subject file s01.toml)

A ``bool`` is never a number here (TOML ``true`` where a number belongs is a mistake),
nor is a string; numpy scalars are.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from emsmpc.errors import ConfigError, describe_source


def is_real(value: object) -> bool:
    """Whether ``value`` is a real number (int, float, numpy scalar; not bool)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _with_unit(text: str, unit: str) -> str:
    return f"{text} {unit}" if unit else text


def number(
    value: object,
    field: str,
    unit: str = "",
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = True,
    high_open: bool = False,
    note: str = "",
    error: type[ConfigError] = ConfigError,
    source: str | None = None,
) -> float:
    """``value`` as a float if it is a finite real within the bounds, else ``error``.

    Args:
        value: what was given.
        field: its name as the user wrote it (``"subject.body_mass_kg"``, ``"--duration"``).
        unit: unit for the message ("kg", "s"; "" when dimensionless).
        low, high: bounds (None: unbounded on that side).
        low_open, high_open: whether the bound itself is excluded.
        note: appended to the allowed range, e.g. " (at most the body mass)".
        error: the exception class raised.
        source: where the value came from, appended in parentheses.
    """
    where = describe_source(source)
    if not is_real(value):
        kind = type(value).__name__
        raise error(f"{field} must be a number{_with_unit(' in', unit) if unit else ''}, "
                    f"got {value!r} ({kind}){where}")
    v = float(value)  # type: ignore[arg-type]
    ok = math.isfinite(v)
    if low is not None:
        ok = ok and (v > low if low_open else v >= low)
    if high is not None:
        ok = ok and (v < high if high_open else v <= high)
    if not ok:
        allowed = _allowed(low, high, low_open, high_open, unit)
        raise error(f"{field} must be a finite number{allowed}{note}, got {value!r}{where}")
    return v


def _allowed(
    low: float | None, high: float | None, low_open: bool, high_open: bool, unit: str
) -> str:
    """The allowed range as text, e.g. ' in (0, 500] kg', ' >= 0 s'."""
    if low is None and high is None:
        return f" in {unit}" if unit else ""
    if high is None:
        return " " + _with_unit(f"{'>' if low_open else '>='} {low:g}", unit)
    if low is None:
        return " " + _with_unit(f"{'<' if high_open else '<='} {high:g}", unit)
    left, right = "(" if low_open else "[", ")" if high_open else "]"
    return " in " + _with_unit(f"{left}{low:g}, {high:g}{right}", unit)


def positive(
    value: object,
    field: str,
    unit: str = "",
    *,
    upper: float | None = None,
    note: str = "",
    error: type[ConfigError] = ConfigError,
    source: str | None = None,
) -> float:
    """A finite number > 0 (and <= ``upper`` when given)."""
    return number(value, field, unit, low=0.0, high=upper, note=note, error=error,
                  source=source)


def non_negative(
    value: object,
    field: str,
    unit: str = "",
    *,
    error: type[ConfigError] = ConfigError,
    source: str | None = None,
) -> float:
    """A finite number >= 0."""
    return number(value, field, unit, low=0.0, low_open=False, error=error, source=source)


def integer(
    value: object,
    field: str,
    *,
    low: int | None = None,
    high: int | None = None,
    error: type[ConfigError] = ConfigError,
) -> int:
    """An int (not a bool, not a float) in [low, high]."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if ok:
        ok = (low is None or value >= low) and (high is None or value <= high)
    if not ok:
        if low is not None and high is not None:
            allowed = f"an integer in [{low}, {high}]"
        elif low is not None:
            allowed = f"an integer >= {low}"
        elif high is not None:
            allowed = f"an integer <= {high}"
        else:
            allowed = "an integer"
        raise error(f"{field} must be {allowed}, got {value!r}")
    return int(value)  # type: ignore[arg-type]


def vector(
    value: object,
    field: str,
    n: int,
    unit: str = "",
    *,
    allow_zero: bool = False,
    error: type[ConfigError] = ConfigError,
) -> np.ndarray:
    """(n,) floats > 0 (>= 0 with ``allow_zero``), from one number or n of them."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.full(0, np.nan)
    arr = np.full(n, float(arr)) if arr.ndim == 0 else arr.ravel()
    low_ok = bool(np.all(arr >= 0) if allow_zero else np.all(arr > 0))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or not low_ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise error(f"{field} must be {n} finite numbers {_with_unit(bound, unit)} (or one), "
                    f"got {value!r}")
    return arr


__all__ = ["integer", "is_real", "non_negative", "number", "positive", "vector"]


def time_fault(t: np.ndarray) -> tuple[str, int] | None:
    """The first sample that breaks a time axis: ("not finite", k) for a NaN or inf at
    k, ("not increasing", k) for t[k] <= t[k - 1], or None when t (K,) s is finite and
    strictly increasing. Each caller words its own message (a file names its line)."""
    bad = ~np.isfinite(t)
    if np.any(bad):
        return "not finite", int(np.argmax(bad))
    step = np.diff(t)
    if np.any(step <= 0):
        return "not increasing", int(np.argmax(step <= 0)) + 1
    return None


def first_non_finite(x: np.ndarray) -> tuple[int, int] | None:
    """(row, column) of the first NaN or inf of x (K, m) in row order, or None."""
    bad = ~np.isfinite(x)
    if not np.any(bad):
        return None
    k, c = (int(i) for i in np.argwhere(bad)[0])
    return k, c
