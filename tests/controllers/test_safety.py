"""The safety layer: limiter, device units, ramp, measurement checks, RoM guard, config."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emsmpc.controllers.base import Command, FallbackReason, Measurement, Status
from emsmpc.controllers.safety import SafetyLayer, SafetyLimits, device_units
from emsmpc.errors import ConfigError
from emsmpc.models.chain import LEG5_ROM_DEG
from emsmpc.models.muscle import (
    MUSCLE_GROUP_NAMES,
    DeviceProfile,
    charge_per_phase_uC,
    stimulus,
)
from emsmpc.models.subject import JOINT_NAMES

Q_MIN = np.radians([LEG5_ROM_DEG[j][0] for j in JOINT_NAMES])
Q_MAX = np.radians([LEG5_ROM_DEG[j][1] for j in JOINT_NAMES])
KNEE = JOINT_NAMES.index("knee_flexion")
HIP = JOINT_NAMES.index("hip_flexion")
GROUPS = list(MUSCLE_GROUP_NAMES)


def layer(limits: SafetyLimits | None = None, device: DeviceProfile | None = None,
          **kw) -> SafetyLayer:
    """All ten groups on the five-joint leg (keyword arguments override)."""
    args = dict(group_names=GROUPS, q_min=Q_MIN, q_max=Q_MAX, joint_names=JOINT_NAMES)
    args.update(kw)
    return SafetyLayer(limits or SafetyLimits(), device=device or DeviceProfile(), **args)


def knee_layer(**limit_kw) -> SafetyLayer:
    """Knee flexors and extensors only, on the knee as the one free joint."""
    return SafetyLayer(SafetyLimits(**limit_kw), ["knee_flexors", "knee_extensors"],
                       DeviceProfile(), [0.0], [math.radians(150)], ["knee_flexion"])


# ----------------------------------------------------------------------------- limiter

SPECIAL = np.array([np.nan, np.inf, -np.inf, -5.0, 7.0, 1e300, -1e300, 0.0, 1.0, 1e-300])


def fuzz_requests(rng: np.random.Generator, n: int, nu: int) -> np.ndarray:
    req = rng.uniform(-1.0, 2.0, (n, nu))
    special = rng.random((n, nu)) < 0.3
    req[special] = rng.choice(SPECIAL, special.sum())
    return req


def test_fuzz_output_always_within_every_limit():
    u_max = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)
    limits = SafetyLimits(u_max=u_max, du_max=0.2, max_current_ma=100.0, max_charge_uc=25.0)
    electrodes = ["hip_flexors", "knee_extensors", "knee_flexors", "ankle_dorsiflexors",
                  "hip_internal_rotators"]
    safety = layer(limits, electrodes=electrodes)
    dev = safety.device
    has = np.array([g in electrodes for g in GROUPS])
    rng = np.random.default_rng(1)
    reqs = fuzz_requests(rng, 10_000, safety.nu)
    # half the steps chain on the previous output, half on an arbitrary u_prev (NaN too)
    prevs = fuzz_requests(rng, 10_000, safety.nu)
    u_prev = np.zeros(safety.nu)
    n_limited = 0
    for k, req in enumerate(reqs):
        prev = u_prev if k % 2 == 0 else prevs[k]
        u, limited = safety.limit(req, prev)
        assert u.shape == (safety.nu,) and limited.dtype == bool
        assert np.all(np.isfinite(u))
        assert np.all(u >= 0.0)
        assert np.all(u <= np.array(u_max))
        prev_read = np.where(np.isfinite(prev), np.clip(prev, 0.0, None), 0.0)
        assert np.all(u - prev_read <= 0.2 + 1e-12)
        assert np.all(u[~has] == 0.0)
        current, width, charge = device_units(u, dev)
        assert np.all(current <= 100.0)
        assert np.all(width <= dev.max_pulse_width_us)
        assert np.all(charge <= 25.0)
        np.testing.assert_array_equal(limited, ~(u == req))
        n_limited += limited.sum()
        u_prev = u
    assert n_limited > 0.3 * reqs.size  # the fuzz did exercise the limits


def test_charge_limit_reduces_u_exactly_to_the_charge_bound():
    safety = layer(SafetyLimits(max_charge_uc=20.0))  # 130 mA x 300 us = 39 uC at u = 1
    assert safety.device_cap == pytest.approx(20.0 / 39.0, rel=1e-15)
    u, limited = safety.limit(np.ones(10), np.ones(10))
    np.testing.assert_allclose(u, 20.0 / 39.0, rtol=1e-15)
    assert limited.all()
    _, _, charge = device_units(u, safety.device)
    assert np.all(charge <= 20.0)
    np.testing.assert_allclose(charge, 20.0, rtol=1e-14)
    # below the bound nothing changes
    u, limited = safety.limit(np.full(10, 0.5), np.full(10, 0.5))
    np.testing.assert_array_equal(u, 0.5)
    assert not limited.any()


def test_current_and_pulse_width_limits_in_both_modes():
    safety = layer(SafetyLimits(max_current_ma=65.0))  # current mode, 130 mA at u = 1
    assert safety.device_cap == pytest.approx(0.5, rel=1e-15)
    u, _ = safety.limit(np.ones(10), np.ones(10))
    assert np.all(device_units(u, safety.device)[0] <= 65.0)

    pw_dev = DeviceProfile(mode="pulse_width", current_ma=100.0, pulse_width_us=500.0)
    safety = layer(SafetyLimits(max_pulse_width_us=250.0), pw_dev)
    assert safety.device_cap == pytest.approx(0.5, rel=1e-15)
    safety = layer(SafetyLimits(max_charge_uc=20.0), pw_dev)  # 100 mA x 500 us = 50 uC
    assert safety.device_cap == pytest.approx(0.4, rel=1e-15)
    u, _ = safety.limit(np.ones(10), np.ones(10))
    assert np.all(device_units(u, pw_dev)[2] <= 20.0)


def test_device_units_match_stimulus_in_both_modes():
    u = np.concatenate([np.linspace(-0.5, 1.5, 41), [np.nan]])
    for dev in (DeviceProfile(), DeviceProfile(mode="pulse_width", current_ma=80.0,
                                               pulse_width_us=400.0)):
        current, width, charge = device_units(u, dev)
        for k, uk in enumerate(u):
            c_ref, w_ref = stimulus(float(uk), dev)
            assert current[k] == pytest.approx(float(c_ref), abs=1e-12)
            assert width[k] == pytest.approx(float(w_ref), abs=1e-12)
            assert charge[k] == pytest.approx(float(charge_per_phase_uC(float(uk), dev)),
                                              abs=1e-12)


def test_decrease_is_immediate_and_increase_is_rate_limited():
    safety = layer(SafetyLimits(du_max=0.25))
    prev = np.full(10, 0.8)
    u, limited = safety.limit(np.zeros(10), prev)
    np.testing.assert_array_equal(u, 0.0)
    assert not limited.any()
    u, limited = safety.limit(np.full(10, 0.3), prev)
    np.testing.assert_array_equal(u, 0.3)
    assert not limited.any()
    u, limited = safety.limit(np.ones(10), np.full(10, 0.2))
    np.testing.assert_allclose(u, 0.45, rtol=1e-15)
    assert limited.all()
    # a step from 0 to 1 takes ceil(1 / du_max) = 4 samples
    u = np.zeros(10)
    for expected in (0.25, 0.5, 0.75, 1.0):
        u, _ = safety.limit(np.ones(10), u)
        np.testing.assert_allclose(u, expected, rtol=1e-15)


def test_nan_inf_and_bad_shapes_give_zero():
    safety = layer()
    req = np.array([np.nan, np.inf, -np.inf, -5.0, 7.0, 1e300, 0.1, 0.0, 0.2, 1.0])
    u, limited = safety.limit(req, np.ones(10))
    np.testing.assert_array_equal(u, [0, 0, 0, 0, 1, 1, 0.1, 0, 0.2, 1])
    np.testing.assert_array_equal(limited, [1, 1, 1, 1, 1, 1, 0, 0, 0, 0])
    for bad in (np.ones(9), np.ones((10, 1)), "abc", None, [[0.1] * 10] * 2):
        u, limited = safety.limit(bad, np.zeros(10))
        np.testing.assert_array_equal(u, 0.0)
        assert limited.all()
    # a NaN or misshapen u_prev is read as 0: the increase starts from zero
    for prev in (np.full(10, np.nan), np.zeros(3)):
        u, _ = safety.limit(np.ones(10), prev)
        np.testing.assert_allclose(u, 0.25)


def test_channels_without_electrode_output_exactly_zero():
    safety = layer(electrodes=["knee_extensors"])
    u, limited = safety.limit(np.full(10, 0.2), np.full(10, 0.2))
    expected = np.where(np.array(GROUPS) == "knee_extensors", 0.2, 0.0)
    np.testing.assert_array_equal(u, expected)
    np.testing.assert_array_equal(limited, expected == 0.0)
    cmd = safety.command(np.full(10, 0.2), Status.OK)
    np.testing.assert_array_equal(cmd.u, expected)
    np.testing.assert_array_equal(cmd.current_ma, expected * 130.0)


def test_per_group_u_max():
    u_max = tuple(np.linspace(0.1, 1.0, 10))
    safety = layer(SafetyLimits(u_max=u_max))
    u, _ = safety.limit(np.ones(10), np.ones(10))
    np.testing.assert_allclose(u, u_max, rtol=1e-15)


# -------------------------------------------------------------------------------- ramp


@pytest.mark.parametrize(("u0", "rate", "steps"), [(0.5, 0.1, 5), (0.3, 0.1, 3), (1.0, 0.25, 4),
                                                    (0.05, 0.1, 1), (0.7, 0.1, 7)])
def test_ramp_down_reaches_zero_in_ceil_steps(u0, rate, steps):
    safety = layer(SafetyLimits(ramp_rate=rate))
    u = np.full(10, u0)
    trajectory = [u]
    for _ in range(steps + 3):
        u = safety.ramp_down(u)
        trajectory.append(u)
    traj = np.array(trajectory)
    assert np.all(traj >= 0.0)
    assert np.all(traj[steps - 1] > 0.0)
    assert np.all(traj[steps:] == 0.0)
    np.testing.assert_allclose(np.diff(traj[: steps], axis=0), -rate, rtol=1e-9)


def test_ramp_down_random_starts():
    rng = np.random.default_rng(3)
    for _ in range(200):
        rate = rng.uniform(0.01, 0.5)
        safety = layer(SafetyLimits(ramp_rate=rate))
        u0 = rng.uniform(0.0, 1.0, 10)
        u, k = u0, 0
        while np.any(u > 0.0):
            u_next = safety.ramp_down(u)
            assert np.all(u_next >= 0.0) and np.all(u_next <= u)
            u, k = u_next, k + 1
            assert k <= 100
        assert k == math.ceil(u0.max() / rate)


def test_ramp_down_goes_through_the_limiter():
    safety = layer(SafetyLimits(max_charge_uc=20.0), electrodes=["knee_extensors"])
    u = safety.ramp_down(np.array([1.0] * 9 + [np.nan]))
    cap = 20.0 / 39.0
    # u_prev = 1 above the cap cannot have been delivered: the ramp starts from the cap
    expected = np.where(np.array(GROUPS) == "knee_extensors", cap - 0.1, 0.0)
    np.testing.assert_allclose(u, expected, rtol=1e-15)
    np.testing.assert_array_equal(safety.ramp_down(np.ones(3)), 0.0)


# --------------------------------------------------------------------------- RoM guard


def test_rom_guard_stops_exactly_the_groups_pushing_further_out():
    safety = layer()
    m = safety.limits.rom_margin_rad
    u = np.linspace(0.1, 1.0, 10)
    q = 0.5 * (Q_MIN + Q_MAX)
    flexors = GROUPS.index("knee_flexors")
    extensors = GROUPS.index("knee_extensors")

    out, stopped = safety.rom_guard(q, u)
    np.testing.assert_array_equal(out, u)
    assert not stopped.any()

    q_hi = q.copy()
    q_hi[KNEE] = Q_MAX[KNEE] + m + 1e-6
    out, stopped = safety.rom_guard(q_hi, u)
    assert list(np.flatnonzero(stopped)) == [flexors]
    assert out[flexors] == 0.0
    np.testing.assert_array_equal(np.delete(out, flexors), np.delete(u, flexors))

    q_lo = q.copy()
    q_lo[KNEE] = Q_MIN[KNEE] - m - 1e-6
    out, stopped = safety.rom_guard(q_lo, u)
    assert list(np.flatnonzero(stopped)) == [extensors]
    assert out[extensors] == 0.0
    np.testing.assert_array_equal(np.delete(out, extensors), np.delete(u, extensors))

    # inside the margin (beyond the RoM but by less than the margin): nothing stops
    for qk in (Q_MAX[KNEE] + m, Q_MAX[KNEE] + 0.5 * m, Q_MIN[KNEE] - m):
        q_in = q.copy()
        q_in[KNEE] = qk
        out, stopped = safety.rom_guard(q_in, u)
        assert not stopped.any()
        np.testing.assert_array_equal(out, u)

    # two joints out at once: hip above (hip flexors) and ankle below (plantarflexors)
    q2 = q.copy()
    q2[HIP] = Q_MAX[HIP] + 2 * m
    q2[4] = Q_MIN[4] - 2 * m
    _, stopped = safety.rom_guard(q2, u)
    assert [GROUPS[i] for i in np.flatnonzero(stopped)] == ["hip_flexors",
                                                            "ankle_plantarflexors"]


def test_rom_guard_on_a_subset_of_joints_and_bad_input():
    safety = knee_layer()
    m = safety.limits.rom_margin_rad
    out, stopped = safety.rom_guard([math.radians(150) + 2 * m], [0.4, 0.6])
    np.testing.assert_array_equal(out, [0.0, 0.6])
    np.testing.assert_array_equal(stopped, [True, False])
    out, stopped = safety.rom_guard([-2 * m], [0.4, 0.6])
    np.testing.assert_array_equal(out, [0.4, 0.0])
    out, stopped = safety.rom_guard([np.nan], [0.4, 0.6])
    np.testing.assert_array_equal(out, [0.0, 0.0])
    assert stopped.all()
    out, stopped = safety.rom_guard([0.1, 0.2], [0.4, 0.6])
    np.testing.assert_array_equal(out, [0.0, 0.0])
    assert stopped.all()


# ------------------------------------------------------------------------ measurements


def test_check_measurement():
    safety = layer()
    lim = safety.limits
    q = 0.5 * (Q_MIN + Q_MAX)
    qd = np.zeros(5)
    t = 10.0
    ok = Measurement(t, q, qd)
    assert safety.check_measurement(ok, t) is None
    assert safety.check_measurement(ok, t + 0.999 * lim.max_age_s) is None
    assert safety.check_measurement(ok, t - 0.999 * lim.max_age_s) is None

    invalid, stale = FallbackReason.INVALID_MEASUREMENT, FallbackReason.STALE_MEASUREMENT

    def with_(idx: int, value: float, which: str = "q") -> Measurement:
        qq, vv = q.copy(), qd.copy()
        (qq if which == "q" else vv)[idx] = value
        return Measurement(t, qq, vv)

    assert safety.check_measurement(with_(KNEE, np.nan), t) is invalid
    assert safety.check_measurement(with_(0, np.inf, "qd"), t) is invalid
    assert safety.check_measurement(with_(2, -np.inf), t) is invalid
    assert safety.check_measurement(Measurement(t, q[:4], qd), t) is invalid
    assert safety.check_measurement(Measurement(t, q, np.zeros((5, 1))), t) is invalid
    assert safety.check_measurement(Measurement(np.nan, q, qd), t) is invalid
    assert safety.check_measurement(None, t) is invalid
    # speed: exactly at the bound is plausible, just above is not, either sign
    assert safety.check_measurement(with_(KNEE, lim.max_speed_rad_s, "qd"), t) is None
    assert safety.check_measurement(with_(KNEE, 1.001 * lim.max_speed_rad_s, "qd"), t) is invalid
    assert safety.check_measurement(with_(HIP, -1.001 * lim.max_speed_rad_s, "qd"), t) is invalid
    # angle: 44 deg beyond the RoM is plausible (45 allowed), 46 deg is not
    assert safety.check_measurement(with_(KNEE, Q_MAX[KNEE] + math.radians(44)), t) is None
    assert safety.check_measurement(with_(KNEE, Q_MAX[KNEE] + math.radians(46)), t) is invalid
    assert safety.check_measurement(with_(KNEE, Q_MIN[KNEE] - math.radians(46)), t) is invalid
    # age
    assert safety.check_measurement(ok, t + 1.001 * lim.max_age_s) is stale
    assert safety.check_measurement(ok, t - 1.001 * lim.max_age_s) is stale  # from the future
    assert safety.check_measurement(ok, np.nan) is stale
    assert safety.check_measurement(ok, None) is stale  # no clock: freshness unprovable
    # invalid wins over stale
    assert safety.check_measurement(with_(KNEE, np.nan), t + 1.0) is invalid
    reason, message = safety.measurement_problem(ok, t + 0.06)
    assert reason is stale and "0.06" in message


# ------------------------------------------------------------------------------ command


def test_command_carries_limited_and_device_units():
    safety = layer(SafetyLimits(max_charge_uc=20.0))
    req = np.array([0.1, 0.2, 1.0, np.nan, 0.0, 0.3, 0.4, 0.5, 0.05, 0.15])
    u, limited = safety.limit(req, np.ones(10))
    cmd = safety.command(u, Status.OK, limited=limited, solve_time_s=0.003, message="x")
    assert isinstance(cmd, Command)
    np.testing.assert_array_equal(cmd.u, u)
    np.testing.assert_array_equal(cmd.limited, [0, 0, 1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(cmd.current_ma, 130.0 * u)
    np.testing.assert_array_equal(cmd.pulse_width_us, 300.0)
    np.testing.assert_allclose(cmd.charge_uc, 39.0 * u)
    assert cmd.charge_uc[2] <= 20.0 and cmd.charge_uc[2] == pytest.approx(20.0)
    assert cmd.status is Status.OK and cmd.fallback_reason is None
    assert cmd.solve_time_s == 0.003 and cmd.message == "x"

    # a u that skipped limit() is still held to the static bounds, and marked
    cmd = safety.command(np.array([np.nan, 2.0, -1.0] + [0.1] * 7), Status.FALLBACK_RAMP,
                         FallbackReason.INVALID_MEASUREMENT)
    np.testing.assert_allclose(cmd.u, [0.0, 20.0 / 39.0, 0.0] + [0.1] * 7, rtol=1e-15)
    np.testing.assert_array_equal(cmd.limited, [1, 1, 1] + [0] * 7)
    assert cmd.fallback_reason is FallbackReason.INVALID_MEASUREMENT
    assert cmd.status is Status.FALLBACK_RAMP
    cmd = safety.command("garbage", Status.FALLBACK_RAMP)
    np.testing.assert_array_equal(cmd.u, 0.0)
    assert cmd.limited.all() and cmd.u.shape == (10,)


# ------------------------------------------------------------------------ configuration


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"u_max": 0.0}, "u_max"),
        ({"u_max": 1.5}, "u_max"),
        ({"u_max": float("nan")}, "u_max"),
        ({"u_max": True}, "u_max"),
        ({"u_max": (0.5, 0.0)}, "u_max"),
        ({"u_max": ()}, "u_max"),
        ({"du_max": 0.0}, "du_max"),
        ({"du_max": -0.1}, "du_max"),
        ({"du_max": float("inf")}, "du_max"),
        ({"ramp_rate": 0.0}, "ramp_rate"),
        ({"max_current_ma": -1.0}, "max_current_ma"),
        ({"max_pulse_width_us": 0.0}, "max_pulse_width_us"),
        ({"max_charge_uc": float("nan")}, "max_charge_uc"),
        ({"rom_margin_rad": -0.01}, "rom_margin_rad"),
        ({"max_speed_rad_s": 0.0}, "max_speed_rad_s"),
        ({"rom_plausibility_rad": 0.05}, "rom_plausibility_rad"),  # below the 5 deg margin
        ({"max_age_s": 0.0}, "max_age_s"),
        ({"max_age_s": "0.05"}, "max_age_s"),
    ],
)
def test_safety_limits_validation(kw, field):
    with pytest.raises(ConfigError, match=field) as exc:
        SafetyLimits(**kw)
    assert repr(next(iter(kw.values()))) in str(exc.value)


def test_safety_limits_defaults_and_normalisation():
    lim = SafetyLimits(u_max=[0.5, 1])
    assert lim.u_max == (0.5, 1.0)
    d = SafetyLimits()
    assert (d.u_max, d.du_max, d.ramp_rate, d.max_speed_rad_s, d.max_age_s) == (
        1.0, 0.25, 0.1, 20.0, 0.05)
    assert d.rom_margin_rad == pytest.approx(math.radians(5))
    assert d.rom_plausibility_rad == pytest.approx(math.radians(45))
    assert d.device_limits(DeviceProfile()) == (130.0, 500.0, 65.0)


@pytest.mark.parametrize(
    ("kw", "device", "match"),
    [
        ({"max_current_ma": 150.0}, DeviceProfile(), "max_current_ma"),
        ({"max_pulse_width_us": 600.0}, DeviceProfile(), "max_pulse_width_us"),
        ({"max_charge_uc": 70.0}, DeviceProfile(), "max_charge_uc"),
        # the fixed pulse width (300 us in current mode) is above the limit
        ({"max_pulse_width_us": 200.0}, DeviceProfile(), "pulse_width_us"),
        # the fixed current (100 mA in pulse-width mode) is above the limit
        ({"max_current_ma": 50.0},
         DeviceProfile(mode="pulse_width", current_ma=100.0), "current_ma"),
    ],
)
def test_limits_above_the_device_are_errors_at_load_time(kw, device, match):
    with pytest.raises(ConfigError, match=match):
        layer(SafetyLimits(**kw), device)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"joint_names": ["knee_flexion"], "q_min": [0.0], "q_max": [1.0]}, "not among"),
        ({"group_names": ["knee_flexors", "quadriceps"]}, "muscle group"),
        ({"group_names": ["knee_flexors", "knee_flexors"]}, "repeats"),
        ({"electrodes": ["knee_flexors", "biceps"]}, "electrodes"),
        ({"q_min": Q_MAX, "q_max": Q_MIN}, "q_min < q_max"),
        ({"q_min": Q_MIN[:4]}, "q_min"),
        ({"q_max": np.where(np.arange(5) == 2, np.nan, Q_MAX)}, "q_max"),
        ({"joint_names": [*JOINT_NAMES[:4], "toe"]}, "joint_names"),
    ],
)
def test_layer_configuration_errors(kw, match):
    with pytest.raises(ConfigError, match=match):
        layer(**kw)


def test_per_group_u_max_must_match_the_groups():
    with pytest.raises(ConfigError, match="u_max"):
        layer(SafetyLimits(u_max=(0.5, 0.5)))
    with pytest.raises(ConfigError, match="SafetyLimits"):
        SafetyLayer({"u_max": 1.0}, GROUPS, DeviceProfile(), Q_MIN, Q_MAX, JOINT_NAMES)
