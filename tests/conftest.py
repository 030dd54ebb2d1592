"""Shared fixtures: the reference leg in each posture, built once per session."""

from __future__ import annotations

import importlib.util
import types

import pytest
from helpers import cores_to_ourselves

from emsmpc.models import LowerLimb, Subject
from emsmpc.ocp import problems


@pytest.fixture
def cores(tmp_path_factory: pytest.TempPathFactory):
    """The test has the machine's cores to itself among the tests that ask for them
    (:func:`helpers.cores_to_ourselves`): the real-time tests, the Dask tests and the
    tests that compile an L5 C step (gcc on 1.3 MB of generated C, up to a minute)."""
    with cores_to_ourselves(tmp_path_factory):
        yield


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


@pytest.fixture(scope="session")
def oracle() -> types.ModuleType:
    """``opensim_oracle`` (OpenSim's tools in a child process), or a skip naming why not:
    opensim is an optional extra (CI installs it with the dev extra)."""
    if importlib.util.find_spec("opensim") is None:
        pytest.skip("opensim is not installed (pip install -e '.[opensim]')")
    import opensim_oracle

    problem = opensim_oracle.opensim_problem()
    if problem:
        pytest.skip(problem)
    return opensim_oracle
