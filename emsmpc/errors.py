"""The one exception family of emsmpc.

Every error raised for bad input names the field, the value received and
what is allowed, e.g. ``SubjectError("body_mass_kg must be > 0, got -75.0
(subject file s01.toml)")``. Each class also subclasses the matching builtin
so callers that catch ``ValueError`` or ``KeyError`` keep working.
"""

from __future__ import annotations

from enum import Enum
from typing import TypeVar

E = TypeVar("E", bound=Enum)


class EmsmpcError(Exception):
    """Base class of every error emsmpc raises on purpose."""


class ConfigError(EmsmpcError, ValueError):
    """A parameter, option or setting is outside what is allowed."""


class SubjectError(ConfigError):
    """A subject description (or subject file) is invalid."""


class ModelError(ConfigError):
    """A model description (kinematic chain, posture, frame name) is invalid."""


class PlantError(EmsmpcError, ValueError):
    """A simulated plant was misused (intensity outside [0, 1], NaN) or failed to integrate."""


def describe_source(source: str | None) -> str:
    """Suffix naming where a bad value came from, e.g. ' (subject file s01.toml)'."""
    return f" ({source})" if source else ""


def parse_choice(
    enum: type[E], value: object, field: str, error: type[ConfigError] = ConfigError
) -> E:
    """``enum(value)``, or ``error`` naming ``field``, the value and the allowed values."""
    try:
        return enum(value)
    except ValueError:
        allowed = [m.value for m in enum]
        raise error(f"{field} must be one of {allowed}, got {value!r}") from None
