"""The solver of one step's residual: Newton (PETSc SNES) with the exact UFL Jacobian.

Given the residual F(w) of :func:`epimech.discretisation.forms.residual.step_residual` and its Dirichlet
conditions, a :class:`StepSolver` owns everything that is not the weak form: the SNES and its
options (under the problem's own prefix, present in PETSc's database only while used,
:mod:`epimech.discretisation.solvers.petsc_options`), the linear solver (MUMPS or GMRES with the M-first preconditioner,
:mod:`epimech.discretisation.solvers.linear_solvers`; for a cell-wise M the exact condensation,
:mod:`epimech.discretisation.solvers.condensation`), the Jacobian reuse policy
(:mod:`epimech.discretisation.solvers.jacobian_reuse`), the fixed-point refresh of Dirichlet data before
each residual, and, for tied dofs, Newton on the reduced unknowns u = P u_r
(:mod:`epimech.discretisation.constraints`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.boundaries import Boundaries
from epimech.discretisation.constraints import ReducedSystem, Tie
from epimech.discretisation.forms.spaces import MixedSpace
from epimech.discretisation.solvers.condensation import CondensedPC, attach_condensed
from epimech.discretisation.solvers.jacobian_reuse import KRYLOV_REUSE, Assemble, JacobianReuse, choose_reuse
from epimech.discretisation.solvers.linear_solvers import AL_GAMMA, MFirstSplit, choose_linear, default_options
from epimech.discretisation.solvers.petsc_options import ScopedOptions
from epimech.discretisation.solvers.solver_metrics import SolverMetrics, describe
from epimech.scene.choices import CONDENSED_SOLVERS

import dolfinx
import dolfinx.fem.petsc
import ufl
from petsc4py import PETSc

SNES_OPTIONS: dict[str, Any] = {
    "snes_type": "newtonls",
    "snes_linesearch_type": "basic",
    "snes_rtol": 1e-10,
    "snes_atol": 1e-12,
    "snes_stol": 0.0,
    "snes_max_it": 20,
    "snes_divergence_tolerance": 1e8,
}

Callback = Callable[[PETSc.SNES, PETSc.Vec, PETSc.Vec], None]


class StepSolver:
    """SNES, linear solver, Jacobian reuse and reduced system for the residual F(w) = 0 of one step."""

    def __init__(
        self,
        residual: ufl.Form,
        w: dolfinx.fem.Function,
        space: MixedSpace,
        boundaries: Boundaries,
        bcs: list[dolfinx.fem.DirichletBC],
        *,
        linear: str,
        petsc_options: Mapping[str, Any],
        reuse_jacobian: bool | str,
        reuse_rate: float,
        strengthen_above: int = 0,
        viscosity: float,
        ties: Sequence[Tie] = (),
        jit_options: dict | None = None,
        prefix: str | None = None,
    ) -> None:
        W = space.W
        dofs = W.dofmap.index_map.size_global * W.dofmap.index_map_bs
        self.linear, self.linear_reason = choose_linear(linear, dofs, W.mesh.comm.size)
        linear = self.linear
        self.reuse, self.reuse_reason = choose_reuse(reuse_jacobian, dofs, linear)
        self.options = ScopedOptions({**SNES_OPTIONS, **default_options(linear), **petsc_options}, prefix)
        self.w, self.bcs = w, bcs
        self.strengthen_above = strengthen_above
        self.jacobian = ufl.derivative(residual, w, ufl.TrialFunction(space.W))
        self.problem = dolfinx.fem.petsc.NonlinearProblem(
            residual, w, bcs=bcs, J=self.jacobian, petsc_options_prefix=self.options.prefix, jit_options=jit_options
        )
        self.snes: PETSc.SNES = self.problem.solver
        self.metrics = SolverMetrics()
        self.fieldsplit: MFirstSplit | None = None
        self.condensed: CondensedPC | None = None
        self._residual = self.metrics.wrap("residual", residual_callback(self.problem, boundaries, w, bcs))
        self.snes.setFunction(self._residual, self.problem.b)
        self.reduced: ReducedSystem | None = None
        if ties:
            self._reduce(space, ties, viscosity, self.reuse, reuse_rate)
        else:
            self._set_jacobian(space, viscosity, self.reuse, reuse_rate)
            with self.options.inserted():
                self.snes.setFromOptions()
            self._attach(space, viscosity)
        self.rtol, self.atol = self.snes.getTolerances()[:2]
        self._time_solves()

    def _attach(self, space: MixedSpace, viscosity: float) -> None:
        """The SNES's PC: the M-first PC (``fieldsplit``) or the condensation (``condensed*``)."""
        if self.linear == "fieldsplit":
            assert self.fieldsplit is not None
            self.fieldsplit.attach(self.snes)
        elif self.linear in CONDENSED_SOLVERS:
            split = self.fieldsplit or MFirstSplit(space, viscosity, AL_GAMMA * viscosity, reduced=self.reduced)
            self.condensed = attach_condensed(self.snes, split, iterative=self.linear == "condensed")

    def _time_solves(self) -> None:
        """KSP hooks that time each linear solve (the set-up is done, and timed, by :func:`set_up_pc`).
        Not with ``snes_ksp_ew``: PETSc's Eisenstat-Walker forcing term sets the KSP tolerance in
        these hooks, which ours would replace (the solves are then not timed)."""
        if self.snes.getUseEW():
            self.metrics.solves_timed = False
            return
        ksp = self.snes.getKSP()
        ksp.setPreSolve(self.metrics.solve_started)
        ksp.setPostSolve(self.metrics.solve_ended)

    @property
    def petsc_options(self) -> dict[str, Any]:
        """The options of this solver (without prefix)."""
        return self.options.options

    def _jacobian_ctx(self) -> dict[str, Any]:
        return {"u": self.w, "jacobian": self.problem.J, "preconditioner": None, "bcs": self.bcs}

    def _set_jacobian(self, space: MixedSpace, viscosity: float, reuse: bool, rate: float) -> None:
        """The SNES Jacobian: J itself (MUMPS), or J and the M-first PC's preconditioning matrix P;
        each assembly timed as ``jacobian``, each factorisation or preconditioner set-up as ``setup``."""
        A = self.problem.A
        jctx = self._jacobian_ctx()

        def assemble(snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P_: PETSc.Mat) -> None:
            dolfinx.fem.petsc.assemble_jacobian(snes, x, J, None, **jctx)

        if self.linear in KRYLOV_REUSE:
            dolfinx.fem.petsc.assemble_matrix(A, self.problem.J, self.bcs, diag=1.0)
            A.assemble()
            self.fieldsplit = MFirstSplit(space, viscosity, AL_GAMMA * viscosity)
            self._krylov_jacobian(assemble, A, reuse, rate)
        else:
            self.jacobian_policy = JacobianReuse(
                factorised(self.metrics.wrap("jacobian", assemble), self.metrics), rate, reuse
            )
            self.snes.setJacobian(self.jacobian_policy, A, A)

    def _krylov_jacobian(self, assemble: Assemble, J: PETSc.Mat, reuse: bool, rate: float) -> None:
        """The SNES's Jacobian callback with the Krylov reuse policy: J (the operator) fresh at every
        iteration, P (a copy of J) and the PC's set-up kept while they work."""
        fs, ksp, m = self.fieldsplit, self.snes.getKSP(), self.metrics
        assert fs is not None
        P = fs.preconditioning_matrix(J)

        def build_and_set_up(J_: PETSc.Mat, P_: PETSc.Mat) -> None:
            fs.precondition(J_, P_)
            set_up_pc(ksp, J_, P_)

        self.jacobian_policy = JacobianReuse(
            m.wrap("jacobian", assemble),
            rate,
            reuse,
            m.wrap("setup", build_and_set_up),
            strengthen=fs.strengthen,
            strengthen_above=self.strengthen_above,
        )
        self.snes.setJacobian(self.jacobian_policy, J, P)

    def _reduce(self, space: MixedSpace, ties: Sequence[Tie], viscosity: float, reuse: bool, rate: float) -> None:
        """Replace the SNES by Newton on the reduced unknowns: P^T F(P u_r) = 0, Jacobian P^T J P."""
        bc_dofs = (
            np.unique(np.concatenate([bc.dof_indices()[0] for bc in self.bcs]))
            if self.bcs
            else np.zeros(0, dtype=np.int32)
        )
        self.reduced = red = ReducedSystem(space.W, ties, bc_dofs)
        A, x, b = self.problem.A, self.problem.x, self.problem.b
        jctx, full_residual = self._jacobian_ctx(), self._residual

        def reduced_residual(snes: PETSc.SNES, xr: PETSc.Vec, fr: PETSc.Vec) -> None:
            red.prolong(xr, x)
            full_residual(snes, x, b)
            red.P.multTranspose(b, fr)

        def reduced_jacobian(snes: PETSc.SNES, xr: PETSc.Vec, Jr: PETSc.Mat, Pr: PETSc.Mat) -> None:
            red.prolong(xr, x)
            dolfinx.fem.petsc.assemble_jacobian(snes, x, A, A, **jctx)
            red.reduce_matrix(A)

        dolfinx.fem.petsc.assemble_jacobian(self.snes, x, A, A, **jctx)
        Jr = red.reduce_matrix(A)
        self.xr, self.fr = Jr.createVecRight(), Jr.createVecLeft()
        self.snes = PETSc.SNES().create(space.W.mesh.comm)
        self.snes.setOptionsPrefix(self.options.prefix)
        self._reduced_residual = reduced_residual
        self.snes.setFunction(reduced_residual, self.fr)
        if self.linear in KRYLOV_REUSE:
            self.fieldsplit = MFirstSplit(space, viscosity, AL_GAMMA * viscosity, reduced=red)
            self._krylov_jacobian(reduced_jacobian, Jr, reuse, rate)
        else:
            self.jacobian_policy = JacobianReuse(
                factorised(self.metrics.wrap("jacobian", reduced_jacobian), self.metrics), rate, reuse
            )
            self.snes.setJacobian(self.jacobian_policy, Jr, Jr)
        with self.options.inserted():
            self.snes.setFromOptions()
        self._attach(space, viscosity)

    def metrics_summary(self) -> dict[str, Any]:
        """run.json's solver metrics (collective): the linear solver and the Jacobian reuse and why,
        iterations, time per phase, peak memory, and a one-line description."""
        out = {
            "linear": self.linear,
            "linear_reason": self.linear_reason,
            "reuse_jacobian": self.reuse,
            "reuse_jacobian_reason": self.reuse_reason,
            **self.metrics.summary(self.w.function_space.mesh.comm),
        }
        if self.fieldsplit is not None and self.fieldsplit.context is not None:
            out["amg_prolongation_smooths"] = self.fieldsplit.context.prolongation_smooths
        out["description"] = f"{self.linear}: {describe(out)}"
        return out

    @property
    def residual_vector(self) -> PETSc.Vec:
        """F at the last iterate (full unknowns)."""
        return self.problem.b

    def solve(self, guess: np.ndarray | None = None) -> int:
        """Newton from the current w, or from ``guess`` (w's array layout) to the tolerance Newton
        has from w (:meth:`_start`); w is updated. Returns the SNES converged reason. PETSc's errors
        propagate (RuntimeError). The linear iterations of a condensed solve are those on S."""
        if self.condensed is not None:
            self.condensed.iterations = 0
        try:
            with self.options.inserted():
                self._start(guess)
                if self.reduced is None:
                    self.problem.solve()
                else:
                    self.reduced.restrict(self.w, self.xr)
                    self.snes.solve(None, self.xr)
                    self.reduced.prolong(self.xr, self.problem.x)
                    dolfinx.fem.petsc.assign(self.problem.x, self.w)
        finally:
            linear = self.snes.getLinearSolveIterations()
            if self.condensed is not None and self.linear == "condensed":
                linear = self.condensed.iterations
            self.metrics.record(self.snes.getIterationNumber(), linear)
        return self.snes.getConvergedReason()

    def _start(self, guess: np.ndarray | None) -> None:
        """Start Newton from ``guess`` if given, converged where ||F|| <= rtol ||F(w)||, w the current
        state: the tolerance Newton has from w, whose residual it starts from without a guess
        (:mod:`epimech.discretisation.solvers.predictor`). One residual evaluation (at w) is the cost."""
        self.snes.setForceIteration(guess is not None)
        if guess is None:
            self.snes.setTolerances(rtol=self.rtol, atol=self.atol)
            return
        tolerance = max(self.atol, self.rtol * self._residual_norm())
        self.w.x.array[:] = guess
        self.snes.setTolerances(rtol=0.0, atol=tolerance)

    def _residual_norm(self) -> float:
        """||F(w)|| as the SNES sees it (the reduced residual with tied dofs; collective). Makes w's
        Dirichlet values the fixed point on the way, as every residual does."""
        if self.reduced is None:
            x, b = self.problem.x, self.problem.b
            dolfinx.fem.petsc.assign(self.w, x)
            self._residual(self.snes, x, b)
            return b.norm()
        self.reduced.restrict(self.w, self.xr)
        self._reduced_residual(self.snes, self.xr, self.fr)
        return self.fr.norm()

    def mesh_moved(self) -> None:
        if self.fieldsplit is not None:
            self.fieldsplit.mesh_moved()
        if self.condensed is not None and self.condensed.split is not self.fieldsplit:
            self.condensed.split.mesh_moved()


