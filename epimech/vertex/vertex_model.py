"""Cell vertex model energy (paper Eq. 3 = Eq. A5) and its analytic gradient.

f = sum_i K/2 (A_i - A0)^2 + sum_[ij] gamma0 l_ij + sum_i kappa0/2 L_i^2

over the faces i and the edges [ij] of a :class:`~epimech.vertex.tiling.PolygonTiling` (an edge on a
free boundary counts once, like any other). The gradient is taken with respect to the corner
positions p_s and then gathered onto the vertices and the periodic box:

dA_i/dp_s = (1/2) J (p_next - p_prev),  J (x, y) = (y, -x);   dl_s/dp_s = -u_s, dl_s/dp_next = u_s,

so dE/dp_s = K (A_i - A0) dA_i/dp_s + c_prev u_prev - c_s u_s with the corner tension
c_s = gamma0 / m_s + kappa0 L_i (m_s = 1 or 2 faces share the edge; the two corners of an
inner edge add up to the junction tension T_ij = gamma0 + kappa0 (L_i + L_j), SI Sec. A.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from epimech.vertex.tiling import PolygonTiling, Topology, corner_positions, edge_vectors, face_areas


@dataclass(frozen=True)
class VertexParameters:
    """Coefficients of the vertex energy (Eq. 3): K, A0 > 0, gamma0 (any sign), kappa0 >= 0."""

    K: float = 10.0
    A0: float = 1.0
    gamma0: float = 0.0
    kappa0: float = 0.0

    def __post_init__(self) -> None:
        for name in ("K", "A0", "gamma0", "kappa0"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"vertex model parameter {name} = {v!r} must be a finite number")
        if self.K < 0.0 or self.A0 <= 0.0 or self.kappa0 < 0.0:
            raise ValueError(f"vertex model parameters need K >= 0, A0 > 0, kappa0 >= 0; got {self}")

    @classmethod
    def reduced(cls, gamma_bar: float, kappa_bar: float, K: float = 10.0, A0: float = 1.0) -> VertexParameters:
        """From the paper's reduced parameters gamma0 / (K A0^(3/2)) and kappa0 / (K A0) (Fig. 2, S2)."""
        return cls(K=K, A0=A0, gamma0=gamma_bar * K * A0**1.5, kappa0=kappa_bar * K * A0)

    def coefficients(self) -> dict[str, float]:
        """The names of the continuum energy (K, A0, gamma0, kappa0; see :mod:`epimech.physics.energy`)."""
        return {"K": self.K, "A0": self.A0, "gamma0": self.gamma0, "kappa0": self.kappa0}


class VertexEnergy:
    """E (Eq. 3) of a fixed topology as a function of the corner, vertex and box positions."""

    def __init__(self, topology: Topology, params: VertexParameters) -> None:
        self.topology = topology
        self.params = params
        self._line_weight = params.gamma0 / topology.multiplicity  # gamma0 / m_s

    def corner_gradient(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """(E, dE/dp) for the (S, 2) corner positions p."""
        t, k = self.topology, self.params
        area = face_areas(p, t)
        d = edge_vectors(p, t)
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        perim = np.bincount(t.face, weights=length, minlength=t.n_faces)
        energy = (
            0.5 * k.K * np.sum((area - k.A0) ** 2)
            + np.dot(self._line_weight, length)
            + 0.5 * k.kappa0 * np.dot(perim, perim)
        )
        span = p[t.next] - p[t.prev]
        g = (0.5 * k.K * (area - k.A0))[t.face, None] * np.column_stack([span[:, 1], -span[:, 0]])
        cu = (self._line_weight + k.kappa0 * perim[t.face])[:, None] * d / length[:, None]
        g += cu[t.prev] - cu
        return float(energy), g

    def energy_and_gradient(
        self, vertices: np.ndarray, box: np.ndarray | None = None
    ) -> tuple[float, np.ndarray, np.ndarray | None]:
        """(E, dE/dx_v (V, 2), dE/dH (2, 2) at fixed x_v or None) with corners at x_v + H n."""
        t = self.topology
        e, g = self.corner_gradient(corner_positions(vertices, t, box))
        gv = np.zeros((t.n_vertices, 2))
        np.add.at(gv, t.vertex, g)
        return e, gv, (None if box is None else g.T @ t.shift)

    def energy(self, tiling: PolygonTiling) -> float:
        return self.corner_gradient(tiling.corner_positions())[0]

    def virial_stress(self, p: np.ndarray, total_area: float) -> np.ndarray:
        """(1/A) sum_s dE/dp_s (x) p_s: the stress from dE under an affine strain (= Eq. A6)."""
        return self.corner_gradient(p)[1].T @ p / total_area
