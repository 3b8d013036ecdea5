"""epimech: continuum epithelial mechanics (Ishihara, Marcq & Sugimura 2017) on DOLFINx.

Each command lives in its own module exposing ``add_parser(subparsers)`` (which registers the
command and sets ``func``); this file lists them and, for the duration of a command, shows the
library's log on rank 0's stderr (the only place that configures logging handlers).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager

#: Modules that provide a command (``add_parser``), in the order of ``epimech --help``.
COMMAND_MODULES: tuple[str, ...] = (
    "epimech.commands.run",
    "epimech.commands.stability",
    "epimech.commands.figures",
    "epimech.commands.mesh",
    "epimech.commands.sweep",
    "epimech.commands.view",
    "epimech.commands.shapes",
    "epimech.commands.fit",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="epimech", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


@contextmanager
def console_log(level: int = logging.INFO) -> Iterator[None]:
    """The ``epimech`` loggers' records at ``level`` and above (other loggers': their own levels) on
    stderr as ``epimech: message``, on MPI rank 0 only; handlers and levels as before afterwards."""
    from mpi4py import MPI

    root, pkg = logging.getLogger(), logging.getLogger("epimech")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("epimech: %(message)s"))
    previous = pkg.level
    pkg.setLevel(level)
    if MPI.COMM_WORLD.rank == 0:
        root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        pkg.setLevel(previous)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with console_log():
        return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
