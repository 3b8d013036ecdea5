"""Per-cell geometry of a label image: area, centroid, shape tensor M, and the flags of unusable cells.

Pixel (i, j) (row i from the top, column j) is the square of side s centred at
x = (j + 1/2) s, y = (H - i - 1/2) s: x along the columns, y up, so that the image as displayed
and the scene's domain [0, W s] x [0, H s] coincide. Each cell's moments are those of the union of
its pixel squares (exact: each square adds s^2/12 to its own second moment).

M follows the paper's convention (Sec. II C): an ellipse x^T M^-1 x = 1 with pi sqrt(det M) =
the cell area. The central second moment mu = (1/A) int (r - r_c)(r - r_c)^T dA of an ellipse
of semi-axes a, b has eigenvalues a^2/4, b^2/4, so M = 4 mu for an ellipse; for any other
shape M is mu scaled so that pi sqrt(det M) is the cell's area (its orientation and
anisotropy c are those of mu).

A cell is flagged (kept in the table, left out of maps and averages) when it touches the image
border, touches the background (label 0), or has fewer than :data:`MIN_PIXELS` pixels.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from epimech.experiments.cell_stress import ShapeStress
from epimech.experiments.label_image import check_labels, check_pixel_size

#: Cells with fewer pixels are flagged (their shape is pixel noise).
MIN_PIXELS = 10

#: Why a cell is flagged, in the order of ``reason``.
FLAGS = ("border", "background", "small")

#: The columns of cells.csv, in order.
COLUMNS = (
    "id",
    "x",
    "y",
    "area",
    "M_xx",
    "M_xy",
    "M_yy",
    "c",
    "theta",
    "sigma_xx",
    "sigma_xy",
    "sigma_yy",
    "pressure",
    "flagged",
    "pixels",
    "reason",
)


@dataclass(frozen=True)
class CellGeometry:
    """Per cell (sorted by label): ``ids``, ``pixels``, ``area``, ``centroid`` (n, 2), ``M`` (n, 2, 2),
    and ``reason`` ("" for a usable cell, else 'border', 'background', 'small' joined by '+')."""

    ids: np.ndarray
    pixels: np.ndarray
    area: np.ndarray
    centroid: np.ndarray
    M: np.ndarray
    reason: np.ndarray

    @property
    def flagged(self) -> np.ndarray:
        return self.reason != ""


def _touching(labels: np.ndarray, index: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(touches the border, touches the background) of the ``n`` cells, cell k of label l at k = index[l]."""
    border = np.zeros(n, dtype=bool)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    border[index[edge[edge > 0]]] = True
    bg = np.zeros(n, dtype=bool)
    for a, b in ((labels[1:], labels[:-1]), (labels[:, 1:], labels[:, :-1])):
        hit = (a == 0) ^ (b == 0)
        cells = np.where(a[hit] == 0, b[hit], a[hit])
        bg[index[np.unique(cells)]] = True
    return border, bg


def measure_cells(labels: np.ndarray, pixel_size: float = 1.0) -> CellGeometry:
    """Area, centroid, M and flags of every cell of a label image (see the module doc)."""
    labels = check_labels(labels)
    s = check_pixel_size(pixel_size)
    H, W = labels.shape
    ids = np.unique(labels[labels > 0])
    index = np.zeros(int(ids[-1]) + 1, dtype=np.int64)
    index[ids] = np.arange(len(ids))
    rows, cols = np.nonzero(labels)
    k = index[labels[rows, cols]]
    x, y = (cols + 0.5) * s, (H - rows - 0.5) * s
    n = np.bincount(k, minlength=len(ids)).astype(float)
    cx, cy = np.bincount(k, x, len(ids)) / n, np.bincount(k, y, len(ids)) / n
    dx, dy = x - cx[k], y - cy[k]  # central moments from centred coordinates (no cancellation)
    mu = np.empty((len(ids), 2, 2))
    mu[:, 0, 0] = np.bincount(k, dx * dx, len(ids)) / n + s * s / 12.0
    mu[:, 1, 1] = np.bincount(k, dy * dy, len(ids)) / n + s * s / 12.0
    mu[:, 0, 1] = mu[:, 1, 0] = np.bincount(k, dx * dy, len(ids)) / n
    area = n * s * s
    M = mu * (area / (np.pi * np.sqrt(np.linalg.det(mu))))[:, None, None]
    border, bg = _touching(labels, index, len(ids))
    small = n < MIN_PIXELS
    flags = zip(border, bg, small, strict=True)
    reason = np.array(["+".join(w for w, f in zip(FLAGS, fs, strict=True) if f) for fs in flags], dtype=object)
    return CellGeometry(ids, n.astype(np.int64), area, np.column_stack([cx, cy]), M, reason)


@dataclass(frozen=True)
class CellTable:
    """:class:`CellGeometry` with c, theta, sigma_e (n, 2, 2) and the pressure of every cell."""

    geometry: CellGeometry
    c: np.ndarray
    theta: np.ndarray
    sigma: np.ndarray
    pressure: np.ndarray

    def rows(self) -> list[dict[str, object]]:
        """One dict per cell with the :data:`COLUMNS` of cells.csv."""
        g = self.geometry
        out = []
        for i in range(len(g.ids)):
            M, S = g.M[i], self.sigma[i]
            out.append(
                dict(
                    zip(
                        COLUMNS,
                        (
                            int(g.ids[i]),
                            *(float(v) for v in g.centroid[i]),
                            float(g.area[i]),
                            float(M[0, 0]),
                            float(M[0, 1]),
                            float(M[1, 1]),
                            float(self.c[i]),
                            float(self.theta[i]),
                            float(S[0, 0]),
                            float(S[0, 1]),
                            float(S[1, 1]),
                            float(self.pressure[i]),
                            int(g.flagged[i]),
                            int(g.pixels[i]),
                            str(g.reason[i]),
                        ),
                        strict=True,
                    )
                )
            )
        return out


def cell_table(geometry: CellGeometry, stress: ShapeStress) -> CellTable:
    """Evaluate c, theta, sigma_e and the pressure of every cell (flagged ones too)."""
    out = stress(geometry.M)
    return CellTable(geometry, out["c"], out["theta"], out["sigma"], out["pressure"])


def write_cells_csv(table: CellTable, path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        w.writerows(table.rows())
