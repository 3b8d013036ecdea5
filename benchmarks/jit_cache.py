"""JIT compilation with a cold and a warm FFCx cache, and a check that a second run of a scene
compiles nothing.

The cache lives where DOLFINx puts it, $XDG_CACHE_HOME/fenics (~/.cache/fenics by default); for
the cold run this script points XDG_CACHE_HOME at an empty directory, runs the scene three times
(in fresh processes) and records the set-up time (forms, expressions, solver: run.json's
compile_time), the total time and the files in the cache after each run. The second and third
runs must add no file (every form and expression is a cache hit).

    python benchmarks/jit_cache.py [--quick] [--scene PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import common

NAME = "jit_cache"


def cache_files(cache: Path) -> set[str]:
    return {str(p.relative_to(cache)) for p in cache.rglob("*") if p.is_file()}


def timed_run(label: str, scene: str, cache: Path, env: dict[str, str]) -> dict[str, Any]:
    """One ``epimech run`` in a fresh process: its set-up time and what it added to the FFCx cache."""
    out = Path(tempfile.mkdtemp(prefix="epimech-jit-run-")) / "run"
    before = cache_files(cache) if cache.exists() else set()
    t0 = time.perf_counter()
    command = ["run", scene, "--out", str(out), "--no-progress", "--set", "time.t_end=0.1"]
    subprocess.run(
        [sys.executable, "-m", "epimech.cli", *command], check=True, env=env, cwd=common.ROOT, capture_output=True
    )
    total = time.perf_counter() - t0
    info = json.loads((out / "run.json").read_text())
    new = sorted(cache_files(cache) - before)
    common.log(
        f"{label:10s} set-up {info['compile_time']:6.2f} s, process {total:6.2f} s, {len(new)} cache files added"
    )
    return {
        "run": label,
        "setup_time": info["compile_time"],
        "process_time": total,
        "cache_files_added": len(new),
        "compiled_modules_added": sum(f.endswith(".so") for f in new),
    }


def plot(runs: list[dict[str, Any]]) -> None:
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.bar([r["run"] for r in runs], [r["setup_time"] for r in runs], color=["C3", "C2", "C2"])
    for i, r in enumerate(runs):
        label = f"{r['setup_time']:.2f} s\n+{r['compiled_modules_added']} .so"
        ax.text(i, r["setup_time"], label, ha="center", va="bottom", fontsize=8)
    ax.set(ylabel="set-up time (s)", title="JIT: cold vs warm FFCx cache")
    common.save_figure(fig, NAME)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="(same; the runs are short)")
    ap.add_argument("--scene", default="demos/scenes/stretch_relaxation.toml")
    args = ap.parse_args()
    started = common.machine()
    cache_home = Path(tempfile.mkdtemp(prefix="epimech-jit-"))
    env = {**os.environ, "XDG_CACHE_HOME": str(cache_home), "OMP_NUM_THREADS": "1"}
    runs = [timed_run(label, args.scene, cache_home / "fenics", env) for label in ("cold", "warm", "warm again")]
    targets = [
        {
            "name": "a second run of a scene compiles nothing (cache hit)",
            "required": "0 files added",
            "measured": [r["cache_files_added"] for r in runs[1:]],
            "met": all(r["cache_files_added"] == 0 for r in runs[1:]),
        }
    ]
    result = {
        "scene": args.scene,
        "cache_dir": "$XDG_CACHE_HOME/fenics (temporary)",
        "runs": runs,
        "cold_over_warm": runs[0]["setup_time"] / runs[1]["setup_time"],
        "targets": targets,
    }
    common.write_result(NAME, result, started)
    plot(runs)


if __name__ == "__main__":
    main()
