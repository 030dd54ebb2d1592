"""The reference problems K1 and L5 against the numbers of docs/problems.md."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES
from emsmpc.models.subject import JOINT_NAMES, Subject
from emsmpc.ocp import problems
from emsmpc.ocp.problems import (
    ControllerSettings,
    Problem,
)
from emsmpc.ocp.reachability import DEFAULT_STRENGTH_SCALE

#: Ranges of motion (deg) of the model table of docs/problems.md.
ROM_DEG = {
    "hip_rotation": (-50.0, 40.0),
    "hip_abduction": (-20.0, 40.0),
    "hip_flexion": (-30.0, 100.0),
    "knee_flexion": (0.0, 150.0),
    "ankle_dorsiflexion": (-40.0, 20.0),
}
SEATED_DEG = (90.0, 0.0, 0.0, 90.0, 0.0)
#: L5 via-poses of docs/problems.md: (time s, pose deg).
L5_VIA_POSES = (
    (0.0, SEATED_DEG),
    (2.0, (90.0, 0.0, -15.0, 90.0, 0.0)),
    (2.5, (90.0, 0.0, -15.0, 90.0, 0.0)),
    (4.5, SEATED_DEG),
    (7.5, (90.0, 20.0, 0.0, 30.0, -20.0)),
    (8.5, (90.0, 20.0, 0.0, 30.0, -20.0)),
    (11.5, SEATED_DEG),
)
TOL_NM = 1.5  # N m, on the figures that docs/problems.md rounds to whole N m


@pytest.fixture(scope="module", params=["K1", "L5"])
def problem(request: pytest.FixtureRequest, k1: Problem, l5: Problem) -> Problem:
    return {"K1": k1, "L5": l5}[request.param]


def _arr(v) -> np.ndarray:
    return np.array(v, dtype=float).ravel()


# -- shared ---------------------------------------------------------------------------------


def test_ode_at_x0_is_finite(problem):
    m = problem.model
    assert problem.x0.shape == (m.nx,)
    xdot = _arr(m.ode(problem.x0, np.zeros(m.nu), m.p_nominal))
    assert xdot.shape == (m.nx,)
    assert np.all(np.isfinite(xdot))
    xdot_on = _arr(m.ode(problem.x0, np.ones(m.nu), m.p_nominal))
    assert np.all(np.isfinite(xdot_on))
    # Full stimulation from rest raises every activation.
    assert np.all(xdot_on[m.slices()["a"]] > 0)


def test_stimulation_bounds_are_zero_and_one(problem):
    nu = problem.model.nu
    np.testing.assert_array_equal(problem.u_min, np.zeros(nu))
    np.testing.assert_array_equal(problem.u_max, np.ones(nu))


def test_joint_bounds_are_the_models_and_the_documented_rom(problem):
    m = problem.model
    np.testing.assert_array_equal(problem.q_min, m.q_min)
    np.testing.assert_array_equal(problem.q_max, m.q_max)
    assert not np.shares_memory(problem.q_min, m.q_min)
    documented = np.radians([ROM_DEG[j] for j in m.free_joints])
    np.testing.assert_allclose(problem.q_min, documented[:, 0], atol=1e-12)
    np.testing.assert_allclose(problem.q_max, documented[:, 1], atol=1e-12)


def test_reference_stays_within_the_rom(problem):
    ref, m = problem.reference, problem.model
    assert ref.joint_names == m.free_joints
    q, _, _ = ref(np.linspace(0.0, ref.period, 2001))
    assert np.all(q >= m.q_min - 1e-12) and np.all(q <= m.q_max + 1e-12)


def test_default_settings_are_the_documented_ones(problem):
    s = problem.settings
    assert (s.dt, s.N, s.Wq, s.Wv, s.R, s.S, s.terminal_factor) == (
        0.02, 25, 100.0, 1.0, 1.0, 10.0, 10.0
    )
    assert (problem.dt, problem.N) == (0.02, 25)
    assert problem.N * problem.dt == pytest.approx(0.5)






# -- K1 -------------------------------------------------------------------------------------


def test_k1_sizes_controls_and_start(k1):
    m = k1.model
    assert k1.name == "K1"
    assert (m.nx, m.nu) == (4, 2)
    assert m.free_joints == ("knee_flexion",)
    assert set(m.stimulated) == {"knee_extensors", "knee_flexors"}
    assert m.u_names == m.stimulated
    np.testing.assert_allclose(k1.x0, [math.radians(90.0), 0.0, 0.0, 0.0], atol=1e-15)


def test_k1_locks_hip_and_ankle_at_the_seated_pose(k1):
    m = k1.model
    assert set(m.locked) == {"hip_flexion", "hip_abduction", "hip_rotation",
                             "ankle_dorsiflexion"}
    for knee_deg in (90.0, 30.0):
        x = m.state([math.radians(knee_deg)], [0.7])
        out = m.outputs(x=x, u=np.zeros(m.nu))
        expected = np.radians([90.0, 0.0, 0.0, knee_deg, 0.0])
        np.testing.assert_allclose(_arr(out["q_full"]), expected, atol=1e-15)
        np.testing.assert_allclose(_arr(out["qd_full"]), [0, 0, 0, 0.7, 0], atol=1e-15)


@pytest.mark.parametrize(
    ("t", "knee_deg"),
    [(0.0, 90.0), (1.0, 60.0), (2.0, 30.0), (2.5, 30.0), (3.0, 30.0), (4.0, 60.0),
     (5.0, 90.0), (6.0, 60.0)],
)
def test_k1_reference_values(k1, t, knee_deg):
    """90 -> 30 deg in 2 s, hold 1 s, back in 2 s, period 5 s; minimum-jerk midpoints
    are exactly halfway."""
    q, qd, _ = k1.reference(t)
    assert math.degrees(q[0]) == pytest.approx(knee_deg, abs=1e-9)
    if knee_deg == 60.0:  # peak of the minimum-jerk profile: 1.875 * step / T
        sign = -1.0 if t % 5.0 < 2.5 else 1.0
        assert qd[0] == pytest.approx(sign * 1.875 * math.radians(60.0) / 2.0, rel=1e-12)
    else:
        assert qd[0] == pytest.approx(0.0, abs=1e-12)


def test_k1_reference_period(k1):
    assert k1.reference.period == pytest.approx(5.0)
    assert k1.reference.repeat


def _knee_statics(m, knee_deg: float) -> tuple[float, float, float]:
    """(gravity torque g, passive torque, extensor capacity |tau_muscle|) at the knee, N m,
    for K1 at rest at ``knee_deg``: equilibrium needs tau_muscle = g - tau_passive."""
    q = math.radians(knee_deg)
    rest = m.outputs(x=m.state([q]), u=np.zeros(m.nu))
    q_full = _arr(rest["q_full"])
    g = float(_arr(m.limb.gravity_torque(q_full))[JOINT_NAMES.index("knee_flexion")])
    passive = float(rest["tau_passive"])
    a = np.zeros(m.n_stim)
    a[m.stimulated.index("knee_extensors")] = 1.0
    active = m.outputs(x=m.state([q], a=a), u=np.zeros(m.nu))
    return g, passive, abs(float(active["tau_muscle"]))


def test_k1_static_check_at_10_deg_is_infeasible(k1):
    """docs/problems.md: 11 N m of gravity plus 27 N m passive against 34 N m of
    quadriceps capacity."""
    g, passive, capacity = _knee_statics(k1.model, 10.0)
    # Both pull the knee towards flexion (g = dV/dq < 0, passive > 0): they add up.
    assert g < 0 < passive
    assert -g == pytest.approx(11.0, abs=TOL_NM)
    assert passive == pytest.approx(27.0, abs=TOL_NM)
    assert capacity == pytest.approx(34.0, abs=TOL_NM)
    needed = passive - g
    assert needed > capacity


def test_k1_static_check_at_30_deg_is_feasible(k1):
    """docs/problems.md: 20 N m needed against 68."""
    g, passive, capacity = _knee_statics(k1.model, 30.0)
    needed = passive - g
    assert needed == pytest.approx(20.0, abs=TOL_NM)
    assert capacity == pytest.approx(68.0, abs=TOL_NM)
    assert needed < capacity


@pytest.mark.parametrize(("knee_deg", "plant_capacity"), [(10.0, 27.0), (30.0, 54.0)])
def test_k1_weaker_plant_capacity(k1, knee_deg, plant_capacity):
    m = k1.model
    q = math.radians(knee_deg)
    a = np.zeros(m.n_stim)
    a[m.stimulated.index("knee_extensors")] = 1.0
    p = m.parameters(strength_scale=DEFAULT_STRENGTH_SCALE)
    weak = abs(float(m.outputs(x=m.state([q], a=a), u=np.zeros(m.nu), p=p)["tau_muscle"]))
    _, _, nominal = _knee_statics(m, knee_deg)
    assert weak == pytest.approx(0.8 * nominal, rel=1e-12)
    assert weak == pytest.approx(plant_capacity, abs=TOL_NM)


# -- L5 -------------------------------------------------------------------------------------


def test_l5_sizes_controls_and_start(l5):
    m = l5.model
    assert l5.name == "L5"
    assert (m.nx, m.nu) == (20, 10)
    assert m.free_joints == JOINT_NAMES
    assert not m.locked
    assert m.stimulated == MUSCLE_GROUP_NAMES
    assert len(set(m.stimulated)) == 10
    expected = np.concatenate([np.radians(SEATED_DEG), np.zeros(5), np.zeros(10)])
    np.testing.assert_allclose(l5.x0, expected, atol=1e-15)


def test_l5_reference_joint_order_and_period(l5):
    # (hip flexion, abduction, rotation, knee, ankle), as in docs/problems.md
    assert l5.reference.joint_names == (
        "hip_flexion", "hip_abduction", "hip_rotation", "knee_flexion", "ankle_dorsiflexion"
    )
    assert l5.reference.period == pytest.approx(11.5)
    assert l5.reference.repeat


@pytest.mark.parametrize(("t", "pose_deg"), L5_VIA_POSES)
def test_l5_via_poses_at_their_times(l5, t, pose_deg):
    for offset in (0.0, 11.5):
        q, qd, qdd = l5.reference(t + offset)
        np.testing.assert_allclose(np.degrees(q), pose_deg, atol=1e-9)
        np.testing.assert_allclose(qd, 0.0, atol=1e-12)
        np.testing.assert_allclose(qdd, 0.0, atol=1e-12)


@pytest.mark.parametrize(
    ("t", "pose_deg"),
    [(1.0, (90.0, 0.0, -7.5, 90.0, 0.0)), (3.5, (90.0, 0.0, -7.5, 90.0, 0.0)),
     (6.0, (90.0, 10.0, 0.0, 60.0, -10.0)), (10.0, (90.0, 10.0, 0.0, 60.0, -10.0))],
)
def test_l5_moves_are_halfway_at_their_midpoints(l5, t, pose_deg):
    q, _, _ = l5.reference(t)
    np.testing.assert_allclose(np.degrees(q), pose_deg, atol=1e-9)


def test_l5_reference_never_combines_rotation_and_abduction_and_keeps_hip_at_90(l5):
    q, _, _ = l5.reference(np.linspace(0.0, 11.5, 2301))
    q_deg = np.degrees(q)
    np.testing.assert_allclose(q_deg[:, 0], 90.0, atol=1e-9)
    rotating = np.abs(q_deg[:, 2]) > 1e-9
    abducting = np.abs(q_deg[:, 1]) > 1e-9
    assert rotating.any() and abducting.any()
    assert not np.any(rotating & abducting)


def test_l5_thigh_rests_on_the_seat_at_x0(l5):
    m = l5.model
    out = m.outputs(x=l5.x0, u=np.zeros(m.nu))
    force, depth = _arr(out["seat_force"]), _arr(out["seat_depth"])
    assert force.shape == (2,) and depth.shape == (2,)
    assert np.all(force > 0)
    assert np.all((depth > 0.5e-3) & (depth < 3e-3))  # "a millimetre or two"


def test_l5_hip_is_in_static_balance_at_x0(l5):
    """At rest with no activation the seat plane is placed so that muscle + passive + seat
    torques equal g(q) at the hip. (Only the hip: the knee and ankle are not balanced at
    x0, so through the inertia coupling the hip still has a small qdd there.)"""
    m = l5.model
    out = m.outputs(x=l5.x0, u=np.zeros(m.nu))
    hip = m.free_joints.index("hip_flexion")
    g = _arr(m.limb.gravity_torque(_arr(out["q_full"])))
    tau_total = _arr(out["tau_total"])
    assert abs(g[hip]) > 10.0
    assert tau_total[hip] == pytest.approx(g[hip], abs=1e-9)
    assert abs(float(_arr(out["tau_seat"])[hip])) > 10.0  # the seat carries a real load


def test_l5_thigh_never_goes_into_the_seat_along_the_reference(l5):
    """The seat depth along q_ref (at rest) stays that of the start pose. With the hip's
    ISB order abduction and rotation at 90 deg of flexion both keep the thigh level, so
    even -10 deg of rotation with 20 deg of abduction does too (the paper's order drove
    the thigh ~20 mm into the seat there, tests/models/test_signs.py)."""
    m = l5.model
    depth0 = _arr(m.outputs(x=l5.x0, u=np.zeros(m.nu))["seat_depth"])
    q, _, _ = l5.reference(np.linspace(0.0, 11.5, 116))
    for qi in q:
        depth = _arr(m.outputs(x=m.state(qi), u=np.zeros(m.nu))["seat_depth"])
        np.testing.assert_allclose(depth, depth0, atol=1e-6)
    combined = m.state(np.radians([90.0, 20.0, -10.0, 90.0, 0.0]))
    depth = _arr(m.outputs(x=combined, u=np.zeros(m.nu))["seat_depth"])
    np.testing.assert_allclose(depth, depth0, atol=1e-9)


# -- overrides and validation ---------------------------------------------------------------


def test_overrides_by_keyword(k1):
    assert problems.k1(N=50).N == 50
    assert problems.l5(dt=0.01).dt == 0.01
    p = problems.k1(Wq=5.0, N=40)
    assert (p.settings.Wq, p.settings.N) == (5.0, 40)
    assert p.settings.Wv == k1.settings.Wv  # the rest stays at the defaults
    assert problems.PROBLEMS == {"K1": problems.k1, "L5": problems.l5}


def test_k1_knee_target_override_changes_the_reference(k1):
    p = problems.k1(knee_target_deg=40.0)
    assert math.degrees(p.reference(2.0)[0][0]) == pytest.approx(40.0, abs=1e-9)
    assert math.degrees(p.reference(1.0)[0][0]) == pytest.approx(65.0, abs=1e-9)
    assert math.degrees(k1.reference(2.0)[0][0]) == pytest.approx(30.0, abs=1e-9)


def test_unknown_keyword_lists_the_allowed_settings():
    with pytest.raises(ConfigError) as err:
        problems.k1(horizon=30)
    msg = str(err.value)
    assert "horizon" in msg
    for name in ("dt", "N", "Wq", "Wv", "R", "S", "terminal_factor"):
        assert repr(name) in msg
    assert "ClosedLoopSettings" in msg  # where the closed-loop settings went
    with pytest.raises(ConfigError, match="unknown"):
        problems.l5(bogus=1)


def test_unknown_keyword_message_names_the_factorys_own_keywords():
    with pytest.raises(ConfigError) as err:
        problems.k1(knee_target=40.0)
    assert "knee_target_deg" in str(err.value)


def test_knee_target_outside_the_rom_is_rejected():
    with pytest.raises(ConfigError) as err:
        problems.k1(knee_target_deg=-10.0)
    msg = str(err.value)
    assert "knee_flexion" in msg and "below" in msg
    assert "0.00 deg" in msg  # the bound


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"N": 0}, "N"), ({"N": 2.5}, "N"), ({"N": True}, "N"), ({"dt": -1.0}, "dt"),
     ({"dt": 0.0}, "dt"), ({"dt": math.nan}, "dt"), ({"Wq": -1.0}, "Wq"),
     ({"S": math.inf}, "S"), ({"terminal_factor": -0.5}, "terminal_factor")],
)
def test_invalid_settings_raise_config_error(kwargs, field):
    with pytest.raises(ConfigError, match=rf"\b{field}\b"):
        problems.k1(**kwargs)


@pytest.mark.parametrize(("kwargs", "field"), [({"dt": -1.0}, "dt"), ({"N": 0}, "N")])
def test_invalid_l5_settings_raise_config_error(kwargs, field):
    with pytest.raises(ConfigError, match=rf"\b{field}\b"):
        problems.l5(**kwargs)


def test_settings_classes_validate_directly():
    with pytest.raises(ConfigError, match="N must be an integer >= 1, got 0"):
        ControllerSettings(N=0)
    assert ControllerSettings(Wv=0.0).Wv == 0.0  # zero weights are allowed




# -- electrodes -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quadriceps_only() -> Subject:
    return Subject(electrodes=("knee_extensors",))


def test_k1_with_quadriceps_electrodes_only(quadriceps_only):
    p = problems.k1(quadriceps_only)
    assert p.model.stimulated == ("knee_extensors",)
    assert (p.model.nu, p.model.nx) == (1, 3)
    np.testing.assert_array_equal(p.u_max, [1.0])


def test_l5_with_quadriceps_electrodes_only(quadriceps_only):
    p = problems.l5(quadriceps_only)
    assert p.model.stimulated == ("knee_extensors",)
    assert (p.model.nu, p.model.nx) == (1, 11)
    assert p.model.free_joints == JOINT_NAMES


def test_k1_without_knee_electrodes_is_rejected():
    ankle = Subject(electrodes=("ankle_dorsiflexors", "ankle_plantarflexors"))
    with pytest.raises(ConfigError) as err:
        problems.k1(ankle)
    msg = str(err.value)
    assert "ankle_dorsiflexors" in msg and "knee_extensors" in msg
    assert "no group left" in msg
    assert problems.l5(ankle).model.nu == 2
