"""Via-pose references: the minimum-jerk closed form, derivatives, repetition, validation."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.optimize import brentq

from emsmpc.errors import ConfigError
from emsmpc.ocp.references import (
    Move,
    SampledReference,
    SampleOrigin,
    ViaPoseReference,
    sampled_reference_deg,
    via_pose_reference_deg,
)

JOINTS = ("knee_flexion", "ankle_dorsiflexion")
START_DEG = (10.0, -20.0)
#: (target deg, duration s, hold s); durations and start times are dyadic so that the
#: midpoints fall on tau = 0.5 exactly. Joint 2 is still during move 1, joint 1 in move 2.
MOVES_DEG = (
    ((50.0, -20.0), 1.5, 0.5),
    ((50.0, 30.0), 2.0, 0.0),
    ((10.0, -20.0), 1.25, 0.75),
)
PERIOD = 6.0


def _segments() -> list[tuple[float, float, float, np.ndarray, np.ndarray]]:
    """(start time, duration, hold, q_a rad, q_b rad) of each move of the test reference."""
    out, t0, pose = [], 0.0, np.radians(START_DEG)
    for target, dur, hold in MOVES_DEG:
        out.append((t0, dur, hold, pose, np.radians(target)))
        t0 += dur + hold
        pose = np.radians(target)
    return out


def _joints_in_time(periods: int) -> np.ndarray:
    """Every time where a move starts or ends, over ``periods`` periods."""
    marks = [t0 + off for t0, dur, _, _, _ in _segments() for off in (0.0, dur)]
    return np.array([m + k * PERIOD for k in range(periods + 1) for m in marks])


@pytest.fixture(scope="module")
def ref() -> ViaPoseReference:
    return via_pose_reference_deg(JOINTS, START_DEG, MOVES_DEG)


def _min_jerk_s(tau: float) -> float:
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


# -- the closed form -----------------------------------------------------------------------


def test_period_and_conversion_to_rad(ref):
    assert ref.period == pytest.approx(PERIOD, abs=1e-15)
    assert ref.n == 2
    assert ref.joint_names == JOINTS
    np.testing.assert_allclose(ref.start, np.radians(START_DEG), rtol=1e-15)
    for move, (target, dur, hold) in zip(ref.moves, MOVES_DEG, strict=True):
        np.testing.assert_allclose(move.target, np.radians(target), rtol=1e-15)
        assert (move.duration, move.hold) == (dur, hold)


@pytest.mark.parametrize("k", range(len(MOVES_DEG)))
def test_midpoint_is_halfway_at_peak_velocity(ref, k):
    t0, dur, _, qa, qb = _segments()[k]
    q, qd, qdd = ref(t0 + dur / 2)
    np.testing.assert_allclose(q, (qa + qb) / 2, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(qd, 1.875 * (qb - qa) / dur, rtol=1e-14, atol=1e-15)
    # s'' = 0 at the midpoint: the velocity peaks there.
    np.testing.assert_allclose(qdd, 0.0, atol=1e-12)
    _, qd_all, _ = ref(np.linspace(t0, t0 + dur, 401))
    np.testing.assert_allclose(np.abs(qd_all).max(axis=0), np.abs(qd), rtol=1e-12)


@pytest.mark.parametrize("k", range(len(MOVES_DEG)))
def test_moves_start_and_end_at_rest_and_holds_are_still(ref, k):
    t0, dur, hold, qa, qb = _segments()[k]
    for t, pose in ((t0, qa), (t0 + dur, qb)):
        q, qd, qdd = ref(t)
        np.testing.assert_allclose(q, pose, rtol=1e-14, atol=1e-15)
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)
    if hold > 0:
        t_hold = np.linspace(t0 + dur, t0 + dur + hold, 11)[1:-1]
        q, qd, qdd = ref(t_hold)
        np.testing.assert_allclose(q, np.tile(qb, (t_hold.size, 1)), rtol=1e-14, atol=1e-15)
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)


def test_values_inside_a_move_follow_the_polynomial(ref):
    """q at tau = 0.3 of move 2, against s(0.3) evaluated independently."""
    t0, dur, _, qa, qb = _segments()[1]
    q, _, _ = ref(t0 + 0.3 * dur)
    np.testing.assert_allclose(q, qa + (qb - qa) * _min_jerk_s(0.3), rtol=1e-13, atol=1e-15)


def test_derivatives_equal_central_finite_differences(ref):
    rng = np.random.default_rng(7)
    h = 1e-5
    t = rng.uniform(0.0, 2.5 * PERIOD, 200)
    joints = _joints_in_time(3)
    t = np.array([ti if np.min(np.abs(joints - ti)) > 1e-3 else ti + 2e-3 for ti in t])
    assert np.min(np.abs(joints[:, None] - t[None, :])) > 1e-4
    _, qd, qdd = ref(t)
    q_p, qd_p, _ = ref(t + h)
    q_m, qd_m, _ = ref(t - h)
    # Truncation h^2 |q'''| / 6 ~ 1e-9, rounding eps |q| / h ~ 1e-10 (rad, s).
    np.testing.assert_allclose(qd, (q_p - q_m) / (2 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(qdd, (qd_p - qd_m) / (2 * h), rtol=0, atol=1e-6)
    assert np.abs(qd).max() > 0.5 and np.abs(qdd).max() > 0.5  # the check is not vacuous


# -- repetition ----------------------------------------------------------------------------


def test_repeated_reference_is_periodic(ref):
    t = np.random.default_rng(1).uniform(0.0, PERIOD, 50)
    base = ref(t)
    for k in (1, 2, 7):
        for a, b in zip(base, ref(t + k * PERIOD), strict=True):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    q_end, _, _ = ref(PERIOD)
    np.testing.assert_allclose(q_end, np.radians(START_DEG), atol=1e-15)


def test_non_repeated_reference_holds_its_last_pose():
    last = (70.0, 5.0)
    r = via_pose_reference_deg(JOINTS, START_DEG, [(last, 1.0, 0.5)], repeat=False)
    assert r.period == 1.5
    t = np.array([1.0, 1.5, 2.0, 10.0, 1e4])
    q, qd, qdd = r(t)
    np.testing.assert_allclose(q, np.tile(np.radians(last), (t.size, 1)), rtol=1e-14)
    np.testing.assert_array_equal(qd, 0.0)
    np.testing.assert_array_equal(qdd, 0.0)
    q_mid, _, _ = r(0.5)
    np.testing.assert_allclose(q_mid, np.radians(np.add(START_DEG, last) / 2), rtol=1e-14)


# -- validation ----------------------------------------------------------------------------


def _move(target=(0.0, 0.0), duration=1.0, hold=0.0) -> Move:
    return Move(tuple(target), duration, hold)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"moves": (_move(duration=0.0),)}, r"moves\[0\]\.duration must be > 0 s, got 0\.0"),
        ({"moves": (_move(), _move(duration=-1.0))}, r"moves\[1\]\.duration must be > 0"),
        ({"moves": (_move(duration=math.nan),)}, r"moves\[0\]\.duration .*nan"),
        ({"moves": (_move(hold=-0.1),)}, r"moves\[0\]\.hold must be >= 0 s, got -0\.1"),
        ({"moves": (_move(hold=math.inf),)}, r"moves\[0\]\.hold"),
        ({"moves": (_move(target=(0.0,)),)}, r"moves\[0\]\.target must be 2 finite angles"),
        ({"moves": (_move(target=(0.0, math.nan)),)}, r"moves\[0\]\.target .*nan"),
        ({"start": (0.0, 0.0, 0.0)}, r"start must be 2 finite angles"),
        ({"start": (math.nan, 0.0)}, r"start must be 2 finite angles"),
        ({"moves": ()}, r"at least one move"),
        (
            {"moves": (_move(target=(math.radians(1.0), 0.0)),)},
            r"must end at its start pose; last target \[1\.0, 0\.0\] deg, start \[0\.0, 0\.0\]",
        ),
    ],
)
def test_invalid_references_raise_config_error(kwargs, pattern):
    args = {"joint_names": JOINTS, "start": (0.0, 0.0), "moves": (_move(),), **kwargs}
    with pytest.raises(ConfigError, match=pattern):
        ViaPoseReference(**args)


def test_a_non_repeated_reference_may_end_anywhere():
    r = ViaPoseReference(JOINTS, (0.0, 0.0), (_move(target=(0.5, 0.2)),), repeat=False)
    np.testing.assert_allclose(r(5.0)[0], [0.5, 0.2])


def test_reference_time_must_be_finite(ref):
    with pytest.raises(ConfigError, match="finite"):
        ref([0.0, math.nan])


@pytest.mark.parametrize("start", [0.0, math.pi / 2])
def test_end_at_start_tolerance_does_not_depend_on_the_angle(start):
    moves = (Move((start + 0.3,), 1.0), Move((start + 1e-6,), 1.0))
    with pytest.raises(ConfigError, match="must end at its start pose"):
        ViaPoseReference(("knee_flexion",), (start,), moves)


# -- check_within --------------------------------------------------------------------------


def _time_in(message: str) -> float:
    found = re.search(r"t = (-?[0-9.]+) s", message)
    assert found, message
    return float(found.group(1))


def test_check_within_names_joint_time_and_lower_bound():
    """Knee 90 -> -10 deg in 2 s crosses 0 deg where s(tau) = 0.9."""
    r = via_pose_reference_deg(("knee_flexion",), (90.0,), [((-10.0,), 2.0, 0.0),
                                                             ((90.0,), 2.0, 0.0)])
    t_cross = 2.0 * brentq(lambda tau: _min_jerk_s(tau) - 0.9, 0.0, 1.0)
    with pytest.raises(ConfigError) as err:
        r.check_within([0.0], [math.radians(150.0)])
    msg = str(err.value)
    assert "knee_flexion" in msg and "below" in msg
    assert "allowed 0.00 deg to 150.00 deg" in msg
    assert abs(_time_in(msg) - t_cross) <= 0.011, (msg, t_cross)


def test_check_within_names_the_joint_that_leaves_the_upper_bound():
    """Joint 1 stays inside; joint 2 goes 0 -> 30 deg in move 2 (from t = 2 s, 2 s long)
    against a 20 deg bound: crossing where s(tau) = 2/3."""
    r = via_pose_reference_deg(
        JOINTS, (60.0, 0.0),
        [((80.0, 0.0), 1.5, 0.5), ((80.0, 30.0), 2.0, 0.0), ((60.0, 0.0), 2.0, 0.0)],
    )
    lo, hi = np.radians([0.0, -40.0]), np.radians([150.0, 20.0])
    t_cross = 2.0 + 2.0 * brentq(lambda tau: _min_jerk_s(tau) - 2 / 3, 0.0, 1.0)
    with pytest.raises(ConfigError) as err:
        r.check_within(lo, hi)
    msg = str(err.value)
    assert "ankle_dorsiflexion" in msg and "knee_flexion" not in msg and "above" in msg
    assert "20.00 deg" in msg
    assert abs(_time_in(msg) - t_cross) <= 0.011, (msg, t_cross)


def test_check_within_passes_inside_and_on_the_bound(ref):
    assert ref.check_within(np.radians([10.0, -20.0]), np.radians([50.0, 30.0])) is None
    assert ref.check_within(np.radians([0.0, -40.0]), np.radians([150.0, 40.0])) is None


def test_check_within_needs_one_bound_per_joint(ref):
    with pytest.raises(ConfigError, match=r"q_min and q_max must give 2 bounds \(rad\)"):
        ref.check_within([0.0], [1.0])


# -- check_within of sampled references: the samples first, then the spline between ------


def test_a_sample_outside_is_named_at_the_sample_not_where_the_spline_crosses():
    """400 deg at t = 0.05 s: the spline towards it leaves [0, 150] deg at about 0.01 s,
    but the sample is what the data says; it is named with its time, index and value."""
    r = sampled_reference_deg(("knee_flexion",), [0.0, 0.05, 0.1, 0.15, 0.2],
                              [90.0, 400.0, 90.0, 88.0, 90.0])
    assert np.degrees(r(0.02)[0][0]) > 150.0  # the spline is outside before the sample
    with pytest.raises(ConfigError) as err:
        r.check_within([0.0], [math.radians(150.0)])
    assert str(err.value) == (
        "reference for knee_flexion is above its range of motion at t = 0.05 s (sample 1): "
        "400 deg, allowed 0.00 deg to 150.00 deg"
    )


def test_the_earliest_sample_outside_is_named_and_the_others_counted():
    r = sampled_reference_deg(("knee_flexion", "ankle_dorsiflexion"), [0.0, 1.0, 2.0, 3.0],
                              [[90.0, 0.0], [90.0, -60.0], [-5.0, -70.0], [90.0, 0.0]],
                              source="test data")
    with pytest.raises(ConfigError) as err:
        r.check_within(np.radians([0.0, -40.0]), np.radians([150.0, 20.0]))
    msg = str(err.value)
    assert msg.startswith("reference for ankle_dorsiflexion (test data) is below its range "
                          "of motion at t = 1 s (sample 1; first of 2 samples outside): "
                          "-60 deg, allowed -40.00 deg to 20.00 deg")


def test_spline_overshoot_between_samples_inside_is_named_with_both_samples():
    r = sampled_reference_deg(("knee_flexion",), [0.0, 1.0, 2.0, 3.0, 4.0],
                              [0.0, 50.0, 100.0, 100.0, 100.0])
    with pytest.raises(ConfigError) as err:
        r.check_within([0.0], [math.radians(100.0)])
    msg = str(err.value)
    assert 2.0 < _time_in(msg) < 3.0 and "above" in msg
    assert "between the samples at t = 2 s (sample 2) and t = 3 s (sample 3)" in msg
    assert "allowed 0.00 deg to 100.00 deg" in msg


def test_sampled_check_within_passes_inside():
    r = sampled_reference_deg(("knee_flexion",), [0.0, 1.0, 2.0], [90.0, 40.0, 90.0],
                              repeat=True)
    assert r.check_within([0.0], [math.radians(150.0)]) is None


def _origin(**change: object) -> SampleOrigin:
    kw: dict[str, object] = {
        "lines": np.array([3, 4, 5]), "columns": ("knee_angle_r",),
        "written": np.array([[-90.0], [-400.0], [-90.0]]), "units": ("deg",), "signs": (-1,),
    }
    kw.update(change)
    return SampleOrigin(**kw)  # type: ignore[arg-type]


def test_sample_origin_names_line_column_and_the_written_value():
    r = SampledReference(("knee_flexion",), np.array([0.0, 0.05, 0.1]),
                         np.radians([90.0, 400.0, 90.0]), source="file x.mot",
                         origin=_origin())
    with pytest.raises(ConfigError) as err:
        r.check_within([0.0], [math.radians(150.0)])
    assert str(err.value) == (
        "reference for knee_flexion (file x.mot) is above its range of motion at t = 0.05 s "
        "(line 4, column knee_angle_r): 400 deg (-400 deg as written), allowed 0.00 deg to "
        "150.00 deg"
    )
    assert r.origin is not None and not r.origin.written.flags.writeable


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"written": np.zeros((2, 1))}, r"written \(K, n\) = \(3, 1\)"),
        ({"units": ("deg", "rad")}, "one unit and sign per column"),
        ({"units": ("grad",)}, r"units must be among \['deg', 'rad'\], got \['grad'\]"),
        ({"signs": (2,)}, r"signs must be \+1 or -1, got \[2\]"),
    ],
)
def test_sample_origin_is_validated(change, message):
    with pytest.raises(ConfigError, match=message):
        _origin(**change)


def test_sample_origin_must_match_the_samples():
    with pytest.raises(ConfigError, match="origin must describe the 2 samples"):
        SampledReference(("knee_flexion",), np.array([0.0, 1.0]), np.zeros(2),
                         origin=_origin())
    with pytest.raises(ConfigError, match="origin must be a SampleOrigin or None, got dict"):
        SampledReference(("knee_flexion",), np.array([0.0, 1.0]), np.zeros(2),
                         origin={"lines": [1, 2]})  # type: ignore[arg-type]


# -- call shapes ---------------------------------------------------------------------------


def test_scalar_and_array_call_shapes(ref):
    t = np.linspace(0.0, 7.0, 9)
    arrays = ref(t)
    for out in arrays:
        assert out.shape == (9, 2)
    for i, ti in enumerate(t):
        for scalar, arr in zip(ref(float(ti)), arrays, strict=True):
            assert scalar.shape == (2,)
            np.testing.assert_array_equal(scalar, arr[i])
    assert all(out.shape == (2,) for out in ref(np.float64(1.0)))
    assert all(out.shape == (1, 2) for out in ref([1.0]))
    assert all(out.shape == (3, 2) for out in ref((0.0, 1.0, 2.0)))


def test_single_joint_shapes_and_sample_grid():
    r = via_pose_reference_deg(("knee_flexion",), (90.0,), [((30.0,), 2.0, 1.0),
                                                             ((90.0,), 2.0, 0.0)])
    assert all(out.shape == (1,) for out in r(0.3))
    assert all(out.shape == (4, 1) for out in r([0.0, 1.0, 2.0, 3.0]))
    sampled = r.sample(0.5, 0.02, 25)
    direct = r(0.5 + 0.02 * np.arange(25))
    for s, d in zip(sampled, direct, strict=True):
        assert s.shape == (25, 1)
        np.testing.assert_array_equal(s, d)
