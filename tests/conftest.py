"""Shared test fixtures.

The 2-rank pass (`make test-mpi`) runs pytest on both ranks; rank 1's report goes to
build/pytest-rank1.log (shown if the pass fails), so the console has one report.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx/mpi4py bindings)

from mpi4py import MPI

os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture
def shared_tmp(tmp_path: Path) -> Path:
    """A temporary directory that every MPI rank sees (rank 0's)."""
    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))


@pytest.fixture
def comm() -> MPI.Comm:
    return MPI.COMM_WORLD
