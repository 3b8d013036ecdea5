"""The time-discretised shape equation (Eq. 2), written once for the 2D step and the uniform path.

For the shape unknown q of a formulation (q = M or q = log M, :mod:`epimech.discretisation.forms.formulations`)
and a scheme's weights (:mod:`epimech.discretisation.forms.schemes`), one step's M equation is

    R_M = rate_frame((a1 q1 + a0 q0 + am qm) / dt, q_e) - G(q_e, M_e, L, D_r) = 0,
    q_e = alpha q1 + (1 - alpha) q0,   M_e = M(q_e),

with G the formulation's evolution (Eq. 2 for q = M) and D_r the rearrangement rate (Eq. 16) at
(L, M_e). ``rate_frame`` turns the nodal rate into the material (Lagrange) derivative: the identity
for material nodes (Lagrangian frame, uniform field), + (v . grad) q_e on a fixed mesh.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from epimech.discretisation.forms.formulations import DirectFormulation, LogFormulation
from epimech.discretisation.forms.schemes import evaluation_state, step_rate
from epimech.physics.tensors import Expr

#: (nodal rate, q_e) -> material rate of q.
MaterialRate = Callable[[Expr, Expr], Expr]

DIRECT = DirectFormulation()


def shape_equation(
    weights: Any,
    q1: Expr,
    q0: Expr,
    qm: Expr,
    dt: Expr | float,
    L: Expr,
    Dr: Expr,
    *,
    formulation: DirectFormulation | LogFormulation = DIRECT,
    material_rate: MaterialRate | None = None,
) -> Expr:
    """R_M of one step (a symmetric 2x2 tensor; see the module docstring). ``weights`` holds a1, a0,
    am, alpha (numbers, Constants or UFL); ``Dr`` is D_r(L, M_e) of the model."""
    q_e = evaluation_state(weights, q1, q0)
    rate = step_rate(weights, q1, q0, qm, dt)
    if material_rate is not None:
        rate = material_rate(rate, q_e)
    return rate - formulation.evolution(q_e, formulation.shape(q_e), L, Dr)
