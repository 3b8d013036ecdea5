"""``epimech fit FIT.toml [--out DIR] [--force] [--no-profiles]``: fit scene parameters to measured curves.

The fit file names a scene, overrides, a CSV of measured curves (column t, one per observable,
optional sigma_<observable>) and the scene keys to fit with their bounds; see docs/experiments.md.
Writes DIR/fit.json (parameters, standard errors, correlation, identifiability), DIR/fit.csv,
DIR/fit.png, DIR/profiles.png and DIR/run (the run at the optimum). A 2D scene
(solver.kind = "fem") runs each evaluation on all MPI ranks.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from epimech.commands import run_reporting
from epimech.console import emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fit",
        help="fit scene parameters to measured curves (least squares, profile likelihood)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("fit", type=Path, help="fit TOML file ([fit] scene, set, data, observables; [fit.parameters])")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: results/<fit>-fit)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.add_argument("--no-profiles", action="store_true", help="skip the profile likelihood (identifiability)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.errors import EpimechError
    from epimech.experiments.fit_report import run_fit

    from mpi4py import MPI

    def action() -> Path:
        out = args.out or Path("results") / f"{args.fit.stem}-fit"
        summary = run_fit(args.fit, out, comm=MPI.COMM_WORLD, force=args.force, identify=not args.no_profiles)
        if MPI.COMM_WORLD.rank == 0:
            for key, value in summary["parameters"].items():
                se = summary["standard_errors"][key]
                why = summary["not_identifiable"].get(key)
                error = f" +- {se:.2g}" if se is not None else ""
                emit(f"epimech: {key} = {value:.6g}{error}" + (f"  (not identifiable: {why})" if why else ""))
            if not summary["weights"].get("converged", True):
                fits = summary["weights"]["fits"]
                emit(f"epimech: the estimated sigmas did not reach a fixed point in {fits} fits (fit.json: weights)")
            emit(f"epimech: fit {summary['status']}; {summary['evaluations']} runs in all (fit and profiles)")
        if summary["status"] != "converged":
            raise EpimechError(f"the fit failed: {summary['message']} (see {out / 'fit.json'})")
        return out

    return run_reporting(action, "fit written to")
