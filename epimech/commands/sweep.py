"""``epimech sweep SWEEP.toml [--out DIR] [--force] | --resume DIR``: run the points of a scene (a grid,
a CSV point list or a Latin-hypercube sample) as an MPI batch; ``--resume DIR`` runs only the
points that DIR's table lacks or has failed, leaving the completed rows as they are."""

from __future__ import annotations

import argparse
from pathlib import Path

from epimech.commands import run_reporting


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run a parameter sweep of a scene (MPI batch)", description=__doc__)
    p.add_argument("sweep", type=Path, help="sweep TOML file ([sweep] scene, set, ...; [grid], [points] or [sample])")
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default: results/<sweep>-<date-time>); must not exist"
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="DIR",
        help="continue the sweep in DIR (killed, or with failed points): run only its missing and failed points",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.run.collective import on_root
    from epimech.run.output.writers import default_directory
    from epimech.run.sweep.sweep import run_sweep
    from epimech.scene.sweep_file import SweepError, load_sweep

    from mpi4py import MPI

    def action() -> Path:
        comm = MPI.COMM_WORLD
        if args.resume is not None and (args.out is not None or args.force):
            raise SweepError("--resume DIR continues DIR: it takes no --out and no --force")
        sweep = on_root(comm, lambda: load_sweep(args.sweep))
        out = args.resume or args.out
        out = Path(out or comm.bcast(default_directory(sweep.name) if comm.rank == 0 else None, root=0))
        run_sweep(sweep, out, comm, force=args.force, progress=not args.no_progress, resume=args.resume is not None)
        return out

    return run_reporting(action, "sweep written to")
