"""``epimech run SCENE.toml [--out DIR] [--set section.key=value ...] [--force]``."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import run_reporting


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a scene", description=__doc__)
    p.add_argument("scene", type=Path, help="scene TOML file")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default: results/<scene>-<date-time>); must not exist")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scene key (TOML value syntax), repeatable")
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mpi4py import MPI

    from ..runner import run_scene

    return run_reporting(lambda: run_scene(args.scene, args.overrides, args.out, force=args.force,
                                           progress=not args.no_progress, comm=MPI.COMM_WORLD).out,
                         "output written to")
