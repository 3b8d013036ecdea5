"""The uniform-field path against the 2D finite-element run at equal accuracy, on the
stretch-relaxation scene (uniform flow: both solve the same problem; error: max over t of
|c - c_ref| against the reduced equation). The 2D run is the scene as shipped (8 x 8, midpoint,
dt = 0.02; also 32 x 32 in the full run); the uniform run takes the largest dt (halving from
0.02) whose error is at most the 2D run's. Times: the time loops (run.json wall_time) and the
whole runs. Target: the uniform path >= 100x faster. The uniform run is
:class:`epimech.run.uniform.run.UniformRun` (a batch of one point), the 2D run
:class:`epimech.run.fem.simulation.Simulation`; both through ``runner.run_loaded``.

On a code without ``solver.kind = "uniform"`` the script records that it was
skipped and exits 0.

    python benchmarks/uniform_vs_2d.py [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import common
import numpy as np

NAME = "uniform_vs_2d"


def error_of(out: Path) -> float:
    import h5py

    from epimech.analysis.closed_forms import stretch_c
    from epimech.physics.parameters import DEFAULTS

    with h5py.File(out / "series.h5") as f:
        t, c = f["t"][...], f["c"][...]
    return float(np.max(np.abs(c - stretch_c(t, DEFAULTS, 1.0, 5.0))))


def run(overrides: list[str], out: Path) -> tuple[float, float, float]:
    """(error, time loop, whole run incl. set-up and outputs) with the solver the scene names."""
    from epimech.run import runner
    from epimech.scene.schema import load_scene

    scene = load_scene(common.ROOT / "demos/scenes/stretch_relaxation.toml", ["output.interval=0", *overrides])
    t0 = time.perf_counter()
    summary = runner.run_loaded(scene, out, force=True, progress=False)
    return error_of(out), summary.wall_time, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    started = common.machine()
    from epimech.scene.schema import SCHEMA

    if "uniform" not in (SCHEMA["solver"]["kind"].choices or ()):
        common.log("solver.kind = 'uniform' is not on this branch (issue 3): skipped")
        common.write_result(
            NAME,
            {
                "status": "skipped",
                "reason": "solver.kind = 'uniform' not available",
                "targets": [
                    {
                        "name": "uniform path vs 2D run at equal accuracy",
                        "required": ">= 100x faster",
                        "measured": None,
                        "met": None,
                    }
                ],
            },
            started,
        )
        return
    tmp = Path(tempfile.mkdtemp(prefix="epimech-hom-"))
    run([], tmp / "warm-up-2d")  # compile both paths once: timings below are warm
    run(["solver.kind='uniform'"], tmp / "warm-up-hom")
    fem = {}
    for nx in (8,) if args.quick else (8, 32):
        e, loop, total = run([f"geometry.nx={nx}", f"geometry.ny={nx}"], tmp / f"fem-{nx}")
        fem[nx] = {"error": e, "time_loop": loop, "time_total": total}
        common.log(f"2D run {nx} x {nx}: error {e:.3e}, time loop {loop:.2f} s, total {total:.2f} s")
    e2d = fem[8]["error"]
    rows = []
    dt = 0.02
    while True:
        e, loop, total = run(["solver.kind='uniform'", f"time.dt={dt}"], tmp / f"hom-{dt}")
        rows.append({"dt": dt, "error": e, "time_loop": loop, "time_total": total})
        common.log(f"uniform dt {dt:.4g}: error {e:.3e}, time loop {loop:.3f} s, total {total:.3f} s")
        if e <= e2d * (1 + 1e-6) or dt < 1e-4:
            break
        dt /= 2
    best = rows[-1]
    ratios = {
        f"{nx}x{nx}": {"time_loop": f["time_loop"] / best["time_loop"], "total": f["time_total"] / best["time_total"]}
        for nx, f in fem.items()
    }
    ratio = ratios["8x8"]["time_loop"]
    common.write_result(
        NAME,
        {
            "status": "measured",
            "fem": fem,
            "uniform": rows,
            "ratios": ratios,
            "note": "the stretch flow is uniform: the 2D error is the same on any mesh; the scene ships with 8 x 8",
            "targets": [
                {
                    "name": "uniform path vs 2D run (scene's 8 x 8) at equal accuracy",
                    "required": ">= 100x faster",
                    "measured": ratio,
                    "met": ratio >= 100,
                }
            ],
        },
        started,
    )
    t2d = fem[8]["time_loop"]
    plt = common.pyplot()

    fig, ax = plt.subplots(figsize=(5, 3.6))
    ax.loglog([r["time_loop"] for r in rows], [r["error"] for r in rows], "o-", label="uniform (dt halved)")
    ax.loglog([t2d], [e2d], "s", label="2D, 8 x 8")
    ax.set(xlabel="time loop (s)", ylabel="max_t |c - c_ref|", title=f"uniform vs 2D: x{ratio:.0f}")
    ax.legend()
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
