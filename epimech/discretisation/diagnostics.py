"""Area averages over the current domain and pointwise checks of M, reduced over MPI ranks.

A set of named UFL quantities is evaluated at the points of a quadrature rule in every owned
cell (one compiled ``dolfinx.fem.Expression``) and integrated with the weights times |det J|.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation import jit
from epimech.physics.tensors import Expr

import basix
import dolfinx
import ufl
from mpi4py import MPI


class AreaAverages:
    """Area averages of named UFL expressions (scalars or tensors) over the mesh."""

    def __init__(
        self,
        mesh: dolfinx.mesh.Mesh,
        quantities: Mapping[str, Expr],
        degree: int = 2,
        volume_factor: Expr | float = 1.0,
    ) -> None:
        """``volume_factor`` maps the mesh's area element to the configuration averaged over
        (the Lagrangian frame's J_e for quantities of the scheme's evaluation configuration)."""
        self.mesh = mesh
        pts, wts = basix.make_quadrature(mesh.basix_cell(), degree)
        self.weights = wts
        self.names = list(quantities)
        self.shapes = {k: ufl.as_ufl(e).ufl_shape for k, e in quantities.items()}
        flat = [ufl.as_ufl(abs(ufl.JacobianDeterminant(mesh)) * volume_factor)]
        for k in self.names:
            e = ufl.as_ufl(quantities[k])
            idx = np.ndindex(*self.shapes[k]) if self.shapes[k] else [()]
            flat += [e[i] if i else e for i in idx]
        self.expr = jit.expression(ufl.as_vector(flat), pts)
        nloc = mesh.topology.index_map(mesh.topology.dim).size_local
        self.cells = np.arange(nloc, dtype=np.int32)

    def _cell_integrals(self) -> np.ndarray:
        """(owned cells, 1 + components): the area and the integral of every component per cell."""
        vals = self.expr.eval(self.mesh, self.cells)  # (cells, points * components)
        nq = len(self.weights)
        vals = vals.reshape(len(self.cells), nq, -1)
        w = self.weights[None, :] * vals[:, :, 0]
        return np.concatenate([w.sum(axis=1)[:, None], np.einsum("cq,cqk->ck", w, vals[:, :, 1:])], axis=1)

    def _averages(self, local_sums: np.ndarray) -> dict[str, np.ndarray]:
        total = np.empty_like(local_sums)
        self.mesh.comm.Allreduce(local_sums, total, op=MPI.SUM)
        out: dict[str, np.ndarray] = {"area": np.array(total[0])}
        i = 1
        for k in self.names:
            n = int(np.prod(self.shapes[k])) if self.shapes[k] else 1
            out[k] = (total[i : i + n] / total[0]).reshape(self.shapes[k])
            i += n
        return out

    def __call__(self) -> dict[str, np.ndarray]:
        return self._averages(self._cell_integrals().sum(axis=0))

    def by_region(self, regions: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        """Averages over each region (local cell indices; ghosts are ignored), one evaluation for all."""
        cell = self._cell_integrals()
        nloc = len(self.cells)
        return {name: self._averages(cell[c[c < nloc]].sum(axis=0)) for name, c in regions.items()}


class PointwiseMinimum:
    """Smallest value of a scalar UFL expression over the quadrature points of the owned cells, and where.

    ``position`` is the point the value belongs to (the mesh coordinates, or the evaluation
    configuration x_e of the Lagrangian frame).
    """

    def __init__(self, mesh: dolfinx.mesh.Mesh, quantity: Expr, position: Expr | None = None, degree: int = 2) -> None:
        self.mesh = mesh
        pts, _ = basix.make_quadrature(mesh.basix_cell(), degree)
        x = ufl.SpatialCoordinate(mesh) if position is None else position
        self.expr = jit.expression(ufl.as_vector([quantity, x[0], x[1]]), pts)
        nloc = mesh.topology.index_map(mesh.topology.dim).size_local
        self.cells = np.arange(nloc, dtype=np.int32)

    def __call__(self) -> tuple[float, np.ndarray]:
        comm = self.mesh.comm
        vals = self.expr.eval(self.mesh, self.cells).reshape(-1, 3)
        local = (np.inf, comm.rank)
        where = np.zeros(2)
        if len(vals):
            v = np.where(np.isfinite(vals[:, 0]), vals[:, 0], -np.inf)
            i = int(np.argmin(v))
            local, where = (float(v[i]), comm.rank), vals[i, 1:]
        value, owner = comm.allreduce(local, op=MPI.MINLOC)
        return value, np.asarray(comm.bcast(where, root=owner))


def positive_definite_rows(m: np.ndarray) -> np.ndarray:
    """Which rows (Mxx, Mxy, Myy) of ``m`` (shape (N, 3)) are positive-definite, by Sylvester's
    criterion M_xx > 0, det M > 0 (False for NaN; finiteness is the caller's to check)."""
    m = np.asarray(m, dtype=float).reshape(-1, 3)
    a, b, c = m[:, 0], m[:, 1], m[:, 2]
    with np.errstate(invalid="ignore", over="ignore"):
        return (a > 0.0) & (a * c - b * b > 0.0)


@dataclass
class ShapeCheck:
    """Smallest eigenvalue and range of det M over the nodes of M (P1/P2 nodal values)."""

    min_eigenvalue: float
    where: np.ndarray
    det_min: float
    det_max: float
    finite: bool


def check_shape(M: dolfinx.fem.Function) -> ShapeCheck:
    """Eigenvalues of M at its nodes (for P1 M, SPD at the nodes means SPD everywhere: convexity)."""
    V = M.function_space
    nloc = V.dofmap.index_map.size_local
    m = M.x.array.reshape(-1, 3)[:nloc]
    x = V.tabulate_dof_coordinates()[:nloc, :2]
    comm = V.mesh.comm
    finite = comm.allreduce(bool(np.all(np.isfinite(m))), op=MPI.LAND)
    if len(m):
        a, b, d = m[:, 0], m[:, 1], m[:, 2]
        det = a * d - b * b
        lam_min = 0.5 * (a + d) - np.sqrt(0.25 * (a - d) ** 2 + b * b)
        with np.errstate(invalid="ignore"):
            i = int(np.nanargmin(lam_min)) if np.isfinite(lam_min).any() else 0
        local = (float(lam_min[i]) if np.isfinite(lam_min[i]) else -np.inf, comm.rank)
        dmin, dmax = float(np.nanmin(det)) if finite else np.nan, float(np.nanmax(det)) if finite else np.nan
        where = x[i]
    else:
        local, dmin, dmax, where = (np.inf, comm.rank), np.inf, -np.inf, np.zeros(2)
    lam, owner = comm.allreduce(local, op=MPI.MINLOC)
    where = comm.bcast(where, root=owner)
    return ShapeCheck(
        lam, np.asarray(where), comm.allreduce(dmin, op=MPI.MIN), comm.allreduce(dmax, op=MPI.MAX), finite
    )
