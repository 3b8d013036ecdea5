"""Elastic stress from the energy density by automatic differentiation (paper Eq. A3).

sigma_e = F I + 2 (dF/dM) M, with dF/dM taken by ``ufl.diff`` with respect to the full 2x2
tensor and then symmetrised: M is symmetric, so only the symmetric part of the derivative is
defined (differentiating with respect to the three independent components instead would double
the off-diagonal entry). For an isotropic F (a function of tr M and det M) the result commutes
with M and is symmetric (paper, below Eq. 8).
"""

from __future__ import annotations

from epimech.physics.energy import Coeffs, EnergyDensity
from epimech.physics.tensors import I2, Expr, sym

import ufl


def energy_gradient(energy: EnergyDensity, M: Expr, c: Coeffs) -> tuple[Expr, Expr]:
    """(F(M), sym dF/dM) by ufl.diff."""
    Mv = ufl.variable(M)
    F = energy(Mv, c)
    return F, sym(ufl.diff(F, Mv))


def elastic_stress(energy: EnergyDensity, M: Expr, c: Coeffs) -> Expr:
    """sigma_e = F I + 2 (dF/dM) M (Eq. A3; Eq. 8 for the isotropic energy)."""
    F, G = energy_gradient(energy, M, c)
    return F * I2 + 2.0 * G * M
