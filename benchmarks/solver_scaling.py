"""Time per step, Krylov iterations per Newton iteration and peak memory per dof against the number
of dofs, for MUMPS and for the iterative solver (GMRES + the M-first preconditioner), a 1 -> 2 rank
table, and the ratio of one step to one linear Taylor-Hood Stokes solve on the same mesh.

The stretch-relaxation scene (paper Fig. 3) on nx x nx crossed triangles, ``--steps`` steps
(midpoint, dt = 0.02) during the stretch; the first step (symbolic factorisation, AMG set-up) is
reported apart. Every run is its own process (``mpiexec -n R ... --worker``), so that its peak RSS
(run.json's ``solver_metrics``, max over ranks) is its own. Targets: iterative / MUMPS
per step <= 2 at ~1e5 dofs on 1 rank; <= 20 Krylov iterations per Newton iteration at every size;
a MUMPS step <= 1.5 Stokes solves; 1 -> 2 ranks >= 1.8x for the iterative solver.

    python benchmarks/solver_scaling.py [--quick] [--max-dofs N] [--ranks-nx 96 200] [--iterative-max-dofs N]
    python benchmarks/solver_scaling.py --ranks-only --ranks-nx 96 200 --repeats 3   # the rank table alone
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import common
import numpy as np

NAME = "solver_scaling"

#: nx of the meshes; dofs ~ 24.3 nx^2 (v P2, p P1, M P1 on 4 nx^2 crossed triangles)
MESHES = (6, 12, 24, 48, 64, 96, 128, 200)
LINEARS = ("mumps", "fieldsplit")


def worker(nx: int, linear: str, steps: int, out: Path, *overrides: str) -> None:
    """One run of the stretch scene; run.json's numbers and solver metrics in ``out``/result.json."""
    from mpi4py import MPI

    info = common.timed_run(
        [
            f"geometry.nx={nx}",
            f"geometry.ny={nx}",
            f"solver.linear='{linear}'",
            f"time.t_end={0.02 * steps}",
            *overrides,
        ],
        out / "run",
    )
    if MPI.COMM_WORLD.rank == 0:
        keys = ("dofs", "ranks", "time_per_step_after_first", "time_first_step", "newton_iterations", "steps")
        (out / "result.json").write_text(json.dumps({**{k: info[k] for k in keys}, **info["solver_metrics"]}))


