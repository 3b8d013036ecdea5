"""Shared test fixtures.

The 2-rank pass (`make test-mpi`) runs pytest on both ranks; rank 1's report goes to
build/pytest-rank1.log (shown if the pass fails), so the console has one report.
"""

from __future__ import annotations

import faulthandler
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx/mpi4py bindings)

from mpi4py import MPI

os.environ.setdefault("OMP_NUM_THREADS", "1")

#: Seconds a test may take under mpiexec before its rank is stopped (the longest takes ~20 s).
MPI_TEST_TIMEOUT = 600.0


REAL_STDERR = pytest.StashKey[int]()


def pytest_configure(config: pytest.Config) -> None:
    config.stash[REAL_STDERR] = os.dup(2)  # before the tests' output is captured


@pytest.fixture(autouse=True)
def _stop_a_hung_rank(request: pytest.FixtureRequest) -> Iterator[None]:
    """Under mpiexec, a rank waiting in a collective that another rank never reaches does not return
    to Python, so pytest-timeout's signal cannot stop it: a C-level watchdog prints every thread's
    stack and exits the process, and mpiexec ends the other ranks (a failed pass, not a hung one)."""
    if MPI.COMM_WORLD.size == 1:
        yield
        return
    faulthandler.dump_traceback_later(MPI_TEST_TIMEOUT, exit=True, file=request.config.stash[REAL_STDERR])
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


@pytest.fixture
def shared_tmp(tmp_path: Path) -> Path:
    """A temporary directory that every MPI rank sees (rank 0's)."""
    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))


@pytest.fixture
def comm() -> MPI.Comm:
    return MPI.COMM_WORLD
