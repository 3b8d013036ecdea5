"""``epimech figures [--only 3,4b,...] [--out DIR | --gallery] [--demos DIR] [--quick] [--np N] [--list]``:
regenerate the paper figures (into results/figures unless told; the committed gallery with --gallery)."""

from __future__ import annotations

import argparse
from pathlib import Path

from epimech.console import emit, error


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("figures", help="regenerate the paper figures (runs the demos)", description=__doc__)
    p.add_argument(
        "--only",
        default=None,
        metavar="IDS",
        help="comma-separated figure ids: panels (2c, S1), ranges (5b-f), figures (2); default: all",
    )
    p.add_argument("--out", type=Path, default=None, help="output directory (default: results/figures)")
    p.add_argument(
        "--gallery",
        action="store_true",
        help="regenerate the committed gallery: write into docs/figures (run from the checkout's root)",
    )
    p.add_argument(
        "--demos",
        type=Path,
        default=None,
        metavar="DIR",
        help="directory of the demo scripts (default: demos/ of the current directory)",
    )
    p.add_argument("--quick", action="store_true", help="coarse versions (each demo well under a minute)")
    p.add_argument(
        "--np", dest="nprocs", type=int, default=1, metavar="N", help="MPI ranks for the PDE-based demos (default 1)"
    )
    p.add_argument("--list", action="store_true", help="list the figures and whether their demo is available")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.gallery import figures as fg

    try:
        demos = fg.select(args.only)
        where = fg.demos_directory(args.demos)
        out = fg.output_directory(args.out, args.gallery)
    except fg.FigureError as e:
        error(e)
        return 2
    if args.nprocs < 1:
        error(f"--np {args.nprocs}: must be >= 1")
        return 2
    if args.list:
        for d in demos:
            state = "available" if fg.is_available(d, where) else "not available"
            emit(f"{d.key:6s} {state:14s} {'MPI ' if d.mpi else '    '}demos/{d.script}: {d.statement}")
        return 0
    if out.exists() and not out.is_dir():
        error(f"--out {out}: exists and is not a directory")
        return 2
    failed = 0
    for d in demos:
        if fg.is_available(d, where):
            ranks = f" (MPI, {args.nprocs} ranks)" if d.mpi and args.nprocs > 1 else ""
            emit(f"[{d.key}] demos/{d.script}{ranks} ...")
        r = fg.run_demo(d, out, quick=args.quick, nprocs=args.nprocs, directory=where)
        if r.status == "ok":
            emit(f"[{d.key}] ok in {r.seconds:.1f} s: {', '.join(r.written) or '(no new files)'}")
        elif r.status == "not available":
            emit(f"[{d.key}] not available ({d.owner}): {r.detail}")
        else:
            failed += 1
            emit(f"[{d.key}] FAILED ({r.detail}) after {r.seconds:.1f} s; log: {r.log}")
            tail = r.log.read_text().splitlines()[-15:] if r.log and r.log.is_file() else []
            for line in tail:
                emit(f"    | {line}", err=True)
    ok = sum(1 for d in demos if fg.is_available(d, where)) - failed
    emit(
        f"epimech figures: {ok} ok, {failed} failed, "
        f"{sum(1 for d in demos if not fg.is_available(d, where))} not available; output in {out}"
    )
    return 1 if failed else 0
