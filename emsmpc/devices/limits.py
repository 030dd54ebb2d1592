"""The last check before a frame leaves for the stimulator, and the channel map.

:func:`check_command` re-checks one :class:`~emsmpc.controllers.base.Command` against the
device profile, whatever the controller and the safety layer did, and returns what may be
sent in device units. It refuses (raises :class:`~emsmpc.devices.base.DeviceError`, naming
the channel, the value and the limit) when:

- ``u`` is not a float vector of shape (nu,), or an entry is NaN/inf or outside [0, 1];
- the Command's own device units (``current_ma``, ``pulse_width_us``, ``charge_uc``, when
  given with shape (nu,)) are not finite or exceed the limits;
- the device units of u, mapped exactly as the safety layer maps them
  (:func:`emsmpc.controllers.safety.device_units`, the numpy twin of
  :func:`emsmpc.models.muscle.stimulus` and ``charge_per_phase_uC``), exceed the limits.

The limits are :meth:`emsmpc.controllers.safety.SafetyLimits.device_limits` of the
profile: the device maxima (current, pulse width, charge per phase = max current x max
pulse width), or stricter ones when a :class:`SafetyLimits` is given. The values sent are
always those computed from u, so what reaches the device is what u says.

:func:`config_from_subject` builds the :class:`~emsmpc.devices.base.StimulatorConfig`
from a subject's ``[electrodes]`` groups, the controller's groups and a channel map, and
:func:`validate_config` checks one against a profile; both raise
:class:`DeviceConfigError` (a DeviceError and a ConfigError).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from emsmpc.controllers.base import Command
from emsmpc.controllers.safety import SafetyLimits, device_units
from emsmpc.devices.base import DeviceConfigError, DeviceError, StimulatorConfig
from emsmpc.models.muscle import DeviceProfile
from emsmpc.models.subject import Subject

__all__ = ["DEFAULT_MAX_CHANNELS", "check_command", "config_from_subject", "validate_config"]

#: Channels of a RehaStim2 (ScienceMode2): 1..8.
DEFAULT_MAX_CHANNELS = 8


def _label(i: int, config: StimulatorConfig | None) -> str:
    if config is None:
        return f"entry {i}"
    return f"channel {config.channels[i]} ({config.groups[i]})"


def check_command(
    command: Command,
    profile: DeviceProfile,
    nu: int,
    config: StimulatorConfig | None = None,
    limits: SafetyLimits | None = None,
    device: str = "stimulator",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(current mA, pulse width us, charge uC), each (nu,), that ``command`` may send.

    Args:
        command: the Command to send (its ``u``, and its device units if given).
        profile: the stimulator's DeviceProfile (mapping and maxima).
        nu: the number of configured channels.
        config: names the channels in error messages (channel number and group).
        limits: stricter device-unit limits; None: the profile's maxima.
        device: the device's name, for messages.

    Raises:
        DeviceError: naming the device, the channel, the value and the limit.
    """
    lim = limits if limits is not None else SafetyLimits()
    max_i, max_w, max_q = lim.device_limits(profile)
    try:
        u = np.array(command.u, dtype=float)
    except (TypeError, ValueError, AttributeError):
        raise DeviceError(
            f"{device}: refused: u must be {nu} intensities in [0, 1], got "
            f"{getattr(command, 'u', command)!r}"
        ) from None
    if u.shape != (nu,):
        raise DeviceError(
            f"{device}: refused: u must have shape ({nu},) (one per configured channel), "
            f"got shape {u.shape}"
        )
    for i, v in enumerate(u):
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise DeviceError(
                f"{device}: refused: {_label(i, config)} u={float(v)!r} is outside [0, 1]"
            )
    checks = (
        ("current_ma", "mA", max_i),
        ("pulse_width_us", "us", max_w),
        ("charge_uc", "uC", max_q),
    )
    given = [getattr(command, name, None) for name, _, _ in checks]
    for (name, unit, top), values in zip(checks, given, strict=True):
        arr = np.asarray(values if values is not None else [], dtype=float)
        if arr.size == 0:
            continue
        if arr.shape != (nu,):
            raise DeviceError(
                f"{device}: refused: {name} must have shape ({nu},), got shape {arr.shape}"
            )
        _within(arr, name, unit, top, config, device)
    current, width, charge = device_units(u, profile)
    for arr, (name, unit, top) in zip((current, width, charge), checks, strict=True):
        _within(arr, f"{name} of u", unit, top, config, device)
    return current, width, charge


def _within(
    arr: np.ndarray,
    name: str,
    unit: str,
    top: float,
    config: StimulatorConfig | None,
    device: str,
) -> None:
    for i, v in enumerate(arr):
        if not (math.isfinite(v) and 0.0 <= v <= top):
            raise DeviceError(
                f"{device}: refused: {_label(i, config)} {name}={float(v)!r} {unit} is outside "
                f"[0, {top!r}] {unit}"
            )


