"""Property tests (hypothesis) over fuzzed device profiles and safety limits: whatever
the request, a command from the safety layer never exceeds the charge (nor current,
nor pulse width) limit; a stimulator with the same profile and limits accepts it and
sends exactly its device units; the start-up device check accepts that pair; and the
runner's limiter is the identity on a command the layer already limited."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from emsmpc.controllers.base import Status
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits
from emsmpc.devices import SimulatedStimulator
from emsmpc.devices.base import StimulatorConfig
from emsmpc.errors import ConfigError
from emsmpc.models.muscle import DeviceProfile
from emsmpc.runtime.guard import limit_command
from emsmpc.runtime.startup import check_device

GROUPS = ("knee_flexors", "knee_extensors")
REQUEST = st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   min_size=2, max_size=2)
PREVIOUS = st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2)


@st.composite
def profile_and_limits(draw) -> tuple[DeviceProfile, SafetyLimits]:
    max_i = draw(st.floats(1.0, 200.0))
    max_w = draw(st.floats(10.0, 1000.0))
    profile = DeviceProfile(
        name="fuzzed", max_current_ma=max_i, max_pulse_width_us=max_w,
        max_frequency_hz=100.0, mode=draw(st.sampled_from(["current", "pulse_width"])),
        current_ma=draw(st.floats(0.01, 1.0)) * max_i,
        pulse_width_us=draw(st.floats(0.01, 1.0)) * max_w, frequency_hz=50.0)
    frac = st.one_of(st.none(), st.floats(0.01, 1.0))
    fi, fw, fq = draw(frac), draw(frac), draw(frac)
    limits = SafetyLimits(
        du_max=draw(st.floats(0.01, 1.0)),
        max_current_ma=None if fi is None else fi * max_i,
        max_pulse_width_us=None if fw is None else fw * max_w,
        max_charge_uc=None if fq is None else fq * max_i * max_w * 1e-3)
    return profile, limits


def _layer(profile: DeviceProfile, limits: SafetyLimits) -> SafetyLayer:
    try:
        return SafetyLayer(limits, GROUPS, profile, [0.0], [2.6], ["knee_flexion"])
    except ConfigError:  # a fixed quantity above its limit: refused at build time
        assume(False)
        raise


@settings(max_examples=300, deadline=None)
@given(pl=profile_and_limits(), request=REQUEST, previous=PREVIOUS,
       knee=st.floats(-0.5, 3.0))
def test_charge_never_exceeds_the_limit_and_the_stimulator_sends_the_same_units(
        pl, request, previous, knee):
    profile, limits = pl
    layer = _layer(profile, limits)
    u, stopped = layer.rom_guard([knee], np.array(request))
    u, limited = layer.limit(u, np.array(previous))
    cmd = layer.command(u, Status.OK, limited=limited | stopped)
    _, _, max_q = limits.device_limits(profile)
    assert np.all(cmd.charge_uc <= max_q)
    assert np.all(cmd.charge_uc <= layer.max_charge_uc)
    assert np.all(cmd.current_ma <= layer.max_current_ma)
    assert np.all(cmd.pulse_width_us <= layer.max_pulse_width_us)

    stim = SimulatedStimulator(profile, limits, sleep=False)
    check_device(stim, layer)  # the same profile and limits: accepted
    stim.open()
    stim.configure(StimulatorConfig(GROUPS, (1, 2), 50.0, profile.mode))
    res = stim.send(cmd, 0.0)  # accepted: within the stimulator's own check
    np.testing.assert_array_equal(res.current_ma, cmd.current_ma)
    np.testing.assert_array_equal(res.pulse_width_us, cmd.pulse_width_us)
    stim.close()


@settings(max_examples=300, deadline=None)
@given(pl=profile_and_limits(), request=REQUEST, previous=PREVIOUS,
       knee=st.floats(-0.5, 3.0))
def test_the_runners_limiter_is_the_identity_on_a_limited_command(pl, request, previous,
                                                                  knee):
    """The controller's limited command through the same layer again, against the same
    previous output and q: bit for bit the same u and device units, nothing flagged."""
    layer = _layer(*pl)
    u, stopped = layer.rom_guard([knee], np.array(request))
    u, limited = layer.limit(u, np.array(previous))
    cmd = layer.command(u, Status.OK, limited=limited | stopped)
    again, changed = limit_command(layer, cmd, [knee], np.array(previous))
    assert not changed.any()
    np.testing.assert_array_equal(again.u, cmd.u)
    np.testing.assert_array_equal(again.charge_uc, cmd.charge_uc)
    np.testing.assert_array_equal(again.limited, cmd.limited)
