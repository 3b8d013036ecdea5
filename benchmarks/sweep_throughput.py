"""Uniform-point throughput: one point at a time (``epimech run`` into a run directory per point,
each a batch of one) against batches of many points (:class:`epimech.run.uniform.batch.UniformBatch`,
the same stepper) over batch sizes, in one process; then the whole command
`mpiexec -n R epimech sweep demos/sweeps/fig4b_50x50.toml` for R = 1, 2 (Python start-up, parsing,
the table and sweep.png included). Points are Fig. 4b contraction-elongation runs to their steady
state (~110 steps each). Target: the 50 x 50 sweep in <= 10 s on 2 ranks.

    python benchmarks/sweep_throughput.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common

NAME = "sweep_throughput"
SWEEP = common.ROOT / "demos/sweeps/fig4b_50x50.toml"


def scenes(n: int) -> list:
    from epimech.scene.sweep_file import load_sweep

    return load_sweep(SWEEP).scenes[:n]


def single_rate(points: list, out: Path) -> float:
    """Points per second run one by one with run directories (`uniform_runs = true`)."""
    from epimech.run.runner import run_loaded

    cache: dict = {}
    run_loaded(points[0], out / "warm", progress=False, quiet=True, cache=cache)
    t0 = time.perf_counter()
    for i, s in enumerate(points):
        run_loaded(s, out / f"p{i}", progress=False, quiet=True, cache=cache)
    return len(points) / (time.perf_counter() - t0)


def batched_rate(points: list, size: int) -> float:
    """Points per second in batches of ``size`` (the set-up of each batch included)."""
    from epimech.run.uniform.batch import UniformBatch
    from epimech.run.uniform.rows import final_rows

    cache: dict = {}
    UniformBatch(points[:2], cache).run()  # compiled problem loaded once
    t0 = time.perf_counter()
    for k in range(0, len(points), size):
        final_rows(UniformBatch(points[k : k + size], cache).run())
    return len(points) / (time.perf_counter() - t0)


def whole_sweep(ranks: int, out: Path) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(common.ROOT)}
    mpiexec = Path(sys.executable).with_name("mpiexec")
    cmd = [str(mpiexec), "-n", str(ranks), sys.executable, "-m", "epimech.cli", "sweep", str(SWEEP)]
    t0 = time.perf_counter()
    subprocess.run([*cmd, "--out", str(out), "--no-progress"], env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    started = common.machine()
    tmp = Path(tempfile.mkdtemp(prefix="epimech-sweep-"))
    pts = scenes(2500)
    single = single_rate(pts[: 10 if args.quick else 40], tmp)
    common.log(f"one point at a time (run directories): {single:.1f} points/s")
    sizes = [1, 10, 100, 1000] if args.quick else [1, 4, 16, 64, 256, 1024, 2500]
    batched = {}
    for size in sizes:
        sub = pts[: max(size, 20 if size == 1 else size)]
        batched[size] = batched_rate(sub, size)
        common.log(f"batches of {size}: {batched[size]:.1f} points/s")
    whole = {}
    for ranks in (1, 2):
        whole[ranks] = whole_sweep(ranks, tmp / f"sweep-{ranks}")
        common.log(f"mpiexec -n {ranks} epimech sweep (2500 points): {whole[ranks]:.2f} s")
    best = max(batched.values())
    common.write_result(
        NAME,
        {
            "status": "measured",
            "points": "Fig. 4b contraction-elongation to the steady state (steady_tol 1e-12), ~110 steps each",
            "single_points_per_s": single,
            "batched_points_per_s": batched,
            "batched_over_single": best / single,
            "whole_sweep_s": whole,
            "targets": [
                {
                    "name": "mpiexec -n 2 epimech sweep of a 50 x 50 Fig. 4b grid (whole command)",
                    "required": "<= 10 s",
                    "measured": whole[2],
                    "met": whole[2] <= 10.0,
                }
            ],
        },
        started,
    )
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    ax.semilogx(list(batched), list(batched.values()), "o-", label="batched (1 rank)")
    ax.axhline(single, color="C1", ls="--", label="one point at a time")
    ax.set(xlabel="batch size (points)", ylabel="points per second", title=f"uniform points: x{best / single:.0f}")
    ax.legend()
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
