"""Polygon tilings: vertices, faces (lists of vertex indices) and an optional periodic box.

A tiling is the geometry of a cell vertex model (paper Eq. 3, SI Sec. A.2): cells are polygons
whose corners are shared vertices. In a periodic tiling the box ``H`` (2x2, its columns the two
lattice vectors) tiles the plane, and each corner of a face carries an integer image shift ``n``:
the corner sits at ``x_v + H n``. Faces are counter-clockwise.

The geometry is vectorised over *corners* (one row per (face, vertex) incidence, numbered face
by face): :class:`Topology` holds the index arrays, the ``face_*`` functions turn corner
positions into per-face area, perimeter, centroid and second moment. The vertex model and the
coarse-graining share these functions.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

FaceIndices = Sequence[int] | np.ndarray
"""The vertex indices of one face, in order."""
FaceShifts = Sequence[Sequence[int]] | np.ndarray
"""The integer image shift (2,) of each corner of one face."""


class TilingError(ValueError):
    """A tiling that is not a valid set of simple counter-clockwise polygons; the message names the face."""


def _faces_list(faces: Sequence[FaceIndices]) -> list[np.ndarray]:
    out = []
    for f, face in enumerate(faces):
        arr = np.asarray(face)
        if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
            raise TilingError(f"face {f}: expected a list of vertex indices, got {face!r}")
        if len(arr) < 3:
            raise TilingError(f"face {f} has {len(arr)} vertices; a polygon needs at least 3")
        out.append(arr.astype(np.int64))
    if not out:
        raise TilingError("the tiling has no faces")
    return out


@dataclass(frozen=True, eq=False)
class Topology:
    """Index arrays of a tiling's corners and edges (independent of the vertex positions).

    Corner ``s`` is vertex ``vertex[s]`` (image ``shift[s]``) of face ``face[s]``; the edge
    ``s -> next[s]`` is edge ``edge[s]`` of the tiling, shared by ``multiplicity[s]`` (1 or 2)
    faces. ``edge_corners[e]`` are the corners starting edge ``e`` (second -1 on a boundary).
    The edge arrays are built (and checked) on first use.
    """

    n_vertices: int
    face: np.ndarray
    vertex: np.ndarray
    shift: np.ndarray
    next: np.ndarray
    prev: np.ndarray
    start: np.ndarray

    @property
    def n_faces(self) -> int:
        return len(self.start) - 1

    @property
    def n_corners(self) -> int:
        return len(self.face)

    @property
    def n_edges(self) -> int:
        return len(self.edge_corners)

    @functools.cached_property
    def _edge_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _edges(self.face, self.vertex, self.shift, self.next)

    @property
    def edge(self) -> np.ndarray:
        return self._edge_data[0]

    @property
    def edge_corners(self) -> np.ndarray:
        return self._edge_data[1]

    @property
    def multiplicity(self) -> np.ndarray:
        return self._edge_data[2]

    def face_corners(self, f: int) -> np.ndarray:
        return np.arange(self.start[f], self.start[f + 1])

    @functools.cached_property
    def crossing_pairs(self) -> np.ndarray:
        """(P, 2) pairs of non-adjacent edges (by starting corner) of the same face."""
        pairs = []
        for n in np.unique(np.diff(self.start)):
            if n < 4:
                continue
            i, j = np.triu_indices(n, k=2)
            keep = (j - i) != n - 1
            faces = np.nonzero(np.diff(self.start) == n)[0]
            base = self.start[faces][:, None]
            pairs.append(np.stack([(base + i[keep]).ravel(), (base + j[keep]).ravel()], axis=1))
        return np.concatenate(pairs) if pairs else np.zeros((0, 2), dtype=np.int64)

    @classmethod
    def from_faces(
        cls, faces: Sequence[FaceIndices], n_vertices: int, shifts: Sequence[FaceShifts] | None = None
    ) -> Topology:
        """Build and check the corner and edge arrays of ``faces`` (lists of vertex indices).

        ``shifts[f][k]`` is the integer image of the k-th corner of face f (periodic tilings).
        Raises :class:`TilingError` for out-of-range indices or repeated corners (and, when the
        edges are first used, for an edge traversed twice in the same direction or by more than
        two faces).
        """
        flist = _faces_list(faces)
        sizes = np.array([len(f) for f in flist])
        start = np.concatenate([[0], np.cumsum(sizes)])
        vertex = np.concatenate(flist)
        face = np.repeat(np.arange(len(flist)), sizes)
        bad = np.nonzero((vertex < 0) | (vertex >= n_vertices))[0]
        if len(bad):
            f = face[bad[0]]
            raise TilingError(f"face {f}: vertex index {vertex[bad[0]]} out of range (0..{n_vertices - 1})")
        if shifts is None:
            shift = np.zeros((len(vertex), 2), dtype=np.int64)
        else:
            if len(shifts) != len(flist):
                raise TilingError(f"{len(shifts)} shift lists for {len(flist)} faces")
            rows = []
            for f, (fs, fv) in enumerate(zip(shifts, flist, strict=True)):
                a = np.asarray(fs)
                if a.shape != (len(fv), 2) or not np.issubdtype(a.dtype, np.integer):
                    raise TilingError(f"face {f}: shifts must be {len(fv)} integer pairs, got shape {a.shape}")
                rows.append(a.astype(np.int64))
            shift = np.concatenate(rows)
        local = np.arange(len(vertex)) - start[face]
        nxt = start[face] + (local + 1) % sizes[face]
        prv = start[face] + (local - 1) % sizes[face]
        corner_key = np.column_stack([face, vertex, shift])
        if len(np.unique(corner_key, axis=0)) != len(vertex):
            _, inv, cnt = np.unique(corner_key, axis=0, return_inverse=True, return_counts=True)
            s = np.nonzero(cnt[inv.ravel()] > 1)[0][0]
            raise TilingError(f"face {face[s]} visits vertex {vertex[s]} twice")
        return cls(n_vertices, face, vertex, shift, nxt, prv, start)


def _edges(
    face: np.ndarray, vertex: np.ndarray, shift: np.ndarray, nxt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Identify the corner edges s -> next[s] that are the same tiling edge.

    An edge is (u, v, n_v - n_u); its other face traverses it as (v, u, n_u - n_v). The key is
    the smaller of the two in lexicographic order, with the direction it was met in.
    """
    u, v = vertex, vertex[nxt]
    d = shift[nxt] - shift
    fwd = np.column_stack([u, v, d])
    bwd = np.column_stack([v, u, -d])
    cmp = fwd - bwd  # lexicographic compare: sign of the first non-zero column
    first = np.argmax(cmp != 0, axis=1)
    forward = cmp[np.arange(len(u)), first] <= 0
    key = np.where(forward[:, None], fwd, bwd)
    _, edge, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    edge = edge.ravel()
    if np.any(count > 2):
        e = np.nonzero(count > 2)[0][0]
        fs = sorted(set(face[edge == e].tolist()))
        raise TilingError(f"edge {u[edge == e][0]}-{v[edge == e][0]} is shared by more than two faces {fs}")
    corners = np.full((len(count), 2), -1, dtype=np.int64)
    order = np.argsort(edge, kind="stable")
    first_of = np.searchsorted(edge[order], np.arange(len(count)))
    corners[:, 0] = order[first_of]
    two = count == 2
    corners[two, 1] = order[first_of[two] + 1]
    same_dir = two & (forward[corners[:, 0]] == forward[np.where(two, corners[:, 1], 0)])
    if np.any(same_dir):
        e = np.nonzero(same_dir)[0][0]
        a, b = face[corners[e, 0]], face[corners[e, 1]]
        raise TilingError(
            f"faces {a} and {b} traverse their common edge {u[corners[e, 0]]}-{v[corners[e, 0]]} "
            "in the same direction: their orientations disagree; give every face counter-clockwise"
        )
    return edge, corners, count[edge]


