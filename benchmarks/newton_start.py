"""Newton's start with MUMPS: from the last state w_n, from the linear or from the quadratic predictor
(solver.predictor, solver.predictor_order), and one step against one Taylor-Hood Stokes solve on the
same mesh.

The stretch-relaxation scene (paper Fig. 3) on nx x nx crossed triangles, ``--steps`` steps of
dt = 0.02 during the stretch, 1 rank, MUMPS with the default Jacobian reuse (a slowly contracting
kept Jacobian refreshed at the next step's start). The three starts alternate ``--rounds`` times per
mesh, each run its own process, with a Stokes solve (``common.stokes_solve``) after each round, so
that the ratios are taken at the same load. Target: a MUMPS step <= 1.5 Stokes solves.

    python benchmarks/newton_start.py [--quick] [--nx 64 128] [--rounds 3] [--steps 12]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import common
import numpy as np
import solver_scaling

NAME = "newton_start"


#: The starts compared: name -> the scene overrides.
STARTS = {
    "w_n": ("solver.predictor=false",),
    "linear": ("solver.predictor=true", "solver.predictor_order=1"),
    "quadratic": ("solver.predictor=true", "solver.predictor_order=2"),
}


def worker(nx: int, start: str, steps: int, out: Path) -> None:
    solver_scaling.worker(nx, "mumps", steps, out, *STARTS[start])


def measure(nx: int, start: str, steps: int, tmp: Path) -> dict:
    r = common.measure_in_process(__file__, nx, start, steps, tmp)
    r["start"] = r.pop("label")
    common.log(
        f"nx {nx:4d} start {start:9s} step {r['time_per_step_after_first']:.3f} s  "
        f"Newton {r['newton_iterations']}  factorisations {r['calls']['setup']}  load {r['load_average_before']:.1f}"
    )
    return r


def summary(runs: list[dict], stokes: list[float]) -> dict:
    """Means over the rounds of one mesh."""
    out: dict = {"stokes": float(np.mean(stokes))}
    for start in STARTS:
        sel = [r for r in runs if r["start"] == start]
        step = float(np.mean([r["time_per_step_after_first"] for r in sel]))
        out[start] = {
            "time_per_step": step,
            "step_over_stokes": step / out["stokes"],
            "newton_iterations": sel[0]["newton_iterations"],
            "factorisations": sel[0]["calls"]["setup"],
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64 x 64 only, two rounds")
    ap.add_argument("--nx", type=int, nargs="*", default=[64, 128])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--worker", nargs=4, metavar=("NX", "START", "STEPS", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        nx, start, steps, out = args.worker
        worker(int(nx), start, int(steps), Path(out))
        return
    started = common.machine()
    meshes, rounds = ([64], 2) if args.quick else (args.nx, args.rounds)
    tmp = Path(tempfile.mkdtemp(prefix="epimech-newton-start-"))
    rows: dict[str, dict] = {}
    for nx in meshes:
        runs, stokes = [], []
        for _ in range(rounds):
            runs += [measure(nx, start, args.steps, tmp) for start in STARTS]
            stokes.append(common.stokes_solve(nx, "mumps")["repeat"])
        rows[str(nx)] = {"dofs": runs[0]["dofs"], "runs": runs, "stokes_runs": stokes, **summary(runs, stokes)}
    near = min(rows.values(), key=lambda r: abs(r["dofs"] - 1e5))
    ratio = near["quadratic"]["step_over_stokes"]  # the default start (solver.predictor_order = 2)
    targets = [{"name": f"MUMPS step / Stokes, {near['dofs']} dofs", "required": "<= 1.5", "measured": ratio}]
    targets[0]["met"] = ratio <= 1.5
    common.write_result(NAME, {"rows": rows, "targets": targets, **vars(args)}, started)
    plot(rows)


def plot(rows: dict) -> None:
    plt = common.pyplot()
    if plt is None:
        return
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    labels = list(rows)
    x = np.arange(len(labels))
    width = 0.8 / len(STARTS)
    for k, start in enumerate(STARTS):
        ax[0].bar(x + width * k, [rows[m][start]["step_over_stokes"] for m in labels], width, label=start)
        ax[1].bar(x + width * k, [rows[m][start]["newton_iterations"] for m in labels], width, label=start)
    ax[0].axhline(1.5, color="k", ls="--", lw=0.8)
    ax[0].set_ylabel("MUMPS step / one Stokes solve")
    ax[1].set_ylabel("Newton iterations")
    for a in ax:
        a.set_xticks(x + 0.4 - width / 2, [f"{m} x {m}\n{rows[m]['dofs']} dofs" for m in labels])
        a.legend()
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
