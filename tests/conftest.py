"""Shared fixtures: the reference leg in each posture, built once per session."""

from __future__ import annotations

import pytest

from emsmpc.models import LowerLimb, Subject
from emsmpc.ocp import problems


@pytest.fixture(scope="session")
def leg() -> LowerLimb:
    """The 75 kg, 1.75 m male reference subject, seated."""
    return LowerLimb(Subject(), posture="seated")


@pytest.fixture(scope="session", params=["seated", "standing", "supine"])
def leg_any_posture(request: pytest.FixtureRequest) -> LowerLimb:
    return LowerLimb(Subject(), posture=request.param)


@pytest.fixture(scope="session")
def k1() -> problems.Problem:
    """Reference problem K1 (inert: tests derive variants with dataclasses.replace)."""
    return problems.k1()


@pytest.fixture(scope="session")
def l5() -> problems.Problem:
    """Reference problem L5."""
    return problems.l5()
