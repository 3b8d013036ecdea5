"""Krylov iterations per Newton iteration of the iterative solver (GMRES + the M-first
preconditioner) over the parameter ranges: dt 0.001 ... 0.2 tau_r, eta / eta1 0.1 ... 10,
nu1 0 ... 0.9, the stretch to a = 5 (large c), the active scenes of Figs. 4-5, both frames and
periodic ties (the Eulerian shear flow), on one mesh; the count must stay <= 20.

Each point is a short run of a demo scene with ``solver.linear = 'fieldsplit'`` (default Jacobian
and preconditioner reuse), one parameter changed from the scene's values; the count is run.json's
``solver_metrics.linear_iterations_per_newton`` (a mean over the run's Newton iterations). Each point
runs as the scene says and with ``solver.strengthen_above = 20`` (the velocity AMG's prolongation
smoothed twice after a solve over 20 Krylov iterations).

    python benchmarks/solver_robustness.py [--quick] [--nx 12]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import common

NAME = "solver_robustness"
BOUND = 20
#: each point runs twice: as the scene says, and with the velocity AMG strengthened after a solve
#: over the bound (``solver.strengthen_above``)
VARIANTS = {"default": [], "strengthened": [f"solver.strengthen_above={BOUND}"]}

STRETCH = "demos/scenes/stretch_relaxation.toml"  # Lagrangian, tau_r = 1, eta1 = 1
SHEAR = "demos/scenes/shear_flow.toml"  # Eulerian, periodic in x (Fig. 5)
ACTIVE = "demos/scenes/contraction_elongation.toml"  # active, traction-free (Fig. 4)


def sweeps(quick: bool) -> dict[str, list[tuple[str, str, list[str]]]]:
    """Sweep name -> (label, scene, overrides) points."""
    short = "time.t_end=0.1"
    dts = (0.001, 0.01, 0.05, 0.2) if not quick else (0.001, 0.2)
    return {
        "dt (Lagrangian stretch)": [(f"dt={dt}", STRETCH, [f"time.dt={dt}", f"time.t_end={4 * dt}"]) for dt in dts],
        "eta / eta1": [(f"eta={e}", STRETCH, [f"model.eta={e}", short]) for e in (0.1, 1.0, 10.0)],
        "nu1": [(f"nu1={n}", STRETCH, [f"model.nu1={n}", short]) for n in (0.0, 0.5, 0.9)],
        "large c (stretch to a = 5)": [("a=5, dt=0.05", STRETCH, ["time.dt=0.05", "time.t_end=1.6"])],
        "active (Fig. 4)": [
            (f"zetaQ={z}", ACTIVE, [f"model.zetaQ={z}", "time.t_end=1.0"])
            for z in ((-0.5, 0.5) if quick else (-1.0, -0.5, 0.5))
        ],
        "Eulerian, periodic (Fig. 5)": [
            (f"dt={dt}", SHEAR, [f"time.dt={dt}", f"time.t_end={4 * dt}"]) for dt in (0.01, 0.25, 1.0)
        ],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer points")
    ap.add_argument("--nx", type=int, default=12)
    args = ap.parse_args()
    started = common.machine()
    tmp = Path(tempfile.mkdtemp(prefix="epimech-robustness-"))
    results: dict[str, list[dict]] = {}
    for sweep, points in sweeps(args.quick).items():
        results[sweep] = []
        for k, (label, scene, overrides) in enumerate(points):
            row = {"label": label, "scene": scene, "overrides": overrides}
            for variant, extra in VARIANTS.items():
                info = common.timed_run(
                    [
                        f"geometry.nx={args.nx}",
                        f"geometry.ny={args.nx}",
                        "solver.linear='fieldsplit'",
                        *overrides,
                        *extra,
                    ],
                    tmp / f"{len(results)}-{k}-{variant}",
                    scene=scene,
                )
                m = info["solver_metrics"]
                row.update(dofs=info["dofs"], steps=info["steps"])
                row[variant] = {
                    "newton_iterations": info["newton_iterations"],
                    "krylov_per_newton": m["linear_iterations_per_newton"],
                    "amg_prolongation_smooths": m.get("amg_prolongation_smooths"),
                    "time_setup": m["time_setup"],
                    "time_solve": m["time_solve"],
                }
            results[sweep].append(row)
            common.log(
                f"{sweep:28s} {label:14s} {row['default']['krylov_per_newton']:5.1f} Krylov its per Newton it; "
                f"strengthened {row['strengthened']['krylov_per_newton']:5.1f} "
                f"(prolongation smoothed {row['strengthened']['amg_prolongation_smooths']}x)"
            )
    targets = []
    for variant in VARIANTS:
        worst = max(r[variant]["krylov_per_newton"] for rows in results.values() for r in rows)
        name = f"Krylov its per Newton it, worst point, {variant}"
        targets.append({"name": name, "required": f"<= {BOUND}", "measured": worst, "met": worst <= BOUND})
    common.write_result(NAME, {"nx": args.nx, "sweeps": results, "targets": targets}, started)
    plot(results)


def plot(results: dict[str, list[dict]]) -> None:
    plt = common.pyplot()
    if plt is None:
        return
    fig, ax = plt.subplots(figsize=(11, 4.2))
    labels = [f"{sweep.split(' (')[0]}: {r['label']}" for sweep, rows in results.items() for r in rows]
    x = range(len(labels))
    for j, variant in enumerate(VARIANTS):
        values = [r[variant]["krylov_per_newton"] for rows in results.values() for r in rows]
        ax.bar([i + 0.4 * j for i in x], values, 0.4, color=f"C{j}", label=variant)
    ax.axhline(BOUND, color="k", lw=0.8, ls="--")
    ax.legend(fontsize=8)
    ax.set_xticks([i + 0.2 for i in x], labels, rotation=70, ha="right", fontsize=7)
    ax.set(ylabel="Krylov its / Newton it", title="M-first preconditioner over the parameter ranges")
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
