"""Manufactured-solution convergence, fine versions of tests/test_manufactured.py.

Spatial: the vortex on a stretching domain (Lagrangian frame; the tangential vortex on a fixed
mesh when ``discretisation.frame = "eulerian"`` exists), nx = 4 ... 64, implicit midpoint with
dt ~ h^1.5 (time error ~ dt^2 below the v error ~ h^3), M in P1 and P2: L2 errors of v, p, M and the
observed rates. Temporal: the affine solution (no spatial error) with backward Euler, BDF2 and
the implicit midpoint rule, dt = 0.2 ... 0.0125: errors and observed orders.

P3-P2 Taylor-Hood (``discretisation.v_degree = 3``) with M in P2 on the fixed mesh is one more study.

    python benchmarks/mms_convergence.py [--quick] [--case NAME ...]
"""

from __future__ import annotations

import argparse
import json
import math
from itertools import pairwise

import common

NAME = "mms_convergence"


def rates(rows: list[dict], key: str) -> list[float]:
    return [math.log2(a[key] / b[key]) for a, b in pairwise(rows)]


def spatial_cases(frames: list[str]) -> dict[str, dict]:
    """Named spatial studies: keyword arguments of ``mms.run`` (beyond nx, dt)."""
    cases = {f"{frame}, M P{deg}": {"M_degree": deg, "frame": frame} for frame in frames for deg in (1, 2)}
    # M in P2 on the Lagrangian (P1-geometry) mesh: the edge-midpoint nodes move with the mean of the
    # vertex velocities, not with the flow; with an affine flow (no vortex) they move exactly
    cases["lagrangian, M P2, affine flow"] = {"M_degree": 2, "affine": True}
    if "eulerian" in frames:  # P3-P2 Taylor-Hood: grad v third order, so M in P2 is not limited by it
        cases["eulerian, v P3, M P2"] = {"M_degree": 2, "frame": "eulerian", "v_degree": 3}
    return cases


def spatial_study(key: str, case: dict, grid: tuple[int, ...]) -> dict:
    from epimech.analysis import manufactured as mms

    kw = dict(case)
    if kw.pop("affine", False):
        kw["exact"] = mms.VortexSolution(amp=0.0)
        grid = grid[:-1]
    rows = []
    for nx in grid:
        dt = 0.1 / math.ceil(8 * max(1.0, nx / 16) ** 1.5)  # time error ~ dt^2 stays below h^3
        r = mms.run(nx, dt, 0.1, "midpoint", **kw)
        rows.append({"nx": nx, "h": 1.0 / nx, "dt": dt, "dofs": r.dofs, **r.errors, "wall_time": r.wall_time})
        common.log(f"{key} nx {nx:3d}: " + ", ".join(f"{k} {v:.3e}" for k, v in r.errors.items()))
    out = {"rows": rows, "rates": {f: rates(rows, f) for f in ("v", "p", "M")}}
    common.log(f"  rates {key}: " + ", ".join(f"{f} {[round(x, 2) for x in v]}" for f, v in out["rates"].items()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--case",
        nargs="*",
        default=None,
        help="run only these spatial studies and merge them into the existing results (no temporal)",
    )
    args = ap.parse_args()
    started = common.machine()
    from epimech.analysis import manufactured as mms

    grid = (4, 8, 16, 32) if args.quick else (4, 8, 16, 32, 64)
    frames = ["lagrangian"] + (["eulerian"] if mms.frame_available("eulerian") else [])
    cases = spatial_cases(frames)
    unknown = sorted(set(args.case or ()) - set(cases))
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {sorted(cases)}")
    if args.case is not None:
        existing = common.RESULTS / f"{NAME}.json"
        if not existing.exists():
            ap.error(f"--case merges into {existing}, which does not exist yet: run without --case first")
        previous = json.loads(existing.read_text())
        spatial = previous["spatial"] | {k: spatial_study(k, cases[k], grid) for k in args.case}
        doc = {
            k: v for k, v in previous.items() if k not in ("benchmark", "command", "machine_start", "load_average_end")
        }
        common.write_result(NAME, {**doc, "spatial": spatial, "merged_cases": args.case}, started)
        plot(spatial, previous["temporal"])
        return
    spatial = {k: spatial_study(k, c, grid) for k, c in cases.items()}
    temporal: dict[str, dict] = {}
    dts = (0.2, 0.1, 0.05, 0.025) if args.quick else (0.2, 0.1, 0.05, 0.025, 0.0125)
    for scheme in ("backward_euler", "bdf2", "midpoint"):
        rows = []
        for dt in dts:
            r = mms.run(2, dt, 0.8, scheme, exact=mms.AffineSolution())
            rows.append({"dt": dt, **r.errors})
        temporal[scheme] = {"rows": rows, "orders": {f: rates(rows, f) for f in ("v", "p", "M")}}
        common.log(
            f"{scheme}: orders "
            + ", ".join(f"{f} {[round(x, 2) for x in v]}" for f, v in temporal[scheme]["orders"].items())
        )
    common.write_result(
        NAME,
        {
            "spatial": spatial,
            "temporal": temporal,
            "quick": args.quick,
            "eulerian": "eulerian" in frames,
            "spatial_setup": "vortex, midpoint, t_end = 0.1, dt = 0.1 / ceil(8 max(1, nx/16)^1.5)",
            "temporal_setup": "affine solution, 2 x 2 mesh, t_end = 0.8",
        },
        started,
    )
    plot(spatial, temporal)


def plot(spatial: dict, temporal: dict) -> None:
    plt = common.pyplot()
    if plt is None:
        return

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    marks = {"v": "o", "p": "s", "M": "^"}
    for i, (key, d) in enumerate(spatial.items()):
        h = [r["h"] for r in d["rows"]]
        for f, m in marks.items():
            ax[0].loglog(
                h,
                [r[f] for r in d["rows"]],
                m + ("-" if "M P1" in key else "--"),
                color=f"C{i}",
                label=f"{f} ({key})",
                ms=4,
            )
    h = [r["h"] for r in next(iter(spatial.values()))["rows"]]
    for k, ls in ((2, ":"), (3, "-.")):
        ax[0].loglog(h, [0.5 * x**k for x in h], "k" + ls, lw=0.8, label=f"h^{k}")
    ax[0].set(xlabel="h", ylabel="L2 error", title="spatial convergence (vortex)")
    ax[0].legend(fontsize=6, ncol=2)
    for i, (scheme, d) in enumerate(temporal.items()):
        dt = [r["dt"] for r in d["rows"]]
        ax[1].loglog(dt, [r["M"] for r in d["rows"]], "o-", color=f"C{i}", label=f"M, {scheme}")
        ax[1].loglog(dt, [r["v"] for r in d["rows"]], "s--", color=f"C{i}", label=f"v, {scheme}", ms=4)
    ax[1].set(xlabel="dt", ylabel="L2 error at t_end", title="time orders (affine solution)")
    ax[1].legend(fontsize=7)
    common.save_figure(fig, NAME)


if __name__ == "__main__":
    main()
