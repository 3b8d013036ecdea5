"""Paper Fig. 2c-e: energy per cell f(A), energy density F(c) and the ground-state phase diagram.

Every curve is the energy density of epimech.physics.energy (the one the FE forms use) evaluated at
M = (A/pi) e^{c Theta} by epimech.analysis.stability.EnergyLandscape; thresholds and ground states are found
from that energy numerically (ufl.diff curvatures, minimisation over c) and compared with the closed
forms of docs/stability.md.

(c) f = A F(A, c=0) against A for gamma0 pi^{1/2} = -0.5, 0, 0.5, 1, 1.5, K = 1, 2 pi kappa0 = 0.4,
    A0 = 1 (not printed in the paper; A0 only adds -K A0 A + const to f, so it tilts the curves but
    leaves d^2 f/dA^2, and hence the concave (area-unstable) range A < (gamma0 pi^{1/2} / 4K)^{2/3},
    unchanged).
(d) F(c) at A = 1 for gamma0 (pi/A)^{1/2} = 1, 0, -1, -1.5, 2 pi kappa0 / A = 0.6 (K = A0 = 1: the
    area term vanishes at A = A0 and is constant in c anyway). Zero-order (Eq. 7) energy, with the
    exact perimeter dashed.
(e) Regimes on a (gamma0_bar, kappa0_bar) grid from the energy, with the closed-form boundaries
    gamma0_bar = 4/pi^{1/2} and gamma0_bar = -4 pi^{1/2} kappa0_bar. Also writes
    stability_area_threshold.png: the area threshold against c, corrected vs the paper's printed form.

    python demos/fig2cde_energy_landscape.py [--out DIR] [--quick]
"""

from __future__ import annotations

import math
import time

import matplotlib
import numpy as np

from epimech import _dolfinx  # noqa: F401

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import scipy.optimize
from matplotlib.colors import ListedColormap

from epimech.analysis import stability as st
from epimech.gallery.figures import demo_arguments, save_png
from epimech.run.output.writers import write_json

from mpi4py import MPI

SQRT_PI = math.sqrt(math.pi)
REGIME_COLOURS = ("#d9ead3", "#f4cccc", "#cfe2f3")  # homogeneous, area-unstable, elongated


def fig2c(out, quick: bool, iso: st.EnergyLandscape, exact: st.EnergyLandscape) -> dict:
    K, A0, kappa0 = 1.0, 1.0, 0.4 / (2.0 * math.pi)
    A = np.linspace(0.005, 2.0, 100 if quick else 400)
    curves = []
    fig, ax = plt.subplots(figsize=(4.6, 3.6))
    for i, g in enumerate((-0.5, 0.0, 0.5, 1.0, 1.5)):
        kw = {"K": K, "A0": A0, "gamma0": g / SQRT_PI, "kappa0": kappa0}
        v = iso.along(A, 0.0, **kw)
        f_exact = exact.along(A, 0.0, **kw)["f"]
        f_AA = lambda a, kw=kw: iso.evaluate(a, 0.0, **kw)["f_AA"]  # noqa: E731
        A_c = scipy.optimize.brentq(f_AA, 1e-6, 10.0, xtol=1e-14) if f_AA(1e-6) < 0 else None
        A_eq = None  # minimum of f over A > 0 (pressure-free area), if interior
        fA = v["f_A"]
        j = np.flatnonzero((fA[:-1] < 0) & (fA[1:] >= 0))
        if j.size:
            A_eq = scipy.optimize.brentq(lambda a, kw=kw: iso.evaluate(a, 0.0, **kw)["f_A"], A[j[-1]], A[j[-1] + 1])
        concave = v["f_AA"] < 0
        col = f"C{i}"
        ax.plot(np.where(concave, np.nan, A), v["f"], "-", color=col, label=f"{g:+.1f}")
        ax.plot(np.where(concave, A, np.nan), v["f"], ":", color=col, lw=2)
        if A_c is not None:
            ax.plot([A_c], [iso.evaluate(A_c, 0.0, **kw)["f"]], "o", color=col, ms=3.5)
        curves.append(
            {
                "gamma0_sqrt_pi": g,
                "gamma0": kw["gamma0"],
                "f": v["f"],
                "d2f_dA2": v["f_AA"],
                "concave": concave,
                "A_inflection": A_c,
                "A_inflection_closed": (g / (4.0 * K)) ** (2.0 / 3.0) if g > 0 else None,
                "A_min": A_eq,
                "max_abs_f_exact_minus_f_isotropic": float(np.max(np.abs(f_exact - v["f"]))),
            }
        )
    ax.set_xlabel("cell area $A$")
    ax.set_ylabel("energy per cell $f = A\\,F(A, c=0)$")
    ax.set_xlim(0, A[-1])
    ax.legend(title=r"$\gamma_0\pi^{1/2}$", fontsize=8, title_fontsize=8)
    ax.set_title("Fig. 2c: $K = 1$, $2\\pi\\kappa_0 = 0.4$, $A_0 = 1$; dotted: $f'' < 0$", fontsize=9)
    fig.tight_layout()
    save_png(fig, out / "fig2c.png")
    data = {
        "figure": "2c",
        "energy": "isotropic (Eq. 7)",
        "c": 0.0,
        "K": K,
        "A0": A0,
        "kappa0": kappa0,
        "two_pi_kappa0": 0.4,
        "A": A,
        "curves": curves,
        "note": "A0 is not printed in the paper; A0 = 1 (the reduced unit). At c = 0 all perimeters "
        "coincide: the exact-perimeter energy gives the same f (max difference stored per curve).",
    }
    write_json(out / "fig2c.json", data, MPI.COMM_SELF)
    return data


