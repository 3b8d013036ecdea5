"""Fig. S3: log-log plot of eta_eff - eta_eff^inf against the shear rate, with the gamma_dot^-2 law.
eta_eff^inf = eta; the re-derived amplitude is 4 Gamma(c_inf)^2 sinh^2 c_inf / eta1 (docs/applications.md).
Markers: uniform-field runs of demos/scenes/shear_flow.toml; the fitted slope over the largest rates
is printed and stored.

    python demos/figS3_shear_thinning.py [--out DIR] [--quick]
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from epimech.analysis import closed_forms as cf
from epimech.gallery.figures import demo_arguments, save_png, sweep_rows
from epimech.run.output.writers import jsonable
from epimech.scene.schema import load_scene

from mpi4py import MPI

SCENE = Path(__file__).resolve().parent / "scenes" / "shear_flow.toml"
args = demo_arguments(__doc__.splitlines()[0])
n = 6 if args.quick else 14
overrides = ["solver.kind=uniform", "time.t_end=400.0", "time.steady_tol=1e-13", "time.dt=0.05"]
rows = sweep_rows(
    SCENE,
    overrides,
    {"loading.sigma_b": {"start": 0.1, "stop": 400.0 if args.quick else 1000.0, "num": n, "spacing": "log"}},
    "figS3",
)
if MPI.COMM_WORLD.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = load_scene(SCENE, overrides).model.as_table()
    sb = np.array([r["loading.sigma_b"] for r in rows])
    gd = np.array([r["grad_v_xy"] for r in rows])
    dev = 2 * sb / gd - p["eta"]
    big = gd > 30.0
    slope = float(np.polyfit(np.log(gd[big]), np.log(dev[big]), 1)[0])
    A = cf.eta_eff_asymptote(p)
    line = cf.shear_passive(np.linspace(1e-3, cf.c_infinity(p) * (1 - 1e-12), 2000), p)
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    shown = line["gamma_dot"] < gd.max() * 3
    ax.loglog(line["gamma_dot"][shown], line["eta_eff"][shown] - p["eta"], "k-", lw=1, label="closed form")
    ax.loglog(gd, dev, "o", ms=5, label=f"uniform runs (slope {slope:.3f} for " + r"$\dot\gamma > 30$)")
    x = np.geomspace(gd.min(), gd.max() * 2, 10)
    ax.loglog(x, A / x**2, "--", color="#cb181d", label=r"$4\Gamma(c_\infty)^2\sinh^2 c_\infty/(\eta_1\dot\gamma^2)$")
    ax.set(
        xlabel=r"$\dot\gamma$",
        ylabel=r"$\eta_{eff} - \eta_{eff}^\infty$",
        ylim=(dev.min() / 3, (line["eta_eff"] - p["eta"]).max() * 2),
    )
    ax.legend(fontsize=7)
    ax.set_title("Fig. S3: approach to $\\eta_{eff}^\\infty = \\eta$", fontsize=10)
    fig.tight_layout()
    save_png(fig, args.out / "figS3_shear_thinning.png", dpi=100)
    (args.out / "figS3_shear_thinning.json").write_text(
        json.dumps(
            jsonable(
                {
                    "sigma_b": sb,
                    "gamma_dot": gd,
                    "eta_eff_minus_eta": dev,
                    "fitted_slope_gamma_dot_gt_30": slope,
                    "asymptote_amplitude": A,
                    "eta": p["eta"],
                    "nu1": p["nu1"],
                    "eta1": p["eta1"],
                }
            ),
            indent=1,
        )
        + "\n"
    )
    print(f"figS3: {len(rows)} points, fitted slope {slope:.4f} (gamma_dot > 30), amplitude {A:.4f}")
    assert abs(slope + 2) < 0.05
