"""Extra terms of a step's equations, given as UFL of the evaluation position and time (unused by default).

A :class:`Sources` adds to the balance laws the step solves (see :mod:`epimech.discretisation.problem`)

    force balance:  div sigma + b(x, t) = 0                      (Eq. 17 with a body force)
    traction:       sigma n = g(x, t, n) on the named boundaries  (force per current length)
    kinematics:     dM/dt = f(M, L) + S(x, t)                    (Eq. 2 with a source)

each evaluated where and when the scheme evaluates the physics: at x_e and t_e = t_n + alpha dt
(in the Lagrangian frame x_e depends on the unknown velocity, so the Jacobian sees it).
``StepProblem`` also takes a :data:`SourceFactory`, called with the problem's own model, so that
sources derived from the model use its very coefficients. The method of manufactured solutions
(:mod:`epimech.analysis.manufactured`) is the user; a scene never sets one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from epimech.physics.tensors import Expr

if TYPE_CHECKING:
    from epimech.physics.model import TissueModel

#: b(x, t) or S(x, t): UFL of the position vector x and the time t.
Field = Callable[[Expr, Expr], Expr]
#: g(x, t, n): a traction, with n the outward unit normal of the evaluation configuration.
BoundaryField = Callable[[Expr, Expr, Expr], Expr]


@dataclass(frozen=True)
class Sources:
    force: Field | None = None
    shape: Field | None = None
    traction: Mapping[str, BoundaryField] = field(default_factory=dict)


#: Sources built from the problem's own model (its Constants and fields): ``factory(model)``.
SourceFactory = Callable[["TissueModel"], Sources]
