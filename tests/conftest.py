"""Shared fixtures: the reference leg in each posture, built once per session."""

from __future__ import annotations

import numpy as np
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


def random_states(leg: LowerLimb, count: int, seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    """(q, qd, qdd) triples: q uniform in the RoM, qd ~ N(0, 2 rad/s), qdd ~ N(0, 10 rad/s^2)."""
    rng = np.random.default_rng(seed)
    return [
        (
            rng.uniform(leg.q_min, leg.q_max),
            rng.normal(0.0, 2.0, leg.n),
            rng.normal(0.0, 10.0, leg.n),
        )
        for _ in range(count)
    ]


def as_array(value: object) -> np.ndarray:
    """A CasADi DM (or anything array-like) as a float ndarray, keeping 2-D shapes."""
    arr = np.array(value, dtype=float)
    return arr.ravel() if arr.ndim == 2 and 1 in arr.shape else arr
