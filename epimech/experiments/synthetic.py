"""A synthetic segmentation with known cell shapes: a hexagonal packing under a uniform stretch.

Every pixel centre p (the frame of :mod:`epimech.experiments.cell_shapes`: x along columns, y up,
in pixels) is pulled back by the deformation F = R(phi) diag(lam, 1/lam) R(phi)^T (area-preserving
stretch by lam along the angle phi) and labelled by its nearest point of a triangular lattice of
spacing d: the cells are the images under F of regular hexagons of area (sqrt 3 / 2) d^2. A
regular hexagon's second moment is isotropic, so every cell's M is proportional to F F^T:
c = 2 ln lam and theta = phi (Eq. 9), up to pixelation. The worked example of docs/experiments.md
and the tests measure this image.
"""

from __future__ import annotations

import math

import numpy as np


def stretched_hexagons(
    shape: tuple[int, int], cell_area: float, lam: float, phi: float = 0.0, offset: tuple[float, float] = (0.3, 0.2)
) -> np.ndarray:
    """(H, W) int32 labels (1, 2, ...) of a hexagonal packing of cells of ``cell_area`` pixels,
    stretched by ``lam`` along the angle ``phi`` (radians from x); ``offset``: lattice origin, in
    units of the spacing (so that no pixel centre is equidistant from two cell centres)."""
    H, W = shape
    d = math.sqrt(2.0 * cell_area / math.sqrt(3.0))
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    F_inv = R @ np.diag([1.0 / lam, lam]) @ R.T
    rows, cols = np.indices(shape)
    p = np.stack([cols.ravel() + 0.5, H - rows.ravel() - 0.5], axis=1)
    q = (p - np.array([W, H]) / 2.0) @ F_inv.T / d - np.asarray(offset)
    basis = np.array([[1.0, 0.5], [0.0, math.sqrt(3.0) / 2.0]])  # columns: the lattice vectors / d
    uv = q @ np.linalg.inv(basis).T
    base = np.floor(uv).astype(np.int64)
    best = np.full(len(q), np.inf)
    node = np.zeros((len(q), 2), dtype=np.int64)
    for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):
        cand = base + np.array([du, dv])
        dist = np.sum((q - cand @ basis.T) ** 2, axis=1)
        closer = dist < best
        best[closer], node[closer] = dist[closer], cand[closer]
    _, ids = np.unique(node, axis=0, return_inverse=True)
    return (ids.reshape(shape) + 1).astype(np.int32)
