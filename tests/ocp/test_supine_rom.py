"""The range of motion bounds anatomical angles in every posture: a supine hip abduction.

Lying on the back, the leg straight, hip abduction moves the leg outward across the
table. The exercise here asks for 30 deg of abduction while the problem's bound allows
only 20: the offline optimum moves the leg outward until the bound binds, holds it
there, and the knee has then moved laterally by l1 sin(20 deg), in the table's plane.
With the seed paper's hip order, the coordinate called abduction spins the straight
thigh about its own axis at q = 0, so the same bound would have held a spin, and the
knee would not have moved sideways at all (checked below on the paper's chain).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import emsmpc as em
from emsmpc.models.chain import paper_leg5_chain

DEG = math.pi / 180.0
BOUND_DEG = 20.0
UP, RIGHT, FORWARD = 0, 1, 2  # axes of {0}; supine, z0 (anterior) points up


@pytest.fixture(scope="module")
def supine_abduction():
    problem = em.problems.chain(
        ("hip_abduction",), posture="supine",
        moves_deg=(((0.0, 30.0, 0.0, 0.0, 0.0), 1.0, 1.0), ((0.0, 0.0, 0.0, 0.0, 0.0), 1.0, 0.0)),
    )
    q_max = problem.q_max.copy()
    q_max[0] = BOUND_DEG * DEG  # the bound binds before the reference's 30 deg
    problem = replace(problem, q_max=q_max)
    return problem, em.optimize(problem, duration=2.0)


def test_the_abduction_bound_binds_on_abduction_lying_supine(supine_abduction):
    problem, sol = supine_abduction
    assert sol.success, sol.status
    q_deg = np.degrees(sol.q[:, 0])
    ref_deg = np.degrees(sol.q_ref[:, 0])
    assert ref_deg.max() == pytest.approx(30.0, abs=1e-6)  # the exercise asks for more
    assert q_deg.max() <= BOUND_DEG + 1e-3  # never past the bound
    at_bound = q_deg > BOUND_DEG - 0.1
    hold = (sol.t >= 1.0) & (sol.t <= 2.0)
    assert np.all(at_bound[hold])  # and held there while the reference is beyond it
    # the motion bounded is an abduction: the knee moves laterally in the table's plane
    leg = problem.model.limb
    knee = leg.point_position("knee")
    q_full = np.zeros(5)
    q_full[1] = sol.q[hold, 0].max()
    rest, out = np.asarray(knee(np.zeros(5))).ravel(), np.asarray(knee(q_full)).ravel()
    l1 = leg.segments["thigh"].length
    assert out[RIGHT] - rest[RIGHT] == pytest.approx(l1 * math.sin(BOUND_DEG * DEG), rel=1e-3)
    assert out[FORWARD] - rest[FORWARD] == pytest.approx(0.0, abs=1e-12)  # stays on the table
    # the abductors did it: gravity does not resist abduction lying supine
    assert np.abs(np.asarray(leg.gravity_torque(q_full)).ravel()[1]) < 1e-9


def test_the_paper_order_would_have_bounded_a_spin():
    """With the paper's Table 2 order, 20 deg of its 'abduction' at q = 0 spins the thigh:
    the knee does not move, the foot turns. The bound would not have limited abduction."""
    sub = em.Subject()
    paper = em.LowerLimb(sub, posture="supine",
                         chain=paper_leg5_chain(sub.segments(), sub.hip_half_width_m))
    q = np.zeros(5)
    q[paper.joint_names.index("hip_abduction")] = BOUND_DEG * DEG
    knee = paper.point_position("knee")
    moved = np.asarray(knee(q)).ravel() - np.asarray(knee(np.zeros(5))).ravel()
    assert np.abs(moved).max() < 1e-12
    toe = paper.point_position("toe")
    assert abs(float((np.asarray(toe(q)) - np.asarray(toe(np.zeros(5))))[RIGHT])) > 0.05


def test_a_supine_problem_needs_its_own_moves():
    with pytest.raises(em.ConfigError, match="moves_deg must be given for a supine problem"):
        em.problems.chain(("hip_abduction",), posture="supine")
