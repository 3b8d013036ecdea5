"""Time per step against the number of dofs, for MUMPS and for the iterative solver (GMRES + Schur
fieldsplit with AMG), with the fitted exponent, and the ratio of one step to one linear
Taylor-Hood Stokes solve on the same mesh with the same solver.

The stretch-relaxation scene (paper Fig. 3) on nx x nx crossed triangles, 10 steps (midpoint,
dt = 0.02) during the stretch; the first step (symbolic factorisation, AMG set-up) is reported
apart. Targets: time-per-step exponent of the iterative solver <= 1.15; one step / one Stokes
solve <= 2 (at ~1e5 dofs).

    python benchmarks/solver_scaling.py [--quick] [--max-dofs N]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import common

NAME = "solver_scaling"

#: nx of the meshes; dofs ~ 24.3 nx^2 (v P2, p P1, M P1 on 4 nx^2 crossed triangles)
MESHES = (6, 12, 24, 48, 64, 96, 128, 200)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="up to ~1e5 dofs")
    ap.add_argument("--max-dofs", type=float, default=1.1e6, help="largest problem (memory: ~24 GiB at 1e6)")
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    started = common.machine()
    tmp = Path(tempfile.mkdtemp(prefix="epimech-scaling-"))
    limit = 1.1e5 if args.quick else args.max_dofs
    rows: dict[str, list[dict]] = {"mumps": [], "fieldsplit": []}
    for nx in MESHES:
        if 24.3 * nx * nx > limit:
            break
        for linear in rows:
            st = common.stokes_solve(nx, linear)
            info = common.timed_run(
                [
                    f"geometry.nx={nx}",
                    f"geometry.ny={nx}",
                    f"solver.linear='{linear}'",
                    f"time.t_end={0.02 * args.steps}",
                ],
                tmp / f"{linear}-{nx}",
            )
            step = info["time_per_step_after_first"]
            row = {
                "nx": nx,
                "dofs": info["dofs"],
                "time_per_step": step,
                "first_step": info["time_first_step"],
                "newton_iterations_per_step": info["newton_iterations"] / info["steps"],
                "stokes_dofs": st["dofs"],
                "stokes_first": st["first"],
                "stokes_repeat": st["repeat"],
                "stokes_krylov_iterations": st["krylov_iterations"],
                "step_over_stokes": step / st["repeat"],
                "setup_time": info["compile_time"],
            }
            if linear == "fieldsplit":
                row["krylov_per_newton"] = _krylov_per_newton(nx, tmp)
            rows[linear].append(row)
            common.log(
                f"{linear:10s} nx {nx:4d} dofs {row['dofs']:8d}  step {step:8.3f} s  Stokes "
                f"{st['repeat']:8.3f} s  ratio {row['step_over_stokes']:5.2f}"
            )
    fits = {}
    for linear, r in rows.items():
        big = [x for x in r if x["dofs"] >= 1e4] or r  # below, per-dof costs fall with cache effects
        if len(big) >= 2:
            fits[linear] = {
                "exponent": common.fit_exponent([x["dofs"] for x in big], [x["time_per_step"] for x in big]),
                "fitted_on_dofs": [x["dofs"] for x in big],
            }
    near = {lin: min(r, key=lambda x: abs(x["dofs"] - 1e5)) for lin, r in rows.items() if r}
    targets = [
        {
            "name": "time-per-step exponent, iterative solver",
            "required": "<= 1.15",
            "measured": fits.get("fieldsplit", {}).get("exponent"),
            "met": fits.get("fieldsplit", {}).get("exponent", 9) <= 1.15,
        },
        {
            "name": "one step / one Stokes solve (MUMPS, ~1e5 dofs)",
            "required": "<= 2",
            "measured": near["mumps"]["step_over_stokes"] if "mumps" in near else None,
            "met": bool(near.get("mumps") and near["mumps"]["step_over_stokes"] <= 2),
        },
        {
            "name": "one step / one Stokes solve (fieldsplit, ~1e5 dofs)",
            "required": "<= 2",
            "measured": near["fieldsplit"]["step_over_stokes"] if "fieldsplit" in near else None,
            "met": bool(near.get("fieldsplit") and near["fieldsplit"]["step_over_stokes"] <= 2),
        },
    ]
    common.write_result(
        NAME, {"rows": rows, "fits": fits, "targets": targets, "steps": args.steps, "quick": args.quick}, started
    )
    plot(rows, fits)


def _krylov_per_newton(nx: int, tmp: Path) -> float:
    """Krylov iterations per Newton iteration of the fieldsplit solver (a short run, counted)."""
    from epimech.run.simulation import Simulation
    from epimech.scene.schema import load_scene

    sc = load_scene(
        common.ROOT / "demos/scenes/stretch_relaxation.toml",
        [
            f"geometry.nx={nx}",
            f"geometry.ny={nx}",
            "solver.linear='fieldsplit'",
            "time.t_end=0.06",
            "output.interval=0",
            "output.series=false",
            "solver.reuse_jacobian=false",
        ],
    )
    sim = Simulation(sc)
    pb = sim.problem
    counts: list[tuple[int, int]] = []
    solve = pb.solve

    def counted():
        r = solve()
        counts.append((r.iterations, r.linear_iterations))
        return r

    pb.solve = counted
    sim.run(tmp / f"krylov-{nx}", force=True, progress=False)
    return sum(k for _, k in counts) / max(1, sum(n for n, _ in counts))


def plot(rows: dict, fits: dict) -> None:
    plt = common.pyplot()
    if plt is None:
        return

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for linear, r in rows.items():
        if not r:
            continue
        d = [x["dofs"] for x in r]
        e = fits.get(linear, {}).get("exponent")
        ax[0].loglog(
            d, [x["time_per_step"] for x in r], "o-", label=f"{linear}: step" + (f" (slope {e:.2f})" if e else "")
        )
        ax[0].loglog(d, [x["stokes_repeat"] for x in r], "x:", label=f"{linear}: one Stokes solve")
        ax[1].semilogx(d, [x["step_over_stokes"] for x in r], "o-", label=linear)
    ax[0].set(xlabel="dofs", ylabel="s", title="time per step (stretch scene)")
    ax[0].legend(fontsize=8)
    ax[1].axhline(2.0, color="k", lw=0.8, ls="--")
    ax[1].set(xlabel="dofs", ylabel="step / Stokes solve", title="one step vs one linear Stokes solve")
    ax[1].legend(fontsize=8)
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
