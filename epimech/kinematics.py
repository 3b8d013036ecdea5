"""Kinematics of the cell-shape tensor (paper Eqs. 1-2, SI Sec. 3).

``L`` is the velocity gradient, (L)_ij = d v_i / d x_j (UFL's ``grad(v)``).
"""

from __future__ import annotations

import math

import ufl

from .tensors import Expr, skew, sym


def strain_rate(L: Expr) -> Expr:
    """D = (L + L^T) / 2 (Eq. 1)."""
    return sym(L)


def vorticity(L: Expr) -> Expr:
    """Omega = (L - L^T) / 2 (Eq. 1)."""
    return skew(L)


def shape_rate(M: Expr, L: Expr, Dr: Expr) -> Expr:
    """Lagrange derivative of M: dM/dt = (L - D_r) M + M (L - D_r)^T (Eq. 2)."""
    A = L - Dr
    return A * M + M * A.T


def shape_change_rate(L: Expr, Dr: Expr) -> Expr:
    """D_s = D - D_r, the part of the strain rate due to cell shape changes (Eq. 1)."""
    return sym(L) - Dr


def cell_density(M: Expr) -> Expr:
    """rho = 1 / (pi |M|^(1/2)) (SI Eq. S14)."""
    return 1.0 / (math.pi * ufl.sqrt(ufl.det(M)))
