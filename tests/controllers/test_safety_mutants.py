"""Two limiter mutants that survived every fast test of controllers/safety.py
(benchmarks/safety_mutants.py, S10 and S13): a NaN joint rate must reject the
measurement, and a ceiling can only lower the output, never lift it above u_cap."""

from __future__ import annotations

import math

import numpy as np

from emsmpc.controllers.base import FallbackReason, Measurement
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits


def test_a_nan_rate_with_a_finite_angle_is_an_invalid_measurement(k1):
    layer = SafetyLayer.for_problem(k1)
    q = k1.x0[:1].copy()
    for qd in ([math.nan], [math.inf], [-math.inf]):
        meas = Measurement(0.0, q, np.array(qd))
        assert layer.check_measurement(meas, 0.0) is FallbackReason.INVALID_MEASUREMENT
    assert layer.check_measurement(Measurement(0.0, q, np.zeros(1)), 0.0) is None


def test_a_ceiling_above_u_cap_leaves_u_cap(k1):
    layer = SafetyLayer.for_problem(k1, SafetyLimits(u_max=0.4))
    cap = layer.u_cap.copy()
    assert np.all(cap <= 0.4 + 1e-12)
    layer.set_ceiling(1.0)
    np.testing.assert_array_equal(layer.ceiling, cap)
    u, limited = layer.limit(np.ones(layer.nu), np.full(layer.nu, 0.39))
    assert np.all(u <= cap + 1e-12) and np.all(limited)
    layer.set_ceiling(0.1)  # lowering does lower
    np.testing.assert_array_equal(layer.ceiling, np.minimum(cap, 0.1))
