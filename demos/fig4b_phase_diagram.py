"""Fig. 4b: steady cell shape (ellipses) and tissue flow (arrows) of active contraction-elongation
over the plane (-zetaQ dmu, betaQ dmu) on a 101 x 101 grid, with the lines c = 0 and d_x v_x = 0
taken from the data (the zero contours of the signed elongation c cos 2 theta and of d_x v_x), and
their slopes against the closed forms of docs/applications.md (c = 0: (1 - nu1)/eta, the paper's
green line). Every point is a uniform-field run of demos/scenes/contraction_elongation.toml; the
sweep integrates them in batches (`epimech.run.sweep.sweep`, MPI: `mpiexec -n 2 python ...`); the closed
forms (a root-finder, 13 ms a point) are checked on the 11 x 11 subset drawn as cells.

    python demos/fig4b_phase_diagram.py [--out DIR] [--quick]
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from epimech.analysis import closed_forms as cf
from epimech.gallery.figures import demo_arguments, save_csv, save_png, sweep_rows
from epimech.plotting import draw_cell, draw_flow
from epimech.run.sweep.sweep import tensors
from epimech.scene.schema import load_scene

from mpi4py import MPI

SCENE = Path(__file__).resolve().parent / "scenes" / "contraction_elongation.toml"
args = demo_arguments(__doc__.splitlines()[0])
n = 21 if args.quick else 101
amp = 1.0
overrides = [
    "solver.kind=uniform",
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
t0 = time.perf_counter()
rows = sweep_rows(SCENE, overrides, grid, "fig4b")
wall = time.perf_counter() - t0


def zero_line_slope(X, Y, F) -> float:
    """Slope through the origin of the zero contour of F on the grid (least squares on its vertices)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    cs = ax.contour(X, Y, F, levels=[0.0])
    pts = np.concatenate([p for p in cs.allsegs[0] if len(p)])
    plt.close(fig)
    return float(np.dot(pts[:, 0], pts[:, 1]) / np.dot(pts[:, 0], pts[:, 0]))


