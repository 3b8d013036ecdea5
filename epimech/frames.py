"""Frames of reference for the discretisation.

Lagrangian frame: the mesh moves with the tissue. A step is assembled on the mesh at t_n and
pulled back from the configuration where the scheme evaluates the physics,
x_e = x_n + dx_e(v) (see :mod:`epimech.timeschemes`):

    F_e = I + grad_n dx_e,  L = grad_n(v) F_e^-1,  dx_e = J_e dx_n,  ds_e = |J_e F_e^-T N| ds_n.

The geometry is therefore implicit in the unknown v (no explicit free-boundary update, which
is unstable for large steps), and the Lagrange derivative of M is the nodal time difference
(the nodes are material points). After the step the mesh nodes move by dx_step.
"""

from __future__ import annotations

import numpy as np

from . import _dolfinx  # noqa: F401
import dolfinx
import ufl

from .tensors import I2, Expr
from .timeschemes import SchemeConstants


class LagrangianFrame:
    """Kinematics of a step in the moving-mesh (updated Lagrangian) frame."""

    name = "lagrangian"

    def __init__(self, mesh: dolfinx.mesh.Mesh, sc: SchemeConstants, v: Expr) -> None:
        self.mesh = mesh
        self.sc = sc
        P1 = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (2,)))
        self.V1 = P1
        self.d_prev = dolfinx.fem.Function(P1, name="d_prev")  # x_n - x_{n-1}
        self.v = v
        self.u_e = sc.bv * sc.dt * v + sc.bd * self.d_prev
        self.F = I2 + ufl.grad(self.u_e)
        self.Finv = ufl.inv(self.F)
        self.J = ufl.det(self.F)
        self.X = ufl.SpatialCoordinate(mesh)
        self._node_map = _geometry_to_dofs(mesh, P1)
        self._step = dolfinx.fem.Function(P1)
        self._area0 = _signed_areas(mesh)  # reference orientation of each owned cell

    # --- kinematics on the evaluation configuration -----------------------------------
    def grad(self, f: Expr) -> Expr:
        """Spatial gradient on the evaluation configuration."""
        return ufl.grad(f) * self.Finv

    def velocity_gradient(self, v: Expr) -> Expr:
        return self.grad(v)

    def volume_factor(self) -> Expr:
        return self.J

    def surface_factor(self) -> Expr:
        N = ufl.FacetNormal(self.mesh)
        n = self.J * self.Finv.T * N
        return ufl.sqrt(ufl.inner(n, n))

    def position(self) -> Expr:
        """x_e, the evaluation configuration (exact within the step's unknowns)."""
        return self.X + self.u_e

    def material_rate(self, rate: Expr, M_e: Expr, v: Expr) -> Expr:
        """The Lagrange derivative: nodes are material points, so the nodal difference is it."""
        return rate

    # --- after an accepted step ------------------------------------------------------
    def advance(self, v: dolfinx.fem.Function) -> None:
        """Move the mesh nodes by dx_step = gv dt v + gd d_prev and keep it as d_prev."""
        sc = self.sc
        expr = dolfinx.fem.Expression(sc.gv * sc.dt * v + sc.gd * self.d_prev,
                                      self.V1.element.interpolation_points)
        self._step.interpolate(expr)
        self._step.x.scatter_forward()
        disp = self._step.x.array.reshape(-1, 2)
        self.mesh.geometry.x[:, :2] += disp[self._node_map]
        self.d_prev.x.array[:] = self._step.x.array
        self.d_prev.x.scatter_forward()

    def check_orientation(self) -> tuple[float, np.ndarray]:
        """Smallest ratio (current / initial signed area) over owned cells, and that cell's midpoint."""
        a = _signed_areas(self.mesh)
        if len(a) == 0:
            return np.inf, np.zeros(2)
        r = a / self._area0
        i = int(np.argmin(r))
        p = self.mesh.geometry.x[self.mesh.geometry.dofmaps[0][i]]
        return float(r[i]), p.mean(axis=0)[:2]


def _geometry_to_dofs(mesh: dolfinx.mesh.Mesh, V1: dolfinx.fem.FunctionSpace) -> np.ndarray:
    """For each geometry node, the P1 dof at the same vertex (both numberings are per cell)."""
    gdofs = mesh.geometry.dofmaps[0]
    vdofs = V1.dofmap.list
    n = mesh.geometry.x.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    out[gdofs.ravel()] = vdofs.ravel()
    if (out < 0).any():
        raise RuntimeError("mesh has geometry nodes outside every cell")
    return out


def _signed_areas(mesh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Twice the signed area of each owned (affine) triangle."""
    nloc = mesh.topology.index_map(mesh.topology.dim).size_local
    p = mesh.geometry.x[mesh.geometry.dofmaps[0][:nloc]]
    return (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1])


FRAMES = {"lagrangian": LagrangianFrame}


def make_frame(name: str, mesh: dolfinx.mesh.Mesh, sc: SchemeConstants, v: Expr) -> LagrangianFrame:
    """The frame a scene's ``discretisation.frame`` names."""
    if name not in FRAMES:
        raise ValueError(f"discretisation.frame = {name!r}: expected one of {sorted(FRAMES)}")
    return FRAMES[name](mesh, sc, v)
