"""Periodic Voronoi tilings: the initial cell packings of the vertex model (SI Sec. A.2).

The Voronoi cells of points in a rectangular periodic box are found from the Delaunay
triangulation of the 3 x 3 periodic images: every Voronoi vertex is the circumcentre of a
Delaunay triangle, identified across images by its three generating points (original index and
relative image shift), so the result is exact in topology. Lloyd relaxation (moving each
point to its cell's centroid) makes the cells nearly regular; a fixed seed makes it reproducible.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import Delaunay

from epimech.vertex.tiling import PolygonTiling, TilingError, face_moments

_IMAGES = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], dtype=np.int64)


def _circumcentres(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    ab, ac = b - a, c - a
    d = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    nb, nc = np.sum(ab * ab, axis=1), np.sum(ac * ac, axis=1)
    return a + np.column_stack([ac[:, 1] * nb - ab[:, 1] * nc, ab[:, 0] * nc - ac[:, 0] * nb]) / d[:, None]


def periodic_voronoi(points: np.ndarray, lengths: tuple[float, float]) -> PolygonTiling:
    """The Voronoi tiling of ``points`` (N, 2) in the periodic box [0, Lx) x [0, Ly).

    Face i is the cell of point i. Raises :class:`TilingError` if the box is too small for the
    points (a cell touching its own image).
    """
    pts = np.asarray(points, dtype=float)
    Lx, Ly = map(float, lengths)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise TilingError(f"need an (N >= 3, 2) array of points, got shape {pts.shape}")
    pts = np.mod(pts, [Lx, Ly])
    n = len(pts)
    box = np.diag([Lx, Ly])
    tiled = (pts[None, :, :] + (_IMAGES @ box)[:, None, :]).reshape(-1, 2)
    orig = np.tile(np.arange(n), len(_IMAGES))
    img = np.repeat(_IMAGES, n, axis=0)
    simp = Delaunay(tiled).simplices
    central = np.all(img[simp] == 0, axis=2)  # (T, 3) member is in the central box
    simp = simp[np.any(central, axis=1)]
    central = np.all(img[simp] == 0, axis=2)
    # canonical vertex key: members sorted by (original index, image); shifts relative to the first
    o, s = orig[simp], img[simp]
    order = np.lexsort((s[:, :, 1], s[:, :, 0], o), axis=1)
    o = np.take_along_axis(o, order, axis=1)
    s = np.take_along_axis(s, order[:, :, None], axis=1)
    if np.any(np.diff(o, axis=1) == 0):
        raise TilingError(f"box {Lx:g} x {Ly:g} is too small for {n} points: a cell touches its own image")
    ref = s[:, 0, :]
    key = np.column_stack([o, (s[:, 1:, :] - ref[:, None, :]).reshape(-1, 4)])
    _, first, vid = np.unique(key, axis=0, return_index=True, return_inverse=True)
    vid = vid.ravel()
    cc = _circumcentres(*(tiled[simp[:, k]] for k in range(3)))
    vertices = (cc - ref @ box.T)[first]
    # corners of the cell of each central member, counter-clockwise by angle about its point
    t, k = np.nonzero(central)
    cell = orig[simp[t, k]]
    angle = np.arctan2(cc[t, 1] - pts[cell, 1], cc[t, 0] - pts[cell, 0])
    sel = np.lexsort((angle, cell))
    t, cell = t[sel], cell[sel]
    bounds = np.searchsorted(cell, np.arange(n + 1))
    faces = [vid[t[bounds[i] : bounds[i + 1]]] for i in range(n)]
    shifts = [ref[t[bounds[i] : bounds[i + 1]]] for i in range(n)]
    return PolygonTiling.from_faces(vertices, faces, box=box, shifts=shifts)


def box_lengths(n_cells: int, cell_area: float = 1.0, aspect: float = 1.0) -> tuple[float, float]:
    """(Lx, Ly) of a box of ``n_cells`` cells of mean area ``cell_area``, Lx / Ly = ``aspect``."""
    area = n_cells * cell_area
    return math.sqrt(area * aspect), math.sqrt(area / aspect)


def lloyd_voronoi(
    n_cells: int, seed: int = 0, iterations: int = 30, cell_area: float = 1.0, aspect: float = 1.0
) -> PolygonTiling:
    """Periodic Voronoi tiling of ``n_cells`` seeded random points after Lloyd iterations."""
    if n_cells < 9:
        raise TilingError(f"n_cells = {n_cells}: need at least 9 cells for a periodic Voronoi tiling")
    lengths = box_lengths(n_cells, cell_area, aspect)
    points = np.random.default_rng(seed).random((n_cells, 2)) * lengths
    tiling = periodic_voronoi(points, lengths)
    for _ in range(iterations):
        tiling = periodic_voronoi(face_moments(tiling.corner_positions(), tiling.topology)[1], lengths)
    return tiling


def hexagonal_tiling(nx: int, ny: int, side: float = 1.0) -> PolygonTiling:
    """Periodic tiling by nx x ny regular hexagons of side ``side`` (pointy-top; ny even).

    It is the Voronoi tiling of a triangular lattice of spacing sqrt(3) side.
    """
    if nx < 3 or ny < 4 or ny % 2:
        raise TilingError(f"hexagonal_tiling({nx}, {ny}): need nx >= 3 and an even ny >= 4")
    a = math.sqrt(3.0) * side
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    pts = np.column_stack([(a * (i + 0.5 * (j % 2))).ravel(), (1.5 * side * j).ravel()])
    return periodic_voronoi(pts + [0.25 * a, 0.5 * side], (nx * a, ny * 1.5 * side))
