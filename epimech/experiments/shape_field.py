"""From cells to a field: area-weighted box averages of M on a grid, written as shape samples.

The image's domain [0, W s] x [0, H s] is cut into nx x ny boxes of side close to ``box``; in each
box the unflagged cells whose centroid lies in it give M_box = sum_i A_i M_i / sum_i A_i (the
area-weighted mean shape tensor: the coarse-graining of SI Sec. A.2 with cell areas as weights).
The file is the shape-sample format a scene's ``[initial] M = "file"`` reads
(:mod:`epimech.discretisation.initial_data`): dataset ``points`` (box centres) and ``M``
(Mxx, Mxy, Myy), plus ``cells`` and ``area`` per box; boxes without cells are left out (the
reader interpolates across them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from epimech.discretisation.initial_data import write_shape_samples
from epimech.errors import EpimechError
from epimech.experiments.cell_shapes import CellGeometry

#: Default box side, in units of the typical cell diameter sqrt(median cell area).
BOX_CELLS = 3.0


class ShapeFieldError(EpimechError, ValueError):
    """No field can be made (no usable cell, a bad box size)."""


@dataclass(frozen=True)
class ShapeField:
    """Box centres (n, 2), area-weighted M (n, 2, 2), cells and cell area per box, the box sides."""

    points: np.ndarray
    M: np.ndarray
    cells: np.ndarray
    area: np.ndarray
    box: tuple[float, float]


def usable(geometry: CellGeometry) -> np.ndarray:
    """Indices of the cells that enter maps and averages (not flagged)."""
    idx = np.flatnonzero(~geometry.flagged)
    if len(idx) == 0:
        raise ShapeFieldError(
            f"all {len(geometry.ids)} cells are flagged (touching the border or the background, or "
            "smaller than 10 pixels): no cell to average"
        )
    return idx


def mean_shape(geometry: CellGeometry) -> np.ndarray:
    """The area-weighted mean M (2, 2) of the usable cells."""
    i = usable(geometry)
    return np.einsum("n,nij->ij", geometry.area[i], geometry.M[i]) / geometry.area[i].sum()


def box_averages(geometry: CellGeometry, extent: tuple[float, float], box: float | None = None) -> ShapeField:
    """Area-weighted M per box over [0, extent[0]] x [0, extent[1]] (``box``: target side; default
    :data:`BOX_CELLS` sqrt(median cell area))."""
    i = usable(geometry)
    if box is None:
        box = BOX_CELLS * float(np.sqrt(np.median(geometry.area[i])))
    if not (np.isfinite(box) and box > 0.0):
        raise ShapeFieldError(f"box size {box!r} must be a finite length > 0")
    n = [max(1, round(e / box)) for e in extent]
    side = (extent[0] / n[0], extent[1] / n[1])
    c = geometry.centroid[i]
    bx = np.clip((c[:, 0] // side[0]).astype(int), 0, n[0] - 1)
    by = np.clip((c[:, 1] // side[1]).astype(int), 0, n[1] - 1)
    k = by * n[0] + bx
    A = geometry.area[i]
    total = np.bincount(k, A, n[0] * n[1])
    count = np.bincount(k, minlength=n[0] * n[1])
    M = np.stack([np.bincount(k, A * geometry.M[i][:, a, b], n[0] * n[1]) for a, b in ((0, 0), (0, 1), (1, 1))], 1)
    keep = np.flatnonzero(count > 0)
    Mk = M[keep] / total[keep, None]
    pts = np.column_stack([(keep % n[0] + 0.5) * side[0], (keep // n[0] + 0.5) * side[1]])
    tensors = np.stack([np.stack([Mk[:, 0], Mk[:, 1]], 1), np.stack([Mk[:, 1], Mk[:, 2]], 1)], 1)
    return ShapeField(pts, tensors, count[keep], total[keep], side)


def write_shape_field(field: ShapeField, path: Path) -> None:
    """``path`` (HDF5) in the shape-sample format of :mod:`epimech.discretisation.initial_data`."""
    write_shape_samples(path, field.points, field.M.reshape(-1, 4))
    with h5py.File(path, "a") as f:
        f.create_dataset("cells", data=field.cells)
        f.create_dataset("area", data=field.area)
        f.attrs["box"] = np.asarray(field.box)
        f.attrs["source"] = "epimech shapes: area-weighted box averages of cell shape tensors"
