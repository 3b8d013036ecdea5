"""Vertex-model validation of the coarse-grained stress (paper Fig. 2a,b and Fig. S2, SI Sec. A.2).

For each kappa0 / (K A0) and gamma0 / (K A0^(3/2)) the periodic tissue is loaded quasi-statically
with sigma_ex = diag(s, 0), s = 0 -> max(sigmas) in steps of ``sigma_step``; at every target s
the equilibrium is coarse-grained and the microscopic (Batchelor) and macroscopic (sigma_e(M))
stresses are recorded, each split into P^ce and sigma^T, with the aspect ratio of M.

The demos ``demos/fig2ab_vertex_stress.py`` and ``demos/figS2_vertex_stress.py`` are thin
wrappers of :func:`run_demo`.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from epimech.console import emit
from epimech.vertex.coarse_graining import MacroscopicStress, compare_stress
from epimech.vertex.relaxation import RelaxationError, TanglingError, load
from epimech.vertex.tiling import PolygonTiling
from epimech.vertex.vertex_model import VertexParameters
from epimech.vertex.voronoi import hexagonal_tiling, lloyd_voronoi

#: The applied sigma_xx^ex of Fig. S2 (columns) and kappa0 / (K A0) (rows), SI Sec. A.2.
SIGMAS: tuple[float, ...] = (0.0, 0.02, 0.04)
KAPPAS: tuple[float, ...] = (0.02, 0.04)

#: Rigidity threshold of the regular hexagonal vertex model at A = A0, in units of kappa_bar:
#: the junction tension gamma0 + 2 kappa0 L vanishes when gamma0 = -2 kappa0 sqrt(8 sqrt 3 A).
HEXAGON_THRESHOLD = 2.0 * math.sqrt(8.0 * math.sqrt(3.0))


@dataclass(frozen=True)
class SweepSettings:
    """What is simulated: tiling, gamma grid, loading path, parameters K, A0."""

    n_cells: int = 256
    tiling: str = "voronoi"
    seed: int = 1
    lloyd_iterations: int = 200
    n_gamma: int = 12
    gamma_min_factor: float = 0.98
    gamma_max: float = 0.2
    sigmas: tuple[float, ...] = SIGMAS
    kappas: tuple[float, ...] = KAPPAS
    sigma_step: float = 0.01
    K: float = 10.0
    A0: float = 1.0

    def quick(self) -> SweepSettings:
        """A reduced run for the gallery: 100 cells, 5 gamma values."""
        return replace(self, n_cells=100, lloyd_iterations=60, n_gamma=5)


def gamma_grid(kappa_bar: float, n: int, gamma_max: float = 0.2, min_factor: float = 0.98) -> np.ndarray:
    """n values of gamma0 / (K A0^(3/2)) from just above the rigidity threshold to ``gamma_max``.

    The lowest is ``-min_factor * HEXAGON_THRESHOLD * kappa_bar`` (below the threshold the tissue
    is floppy and, without T1 transitions, crumples); the spacing is quadratic, denser near the
    threshold where the aspect ratio varies fastest.
    """
    lo = -min_factor * HEXAGON_THRESHOLD * kappa_bar
    return lo + (gamma_max - lo) * np.linspace(0.0, 1.0, n) ** 2


def initial_tiling(s: SweepSettings) -> PolygonTiling:
    """The seeded initial tiling of cell area A0: Lloyd-relaxed Voronoi, or regular hexagons."""
    if s.tiling == "voronoi":
        return lloyd_voronoi(s.n_cells, seed=s.seed, iterations=s.lloyd_iterations, cell_area=s.A0)
    if s.tiling == "hexagonal":
        side = math.sqrt(2.0 * s.A0 / (3.0 * math.sqrt(3.0)))
        n = max(2, round(math.sqrt(s.n_cells) / 2)) * 2
        return hexagonal_tiling(n, n, side)
    raise ValueError(f"tiling = {s.tiling!r}: expected 'voronoi' or 'hexagonal'")


def loading_path(sigmas: Sequence[float], step: float) -> tuple[list[float], list[int]]:
    """(levels 0 -> max(sigmas) by at most ``step``, index of each target sigma in the levels)."""
    targets = sorted(set(float(s) for s in sigmas))
    if targets[0] < 0.0:
        raise ValueError(f"sigmas = {list(sigmas)}: the loading path starts at 0 and needs sigma_xx >= 0")
    levels = [0.0]
    for t in targets:
        n = max(1, math.ceil((t - levels[-1]) / step - 1e-9)) if t > levels[-1] else 0
        levels += [levels[-1] + (t - levels[-1]) * k / n for k in range(1, n + 1)]
    return levels, [int(np.argmin(np.abs(np.array(levels) - t))) for t in targets]


def _split(prefix: str, s: Any) -> dict[str, float]:
    return {
        f"P_ce_{prefix}": s.P_ce,
        f"sigmaT_xx_{prefix}": float(s.tension[0, 0]),
        f"sigmaT_yy_{prefix}": float(s.tension[1, 1]),
        f"sigmaT_xy_{prefix}": float(s.tension[0, 1]),
    }


def sweep(s: SweepSettings, macroscopic: MacroscopicStress | None = None) -> list[dict[str, Any]]:
    """One record (a flat dict, see :func:`write_data`) per (kappa_bar, gamma_bar, sigma_xx)."""
    macro = MacroscopicStress() if macroscopic is None else macroscopic
    tiling = initial_tiling(s)
    levels, targets = loading_path(s.sigmas, s.sigma_step)
    records: list[dict[str, Any]] = []
    for kb in s.kappas:
        for gb in gamma_grid(kb, s.n_gamma, s.gamma_max, s.gamma_min_factor):
            params = VertexParameters.reduced(float(gb), kb, K=s.K, A0=s.A0)
            base = {"kappa_bar": kb, "gamma_bar": float(gb)}
            t0 = time.perf_counter()
            try:
                eqs = load(tiling, params, [np.diag([x, 0.0]) for x in levels])
                error = ""
            except (TanglingError, RelaxationError) as e:
                eqs, error = e.completed, str(e)
            seconds = time.perf_counter() - t0
            for sig, i in zip(sorted(set(s.sigmas)), targets, strict=True):
                rec = dict(base, sigma_xx=sig)
                if i >= len(eqs):
                    records.append(dict(rec, status=f"failed: {error}"))
                    continue
                eq = eqs[i]
                c = compare_stress(eq.tiling, params, macro)
                records.append(
                    dict(
                        rec,
                        status="ok",
                        **_split("micro", c.microscopic),
                        **_split("macro", c.macroscopic),
                        aspect_ratio=c.aspect_ratio,
                        exp_2c=c.aspect_ratio**2,
                        mean_cell_aspect_ratio=c.mean_cell_aspect_ratio,
                        stress_residual=eq.stress_residual,
                        lbfgs_iterations=eq.iterations,
                        seconds_for_path=seconds,
                    )
                )
    return records


def disagreement(rec: dict[str, Any], K: float = 10.0, A0: float = 1.0) -> dict[str, float]:
    """|macro - micro| of P^ce and of sigma^T (largest component), in units of K A0."""
    scale = K * A0
    dp = abs(rec["P_ce_macro"] - rec["P_ce_micro"])
    dt = max(abs(rec[f"sigmaT_{c}_macro"] - rec[f"sigmaT_{c}_micro"]) for c in ("xx", "yy", "xy"))
    return {"P_ce": dp / scale, "sigmaT": dt / scale}


#: Aspect-ratio bins of :func:`agreement_table`.
ASPECT_BINS: tuple[float, ...] = (1.0, 1.05, 1.2, 1.6)


def agreement_table(
    records: list[dict[str, Any]], K: float = 10.0, A0: float = 1.0, bins: Sequence[float] = ASPECT_BINS
) -> list[dict[str, Any]]:
    """Largest |macro - micro| of P^ce and sigma^T (units of K A0) per aspect-ratio bin [lo, hi)."""
    rows = []
    ok = [r for r in records if r["status"] == "ok"]
    for lo, hi in pairwise(bins):
        inside = [disagreement(r, K, A0) for r in ok if lo <= r["aspect_ratio"] < hi]
        if inside:
            rows.append(
                {
                    "aspect_ratio": [lo, hi],
                    "points": len(inside),
                    "max_dP_ce": max(d["P_ce"] for d in inside),
                    "max_dsigmaT": max(d["sigmaT"] for d in inside),
                }
            )
    return rows


def write_data(records: list[dict[str, Any]], settings: SweepSettings, stem: Path) -> list[Path]:
    """``stem``.json (settings, agreement table, records) and ``stem``.csv (records) beside the figure."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    js, cs = stem.with_suffix(".json"), stem.with_suffix(".csv")
    summary = agreement_table(records, settings.K, settings.A0)
    js.write_text(json.dumps({"settings": asdict(settings), "agreement": summary, "records": records}, indent=1))
    keys = sorted(
        {k for r in records for k in r}, key=lambda k: (k != "kappa_bar", k != "gamma_bar", k != "sigma_xx", k)
    )
    with cs.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(records)
    return [js, cs]


