"""Jacobian reuse: keep the factorised Jacobian (modified Newton) or the AMG set-up while they work.

With MUMPS, assembling the Jacobian of the pulled-back forms and factorising it costs far more
than a back-substitution and a residual (the profile: docs/performance.md). Over one
time step and from one step to the next the Jacobian changes by O(dt), so a Jacobian kept from
an earlier iterate still contracts the Newton error, linearly. The policy (direct solver):

- reuse the last Jacobian (no assembly; PETSc keeps the factorisation, since the matrix state is
  unchanged) at every iteration whose residual fell by at least a factor ``rate`` over the
  previous one;
- when it fell by less, but still by ``DEFER_RATE`` and the step's residual is already down by
  ``DEFER_PROGRESS`` (the chord iteration converges, linearly, past the step's nonlinear start),
  keep it to the end of the step and assemble afresh at the first iteration of the next: a fresh
  Jacobian at the start of a step serves that step and the next ones, where one assembled at the
  last iterations of a step would serve the next steps only (the counts: docs/performance.md,
  item 5 of "Where the time went");
- assemble afresh at once otherwise (slow or no contraction far from the tolerance), whenever the
  scheme's coefficients (dt, the BDF2 step ratio) changed since the last assembly, and after a
  failed step.

With a Krylov solver a lagged operator would cost a whole Krylov solve per extra Newton iteration,
so the operator is always the fresh Jacobian (Newton stays quadratic) and only the
preconditioning matrix, whose AMG set-up is the cost, is kept, while the Krylov iteration count
stays within ``krylov_growth`` times its value right after the last set-up. With
``strengthen_above`` (``solver.strengthen_above``; 0: never), after a solve of more iterations than
that ``strengthen()`` makes the preconditioner stronger (for the M-first PC: the AMG's prolongation
smoothed twice, once per run) and it is set up again at once.

The Newton tolerances are those of the exact-Newton solve, so the converged solution agrees with
it to that tolerance. ``solver.reuse_jacobian = false`` assembles everything at every iteration;
``"auto"`` (the default, :func:`choose_reuse`) keeps a direct solver's Jacobian from
:data:`REUSE_MIN_DOFS` dofs on, where a factorisation costs more than the extra chord iterations
(``benchmarks/jacobian_reuse.py``), and a Krylov solver's preconditioner at every size.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

from petsc4py import PETSc

Assemble = Callable[[PETSc.SNES, PETSc.Vec, PETSc.Mat, PETSc.Mat], None]

#: a kept Jacobian that contracts by less than ``rate`` but by at least DEFER_RATE, once the step's
#: residual is down by DEFER_PROGRESS, is refreshed at the start of the next step, not at once
DEFER_RATE = 0.5
DEFER_PROGRESS = 1e-2

#: with a Krylov solver the preconditioner is set up again once a solve takes more than this many
#: times the iterations of the first solve after the last set-up (the counts for other limits:
#: docs/performance.md, "The growth limit of the kept preconditioner")
KRYLOV_GROWTH = 1.3

#: the linear solvers with the Krylov reuse policy (J fresh at every Newton iteration, the
#: preconditioner kept while it works: exact Newton steps)
KRYLOV_REUSE = ("fieldsplit", "condensed")


#: ``solver.reuse_jacobian = "auto"`` with a direct solver: keep the Jacobian from this many dofs on,
#: between the stretch scene's 1 x 1 mesh (46 dofs), where exact Newton was faster, and its 2 x 2 one
#: (134 dofs), where the two were even (benchmarks/jacobian_reuse.py; docs/performance.md,
#: "solver.reuse_jacobian = auto")
REUSE_MIN_DOFS = 100

#: what the measurement behind :data:`REUSE_MIN_DOFS` found (run.json's reason)
AUTO_EVIDENCE = (
    "on the stretch scene (MUMPS) a kept Jacobian took 3.3-4.4x the Newton iterations for 3.2-4.6x fewer "
    "factorisations; time per step on / off 1.15 at 46 dofs (4 alternating pairs, 1.13-1.22), 0.99 at 134, "
    "0.62-0.89 from 270 to 1e5 dofs (benchmarks/jacobian_reuse.py, docs/performance.md)"
)


def choose_reuse(requested: bool | str, dofs: int, linear: str) -> tuple[bool, str]:
    """Whether to reuse for ``solver.reuse_jacobian = requested`` and why. ``auto``: with a Krylov
    solver always (only the preconditioner is kept, Newton stays exact); with a direct one from
    :data:`REUSE_MIN_DOFS` dofs on (below, a factorisation costs little more than a residual, and
    the extra chord iterations of a kept one cost more than the factorisations they save)."""
    if requested != "auto":
        return bool(requested), "solver.reuse_jacobian"
    if linear in KRYLOV_REUSE:
        return True, f"auto: {linear} keeps its preconditioner's set-up at every size (Newton stays exact)"
    keep = dofs >= REUSE_MIN_DOFS
    side = ">=" if keep else "<"
    return keep, f"auto: {dofs} dofs {side} {REUSE_MIN_DOFS} with a direct solver: {AUTO_EVIDENCE}"


class JacobianReuse:
    """A SNES Jacobian callback that assembles only what the reuse policy asks for.

    ``assemble(snes, x, J, P)`` assembles the Jacobian J. With a direct solver (J is its own
    preconditioner) a kept J keeps its factorisation. With a Krylov solver pass
    ``precondition(J, P)``, which builds the preconditioning matrix P from a fresh J: J (the
    operator) is then assembled at every iteration, so Newton stays exact, and only P (whose AMG
    set-up is the cost) is kept while the Krylov iterations stay within ``krylov_growth`` times
    their count right after P was built.
    """

    def __init__(
        self,
        assemble: Assemble,
        rate: float = 0.1,
        enabled: bool = True,
        precondition: Callable[[PETSc.Mat, PETSc.Mat], None] | None = None,
        krylov_growth: float = KRYLOV_GROWTH,
        strengthen: Callable[[], bool] | None = None,
        strengthen_above: int = 0,
    ) -> None:
        self.assemble = assemble
        self.precondition = precondition
        self.strengthen, self.strengthen_above = strengthen, strengthen_above
        self.rate = rate
        self.enabled = enabled
        self.krylov_growth = krylov_growth
        self.valid = False
        self.refresh_next_step = False  # the kept Jacobian converges slowly: assemble at the next step
        self.key: Hashable = None  # the scheme coefficients the held matrix was assembled for
        self.last_norm = 0.0
        self.first_norm = 0.0  # the residual norm at the first iteration of the current solve
        self.base_krylov: int | None = None
        self._measure_base = False
        self.assembled = 0
        self.reused = 0

    def __call__(self, snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        if self.precondition is None:
            self._direct(snes, x, J, P)
        else:
            self._krylov(snes, x, J, P)

    def _direct(self, snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        it = snes.getIterationNumber()
        norm = snes.getFunctionNorm()
        if it == 0:
            self.first_norm = norm
            if self.refresh_next_step:
                self.valid = False
        elif self.valid and norm > self.rate * self.last_norm:
            if norm <= DEFER_RATE * self.last_norm and norm <= DEFER_PROGRESS * self.first_norm:
                self.refresh_next_step = True
            else:
                self.valid = False
        if self.enabled and self.valid:
            self.reused += 1
        else:
            self.assemble(snes, x, J, P)
            self.valid, self.refresh_next_step = True, False
            self.assembled += 1
        self.last_norm = norm

    def _krylov(self, snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        assert self.precondition is not None  # __call__ takes this path only with one
        self.assemble(snes, x, J, P)
        its = previous_krylov_iterations(snes)
        if self._measure_base:
            self.base_krylov, self._measure_base = its, False
        if self.strengthen_above and its > self.strengthen_above and self.strengthen is not None and self.strengthen():
            self.valid = False  # set up again now, the stronger way
        keep = (
            self.enabled
            and self.valid
            and self.base_krylov is not None
            and its <= self.krylov_growth * max(self.base_krylov, 1)
        )
        if keep:
            self.reused += 1
            return
        self.precondition(J, P)
        self.valid = True
        self._measure_base = True
        self.assembled += 1

    def step_coefficients(self, key: Hashable) -> None:
        """The scheme's coefficients of the coming step; a change makes the held matrix stale."""
        if key != self.key:
            self.valid = False
            self.key = key

    def invalidate(self) -> None:
        self.valid = False


def previous_krylov_iterations(snes: PETSc.SNES) -> int:
    """The Krylov iterations of the SNES's previous linear solve; for a Python PC that solves an
    inner system with its own Krylov method (the condensation: outer KSP ``preonly``), those of the
    inner solve (its ``last_iterations``)."""
    ksp = snes.getKSP()
    pc = ksp.getPC()
    if pc.getType() == PETSc.PC.Type.PYTHON:
        inner = getattr(pc.getPythonContext(), "last_iterations", None)
        if inner is not None:
            return int(inner)
    return ksp.getIterationNumber()
