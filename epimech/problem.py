"""The discrete problem of one time step: the monolithic (v, p, M) residual and its SNES solve.

Residual on the mesh at t_n (pulled back from the evaluation configuration, see
:mod:`epimech.frames`), for test functions (w, q, N):

    force balance (Eq. 17):  int sigma(L, M_e, p) : grad_e w  dx_e  -  int t . w  ds_e  = 0
    incompressibility:       -int q tr L  dx_e = 0
    kinematics (Eq. 2):      int [ (a1 M1 + a0 M0 + am Mm)/dt - f(M_e, L) ] : N  dx_n = 0

with f(M, L) = (L - D_r) M + M (L - D_r)^T. The Jacobian is UFL's exact derivative. Optional
:class:`~epimech.sources.Sources` add a body force, tractions and a source of the M equation
(manufactured solutions); none by default.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _dolfinx  # noqa: F401
import dolfinx
import dolfinx.fem.petsc
import ufl
from petsc4py import PETSc

from geometry import Domain

from . import kinematics
from .boundary import Boundaries, build_boundaries, pressure_pin
from .coefficients import CoefficientFactory
from .frames import make_frame
from .jacobian import JacobianReuse
from .linear_solvers import MUMPS_OPTIONS, SchurFieldSplit, default_options
from .sources import Sources
from .spaces import MixedSpace, mixed_space
from .tensors import components_from_symmetric, symmetric_from_components
from .timeschemes import SchemeConstants

SNES_OPTIONS: dict[str, Any] = {
    "snes_type": "newtonls",
    "snes_linesearch_type": "basic",
    "snes_rtol": 1e-10,
    "snes_atol": 1e-12,
    "snes_stol": 0.0,
    "snes_max_it": 20,
    "snes_divergence_tolerance": 1e8,
}
DEFAULT_PETSC_OPTIONS: dict[str, Any] = {**SNES_OPTIONS, **MUMPS_OPTIONS}


@dataclass
class StepResult:
    converged: bool
    iterations: int
    reason: int
    linear_iterations: int = 0  # Krylov iterations of the solve (1 per Newton iteration with LU)


class StepProblem:
    """Spaces, state, forms and solver for the (v, p, M) step of a scene on a domain."""

    def __init__(self, domain: Domain, scene: Mapping[str, Any], boundaries: list[dict[str, Any]],
                 constants: Mapping[str, dolfinx.fem.Constant], prefix: str = "epimech_",
                 jit_options: dict | None = None, sources: Sources | None = None) -> None:
        mesh = domain.mesh
        self.domain = domain
        model_s = scene["model"]
        disc = scene["discretisation"]
        self.incompressible = bool(model_s["incompressible"])
        self.space = sp = mixed_space(mesh, self.incompressible, disc["M_degree"])
        W = sp.W
        self.w = dolfinx.fem.Function(W, name="state")
        self.w_start = dolfinx.fem.Function(W)  # state at t_n (rollback of a failed step)
        self.VM, self._M_dofs = sp.collapse_with_dofs(sp.iM)
        self.Vv = sp.collapse(sp.iv)
        self.M_n = dolfinx.fem.Function(self.VM, name="M_n")
        self.M_nm1 = dolfinx.fem.Function(self.VM, name="M_nm1")
        self.sc = sc = SchemeConstants(mesh, scene["time"]["scheme"])
        self.jit_options = jit_options

        v, p, M1 = sp.split(self.w)
        self.v, self.p, self.M1 = v, p, M1
        self.frame = frame = make_frame(disc["frame"], mesh, sc, v)
        self.t_eval = sc.t_eval
        self.constants = dict(constants)

        # the model, with every non-zero scalar coefficient as a Constant
        self.coefficients = cf = CoefficientFactory(mesh, self.constants)
        self.model = cf.tissue_model(scene)

        # kinematics of the step
        M0 = symmetric_from_components(self.M_n)
        Mm = symmetric_from_components(self.M_nm1)
        self.M_e = M_e = sc.theta * M1 + (1.0 - sc.theta) * M0
        self.L = L = frame.velocity_gradient(v)
        rate = (sc.a1 * M1 + sc.a0 * M0 + sc.am * Mm) / sc.dt
        self.fluxes = fl = self.model.fluxes(L, M_e)
        self.sigma = fl.stress(p)

        # boundary conditions
        self.boundaries: Boundaries = build_boundaries(
            domain, W, sp.iv, boundaries, frame.position(), self.t_eval, self.constants)
        self.bcs = self.boundaries.bcs
        self.pressure_pinned = False
        if self.incompressible and not self.boundaries.has_natural:
            self.bcs.append(pressure_pin(W, sp.ip))
            self.pressure_pinned = True

        # residual
        wt, qt, Nt = sp.split_components(ufl.TestFunction(W))
        q = disc["quadrature_degree"]
        dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": q})
        Je = frame.volume_factor()
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=domain.facet_tags, metadata={"quadrature_degree": q})
        R = ufl.inner(self.sigma, frame.grad(wt)) * Je * dx
        if domain.facet_tags is not None and self.boundaries.traction:
            for tag, tvec in self.boundaries.traction:
                R -= ufl.inner(tvec, wt) * frame.surface_factor() * ds(tag)
        if self.incompressible:
            R -= qt * ufl.tr(L) * Je * dx
        Mrate = frame.material_rate(rate, M_e, v) - kinematics.shape_rate(M_e, L, fl.Dr)
        if sources is not None:
            x_e, t_e = frame.position(), self.t_eval
            if sources.force is not None:
                R -= ufl.inner(sources.force(x_e, t_e), wt) * Je * dx
            if sources.shape is not None:
                Mrate = Mrate - sources.shape(x_e, t_e)
            if sources.traction:  # (a fixed mesh's normal is the facet normal)
                n_e = frame.normal() if hasattr(frame, "normal") else ufl.FacetNormal(mesh)
                for name, g in sources.traction.items():
                    R -= ufl.inner(g(x_e, t_e, n_e), wt) * frame.surface_factor() * ds(domain.boundary_id(name))
        R += ufl.inner(components_from_symmetric(Mrate), Nt) * dx
        self.residual = R
        self.jacobian = ufl.derivative(R, self.w, ufl.TrialFunction(W))

        self.linear_solver = linear = scene["solver"]["linear"]
        opts = {**SNES_OPTIONS, **default_options(linear), **scene["solver"]["petsc_options"]}
        self.petsc_options = opts
        self.problem = dolfinx.fem.petsc.NonlinearProblem(
            self.residual, self.w, bcs=self.bcs, J=self.jacobian, petsc_options_prefix=prefix,
            jit_options=jit_options)
        self.snes: PETSc.SNES = self.problem.solver
        # Options stay in the database under this problem's prefix: solver pieces created later
        # (the MUMPS factor, fieldsplit blocks) read them when they are set up.
        db = PETSc.Options()
        for k, val in opts.items():
            db[f"{prefix}{k}"] = val
        jctx = {"u": self.w, "jacobian": self.problem.J, "preconditioner": None, "bcs": self.bcs}
        self.fieldsplit: SchurFieldSplit | None = None
        A, P = self.problem.A, self.problem.A
        precondition = None
        if linear == "fieldsplit":
            eta = model_s["eta"] if isinstance(model_s["eta"], float) and model_s["eta"] > 0 else 1.0
            self.fieldsplit = SchurFieldSplit(sp, A, jctx, eta, self.bcs)
            assemble, precondition, P = self.fieldsplit.assemble, self.fieldsplit.precondition, self.fieldsplit.P
        else:
            def assemble(snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P_: PETSc.Mat) -> None:
                dolfinx.fem.petsc.assemble_jacobian(snes, x, J, None, **jctx)
        solver_s = scene["solver"]
        self.jacobian_policy = JacobianReuse(assemble, solver_s["reuse_rate"], solver_s["reuse_jacobian"],
                                             precondition)
        self.snes.setJacobian(self.jacobian_policy, A, P)
        self.snes.setFromOptions()
        if self.fieldsplit is not None:
            self.fieldsplit.attach(self.snes)
        # Dirichlet data depend on the evaluation configuration x_e(v): before every residual they are
        # made a fixed point v = g(x_e(v), t_e) on the boundary, given the current iterate elsewhere
        # (the Jacobian's identity rows do not see dg/dv; without this Newton converges linearly at
        # the rate bv dt |dg/dx|, see Boundaries.solve_fixed_point).
        ctx = {"u": self.w, "residual": self.problem.F, "jacobian": self.problem.J, "bcs": self.bcs}

        def residual(snes: PETSc.SNES, x: PETSc.Vec, b: PETSc.Vec) -> None:
            x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            dolfinx.fem.petsc.assign(x, self.w)
            self.boundaries.solve_fixed_point(self.w)
            dolfinx.fem.petsc.assemble_residual(snes, x, b, **ctx)

        self.snes.setFunction(residual, self.problem.b)

    # ------------------------------------------------------------------------------------
    @property
    def num_dofs(self) -> int:
        im = self.space.W.dofmap.index_map
        return im.size_global * self.space.W.dofmap.index_map_bs

    def set_initial(self, M0: float | ufl.core.expr.Expr) -> None:
        """v = 0, p = 0 and M = M0 I (a number) or M = M0 (a symmetric 2x2 UFL tensor of the mesh's x)."""
        if isinstance(M0, (int, float)):
            self.M_n.interpolate(lambda x: np.vstack([np.full(x.shape[1], M0), np.zeros(x.shape[1]),
                                                      np.full(x.shape[1], M0)]))
        else:
            self.M_n.interpolate(dolfinx.fem.Expression(components_from_symmetric(M0),
                                                        self.VM.element.interpolation_points,
                                                        comm=self.domain.mesh.comm))
        self.M_nm1.x.array[:] = self.M_n.x.array
        self.w.x.array[:] = 0.0
        self._assign_M(self.M_n)
        self.w_start.x.array[:] = self.w.x.array

    def _assign_M(self, src: dolfinx.fem.Function) -> None:
        self.w.x.array[self._M_dofs] = src.x.array

    def state(self) -> list[np.ndarray]:
        """The time-integrated state at t_n: nodal values of M and, on a moving mesh, node positions."""
        out = [self.M_n.x.array]
        if hasattr(self.frame, "positions"):
            out.append(self.frame.positions().ravel())
        return out

    def step_state(self) -> list[np.ndarray]:
        """The state the current iterate gives at t_n + dt (as :meth:`state`), the mesh left unmoved."""
        out = [self.w.x.array[self._M_dofs]]
        if hasattr(self.frame, "positions"):
            out.append((self.frame.positions() + self.frame.step_displacement()).ravel())
        return out

    def velocity(self) -> dolfinx.fem.Function:
        return self.w.sub(self.space.iv).collapse()

    def shape(self) -> dolfinx.fem.Function:
        return self.w.sub(self.space.iM).collapse()

    def prepare(self, t: float, dt: float, dt_prev: float | None) -> None:
        """Set the scheme for the step [t, t + dt] and refresh the Dirichlet data."""
        w = self.sc.set(t, dt, dt_prev)
        self.jacobian_policy.step_coefficients((dt, w))
        self.boundaries.update()

    def solve(self) -> StepResult:
        self.w_start.x.array[:] = self.w.x.array
        try:
            self.problem.solve()
            reason = self.snes.getConvergedReason()
        except RuntimeError:
            reason = -100
        its = self.snes.getIterationNumber()
        ok = reason > 0 and bool(np.all(np.isfinite(self.w.x.array)))
        ok = self.domain.mesh.comm.allreduce(ok, op=_land())
        return StepResult(ok, its, reason, self.snes.getLinearSolveIterations())

    def rollback(self) -> None:
        self.w.x.array[:] = self.w_start.x.array
        self.jacobian_policy.invalidate()

    def accept(self) -> None:
        """After a converged step: move the mesh and shift the M history."""
        self.frame.advance(self.v)
        if self.fieldsplit is not None:
            self.fieldsplit.mesh_moved()
        self.M_nm1.x.array[:] = self.M_n.x.array
        M = self.shape()
        self.M_n.x.array[:] = M.x.array


def _land():
    from mpi4py import MPI
    return MPI.LAND
