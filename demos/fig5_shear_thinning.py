"""Fig. 5 (b-f): the tissue as a shear-thinning fluid in plane Couette flow. Shear rate against the
driving stress (b), effective viscosity 2 sigma_b / gamma_dot against the shear rate (c), cell
anisotropy c (d) and orientation theta (e) against sigma_b, and cell shapes (f). Markers: uniform-field
runs of demos/scenes/shear_flow.toml through `epimech.run.sweep.sweep`; lines: the re-derived closed form
(docs/applications.md), checked at every point.

    python demos/fig5_shear_thinning.py [--out DIR] [--quick]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from epimech.analysis import closed_forms as cf
from epimech.gallery.figures import demo_arguments, save_csv, save_png, sweep_rows
from epimech.plotting import draw_cell
from epimech.run.sweep.sweep import tensors
from epimech.scene.schema import load_scene

from mpi4py import MPI

SCENE = Path(__file__).resolve().parent / "scenes" / "shear_flow.toml"
args = demo_arguments(__doc__.splitlines()[0])
n = 8 if args.quick else 24
overrides = ["solver.kind=uniform", "time.t_end=400.0", "time.steady_tol=1e-12", "time.dt=0.1"]
rows = sweep_rows(
    SCENE, overrides, {"loading.sigma_b": {"start": 0.02, "stop": 30.0, "num": n, "spacing": "log"}}, "fig5"
)
if MPI.COMM_WORLD.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = load_scene(SCENE, overrides).model.as_table()
    sb = np.array([r["loading.sigma_b"] for r in rows])
    gd = np.array([r["grad_v_xy"] for r in rows])
    c = np.array([r["c"] for r in rows])
    th = np.array([r["theta"] for r in rows])
    ref = [cf.shear_passive_at(s, p) for s in sb]
    err = max(
        max(abs(g - q["gamma_dot"]) / q["gamma_dot"], abs(ci - q["c"])) for g, ci, q in zip(gd, c, ref, strict=True)
    )
    line = cf.shear_passive(np.linspace(1e-4, cf.c_infinity(p) * (1 - 1e-9), 400) ** 1.0, p)
    keep = (line["sigma_b"] >= sb.min() * 0.8) & (line["sigma_b"] <= sb.max() * 1.2)
    fig, axs = plt.subplots(2, 3, figsize=(11, 6.6))
    (b, cc, d), (e, f, g) = axs
    b.loglog(line["sigma_b"][keep], line["gamma_dot"][keep], "k-", lw=1, label="closed form")
    b.loglog(sb, gd, "o", ms=4, label="uniform runs")
    b.set(xlabel=r"$\sigma_b$", ylabel=r"$\dot\gamma$", title="(b) shear rate")
    b.loglog(sb, 2 * sb / (p["eta"] + p["eta1"] * (1 - p["nu1"]) ** 2), ":", color="0.5", label=r"$\eta_{eff}(0)$")
    b.loglog(sb, 2 * sb / p["eta"], "--", color="0.5", label=r"$\eta$")
    b.legend(fontsize=7)
    cc.semilogx(line["gamma_dot"][keep], line["eta_eff"][keep], "k-", lw=1)
    cc.semilogx(gd, 2 * sb / gd, "o", ms=4)
    cc.axhline(p["eta"], color="0.5", ls="--", lw=0.8)
    cc.set(xlabel=r"$\dot\gamma$", ylabel=r"$\eta_{eff} = 2\sigma_b/\dot\gamma$", title="(c) shear thinning")
    d.semilogx(line["sigma_b"][keep], line["c"][keep], "k-", lw=1)
    d.semilogx(sb, c, "o", ms=4)
    d.axhline(cf.c_infinity(p), color="0.5", ls="--", lw=0.8)
    d.text(sb.min(), cf.c_infinity(p) * 0.93, r"$\tanh c_\infty = 1-\nu_1$", fontsize=8)
    d.set(xlabel=r"$\sigma_b$", ylabel="$c$", title="(d) cell anisotropy")
    e.semilogx(line["sigma_b"][keep], np.degrees(line["theta"][keep]), "k-", lw=1)
    e.semilogx(sb, np.degrees(th), "o", ms=4)
    e.set(xlabel=r"$\sigma_b$", ylabel=r"$\theta$ (degrees)", title="(e) cell orientation")
    pick = np.unique(np.linspace(0, len(rows) - 1, 6).round().astype(int))
    Ms = tensors(rows, "M")
    stretch = max(float(np.sqrt(np.linalg.eigvalsh(Ms[i]).max() / np.linalg.eigvalsh(Ms[i]).min())) for i in pick)
    for k, i in enumerate(pick):
        draw_cell(f, k, 0.0, Ms[i], 0.9 / np.sqrt(stretch))  # the longest cell just fits its slot
        f.text(k, -0.75, f"{sb[i]:.2g}", ha="center", fontsize=8)
    f.set_xlim(-0.7, len(pick) - 0.3)
    f.set_ylim(-1.0, 0.8)
    f.set_aspect("equal")
    f.set_xticks([])
    f.set_yticks([])
    f.set_title(r"(f) cells at $\sigma_b$ = ...")
    g.axis("off")
    g.text(
        0.0,
        0.9,
        "Parameters (Fig. 3 units, $\\tau_r = 1$):\n"
        f"$\\Gamma(0) = 0.5$, $\\eta_1 = {p['eta1']:g}$, $\\nu_1 = {p['nu1']:g}$, $\\eta = {p['eta']:g}$\n\n"
        f"max deviation from the closed form: {err:.1e}",
        va="top",
        fontsize=9,
    )
    fig.tight_layout()
    save_png(fig, args.out / "fig5_shear_thinning.png", dpi=90)
    save_csv(
        args.out / "fig5_shear_thinning.csv",
        {
            "sigma_b": sb,
            "gamma_dot": gd,
            "eta_eff": 2 * sb / gd,
            "c": c,
            "theta": th,
            "gamma_dot_closed_form": [q["gamma_dot"] for q in ref],
            "c_closed_form": [q["c"] for q in ref],
            "theta_closed_form": [q["theta"] for q in ref],
        },
    )
    print(f"fig5: {len(rows)} points, max deviation from the closed form {err:.2e}")
    assert err < 1e-7
