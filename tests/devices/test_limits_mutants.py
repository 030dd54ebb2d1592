"""A device-check mutant that survived every fast device test (benchmarks/
safety_mutants.py, L2): device units in a Command below zero are refused, not sent."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.controllers.base import Command
from emsmpc.devices.base import DeviceError
from emsmpc.devices.limits import check_command
from emsmpc.models.muscle import DeviceProfile


@pytest.mark.parametrize("field", ["current_ma", "pulse_width_us", "charge_uc"])
def test_negative_device_units_are_refused(field):
    cmd = Command(u=np.zeros(2), **{field: np.array([-1.0, 0.0])})
    with pytest.raises(DeviceError, match=rf"{field}=-1.0 .* is outside \[0, "):
        check_command(cmd, DeviceProfile(), 2)
    current, _, charge = check_command(Command(u=np.zeros(2)), DeviceProfile(), 2)
    assert np.all(current == 0.0) and np.all(charge == 0.0)
