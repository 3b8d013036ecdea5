"""The discrete problem of one time step: state, weak form and solver of the (v, p, q) step of a scene.

A :class:`StepProblem` holds the mixed space and the state at t_n, builds the model on the mesh
(coefficients as Constants or fields), the boundary conditions and point constraints, the weak
form of one step (:func:`epimech.discretisation.forms.residual.step_residual`: force balance Eq. 17,
kinematics Eq. 2) and its Newton solver (:class:`epimech.discretisation.solvers.step_solver.StepSolver`),
and implements the stepping protocol :class:`epimech.run.stepping.stepper.ScalarStep` (``attempt``,
``rollback``, ``accept``, ``state``, ``step_state``), which :func:`epimech.run.stepping.stepper.take_step`
drives through a ``ScalarSystem``.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation import jit
from epimech.discretisation.boundaries import Boundaries, build_boundaries, pressure_pin
from epimech.discretisation.coefficients import CoefficientFactory
from epimech.discretisation.constraints import (
    ConstraintError,
    SubPath,
    Tie,
    nearest_dof_position,
    periodic_x_ties,
    rotation_tie,
)
from epimech.discretisation.diagnostics import positive_definite_rows
from epimech.discretisation.forms.formulations import make_formulation
from epimech.discretisation.forms.frames import Frame, make_frame
from epimech.discretisation.forms.residual import StepFields, StepForm, step_residual
from epimech.discretisation.forms.schemes import Scheme, SchemeConstants
from epimech.discretisation.forms.sources import SourceFactory, Sources
from epimech.discretisation.forms.spaces import mixed_space
from epimech.discretisation.initial_data import InitialShapeError
from epimech.discretisation.solvers.failures import (
    EXPLANATIONS,
    NAN_REASONS,
    PETSC_ERROR,
    DofLocator,
    StepResult,
    reason_name,
)
from epimech.discretisation.solvers.jacobian_reuse import JacobianReuse
from epimech.discretisation.solvers.predictor import Predictor
from epimech.discretisation.solvers.step_solver import StepSolver
from epimech.physics.model import TissueModel
from epimech.physics.tensors import components_from_symmetric, symmetric_from_components
from epimech.scene import BoundaryConfig, DiscretisationConfig, ModelConfig, SceneError, SignalConfig, SolverConfig
from epimech.scene.loadings import FREE_BODY_PINS, PointConstraint, RotationConstraint
from geometry import Domain

import dolfinx
import ufl
from mpi4py import MPI
from petsc4py import PETSc


class StepProblem:
    """Spaces, state, weak form and solver for the (v, p, q) step of a scene on a domain."""

    def __init__(
        self,
        domain: Domain,
        *,
        model: ModelConfig,
        signal: SignalConfig,
        discretisation: DiscretisationConfig,
        solver: SolverConfig,
        scheme: str,
        boundaries: Sequence[BoundaryConfig | Mapping[str, Any]],
        constants: Mapping[str, dolfinx.fem.Constant],
        prefix: str | None = None,
        jit_options: dict | None = None,
        points: Sequence[PointConstraint | RotationConstraint] = (),
        periodic_x: bool = False,
        sources: Sources | SourceFactory | None = None,
    ) -> None:
        """``prefix``: the PETSc options prefix (default: a new ``epimech_<n>_``)."""
        mesh = domain.mesh
        self.domain, self.jit_options, self.constants = domain, jit_options, dict(constants)
        self.incompressible = bool(model.incompressible)
        self._model_config, self._signal_config = model, signal
        self.space = sp = mixed_space(
            mesh, self.incompressible, discretisation.M_degree, discretisation.v_degree, discretisation.M_family
        )
        self._init_state(model.formulation)
        self.sc = sc = SchemeConstants(mesh, scheme)
        self.t_eval = sc.t_eval
        v = sp.split(self.w)[0]
        frame_name = discretisation.frame
        self.frame: Frame = make_frame(frame_name, mesh, sc, v, supg=discretisation.supg)
        # coefficients: expressions see x = x_e, X = the initial position, t = t_eval
        self.X0 = dolfinx.fem.Function(self.frame.V1, name="X0")
        self.X0.interpolate(lambda x: x[:2])
        self.coefficients = CoefficientFactory(
            domain, self.constants, x=self.frame.position(), X=self.X0, t=self.t_eval
        )
        self.model = self._build_model(self.coefficients)
        self.boundaries: Boundaries = build_boundaries(
            domain, sp.W, sp.iv, list(boundaries), self.frame.position(), self.t_eval, self.constants
        )
        self.bcs = self.boundaries.bcs
        self.pressure_pinned = self.incompressible and not self.boundaries.has_natural
        if self.pressure_pinned and sp.ip is not None:  # (sp.ip is set in the incompressible model)
            self.bcs.append(pressure_pin(sp.W, sp.ip))
        free = self._free_body(points, periodic_x, sources)
        try:
            ties = self._constraints(FREE_BODY_PINS if free else points, periodic_x, frame_name)
        except ConstraintError as e:
            if not free:
                raise
            raise SceneError(f"the tissue is a free body, whose rigid rotation cannot be pinned: {e}") from None
        if free:
            self.constraint_info["rigid_modes"] = "pinned (a free body: no velocity condition, no friction)"
        self.form = form = self._step_form(sources, discretisation.quadrature_degree)
        self.v, self.p, self.q1, self.M1 = form.v, form.p, form.q1, form.M1
        self.M_e, self.L, self.fluxes, self.sigma = form.M_e, form.L, form.fluxes, form.sigma
        self.residual = form.residual
        self.solver = self._step_solver(solver, model.eta, ties, prefix)
        self.predictor = Predictor(solver.predictor, solver.predictor_order, self.domain.mesh.comm)

    def _step_form(self, sources: Sources | SourceFactory | None, quadrature_degree: int) -> StepForm:
        """The weak form of the step (:func:`~epimech.discretisation.forms.residual.step_residual`); a source
        factory is called with the problem's own model."""
        if callable(sources):
            sources = sources(self.model)
        return step_residual(
            model=self.model,
            frame=self.frame,
            space=self.space,
            scheme=self.sc,
            formulation=self.formulation,
            fields=StepFields(self.w, self.q_n, self.q_nm1, self.M_in0, self.M_in1),
            domain=self.domain,
            boundaries=self.boundaries,
            sources=sources,
            quadrature_degree=quadrature_degree,
        )

    def _step_solver(self, solver: SolverConfig, eta: Any, ties: list[Tie], prefix: str | None) -> StepSolver:
        """Newton for the step's residual (SNES, linear solver, Jacobian reuse, tied dofs)."""
        out = StepSolver(
            self.residual,
            self.w,
            self.space,
            self.boundaries,
            self.bcs,
            linear=solver.linear,
            petsc_options=solver.petsc_options,
            reuse_jacobian=solver.reuse_jacobian,
            reuse_rate=solver.reuse_rate,
            strengthen_above=solver.strengthen_above,
            viscosity=eta if isinstance(eta, float) and eta > 0 else 1.0,
            ties=ties,
            jit_options=self.jit_options,
            prefix=prefix,
        )
        if out.reduced is not None:
            self.constraint_info["reduced_dofs"] = out.reduced.n_red_global
            self.constraint_info.update(out.reduced.counts)
        return out

    def _init_state(self, formulation: str) -> None:
        """The iterate w, its copy at t_n, and the shape unknown q at t_n, t_{n-1} (q = M or log M),
        M at t_n (M_n is q_n when q = M) and the inflow state M_in at t_n, t_n + dt."""
        sp, mesh = self.space, self.space.W.mesh
        self.w = dolfinx.fem.Function(sp.W, name="state")
        self.w_start = dolfinx.fem.Function(sp.W)  # state at t_n (rollback of a failed step)
        self.VM, self._M_dofs = sp.collapse_with_dofs(sp.iM)
        self.formulation = make_formulation(formulation)
        self.q_n = dolfinx.fem.Function(self.VM, name="q_n")
        self.q_nm1 = dolfinx.fem.Function(self.VM, name="q_nm1")
        self.M_n = self.q_n if self.formulation.is_direct else dolfinx.fem.Function(self.VM, name="M_n")
        self.M_in0 = dolfinx.fem.Constant(mesh, np.zeros(3))
        self.M_in1 = dolfinx.fem.Constant(mesh, np.zeros(3))

    def _constraints(
        self, points: Sequence[PointConstraint | RotationConstraint], periodic_x: bool, frame: str
    ) -> list[Tie]:
        """Point constraints (Dirichlet ones appended to ``bcs``) and periodic ties; sets ``constraint_info``."""
        sp = self.space
        ties, self.constraint_info = self._point_constraints(points)
        if periodic_x:
            if frame != "eulerian":
                raise SceneError(
                    "a loading periodic in x needs discretisation.frame = 'eulerian' (a Lagrangian "
                    "mesh would be sheared by the flow)"
                )
            pressure: list[SubPath] = [(sp.ip,)] if sp.ip is not None else []  # p exists if incompressible
            fields = [(sp.iv, 0), (sp.iv, 1), *pressure, *[(sp.iM, j) for j in range(3)]]
            lo, hi = self._bounding_box()
            ties += periodic_x_ties(sp.W, fields, lo[0], hi[0])
            self.constraint_info["periodic"] = "x"
        return ties

    def _free_body(
        self, points: Sequence[PointConstraint | RotationConstraint], periodic_x: bool, sources: object
    ) -> bool:
        """Whether the tissue is a free body: no velocity condition, no pinned point, no periodic side
        and no friction (xi = 0), so that its rigid-body modes are seen by no term of Eq. 17 and the
        Jacobian is singular (a zero pivot, or a drift that depends on the machine). Its translations
        and rotation are then pinned (:data:`~epimech.scene.loadings.FREE_BODY_PINS`, as the
        contraction-elongation loading does). A free body must be loaded in balance: tractions summing
        to a force at t = 0 are a :class:`SceneError` (a pin would carry that force). Velocity
        conditions that hold only part of the rigid motion are refused (:meth:`_check_rigid_modes_held`)."""
        if points or periodic_x or sources is not None or self.model.coefficients.xi is not None:
            return False
        if self.boundaries.dirichlet:
            self._check_rigid_modes_held()
            return False
        force, scale = self._net_traction()
        if np.hypot(*force) > 1e-10 * max(scale, np.finfo(float).tiny):
            raise SceneError(
                f"the tissue is a free body (no velocity or anchored boundary, no friction model.xi, no "
                f"pinned point) and its tractions sum to a force F = ({force[0]:.4g}, {force[1]:.4g}) "
                "at t = 0: it has no equilibrium; balance the tractions, anchor a boundary or set model.xi > 0"
            )
        return True

    def _check_rigid_modes_held(self) -> None:
        """Refuse velocity conditions that leave a rigid-body motion free (no friction, no pinned
        point): each condition on v_j at x holds the rigid modes (translations e_x, e_y and the
        rotation (-y, x)) through their j-th component there; a combination that vanishes at every
        constrained dof is free, and the Jacobian singular (collective)."""
        lo, hi = self._bounding_box()
        centre, size = (lo + hi) / 2, np.maximum(hi - lo, np.finfo(float).tiny)
        gram = np.zeros((3, 3))
        for d in self.boundaries.dirichlet:
            X = (d.g.function_space.tabulate_dof_coordinates()[d.dofs[1], :2] - centre) / size
            rows = np.zeros((len(X), 3))
            rows[:, d.component] = 1.0
            rows[:, 2] = -X[:, 1] if d.component == 0 else X[:, 0]
            gram += rows.T @ rows
        gram = self.domain.mesh.comm.allreduce(gram, op=MPI.SUM)
        lam, vec = np.linalg.eigh(gram)
        if lam[0] > 1e-10 * lam[-1]:
            return
        mode = vec[:, 0]  # (e_x, e_y, rotation) weights of the free motion
        what = "a rotation" if abs(mode[2]) > 1e-6 else f"a translation along {'xy'[int(abs(mode[1]) > abs(mode[0]))]}"
        raise SceneError(
            f"the velocity conditions ([[boundary]] 'velocity'/'anchored' entries) leave {what} of the tissue "
            "free and no friction (model.xi) holds it: the velocity is not determined; constrain that motion "
            "on a boundary (e.g. type = 'anchored', or a number for the free component) or set model.xi > 0"
        )

    def _net_traction(self) -> tuple[np.ndarray, float]:
        """(the sum of the tractions over their boundaries, the integral of their magnitude) at the
        initial configuration and time (collective)."""
        if not self.boundaries.traction or self.domain.facet_tags is None:
            return np.zeros(2), 0.0
        mesh = self.domain.mesh
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=self.domain.facet_tags)
        parts = [(t[0], t[1], ufl.sqrt(ufl.inner(t, t)), ds(tag)) for tag, t in self.boundaries.traction]
        integrands = [functools.reduce(operator.add, (q[k] * q[3] for q in parts)) for k in range(3)]
        local = [dolfinx.fem.assemble_scalar(dolfinx.fem.form(f, jit_options=self.jit_options)) for f in integrands]
        total = mesh.comm.allreduce(np.array(local, dtype=float), op=MPI.SUM)
        return total[:2], float(total[2])

    # the solver's pieces (for the run's diagnostics and info)
    @property
    def jacobian_policy(self) -> JacobianReuse:
        return self.solver.jacobian_policy

    @property
    def petsc_options(self) -> dict[str, Any]:
        return self.solver.petsc_options

    def _bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners of the mesh's bounding box (over all ranks)."""
        x = self.domain.mesh.geometry.x[:, :2]
        comm = self.domain.mesh.comm
        lo = np.array(x.min(axis=0) if len(x) else np.full(2, np.inf), dtype=float)
        hi = np.array(x.max(axis=0) if len(x) else np.full(2, -np.inf), dtype=float)
        comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
        return lo, hi

    def _point_constraints(
        self, points: Sequence[PointConstraint | RotationConstraint]
    ) -> tuple[list[Tie], dict[str, Any]]:
        """Zero velocity components at nodes (Dirichlet) and the rotation tie (reduction)."""
        sp, W = self.space, self.space.W
        ties: list[Tie] = []
        info: dict[str, Any] = {"points": []}
        if not points:
            return ties, info
        lo, hi = self._bounding_box()
        size = hi - lo

        def node(where: tuple[float, float], component: int) -> np.ndarray:
            return nearest_dof_position(W, (sp.iv, component), lo + np.asarray(where) * size)

        for pc in points:
            if isinstance(pc, RotationConstraint):
                nodes = [node(pc.centre, 0), node(pc.first, 0), node(pc.second, 0)]
                ties.append(rotation_tie(W, sp.iv, nodes))
                info["points"].append({"rotation": ties[-1].label, "nodes": [x.tolist() for x in nodes]})
                continue
            xs = node(pc.where, pc.slave)
            sub = W.sub(sp.iv).sub(pc.slave)
            Vj, _ = sub.collapse()
            dofs = dolfinx.fem.locate_dofs_geometrical(
                (sub, Vj), lambda x, xs=xs: np.isclose(x[0], xs[0]) & np.isclose(x[1], xs[1])
            )
            zero = dolfinx.fem.Function(Vj)
            self.bcs.append(dolfinx.fem.dirichletbc(zero, dofs, sub))
            info["points"].append({"v": pc.slave, "at": xs.tolist(), "value": 0.0})
        return ties, info

    # ------------------------------------------------------------------------------------
    @property
    def num_dofs(self) -> int:
        im = self.space.W.dofmap.index_map
        return im.size_global * self.space.W.dofmap.index_map_bs

    def _build_model(self, cf: CoefficientFactory) -> TissueModel:
        m = self._model_config
        return TissueModel.from_values(
            cf.model_values(m),
            cf.constant,
            energy=m.energy,
            hexagon_factor=m.hexagon_factor,
            incompressible=self.incompressible,
            Q=cf.signal(self._signal_config),
        )

    def model_at(self, x: ufl.core.expr.Expr, t: ufl.core.expr.Expr) -> TissueModel:
        """The same model with its expressions evaluated at position ``x`` and time ``t`` (diagnostics)."""
        return self._build_model(self.coefficients.with_configuration(x, t))

    def set_initial(
        self, M0: float, shape: Callable[[np.ndarray], np.ndarray] | ufl.core.expr.Expr | None = None
    ) -> None:
        """v = 0, p = 0 and M = M0 I (M0 the model parameter), or M = shape(x) ((3, n) values
        (Mxx, Mxy, Myy) at points x (3, n)), or M = shape, a symmetric 2x2 UFL tensor (e.g. of the
        mesh's coordinates); the unknown q_n is that M's nodal values, or their logarithm (log
        formulation)."""
        M = dolfinx.fem.Function(self.VM)
        if shape is None:
            M.interpolate(lambda x: np.vstack([np.full(x.shape[1], M0), np.zeros(x.shape[1]), np.full(x.shape[1], M0)]))
        elif isinstance(shape, ufl.core.expr.Expr):
            M.interpolate(
                jit.expression(
                    components_from_symmetric(shape), self.VM.element.interpolation_points, comm=self.domain.mesh.comm
                )
            )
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
        self.predictor.forget()
        self.update_shape()
        iso = M0 * np.eye(2)
        self.set_inflow(iso, iso)  # discretisation.inflow_M = 'initial'; a uniform companion run overrides it

    def _assign_M(self, src: dolfinx.fem.Function) -> None:
        self.w.x.array[self._M_dofs] = src.x.array

    def state(self) -> list[np.ndarray]:
        """The time-integrated state at t_n: nodal values of the shape unknown q (M or log M) and, on a
        moving mesh, the node positions."""
        out = [self.q_n.x.array]
        if self.frame.moves_mesh:
            out.append(self.frame.positions().ravel())
        return out

    def step_state(self) -> list[np.ndarray]:
        """The state the current iterate gives at t_n + dt (as :meth:`state`), the mesh left unmoved."""
        out = [self.w.x.array[self._M_dofs]]
        if self.frame.moves_mesh:
            out.append((self.frame.positions() + self.frame.step_displacement()).ravel())
        return out

    def velocity(self) -> dolfinx.fem.Function:
        return self.w.sub(self.space.iv).collapse()

    @property
    def scheme(self) -> Scheme:
        return self.sc.scheme

    def attempt(self, t: float, dt: float, dt_prev: float | None) -> StepResult:
        """Prepare and solve the step [t, t + dt] (the stepping protocol, see
        :class:`epimech.run.stepping.stepper.ScalarStep`)."""
        self.prepare(t, dt, dt_prev)
        return self.solve()

    def update_shape(self) -> None:
        """M_n from q_n (nodal exp for the log formulation; nothing to do when q = M)."""
        if self.formulation.is_direct:
            return
        if not hasattr(self, "_M_from_q"):
            M = self.formulation.shape(symmetric_from_components(self.q_n))
            self._M_from_q = jit.expression(components_from_symmetric(M), self.VM.element.interpolation_points)
        self.M_n.interpolate(self._M_from_q)

    def trial_shape(self) -> dolfinx.fem.Function:
        """M at t_n + dt from the current iterate: the M_n that :meth:`accept` would make (for the
        end-of-step checks, before the step is accepted)."""
        if not hasattr(self, "_q_trial"):
            self._q_trial = dolfinx.fem.Function(self.VM, name="q_trial")
            self._M_trial = self._q_trial if self.formulation.is_direct else dolfinx.fem.Function(self.VM)
            if not self.formulation.is_direct:
                M = self.formulation.shape(symmetric_from_components(self._q_trial))
                self._M_from_trial = jit.expression(components_from_symmetric(M), self.VM.element.interpolation_points)
        self._q_trial.x.array[:] = self.w.x.array[self._M_dofs]
        if not self.formulation.is_direct:
            self._M_trial.interpolate(self._M_from_trial)
        return self._M_trial

    def prepare(self, t: float, dt: float, dt_prev: float | None) -> None:
        """Set the scheme for the step [t, t + dt] and refresh the Dirichlet data. At a breakpoint
        (``dt_prev`` None: the loading may have a kink there) the predictor's history is dropped, as
        BDF2's is: the motion before it is no guide past it."""
        if dt_prev is None:
            self.predictor.forget()
        w = self.sc.set(t, dt, dt_prev)
        self.jacobian_policy.step_coefficients((dt, w))
        self.boundaries.update()

    def set_inflow(self, M_start: np.ndarray, M_end: np.ndarray) -> None:
        """The inflow state at t_n and t_n + dt (2x2 arrays), for the Eulerian frame."""
        for c, M in ((self.M_in0, M_start), (self.M_in1, M_end)):
            c.value[:] = [M[0, 0], 0.5 * (M[0, 1] + M[1, 0]), M[1, 1]]

    def step_change(self) -> float:
        """max |q_n - q_{n-1}| / (dt max|q_n|) over the nodes (q = M, or log M): a relative rate, ~0 at a
        steady state."""
        nloc = self.VM.dofmap.index_map.size_local * 3
        d = np.abs(self.q_n.x.array[:nloc] - self.q_nm1.x.array[:nloc])
        m = np.abs(self.q_n.x.array[:nloc])
        comm = self.domain.mesh.comm
        dmax = comm.allreduce(float(d.max()) if len(d) else 0.0, op=MPI.MAX)
        mmax = comm.allreduce(float(m.max()) if len(m) else 0.0, op=MPI.MAX)
        return dmax / (float(self.sc.dt.value) * mmax)

    def solve(self) -> StepResult:
        """Newton from the predictor's start (:mod:`.predictor`), and again from the current state
        with the same dt if that fails; from the current state alone without a prediction."""
        self.w_start.x.array[:] = self.w.x.array
        guess = self.predictor.guess(self.w.x.array, float(self.sc.dt.value))
        if guess is not None and not self._positive_definite(guess):
            guess = None  # the extrapolated M is not SPD (a very large step): start from w_n
        reason, finite = self._newton(guess)
        if guess is not None and not (reason > 0 and finite):
            self.w.x.array[:] = self.w_start.x.array
            self.jacobian_policy.invalidate()
            reason, finite = self._newton(None)
        ok = reason > 0 and finite
        snes = self.solver.snes
        return StepResult(
            ok,
            snes.getIterationNumber(),
            reason,
            detail="" if ok else self._failure_detail(reason, finite),
            linear_iterations=snes.getLinearSolveIterations(),
        )

    def _newton(self, guess: np.ndarray | None) -> tuple[int, bool]:
        """One SNES solve (from ``guess`` if given); its converged reason and whether w is finite."""
        try:
            reason = self.solver.solve(guess)
        except RuntimeError:
            reason = PETSC_ERROR
        finite = self.domain.mesh.comm.allreduce(bool(np.all(np.isfinite(self.w.x.array))), op=MPI.LAND)
        return reason, finite

    def _positive_definite(self, w: np.ndarray) -> bool:
        """Whether the nodal M of the state array ``w`` is SPD everywhere (collective; always true for
        the log formulation, whose M = exp(q) is)."""
        if not self.formulation.is_direct:
            return True
        ok = bool(positive_definite_rows(w[self._M_dofs]).all())
        return self.domain.mesh.comm.allreduce(ok, op=MPI.LAND)

    def _failure_detail(self, reason: int, finite: bool) -> str:
        """The reason's name and meaning; for NaN/Inf, the first field and point that has one."""
        name = reason_name(reason)
        text = f"{name}: {EXPLANATIONS[name]}" if name in EXPLANATIONS else name
        if not hasattr(self, "_locator"):
            sp = self.space
            names = ["v"] + (["p"] if sp.incompressible else []) + ["M" if self.formulation.is_direct else "log M"]
            self._locator = DofLocator(sp.W, names)
        where = None
        if name in NAN_REASONS:
            where = self._locator.first_nonfinite(self.solver.residual_vector.array_r)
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
        self.predictor.forget()

    def fresh_start(self) -> None:
        """Drop what a restart could not restore: the kept Jacobian, the predictor's history."""
        self.jacobian_policy.invalidate()
        self.predictor.forget()

    def close(self) -> None:
        """Destroy the PETSc objects of the step (SNES, KSP, MUMPS factor, matrices, vectors, index
        sets) on every rank (collective, idempotent; see :func:`destroy_petsc_objects`)."""
        destroy_petsc_objects(self)

    def accept(self) -> None:
        """After a converged step: move the mesh and shift the M history."""
        self.predictor.record(self.w_start.x.array, float(self.sc.dt.value))
        self.frame.advance(self.v)
        self.solver.mesh_moved()
        self.q_nm1.x.array[:] = self.q_n.x.array
        self.q_n.x.array[:] = self.w.x.array[self._M_dofs]
        self.update_shape()


