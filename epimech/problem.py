"""The discrete problem of one time step: the monolithic (v, p, M) residual and its SNES solve.

Residual on the mesh at t_n (pulled back from the evaluation configuration, see
:mod:`epimech.frames`), for test functions (w, q, N):

    force balance (Eq. 17):  int sigma(L, M_e, p) : grad_e w  dx_e  -  int t . w  ds_e  = 0
    incompressibility:       -int q tr L  dx_e = 0
    kinematics (Eq. 2):      int [ (a1 q1 + a0 q0 + am qm)/dt - G(q_e, L) ] : N  dx_n = 0

where q is the shape unknown of the formulation (:mod:`epimech.formulations`): q = M with
G = f(M_e, L) = (L - D_r) M_e + M_e (L - D_r)^T ('direct'), or q = log M with G its log-space
form ('log'); M_e = M(q_e), q_e = theta q1 + (1 - theta) q0. The Jacobian is UFL's exact derivative.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _dolfinx  # noqa: F401
import dolfinx
import dolfinx.fem.petsc
import ufl
from petsc4py import PETSc

from geometry import Domain

from .boundary import Boundaries, build_boundaries, pressure_pin
from .coefficients import CoefficientFactory
from .failures import EXPLANATIONS, NAN_REASONS, DofLocator, reason_name
from .formulations import make_formulation
from .initial import InitialShapeError
from .frames import make_frame
from .model import TissueModel
from .spaces import MixedSpace, mixed_space
from .tensors import components_from_symmetric, symmetric_from_components
from .timeschemes import SchemeConstants

DEFAULT_PETSC_OPTIONS: dict[str, Any] = {
    "snes_type": "newtonls",
    "snes_linesearch_type": "basic",
    "snes_rtol": 1e-10,
    "snes_atol": 1e-12,
    "snes_stol": 0.0,
    "snes_max_it": 20,
    "snes_divergence_tolerance": 1e8,
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
    "mat_mumps_icntl_14": 200,
}


@dataclass
class StepResult:
    converged: bool
    iterations: int
    reason: int
    detail: str = ""  # why it failed: the reason's name, and where a residual/iterate is not finite


class StepProblem:
    """Spaces, state, forms and solver for the (v, p, M) step of a scene on a domain."""

    def __init__(self, domain: Domain, scene: Mapping[str, Any], boundaries: list[dict[str, Any]],
                 constants: Mapping[str, dolfinx.fem.Constant], prefix: str = "epimech_",
                 jit_options: dict | None = None) -> None:
        mesh = domain.mesh
        self.domain = domain
        model_s = scene["model"]
        disc = scene["discretisation"]
        self.incompressible = bool(model_s["incompressible"])
        self.space = sp = mixed_space(mesh, self.incompressible, disc["M_degree"])
        W = sp.W
        self.w = dolfinx.fem.Function(W, name="state")
        self.w_start = dolfinx.fem.Function(W)  # state at t_n (rollback of a failed step)
        self.VM = sp.collapse(sp.iM)
        self.Vv = sp.collapse(sp.iv)
        # the shape unknown q at t_n, t_{n-1} (q = M or log M) and M at t_n (M_n is q_n when q = M)
        self.formulation = form = make_formulation(model_s["formulation"])
        self.q_n = dolfinx.fem.Function(self.VM, name="q_n")
        self.q_nm1 = dolfinx.fem.Function(self.VM, name="q_nm1")
        self.M_n = self.q_n if form.is_direct else dolfinx.fem.Function(self.VM, name="M_n")
        self.sc = sc = SchemeConstants(mesh, scene["time"]["scheme"])
        self.jit_options = jit_options

        v, p, q1 = sp.split(self.w)
        M1 = form.shape(q1)
        self.v, self.p, self.q1, self.M1 = v, p, q1, M1
        self.frame = frame = make_frame(disc["frame"], mesh, sc, v)
        self.t_eval = sc.t_eval
        self.constants = dict(constants)

        # the model, with every non-zero scalar coefficient as a Constant and every spatially varying
        # one as a field; expressions see x = x_e, X = the initial position, t = t_eval
        self.X0 = dolfinx.fem.Function(frame.V1, name="X0")
        self.X0.interpolate(lambda x: x[:2])
        self.coefficients = cf = CoefficientFactory(domain, self.constants, x=frame.position(), X=self.X0,
                                                    t=self.t_eval)
        self._scene_model, self._scene_signal = model_s, scene["signal"]
        self.model = self._build_model(cf)

        # kinematics of the step
        q0 = symmetric_from_components(self.q_n)
        qm = symmetric_from_components(self.q_nm1)
        q_e = sc.theta * q1 + (1.0 - sc.theta) * q0
        self.M_e = M_e = form.shape(q_e)
        self.L = L = frame.velocity_gradient(v)
        rate = (sc.a1 * q1 + sc.a0 * q0 + sc.am * qm) / sc.dt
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
        R = ufl.inner(self.sigma, frame.grad(wt)) * Je * dx
        f_ex = self.model.external_force(v)
        if f_ex is not None:
            R -= ufl.inner(f_ex, wt) * Je * dx
        if domain.facet_tags is not None and self.boundaries.traction:
            ds = ufl.Measure("ds", domain=mesh, subdomain_data=domain.facet_tags, metadata={"quadrature_degree": q})
            for tag, tvec in self.boundaries.traction:
                R -= ufl.inner(tvec, wt) * frame.surface_factor() * ds(tag)
        if self.incompressible:
            R -= qt * ufl.tr(L) * Je * dx
        qrate = frame.material_rate(rate, q_e, v) - form.evolution(q_e, M_e, L, fl.Dr)
        R += ufl.inner(components_from_symmetric(qrate), Nt) * dx
        self.residual = R
        self.jacobian = ufl.derivative(R, self.w, ufl.TrialFunction(W))

        opts = dict(DEFAULT_PETSC_OPTIONS)
        opts.update(scene["solver"]["petsc_options"])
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
        self.snes.setFromOptions()
        # Dirichlet data depend on the evaluation configuration x_e(v): refresh them from the current
        # iterate before every residual, so that at convergence v = g(x_e(v), t_e) holds exactly
        # (the identity rows of the Jacobian make this a fixed point with rate ~ dt |dg/dx|).
        ctx = {"u": self.w, "residual": self.problem.F, "jacobian": self.problem.J, "bcs": self.bcs}

        # The SNES keeps this callback alive from C, where Python's garbage collector cannot see the
        # cycle problem -> SNES -> callback -> problem: hold the problem weakly, or every StepProblem
        # (~20 MPI communicators each) would live until exit.
        boundaries, w = self.boundaries, self.w

        def residual(snes: PETSc.SNES, x: PETSc.Vec, b: PETSc.Vec) -> None:
            x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            dolfinx.fem.petsc.assign(x, w)
            boundaries.update()
            dolfinx.fem.petsc.assemble_residual(snes, x, b, **ctx)

        self.snes.setFunction(residual, self.problem.b)

    # ------------------------------------------------------------------------------------
    @property
    def num_dofs(self) -> int:
        im = self.space.W.dofmap.index_map
        return im.size_global * self.space.W.dofmap.index_map_bs

    def _build_model(self, cf: CoefficientFactory) -> TissueModel:
        m = self._scene_model
        return TissueModel.from_values(
            cf.model_values(m), cf.constant, energy=m["energy"], hexagon_factor=m["hexagon_factor"],
            incompressible=self.incompressible, Q=cf.signal(self._scene_signal))

    def model_at(self, x: ufl.core.expr.Expr, t: ufl.core.expr.Expr) -> TissueModel:
        """The same model with its expressions evaluated at position ``x`` and time ``t`` (diagnostics)."""
        return self._build_model(self.coefficients.with_configuration(x, t))

    def set_initial(self, M0: float, shape: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        """v = 0, p = 0 and M = M0 I, or M = shape(x) ((3, n) values (Mxx, Mxy, Myy) at points x (3, n));
        the unknown q_n is that M's nodal values, or their logarithm (log formulation)."""
        M = dolfinx.fem.Function(self.VM)
        if shape is None:
            M.interpolate(lambda x: np.vstack([np.full(x.shape[1], M0), np.zeros(x.shape[1]),
                                               np.full(x.shape[1], M0)]))
        else:
            M.interpolate(shape)
        M.x.scatter_forward()
        try:
            self.q_n.x.array[:] = self.formulation.unknown_from_shape(M.x.array).ravel()
        except ValueError as e:
            raise InitialShapeError(f"initial M: {e}") from None
        self.q_nm1.x.array[:] = self.q_n.x.array
        self.w.x.array[:] = 0.0
        self._assign_M(self.q_n)
        self.w_start.x.array[:] = self.w.x.array
        self.update_shape()

    def _assign_M(self, src: dolfinx.fem.Function) -> None:
        _, dofs = self.space.W.sub(self.space.iM).collapse()
        self.w.x.array[dofs] = src.x.array[: len(dofs)] if len(src.x.array) == len(dofs) else src.x.array

    def velocity(self) -> dolfinx.fem.Function:
        return self.w.sub(self.space.iv).collapse()

    def unknown(self) -> dolfinx.fem.Function:
        """The shape unknown q of the current state (M or log M), collapsed."""
        return self.w.sub(self.space.iM).collapse()

    def update_shape(self) -> None:
        """M_n from q_n (nodal exp for the log formulation; nothing to do when q = M)."""
        if self.formulation.is_direct:
            return
        if not hasattr(self, "_M_from_q"):
            M = self.formulation.shape(symmetric_from_components(self.q_n))
            self._M_from_q = dolfinx.fem.Expression(components_from_symmetric(M),
                                                    self.VM.element.interpolation_points)
        self.M_n.interpolate(self._M_from_q)

    def prepare(self, t: float, dt: float, dt_prev: float | None) -> None:
        """Set the scheme for the step [t, t + dt] and refresh the Dirichlet data."""
        self.sc.set(t, dt, dt_prev)
        self.boundaries.update()

    def solve(self) -> StepResult:
        self.w_start.x.array[:] = self.w.x.array
        try:
            self.problem.solve()
            reason = self.snes.getConvergedReason()
        except RuntimeError:
            reason = -100
        its = self.snes.getIterationNumber()
        finite = self.domain.mesh.comm.allreduce(bool(np.all(np.isfinite(self.w.x.array))), op=_land())
        ok = reason > 0 and finite
        return StepResult(ok, its, reason, "" if ok else self._failure_detail(reason, finite))

    def _failure_detail(self, reason: int, finite: bool) -> str:
        """The reason's name and meaning; for NaN/Inf, the first field and point that has one."""
        name = reason_name(reason)
        text = f"{name}: {EXPLANATIONS[name]}" if name in EXPLANATIONS else name
        if not hasattr(self, "_locator"):
            sp = self.space
            names = ["v"] + (["p"] if sp.incompressible else []) + \
                    ["M" if self.formulation.is_direct else "log M"]
            self._locator = DofLocator(sp.W, names)
        where = None
        if name in NAN_REASONS:
            where = self._locator.first_nonfinite(self.problem.b.array_r)
            if where is not None:
                text += f", first in the {where.field} equation at x = ({', '.join(f'{c:.4g}' for c in where.x)})"
        if not finite:
            where = self._locator.first_nonfinite(self.w.x.array)
            if where is not None:
                text += f"; NaN or Inf in the iterate, first in {where}"
        return text

    def rollback(self) -> None:
        self.w.x.array[:] = self.w_start.x.array

    def accept(self) -> None:
        """After a converged step: move the mesh and shift the M history."""
        self.frame.advance(self.v)
        self.q_nm1.x.array[:] = self.q_n.x.array
        self.q_n.x.array[:] = self.unknown().x.array
        self.update_shape()


def _land():
    from mpi4py import MPI
    return MPI.LAND
