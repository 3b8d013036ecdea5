"""Polygon tilings and their coarse-graining (SI Sec. A.2): exact moments, stresses by hand, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epimech.vertex.coarse_graining import (
    MacroscopicStress,
    aspect_ratio,
    cell_geometry,
    microscopic_stress,
    shape_tensor,
)
from epimech.vertex.tiling import PolygonTiling, TilingError
from epimech.vertex.vertex_model import VertexParameters
from epimech.vertex.voronoi import hexagonal_tiling, lloyd_voronoi

C_H = math.sqrt(2.0 * math.sqrt(3.0) / math.pi)  # perimeter of a hexagon / of a circle of the same area


def regular_polygon(n: int, radius: float, phase: float = 0.0, centre=(0.0, 0.0)) -> np.ndarray:
    k = np.arange(n)
    return np.column_stack(
        [centre[0] + radius * np.cos(phase + 2 * np.pi * k / n), centre[1] + radius * np.sin(phase + 2 * np.pi * k / n)]
    )


def single_face(vertices: np.ndarray) -> PolygonTiling:
    return PolygonTiling.from_faces(vertices, [list(range(len(vertices)))])


# Regular hexagon of side s (= circumradius). Split it into 6 equilateral triangles (O, P_k, P_k+1).
# For a triangle with a vertex at the origin, int |r|^2 dA = (A_t / 6)(|P|^2 + |Q|^2 + P.Q)
# = (A_t / 6)(s^2 + s^2 + s^2/2) = (5/12) s^2 A_t. Summed: J = (5/12) s^2 A, A = (3 sqrt 3 / 2) s^2.
# The 6-fold symmetry makes the moment tensor isotropic, int x^2 = int y^2 = J / 2, so
# mu2 = (J / 2A) I = (5/24) s^2 I  (= (5 sqrt 3 / 16) s^4 / A), and M = 4 mu2 = (5/6) s^2 I.
def hexagon_mu2(s: float) -> float:
    return 5.0 / 24.0 * s * s


@pytest.mark.parametrize(
    "s, phase, centre", [(1.0, 0.0, (0.0, 0.0)), (0.7, 0.3, (5.0, -2.0)), (2.5, 1.1, (-40.0, 70.0))]
)
def test_regular_hexagon_moments_are_exact(s, phase, centre):
    g = cell_geometry(single_face(regular_polygon(6, s, phase, centre)))
    assert g.area[0] == pytest.approx(1.5 * math.sqrt(3.0) * s * s, rel=1e-12)
    assert g.perimeter[0] == pytest.approx(6.0 * s, rel=1e-12)
    np.testing.assert_allclose(g.centroid[0], centre, atol=1e-12 * (1 + abs(centre[0])))
    np.testing.assert_allclose(g.second_moment[0], hexagon_mu2(s) * np.eye(2), atol=1e-12 * s * s)
    np.testing.assert_allclose(shape_tensor(g), 5.0 / 6.0 * s * s * np.eye(2), atol=1e-12 * s * s)


def test_rotated_rectangle_moment():
    """A rectangle a x b has mu2 = diag(a^2, b^2) / 12 in its own axes; rotated by R, R mu2 R^T."""
    a, b, th = 3.0, 0.8, 0.4
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    corners = np.array([[-a / 2, -b / 2], [a / 2, -b / 2], [a / 2, b / 2], [-a / 2, b / 2]]) @ R.T + [1.0, 2.0]
    g = cell_geometry(single_face(corners))
    np.testing.assert_allclose(g.second_moment[0], R @ np.diag([a * a, b * b]) @ R.T / 12.0, atol=1e-13)
    np.testing.assert_allclose(g.centroid[0], [1.0, 2.0], atol=1e-13)
    assert g.area[0] == pytest.approx(a * b)
    assert aspect_ratio(shape_tensor(g)) == pytest.approx(a / b)


def test_periodic_hexagonal_tiling_gives_the_exact_M():
    s = 0.62
    t = hexagonal_tiling(6, 8, s)
    g = cell_geometry(t)
    assert g.n_cells == 48
    np.testing.assert_allclose(g.area, 1.5 * math.sqrt(3.0) * s * s, rtol=1e-12)
    np.testing.assert_allclose(shape_tensor(g), 5.0 / 6.0 * s * s * np.eye(2), atol=1e-12)
    assert t.total_area() == pytest.approx(np.linalg.det(t.box), rel=1e-12)


def test_lloyd_voronoi_is_a_reproducible_trivalent_tiling():
    t = lloyd_voronoi(64, seed=5, iterations=10)
    assert t.n_faces == 64
    assert t.total_area() == pytest.approx(64.0, rel=1e-12)
    assert np.all(np.bincount(t.topology.vertex) == 3)  # every Voronoi vertex in three cells
    assert np.all(t.topology.multiplicity == 2)  # periodic: every edge between two cells
    again = lloyd_voronoi(64, seed=5, iterations=10)
    np.testing.assert_array_equal(again.vertices, t.vertices)


def test_stresses_of_a_regular_hexagonal_tiling_by_hand():
    s = 0.6
    p = VertexParameters(K=10.0, A0=1.0, gamma0=0.3, kappa0=0.2)
    A, L = 1.5 * math.sqrt(3.0) * s * s, 6.0 * s
    # microscopic (Eq. A6): each cell owns 3 of its 6 edges (each shared by 2 cells), of length s
    # along 3 directions 60 degrees apart, sum n (x) n = (3/2) I; T = gamma0 + kappa0 (L + L).
    micro = microscopic_stress(hexagonal_tiling(4, 6, s), p)
    T = p.gamma0 + 2.0 * p.kappa0 * L
    np.testing.assert_allclose(micro.pressure, p.K * (A - p.A0) * np.eye(2), atol=1e-12)
    np.testing.assert_allclose(micro.tension, T * s * 1.5 / A * np.eye(2), atol=1e-12)
    assert micro.P_ce == pytest.approx(-p.K * (A - p.A0))
    # macroscopic (Eq. 8 with L -> c_h L; at isotropy h^2 and its derivative vanish, so the
    # second-order Euler term does not contribute): M = (5/6) s^2 I.
    M = 5.0 / 6.0 * s * s * np.eye(2)
    macro = MacroscopicStress()(M, p)
    trM, sdet = np.trace(M), math.sqrt(np.linalg.det(M))
    np.testing.assert_allclose(macro.pressure, p.K * (math.pi * sdet - p.A0) * np.eye(2), atol=1e-12)
    expected_t = (C_H * p.gamma0 / math.sqrt(2.0 * trM) + 2.0 * math.pi * C_H**2 * p.kappa0) * M / sdet
    np.testing.assert_allclose(macro.tension, expected_t, atol=1e-12)


def test_free_boundary_tiling_tension_counts_boundary_edges_once():
    """Two unit squares sharing an edge: the inner edge has T = gamma0 + kappa0 (4 + 4), the outer ones
    gamma0 + 4 kappa0."""
    v = np.array([[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [0, 1]], dtype=float)
    t = PolygonTiling.from_faces(v, [[0, 1, 4, 5], [1, 2, 3, 4]])
    p = VertexParameters(K=1.0, A0=1.0, gamma0=0.5, kappa0=0.1)
    sig = microscopic_stress(t, p).tension
    t_in, t_out = p.gamma0 + 8 * p.kappa0, p.gamma0 + 4 * p.kappa0
    # x edges: 4 outer horizontal of length 1; y edges: 2 outer vertical + 1 inner, length 1; total area 2
    np.testing.assert_allclose(sig, np.diag([4 * t_out, 2 * t_out + t_in]) / 2.0, atol=1e-14)


SQUARE_PAIR = np.array([[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [0, 1]], dtype=float)


@pytest.mark.parametrize(
    "vertices, faces, message",
    [
        # edge (2,2)-(1,-0.5) crosses edge (0,0)-(2,0); the signed area (0.5) is positive
        (
            np.array([[0, 0], [2, 0], [2, 2], [1, -0.5], [5, 5], [6, 5], [6, 6]], dtype=float),
            [[4, 5, 6], [0, 1, 2, 3]],
            "face 1 is self-intersecting",
        ),
        (SQUARE_PAIR, [[0, 1, 4, 5], [1, 4, 3, 2]], "face 1 is clockwise"),
        (SQUARE_PAIR, [[5, 4, 1, 0], [1, 2, 3, 4]], "face 0 is clockwise"),
        (SQUARE_PAIR, [[5, 4, 1, 0], [4, 3, 2, 1]], "every face is clockwise"),
        (SQUARE_PAIR, [[0, 1, 4, 5], [1, 2, 3, 7]], "face 1: vertex index 7 out of range"),
        (SQUARE_PAIR, [[0, 1, 4, 5], [1, 2]], "face 1 has 2 vertices"),
        (SQUARE_PAIR, [[0, 1, 4, 1, 5]], "face 0 visits vertex 1 twice"),
        (
            np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]),
            [[0, 1, 2, 3], [0, 1, 4]],
            "faces 0 and 1 traverse their common edge 0-1 in the same direction",
        ),
        (
            np.array([[0, 0], [1, 0], [1, 1], [0, 1], [2, 0], [3, 0]], dtype=float),
            [[0, 1, 2, 3], [1, 4, 5]],
            "face 1 has collapsed to zero area",
        ),
    ],
)
def test_bad_polygons_are_named(vertices, faces, message):
    with pytest.raises(TilingError, match=message):
        PolygonTiling.from_faces(vertices, faces)


def test_macroscopic_stress_rejects_a_bad_M():
    with pytest.raises(ValueError, match="positive definite"):
        MacroscopicStress()(np.array([[1.0, 0.0], [0.0, -1.0]]), VertexParameters())