if MPI.COMM_WORLD.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = load_scene(SCENE, overrides).model.as_table()
    x = np.array([-r["model.zetaQ"] for r in rows])  # -zetaQ dmu (contractile to the right)
    y = np.array([r["model.betaQ"] for r in rows])
    signed_c = np.array([r["c"] * np.cos(2 * r["theta"]) for r in rows])  # > 0: elongated along x
    dxvx = np.array([r["grad_v_xx"] for r in rows])
    order = np.lexsort((x, y))  # a (y, x) grid for the contours
    stride = max(1, (n - 1) // 10)  # ellipses, arrows and the closed-form check on an 11 x 11 subset
    sub = list(order.reshape(n, n)[::stride, ::stride].ravel())
    ref = {j: cf.ce_steady({**p, "zetaQ": rows[j]["model.zetaQ"], "betaQ": rows[j]["model.betaQ"]}) for j in sub}
    err_c = max(abs(rows[j]["c"] - q["c"]) for j, q in ref.items())
    err_g = max(abs(rows[j]["grad_v_xx"] - q["dxvx"]) for j, q in ref.items())
    X, Y = x[order].reshape(n, n), y[order].reshape(n, n)
    Fc, Fg = signed_c[order].reshape(n, n), dxvx[order].reshape(n, n)
    slopes = {"c_zero": zero_line_slope(X, Y, Fc), "flow_zero": zero_line_slope(X, Y, Fg)}
    closed = cf.ce_flow_line_slopes(p)
    dx, dy = 2 * amp / (n - 1), 0.8 * amp / (n - 1)
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    ax.pcolormesh(
        X, Y * dx / dy, Fg, cmap="RdBu_r", shading="nearest", vmin=-np.abs(Fg).max(), vmax=np.abs(Fg).max(), alpha=0.35
    )
    Ms, gs = tensors(rows, "M"), tensors(rows, "grad_v")
    rate = max(np.abs(np.linalg.eigvalsh(0.5 * (gs[j] + gs[j].T))).max() for j in sub)
    s = 0.42 * stride
    for j in sub:
        draw_cell(ax, x[j], y[j] * dx / dy, Ms[j], s * dx)
        draw_flow(
            ax,
            x[j],
            y[j] * dx / dy,
            gs[j],
            0.26 * stride * dx,
            0.2 * stride * dx,
            rate,
            width=0.012 * stride * dx,
            head_width=0.07 * stride * dx,
        )
    ax.contour(X, Y * dx / dy, Fc, levels=[0.0], colors="#238b45", linewidths=2)
    ax.contour(X, Y * dx / dy, Fg, levels=[0.0], colors="#cb181d", linewidths=1.2, linestyles="--")
    ax.plot(
        [],
        [],
        color="#238b45",
        lw=2,
        label=rf"$c = 0$ (data): slope {slopes['c_zero']:.4f}, $(1-\nu_1)/\eta$ = {closed['c_zero']:.4f}",
    )
    ax.plot(
        [],
        [],
        color="#cb181d",
        lw=1.2,
        ls="--",
        label=rf"$\partial_x v_x = 0$ (data): slope {slopes['flow_zero']:.4f} ({closed['flow_zero']:.4f})",
    )
    ax.axhline(0, color="0.6", lw=0.6)
    ax.axvline(0, color="0.6", lw=0.6)
    ticks_y = np.linspace(-0.4 * amp, 0.4 * amp, 5)
    ax.set_yticks(ticks_y * dx / dy, [f"{t:.2g}" for t in ticks_y])
    ax.set_xlim(-amp * 1.08, amp * 1.08)
    ax.set_ylim(-0.4 * amp * dx / dy * 1.08, 0.4 * amp * dx / dy * 1.08)
    ax.set_aspect("equal")
    ax.set_xlabel(r"$-\zeta_Q \Delta\mu$ (contractile along $n$ $\to$)")
    ax.set_ylabel(r"$\beta_Q \Delta\mu$")
    ax.set_title(
        rf"CE, $n = (0, 1)$, $\eta = {p['eta']:g}$, $\nu_1 = {p['nu1']:g}$: {n} x {n} uniform runs; "
        r"colour: $\partial_x v_x$",
        fontsize=9,
    )
    ax.legend(loc="lower left", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    save_png(fig, args.out / "fig4b_phase_diagram.png", dpi=100)
    save_csv(
        args.out / "fig4b_phase_diagram.csv",
        {
            "zetaQ_dmu": [r["model.zetaQ"] for r in rows],
            "betaQ_dmu": y,
            "c": [r["c"] for r in rows],
            "theta": [r["theta"] for r in rows],
            "dxvx": dxvx,
            "c_closed_form": [ref[j]["c"] if j in ref else np.nan for j in range(len(rows))],
            "dxvx_closed_form": [ref[j]["dxvx"] if j in ref else np.nan for j in range(len(rows))],
        },
    )
    lines = (
        f"c = 0 {slopes['c_zero']:.5f} (closed form {closed['c_zero']:.5f}), "
        f"d_x v_x = 0 {slopes['flow_zero']:.5f} (closed form {closed['flow_zero']:.5f})"
    )
    print(
        f"fig4b: {len(rows)} points in {wall:.3g} s on {MPI.COMM_WORLD.size} rank(s); at {len(ref)}: "
        f"max |c - closed form| = {err_c:.2e}, max |d_x v_x - closed form| = {err_g:.2e}; "
        f"zero-line slopes from the data: {lines}"
    )
    assert err_c < 1e-8 and err_g < 1e-8
    assert abs(slopes["c_zero"] - closed["c_zero"]) < 2e-2 * abs(closed["c_zero"])
    assert abs(slopes["flow_zero"] - closed["flow_zero"]) < 2e-2 * abs(closed["flow_zero"])