def measure(nx: int, linear: str, steps: int, ranks: int, tmp: Path) -> dict:
    """One run in its own ``mpiexec -n ranks`` process; its run.json numbers."""
    out = tmp / f"{linear}-{nx}-{ranks}"
    out.mkdir(parents=True, exist_ok=True)
    r = common.worker_result(__file__, [str(nx), linear, str(steps), str(out)], out, ranks)
    r.update(nx=nx, memory_per_dof_kb=1024 * r["peak_rss_mb"] * ranks / r["dofs"])
    common.log(
        f"{linear:10s} nx {nx:4d} ranks {ranks} dofs {r['dofs']:8d}  step {r['time_per_step_after_first']:8.3f} s  "
        f"Krylov/Newton {r['linear_iterations_per_newton']:5.1f}  {r['memory_per_dof_kb']:.2f} kB/dof  "
        f"load {r['load_average_before']:.1f}"
    )
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="up to ~1e5 dofs, the rank table at 64 x 64 only")
    ap.add_argument("--max-dofs", type=float, default=1.1e6, help="largest problem (MUMPS: ~5 kB per dof)")
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--ranks-nx", type=int, nargs="*", default=None, help="meshes of the 1 -> 2 rank table")
    ap.add_argument(
        "--iterative-max-dofs",
        type=float,
        default=None,
        help="largest problem for the iterative solver (its time per step grows faster than MUMPS's); "
        "larger meshes run MUMPS only and are recorded as not run for it",
    )
    ap.add_argument(
        "--ranks-only",
        action="store_true",
        help="only the 1 -> 2 rank table, written to solver_scaling_ranks.json (the size table is kept)",
    )
    ap.add_argument(
        "--repeats", type=int, default=1, help="1-rank / 2-rank pairs of the rank table, per mesh and solver"
    )
    ap.add_argument("--linears", nargs="*", default=list(LINEARS), choices=LINEARS, help="solvers of the rank table")
    ap.add_argument("--worker", nargs=4, metavar=("NX", "LINEAR", "STEPS", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        nx, linear, steps, out = args.worker
        worker(int(nx), linear, int(steps), Path(out))
        return
    started = common.machine()
    tmp = Path(tempfile.mkdtemp(prefix="epimech-scaling-"))
    limit = 1.1e5 if args.quick else args.max_dofs
    ranks_nx = args.ranks_nx if args.ranks_nx is not None else ([64] if args.quick else [96, 200])
    rows: dict[str, list[dict]] = {lin: [] for lin in LINEARS}
    skipped: list[dict] = []

    def runs(nx: int, linear: str) -> bool:
        if linear == "mumps" or args.iterative_max_dofs is None or 24.3 * nx * nx <= args.iterative_max_dofs:
            return True
        skipped.append({"nx": nx, "linear": linear, "reason": f"--iterative-max-dofs {args.iterative_max_dofs:g}"})
        return False

    for nx in (n for n in MESHES if 24.3 * n * n <= limit and not args.ranks_only):
        for linear in (lin for lin in LINEARS if runs(nx, lin)):
            r = measure(nx, linear, args.steps, 1, tmp)
            st = common.stokes_solve(nx, linear)
            r.update(stokes_repeat=st["repeat"], step_over_stokes=r["time_per_step_after_first"] / st["repeat"])
            rows[linear].append(r)
    ranks: dict[str, list[dict]] = {lin: [] for lin in LINEARS}
    for nx in ranks_nx:
        for linear in (lin for lin in args.linears if runs(nx, lin)):
            known = [r for r in rows[linear] if r["nx"] == nx]
            ranks[linear].append(rank_pairs(nx, linear, args.steps, args.repeats, tmp, known))
    result = {"rows": rows, "ranks": ranks, "skipped": skipped, "targets": targets(rows, ranks), **vars(args)}
    name = f"{NAME}_ranks" if args.ranks_only else NAME
    common.write_result(name, result, started)
    if args.ranks_only:
        plot_ranks(ranks, name)
    else:
        plot(rows)


def rank_pairs(nx: int, linear: str, steps: int, repeats: int, tmp: Path, known: list[dict]) -> dict:
    """``repeats`` pairs of a 1-rank and a 2-rank run, one after the other (a 1-rank run of the size
    table counts as the first one); the speedup is the ratio of the median times per step, and each
    pair's own ratio is kept (this VM's single-core speed moves between runs minutes apart)."""
    pairs: list[dict] = []
    for i in range(repeats):
        one = known[0] if i == 0 and known else measure(nx, linear, steps, 1, tmp / f"r{i}")
        two = measure(nx, linear, steps, 2, tmp / f"r{i}")
        pairs.append({"one": one, "two": two, "speedup": step_time(one) / step_time(two)})
    ones = sorted((p["one"] for p in pairs), key=step_time)
    twos = sorted((p["two"] for p in pairs), key=step_time)
    one, two = ones[(repeats - 1) // 2], twos[(repeats - 1) // 2]
    return {
        "nx": nx,
        "dofs": one["dofs"],
        "one": one,
        "two": two,
        "speedup": float(np.median([step_time(r) for r in ones]) / np.median([step_time(r) for r in twos])),
        "pair_speedups": [p["speedup"] for p in pairs],
        "pairs": pairs,
    }


def step_time(run: dict) -> float:
    return run["time_per_step_after_first"]


def targets(rows: dict[str, list[dict]], ranks: dict[str, list[dict]]) -> list[dict]:
    out = size_targets(rows) if all(rows.values()) else []
    for r in ranks["fieldsplit"]:
        out.append(
            {
                "name": f"1 -> 2 ranks, iterative, {r['dofs']} dofs (median times of {len(r['pair_speedups'])} pairs)",
                "required": ">= 1.8",
                "measured": r["speedup"],
                "pair_speedups": r["pair_speedups"],
            }
        )
    two = {lin: {r["nx"]: r["two"] for r in rs} for lin, rs in ranks.items()}
    for nx in sorted(set(two["mumps"]) & set(two["fieldsplit"])):
        t_it, t_mumps = two["fieldsplit"][nx], two["mumps"][nx]
        out.append(
            {
                "name": f"iterative / MUMPS per step, {t_mumps['dofs']} dofs, 2 ranks",
                "required": "<= 1",
                "measured": t_it["time_per_step_after_first"] / t_mumps["time_per_step_after_first"],
            }
        )
    for t in out:
        op, bound = t["required"].split()
        t["met"] = t["measured"] <= float(bound) if op == "<=" else t["measured"] >= float(bound)
    return out


def size_targets(rows: dict[str, list[dict]]) -> list[dict]:
    """The targets of the size table (1 rank)."""
    near = {lin: min(r, key=lambda x: abs(x["dofs"] - 1e5)) for lin, r in rows.items()}
    step = {lin: r["time_per_step_after_first"] for lin, r in near.items()}
    kpn = max(r["linear_iterations_per_newton"] for r in rows["fieldsplit"])
    return [
        {
            "name": f"iterative / MUMPS per step, {near['mumps']['dofs']} dofs, 1 rank",
            "required": "<= 2",
            "measured": step["fieldsplit"] / step["mumps"],
        },
        {"name": "Krylov iterations per Newton iteration, every size", "required": "<= 20", "measured": kpn},
        {
            "name": f"one MUMPS step / one Stokes solve, {near['mumps']['dofs']} dofs",
            "required": "<= 1.5",
            "measured": near["mumps"]["step_over_stokes"],
        },
    ]


def plot(rows: dict) -> None:
    curves = [(linear, [x["dofs"] for x in r], r) for linear, r in rows.items()]
    common.plot_solver_panels(curves, "dofs", NAME, stokes=True)


def plot_ranks(ranks: dict[str, list[dict]], name: str) -> None:
    """Time per step on 1 and 2 ranks, and peak RSS per dof, for each solver and mesh."""
    plt = common.pyplot()
    if plt is None:
        return
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    labels, k = [], 0
    for lin, rs in ranks.items():
        for r in rs:
            for j, key in enumerate(("one", "two")):
                label = None if k else f"{j + 1} rank(s)"
                ax[0].bar(k + 0.4 * j, r[key]["time_per_step_after_first"], 0.4, color=f"C{j}", label=label)
                ax[1].bar(k + 0.4 * j, r[key]["memory_per_dof_kb"], 0.4, color=f"C{j}", label=label)
            labels.append(f"{lin}\n{r['dofs']} dofs\n{r['speedup']:.2f}x")
            k += 1
    for a, ylabel in zip(ax, ("s per step (1 rank, 2 ranks)", "peak RSS, kB per dof (summed over ranks)"), strict=True):
        a.set_xticks([i + 0.2 for i in range(k)], labels, fontsize=7)
        a.set(ylabel=ylabel)
        a.legend(fontsize=7)
    ax[0].set_yscale("log")
    common.save_figure(fig, name)


if __name__ == "__main__":
    main()
