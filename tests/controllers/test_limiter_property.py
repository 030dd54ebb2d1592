"""Property test (hypothesis): whatever floats reach the limiter, the output is bounded."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from emsmpc.controllers.safety import SafetyLayer, SafetyLimits, device_units
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES, DeviceProfile
from emsmpc.models.subject import JOINT_NAMES

U_MAX = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)
LIMITS = SafetyLimits(u_max=U_MAX, du_max=0.2, max_current_ma=100.0, max_charge_uc=25.0)
ELECTRODES = ("hip_flexors", "knee_extensors", "knee_flexors", "ankle_dorsiflexors")
LAYER = SafetyLayer(LIMITS, MUSCLE_GROUP_NAMES, DeviceProfile(), [-1.0] * 5, [1.0] * 5,
                    JOINT_NAMES, electrodes=ELECTRODES)
HAS = np.array([g in ELECTRODES for g in MUSCLE_GROUP_NAMES])
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
VECTOR = st.lists(ANY_FLOAT, min_size=10, max_size=10)


def _check_bounded(request: list[float], previous: list[float]) -> None:
    u, limited = LAYER.limit(np.array(request), np.array(previous))
    prev = np.array(previous)
    prev_read = np.where(np.isfinite(prev), np.clip(prev, 0.0, None), 0.0)
    assert u.shape == (10,) and np.all(np.isfinite(u))
    assert np.all(u >= 0.0) and np.all(u <= np.array(U_MAX))
    assert np.all(u - prev_read <= LIMITS.du_max + 1e-12)
    assert np.all(u[~HAS] == 0.0)
    current, width, charge = device_units(u, LAYER.device)
    assert np.all(current <= 100.0) and np.all(charge <= 25.0 + 1e-9)
    assert np.all(width <= LAYER.device.max_pulse_width_us)
    np.testing.assert_array_equal(limited, ~(u == np.array(request)))


@settings(max_examples=200, deadline=None)
@given(request=VECTOR, previous=VECTOR)
def test_limiter_output_is_inside_every_bound_for_any_floats(request, previous):
    _check_bounded(request, previous)


@pytest.mark.slow
@settings(max_examples=5000, deadline=None)
@given(request=VECTOR, previous=VECTOR)
def test_limiter_output_is_inside_every_bound_for_many_more_floats(request, previous):
    _check_bounded(request, previous)
