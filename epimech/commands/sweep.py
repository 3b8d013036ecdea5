"""``epimech sweep SWEEP.toml [--out DIR] [--force]``: run a parameter grid of a scene as an MPI batch."""

from __future__ import annotations

import argparse
from pathlib import Path

from epimech.commands import run_reporting


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run a parameter sweep of a scene (MPI batch)", description=__doc__)
    p.add_argument("sweep", type=Path, help="sweep TOML file ([sweep] scene, set, ranks_per_point; [grid])")
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: results/<sweep>-<date-time>); must not exist"
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.run.output import default_directory
    from epimech.run.sweep import load_sweep, run_sweep

    from mpi4py import MPI

    def action() -> Path:
        comm = MPI.COMM_WORLD
        sweep = load_sweep(args.sweep)
        out = Path(args.out or comm.bcast(default_directory(sweep.name) if comm.rank == 0 else None, root=0))
        run_sweep(sweep, out, comm, force=args.force, progress=not args.no_progress)
        return out

    return run_reporting(action, "sweep written to")
