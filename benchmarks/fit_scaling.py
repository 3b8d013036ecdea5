"""Fit time against the number of data rows: `epimech fit`'s least squares (no profiles) of eta1 and
nu1 to a stretch-relaxation curve c(t) of n = 1e2, 1e3, 1e4 rows on [0, 3] (the scene's dt = 0.05:
60 steps), made by the reduced equation Eq. 18 (scipy) plus noise 0.01. Per size: the wall time of
the fit, its model evaluations and the steps those evaluations took. Target: 1e4 rows in seconds.

    python benchmarks/fit_scaling.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import common
import numpy as np

NAME = "fit_scaling"
T_END, DT, SIGMA = 3.0, 0.05, 0.01
TRUE = {"M0": 1.0 / math.pi, "gamma0": 0.1128379167095513, "kappa0": 0.0636619772367581, "eta1": 1.0, "nu1": 0.1}
SCENE = f"""
[model]
M0 = {TRUE["M0"]!r}
gamma0 = {TRUE["gamma0"]!r}
kappa0 = {TRUE["kappa0"]!r}
eta1 = 1.0
nu1 = 0.1
[loading]
type = "stretch"
rate = 1.0
ratio = 2.0
[time]
t_end = {T_END}
dt = {DT}
[solver]
kind = "uniform"
"""
FIT = """[fit]
scene = "scene.toml"
data = "data.csv"
observables = ["c"]
[fit.parameters]
"model.eta1" = { initial = 2.0, min = 0.1, max = 10.0 }
"model.nu1" = { initial = 0.3, min = -0.5, max = 0.9 }
"""


def write_case(d: Path, rows: int) -> Path:
    """scene.toml, data.csv (rows of t, c) and fit.toml in ``d``; the fit file."""
    from epimech.analysis.closed_forms import stretch_c

    d.mkdir(parents=True)
    t = np.linspace(0.0, T_END, rows)
    c = stretch_c(t, TRUE, 1.0, 2.0) + np.random.default_rng(rows).normal(0.0, SIGMA, rows)
    (d / "scene.toml").write_text(SCENE)
    (d / "data.csv").write_text("t,c\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(t, c, strict=True)))
    (d / "fit.toml").write_text(FIT)
    return d / "fit.toml"


def timed_fit(path: Path) -> dict[str, Any]:
    """One fit (the evaluator's set-up and a first evaluation outside the timing, as `epimech fit`)."""
    from epimech.experiments.fit import RunEvaluator, fit_parameters
    from epimech.experiments.fit_file import load_fit

    from mpi4py import MPI

    spec = load_fit(path)
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        ev(np.array([p.initial for p in spec.parameters]))
        steps0 = getattr(ev, "steps", 0)
        t0 = time.perf_counter()
        res = fit_parameters(spec, ev)
        wall = time.perf_counter() - t0
    finally:
        ev.close()
    return {
        "rows": len(spec.data.t),
        "wall_time_s": wall,
        "evaluations": ev.evaluations,
        "steps": getattr(ev, "steps", 0) - steps0,  # 0: an evaluator that does not count them
        "status": res.status,
        "parameters": dict(zip(spec.keys, res.x.tolist(), strict=True)),
        "standard_errors": dict(zip(spec.keys, res.standard_errors.tolist(), strict=True)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1e2 and 1e3 rows only")
    args = ap.parse_args()
    started = common.machine()
    tmp = Path(tempfile.mkdtemp(prefix="epimech-fit-scaling-"))
    sizes = [100, 1000] if args.quick else [100, 1000, 10000]
    rows = []
    for n in sizes:
        rows.append(timed_fit(write_case(tmp / str(n), n)))
        r = rows[-1]
        common.log(f"{n} rows: {r['wall_time_s']:.2f} s, {r['evaluations']} evaluations, {r['steps']} steps")
    largest = rows[-1]
    common.write_result(
        NAME,
        {
            "status": "measured",
            "case": "eta1, nu1 from c(t) of the stretch-relaxation, t in [0, 3], dt = 0.05, noise 0.01",
            "sizes": rows,
            "time_exponent": common.fit_exponent(sizes, [r["wall_time_s"] for r in rows]),
            "targets": [
                {
                    "name": f"fit of {largest['rows']} rows (no profiles)",
                    "required": "<= 10 s",
                    "measured": largest["wall_time_s"],
                    "met": largest["wall_time_s"] <= 10.0,
                }
            ],
        },
        started,
    )
    plt = common.pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(9.5, 3.6))
    ax[0].loglog(sizes, [r["wall_time_s"] for r in rows], "o-")
    ax[0].set(xlabel="data rows", ylabel="s", title="fit wall time (no profiles)")
    ax[1].loglog(sizes, [r["steps"] / r["evaluations"] for r in rows], "o-", label="measured")
    ax[1].loglog(sizes, sizes, "k:", label="one step per row")
    ax[1].axhline(T_END / DT, color="C1", ls="--", label="t_end / dt")
    ax[1].set(xlabel="data rows", ylabel="steps", title="steps per model evaluation")
    ax[1].legend(fontsize=8)
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
