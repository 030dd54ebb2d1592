"""Devices: stimulators that turn a controller's :class:`~emsmpc.controllers.base.Command`
into current in the electrodes (:mod:`emsmpc.devices.base` holds the protocol,
:mod:`emsmpc.devices.backend` the shared base class, :mod:`emsmpc.devices.limits` the
per-send checks and the channel map, :mod:`emsmpc.devices.simulated` a recording
stimulator, :mod:`emsmpc.devices.rehastim2` the RehaStim2 over ScienceMode2, which
needs the optional extra ``device``; :mod:`emsmpc.devices.guardian` the guardian process
that owns a device and stops it when the runner dies, :mod:`emsmpc.devices.guarded` its
client in the runner, :class:`GuardedStimulator`)."""

from emsmpc.devices.backend import DeviceState, StateListener, StimulatorBase, StopRecord
from emsmpc.devices.base import (
    DeviceConfigError,
    DeviceError,
    SendResult,
    Stimulator,
    StimulatorConfig,
)
from emsmpc.devices.guarded import GuardedStimulator
from emsmpc.devices.guardian import GuardedBackend, GuardianSpec
from emsmpc.devices.limits import check_command, config_from_subject, validate_config
from emsmpc.devices.rehastim2 import RehaStim2
from emsmpc.devices.simulated import SendRecord, SimulatedStimulator

__all__ = [
    "DeviceConfigError",
    "DeviceError",
    "DeviceState",
    "GuardedBackend",
    "GuardedStimulator",
    "GuardianSpec",
    "RehaStim2",
    "SendRecord",
    "SendResult",
    "SimulatedStimulator",
    "StateListener",
    "Stimulator",
    "StimulatorBase",
    "StimulatorConfig",
    "StopRecord",
    "check_command",
    "config_from_subject",
    "validate_config",
]
