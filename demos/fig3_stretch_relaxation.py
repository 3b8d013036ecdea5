"""Paper Fig. 3b: cell elongation c(t) during and after a uniaxial stretch, for five stretch rates.

The 2D finite-element runs of demos/scenes/stretch_relaxation.toml (lambda tau_r = 5, 1, 0.5, 0.2,
0.1, a = 5) against the reduced equation Eq. 18 (as derived in docs/model.md). Time in units
of tau_r = eta1 / (2 Gamma(0)).

    python demos/fig3_stretch_relaxation.py [--out DIR] [--quick]        (also under mpirun)
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from epimech.analysis.closed_forms import stretch_c
from epimech.physics.parameters import relaxation_time
from epimech.run.fem.simulation import Simulation
from epimech.scene.schema import load_scene

import dolfinx_solver  # noqa: F401

from mpi4py import MPI

SCENE = Path(__file__).resolve().parent / "scenes" / "stretch_relaxation.toml"
RATES = (5.0, 1.0, 0.5, 0.2, 0.1)


def run_rate(rate: float, quick: bool, work: Path, comm: MPI.Comm) -> dict:
    ratio = 5.0
    t_end = math.log(ratio) / rate + 5.0
    overrides = [
        f"loading.rate={rate}",
        f"time.t_end={t_end}",
        "output.interval=0",
        f"time.dt={0.05 if quick else 0.01}",
    ]
    if quick:
        overrides += ["geometry.nx=2", "geometry.ny=2"]
    scene = load_scene(SCENE, overrides)
    with Simulation(scene, comm) as sim:
        summary = sim.run(work / f"rate-{rate:g}", progress=False)
    import h5py

    data = None
    if comm.rank == 0:
        with h5py.File(summary.out / "series.h5") as f:
            t, c = f["t"][...], f["c"][...]
        p = {k: getattr(scene.model, k) for k in ("gamma0", "kappa0", "M0", "nu1", "eta1")}
        ref = stretch_c(t, p, rate, ratio)
        data = {
            "rate": rate,
            "tau_r": relaxation_time(p),
            "t": t.tolist(),
            "c_pde": c.tolist(),
            "c_reduced": ref.tolist(),
            "max_abs_error": float(np.max(np.abs(c - ref))),
            "t_stop": math.log(ratio) / rate,
            "dofs": summary.info["dofs"],
            "time_per_step": summary.info["time_per_step"],
        }
    return comm.bcast(data, root=0)


def plot(results: list[dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, len(results)))
    for r, col in zip(results, colors, strict=True):
        t, c, ref = np.array(r["t"]), np.array(r["c_pde"]), np.array(r["c_reduced"])
        stretch = t <= r["t_stop"]
        ax.plot(t[stretch], ref[stretch], "--", color=col, lw=1.4)
        ax.plot(t[~stretch], ref[~stretch], "-", color=col, lw=1.4, label=rf"$\lambda\tau_r$ = {r['rate']:g}")
        step = max(1, len(t) // 40)
        ax.plot(t[::step], c[::step], "o", ms=3.5, mfc="none", color=col)
    ax.set_xlim(0, 20)
    ax.set_ylim(bottom=0)
    ax.set_xlabel(r"$t / \tau_r$")
    ax.set_ylabel(r"cell elongation $c$")
    ax.set_title(
        "Stretch to a = 5 (dashed), then relaxation (solid): Eq. 18;\nsymbols: 2D finite elements (area mean)",
        fontsize=9,
    )
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> list[Path]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", type=Path, default=Path("results") / "figures", help="output directory (default: results/figures)"
    )
    ap.add_argument("--quick", action="store_true", help="coarse dt and mesh (seconds)")
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(comm.bcast(tmp if comm.rank == 0 else None, root=0))
        results = [run_rate(r, args.quick, work, comm) for r in RATES]
    paths = [args.out / "fig3_stretch_relaxation.png", args.out / "fig3_stretch_relaxation.json"]
    if comm.rank == 0:
        plot(results, paths[0])
        paths[1].write_text(json.dumps({"figure": "3b", "quick": args.quick, "runs": results}))
        for r in results:
            print(f"lambda tau_r = {r['rate']:>4g}: max |c_PDE - c_Eq.18| = {r['max_abs_error']:.2e}")
        print(f"wrote {paths[0]}")
    return paths


if __name__ == "__main__":
    main()
