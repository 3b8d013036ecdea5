"""The "M condensed" route (a DG M eliminated exactly) against the default solvers, side by side in one run.

Stretch-relaxation scene (paper Fig. 3) on nx x nx crossed triangles, ``--steps`` steps (midpoint,
dt = 0.02) during the stretch, default Jacobian reuse, 1 rank, each case in its own process (its
peak RSS is its own). Cases: (a) MUMPS on the full system with M in P1 (the default), (b) the
M-first GMRES (``fieldsplit``) on it, M in DG1 with (c) ``condensed_mumps`` and (d) ``condensed``
(GMRES on the condensed system), MUMPS on the full DG1 system (the same discretisation as (c), (d)),
and ``condensed_mumps`` with M in DG0. Per case: dofs, nonzeros of J and of the matrix the linear
solver factorises or builds its AMG on, time per step after the first, Newton and Krylov iterations,
peak RSS per dof; one P2-P1 Stokes solve on the same mesh (``common.stokes_solve``, as in
solver_scaling.py) for the step / Stokes ratio. Then the Krylov counts of (b) and (d) at two
hard points of solver_robustness.py for the M-first solver (dt = 0.2, the stretch to a = 5), and
the manufactured-solution rates of M in DG1 against P1 (mms_convergence.py's spatial study).

    python benchmarks/m_condensed.py [--quick] [--nx 16 32 64] [--steps 5]
    python benchmarks/m_condensed.py --nx 64 --direct --rounds 2 --out m_condensed_direct

``--direct``: the MUMPS cases only, no hard points and no MMS, ``--rounds`` times in turn (their
ratios less exposed to a load that changes during the run), into ``benchmarks/results/<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import common

NAME = "m_condensed"
DG1 = ["discretisation.M_family='DG'", "discretisation.M_degree=1"]
DG0 = ["discretisation.M_family='DG'", "discretisation.M_degree=0"]
#: case -> overrides (the routes (a) ... (d) of docs/performance.md and two references)
CASES: dict[str, list[str]] = {
    "(a) mumps, M P1": ["solver.linear='mumps'"],
    "(b) fieldsplit (M-first), M P1": ["solver.linear='fieldsplit'"],
    "mumps, M DG1 (full system)": ["solver.linear='mumps'", *DG1],
    "(c) condensed_mumps, M DG1": ["solver.linear='condensed_mumps'", *DG1],
    "(d) condensed (GMRES), M DG1": ["solver.linear='condensed'", *DG1],
    "condensed_mumps, M DG0": ["solver.linear='condensed_mumps'", *DG0],
}
#: two hard points of solver_robustness.py for the M-first solver (a large dt, the stretch to a = 5)
HARD_POINTS: dict[str, list[str]] = {
    "dt=0.2": ["time.dt=0.2", "time.t_end=0.8"],
    "a=5, dt=0.05": ["time.dt=0.05", "time.t_end=1.6"],
}


def nonzeros(sim) -> dict[str, float]:
    """Nonzeros of J and of the matrix the linear solver works on (S of the condensation, the AMG's
    velocity block of the M-first PC or of the condensed GMRES)."""
    solver = sim.problem.solver
    out = {"nnz_J": solver.problem.A.getInfo()["nz_used"]}
    ctx = solver.condensed
    if ctx is not None and ctx.S is not None:
        out["nnz_S"] = ctx.S.getInfo()["nz_used"]
        if solver.linear == "condensed":
            out["nnz_amg"] = ctx.ksp.getPC().getPythonContext().S.getInfo()["nz_used"]
    elif solver.linear == "fieldsplit":
        out["nnz_amg"] = solver.snes.getKSP().getPC().getPythonContext().S.getInfo()["nz_used"]
    return out


def worker(nx: int, overrides: list[str], out: Path) -> None:
    from epimech.run.fem.simulation import Simulation
    from epimech.scene.schema import load_scene

    sc = load_scene(
        common.ROOT / "demos/scenes/stretch_relaxation.toml",
        ["output.interval=0", "output.series=false", f"geometry.nx={nx}", f"geometry.ny={nx}", *overrides],
    )
    with Simulation(sc) as sim:
        info = sim.run(out / "run", force=True, progress=False, quiet=True).info
        nnz = nonzeros(sim)
    keys = ("dofs", "time_per_step_after_first", "time_first_step", "newton_iterations", "steps")
    row = {**{k: info[k] for k in keys}, **info["solver_metrics"], **nnz}
    row["newton_per_step"] = info["newton_iterations"] / info["steps"]
    (out / "result.json").write_text(json.dumps(row))


def measure(name: str, nx: int, overrides: list[str], tmp: Path) -> dict:
    """One case in its own process; its numbers, with the load average before it."""
    out = tmp / f"{len(list(tmp.iterdir()))}"
    out.mkdir(parents=True)
    load = os.getloadavg()[0]
    cmd = [sys.executable, __file__, "--worker", str(nx), json.dumps(overrides), str(out)]
    done = subprocess.run(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True)
    if done.returncode != 0:  # a failed run is a result (its last error line)
        error = (done.stderr.strip().splitlines() or ["?"])[-1]
        common.log(f"{name:32s} nx {nx:3d} FAILED: {error}  load {load:.1f}")
        return {"case": name, "nx": nx, "failed": error, "load_average_before": load}
    r = json.loads((out / "result.json").read_text())
    r.update(case=name, nx=nx, load_average_before=load, memory_per_dof_kb=1024 * r["peak_rss_mb"] / r["dofs"])
    common.log(
        f"{name:32s} nx {nx:3d} dofs {r['dofs']:7d} nnz J {r['nnz_J']:.3g}"
        f"  step {r['time_per_step_after_first']:7.3f} s"
        f"  Newton/step {r['newton_per_step']:4.1f}  Krylov/Newton {r['linear_iterations_per_newton']:5.1f}"
        f"  {r['memory_per_dof_kb']:6.2f} kB/dof  load {load:.1f}"
    )
    return r


def mms_rates(grid: tuple[int, ...]) -> dict[str, dict]:
    """mms_convergence.py's spatial study (Lagrangian vortex) with M in P1, DG1 and DG0."""
    import mms_convergence

    cases = {
        "M P1": {"M_degree": 1},
        "M DG1": {"M_degree": 1, "M_family": "DG", "linear": "condensed_mumps"},
        "M DG0": {"M_degree": 0, "M_family": "DG", "linear": "condensed_mumps"},
    }
    return {k: mms_convergence.spatial_study(k, kw, grid) for k, kw in cases.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="nx 16 and 32, MMS to 16 x 16")
    ap.add_argument("--nx", type=int, nargs="*", default=None)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--direct", action="store_true", help="the MUMPS cases only, no hard points, no MMS")
    ap.add_argument("--rounds", type=int, default=1, help="run the cases this many times in turn")
    ap.add_argument("--out", default=NAME, help="result name (benchmarks/results/<out>.json)")
    ap.add_argument("--worker", nargs=3, metavar=("NX", "OVERRIDES", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        nx, overrides, out = args.worker
        worker(int(nx), json.loads(overrides), Path(out))
        return
    started = common.machine()
    tmp = Path(tempfile.mkdtemp(prefix="epimech-condensed-"))
    grid = args.nx or ([16, 32] if args.quick else [16, 32, 64])
    rows: list[dict] = []
    stokes: dict[int, dict] = {}
    cases = {k: v for k, v in CASES.items() if not args.direct or "mumps" in k}
    for nx in grid:
        for _ in range(args.rounds):
            for name, overrides in cases.items():
                rows.append(measure(name, nx, [*overrides, f"time.t_end={0.02 * args.steps}"], tmp))
        stokes[nx] = common.stokes_solve(nx, "mumps")
        common.log(f"Stokes (MUMPS) nx {nx}: {stokes[nx]['repeat']:.3f} s ({stokes[nx]['dofs']} dofs)")
        for r in rows[-len(cases) * args.rounds :]:
            if "failed" not in r:
                r["step_over_stokes"] = r["time_per_step_after_first"] / stokes[nx]["repeat"]
    data = {"rows": rows, "stokes": stokes, "steps": args.steps, "nx": grid, "rounds": args.rounds}
    if not args.direct:
        data["hard_points"] = [
            measure(f"{name} @ {label}", 12, [*CASES[name], *over], tmp)
            for label, over in HARD_POINTS.items()
            for name in ("(b) fieldsplit (M-first), M P1", "(d) condensed (GMRES), M DG1")
        ]
        data["mms"] = mms_rates((4, 8, 16) if args.quick else (4, 8, 16, 32))
    common.write_result(args.out, data, started)
    plot(rows, args.out)


def plot(rows: list[dict], name: str = NAME) -> None:
    curves = []
    for case in CASES:
        r = [x for x in rows if x["case"] == case and "failed" not in x]
        if r:
            curves.append((case, [x["nx"] for x in r], r))
    common.plot_solver_panels(curves, "nx", name)


if __name__ == "__main__":
    main()