def set_up_pc(ksp: PETSc.KSP, J: PETSc.Mat, P: PETSc.Mat) -> None:
    """Factorise (MUMPS) or set the preconditioner up now, to be timed apart from the solve: the
    set-up inside KSPSolve then finds P unchanged and does nothing."""
    ksp.setOperators(J, P)
    ksp.getPC().setUp()


def factorised(assemble: Assemble, metrics: SolverMetrics) -> Assemble:
    """``assemble`` followed by the set-up of the SNES's PC (direct solver: the factorisation), timed
    as ``setup``. (Holds no reference to the step solver: the SNES keeps it alive from C.)"""
    set_up = metrics.wrap("setup", set_up_pc)

    def assemble_and_set_up(snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        assemble(snes, x, J, P)
        set_up(snes.getKSP(), J, P)

    return assemble_and_set_up


def residual_callback(
    problem: dolfinx.fem.petsc.NonlinearProblem,
    boundaries: Boundaries,
    w: dolfinx.fem.Function,
    bcs: list[dolfinx.fem.DirichletBC],
) -> Callback:
    """The SNES residual. Dirichlet data depend on the evaluation configuration x_e(v): before every
    residual they are made a fixed point v = g(x_e(v), t_e) on the boundary, given the current
    iterate elsewhere (the Jacobian's identity rows do not see dg/dv; without this Newton converges
    linearly at the rate bv dt |dg/dx|, see Boundaries.solve_fixed_point).

    The SNES keeps this callback alive from C, where Python's garbage collector cannot see a cycle
    problem -> SNES -> callback -> problem: it holds no reference to the step problem, or every
    StepProblem (~20 MPI communicators each) would live until exit."""
    ctx = {"u": w, "residual": problem.F, "jacobian": problem.J, "bcs": bcs}

    def residual(snes: PETSc.SNES, x: PETSc.Vec, b: PETSc.Vec) -> None:
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        dolfinx.fem.petsc.assign(x, w)
        boundaries.solve_fixed_point(w)
        assemble_residual_lifted(x, b, ctx, boundaries, w)

    return residual


def assemble_residual_lifted(
    x: PETSc.Vec, b: PETSc.Vec, ctx: Mapping[str, Any], boundaries: Boundaries, w: dolfinx.fem.Function
) -> None:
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
