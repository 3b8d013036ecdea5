"""Speedup from 1 to 2 MPI ranks at ~1e5 dofs (stretch scene, 64 x 64 crossed: 99 334 dofs), for
MUMPS and for the iterative solver. Each rank count is a separate ``mpiexec`` run of this script
(--worker); OMP_NUM_THREADS=1. Target: speedup >= 1.7. Meaningless on a loaded machine: the load
average is recorded before each run.

    python benchmarks/mpi_speedup.py [--quick]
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

NAME = "mpi_speedup"


def worker(nx: int, linear: str, steps: int, out: Path) -> None:
    from mpi4py import MPI

    info = common.timed_run(
        [f"geometry.nx={nx}", f"geometry.ny={nx}", f"solver.linear='{linear}'", f"time.t_end={0.02 * steps}"],
        out / "run",
    )
    if MPI.COMM_WORLD.rank == 0:
        (out / "result.json").write_text(
            json.dumps(
                {
                    k: info[k]
                    for k in (
                        "dofs",
                        "ranks",
                        "time_per_step",
                        "time_per_step_after_first",
                        "time_first_step",
                        "newton_iterations",
                        "steps",
                        "wall_time",
                    )
                }
            )
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps")
    ap.add_argument("--worker", nargs=4, metavar=("NX", "LINEAR", "STEPS", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--nx", type=int, default=64)
    args = ap.parse_args()
    if args.worker:
        nx, linear, steps, out = args.worker
        worker(int(nx), linear, int(steps), Path(out))
        return
    started = common.machine()
    steps = 6 if args.quick else 15
    mpiexec = Path(sys.executable).parent / "mpiexec"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    rows: dict[str, dict] = {}
    for linear in ("mumps", "fieldsplit"):
        rows[linear] = {}
        for n in (1, 2):
            out = Path(tempfile.mkdtemp(prefix=f"epimech-mpi-{linear}-{n}-"))
            load = list(os.getloadavg())
            subprocess.run(
                [
                    str(mpiexec),
                    "-n",
                    str(n),
                    sys.executable,
                    __file__,
                    "--worker",
                    str(args.nx),
                    linear,
                    str(steps),
                    str(out),
                ],
                check=True,
                env=env,
                cwd=common.ROOT,
            )
            r = json.loads((out / "result.json").read_text())
            r["load_average_before"] = load
            rows[linear][n] = r
            common.log(f"{linear:10s} {n} rank(s): {r['time_per_step_after_first']:.3f} s/step (load {load[0]:.2f})")
        rows[linear]["speedup"] = (
            rows[linear][1]["time_per_step_after_first"] / rows[linear][2]["time_per_step_after_first"]
        )
    targets = [
        {
            "name": f"speedup 1 -> 2 ranks at ~1e5 dofs ({linear})",
            "required": ">= 1.7",
            "measured": rows[linear]["speedup"],
            "met": rows[linear]["speedup"] >= 1.7,
        }
        for linear in rows
    ]
    common.write_result(
        NAME,
        {
            "nx": args.nx,
            "steps": steps,
            "rows": rows,
            "targets": targets,
            "note": "valid only on an otherwise idle machine with >= 2 free cores",
        },
        started,
    )
    plt = common.pyplot()

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for i, linear in enumerate(rows):
        t = [rows[linear][n]["time_per_step_after_first"] for n in (1, 2)]
        ax.bar([i - 0.18, i + 0.18], t, width=0.34, color=["C0", "C1"])
        ax.text(i, max(t) * 1.02, f"x{rows[linear]['speedup']:.2f}", ha="center")
    ax.set_xticks(range(len(rows)), list(rows))
    ax.set(ylabel="s per step (blue 1 rank, orange 2)", title=f"1 vs 2 ranks, {rows['mumps'][1]['dofs']} dofs")
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
