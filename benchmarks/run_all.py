"""Run every benchmark and write benchmarks/results/summary.json: each target against its measured
value, the machine's load average, and where each benchmark's own JSON and PNG are.

    python benchmarks/run_all.py [--quick] [--only NAME ...]

Each benchmark runs in its own process (so each starts from a clean PETSc/MPI state; the JIT
benchmark needs its own cache anyway). Run it on an idle machine: the timings, and above all the
1 -> 2 rank speedup, are meaningless while other jobs load the cores (the load average is
recorded at the start of each benchmark).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
BENCHMARKS = (
    "jit_cache",
    "mms_convergence",
    "work_precision",
    "solver_scaling",
    "solver_robustness",
    "m_condensed",
    "newton_start",
    "jacobian_reuse",
    "mpi_speedup",
    "uniform_vs_2d",
    "sweep_throughput",
    "fit_scaling",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the quick variant of every benchmark")
    ap.add_argument("--only", nargs="*", default=None, choices=BENCHMARKS)
    args = ap.parse_args()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    summary = {
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "load_average_start": list(os.getloadavg()),
        "cpus": os.cpu_count(),
        "quick": args.quick,
        "benchmarks": {},
        "targets": [],
    }
    for name in args.only or BENCHMARKS:
        print(f"=== {name}", flush=True)
        t0 = time.perf_counter()
        cmd = [sys.executable, str(HERE / f"{name}.py")] + (["--quick"] if args.quick else [])
        r = subprocess.run(cmd, env=env, cwd=HERE.parent)
        entry = {
            "returncode": r.returncode,
            "wall_time": time.perf_counter() - t0,
            "json": f"benchmarks/results/{name}.json",
            "png": f"benchmarks/results/{name}.png",
        }
        path = RESULTS / f"{name}.json"
        if r.returncode == 0 and path.exists():
            doc = json.loads(path.read_text())
            entry["load_average_start"] = doc.get("machine_start", {}).get("load_average")
            for t in doc.get("targets", [doc["target"]] if "target" in doc else []):
                summary["targets"].append({"benchmark": name, **t})
        summary["benchmarks"][name] = entry
    summary["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    summary["load_average_end"] = list(os.getloadavg())
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"\n{'target':62s} {'required':>14s} {'measured':>12s}  met")
    for t in summary["targets"]:
        m = t.get("measured")
        ms = f"{m:.3g}" if isinstance(m, (int, float)) else str(m)
        print(f"{t['name'][:62]:62s} {t['required']:>14s} {ms:>12s}  {t.get('met')}")
    print(f"wrote {RESULTS / 'summary.json'}")


if __name__ == "__main__":
    main()
