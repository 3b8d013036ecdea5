"""Kinematics of the cell-shape tensor (paper Eqs. 1-2, B2-B5).

``L`` is the velocity gradient, (L)_ij = d v_i / d x_j (UFL's ``grad(v)``).
"""

from __future__ import annotations

from epimech.physics.tensors import Expr, coth_factor, ddot, dev, deviator_norm2, skew, sym


def strain_rate(L: Expr) -> Expr:
    """D = (L + L^T) / 2 (Eq. 1)."""
    return sym(L)


def shape_rate(M: Expr, L: Expr, Dr: Expr) -> Expr:
    """Lagrange derivative of M: dM/dt = (L - D_r) M + M (L - D_r)^T (Eq. 2)."""
    A = L - Dr
    return A * M + M * A.T


def log_shape_rate(psi: Expr, L: Expr, Dr: Expr) -> Expr:
    """Lagrange derivative of psi = log M implied by Eq. 2, in closed form for 2x2 tensors.

    With A = L - D_r = Omega + E (Omega = skew L, E = sym L - D_r) and dM/dt = A M + M A^T, the
    derivative of the matrix exponential inverted in the eigenbasis of psi (eigenvalues s +- r) gives
    psi_dot_ii = 2 E_ii and psi_dot_12 = 2 r coth(r) E_12 plus the co-rotation [Omega, psi]:

        dpsi/dt = Omega psi - psi Omega + 2 E + 2 (r coth r - 1) E_o,
        E_o = E' - (E' : psi') psi' / (2 r^2)   (the part of E that does not commute with psi),

    written with g(r) = (r coth r - 1)/r^2, smooth at r = 0. tr(dpsi/dt) = 2 tr E = 2 (div v - tr D_r),
    so d ln det M / dt = tr(dpsi/dt) as Eq. B5 requires.
    """
    Om = skew(L)
    E = sym(L) - Dr
    Ep, pp = dev(E), dev(psi)
    x = deviator_norm2(psi)
    g = coth_factor(x)
    return Om * psi - psi * Om + 2.0 * E + g * (2.0 * x * Ep - ddot(Ep, pp) * pp)
