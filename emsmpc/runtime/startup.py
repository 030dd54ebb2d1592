"""The start-up checks that compare what the runner is given before any current flows:
the stimulator's device profile and limits against the safety layer's, and the
session's timing (measurement ages, stimulation frequency against the sample time).

Each check raises :class:`StartupError` naming both values; the runner then sends
nothing (:class:`~emsmpc.runtime.runner.Runner` runs them before it opens the
stimulator).

Which limit governs what (docs/runtime.md, "One timing and limits object"):

- ``SafetyLimits.max_age_s`` (default 0.05 s): a measurement older than this is stale
  for the controller's safety layer, which ramps the output down (a fallback).
- ``RunnerSettings.max_sensor_age_s`` (default 0.1 s): the runner stops the session
  when the newest fresh reading is older than this. It must be >= ``max_age_s``, so
  the layer's fallback acts first and the runner decides the end.
- the stimulation frequency (the safety layer's ``DeviceProfile.frequency_hz``, the
  one the stimulator is configured with): at least ``min_pulses_per_update`` pulses per
  sample of ``dt`` (frequency_hz * dt >= min_pulses_per_update), so an update reaches
  the muscle before the next one replaces it.
"""

from __future__ import annotations

from typing import Any

from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.errors import EmsmpcError

__all__ = ["TEST_DOUBLE_ATTR", "StartupError", "check_device", "check_timing"]

#: A stimulator whose class sets this attribute to True is a test double: it may lack
#: ``profile`` and ``limits``, and the device check is then skipped (and says so).
TEST_DOUBLE_ATTR = "test_double"


class StartupError(EmsmpcError):
    """The start-up check refused the session; no current flowed. The message names
    what did not match or answer."""


def check_device(stimulator: Any, safety: SafetyLayer) -> str:
    """StartupError unless the stimulator converts and checks u exactly as the safety
    layer does; returns what was checked, in words (for the log's header).

    The stimulator's ``profile`` (a DeviceProfile) must equal ``safety.device``, and its
    enforced device limits (``limits``, a SafetyLimits or None, read through
    :meth:`SafetyLimits.device_limits` of its profile: max current mA, max pulse width
    us, max charge per phase uC) must equal the layer's. A stimulator without
    ``profile`` or ``limits`` is refused unless it is marked a test double
    (:data:`TEST_DOUBLE_ATTR`).
    """
    name = getattr(stimulator, "name", type(stimulator).__name__)
    has = hasattr(stimulator, "profile") and hasattr(stimulator, "limits")
    if not has:
        if getattr(stimulator, TEST_DOUBLE_ATTR, False) is True:
            return "skipped: a test double without profile and limits"
        raise StartupError(
            f"the stimulator {name!r} has no device profile and limits (attributes "
            f"'profile' and 'limits'), so what it delivers cannot be checked against the "
            f"safety layer's profile {safety.device!r}; use a StimulatorBase backend (or "
            f"mark a test double with {TEST_DOUBLE_ATTR} = True); nothing sent")
    profile, limits = stimulator.profile, stimulator.limits
    if profile != safety.device:
        raise StartupError(
            f"the stimulator {name!r} profile {profile!r} is not the safety layer's "
            f"device profile {safety.device!r}: the charge the layer limits would not be "
            f"the charge delivered; nothing sent")
    lim = SafetyLimits() if limits is None else limits
    try:
        theirs = tuple(float(v) for v in lim.device_limits(profile))
    except Exception as exc:
        raise StartupError(f"the stimulator {name!r} limits {limits!r} cannot be read: "
                           f"{exc}; nothing sent") from None
    ours = (float(safety.max_current_ma), float(safety.max_pulse_width_us),
            float(safety.max_charge_uc))
    if theirs != ours:
        raise StartupError(
            f"the stimulator {name!r} enforces (max_current_ma, max_pulse_width_us, "
            f"max_charge_uc) = {theirs}, the safety layer {ours}: they must be equal; "
            f"nothing sent")
    return f"profile {profile.name!r} and limits {ours} equal the safety layer's"


def check_timing(safety: SafetyLayer, max_sensor_age_s: float, dt: float,
                 frequency_hz: float, min_pulses_per_update: float) -> None:
    """StartupError unless the session's ages and frequency are consistent (module
    docstring): ``safety.limits.max_age_s <= max_sensor_age_s`` (s) and
    ``frequency_hz * dt >= min_pulses_per_update`` (Hz x s)."""
    max_age = float(safety.limits.max_age_s)
    if not max_age <= max_sensor_age_s:
        raise StartupError(
            f"the safety layer's max_age_s={max_age:g} s exceeds the runner's "
            f"max_sensor_age_s={max_sensor_age_s:g} s: it must be <= it, so a stale "
            f"reading gets the layer's fallback before the runner stops")
    pulses = float(frequency_hz) * float(dt)
    if not pulses >= min_pulses_per_update:
        raise StartupError(
            f"the stimulation frequency_hz={frequency_hz:g} Hz gives {pulses:.3g} pulses "
            f"per sample of dt={dt:g} s (1/dt = {1.0 / dt:g} Hz); at least "
            f"min_pulses_per_update={min_pulses_per_update:g} are needed")
