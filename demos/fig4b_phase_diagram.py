"""Fig. 4b: steady cell shape (ellipses) and tissue flow (arrows) of active contraction-elongation
over the plane (-zetaQ dmu, betaQ dmu), with the lines c = 0 (slope (1 - nu1)/eta, the paper's
green line) and d_x v_x = 0. Every point is a uniform-field run of
demos/scenes/contraction_elongation.toml through `epimech.run.sweep` (MPI: `mpiexec -n 2 python ...`);
the closed forms of docs/applications.md are checked at every point.

    python demos/fig4b_phase_diagram.py [--out DIR] [--quick]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from epimech.analysis import closed_forms as cf
from epimech.gallery.figures import demo_arguments, save_csv, save_png, sweep_rows
from epimech.plotting import draw_cell, draw_flow
from epimech.run.sweep import tensors
from epimech.scene.schema import load_scene

from mpi4py import MPI

SCENE = Path(__file__).resolve().parent / "scenes" / "contraction_elongation.toml"
args = demo_arguments(__doc__.splitlines()[0])
n = 5 if args.quick else 9
amp = 1.0
overrides = [
    "solver.kind=homogeneous",
    "time.t_end=200.0",
    "time.steady_tol=1e-12",
    "model.dmu=1.0",
    "model.zeta2=0.0",
    "model.beta2=0.0",
]
grid = {
    "model.zetaQ": {"start": amp, "stop": -amp, "num": n},
    "model.betaQ": {"start": -0.4 * amp, "stop": 0.4 * amp, "num": n},
}
rows = sweep_rows(SCENE, overrides, grid, "fig4b")
if MPI.COMM_WORLD.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = load_scene(SCENE, overrides).model.as_table()
    x = np.array([-r["model.zetaQ"] for r in rows])  # -zetaQ dmu (contractile to the right)
    y = np.array([r["model.betaQ"] for r in rows])
    Ms, gs = tensors(rows, "M"), tensors(rows, "grad_v")
    ref = [cf.ce_steady({**p, "zetaQ": r["model.zetaQ"], "betaQ": r["model.betaQ"]}) for r in rows]
    err_c = max(abs(r["c"] - q["c"]) for r, q in zip(rows, ref, strict=True))
    err_g = max(abs(r["grad_v_xx"] - q["dxvx"]) for r, q in zip(rows, ref, strict=True))
    dx, dy = 2 * amp / (n - 1), 0.8 * amp / (n - 1)
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    # plot in units where both grid spacings are 1, so that c = 0 cells are circles
    X, Y = x / dx, y / dy
    rate = max(np.abs(np.linalg.eigvalsh(0.5 * (g + g.T))).max() for g in gs)
    for xi, yi, M, g in zip(X, Y, Ms, gs, strict=True):
        draw_cell(ax, xi, yi, M, 0.42)
        draw_flow(ax, xi, yi, g, 0.26, 0.2, rate, width=0.012, head_width=0.07)
    s = cf.ce_flow_line_slopes(p)
    xl = np.linspace(-amp, amp, 3)
    ax.plot(xl / dx, s["c_zero"] * xl / dy, color="#238b45", lw=2, label=r"$c = 0$: slope $(1-\nu_1)/\eta$")
    ax.plot(xl / dx, s["flow_zero"] * xl / dy, color="#cb181d", lw=1.2, ls="--", label=r"$\partial_x v_x = 0$")
    ax.axhline(0, color="0.6", lw=0.6)
    ax.axvline(0, color="0.6", lw=0.6)
    ticks_x = np.linspace(-amp, amp, 5)
    ticks_y = np.linspace(-0.4 * amp, 0.4 * amp, 5)
    ax.set_xticks(ticks_x / dx, [f"{t:.2g}" for t in ticks_x])
    ax.set_yticks(ticks_y / dy, [f"{t:.2g}" for t in ticks_y])
    ax.set_xlim(X.min() - 0.7, X.max() + 0.7)
    ax.set_ylim(Y.min() - 0.7, Y.max() + 0.7)
    ax.set_aspect("equal")
    ax.set_xlabel(r"$-\zeta_Q \Delta\mu$ (contractile along $n$ $\to$)")
    ax.set_ylabel(r"$\beta_Q \Delta\mu$")
    ax.set_title(rf"CE, $n = (0, 1)$, $\eta = {p['eta']:g}$, $\nu_1 = {p['nu1']:g}$: cells and flow", fontsize=10)
    ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    save_png(fig, args.out / "fig4b_phase_diagram.png", dpi=100)
    save_csv(
        args.out / "fig4b_phase_diagram.csv",
        {
            "zetaQ_dmu": [r["model.zetaQ"] for r in rows],
            "betaQ_dmu": y,
            "c": [r["c"] for r in rows],
            "theta": [r["theta"] for r in rows],
            "dxvx": [r["grad_v_xx"] for r in rows],
            "c_closed_form": [q["c"] for q in ref],
            "dxvx_closed_form": [q["dxvx"] for q in ref],
        },
    )
    print(f"fig4b: {len(rows)} points, max |c - closed form| = {err_c:.2e}, max |d_x v_x - closed form| = {err_g:.2e}")
    assert err_c < 1e-8 and err_g < 1e-8