def corner_positions(vertices: np.ndarray, topo: Topology, box: np.ndarray | None = None) -> np.ndarray:
    """(S, 2) positions x_v + H n of the corners."""
    p = vertices[topo.vertex]
    return p if box is None else p + topo.shift @ np.asarray(box).T


def _relative(p: np.ndarray, topo: Topology) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corner positions relative to each face's first corner (for round-off), the next ones, and the origins."""
    origin = p[topo.start[:-1]]
    q = p - origin[topo.face]
    return q, q[topo.next], origin


def _face_sum(values: np.ndarray, topo: Topology) -> np.ndarray:
    return np.bincount(topo.face, weights=values, minlength=topo.n_faces)


def face_areas(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Signed areas (shoelace formula; > 0 counter-clockwise)."""
    q, qn, _ = _relative(p, topo)
    return 0.5 * _face_sum(q[:, 0] * qn[:, 1] - qn[:, 0] * q[:, 1], topo)


def edge_vectors(p: np.ndarray, topo: Topology) -> np.ndarray:
    """(S, 2) vectors of the edges s -> next[s]."""
    return p[topo.next] - p


def face_perimeters(p: np.ndarray, topo: Topology) -> np.ndarray:
    return _face_sum(np.linalg.norm(edge_vectors(p, topo), axis=1), topo)


def face_moments(p: np.ndarray, topo: Topology) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(area, centroid (F, 2), second moment mu2 (F, 2, 2)) of each polygon.

    ``mu2 = (1/A) int (r - r_c)(r - r_c)^T dA`` (the normalised central moment of SI Sec. A.2;
    an ellipse of semi-axes a, b has eigenvalues a^2/4, b^2/4), from the exact polygon
    integrals (Green's theorem): with w_k = x_k y_{k+1} - x_{k+1} y_k,
    int x^2 = sum w_k (x_k^2 + x_k x_{k+1} + x_{k+1}^2) / 12,
    int x y = sum w_k (2 x_k y_k + x_k y_{k+1} + x_{k+1} y_k + 2 x_{k+1} y_{k+1}) / 24.
    """
    q, qn, origin = _relative(p, topo)
    x0, y0, x1, y1 = q[:, 0], q[:, 1], qn[:, 0], qn[:, 1]
    w = x0 * y1 - x1 * y0
    area = 0.5 * _face_sum(w, topo)
    cx = _face_sum(w * (x0 + x1), topo) / (6.0 * area)
    cy = _face_sum(w * (y0 + y1), topo) / (6.0 * area)
    ixx = _face_sum(w * (x0 * x0 + x0 * x1 + x1 * x1), topo) / 12.0
    iyy = _face_sum(w * (y0 * y0 + y0 * y1 + y1 * y1), topo) / 12.0
    ixy = _face_sum(w * (2 * x0 * y0 + x0 * y1 + x1 * y0 + 2 * x1 * y1), topo) / 24.0
    mu = np.empty((topo.n_faces, 2, 2))
    mu[:, 0, 0] = ixx / area - cx * cx
    mu[:, 1, 1] = iyy / area - cy * cy
    mu[:, 0, 1] = mu[:, 1, 0] = ixy / area - cx * cy
    return area, origin + np.column_stack([cx, cy]), mu


def _orientation(o: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Row-wise z component of (s - o) x (t - o): its sign says on which side of o->s the point t lies."""
    return (s[:, 0] - o[:, 0]) * (t[:, 1] - o[:, 1]) - (s[:, 1] - o[:, 1]) * (t[:, 0] - o[:, 0])


def check_polygons(p: np.ndarray, topo: Topology) -> None:
    """Raise :class:`TilingError` naming the first face that is clockwise, degenerate or self-intersecting."""
    area = face_areas(p, topo)
    neg = np.nonzero(~(area > 0.0))[0]
    if len(neg) == topo.n_faces and np.all(area < 0.0):
        raise TilingError("every face is clockwise; give the faces counter-clockwise (reverse each vertex list)")
    if len(neg):
        f = int(neg[0])
        if not np.isfinite(area[f]):
            what = "has an undefined area"
        elif abs(area[f]) <= 1e-9 * np.median(np.abs(area)):
            what = "has collapsed to zero area"
        else:
            what = "is clockwise while others are counter-clockwise"
        raise TilingError(
            f"face {f} {what} (signed area {area[f]:.6g}); {len(neg)} face(s) affected: {neg[:10].tolist()}"
        )
    pairs = topo.crossing_pairs
    if len(pairs):
        a, b = p[pairs[:, 0]], p[topo.next[pairs[:, 0]]]
        c, d = p[pairs[:, 1]], p[topo.next[pairs[:, 1]]]
        hit = (_orientation(a, b, c) * _orientation(a, b, d) < 0.0) & (
            _orientation(c, d, a) * _orientation(c, d, b) < 0.0
        )
        if np.any(hit):
            bad = np.unique(topo.face[pairs[hit, 0]])
            raise TilingError(
                f"face {bad[0]} is self-intersecting (its edges cross); "
                f"{len(bad)} face(s) affected: {bad[:10].tolist()}"
            )


@dataclass(frozen=True, eq=False)
class PolygonTiling:
    """Vertices (V, 2), the corner/edge :class:`Topology` and the periodic box (None: free boundary)."""

    vertices: np.ndarray
    topology: Topology
    box: np.ndarray | None = None

    @classmethod
    def from_faces(
        cls,
        vertices: np.ndarray,
        faces: Sequence[FaceIndices],
        box: np.ndarray | None = None,
        shifts: Sequence[FaceShifts] | None = None,
    ) -> PolygonTiling:
        """A checked tiling; ``faces`` are lists of vertex indices, counter-clockwise.

        ``box`` (2x2, columns the lattice vectors) and ``shifts`` (per face, per corner, an
        integer pair) describe a periodic tiling. Raises :class:`TilingError` naming the face.
        """
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or not np.all(np.isfinite(v)):
            raise TilingError(f"vertices must be a finite (V, 2) array, got shape {v.shape}")
        if shifts is not None and box is None:
            raise TilingError("shifts given without a periodic box")
        if box is not None:
            box = np.asarray(box, dtype=float)
            if box.shape != (2, 2) or not np.linalg.det(box) > 0.0:
                raise TilingError(f"box must be a 2x2 matrix of positive determinant, got {box!r}")
        return cls(v, Topology.from_faces(faces, len(v), shifts), box).checked()

    def checked(self) -> PolygonTiling:
        """Self, after checking the polygons (orientation, simplicity) and then the edges."""
        check_polygons(self.corner_positions(), self.topology)
        self.topology.edge  # noqa: B018  (builds and checks the edges)
        return self

    def moved(self, vertices: np.ndarray, box: np.ndarray | None = None) -> PolygonTiling:
        """The same topology at new vertex positions (and box); not checked."""
        return PolygonTiling(
            np.asarray(vertices, dtype=float), self.topology, self.box if box is None else np.asarray(box, dtype=float)
        )

    @property
    def n_faces(self) -> int:
        return self.topology.n_faces

    @property
    def periodic(self) -> bool:
        return self.box is not None

    def corner_positions(self) -> np.ndarray:
        return corner_positions(self.vertices, self.topology, self.box)

    def polygons(self) -> list[np.ndarray]:
        """Each face as an (n, 2) array of its corner positions (unwrapped across the box)."""
        p = self.corner_positions()
        return [p[self.topology.face_corners(f)] for f in range(self.n_faces)]

    def total_area(self) -> float:
        """Sum of the face areas (the box area of a periodic tiling)."""
        return float(np.sum(face_areas(self.corner_positions(), self.topology)))