def validate_config(
    config: StimulatorConfig,
    profile: DeviceProfile,
    max_channels: int = DEFAULT_MAX_CHANNELS,
    device: str = "stimulator",
) -> None:
    """Raise DeviceConfigError unless ``config`` fits ``profile`` and the device.

    Checks: one channel per group, groups and channels without repeats, channels integers
    in [1, max_channels], frequency_hz in (0, profile.max_frequency_hz], mode equal to
    the profile's mode.
    """
    if not isinstance(config, StimulatorConfig):
        raise DeviceConfigError(
            f"{device}: config must be a StimulatorConfig, got {type(config).__name__}"
        )
    groups, channels = tuple(config.groups), tuple(config.channels)
    if not groups:
        raise DeviceConfigError(f"{device}: config.groups must name at least one group")
    if len(groups) != len(channels):
        raise DeviceConfigError(
            f"{device}: config has {len(groups)} groups {list(groups)} but {len(channels)} "
            f"channels {list(channels)}; one channel per group is required"
        )
    if len(set(groups)) != len(groups):
        raise DeviceConfigError(f"{device}: config.groups has repeats: {list(groups)}")
    for g, c in zip(groups, channels, strict=True):
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or not (
            1 <= c <= max_channels
        ):
            raise DeviceConfigError(
                f"{device}: channel of {g!r} must be an integer in [1, {max_channels}], "
                f"got {c!r}"
            )
    if len(set(channels)) != len(channels):
        raise DeviceConfigError(
            f"{device}: config.channels has repeats: {dict(zip(groups, channels, strict=True))}"
        )
    f = config.frequency_hz
    if not (isinstance(f, (int, float)) and math.isfinite(f) and 0 < f <= profile.max_frequency_hz):
        raise DeviceConfigError(
            f"{device}: frequency_hz must be in (0, {profile.max_frequency_hz!r}] Hz "
            f"(device {profile.name!r}), got {f!r}"
        )
    if config.mode != profile.mode:
        raise DeviceConfigError(
            f"{device}: config.mode {config.mode!r} must equal the device profile's mode "
            f"{profile.mode!r}"
        )


def config_from_subject(
    subject: Subject,
    groups: Sequence[str],
    channels: Mapping[str, int] | Sequence[int] | None = None,
    profile: DeviceProfile | None = None,
    frequency_hz: float | None = None,
    max_channels: int = DEFAULT_MAX_CHANNELS,
) -> StimulatorConfig:
    """The StimulatorConfig for a subject's electrodes and a controller's groups.

    Args:
        subject: its ``electrodes`` (the ``[electrodes]`` groups) say which groups carry
            electrodes; None (no table) means every group in ``groups`` does.
        groups: (nu,) the controlled groups in the order of ``Command.u``.
        channels: the device channel (1-based) per group: a mapping group -> channel, or
            a sequence in ``groups`` order; None: 1, 2, ... in ``groups`` order.
        profile: the DeviceProfile (default RehaStim2): mode and default frequency.
        frequency_hz: Hz; None: ``profile.frequency_hz``.
        max_channels: the device's number of channels.

    Raises:
        DeviceConfigError: a controlled group without an electrode, an electrode group
            that is not controlled, a channel map that misses or adds groups, a channel
            out of range or used twice.
    """
    profile = profile if profile is not None else DeviceProfile()
    groups = tuple(groups)
    where = f" (subject {subject.name!r}" + (f", {subject.source})" if subject.source else ")")
    electrodes = subject.electrodes
    if electrodes is not None:
        missing = [g for g in groups if g not in electrodes]
        if missing:
            raise DeviceConfigError(
                f"controlled groups {missing} have no electrode: electrodes.groups is "
                f"{list(electrodes)}{where}"
            )
        extra = [g for g in electrodes if g not in groups]
        if extra:
            raise DeviceConfigError(
                f"electrodes.groups {extra} are not controlled (the controller's groups: "
                f"{list(groups)}){where}"
            )
    chans: tuple[Any, ...]
    if channels is None:
        chans = tuple(range(1, len(groups) + 1))
    elif isinstance(channels, Mapping):
        missing = [g for g in groups if g not in channels]
        extra = [g for g in channels if g not in groups]
        if missing or extra:
            raise DeviceConfigError(
                f"the channel map must name exactly the groups {list(groups)}; missing "
                f"{missing}, not controlled {extra}"
            )
        chans = tuple(channels[g] for g in groups)
    else:
        chans = tuple(channels)
        if len(chans) != len(groups):
            raise DeviceConfigError(
                f"{len(chans)} channels {list(chans)} for {len(groups)} groups {list(groups)}; "
                f"one channel per group is required"
            )
    config = StimulatorConfig(
        groups=groups,
        channels=chans,
        frequency_hz=float(frequency_hz if frequency_hz is not None else profile.frequency_hz),
        mode=profile.mode,
    )
    validate_config(config, profile, max_channels)
    return config
