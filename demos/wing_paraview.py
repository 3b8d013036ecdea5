"""The README's ParaView view of the wing: demos/scenes/wing.toml run to the end of the hinge
contraction (t = 1), then the run's own ParaView script rendered off-screen.

    mpiexec -n 2 .venv/bin/python demos/wing_paraview.py [--out results/wing-paraview] [--figures DIR]

Rank 0 runs ``pvbatch OUT/view.py --png FIGURES/wing_paraview.png --time 1`` (without a display,
under ``xvfb-run`` on a free one: :mod:`epimech.run.paraview.offscreen`; ParaView from Debian's ``paraview``
package or any ParaView >= 5.10).
``--figures docs/figures`` regenerates the README's screenshot.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from epimech.run.fem.simulation import Simulation
from epimech.run.paraview.offscreen import run_offscreen
from epimech.scene.schema import load_scene

from mpi4py import MPI

HERE = Path(__file__).resolve().parent
SHOWN = 1.0  # the end of the hinge contraction: the blade most stretched


def render(run: Path, png: Path, size: str = "1600x700") -> None:
    """``pvbatch run/view.py`` off-screen into ``png``."""
    pvbatch = shutil.which("pvbatch")
    if pvbatch is None:
        raise SystemExit("wing_paraview: pvbatch not found (install ParaView, e.g. apt-get install paraview)")
    cmd = [pvbatch, str(run / "view.py"), "--png", str(png), "--time", str(SHOWN), "--size", size]
    r = run_offscreen(cmd)
    if r.returncode != 0:
        raise SystemExit(f"wing_paraview: pvbatch failed (exit {r.returncode}):\n{r.stderr}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results") / "wing-paraview", help="run directory")
    ap.add_argument("--figures", type=Path, default=None, help="where wing_paraview.png goes (default: the run)")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    scene = load_scene(HERE / "scenes" / "wing.toml", (f"time.t_end={SHOWN}", "output.interval=5"))
    with Simulation(scene, comm) as sim:  # the collective teardown before rank 0 works alone
        sim.run(args.out, force=args.force, progress=False)
    if comm.rank == 0:
        figures = args.figures or args.out
        figures.mkdir(parents=True, exist_ok=True)
        render(args.out, figures / "wing_paraview.png")
        print(f"wing_paraview: {figures / 'wing_paraview.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
