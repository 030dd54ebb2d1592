"""Fixtures of the sensing tests: one leg for the session."""

from __future__ import annotations

import pytest

from emsmpc.models import LowerLimb


@pytest.fixture(scope="session")
def limb() -> LowerLimb:
    return LowerLimb()
