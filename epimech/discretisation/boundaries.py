"""Boundary conditions on named boundaries: velocity (Dirichlet, per component), anchored (v = 0),
traction, free.

Velocity data and tractions (force per current length) are expressions of (x, y, t) (a velocity
component may also be a Python callable ``(x, t) -> UFL``, for verification) evaluated at
the scheme's evaluation time and configuration x_e (which depends on the unknown velocity in the
Lagrangian frame: the velocity data are refreshed from the current iterate before each residual).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation import jit
from epimech.physics.tensors import Expr
from epimech.scene.expressions import to_ufl
from epimech.scene.keys import BoundaryConfig, SceneError
from epimech.scene.loadings import Loading, PointConstraint, RotationConstraint, UniformConstraints, make_loading
from epimech.scene.schema import LoadingConfig
from geometry import Domain

import dolfinx
import ufl


@dataclass
class MeshLoading:
    """A loading (:class:`epimech.scene.loadings.Loading`) with its named constants as
    ``dolfinx.fem.Constant`` objects on a mesh, so that changing them never recompiles a form."""

    spec: Loading
    constants: dict[str, dolfinx.fem.Constant]

    @property
    def boundaries(self) -> tuple[BoundaryConfig, ...]:
        return self.spec.boundaries

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return self.spec.breakpoints

    @property
    def info(self) -> dict[str, Any]:
        return dict(self.spec.info)

    @property
    def uniform(self) -> UniformConstraints | None:
        return self.spec.uniform

    @property
    def points(self) -> tuple[PointConstraint | RotationConstraint, ...]:
        return self.spec.points

    @property
    def periodic_x(self) -> bool:
        return self.spec.periodic_x

    def update(self, t: float) -> None:
        """Set the constants to their values at the step's evaluation time t (before each step)."""
        for name, c in self.spec.constants.items():
            if c.at is not None:
                self.constants[name].value = c.at(t)

    def values(self) -> dict[str, float]:
        """The current numbers of the named constants."""
        return {k: float(c.value) for k, c in self.constants.items()}


def build_loading(mesh: dolfinx.mesh.Mesh, *, loading: LoadingConfig) -> MeshLoading:
    """The loading ``[loading]`` describes, its constants as Constants on ``mesh``."""
    spec = make_loading(loading=loading)
    return MeshLoading(spec, {k: dolfinx.fem.Constant(mesh, c.initial) for k, c in spec.constants.items()})


#: A velocity component given as a Python callable (x, t) -> UFL, for verification.
ComponentFunction = Callable[[Expr, Expr], Expr]


def as_boundary(b: BoundaryConfig | Mapping[str, Any]) -> BoundaryConfig:
    """A boundary entry; a mapping (a hand-built entry, e.g. with callable components) is converted."""
    if isinstance(b, BoundaryConfig):
        return b
    value = b.get("value")
    return BoundaryConfig(name=b["name"], type=b.get("type", "free"), value=None if value is None else tuple(value))


@dataclass
class VelocityData:
    """One Dirichlet component: the function holding its values and how to refresh them."""

    bc: dolfinx.fem.DirichletBC
    g: dolfinx.fem.Function
    expr: dolfinx.fem.Expression | None  # None: a constant number, set once
    cells: np.ndarray  # the cells next to the boundary (g is only read there)
    dofs: tuple[np.ndarray, np.ndarray]  # (mixed-space dofs, dofs of g) of the condition
    component: int = 0  # the velocity component it sets (0: v_x, 1: v_y)


@dataclass
class Boundaries:
    dirichlet: list[VelocityData] = field(default_factory=list)
    traction: list[tuple[int, Expr]] = field(default_factory=list)  # (facet tag, traction vector)
    has_natural: bool = False  # a traction or free boundary exists (fixes the pressure level)

    @property
    def bcs(self) -> list[dolfinx.fem.DirichletBC]:
        return [d.bc for d in self.dirichlet]

    def update(self) -> None:
        """Re-evaluate the Dirichlet data (time and predicted positions have changed)."""
        for d in self.dirichlet:
            if d.expr is not None:
                d.g.interpolate(d.expr, cells0=d.cells)

    def mismatch(self, w: dolfinx.fem.Function) -> float:
        """max |g - v| / max(|g|, 1) over the constrained dofs (0 when w satisfies every condition;
        collective)."""
        local = np.zeros(2)
        arr = w.x.array
        for d in self.dirichlet:
            if len(d.dofs[0]):
                g = d.g.x.array[d.dofs[1]]
                local = np.maximum(local, [np.max(np.abs(g - arr[d.dofs[0]])), np.max(np.abs(g))])
        glob = np.empty(2)
        w.function_space.mesh.comm.Allreduce(local, glob, op=_max_op())
        return float(glob[0] / max(glob[1], 1.0))

    def solve_fixed_point(self, w: dolfinx.fem.Function, rtol: float = 1e-14, max_it: int = 60) -> int:
        """Make the data g a fixed point v_b = g(x_e(v), t_e) at the constrained dofs, other dofs as in w.

        In the Lagrangian frame x_e = x_n + bv dt v depends on v, and the Jacobian's identity rows do
        not see that: Newton would then converge only linearly, at the rate bv dt |dg/dx|. The
        constrained values enter x_e at their own nodes, so iterating v_b <- g(x_e(v_b)) on the
        boundary alone (cheap: boundary cells) converges at that rate to round-off, and Newton stays
        quadratic. ``w`` is left as it was; returns the iterations (a diverging iteration, for
        bv dt |dg/dx| >= 1, stops and keeps the plain refresh).
        """
        moving = [d for d in self.dirichlet if d.expr is not None]
        if not moving:
            return 0
        comm = w.function_space.mesh.comm
        arr = w.x.array
        saved = [arr[d.dofs[0]].copy() for d in moving]
        last = np.inf
        it = 0
        try:
            while it < max_it:
                it += 1
                self.update()
                change = scale = 0.0
                for d in moving:
                    new = d.g.x.array[d.dofs[1]]
                    if len(new):
                        change = max(change, float(np.max(np.abs(new - arr[d.dofs[0]]))))
                        scale = max(scale, float(np.max(np.abs(new))))
                    arr[d.dofs[0]] = new
                glob = np.empty(2)
                comm.Allreduce(np.array([change, scale]), glob, op=_max_op())
                change, scale = glob
                if change <= rtol * scale or change == 0.0:
                    break
                if change >= last:  # not contracting: keep the first refresh
                    for d, old in zip(moving, saved, strict=True):
                        arr[d.dofs[0]] = old
                    self.update()
                    break
                last = change
        finally:
            for d, old in zip(moving, saved, strict=True):
                arr[d.dofs[0]] = old
        return it