def fig2d(out, quick: bool, iso: st.EnergyLandscape, exact: st.EnergyLandscape) -> dict:
    A, K, A0 = 1.0, 1.0, 1.0
    kappa0 = 0.6 * A / (2.0 * math.pi)
    c = np.linspace(-2.0, 2.0, 101 if quick else 401)
    curves = []
    fig, ax = plt.subplots(figsize=(4.6, 3.6))
    for i, g in enumerate((1.0, 0.0, -1.0, -1.5)):
        kw = {"K": K, "A0": A0, "gamma0": g / math.sqrt(math.pi / A), "kappa0": kappa0}
        F_iso = iso.along(A, c, **kw)["F"]
        F_ex = exact.along(A, c, **kw)["F"]
        gb, kb = st.reduced(A, K, kw["gamma0"], kappa0)
        entry = {"gamma0_sqrt_pi_over_A": g, "gamma0": kw["gamma0"], "F_isotropic": F_iso, "F_exact": F_ex}
        for name, land in (("isotropic", iso), ("exact", exact)):
            gs = st.ground_state(land, A, **kw)
            entry[f"c_star_{name}"] = gs.c_star
            entry[f"c_star_{name}_closed"] = st.elongation_closed(gb, kb, name)
            entry[f"regime_{name}"] = gs.regime
        col = f"C{i}"
        ax.plot(c, F_iso, "-", color=col, label=f"{g:+.1f}")
        ax.plot(c, F_ex, "--", color=col, lw=0.9)
        cs = entry["c_star_isotropic"]
        if cs > 0:
            Fs = iso.evaluate(A, cs, **kw)["F"]
            ax.plot([-cs, cs], [Fs, Fs], "o", color=col, ms=3.5)
        curves.append(entry)
    ax.set_xlabel("cell shape anisotropy $c$")
    ax.set_ylabel("energy density $F(c)$ at fixed $A$")
    ax.legend(title=r"$\gamma_0(\pi/A)^{1/2}$", fontsize=8, title_fontsize=8, loc="upper center")
    ax.set_title("Fig. 2d: $2\\pi\\kappa_0/A = 0.6$, $A = 1$; dashed: exact perimeter", fontsize=9)
    fig.tight_layout()
    save_png(fig, out / "fig2d.png")
    data = {
        "figure": "2d",
        "A": A,
        "K": K,
        "A0": A0,
        "kappa0": kappa0,
        "two_pi_kappa0_over_A": 0.6,
        "c": c,
        "shape_threshold_gamma0_sqrt_pi_over_A": -2.0 * 0.6,
        "curves": curves,
    }
    write_json(out / "fig2d.json", data, MPI.COMM_SELF)
    return data


