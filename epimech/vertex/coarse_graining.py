"""Coarse-graining of a polygon tiling: shape tensor M, and microscopic vs macroscopic stress.

SI Sec. A.2 ("Comparison of macroscopic and microscopic stress"):

* per cell: area A_i, centroid, normalised second moment mu2_i and perimeter L_i;
* M = (4/N) sum_i mu2_i (the factor 4 makes an ellipse's M have eigenvalues a^2, b^2);
* microscopic (Batchelor) stress, Eq. A6,
  sigma = (1 / sum A_i) ( -sum_i P_i A_i I + sum_[ij] T_ij l_ij (x) l_ij / |l_ij| ),
  P_i = -K (A_i - A0), T_ij = gamma0 + kappa0 (L_i + L_j) (gamma0 + kappa0 L_i on a free boundary);
* macroscopic stress sigma_e(M) = F I + 2 (dF/dM) M (Eq. A3) of the continuum energy with the
  second-order Euler perimeter and the hexagon factor c_h, evaluated by the physics layer
  (:mod:`epimech.physics.stress`) through :class:`~epimech.discretisation.pointwise.PointwiseExpression`.

Both stresses are split as in Fig. S2 into the cell-elasticity pressure part -P^ce I and the
junction-tension part sigma^T.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from epimech.discretisation.pointwise import PointwiseExpression
from epimech.physics.energy import EnergyDensity, resolve_energy
from epimech.physics.stress import elastic_stress
from epimech.vertex.tiling import PolygonTiling, edge_vectors, face_moments, face_perimeters
from epimech.vertex.vertex_model import VertexParameters


@dataclass(frozen=True)
class CellGeometry:
    """Per-cell area (F,), centroid (F, 2), normalised second moment mu2 (F, 2, 2) and perimeter (F,)."""

    area: np.ndarray
    centroid: np.ndarray
    second_moment: np.ndarray
    perimeter: np.ndarray

    @property
    def n_cells(self) -> int:
        return len(self.area)


def cell_geometry(tiling: PolygonTiling) -> CellGeometry:
    p = tiling.corner_positions()
    area, centroid, mu2 = face_moments(p, tiling.topology)
    return CellGeometry(area, centroid, mu2, face_perimeters(p, tiling.topology))


def shape_tensor(geometry: CellGeometry) -> np.ndarray:
    """M = (4/N) sum_i mu2_i (Eq. A7)."""
    return 4.0 * np.mean(geometry.second_moment, axis=0)


def aspect_ratio(M: np.ndarray) -> float:
    """Ratio of the semi-axes a / b = sqrt(lambda_max / lambda_min) = e^c of M = M0 e^(c Theta)."""
    lo, hi = np.linalg.eigvalsh(np.asarray(M, dtype=float))
    if not lo > 0.0:
        raise ValueError(f"M = {np.asarray(M).tolist()} is not positive definite")
    return float(np.sqrt(hi / lo))


@dataclass(frozen=True)
class StressSplit:
    """A stress as its cell-elasticity part -P^ce I and its junction-tension part sigma^T (Fig. S2)."""

    pressure: np.ndarray
    tension: np.ndarray

    @property
    def total(self) -> np.ndarray:
        return self.pressure + self.tension

    @property
    def P_ce(self) -> float:
        """P^ce = -tr(pressure part) / 2."""
        return float(-0.5 * np.trace(self.pressure))


def microscopic_stress(
    tiling: PolygonTiling, params: VertexParameters, geometry: CellGeometry | None = None
) -> StressSplit:
    """Batchelor stress of the vertex model (Eq. A6), split into -P^ce I and sigma^T."""
    g = cell_geometry(tiling) if geometry is None else geometry
    t = tiling.topology
    total_area = float(np.sum(g.area))
    pressure = -params.K * (g.area - params.A0)  # P_i
    corners = t.edge_corners
    faces = np.where(corners >= 0, t.face[np.maximum(corners, 0)], -1)
    tension = params.gamma0 + params.kappa0 * np.sum(
        np.where(faces >= 0, g.perimeter[np.maximum(faces, 0)], 0.0), axis=1
    )
    edges = edge_vectors(tiling.corner_positions(), t)[corners[:, 0]]
    sigma_t = np.einsum("e,ei,ej->ij", tension / np.linalg.norm(edges, axis=1), edges, edges) / total_area
    return StressSplit(-np.sum(pressure * g.area) / total_area * np.eye(2), sigma_t)


class MacroscopicStress:
    """sigma_e(M) of the continuum energy, split into the area part and the perimeter part.

    The default energy is the paper's CVM comparison: Eq. 5 with the second-order Euler
    perimeter times c_h (Eq. A8). The UFL expression is compiled once (FFCx, cached on disk); a
    call is one call of the compiled kernel (:class:`~epimech.discretisation.pointwise.PointwiseExpression`).
    The split evaluates sigma_e with only (K, A0), then only (gamma0, kappa0),
    which is exact because F is linear in the coefficient terms.
    """

    def __init__(self, energy: str | EnergyDensity = "euler2", hexagon_factor: bool = True) -> None:
        F = resolve_energy(energy, hexagon_factor=hexagon_factor)
        self._eval = PointwiseExpression(
            lambda k: {
                "pressure": elastic_stress(F, k["M"], {"K": k["K"], "A0": k["A0"]}),
                "tension": elastic_stress(F, k["M"], {"gamma0": k["gamma0"], "kappa0": k["kappa0"]}),
            },
            {"M": (2, 2), "K": (), "A0": (), "gamma0": (), "kappa0": ()},
        )

    def __call__(self, M: np.ndarray, params: VertexParameters) -> StressSplit:
        M = np.asarray(M, dtype=float)
        if M.shape != (2, 2) or not np.allclose(M, M.T) or not np.linalg.eigvalsh(M)[0] > 0.0:
            raise ValueError(f"M must be a symmetric positive definite 2x2 array, got {M.tolist()}")
        out = self._eval(M=M, **params.coefficients())
        return StressSplit(out["pressure"], out["tension"])


@dataclass(frozen=True)
class StressComparison:
    """Microscopic against macroscopic stress of one tiling (one point of Fig. 2a,b / S2)."""

    M: np.ndarray
    microscopic: StressSplit
    macroscopic: StressSplit
    aspect_ratio: float
    mean_cell_aspect_ratio: float


def compare_stress(
    tiling: PolygonTiling, params: VertexParameters, macroscopic: Callable[[np.ndarray, VertexParameters], StressSplit]
) -> StressComparison:
    """Coarse-grain ``tiling`` and evaluate both stress expressions."""
    g = cell_geometry(tiling)
    M = shape_tensor(g)
    cells = np.linalg.eigvalsh(g.second_moment)
    return StressComparison(
        M,
        microscopic_stress(tiling, params, g),
        macroscopic(M, params),
        aspect_ratio(M),
        float(np.mean(np.sqrt(cells[:, 1] / cells[:, 0]))),
    )
