"""Coarse-grained vertex-model energy density F(M) (paper Eqs. 5-7, A8, SI Sec. A.2).

Every function here is a pure UFL function of the shape tensor ``M`` and of the coefficients
``c`` (:class:`epimech.physics.parameters.Coefficients`; None is an inactive term; a mapping
name -> UFL scalar is accepted and converted). An energy ``F(M, c)``, also a user's
``module:function``, reads ``c.gamma0``, ``c.kappa0``, ``c.K``, ``c.A0`` (or ``c["gamma0"]``).
Nothing here knows about meshes or function spaces.
"""

from __future__ import annotations

import functools
import importlib
import math
from collections.abc import Callable, Mapping

from epimech.errors import EpimechError
from epimech.physics.parameters import DEFAULTS, Coefficients, as_coefficients
from epimech.physics.tensors import Expr

import ufl

#: The coefficients an energy density takes: :class:`Coefficients` or a mapping name -> UFL scalar.
Coeffs = Coefficients | Mapping[str, Expr]
Perimeter = Callable[[Expr], Expr]
EnergyDensity = Callable[[Expr, Coeffs], Expr]

#: Ratio of the perimeters of a regular hexagon and a circle of equal area, sqrt(2 sqrt 3 / pi).
HEXAGON_FACTOR = math.sqrt(2.0 * math.sqrt(3.0) / math.pi)

#: AGM iterations of :func:`perimeter_exact`; 7 reach round-off for axis ratios up to ~1e3.
AGM_ITERATIONS = 7


def perimeter_isotropic(M: Expr) -> Expr:
    """Zero-order Euler perimeter L = pi sqrt(2 tr M) (the prefactor of Eq. 6, used in Eq. 7)."""
    return math.pi * ufl.sqrt(2.0 * ufl.tr(M))


def euler_h2(M: Expr) -> Expr:
    """h^2 = ((a^2 - b^2)/(a^2 + b^2))^2 = 1 - 4 det M / (tr M)^2 (Eq. 6)."""
    return 1.0 - 4.0 * ufl.det(M) / ufl.tr(M) ** 2


def perimeter_euler2(M: Expr, hexagon_factor: bool = False) -> Expr:
    """Second-order Euler perimeter L = c_h pi sqrt(2 tr M) (1 - h^2/16) (Eq. A8).

    ``hexagon_factor`` multiplies by c_h = sqrt(2 sqrt(3)/pi), as the paper does for its CVM comparison.
    """
    L = perimeter_isotropic(M) * (1.0 - euler_h2(M) / 16.0)
    return HEXAGON_FACTOR * L if hexagon_factor else L


def perimeter_exact(M: Expr, iterations: int = AGM_ITERATIONS) -> Expr:
    """Exact ellipse perimeter by the arithmetic-geometric mean (Gauss), written to be smooth at a = b.

    With semi-axes a >= b (a^2, b^2 the eigenvalues of M),
    ``L = 2 pi / AGM(a, b) * [a^2 - sum_{n>=0} 2^(n-1) c_n^2]``, c_0^2 = a^2 - b^2,
    c_{n+1} = (a_n - b_n)/2. The n = 0 part gives a^2 - c_0^2/2 = tr M / 2, and after one AGM step
    everything is a smooth function of tr M and det M: a_1 = sqrt(tr M + 2 sqrt(det M))/2,
    b_1 = det(M)^(1/4), c_1^2 = (tr M - 2 sqrt(det M))/4. So no eigenvalue (whose derivative is
    singular at isotropy) is ever formed, and ufl.diff gives the exact stress at c = 0 too.
    """
    trM = ufl.tr(M)
    sdet = ufl.sqrt(ufl.det(M))
    a = 0.5 * ufl.sqrt(trM + 2.0 * sdet)  # a_1
    b = ufl.sqrt(sdet)  # b_1
    total = 0.5 * trM - 0.25 * (trM - 2.0 * sdet)  # a^2 - c_0^2/2 - c_1^2
    weight = 1.0
    for _ in range(iterations):
        cn = 0.5 * (a - b)  # c_{n+1}
        a, b = 0.5 * (a + b), ufl.sqrt(a * b)
        weight *= 2.0  # 2^n
        total -= weight * cn * cn
    return 2.0 * math.pi * total / a


def _perimeter_terms(L: Expr, c: Coefficients) -> Expr:
    """gamma0 L / 2 + kappa0 L^2 / 2: junction tension shared by two cells, perimeter contractility (Eq. 5)."""
    terms = []
    if c.gamma0 is not None:
        terms.append(0.5 * c.gamma0 * L)
    if c.kappa0 is not None:
        terms.append(0.5 * c.kappa0 * L * L)
    return sum(terms[1:], terms[0]) if terms else ufl.as_ufl(0.0)


def cell_area(M: Expr) -> Expr:
    """A = pi |M|^(1/2)."""
    return math.pi * ufl.sqrt(ufl.det(M))


def energy_density_from_perimeter(M: Expr, c: Coeffs, perimeter: Perimeter) -> Expr:
    """F = [K/2 (A - A0)^2 + gamma0 L/2 + kappa0 L^2/2] / A, A = pi |M|^(1/2) (Eq. 5).

    The area term is present only where ``c`` holds K (the compressible model; in the
    incompressible one it is a pure pressure and is absorbed into p); K needs A0.
    """
    c = as_coefficients(c)
    A = cell_area(M)
    per_cell = _perimeter_terms(perimeter(M), c)
    if c.K is not None:
        per_cell = per_cell + 0.5 * c.K * (A - c.A0) ** 2
    return per_cell / A


