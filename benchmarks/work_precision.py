"""Work-precision: error against wall time over dt, h, time scheme (BE, BDF2, midpoint, adaptive)
and the degree of M, on the stretch-relaxation scene (paper Fig. 3; error: max over t of
|c - c_ref| against the reduced equation, Eq. 18) and on the manufactured solution
(L2 error of M and v at t_end against the exact fields).

Target: adaptive BDF2 reaches fixed-step backward Euler's error (at the scene's dt = 0.02) in at
least 10x less time.

    python benchmarks/work_precision.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from itertools import pairwise
from pathlib import Path

import common
import numpy as np

NAME = "work_precision"


def stretch_case(label: str, overrides: list[str], tmp: Path) -> dict:
    import h5py

    from epimech.analysis.closed_forms import stretch_c
    from epimech.physics.parameters import DEFAULTS

    out = tmp / label.replace(" ", "_").replace("=", "")
    t0 = time.perf_counter()
    info = common.timed_run(["output.series=true", *overrides], out)
    with h5py.File(out / "series.h5") as f:
        t, c = f["t"][...], f["c"][...]
    err = float(np.max(np.abs(c - stretch_c(t, DEFAULTS, 1.0, 5.0))))
    row = {
        "label": label,
        "overrides": overrides,
        "error": err,
        "wall_time": info["wall_time"],
        "total_time": time.perf_counter() - t0,
        "steps": info["steps"],
        "dofs": info["dofs"],
        "newton_iterations": info["newton_iterations"],
        "rejections": info.get("rejections", 0),
    }
    common.log(f"  stretch {label:34s} err {err:.3e}  time {info['wall_time']:7.2f} s  steps {info['steps']}")
    return row


def mms_case(label: str, **kw) -> dict:
    from epimech.analysis import manufactured as mms

    r = mms.run(**kw)
    row = {
        "label": label,
        **{k: v for k, v in kw.items() if k != "exact"},
        "error_M": r.errors["M"],
        "error_v": r.errors["v"],
        "error_p": r.errors.get("p"),
        "wall_time": r.wall_time,
        "steps": r.steps,
        "dofs": r.dofs,
        "newton_iterations": r.newton_iterations,
        "rejections": r.rejections,
    }
    common.log(f"  mms {label:38s} err M {r.errors['M']:.3e} v {r.errors['v']:.3e}  time {r.wall_time:7.2f} s")
    return row


def time_to_reach(points: list[dict], err: float, key: str = "error") -> float | None:
    """Wall time at which a work-precision curve (sorted by error) reaches ``err`` (log-log interpolation)."""
    pts = sorted((p[key], p["wall_time"]) for p in points)
    if not pts or pts[0][0] > err:
        return None
    if pts[-1][0] <= err:
        return min(t for e, t in pts)
    for (e0, t0), (e1, t1) in pairwise(pts):
        if e0 <= err <= e1:
            s = (math.log(err) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return float(math.exp(math.log(t0) + s * (math.log(t1) - math.log(t0))))
    return None


def stretch_cases(q: bool, tmp: Path) -> dict[str, list[dict]]:
    """The stretch-relaxation scene (t_end = 6): fixed steps per scheme, adaptive steps, h and M P2."""
    nx = 8
    base = [f"geometry.nx={nx}", f"geometry.ny={nx}"]
    stretch: dict[str, list[dict]] = {}
    common.log("stretch-relaxation scene (t_end = 6)")
    dts = [0.04, 0.02, 0.01] if q else [0.08, 0.04, 0.02, 0.01, 0.005]
    for scheme in ("backward_euler", "bdf2", "midpoint"):
        stretch[scheme] = [
            stretch_case(f"{scheme} dt={dt}", base + [f"time.scheme='{scheme}'", f"time.dt={dt}"], tmp)
            for dt in (dts if scheme == "backward_euler" else dts[:-1])
        ]
    tols = [1e-3, 1e-4, 1e-5] if q else [3e-3, 1e-3, 1e-4, 1e-5, 1e-6]
    for scheme in ("bdf2", "midpoint"):
        stretch[f"adaptive {scheme}"] = [
            stretch_case(
                f"adaptive {scheme} tol={tol}",
                base + [f"time.scheme='{scheme}'", "time.adaptive=true", f"time.tolerance={tol}", "time.dt=0.001"],
                tmp,
            )
            for tol in (tols if scheme == "bdf2" else tols[1:-1])
        ]
    stretch["midpoint, h"] = [
        stretch_case(f"midpoint dt=0.02 nx={n}", [f"geometry.nx={n}", f"geometry.ny={n}", "time.dt=0.02"], tmp)
        for n in ((4, 8, 16) if q else (4, 8, 16, 32))
    ]
    stretch["midpoint, M P2"] = [
        stretch_case(f"midpoint dt={dt} M P2", base + [f"time.dt={dt}", "discretisation.M_degree=2"], tmp)
        for dt in dts[:-1]
    ]
    return stretch


def manufactured_cases(q: bool) -> dict[str, list[dict]]:
    """The manufactured solution (vortex on a stretching domain, t_end = 0.4) per scheme and grid."""
    common.log("manufactured solution (vortex on a stretching domain, t_end = 0.4)")
    mms: dict[str, list[dict]] = {}
    T = 0.4
    grid = (8, 16) if q else (8, 16, 32)
    mdts = (0.1, 0.05) if q else (0.1, 0.05, 0.025)
    for scheme in ("backward_euler", "bdf2", "midpoint"):
        for n in grid:
            mms[f"{scheme} nx={n}"] = [
                mms_case(f"{scheme} nx={n} dt={dt}", nx=n, dt=dt, t_end=T, scheme=scheme) for dt in mdts
            ]
    for n in grid:
        mms[f"adaptive bdf2 nx={n}"] = [
            mms_case(
                f"adaptive bdf2 nx={n} tol={tol}", nx=n, dt=0.005, t_end=T, scheme="bdf2", adaptive=True, tolerance=tol
            )
            for tol in ((1e-3, 1e-4) if q else (1e-3, 1e-4, 1e-5))
        ]
        mms[f"midpoint M P2 nx={n}"] = [
            mms_case(f"midpoint M P2 nx={n} dt={dt}", nx=n, dt=dt, t_end=T, scheme="midpoint", M_degree=2)
            for dt in mdts
        ]
    return mms


def adaptive_vs_backward_euler(stretch: dict[str, list[dict]]) -> dict[str, dict]:
    """Per backward-Euler dt: the time adaptive BDF2 takes to reach BE's error, and the ratio."""
    ratios = {}
    for r in stretch["backward_euler"]:
        t_ad = time_to_reach(stretch["adaptive bdf2"], r["error"])
        ratios[r["overrides"][-1]] = {
            "be_error": r["error"],
            "be_time": r["wall_time"],
            "adaptive_time": t_ad,
            "ratio": r["wall_time"] / t_ad if t_ad else None,
        }
    return ratios


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer and coarser cases (~3 min)")
    args = ap.parse_args()
    started = common.machine()
    tmp = Path(tempfile.mkdtemp(prefix="epimech-wp-"))
    stretch = stretch_cases(args.quick, tmp)
    mms = manufactured_cases(args.quick)
    # target: adaptive BDF2 against fixed-step BE at the scene's dt (and at every BE dt)
    ratios = adaptive_vs_backward_euler(stretch)
    target = ratios.get("time.dt=0.02", {})
    data = {
        "stretch": stretch,
        "mms": mms,
        "adaptive_bdf2_vs_be": ratios,
        "target": {
            "name": "adaptive BDF2 vs fixed-step BE (dt = 0.02): time ratio to reach BE's error",
            "required": ">= 10",
            "measured": target.get("ratio"),
            "met": bool(target.get("ratio") and target["ratio"] >= 10),
        },
        "quick": args.quick,
    }
    common.write_result(NAME, data, started)
    plot(stretch, mms)


def plot(stretch: dict, mms: dict) -> None:
    plt = common.pyplot()
    if plt is None:
        return

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.4))
    for label, rows in stretch.items():
        ax[0].loglog(
            [r["wall_time"] for r in rows],
            [r["error"] for r in rows],
            "o-" if "adaptive" not in label else "s--",
            label=label,
            ms=4,
        )
    ax[0].set(xlabel="wall time (s)", ylabel="max_t |c - c_ref|", title="stretch relaxation (8 x 8)")
    ax[0].legend(fontsize=7)
    for label, rows in mms.items():
        if "nx=16" not in label:
            continue
        ax[1].loglog(
            [r["wall_time"] for r in rows],
            [r["error_M"] for r in rows],
            "s--" if "adaptive" in label else "o-",
            label=label,
            ms=4,
        )
    ax[1].set(xlabel="wall time (s)", ylabel="||M - M_exact||_L2 at t_end", title="manufactured solution (16 x 16)")
    ax[1].legend(fontsize=7)
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
