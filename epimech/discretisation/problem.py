"""The discrete problem of one time step: the monolithic (v, p, M) residual and its SNES solve.

Residual on the mesh at t_n (pulled back from the evaluation configuration, see
:mod:`epimech.discretisation.frames`), for test functions (w, q, N):

    force balance (Eq. 17):  int sigma(L, M_e, p) : grad_e w  dx_e  -  int t . w  ds_e  = 0
    incompressibility:       -int q tr L  dx_e = 0
    kinematics (Eq. 2):      int [ (a1 q1 + a0 q0 + am qm)/dt - G(q_e, L) ] : N  dx_n = 0

where q is the shape unknown of the formulation (:mod:`epimech.discretisation.formulations`): q = M with
G = f(M_e, L) = (L - D_r) M_e + M_e (L - D_r)^T ('direct'), or q = log M with G its log-space
form ('log'); M_e = M(q_e), q_e = theta q1 + (1 - theta) q0. The Jacobian is UFL's exact derivative.
Optional :class:`~epimech.discretisation.sources.Sources` add a body force, tractions and a source of the M
equation (manufactured solutions); none by default.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
import dolfinx
import dolfinx.fem.petsc
import ufl
from petsc4py import PETSc

from geometry import Domain

from epimech.discretisation import jit
from epimech.discretisation.boundaries import Boundaries, build_boundaries, pressure_pin
from epimech.discretisation.coefficients import CoefficientFactory
from epimech.discretisation.constraints import ReducedSystem, Tie, nearest_dof_position, periodic_x_ties
from epimech.discretisation.failures import EXPLANATIONS, NAN_REASONS, PETSC_ERROR, DofLocator, StepResult, reason_name
from epimech.discretisation.formulations import make_formulation
from epimech.discretisation.initial_data import InitialShapeError
from epimech.discretisation.frames import make_frame
from epimech.discretisation.jacobian_reuse import JacobianReuse
from epimech.discretisation.linear_solvers import MUMPS_OPTIONS, SchurFieldSplit, default_options
from epimech.discretisation.sources import SourceFactory, Sources
from epimech.scene.loadings import PointConstraint
from epimech.scene.schema import SceneError
from epimech.physics.model import TissueModel
from epimech.discretisation.spaces import MixedSpace, mixed_space
from epimech.physics.tensors import components_from_symmetric, symmetric_from_components
from epimech.discretisation.schemes import SchemeConstants, evaluation_state
from epimech.discretisation.shape_equation import shape_equation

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


class StepProblem:
    """Spaces, state, forms and solver for the (v, p, M) step of a scene on a domain."""

    def __init__(self, domain: Domain, scene: Mapping[str, Any], boundaries: list[dict[str, Any]],
                 constants: Mapping[str, dolfinx.fem.Constant], prefix: str = "epimech_",
                 jit_options: dict | None = None, points: Sequence[PointConstraint] = (),
                 periodic_x: bool = False, sources: Sources | SourceFactory | None = None) -> None:
        mesh = domain.mesh
        self.domain = domain
        model_s = scene["model"]
        disc = scene["discretisation"]
        self.incompressible = bool(model_s["incompressible"])
        self.space = sp = mixed_space(mesh, self.incompressible, disc["M_degree"], disc["v_degree"])
        W = sp.W
        self.w = dolfinx.fem.Function(W, name="state")
        self.w_start = dolfinx.fem.Function(W)  # state at t_n (rollback of a failed step)
        self.VM, self._M_dofs = sp.collapse_with_dofs(sp.iM)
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
        self.frame = frame = make_frame(disc["frame"], mesh, sc, v,
                                        **({"supg": disc["supg"]} if disc["frame"] == "eulerian" else {}))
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
        q_e = evaluation_state(sc, q1, q0)
        self.M_e = M_e = form.shape(q_e)
        self.L = L = frame.velocity_gradient(v)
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
        ties, self.constraint_info = self._point_constraints(points, scene["geometry"])
        if periodic_x:
            if disc["frame"] != "eulerian":
                raise SceneError("a loading periodic in x needs discretisation.frame = 'eulerian' (a Lagrangian "
                                 "mesh would be sheared by the flow)")
            fields = [(sp.iv, 0), (sp.iv, 1)] + ([(sp.ip,)] if self.incompressible else []) + \
                     [(sp.iM, j) for j in range(3)]
            lo, hi = self._bounding_box()
            ties += periodic_x_ties(W, fields, lo[0], hi[0])
            self.constraint_info["periodic"] = "x"

        # residual
        wt, qt, Nt = sp.split_components(ufl.TestFunction(W))
        q = disc["quadrature_degree"]
        dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": q})
        Je = frame.volume_factor()
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=domain.facet_tags, metadata={"quadrature_degree": q})
        R = ufl.inner(self.sigma, frame.grad(wt)) * Je * dx
        f_ex = self.model.external_force(v)
        if f_ex is not None:
            R -= ufl.inner(f_ex, wt) * Je * dx
        if domain.facet_tags is not None and self.boundaries.traction:
            for tag, tvec in self.boundaries.traction:
                R -= ufl.inner(tvec, wt) * frame.surface_factor() * ds(tag)
        if self.incompressible:
            R -= qt * ufl.tr(L) * Je * dx
        qrate = shape_equation(sc, q1, q0, qm, sc.dt, L, fl.Dr, formulation=form,
                               material_rate=lambda rate, q: frame.material_rate(rate, q, v))
        if sources is not None:
            if callable(sources):
                sources = sources(self.model)
            x_e, t_e = frame.position(), self.t_eval
            if sources.force is not None:
                R -= ufl.inner(sources.force(x_e, t_e), wt) * Je * dx
            if sources.shape is not None:
                if not form.is_direct:
                    raise ValueError("a source of dM/dt (Sources.shape) needs model.formulation = 'direct'")
                qrate = qrate - sources.shape(x_e, t_e)
            if sources.traction:  # (a fixed mesh's normal is the facet normal)
                n_e = frame.normal() if hasattr(frame, "normal") else ufl.FacetNormal(mesh)
                for name, g in sources.traction.items():
                    R -= ufl.inner(g(x_e, t_e, n_e), wt) * frame.surface_factor() * ds(domain.boundary_id(name))
        R += ufl.inner(components_from_symmetric(qrate), frame.shape_test(Nt, v)) * dx
        # material entering a fixed mesh carries M_in (evaluated like M_e: theta M_in1 + (1-theta) M_in0);
        # the weak inflow condition compares M itself for both formulations (M_e = M_in <=> q_e = q(M_in))
        self.M_in0 = dolfinx.fem.Constant(mesh, np.zeros(3))
        self.M_in1 = dolfinx.fem.Constant(mesh, np.zeros(3))
        M_in = evaluation_state(sc, symmetric_from_components(self.M_in1), symmetric_from_components(self.M_in0))
        inflow = frame.inflow(components_from_symmetric(M_e - M_in), Nt, v)
        if inflow is not None:
            ds_all = ufl.Measure("ds", domain=mesh, metadata={"quadrature_degree": q})
            R += inflow * ds_all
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

        # The SNES keeps this callback alive from C, where Python's garbage collector cannot see the
        # cycle problem -> SNES -> callback -> problem: hold the problem weakly, or every StepProblem
        # (~20 MPI communicators each) would live until exit.
        boundaries, w = self.boundaries, self.w

        def residual(snes: PETSc.SNES, x: PETSc.Vec, b: PETSc.Vec) -> None:
            x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            dolfinx.fem.petsc.assign(x, w)
            boundaries.solve_fixed_point(w)
            assemble_residual_lifted(x, b, ctx, boundaries, w)

        self.snes.setFunction(residual, self.problem.b)

        # constrained dofs (periodicity, rigid rotation): Newton on the reduced unknowns
        self.reduced: ReducedSystem | None = None
        if ties:
            bc_dofs = np.unique(np.concatenate([bc.dof_indices()[0] for bc in self.bcs])) if self.bcs \
                else np.zeros(0, dtype=np.int32)
            self.reduced = red = ReducedSystem(W, ties, bc_dofs)
            A, x, b = self.problem.A, self.problem.x, self.problem.b
            jctx = {"u": self.w, "jacobian": self.problem.J, "preconditioner": None, "bcs": self.bcs}

            def reduced_residual(snes: PETSc.SNES, xr: PETSc.Vec, fr: PETSc.Vec) -> None:
                red.prolong(xr, x)
                residual(snes, x, b)
                red.P.multTranspose(b, fr)

            def reduced_jacobian(snes: PETSc.SNES, xr: PETSc.Vec, Jr: PETSc.Mat, Pr: PETSc.Mat) -> None:
                red.prolong(xr, x)
                dolfinx.fem.petsc.assemble_jacobian(snes, x, A, A, **jctx)
                red.reduce_matrix(A)

            dolfinx.fem.petsc.assemble_jacobian(self.snes, x, A, A, **jctx)
            Jr = red.reduce_matrix(A)
            self.xr, self.fr = Jr.createVecRight(), Jr.createVecLeft()
            self.snes = PETSc.SNES().create(mesh.comm)
            self.snes.setOptionsPrefix(prefix)
            self.snes.setFunction(reduced_residual, self.fr)
            if linear == "fieldsplit":
                raise SceneError("solver.linear = 'fieldsplit' does not handle tied dofs (periodic sides, a "
                                 "rigid-rotation tie) yet: use solver.linear = 'mumps'")
            self.jacobian_policy = JacobianReuse(reduced_jacobian, solver_s["reuse_rate"],
                                                 solver_s["reuse_jacobian"])
            self.snes.setJacobian(self.jacobian_policy, Jr, Jr)
            self.snes.setFromOptions()
            self.constraint_info["reduced_dofs"] = red.n_red_global
            self.constraint_info.update(red.counts)

    def _bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners of the mesh's bounding box (over all ranks)."""
        from mpi4py import MPI

        x = self.domain.mesh.geometry.x[:, :2]
        comm = self.domain.mesh.comm
        lo = np.array(x.min(axis=0) if len(x) else np.full(2, np.inf), dtype=float)
        hi = np.array(x.max(axis=0) if len(x) else np.full(2, -np.inf), dtype=float)
        comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
        return lo, hi

    def _point_constraints(self, points: Sequence[PointConstraint], geometry: Mapping[str, Any]) -> tuple[list[Tie], dict[str, Any]]:
        """Zero velocity components at nodes (Dirichlet) and ties between two nodes (reduction)."""
        sp, W = self.space, self.space.W
        ties: list[Tie] = []
        info: dict[str, Any] = {"points": []}
        if not points:
            return ties, info
        lo, hi = self._bounding_box()
        size = hi - lo
        for pc in points:
            path = (sp.iv, pc.slave)
            xs = nearest_dof_position(W, path, lo + np.asarray(pc.where) * size)
            if pc.master is None:
                sub = W.sub(sp.iv).sub(pc.slave)
                Vj, _ = sub.collapse()
                dofs = dolfinx.fem.locate_dofs_geometrical(
                    (sub, Vj), lambda x, xs=xs: np.isclose(x[0], xs[0]) & np.isclose(x[1], xs[1]))
                zero = dolfinx.fem.Function(Vj)
                self.bcs.append(dolfinx.fem.dirichletbc(zero, dofs, sub))
                info["points"].append({"v": pc.slave, "at": xs.tolist(), "value": 0.0})
                continue
            xm = nearest_dof_position(W, (sp.iv, pc.master), lo + np.asarray(pc.master_where) * size)
            ties.append(Tie(path, (sp.iv, pc.master),
                            lambda x, xs=xs: np.isclose(x[:, 0], xs[0]) & np.isclose(x[:, 1], xs[1]),
                            lambda x, xm=xm: np.tile(xm, (len(x), 1)), 1.0,
                            f"v{'xy'[pc.slave]}({xs[0]:.4g}, {xs[1]:.4g}) = v{'xy'[pc.master]}({xm[0]:.4g}, {xm[1]:.4g})"))
            info["points"].append({"v": pc.slave, "at": xs.tolist(), "equals_v": pc.master, "at_master": xm.tolist()})
        return ties, info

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

    def set_initial(self, M0: float, shape: Callable[[np.ndarray], np.ndarray] | ufl.core.expr.Expr | None = None) -> None:
        """v = 0, p = 0 and M = M0 I, or M = shape(x) ((3, n) values (Mxx, Mxy, Myy) at points x (3, n)),
        or M = shape, a symmetric 2x2 UFL tensor (e.g. of the mesh's coordinates); the unknown q_n is
        that M's nodal values, or their logarithm (log formulation)."""
        M = dolfinx.fem.Function(self.VM)
        if shape is None:
            M.interpolate(lambda x: np.vstack([np.full(x.shape[1], M0), np.zeros(x.shape[1]),
                                               np.full(x.shape[1], M0)]))
        elif isinstance(shape, ufl.core.expr.Expr):
            M.interpolate(jit.expression(components_from_symmetric(shape), self.VM.element.interpolation_points,
                                         comm=self.domain.mesh.comm))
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
        iso = M0 * np.eye(2)
        self.set_inflow(iso, iso)  # discretisation.inflow_M = 'initial'; a uniform companion run overrides it

    def _assign_M(self, src: dolfinx.fem.Function) -> None:
        self.w.x.array[self._M_dofs] = src.x.array

    def state(self) -> list[np.ndarray]:
        """The time-integrated state at t_n: nodal values of the shape unknown q (M or log M) and, on a
        moving mesh, the node positions."""
        out = [self.q_n.x.array]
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

    def unknown(self) -> dolfinx.fem.Function:
        """The shape unknown q of the current state (M or log M), collapsed."""
        return self.w.sub(self.space.iM).collapse()

    @property
    def scheme(self) -> str:
        return self.sc.scheme

    def attempt(self, t: float, dt: float, dt_prev: float | None) -> StepResult:
        """Prepare and solve the step [t, t + dt] (the stepping protocol, see :func:`epimech.run.step_control.take_step`)."""
        self.prepare(t, dt, dt_prev)
        return self.solve()

    def update_shape(self) -> None:
        """M_n from q_n (nodal exp for the log formulation; nothing to do when q = M)."""
        if self.formulation.is_direct:
            return
        if not hasattr(self, "_M_from_q"):
            M = self.formulation.shape(symmetric_from_components(self.q_n))
            self._M_from_q = jit.expression(components_from_symmetric(M),
                                            self.VM.element.interpolation_points)
        self.M_n.interpolate(self._M_from_q)

    def prepare(self, t: float, dt: float, dt_prev: float | None) -> None:
        """Set the scheme for the step [t, t + dt] and refresh the Dirichlet data."""
        w = self.sc.set(t, dt, dt_prev)
        self.jacobian_policy.step_coefficients((dt, w))
        self.boundaries.update()

    def set_inflow(self, M0: np.ndarray, M1: np.ndarray) -> None:
        """The inflow state at t_n and t_n + dt (2x2 arrays), for the Eulerian frame."""
        for c, M in ((self.M_in0, M0), (self.M_in1, M1)):
            c.value[:] = [M[0, 0], 0.5 * (M[0, 1] + M[1, 0]), M[1, 1]]

    def step_change(self) -> float:
        """max |q_n - q_{n-1}| / (dt max|q_n|) over the nodes (q = M, or log M): a relative rate, ~0 at a
        steady state."""
        nloc = self.VM.dofmap.index_map.size_local * 3
        d = np.abs(self.q_n.x.array[:nloc] - self.q_nm1.x.array[:nloc])
        m = np.abs(self.q_n.x.array[:nloc])
        comm = self.domain.mesh.comm
        dmax = comm.allreduce(float(d.max()) if len(d) else 0.0, op=_max())
        mmax = comm.allreduce(float(m.max()) if len(m) else 0.0, op=_max())
        return dmax / (float(self.sc.dt.value) * mmax)

    def _solve_reduced(self) -> None:
        red = self.reduced
        red.restrict(self.w, self.xr)
        self.snes.solve(None, self.xr)
        red.prolong(self.xr, self.problem.x)
        dolfinx.fem.petsc.assign(self.problem.x, self.w)

    def solve(self) -> StepResult:
        self.w_start.x.array[:] = self.w.x.array
        try:
            if self.reduced is not None:
                self._solve_reduced()
            else:
                self.problem.solve()
            reason = self.snes.getConvergedReason()
        except RuntimeError:
            reason = PETSC_ERROR
        its = self.snes.getIterationNumber()
        finite = self.domain.mesh.comm.allreduce(bool(np.all(np.isfinite(self.w.x.array))), op=_land())
        ok = reason > 0 and finite
        return StepResult(ok, its, reason, detail="" if ok else self._failure_detail(reason, finite),
                          linear_iterations=self.snes.getLinearSolveIterations())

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
        self.jacobian_policy.invalidate()

    def accept(self) -> None:
        """After a converged step: move the mesh and shift the M history."""
        self.frame.advance(self.v)
        if self.fieldsplit is not None:
            self.fieldsplit.mesh_moved()
        self.q_nm1.x.array[:] = self.q_n.x.array
        self.q_n.x.array[:] = self.w.x.array[self._M_dofs]
        self.update_shape()


def assemble_residual_lifted(x: PETSc.Vec, b: PETSc.Vec, ctx: Mapping[str, Any], boundaries: Boundaries,
                             w: dolfinx.fem.Function) -> None:
    """F(x) with the Dirichlet rows x - g, as dolfinx's assemble_residual; the lifting
    -J_ib (g - x)_b of the other rows is skipped when it vanishes (x = g to round-off at every
    constrained dof, as from the second Newton iteration of a step on), which saves assembling J on
    the boundary cells at each residual."""
    bcs = ctx["bcs"]
    with b.localForm() as b_local:
        b_local.set(0.0)
    dolfinx.fem.petsc.assemble_vector(b, ctx["residual"])
    if boundaries.mismatch(w) > 1e-14:
        dolfinx.fem.petsc.apply_lifting(b, [ctx["jacobian"]], bcs=[bcs], x0=[x], alpha=-1.0)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    dolfinx.fem.petsc.set_bc(b, bcs, x0=x, alpha=-1.0)
    b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)


def _land():
    from mpi4py import MPI
    return MPI.LAND


def _max():
    from mpi4py import MPI
    return MPI.MAX
