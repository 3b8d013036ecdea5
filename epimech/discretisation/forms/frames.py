"""Frames of reference for the discretisation.

A frame (the :class:`Frame` protocol) gives the kinematics of one step: ``grad``,
``velocity_gradient``, ``volume_factor``, ``surface_factor``, ``normal``, ``position`` (the
configuration the physics is evaluated on), ``material_rate`` (the Lagrange derivative of M from the
scheme's nodal rate), ``advance`` (after a step; ``moves_mesh`` says whether the nodes move), and
two hooks of the M equation (Eq. 2): ``shape_test`` (its test function: SUPG in the Eulerian frame)
and ``inflow`` (its boundary term, or None).

Lagrangian frame: the mesh moves with the tissue. A step is assembled on the mesh at t_n and
pulled back from the configuration where the scheme evaluates the physics,
x_e = x_n + dx_e(v) (see :mod:`epimech.discretisation.forms.schemes`):

    F_e = I + grad_n dx_e,  L = grad_n(v) F_e^-1,  dx_e = J_e dx_n,  ds_e = |J_e F_e^-T N| ds_n.

The geometry is therefore implicit in the unknown v (no explicit free-boundary update, which
is unstable for large steps), and the Lagrange derivative of M is the nodal time difference
(the nodes are material points). After the step the mesh nodes move by dx_step.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation import jit
from epimech.discretisation.forms.schemes import SchemeConstants
from epimech.physics.tensors import I2, Expr
from epimech.scene.choices import FRAMES

import dolfinx
import ufl


class Frame(Protocol):
    """The kinematics of one step in a frame of reference (see the module docstring)."""

    name: str
    moves_mesh: bool  # the mesh nodes are material points that move with the tissue
    V1: dolfinx.fem.FunctionSpace  # P1 vectors on the mesh

    def grad(self, f: Expr) -> Expr: ...
    def velocity_gradient(self, v: Expr) -> Expr: ...
    def volume_factor(self) -> Expr: ...
    def surface_factor(self) -> Expr: ...
    def normal(self) -> Expr: ...
    def position(self) -> Expr: ...
    def material_rate(self, rate: Expr, M_e: Expr, v: Expr) -> Expr: ...
    def shape_test(self, N: Expr, v: Expr) -> Expr: ...
    def inflow(self, jump: Expr, N: Expr, v: Expr) -> Expr | None: ...
    def positions(self) -> np.ndarray: ...
    def step_displacement(self) -> np.ndarray: ...
    def advance(self, v: dolfinx.fem.Function) -> None: ...
    def check_orientation(self, displacement: np.ndarray | None = None) -> tuple[float, np.ndarray]: ...


class LagrangianFrame:
    """Kinematics of a step in the moving-mesh (updated Lagrangian) frame."""

    name = "lagrangian"
    moves_mesh = True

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
        self._step_expr = jit.expression(sc.gv * sc.dt * v + sc.gd * self.d_prev, P1.element.interpolation_points)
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

    def normal(self) -> Expr:
        """Outward unit normal of the evaluation configuration, F_e^-T N / |F_e^-T N| (Nanson)."""
        n = self.Finv.T * ufl.FacetNormal(self.mesh)
        return n / ufl.sqrt(ufl.inner(n, n))

    def position(self) -> Expr:
        """x_e, the evaluation configuration (exact within the step's unknowns)."""
        return self.X + self.u_e

    def material_rate(self, rate: Expr, M_e: Expr, v: Expr) -> Expr:
        """The Lagrange derivative: nodes are material points, so the nodal difference is it."""
        return rate

    def shape_test(self, N: Expr, v: Expr) -> Expr:
        """Test function of the M equation: plain Galerkin (nodal ODEs)."""
        return N

    def inflow(self, jump: Expr, N: Expr, v: Expr) -> Expr | None:
        """No material crosses the boundary of a Lagrangian mesh: no inflow term."""
        return None

    # --- after an accepted step ------------------------------------------------------
    def step_displacement(self) -> np.ndarray:
        """dx_step = gv dt v + gd d_prev at the mesh's geometry nodes (the step's current iterate), (n, 2)."""
        self._step.interpolate(self._step_expr)
        self._step.x.scatter_forward()
        return self._step.x.array.reshape(-1, 2)[self._node_map]

    def positions(self) -> np.ndarray:
        """The geometry nodes at t_n, (n, 2) (a view: the mesh's own coordinates)."""
        return self.mesh.geometry.x[:, :2]

    def advance(self, v: dolfinx.fem.Function) -> None:
        """Move the mesh nodes by dx_step = gv dt v + gd d_prev and keep it as d_prev."""
        self.mesh.geometry.x[:, :2] += self.step_displacement()
        self.d_prev.x.array[:] = self._step.x.array
        self.d_prev.x.scatter_forward()

    def check_orientation(self, displacement: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """Smallest ratio (current / initial signed area) over owned cells, and that cell's midpoint;
        ``displacement`` (geometry nodes, (n, 2)): of the mesh moved by it (a step not yet accepted)."""
        x = self.mesh.geometry.x[:, :2] if displacement is None else self.mesh.geometry.x[:, :2] + displacement
        a = _signed_areas(self.mesh, x)
        if len(a) == 0:
            return np.inf, np.zeros(2)
        r = a / self._area0
        i = int(np.argmin(r))
        return float(r[i]), x[self.mesh.geometry.dofmaps[0][i]].mean(axis=0)


class EulerianFrame:
    """A fixed mesh: the configuration is the mesh, M is advected (paper Eq. 2, dM/dt = d_t M + v.grad M).

    Plain Galerkin advection of M is unstable (round-off grows without bound), so the
    M equation is tested with the SUPG function N + tau (v.grad) N, tau = s / sqrt((2/dt)^2 +
    (2|v|/h)^2), which keeps the method consistent (the strong residual is what is weighted).
    Where material enters (v.n < 0), M is set weakly to the inflow state M_in by the upwind term
    int (v.n)^- (M_e - M_in) : N ds, the standard weak inflow condition of advection.
    """

    name = "eulerian"
    moves_mesh = False

    def __init__(self, mesh: dolfinx.mesh.Mesh, sc: SchemeConstants, v: Expr, supg: float = 1.0) -> None:
        self.mesh = mesh
        self.sc = sc
        self.v = v
        self.supg = float(supg)
        self.X = ufl.SpatialCoordinate(mesh)
        # P1 vectors on the fixed mesh (e.g. the position field X0 of scene expressions; in this frame
        # the mesh position is not a material coordinate, so expressions of X see the fixed position)
        self.V1 = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (2,)))

    def grad(self, f: Expr) -> Expr:
        return ufl.grad(f)

    def velocity_gradient(self, v: Expr) -> Expr:
        return ufl.grad(v)

    def volume_factor(self) -> Expr:
        return ufl.as_ufl(1.0)

    def surface_factor(self) -> Expr:
        return ufl.as_ufl(1.0)

    def normal(self) -> Expr:
        """Outward unit normal of the fixed mesh."""
        return ufl.FacetNormal(self.mesh)

    def position(self) -> Expr:
        return self.X

    def material_rate(self, rate: Expr, M_e: Expr, v: Expr) -> Expr:
        """d_t M + (v.grad) M, with d_t M the scheme's nodal rate."""
        return rate + ufl.dot(ufl.grad(M_e), v)

    def supg_tau(self, v: Expr) -> Expr:
        h = ufl.CellDiameter(self.mesh)
        vv = ufl.sqrt(ufl.inner(v, v) + 1e-30)
        return self.supg / ufl.sqrt((2.0 / self.sc.dt) ** 2 + (2.0 * vv / h) ** 2)

    def shape_test(self, N: Expr, v: Expr) -> Expr:
        if self.supg == 0.0:
            return N
        return N + self.supg_tau(v) * ufl.dot(ufl.grad(N), v)

    def inflow(self, jump: Expr, N: Expr, v: Expr) -> Expr:
        """(v.n)^- (M_e - M_in) : N, written smoothly as (|v.n| - v.n)/2."""
        vn = ufl.dot(v, ufl.FacetNormal(self.mesh))
        return 0.5 * (ufl.sqrt(vn * vn + 1e-30) - vn) * ufl.inner(jump, N)

    def positions(self) -> np.ndarray:
        """The geometry nodes, (n, 2) (a view: the mesh's own coordinates; they never move)."""
        return self.mesh.geometry.x[:, :2]

    def step_displacement(self) -> np.ndarray:
        """The nodes do not move: zeros, (n, 2)."""
        return np.zeros_like(self.positions())

    def advance(self, v: dolfinx.fem.Function) -> None:
        """The mesh does not move."""

    def check_orientation(self, displacement: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        return 1.0, np.zeros(2)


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


def _signed_areas(mesh: dolfinx.mesh.Mesh, x: np.ndarray | None = None) -> np.ndarray:
    """Twice the signed area of each owned (affine) triangle (nodes at ``x``, default the mesh's)."""
    nloc = mesh.topology.index_map(mesh.topology.dim).size_local
    p = (mesh.geometry.x if x is None else x)[mesh.geometry.dofmaps[0][:nloc]]
    return (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1])


def make_frame(name: str, mesh: dolfinx.mesh.Mesh, sc: SchemeConstants, v: Expr, *, supg: float = 1.0) -> Frame:
    """The frame a scene's ``discretisation.frame`` names (``supg``: the Eulerian frame's SUPG factor)."""
    if name == "lagrangian":
        return LagrangianFrame(mesh, sc, v)
    if name == "eulerian":
        return EulerianFrame(mesh, sc, v, supg=supg)
    raise ValueError(f"discretisation.frame = {name!r}: expected one of {sorted(FRAMES)}")
