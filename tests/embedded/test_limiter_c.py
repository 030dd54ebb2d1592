"""The generated C limiter equals SafetyLayer.limit, bit for bit, on any floats (NaN and
+-inf included), for per-channel ceilings and device-unit caps; and the RTI step's
``output`` map is built from the same expression."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.embedded.limiter import limiter_function
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES, DeviceProfile
from emsmpc.models.subject import JOINT_NAMES

U_MAX = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)
LAYER = SafetyLayer(SafetyLimits(u_max=U_MAX, du_max=0.15, max_charge_uc=25.0),
                    MUSCLE_GROUP_NAMES, DeviceProfile(), [-1.0] * 5, [1.0] * 5, JOINT_NAMES,
                    electrodes=("hip_flexors", "knee_extensors", "knee_flexors"))
VECTOR = st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64),
                  min_size=10, max_size=10)


@pytest.fixture(scope="module")
def compiled(tmp_path_factory) -> ca.Function:
    """The limiter generated as C, compiled with gcc and loaded back into CasADi."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    d = tmp_path_factory.mktemp("limiter")
    f = limiter_function(LAYER)
    src = f.generate("emsmpc_limiter.c", {"with_header": False})
    shutil.move(src, d / "emsmpc_limiter.c")
    so = d / "emsmpc_limiter.so"
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-std=c99", str(d / "emsmpc_limiter.c"),
                    "-o", str(so)], check=True)
    return ca.external("emsmpc_limiter", str(so))


def _python(request: list[float], previous: list[float]) -> np.ndarray:
    return LAYER.limit(np.array(request), np.array(previous))[0]


@settings(max_examples=400, deadline=None)
@given(request=VECTOR, previous=VECTOR)
def test_the_generated_c_limiter_is_the_safety_layers(compiled, request, previous):
    c = np.asarray(compiled(np.array(request), np.array(previous)), float).ravel()
    np.testing.assert_array_equal(c, _python(request, previous))


def test_the_casadi_limiter_on_edge_values():
    """0 -> 1 asks are rate limited to du_max; NaN/inf requests and previous values read
    as 0; channels without electrodes give 0; a decrease is immediate."""
    f = limiter_function(LAYER)
    req = np.array([1.0, np.nan, 1.0, np.inf, -np.inf, 0.05, 1.0, 0.0, 1.0, 1.0])
    prev = np.array([0.0, 0.5, np.nan, 0.0, 0.3, 0.9, 0.55, 0.2, 0.0, 0.0])
    out = np.asarray(f(req, prev), float).ravel()
    np.testing.assert_array_equal(out, _python(req.tolist(), prev.tolist()))
    assert out[0] == 0.15 and out[1] == 0.0 and out[5] == 0.0  # hip_extensors: no electrode


def test_a_non_finite_previous_output_is_read_as_zero_in_the_rti_output_map(k1):
    """The RTI step's ``output`` map (generated into the C step) reads u_prev = +inf as
    0, as the Python layer does: a full request rises to at most du_max (0.25), not to
    the request itself (the former ``v - v == 0`` guard was folded away by CasADi)."""
    from emsmpc.controllers.rti import RtiController
    from emsmpc.embedded.step_functions import StepFunctions

    ctrl = RtiController(k1, qp="osqp")
    nu = ctrl.safety.nu
    out = np.asarray(StepFunctions(ctrl).output(np.ones(nu), np.full(nu, np.inf),
                                                np.zeros(nu), np.zeros(nu))[0], float).ravel()
    np.testing.assert_array_equal(out, np.full(nu, ctrl.safety.limits.du_max))
