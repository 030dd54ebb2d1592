"""LowerLimb assembles the subject into the chain: overrides and limits reach the Functions."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import as_array

from emsmpc.errors import ModelError
from emsmpc.models import JOINT_NAMES, LowerLimb, Subject


def test_joint_names_and_default_limits(leg):
    assert leg.joint_names == JOINT_NAMES
    np.testing.assert_allclose(np.degrees(leg.q_min), [-30, -20, -50, 0, -40])
    np.testing.assert_allclose(np.degrees(leg.q_max), [100, 40, 40, 150, 20])


def test_subject_range_of_motion_replaces_the_default():
    subject = Subject(range_of_motion={"knee_flexion": (0.0, np.radians(120.0))})
    leg = LowerLimb(subject)
    assert np.degrees(leg.q_max[3]) == pytest.approx(120.0)
    assert np.degrees(leg.q_max[0]) == pytest.approx(100.0)  # hip flexion keeps its default


def test_segment_override_reaches_the_mass_matrix():
    """Doubling the shank mass (COM and radii unchanged) doubles its share of D_knee,knee."""
    base = LowerLimb(Subject())
    shank = base.segments["shank"]
    heavy = LowerLimb(Subject(segment_overrides={"shank": {"mass": 2 * shank.mass}}))
    q = np.radians([90, 0, 0, 90, 0])
    foot_only = LowerLimb(Subject(segment_overrides={"shank": {"mass": 1e-9}}))
    d_base = as_array(base.mass_matrix(q))[3, 3]
    d_foot = as_array(foot_only.mass_matrix(q))[3, 3]
    d_heavy = as_array(heavy.mass_matrix(q))[3, 3]
    # the shank's share: m (c^2 + r_trans^2 L^2) about the knee
    expected_share = shank.mass * shank.com**2 + shank.inertia[2]
    assert d_base - d_foot == pytest.approx(expected_share, rel=1e-6)
    assert d_heavy - d_foot == pytest.approx(2 * expected_share, rel=1e-6)


def test_bad_options_are_clear_errors():
    with pytest.raises(ModelError, match=r"posture must be one of \['seated', 'standing'"):
        LowerLimb(posture="prone")
    with pytest.raises(ModelError, match="solve_method must be one of"):
        LowerLimb(solve_method="cholesky")
    with pytest.raises(ModelError, match="bias_method must be one of"):
        LowerLimb(bias_method="abc")