def namespace(x: Expr, t: Expr, constants: Mapping[str, Any]) -> dict[str, Any]:
    """Names available to boundary expressions."""
    return {"x": x[0], "y": x[1], "t": t, **constants}


def build_boundaries(
    domain: Domain,
    W: dolfinx.fem.FunctionSpace,
    iv: int,
    entries: Sequence[BoundaryConfig | Mapping[str, Any]],
    x: Expr,
    t: Expr,
    constants: Mapping[str, Any],
) -> Boundaries:
    """Dirichlet conditions and traction terms for the velocity block ``W.sub(iv)``."""
    mesh = domain.mesh
    fdim = mesh.topology.dim - 1
    mesh.topology.create_connectivity(fdim, mesh.topology.dim)
    out = Boundaries()
    named = set()
    for i, b in enumerate(map(as_boundary, entries)):
        name = b.name
        tag = domain.boundary_id(name)
        named.add(name)
        where = f"boundary[{i}] ('{name}')"
        if b.type == "free":
            out.has_natural = True
            continue
        if b.type == "traction":
            ns = namespace(x, t, constants)
            components = _value(b, where)
            out.traction.append(
                (tag, ufl.as_vector([to_ufl(c, ns, f"{where}.value[{j}]") for j, c in enumerate(components)]))
            )
            out.has_natural = True
            continue
        facets = domain.boundary_facets(name)
        cells = dolfinx.mesh.compute_incident_entities(mesh.topology, facets, fdim, fdim + 1)
        ns = namespace(x, t, constants)
        value = (0.0, 0.0) if b.type == "anchored" else _value(b, where)
        for j, comp in enumerate(value):
            if comp == "free":
                out.has_natural = True
                continue
            sub = W.sub(iv).sub(j)
            Vj, _ = sub.collapse()
            g = dolfinx.fem.Function(Vj)
            e = None
            if callable(comp):
                data = comp(x, t)
            else:
                data = comp if isinstance(comp, (int, float)) else to_ufl(comp, ns, f"{where}.value[{j}]")
            if isinstance(data, (int, float)) or ufl.domain.extract_unique_domain(data) is None:
                g.x.array[:] = float(data)  # a number, or an expression of numbers only ("-3", "2 * pi")
            else:
                e = jit.expression(data, Vj.element.interpolation_points)
            dofs = dolfinx.fem.locate_dofs_topological((sub, Vj), fdim, facets)
            out.dirichlet.append(
                VelocityData(
                    dolfinx.fem.dirichletbc(g, dofs, sub), g, e, cells, (np.asarray(dofs[0]), np.asarray(dofs[1])), j
                )
            )
    all_ids = set(domain.boundaries)
    if all_ids - named:
        out.has_natural = True  # unnamed boundaries are traction-free
    return out


def _value(b: BoundaryConfig, where: str) -> tuple[float | str, float | str]:
    """The [x, y] components of a velocity or traction boundary (numbers, strings or callables)."""
    if b.value is None:  # the scene schema requires one; a hand-built entry may lack it
        raise SceneError(f"{where}: a '{b.type}' boundary needs a 'value' [x, y]")
    return b.value


def pressure_pin(W: dolfinx.fem.FunctionSpace, ip: int) -> dolfinx.fem.DirichletBC:
    """p = 0 at one dof (the pressure level is otherwise free when no boundary is natural).

    The dof is the pressure node with the lexicographically smallest (x, y) over all ranks: a node of
    the mesh whatever its shape (the corner of the bounding box need not be one).
    """
    sub = W.sub(ip)
    Vp, _ = sub.collapse()
    nloc = Vp.dofmap.index_map.size_local
    xs = Vp.tabulate_dof_coordinates()[:nloc, :2]
    local = tuple(map(float, xs[np.lexsort((xs[:, 1], xs[:, 0]))[0]])) if nloc else (np.inf, np.inf)
    gx0 = min(W.mesh.comm.allgather(local))
    dofs = dolfinx.fem.locate_dofs_geometrical(
        (sub, Vp), lambda x: np.isclose(x[0], gx0[0], rtol=0, atol=1e-13) & np.isclose(x[1], gx0[1], rtol=0, atol=1e-13)
    )
    zero = dolfinx.fem.Function(Vp)
    return dolfinx.fem.dirichletbc(zero, dofs, sub)


def _max_op() -> Any:
    from mpi4py import MPI

    return MPI.MAX
