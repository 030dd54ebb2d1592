"""problems.chain: the locked models between K1 (knee only) and L5 (all five joints)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.models.muscle import muscle_group
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp import problems
from emsmpc.ocp.problems import SCALING_CHAIN, Problem

RNG_SEED = 3


@pytest.fixture(scope="module")
def chains() -> dict[int, Problem]:
    """The model-size series "L1" ... "L5" of SCALING_CHAIN, keyed by joint count."""
    return {len(js): problems.chain(js) for js in SCALING_CHAIN}


def _arr(v) -> np.ndarray:
    return np.array(v, dtype=float).ravel()


def _random_points(problem: Problem, count: int, seed: int = RNG_SEED):
    """(x, u, p) triples: q uniform in the RoM, qd ~ N(0, 1) rad/s, activations and u
    uniform in [0, 1], p (strength change, disturbance torque, volitional activation)
    small and random."""
    m = problem.model
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        q = rng.uniform(m.q_min, m.q_max)
        x = m.state(q, rng.normal(0.0, 1.0, m.nq), rng.uniform(0.0, 1.0, m.n_stim))
        u = rng.uniform(0.0, 1.0, m.nu)
        p = np.concatenate([rng.uniform(-0.3, 0.1, m.n_stim), rng.normal(0.0, 2.0, m.nq),
                            rng.uniform(0.0, 0.2, m.n_stim)])
        out.append((x, u, p))
    return out


def test_scaling_chain_grows_one_joint_at_a_time():
    assert [len(js) for js in SCALING_CHAIN] == [1, 2, 3, 4, 5]
    for small, big in itertools.pairwise(SCALING_CHAIN):
        assert set(small) < set(big)
    assert SCALING_CHAIN[0] == ("knee_flexion",) and SCALING_CHAIN[-1] == JOINT_NAMES


def test_dimensions_grow_as_expected(chains):
    for n, pr in chains.items():
        m = pr.model
        assert pr.name == f"L{n}"
        assert (m.nq, m.nx, m.nu) == (n, 4 * n, 2 * n)
        assert m.free_joints == SCALING_CHAIN[n - 1]
        assert pr.x0.shape == (m.nx,) and pr.q_min.shape == (n,) and pr.u_max.shape == (2 * n,)
        # Both groups of every free joint, none on a locked one.
        assert {JOINT_NAMES[muscle_group(g).joint] for g in m.stimulated} == set(m.free_joints)
        assert set(m.locked) == set(JOINT_NAMES) - set(m.free_joints)
    nx = [chains[n].model.nx for n in sorted(chains)]
    assert nx == sorted(set(nx))


def test_locked_joints_sit_at_the_seated_pose(chains):
    for pr in chains.values():
        for j, angle in pr.model.locked.items():
            seated = problems.SEATED_POSE_DEG[JOINT_NAMES.index(j)]
            assert math.degrees(angle) == pytest.approx(seated, abs=1e-12)
        free_idx = [JOINT_NAMES.index(j) for j in pr.model.free_joints]
        np.testing.assert_allclose(
            np.degrees(pr.x0[: pr.model.nq]), np.asarray(problems.SEATED_POSE_DEG)[free_idx],
            atol=1e-12,
        )


def test_five_joint_chain_is_l5(chains, l5):
    c5 = chains[5]
    assert c5.name == "L5"
    m5, ml = c5.model, l5.model
    assert (m5.x_names, m5.u_names, m5.p_names) == (ml.x_names, ml.u_names, ml.p_names)
    assert m5.seat_plane_height == pytest.approx(ml.seat_plane_height, abs=1e-15)
    for x, u, p in _random_points(l5, 20):
        np.testing.assert_allclose(_arr(m5.ode(x, u, p)), _arr(ml.ode(x, u, p)),
                                   rtol=0, atol=1e-12)
    t = np.linspace(0.0, 23.0, 461)
    for a, b in zip(c5.reference(t), l5.reference(t), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c5.x0, l5.x0)
    np.testing.assert_array_equal(c5.q_min, l5.q_min)
    np.testing.assert_array_equal(c5.q_max, l5.q_max)
    assert c5.settings == l5.settings


def test_knee_chain_has_k1s_ode_but_the_l5_timeline(chains, k1):
    """The ODE is exactly comparable: the same locks (hip 0/0/90, ankle 0 deg), the same
    two knee groups and the same seat plane (K1's start pose is the seated pose). The
    references are not: K1 extends at once, the knee chain follows L5's timeline and
    holds 90 deg during the rotation segment (0 - 4.5 s)."""
    c1 = chains[1]
    m1, mk = c1.model, k1.model
    assert m1.locked == mk.locked and m1.stimulated == mk.stimulated
    assert m1.x_names == mk.x_names
    assert m1.seat_plane_height == pytest.approx(mk.seat_plane_height, abs=1e-15)
    for x, u, p in _random_points(k1, 20):
        np.testing.assert_allclose(_arr(m1.ode(x, u, p)), _arr(mk.ode(x, u, p)),
                                   rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c1.x0, k1.x0)
    q, _, _ = c1.reference(np.linspace(0.0, 4.5, 91))
    np.testing.assert_allclose(np.degrees(q), 90.0, atol=1e-12)
    assert math.degrees(c1.reference(7.5)[0][0]) == pytest.approx(30.0, abs=1e-9)
    assert math.degrees(c1.reference(6.0)[0][0]) == pytest.approx(60.0, abs=1e-9)
    assert math.degrees(k1.reference(2.0)[0][0]) == pytest.approx(30.0, abs=1e-9)


def test_reference_is_l5s_restricted_and_within_the_rom(chains, l5):
    t = np.linspace(0.0, 11.5, 2301)
    q5, qd5, _ = l5.reference(t)
    for pr in chains.values():
        idx = [JOINT_NAMES.index(j) for j in pr.model.free_joints]
        q, qd, _ = pr.reference(t)
        assert pr.reference.joint_names == pr.model.free_joints
        np.testing.assert_allclose(q, q5[:, idx], rtol=0, atol=1e-12)
        np.testing.assert_allclose(qd, qd5[:, idx], rtol=0, atol=1e-12)
        assert np.all(q >= pr.q_min - 1e-12) and np.all(q <= pr.q_max + 1e-12)
        pr.reference.check_within(pr.q_min, pr.q_max)


def test_joint_order_is_chain_order_whatever_the_input():
    pr = problems.chain(["ankle_dorsiflexion", "knee_flexion"])
    assert pr.model.free_joints == ("knee_flexion", "ankle_dorsiflexion")
    assert pr.reference.joint_names == pr.model.free_joints


def test_settings_pass_through_and_unknown_ones_are_refused():
    pr = problems.chain(SCALING_CHAIN[1], N=10, S=3.0)
    assert pr.N == 10 and pr.settings.S == 3.0
    with pytest.raises(ConfigError, match=r"unknown problem setting.*horizon.*allowed"):
        problems.chain(SCALING_CHAIN[1], horizon=10)


@pytest.mark.parametrize(
    ("free_joints", "match"),
    [
        (("knee",), "free_joints: 'knee' is not a joint"),
        (("knee_flexion", "toe"), "'toe' is not a joint"),
        ((), "free_joints must name at least one joint"),
        ([], "free_joints must name at least one joint"),
        (("knee_flexion", "knee_flexion"), "free_joints lists a joint twice"),
        ("knee_flexion", "free_joints must be a tuple of joint names"),
        (None, "free_joints must be a tuple of joint names"),
    ],
)
def test_bad_free_joints_raise_config_error(free_joints, match):
    with pytest.raises(ConfigError, match=match) as info:
        problems.chain(free_joints)
    assert "hip_rotation" in str(info.value) and "ankle_dorsiflexion" in str(info.value)


def test_moves_must_give_five_joint_poses():
    with pytest.raises(ConfigError, match="moves_deg"):
        problems.chain(("knee_flexion",), moves_deg=(((30.0,), 2.0, 0.0),))


def test_k1_and_l5_are_unchanged():
    assert problems.PROBLEMS == {"K1": problems.k1, "L5": problems.l5}