_CURVES = (
    ("P_ce", r"$P^{\rm ce}$", "tab:blue", "o"),
    ("sigmaT_xx", r"$\sigma^{\rm T}_{xx}$", "tab:red", "s"),
    ("sigmaT_yy", r"$\sigma^{\rm T}_{yy}$", "tab:green", "D"),
)


def plot(
    records: list[dict[str, Any]], kappas: Sequence[float], sigmas: Sequence[float], path: Path, title: str = ""
) -> Path:
    """Panels (rows kappa_bar, columns sigma_xx): microscopic lines, macroscopic symbols, aspect ratio (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        len(kappas), len(sigmas), figsize=(4.2 * len(sigmas), 3.4 * len(kappas)), squeeze=False, constrained_layout=True
    )
    for (r, kb), (c, sig) in ((a, b) for a in enumerate(kappas) for b in enumerate(sigmas)):
        ax = axes[r, c]
        rows = sorted(
            (x for x in records if x["kappa_bar"] == kb and x["sigma_xx"] == sig and x["status"] == "ok"),
            key=lambda x: x["gamma_bar"],
        )
        g = [x["gamma_bar"] for x in rows]
        for (key, label, color, marker), style in zip(_CURVES, ("-", "--", ":"), strict=True):
            ax.plot(
                g,
                [x[f"{key}_micro"] for x in rows],
                style,
                color=color,
                lw=2.2 if style == "-" else 1.4,
                label=f"{label} CVM",
            )
            ax.plot(
                g,
                [x[f"{key}_macro"] for x in rows],
                marker,
                color=color,
                mfc="none",
                ms=5,
                ls="none",
                label=f"{label} from $M$",
            )
        ax.set_xlabel(r"$\gamma_0 / K A_0^{3/2}$")
        ax.set_ylabel("stress")
        letter = chr(ord("a") + r * len(sigmas) + c)
        ax.set_title(rf"({letter}) $\kappa_0/KA_0 = {kb:g}$, $\sigma^{{\rm ex}}_{{xx}} = {sig:g}$", fontsize=10)
        ax2 = ax.twinx()
        ax2.plot(g, [x["aspect_ratio"] for x in rows], "^", color="goldenrod", ms=5, label="aspect ratio $e^c$")
        ax2.set_ylabel("aspect ratio $a/b = e^{c}$", color="goldenrod")
        ax2.set_ylim(0.95, max([1.2] + [1.05 * x["aspect_ratio"] for x in rows]))
        failed = [
            x["gamma_bar"] for x in records if x["kappa_bar"] == kb and x["sigma_xx"] == sig and x["status"] != "ok"
        ]
        for gf in failed:
            ax.axvline(gf, color="0.8", lw=0.8, ls=":")
        if r == 0 and c == 0:
            h1, l1 = ax.get_legend_handles_labels()
            h2, l2 = ax2.get_legend_handles_labels()
            ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


#: Where the demos write unless told (relative to the current directory; the committed gallery is
#: regenerated with ``--out docs/figures``).
DEFAULT_OUT = Path("results") / "figures"


def run_demo(
    name: str,
    kappas: Sequence[float],
    sigmas: Sequence[float],
    title: str,
    argv: list[str] | None = None,
    out: Path | None = None,
    quick: bool = False,
) -> list[Path]:
    """Command line of the figure demos; returns the files written (PNG, JSON, CSV)."""
    ap = argparse.ArgumentParser(prog=name, description=title)
    ap.add_argument("--quick", action="store_true", help="100 cells, 5 gamma values (well under a minute)")
    ap.add_argument("--out", type=Path, default=None, help=f"output folder (default {DEFAULT_OUT})")
    ap.add_argument("--cells", type=int, default=None, help="number of cells (default 256, quick 100)")
    ap.add_argument("--tiling", choices=("voronoi", "hexagonal"), default="voronoi")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--gammas", type=int, default=None, help="number of gamma values (default 12, quick 5)")
    args = ap.parse_args([] if argv is None else argv)  # a call from Python never reads sys.argv
    quick = quick or args.quick
    s = SweepSettings(kappas=tuple(kappas), sigmas=tuple(sigmas), tiling=args.tiling, seed=args.seed)
    s = s.quick() if quick else s
    s = replace(s, n_cells=args.cells or s.n_cells, n_gamma=args.gammas or s.n_gamma)
    folder = args.out or out or DEFAULT_OUT
    t0 = time.perf_counter()
    records = sweep(s)
    stem = folder / (name if s.tiling == "voronoi" else f"{name}_{s.tiling}")
    files = [
        plot(records, s.kappas, s.sigmas, stem.with_suffix(".png"), f"{title} ({s.n_cells} cells, {s.tiling})")
    ] + write_data(records, s, stem)
    ok = [r for r in records if r["status"] == "ok"]
    emit(f"{name}: {len(ok)}/{len(records)} points in {time.perf_counter() - t0:.1f} s -> {folder}")
    for row in agreement_table(records, s.K, s.A0):
        lo, hi = row["aspect_ratio"]
        emit(
            f"  aspect ratio [{lo:g}, {hi:g}): {row['points']:3d} points, max |dP^ce| = {row['max_dP_ce']:.4f} K A0, "
            f"max |dsigma^T| = {row['max_dsigmaT']:.4f} K A0"
        )
    return files
