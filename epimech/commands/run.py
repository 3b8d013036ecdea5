"""``epimech run SCENE.toml [--out DIR] [--set section.key=value ...] [--force]``, or
``epimech run --restart DIR [--set time.t_end=...]`` to continue a run from its checkpoint.

Exit status: 0 completed, 2 an error (bad input or a named run failure), 143 stopped by SIGTERM or
SIGINT after writing a checkpoint (resume with --restart).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from epimech.commands import add_set_option, run_reporting


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a scene", description=__doc__)
    p.add_argument("scene", type=Path, nargs="?", help="scene TOML file (not with --restart)")
    p.add_argument(
        "--restart",
        type=Path,
        default=None,
        metavar="DIR",
        help="continue the run in DIR from its checkpoint (same directory; the scene stored there)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: results/<scene>-<date-time>); must not exist"
    )
    add_set_option(p)
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.errors import EpimechError
    from epimech.run.runner import restart_run, run_scene

    from mpi4py import MPI

    comm = MPI.COMM_WORLD

    def action() -> Any:
        if (args.restart is None) == (args.scene is None):
            raise EpimechError("give a scene file or --restart DIR (not both)")
        if args.restart is not None:
            if args.out is not None or args.force:
                raise EpimechError("--restart continues in its own directory: --out/--force do not apply")
            return restart_run(args.restart, args.overrides, progress=not args.no_progress, comm=comm).out
        return run_scene(
            args.scene, args.overrides, args.out, force=args.force, progress=not args.no_progress, comm=comm
        ).out

    return run_reporting(action, "output written to")