def energy_isotropic(M: Expr, c: Coeffs) -> Expr:
    """Eq. 7: Eq. 5 with the zero-order Euler perimeter."""
    return energy_density_from_perimeter(M, c, perimeter_isotropic)


def energy_euler2(M: Expr, c: Coeffs, hexagon_factor: bool = False) -> Expr:
    """Eq. 5 with the second-order Euler perimeter (Eq. A8), optionally with the hexagon factor c_h."""
    return energy_density_from_perimeter(M, c, lambda m: perimeter_euler2(m, hexagon_factor))


def energy_exact(M: Expr, c: Coeffs) -> Expr:
    """Eq. 5 with the exact ellipse perimeter (Eq. 4, computed as in :func:`perimeter_exact`)."""
    return energy_density_from_perimeter(M, c, perimeter_exact)


ENERGIES: dict[str, EnergyDensity] = {
    "isotropic": energy_isotropic,
    "euler2": energy_euler2,
    "exact": energy_exact,
}


class EnergyError(EpimechError, ValueError):
    """A ``model.energy`` that cannot be used: not importable, not callable as F(M, c), or not a
    scalar, isotropic UFL function of M."""


def resolve_energy(spec: str | EnergyDensity, hexagon_factor: bool = False) -> EnergyDensity:
    """An energy F(M, c) by name (``isotropic``, ``euler2``, ``exact``), ``"module:function"`` or callable.

    ``hexagon_factor`` applies to ``euler2`` only (the paper's CVM comparison, Eq. A8).
    """
    if callable(spec):
        return spec
    if spec == "euler2":
        return functools.partial(energy_euler2, hexagon_factor=hexagon_factor)
    if spec in ENERGIES:
        return ENERGIES[spec]
    if isinstance(spec, str) and ":" in spec:
        mod, _, fn = spec.partition(":")
        try:
            f = getattr(importlib.import_module(mod), fn)
        except Exception as e:  # noqa: BLE001 - a user module may fail to import in any way
            raise EnergyError(
                f"model.energy = {spec!r}: cannot import {fn!r} from {mod!r} ({type(e).__name__}: {e})"
            ) from None
        if not callable(f):
            raise EnergyError(f"model.energy = {spec!r} is not callable")
        return f
    raise EnergyError(f"model.energy = {spec!r}: expected one of {sorted(ENERGIES)} or 'module:function'")


#: Shape tensors at which a user energy is checked: SPD and not diagonal, so that a dependence of F
#: on the orientation of M (an anisotropic F) shows in the symmetry of the stress.
ENERGY_PROBES: tuple[tuple[tuple[float, float], tuple[float, float]], ...] = (
    ((1.3, 0.4), (0.4, 0.7)),
    ((0.35, -0.1), (-0.1, 0.3)),
)


def _probe(F: EnergyDensity, M: Expr, c: Coefficients) -> tuple[Expr, Expr]:
    """(F(M), 2 sym(dF/dM) M) at a numeric M (the stress of Eq. A3 without F I)."""
    Mv = ufl.variable(M)
    f = F(Mv, c)
    if not isinstance(f, ufl.core.expr.Expr):
        raise TypeError(f"it returns {type(f).__name__}, not a UFL expression of M")
    if f.ufl_shape != ():
        raise TypeError(f"it returns a UFL expression of shape {f.ufl_shape}, not a scalar")
    G = ufl.diff(f, Mv)
    return f, ufl.algorithms.expand_derivatives(2.0 * 0.5 * (G + G.T) * Mv)


def check_energy(spec: str | EnergyDensity, hexagon_factor: bool = False, *, area_term: bool = False) -> EnergyDensity:
    """The energy ``spec`` (:func:`resolve_energy`), checked at :data:`ENERGY_PROBES` with the default
    coefficients: callable as F(M, c), a scalar UFL expression of M with finite values, and
    2 (dF/dM) M symmetric (an isotropic F: the elastic stress of Eq. A3 is symmetric; below Eq. 8).
    ``area_term``: c also holds K and A0 (the compressible model). Errors name ``model.energy``."""
    F = resolve_energy(spec, hexagon_factor)
    names = ("gamma0", "kappa0", "K", "A0") if area_term else ("gamma0", "kappa0")
    c = Coefficients(**{n: ufl.as_ufl(DEFAULTS[n]) for n in names})
    depends = False
    for probe in ENERGY_PROBES:
        try:
            f, S = _probe(F, ufl.as_matrix(probe), c)
            value = float(f)
            stress = [[float(S[i, j]) for j in range(2)] for i in range(2)]
        except Exception as e:  # noqa: BLE001 - any failure of user code is reported with its key
            raise EnergyError(
                f"model.energy = {spec!r}: F(M, c) fails at M = {probe} ({type(e).__name__}: {e})"
            ) from None
        flat = [value, *stress[0], *stress[1]]
        if not all(math.isfinite(x) for x in flat):
            raise EnergyError(f"model.energy = {spec!r}: F or its stress is not finite at M = {probe}")
        scale = max(1.0, *(abs(x) for x in flat))
        if abs(stress[0][1] - stress[1][0]) > 1e-10 * scale:
            raise EnergyError(
                f"model.energy = {spec!r}: 2 (dF/dM) M is not symmetric at M = {probe} "
                f"({stress[0][1]:.6g} != {stress[1][0]:.6g}): F must depend on M through its invariants "
                "(tr M, det M), or the elastic stress (Eq. A3) is not symmetric"
            )
        depends = depends or any(abs(x) > 0.0 for x in flat[1:])
    if not depends:
        raise EnergyError(f"model.energy = {spec!r}: F does not depend on M (dF/dM = 0)")
    return F
