"""Pupal-wing morphogenesis demo: hinge contraction against an anchored distal margin (docs/wing.md).

    mpiexec -n 2 .venv/bin/python demos/wing_morphogenesis.py [--out results/wing] [--figures DIR] [--set k=v ...]

Runs demos/scenes/wing.toml, then (rank 0) measures the relaxation time of the blade's mean cell
elongation after the hinge stops and compares it with tau_r = eta1 / (2 Gamma(0)) (paper Eq. 21),
and draws maps of c (with bars along theta), sigma_xx and D_r,xx at a few times plus the time
series of the mean elongation per region (OUT/wing_*.png; ``--figures docs/figures`` regenerates
the README's gallery). Fields over time are in OUT/fields.xdmf, averages in OUT/series.h5
(regions/<name>/c, ...), the numbers in OUT/summary.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from epimech.discretisation.jit import expression
from epimech.physics.parameters import relaxation_time
from epimech.plotting import gather_cell_values, gather_triangles, plot_bars, plot_cells
from epimech.run.fem.simulation import Simulation
from epimech.scene.schema import load_scene

import dolfinx_solver  # noqa: F401  (before dolfinx)

import dolfinx
from mpi4py import MPI

HERE = Path(__file__).resolve().parent


class Snapshots:
    """Observer: cell values of c, theta, sigma_xx and D_r,xx at chosen times, gathered on rank 0."""

    def __init__(self, times: list[float]) -> None:
        self.times = sorted(times)
        self.taken: list[dict] = []
        self.expr = None

    def __call__(self, sim: Simulation, t: float, step: int) -> None:
        dt = sim.scene.time.dt
        due = [s for s in self.times if abs(t - s) <= 0.5 * dt and s not in [d["target"] for d in self.taken]]
        if not due:
            return
        mesh = sim.domain.mesh
        if self.expr is None:
            import ufl

            q = sim.quantities
            e = ufl.as_vector([q["c"], q["elongation"][0, 0], q["elongation"][0, 1], q["sigma"][0, 0], q["Dr"][0, 0]])
            V = dolfinx.fem.functionspace(mesh, ("DG", 0, (5,)))
            self.f = dolfinx.fem.Function(V)
            self.expr = expression(e, V.element.interpolation_points)
        self.f.interpolate(self.expr)
        vals = gather_cell_values(mesh, self.f.x.array.reshape(-1, 5))
        tris = gather_triangles(mesh)
        if mesh.comm.rank == 0:
            self.taken.append(
                {
                    "target": due[0],
                    "t": t,
                    "tris": tris,
                    "c": vals[:, 0],
                    "theta": 0.5 * np.arctan2(vals[:, 2], vals[:, 1]),
                    "sigma_xx": vals[:, 3],
                    "Dr_xx": vals[:, 4],
                }
            )


def gamma0_of(model: dict) -> float:
    """Gamma(0) = gamma0 / (2 sqrt M0) + 2 pi kappa0 (paper, below Eq. 18)."""
    return model["gamma0"] / (2.0 * math.sqrt(model["M0"])) + 2.0 * math.pi * model["kappa0"]


def homogeneous_relaxation(c0: float, t: np.ndarray, model: dict) -> np.ndarray:
    """c(t) of a held uniform tissue: dc/dt = -2 Gamma(c) sinh(c) / eta1 (Eq. 18 with v = 0),
    Gamma(c) = gamma0 / (2 sqrt(M0 cosh c)) + 2 pi kappa0."""
    from scipy.integrate import solve_ivp

    def rhs(_t, c):
        g = model["gamma0"] / (2.0 * np.sqrt(model["M0"] * np.cosh(c))) + 2.0 * np.pi * model["kappa0"]
        return -2.0 * g * np.sinh(c) / model["eta1"]

    sol = solve_ivp(rhs, (t[0], t[-1]), [c0], t_eval=t, rtol=1e-10, atol=1e-12)
    return sol.y[0]


def fit_relaxation(t: np.ndarray, c: np.ndarray) -> float:
    """Relaxation time of c(t) = c1 exp(-t / tau): least squares on ln c."""
    slope = np.polyfit(t, np.log(c), 1)[0]
    return -1.0 / slope


def analyse(out: Path, scene, t_hold: float, skip: float) -> dict:
    import h5py

    model = {k: getattr(scene.model, k) for k in ("gamma0", "kappa0", "M0", "eta1")}
    tau_r = relaxation_time({**model})
    with h5py.File(out / "series.h5", "r") as f:
        t = f["t"][:]
        regions = {r: {k: f[f"regions/{r}/{k}"][:] for k in ("c", "theta", "area")} for r in f["regions"]}
    blade = regions["blade"]["c"]
    i_hold = int(np.argmin(abs(t - t_hold)))
    window = t >= t_hold + skip
    tau_fit = fit_relaxation(t[window], blade[window])
    hom = homogeneous_relaxation(blade[i_hold], t[i_hold:], model)
    tau_hom = fit_relaxation(t[i_hold:][t[i_hold:] >= t_hold + skip], hom[t[i_hold:] >= t_hold + skip])
    i_max = int(np.argmax(blade))
    return (
        {
            "tau_r": tau_r,
            "tau_fit_blade": tau_fit,
            "tau_fit_homogeneous_ode": tau_hom,
            "fit_window": [float(t_hold + skip), float(t[-1])],
            "relative_difference_to_tau_r": tau_fit / tau_r - 1.0,
            "blade_c_max": float(blade[i_max]),
            "t_blade_c_max": float(t[i_max]),
            "blade_theta_at_max": float(regions["blade"]["theta"][i_max]),
            "hinge_c_max": float(regions["hinge"]["c"].max()),
            "blade_c_final": float(blade[-1]),
            "max_deviation_from_homogeneous_ode": float(np.max(np.abs(blade[i_hold:] - hom))),
            "area_drift": float(
                sum(r["area"][-1] for r in regions.values()) / sum(r["area"][0] for r in regions.values()) - 1
            ),
        },
        t,
        regions,
        hom,
        i_hold,
    )


def plot_series(path: Path, t, regions, hom, i_hold, res) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4), dpi=100)
    for r, d in regions.items():
        ax[0].plot(t, d["c"], label=f"{r} (mean c)")
        ax[1].semilogy(t[i_hold:], d["c"][i_hold:], label=r)
    ax[0].axvline(t[i_hold], color="0.6", ls=":", lw=1)
    ax[0].set(xlabel=r"$t / \tau_r$", ylabel="mean cell elongation c", title="hinge contraction, then hold")
    ax[0].legend(frameon=False)
    tt = t[i_hold:]
    ax[1].semilogy(tt, hom, "k--", lw=1, label="uniform ODE")
    ax[1].semilogy(
        tt, regions["blade"]["c"][i_hold] * np.exp(-(tt - tt[0]) / res["tau_r"]), "k:", lw=1, label=r"$e^{-t/\tau_r}$"
    )
    ax[1].set(
        xlabel=r"$t / \tau_r$",
        title=rf"relaxation: $\tau$ = {res['tau_fit_blade']:.3f}, "
        rf"$\tau_r$ = {res['tau_r']:.3f}",
    )
    ax[1].legend(frameon=False, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_maps(path: Path, snaps: list[dict], spacing: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(snaps)
    fig, axes = plt.subplots(
        n, 3, figsize=(12, 1.55 * n + 0.9), dpi=80, squeeze=False, gridspec_kw={"wspace": 0.04, "hspace": 0.08}
    )
    cmax = max(float(s["c"].max()) for s in snaps) or 1.0
    smax = max(float(abs(s["sigma_xx"]).max()) for s in snaps) or 1.0
    dmax = max(float(abs(s["Dr_xx"]).max()) for s in snaps) or 1.0
    for row, s in zip(axes, snaps, strict=True):
        plot_cells(row[0], s["tris"], s["c"], "viridis", vmin=0, vmax=cmax)
        plot_bars(row[0], s["tris"], s["c"], s["theta"], spacing, scale=1.2 * spacing / cmax, color="k")
        plot_cells(row[1], s["tris"], s["sigma_xx"], "RdBu_r", vmin=-smax, vmax=smax)
        plot_cells(row[2], s["tris"], s["Dr_xx"], "PuOr_r", vmin=-dmax, vmax=dmax)
        row[0].set_ylabel(f"t = {s['t']:.2f}")
    titles = [r"c (bars: major axis $\theta$)", r"$\sigma_{xx}$ (PD)", r"$D_{r,xx}$ (PD)"]
    for ax, title in zip(axes[0], titles, strict=True):
        ax.set_title(title)
    for j, (cmap, lo, hi) in enumerate([("viridis", 0, cmax), ("RdBu_r", -smax, smax), ("PuOr_r", -dmax, dmax)]):
        sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(lo, hi))
        fig.colorbar(sm, ax=axes[:, j], shrink=0.7, location="bottom", pad=0.03, aspect=35)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=HERE / "scenes" / "wing.toml")
    ap.add_argument("--out", type=Path, default=Path("results") / "wing", help="run directory (default results/wing)")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--figures", type=Path, default=None, help="where the PNGs go (default: the run directory)")
    ap.add_argument("--snapshots", type=float, nargs="*", default=[0.5, 1.0, 2.0, 4.0])
    ap.add_argument("--skip", type=float, default=0.5, help="time after the hold excluded from the fit")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD

    scene = load_scene(args.scene, args.overrides)
    t_hold = min(scene.time.breakpoints) if scene.time.breakpoints else 0.0
    snaps = Snapshots([s for s in args.snapshots if s <= scene.time.t_end + 1e-12])
    # leaving the block destroys the solver (MUMPS, SNES) on every rank: a collective teardown, here
    # rather than whenever each rank's garbage collector gets to it (a deadlock once rank 0 plots alone)
    with Simulation(scene, comm) as sim:
        summary = sim.run(args.out, force=args.force, progress=False, observers=[snaps])
        cells = sim.domain.mesh.topology.index_map(2).size_global
    if comm.rank != 0:
        return 0
    res, t, regions, hom, i_hold = analyse(args.out, scene, t_hold, args.skip)
    res.update(
        {
            "ranks": comm.size,
            "steps": summary.steps,
            "wall_time": summary.wall_time,
            "newton_iterations": summary.newton_iterations,
            "cutbacks": summary.cutbacks,
            "cells": cells,
            "dt": scene.time.dt,
        }
    )
    (args.out / "summary.json").write_text(json.dumps(res, indent=2) + "\n")
    figures = args.figures or args.out
    figures.mkdir(parents=True, exist_ok=True)
    plot_series(figures / "wing_elongation.png", t, regions, hom, i_hold, res)
    plot_maps(figures / "wing_maps.png", snaps.taken, spacing=0.35)
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