def fig2e(out, quick: bool, iso: st.EnergyLandscape) -> dict:
    g = np.linspace(-2.0, 3.0, 41 if quick else 126)
    k = np.linspace(0.0, 0.25, 21 if quick else 63)
    t0 = time.perf_counter()
    codes = st.phase_diagram(g, k, iso, n_scan=25 if quick else 49)
    seconds = time.perf_counter() - t0
    closed = np.array([[st.REGIMES.index(st.regime_closed(gb, kb)) for gb in g] for kb in k])
    mismatch = np.argwhere(codes != closed)
    fig, ax = plt.subplots(figsize=(4.6, 3.6))
    dg, dk = g[1] - g[0], k[1] - k[0]
    ax.imshow(
        codes,
        origin="lower",
        aspect="auto",
        cmap=ListedColormap(REGIME_COLOURS),
        vmin=-0.5,
        vmax=2.5,
        extent=(g[0] - dg / 2, g[-1] + dg / 2, k[0] - dk / 2, k[-1] + dk / 2),
        interpolation="nearest",
    )
    kk = np.linspace(0.0, k[-1], 50)
    g_area = float(st.area_threshold_closed(0.0))
    ax.axvline(g_area, color="k", lw=1.2)
    ax.plot(st.shape_threshold_closed(kk), kk, "k-", lw=1.2, label="closed form")
    ch = st.area_threshold_closed(0.0, "euler2", True)
    ax.axvline(ch, color="0.4", lw=0.8, ls="--")
    ax.plot(
        st.shape_threshold_closed(kk, "euler2", True),
        kk,
        color="0.4",
        lw=0.8,
        ls="--",
        label="with hexagon factor $c_h$",
    )
    ax.text(0.2, 0.2, "homogeneous", ha="center", fontsize=9)
    ax.text(2.65, 0.12, "area-\nunstable", ha="center", fontsize=9)
    ax.text(-1.45, 0.05, "elongated", ha="center", fontsize=9)
    ax.set_xlim(g[0] - dg / 2, g[-1] + dg / 2)
    ax.set_ylim(k[0], k[-1] + dk / 2)
    ax.set_xlabel(r"$\bar\gamma_0 = \gamma_0 / K A^{3/2}$")
    ax.set_ylabel(r"$\bar\kappa_0 = \kappa_0 / K A$")
    ax.set_title("Fig. 2e: ground state (shading: from the energy)", fontsize=9)
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.42, 0.02))
    fig.tight_layout()
    save_png(fig, out / "fig2e.png")
    data = {
        "figure": "2e",
        "energy": "isotropic (Eq. 7)",
        "regimes": list(st.REGIMES),
        "gamma0_bar": g,
        "kappa0_bar": k,
        "regime_numerical": codes,
        "regime_closed": closed,
        "n_mismatch": int(len(mismatch)),
        "mismatch_indices": mismatch,
        "area_threshold_gamma0_bar": g_area,
        "area_threshold_formula": "4 / sqrt(pi)",
        "shape_threshold_formula": "-4 sqrt(pi) kappa0_bar",
        "hexagon_factor_area_threshold": float(ch),
        "seconds": seconds,
    }
    write_json(out / "fig2e.json", data, MPI.COMM_SELF)
    return data


def area_threshold_vs_c(out, quick: bool, lands: dict) -> dict:
    """The corrected area threshold gamma0_bar < 8 / l(c) against the paper's printed 4 / (pi^1/2 cosh c)."""
    c = np.linspace(0.0, 2.5, 11 if quick else 26)
    data = {"c": c, "printed": st.area_threshold_printed(c)}
    fig, ax = plt.subplots(figsize=(4.6, 3.4))
    for i, (name, land) in enumerate(lands.items()):
        num = np.array([st.area_threshold(land, 1.0, x, K=1.0) for x in c])
        cf = st.area_threshold_closed(c, name)
        data[f"numerical_{name}"], data[f"closed_{name}"] = num, cf
        ax.plot(c, cf, "-", color=f"C{i}", label=f"closed form, {name}")
        ax.plot(c, num, "o", color=f"C{i}", ms=3, mfc="none")
    ax.plot(c, data["printed"], "k:", label=r"printed $4/(\pi^{1/2}\cosh c)$")
    ax.set_xlabel("$c$")
    ax.set_ylabel(r"area threshold $\bar\gamma_0$")
    ax.set_title("Area stability $\\bar\\gamma_0 < 8/l(c)$ (circles: ufl.diff)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, out / "stability_area_threshold.png")
    write_json(out / "stability_area_threshold.json", data, MPI.COMM_SELF)
    return data


def main() -> None:
    args = demo_arguments(__doc__.splitlines()[0])
    lands = {name: st.EnergyLandscape(name) for name in ("isotropic", "euler2", "exact")}
    c = fig2c(args.out, args.quick, lands["isotropic"], lands["exact"])
    d = fig2d(args.out, args.quick, lands["isotropic"], lands["exact"])
    e = fig2e(args.out, args.quick, lands["isotropic"])
    area_threshold_vs_c(args.out, args.quick, lands)
    print(
        "fig2c: inflection A_c (numerical / closed) = "
        + ", ".join(f"{x['A_inflection']:.4f}/{x['A_inflection_closed']:.4f}" for x in c["curves"] if x["A_inflection"])
    )
    print(
        "fig2d: c* isotropic = "
        + ", ".join(f"{x['c_star_isotropic']:.4f}" for x in d["curves"])
        + "; exact = "
        + ", ".join(f"{x['c_star_exact']:.4f}" for x in d["curves"])
    )
    print(
        f"fig2e: {e['regime_numerical'].size} grid points in {e['seconds']:.1f} s, "
        f"{e['n_mismatch']} differ from the closed-form regimes"
    )


if __name__ == "__main__":
    main()
