"""Command-line commands (one module each, see :mod:`epimech.cli`)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from epimech.console import emit, error


def add_set_option(p: argparse.ArgumentParser, metavar: str = "SECTION.KEY=VALUE") -> None:
    """The repeatable ``--set section.key=value`` scene override (values in TOML syntax)."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar=metavar,
        help="override a scene key (TOML value syntax), repeatable",
    )


def run_reporting(action: Callable[[], Path], done: str) -> int:
    """Run ``action`` (collective); print ``done`` with its output path on rank 0, or the
    :class:`~epimech.errors.EpimechError` it raised as one line on stderr (exit status 2)."""
    from epimech.errors import EpimechError
    from epimech.run.output.checkpoint import RunInterrupted

    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    try:
        out = action()
    except RunInterrupted as e:  # SIGTERM/SIGINT: a checkpoint was written; 128 + SIGTERM
        if comm.rank == 0:
            emit(f"epimech: {e}", err=True)
        return 143
    except EpimechError as e:
        if comm.rank == 0:
            error(e)
        return 2
    if comm.rank == 0:
        emit(f"epimech: {done} {out}")
    return 0
