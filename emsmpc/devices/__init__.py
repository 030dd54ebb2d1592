"""Devices: stimulators that turn a controller's :class:`~emsmpc.controllers.base.Command`
into current in the electrodes (:mod:`emsmpc.devices.base` holds the protocol)."""

from emsmpc.devices.base import DeviceError, SendResult, Stimulator, StimulatorConfig

__all__ = ["DeviceError", "SendResult", "Stimulator", "StimulatorConfig"]
