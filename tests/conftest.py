"""Fixtures shared by the tests: the built FMU and its extracted files, and ``procs``
(flypend's commands as child processes, tests/support/processes.py)."""

from pathlib import Path

import pytest
from fmpy import extract
from processes import procs  # noqa: F401 - the fixture, to every test (tests/support/)

from flypend.fmu import build


@pytest.fixture(scope="module")
def fmu_path() -> Path:
    """The project's FMU, built from fmu/ (cached by a hash of its sources)."""
    return build.build_fmu()


@pytest.fixture(scope="module")
def unzipped(fmu_path, tmp_path_factory) -> Path:
    """The FMU extracted into a fresh directory of each test module."""
    d = tmp_path_factory.mktemp("fmu")
    extract(str(fmu_path), str(d))
    return d
