"""Small tensor algebra for 2x2 tensors in UFL.

Conventions (paper, Sec. II B): ``(grad v)_ij = d v_i / d x_j``, which is UFL's ``ufl.grad(v)``;
``A : B = tr(A B^T)``; ``A' = A - (tr A / 2) I`` is the deviatoric part.
"""

from __future__ import annotations

from collections.abc import Callable

import ufl
from ufl.core.expr import Expr as Expr  # the UFL expression type of every signature here (re-exported)

I2 = ufl.Identity(2)


def tr(A: Expr) -> Expr:
    return ufl.tr(A)


def dev(A: Expr) -> Expr:
    """Deviatoric part A' = A - (tr A / 2) I."""
    return A - 0.5 * ufl.tr(A) * I2


def sym(A: Expr) -> Expr:
    return 0.5 * (A + A.T)


def skew(A: Expr) -> Expr:
    return 0.5 * (A - A.T)


def ddot(A: Expr, B: Expr) -> Expr:
    """A : B = tr(A B^T)."""
    return ufl.inner(A, B)


def anticommutator(A: Expr, B: Expr) -> Expr:
    """A B + B A."""
    return A * B + B * A


def det(A: Expr) -> Expr:
    return ufl.det(A)


def symmetric_from_components(m: Expr) -> Expr:
    """The symmetric tensor [[m0, m1], [m1, m2]] from its three independent components."""
    return ufl.as_matrix([[m[0], m[1]], [m[1], m[2]]])


def components_from_symmetric(M: Expr) -> Expr:
    """(Mxx, Mxy, Myy) of a symmetric tensor (the inverse of :func:`symmetric_from_components`)."""
    return ufl.as_vector([M[0, 0], 0.5 * (M[0, 1] + M[1, 0]), M[1, 1]])


def signal_tensor(n: Expr) -> Expr:
    """Q = n (x) n - tr(n (x) n) I / 2 (Eqs. 22-23, C11), traceless and symmetric."""
    nn = ufl.outer(n, n)
    return nn - 0.5 * ufl.tr(nn) * I2


def direction(phi: Expr) -> Expr:
    """Unit vector n = (cos phi, sin phi)."""
    return ufl.as_vector([ufl.cos(phi), ufl.sin(phi)])


def asinh(x: Expr) -> Expr:
    """asinh for x >= 0 (UFL has no asinh); exact to round-off near 0."""
    return ufl.ln(x + ufl.sqrt(x * x + 1.0))


def shape_anisotropy(M: Expr) -> tuple[Expr, Expr, Expr]:
    """(cell_scale, c, angle) with M = cell_scale exp(c Theta(angle)) (paper, Sec. II C, Eq. 9).

    ``cell_scale = sqrt(det M)`` (the paper's M0 of this M; the cell area is pi cell_scale); ``c >= 0``;
    ``angle`` in (-pi/2, pi/2] is the major-axis angle (the paper's theta).
    ``sinh c = |M'| / cell_scale`` with ``|M'| = sqrt(((Mxx - Myy)/2)^2 + Mxy^2)``, which stays
    accurate at c -> 0 (acosh(tr M / 2 sqrt(det M)) would lose ~1e-8 there).
    """
    cell_scale = ufl.sqrt(ufl.det(M))
    a = 0.5 * (M[0, 0] - M[1, 1])
    b = 0.5 * (M[0, 1] + M[1, 0])
    r = ufl.sqrt(a * a + b * b)
    c = asinh(r / cell_scale)
    angle = 0.5 * ufl.atan2(b, a)
    return cell_scale, c, angle


def shape_tensor(cell_scale: Expr, c: Expr, angle: Expr | float = 0.0) -> Expr:
    """M = cell_scale exp(c Theta) = cell_scale [cosh c I + sinh c Theta] (Sec. II C); inverse of
    :func:`shape_anisotropy`.

    Theta = [[cos 2 angle, sin 2 angle], [sin 2 angle, -cos 2 angle]] (Eq. 9); det M = cell_scale^2,
    the cell area is pi cell_scale.
    """
    th = ufl.as_ufl(angle)
    Theta = ufl.as_matrix([[ufl.cos(2.0 * th), ufl.sin(2.0 * th)], [ufl.sin(2.0 * th), -ufl.cos(2.0 * th)]])
    return cell_scale * (ufl.cosh(c) * I2 + ufl.sinh(c) * Theta)


