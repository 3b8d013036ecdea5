"""shapes.png: cells coloured by c with bars along their major axis; principal stress directions.

Flagged cells are drawn grey and carry no bar. Bar lengths: c sqrt(A) / c_99 (left; c_99 the 99th
percentile of c, so that a strongly elongated cell's bar is about its diameter),
(sigma_1 - sigma_2) sqrt(A) / its 99th percentile (right, along the most tensile principal
direction, on cells coloured by the pressure). Colour scales span the 1st-99th percentiles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from epimech.experiments.cell_shapes import CellTable


def _per_pixel(labels: np.ndarray, ids: np.ndarray, values: np.ndarray, flagged: np.ndarray) -> np.ndarray:
    lut = np.full(int(ids[-1]) + 1, np.nan)
    lut[ids] = np.where(flagged, np.nan, values)
    out = lut[labels]
    out[labels == 0] = np.nan
    return out


def _bars(ax, xy: np.ndarray, angle: np.ndarray, length: np.ndarray, color: str) -> None:
    d = 0.5 * length[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    segs = np.stack([xy - d, xy + d], axis=1)
    from matplotlib.collections import LineCollection

    ax.add_collection(LineCollection(segs, colors=color, linewidths=1.2))


def plot_shapes(labels: np.ndarray, table: CellTable, pixel_size: float, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = table.geometry
    H, W = labels.shape
    extent = (0.0, W * pixel_size, 0.0, H * pixel_size)
    ok = ~g.flagged
    size = np.sqrt(g.area)
    lam, vec = np.linalg.eigh(table.sigma)  # ascending: the last is the most tensile
    stress_angle = np.arctan2(vec[:, 1, 1], vec[:, 0, 1])
    dev = lam[:, 1] - lam[:, 0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2 * H / max(W, 1) + 0.8), squeeze=True)
    cmaps = ("viridis", "coolwarm")
    panels = (
        (table.c, table.theta, table.c, "cell elongation c (bars: major axis)", "c"),
        (table.pressure, stress_angle, dev, "pressure -tr(sigma_e)/2 (bars: max principal stress)", "pressure"),
    )
    for ax, cmap, (colour, angle, length, name, label) in zip(axes, cmaps, panels, strict=True):
        img = _per_pixel(labels, g.ids, colour, g.flagged)
        bg = np.where(np.isnan(img) & (labels > 0), 0.8, np.nan)  # flagged cells grey
        ax.imshow(bg, extent=extent, cmap="gray", vmin=0, vmax=1, origin="upper", interpolation="nearest")
        lo, hi = np.percentile(colour[ok], (1, 99)) if ok.any() else (0.0, 1.0)  # a few odd cells do not set the scale
        im = ax.imshow(img, extent=extent, cmap=cmap, vmin=lo, vmax=hi, origin="upper", interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.8, label=label, extend="both")
        scale = np.percentile(np.abs(length[ok]), 99) if ok.any() else 1.0
        _bars(ax, g.centroid[ok], angle[ok], size[ok] * length[ok] / (scale or 1.0), "k")
        ax.set_title(name, fontsize=10)
        ax.set_xlim(extent[:2])
        ax.set_ylim(extent[2:])
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
