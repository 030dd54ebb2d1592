"""Anatomical meaning of each joint sign and of frame {0} (docs/problems.md)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import as_array

SEATED_DEG = np.array([90.0, 0.0, 0.0, 90.0, 0.0])
UP, RIGHT, FORWARD = 0, 1, 2  # axes of {0}: x0 up the trunk, y0 right, z0 anterior


def position(leg, frame, q):
    return as_array(leg.point_position(frame)(q))


def moved(leg, frame, joint, step_deg=2.0, base_deg=SEATED_DEG):
    """Displacement (m) of a frame origin when one joint increases from the seated pose."""
    q0 = np.radians(base_deg)
    q1 = q0.copy()
    q1[leg.joint_names.index(joint)] += np.radians(step_deg)
    return position(leg, frame, q1) - position(leg, frame, q0)


def test_hip_centre_is_on_the_right(leg):
    hip = position(leg, "hip", np.radians(SEATED_DEG))
    assert hip[RIGHT] == pytest.approx(leg.subject.hip_half_width_m, abs=1e-12)
    assert hip[UP] == pytest.approx(0.0, abs=1e-12)


def test_hip_flexion_lifts_the_knee(leg):
    d = moved(leg, "knee", "hip_flexion")
    assert d[UP] > 1e-3  # m, for a 2 deg step
    assert abs(d[RIGHT]) < 1e-12


def test_abduction_moves_the_knee_laterally(leg):
    d = moved(leg, "knee", "hip_abduction")
    assert d[RIGHT] > 1e-3  # +y0 points away from the midline for this right leg
    assert abs(d[UP]) < 1e-12


def test_knee_flexion_moves_the_ankle_back_under_the_seat(leg):
    d = moved(leg, "ankle", "knee_flexion")
    assert d[FORWARD] < -1e-3
    assert abs(d[RIGHT]) < 1e-12


def test_dorsiflexion_lifts_the_toes(leg):
    d = moved(leg, "toe", "ankle_dorsiflexion")
    assert d[UP] > 1e-3


def test_internal_rotation_swings_the_hanging_foot_laterally(leg):
    # Seated with the knee at 90 deg, internal hip rotation turns the foot outwards.
    d = moved(leg, "ankle", "hip_rotation")
    assert d[RIGHT] > 1e-3
    # external rotation (the L5 exercise's first move) swings it medially
    assert moved(leg, "ankle", "hip_rotation", step_deg=-2.0)[RIGHT] < -1e-3


def test_seated_pose_geometry(leg):
    """Thigh forward and horizontal, shank hanging, foot forward."""
    q = np.radians(SEATED_DEG)
    l1, l2, l3 = (leg.segments[s].length for s in ("thigh", "shank", "foot"))
    hip, knee = position(leg, "hip", q), position(leg, "knee", q)
    ankle, toe = position(leg, "ankle", q), position(leg, "toe", q)
    np.testing.assert_allclose(knee - hip, [0, 0, l1], atol=1e-12)
    np.testing.assert_allclose(ankle - knee, [-l2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(toe - ankle, [0, 0, l3], atol=1e-12)


def test_straight_leg_at_zero(leg):
    """At q = 0 the leg hangs straight down along -x0 and the foot points forward."""
    q = np.zeros(5)
    l1, l2, l3 = (leg.segments[s].length for s in ("thigh", "shank", "foot"))
    hip, knee = position(leg, "hip", q), position(leg, "knee", q)
    ankle, toe = position(leg, "ankle", q), position(leg, "toe", q)
    np.testing.assert_allclose(knee - hip, [-l1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(ankle - hip, [-(l1 + l2), 0, 0], atol=1e-12)
    np.testing.assert_allclose(toe - ankle, [0, 0, l3], atol=1e-12)


def test_seated_and_standing_gravity_point_down_the_trunk(leg_any_posture):
    g = leg_any_posture.gravity
    expected = {"seated": [-9.81, 0, 0], "standing": [-9.81, 0, 0], "supine": [0, 0, -9.81]}
    np.testing.assert_allclose(g, expected[leg_any_posture.posture.value])


def test_rotation_and_abduction_together_keep_the_seated_thigh_level(leg):
    """ISB order: seated, abduction turns the thigh about the vertical and rotation about
    its own axis, so together they keep it level on the seat (the paper's order, with the
    rotation axis fixed in the pelvis, drove it ~20 mm into the seat)."""
    q = np.radians([90.0, 20.0, -10.0, 90.0, 0.0])
    for qq in (q, q * [1, 1, -1, 1, 1]):
        hip, knee = position(leg, "hip", qq), position(leg, "knee", qq)
        assert knee[UP] - hip[UP] == pytest.approx(0.0, abs=1e-12)


def test_paper_order_tilts_the_thigh_into_the_seat():
    """The seed's Table 2 order (kept for comparison): -10 deg rotation with 20 deg
    abduction lowers the thigh ~20 mm at the distal seat contact, +10 deg lifts it."""
    import emsmpc as em

    sub = em.Subject()
    paper = em.LowerLimb(sub, chain=em.models.paper_leg5_chain(sub.segments(),
                                                               sub.hip_half_width_m))
    q = np.radians([-10.0, 20.0, 90.0, 90.0, 0.0])  # paper order: rotation, abduction, flexion

    def contact_drop(q):  # the distal seat contact point, 80 % of the way to the knee
        hip, knee = position(paper, "hip", q), position(paper, "knee", q)
        return 0.8 * (knee[UP] - hip[UP])

    assert -0.025 < contact_drop(q) < -0.015
    q[0] = -q[0]
    assert contact_drop(q) > 0.015