#: Below this value of x = r^2 the series of :func:`_cosh_sqrt` etc. are used (5 terms: round-off exact).
_SERIES_X = 1e-2


def _series(x: Expr, coefficients: tuple[float, ...]) -> Expr:
    out: Expr = ufl.as_ufl(coefficients[-1])
    for a in reversed(coefficients[:-1]):
        out = a + x * out
    return out


def _smooth_even(x: Expr, exact: Callable[[Expr], Expr], coefficients: tuple[float, ...]) -> Expr:
    """f(sqrt(x)) for an even analytic f: the exact form away from 0, its series in x near 0.

    Written in x = r^2 so that the value and every derivative are finite at r = 0 (sqrt(x) is not
    differentiable there); the branch not taken is never used.
    """
    safe = ufl.conditional(ufl.lt(x, _SERIES_X), _SERIES_X, x)
    return ufl.conditional(ufl.lt(x, _SERIES_X), _series(x, coefficients), exact(ufl.sqrt(safe)))


def deviator_norm2(A: Expr) -> Expr:
    """r^2 = -det A' = ((Axx - Ayy)/2)^2 + Axy^2 for a symmetric 2x2 A: A'^2 = r^2 I, eigenvalues of A' are +-r."""
    a = 0.5 * (A[0, 0] - A[1, 1])
    b = 0.5 * (A[0, 1] + A[1, 0])
    return a * a + b * b


def expm_sym(psi: Expr) -> Expr:
    """exp(psi) of a symmetric 2x2 tensor in closed form.

    With psi = s I + psi', s = tr psi / 2 and psi'^2 = r^2 I (Cayley-Hamilton):
    exp(psi) = e^s (cosh r I + (sinh r / r) psi'), SPD for every finite psi (eigenvalues e^(s +- r)).
    In the paper's notation M = M0 exp(c Theta): M0 = e^s, c = r, Theta = psi' / r.
    """
    x = deviator_norm2(psi)
    ch = _smooth_even(x, ufl.cosh, (1.0, 1 / 2, 1 / 24, 1 / 720, 1 / 40320))
    shc = _smooth_even(x, lambda r: ufl.sinh(r) / r, (1.0, 1 / 6, 1 / 120, 1 / 5040, 1 / 362880))
    return ufl.exp(0.5 * ufl.tr(psi)) * (ch * I2 + shc * dev(psi))


def coth_factor(x: Expr) -> Expr:
    """g(r) = (r coth r - 1) / r^2 as a function of x = r^2 (smooth, g(0) = 1/3)."""
    return _smooth_even(x, lambda r: (r / ufl.tanh(r) - 1.0) / (r * r), (1 / 3, -1 / 45, 2 / 945, -1 / 4725, 2 / 93555))


def elongation_tensor(M: Expr) -> tuple[Expr, Expr, Expr]:
    """(c, theta, c Theta) of M = sqrt(det M) exp(c Theta) (Theta of Eq. 9); c Theta = (c / sinh c)
    M' / sqrt(det M), smooth at c = 0. theta is the cell angle (the major axis)."""
    sqrt_det, c, angle = shape_anisotropy(M)
    ratio = ufl.conditional(ufl.gt(c, 1e-6), c / ufl.sinh(c), 1.0 - c * c / 6.0)
    return c, angle, ratio * dev(M) / sqrt_det


def tensor_3x3(A: Expr) -> Expr:
    """A 2x2 tensor as the 3x3 one (zero third row and column) that fields.xdmf stores: DOLFINx
    writes a 2x2 tensor as the 9 components (A00, A01, A10, A11, 0, ...), which ParaView reads as
    a 3x3 tensor with A11 in the wrong place."""
    return ufl.as_matrix([[A[i, j] if i < 2 and j < 2 else 0.0 for j in range(3)] for i in range(3)])