def petsc_objects(owner: Any) -> list[PETSc.Object]:
    """The PETSc objects that ``owner`` holds, directly or through the epimech and dolfinx objects
    (and containers) it holds; nonlinear solvers first, the rest in the order found (the same on
    every rank)."""
    found: list[PETSc.Object] = []
    seen: set[int] = set()

    def walk(obj: Any) -> None:
        if id(obj) in seen:
            return
        seen.add(id(obj))
        if isinstance(obj, PETSc.Object):
            found.append(obj)
        elif isinstance(obj, dict):
            for item in obj.values():
                walk(item)
        elif isinstance(obj, (list, tuple)):
            for item in obj:
                walk(item)
        elif type(obj).__module__.startswith(("epimech.", "dolfinx.fem.petsc")) and hasattr(obj, "__dict__"):
            for item in vars(obj).values():
                walk(item)

    walk(owner)
    return sorted(found, key=lambda o: not isinstance(o, PETSc.SNES))


def destroy_petsc_objects(owner: Any) -> int:
    """Destroy :func:`petsc_objects` of ``owner``; returns how many. Collective: every rank destroys
    the same objects in the same order, so the MPI communication of a destroy (MUMPS' finalisation)
    is matched on all ranks. Destroying twice is harmless."""
    objects = petsc_objects(owner)
    for obj in objects:
        obj.destroy()
    return len(objects)
