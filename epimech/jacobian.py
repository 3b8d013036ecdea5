"""Jacobian reuse (modified Newton): keep the assembled, factorised Jacobian while it contracts.

Assembling the Jacobian of the pulled-back forms and factorising it is ~90 % of a Newton
iteration with MUMPS (measured: docs/performance.md); a back-substitution and a residual are
~10 %. Over one time step and from one step to the next the Jacobian changes by O(dt), so a
Jacobian kept from an earlier iterate still contracts the Newton error, linearly. The policy:

- reuse the last Jacobian (no assembly; PETSc then keeps the factorisation or the AMG set-up,
  since the matrix state is unchanged) at the first iteration of a step, and at every later
  iteration whose residual fell by at least ``rate`` over the previous one;
- assemble afresh otherwise, and whenever the scheme's coefficients (dt, the BDF2 step ratio)
  changed since the last assembly, or after a failed step.

The Newton tolerances are those of the exact-Newton solve, so the converged solution agrees with
it to that tolerance. ``solver.reuse_jacobian = false`` restores a fresh Jacobian every iteration.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

from petsc4py import PETSc

Assemble = Callable[[PETSc.SNES, PETSc.Vec, PETSc.Mat, PETSc.Mat], None]


class JacobianReuse:
    """A SNES Jacobian callback that assembles through ``assemble`` only when the policy says so."""

    def __init__(self, assemble: Assemble, rate: float = 0.1, enabled: bool = True) -> None:
        self.assemble = assemble
        self.rate = rate
        self.enabled = enabled
        self.valid = False
        self.key: Hashable = None  # the scheme coefficients the held Jacobian was assembled for
        self.last_norm = 0.0
        self.assembled = 0
        self.reused = 0

    def __call__(self, snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        it = snes.getIterationNumber()
        norm = snes.getFunctionNorm()
        if self.enabled and self.valid and (it == 0 or norm <= self.rate * self.last_norm):
            self.reused += 1
        else:
            self.assemble(snes, x, J, P)
            self.valid = True
            self.assembled += 1
        self.last_norm = norm

    def step_coefficients(self, key: Hashable) -> None:
        """The scheme's coefficients of the coming step; a change makes the held Jacobian stale."""
        if key != self.key:
            self.valid = False
            self.key = key

    def invalidate(self) -> None:
        self.valid = False
