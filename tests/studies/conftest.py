"""Fixtures of the study tests: the 2 x 2 x 2 check study, run once sequentially."""

from __future__ import annotations

import pytest
from study_helpers import CHECK_2X2X2, study_file

from emsmpc.studies import run_study


@pytest.fixture(scope="session")
def check_study(tmp_path_factory):
    return study_file(tmp_path_factory.mktemp("check"), CHECK_2X2X2)


@pytest.fixture(scope="session")
def check_sequential(check_study, tmp_path_factory):
    return run_study(check_study, tmp_path_factory.mktemp("seq"), engine="sequential")
