"""Drawing helpers shared by the sweep command and the figure demos: cell ellipses and flow arrows."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def ellipse_axes(M: np.ndarray) -> tuple[float, float, float]:
    """(a, b, angle in degrees) of the ellipse x^T M^-1 x = 1: semi-axes sqrt of the eigenvalues of M."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    a, b = np.sqrt(np.maximum(w[::-1], 0.0))
    return float(a), float(b), float(np.degrees(np.arctan2(V[1, 1], V[0, 1])))


def draw_cell(ax, x: float, y: float, M: np.ndarray, size: float, **kw) -> None:
    """A cell ellipse of shape M at (x, y), scaled so that a circle of area pi M0 has diameter ``size``."""
    from matplotlib.patches import Ellipse

    a, b, ang = ellipse_axes(M)
    r0 = np.sqrt(a * b)
    style = {"facecolor": "#9ecae1", "edgecolor": "#08519c", "lw": 0.8} | kw
    ax.add_patch(Ellipse((x, y), size * a / r0, size * b / r0, angle=ang, **style))


def draw_flow(ax, x: float, y: float, grad_v: np.ndarray, offset: float, length: float, scale: float, **kw) -> None:
    """Arrows along the principal axes of D = sym grad v, starting ``offset`` from (x, y): pointing
    outward along extension, inward along contraction; length ``length`` * |rate| / ``scale``."""
    D = 0.5 * (grad_v + grad_v.T)
    if not np.all(np.isfinite(D)) or scale <= 0:
        return
    w, V = np.linalg.eigh(D)
    style = {"color": "#cb181d", "width": 0.006, "head_width": 0.03, "length_includes_head": True} | kw
    for lam, e in zip(w, V.T):
        ell = length * abs(lam) / scale
        if ell < 1e-2 * length:
            continue
        for sgn in (1.0, -1.0):
            near = np.array([x, y]) + sgn * e * offset
            far = near + sgn * e * ell
            base, tip = (near, far) if lam > 0 else (far, near)
            d = tip - base
            ax.arrow(base[0], base[1], d[0], d[1], **style)


def cell_grid(ax, xs: Sequence[float], ys: Sequence[float], Ms: Sequence[np.ndarray], grad_vs: Sequence[np.ndarray],
              spacing: tuple[float, float]) -> None:
    """Ellipses and flow arrows at every (x, y) of a parameter grid with the given spacing."""
    size = 0.45 * min(spacing)
    rates = [np.abs(np.linalg.eigvalsh(0.5 * (g + g.T))).max() for g in grad_vs if np.all(np.isfinite(g))]
    scale = max(rates) if rates else 0.0
    for x, y, M, g in zip(xs, ys, Ms, grad_vs):
        if np.all(np.isfinite(M)):
            draw_cell(ax, x, y, M, size)
        draw_flow(ax, x, y, g, 0.6 * size, 0.45 * size, scale, width=0.01 * min(spacing),
                  head_width=0.06 * min(spacing))
