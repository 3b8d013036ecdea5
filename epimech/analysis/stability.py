"""Energy landscape and ground-state stability of a uniform tissue (paper Eqs. 5-7, Fig. 2c-e, SI Sec. A.3).

Everything numerical here evaluates the energy densities of :mod:`epimech.physics.energy` (the ones the
finite-element forms use) at M = M0 e^{c Theta}, A = pi M0, through
:class:`epimech.discretisation.pointwise.PointwiseExpression`: the energy per cell f = A F(M) and its first and
second derivatives in A and c are taken by ``ufl.diff`` (exact to round-off), for any energy
(``isotropic``, ``euler2``, ``exact`` or a user callable).

The closed forms next to them are derived in docs/stability.md. With the perimeter written as
L = sqrt(A) l(c) (true for every ellipse perimeter: L is homogeneous of degree 1 in the semi-axes),

    f(A, c) = K/2 (A - A0)^2 + gamma0 sqrt(A) l(c) / 2 + kappa0 A l(c)^2 / 2,

so that, with gamma0_bar = gamma0 / (K A^{3/2}) and kappa0_bar = kappa0 / (K A):

* area stability, d^2 f / dA^2 = K - gamma0 l(c) / (8 A^{3/2}) > 0:  gamma0_bar < 8 / l(c).
  For the isotropic perimeter l(c) = 2 sqrt(pi cosh c), so gamma0_bar < 4 / sqrt(pi cosh c);
  the paper (Eq. A11) prints 4 / (sqrt(pi) cosh c), wrong for c != 0.
* shape stability (Eqs. A12-A14), d^2 f / dc^2 (c = 0) = l''(0) sqrt(A) [gamma0 / 2 + kappa0 sqrt(A) l(0)] > 0:
  gamma0_bar > -2 l(0) kappa0_bar = -4 sqrt(pi) kappa0_bar (every perimeter has l(0) = 2 sqrt(pi),
  times c_h with the hexagon factor).
* f depends on c only through l, and is a parabola in l: the ground state at fixed A is c = 0 when
  the shape condition holds and l(c*) = -gamma0 / (2 kappa0 sqrt(A)) otherwise (no first-order
  transition, for any perimeter increasing in |c|).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
import scipy.special

from epimech import _dolfinx  # bootstrap: before dolfinx, petsc4py, mpi4py
from epimech.discretisation.pointwise import PointwiseExpression
from epimech.errors import EpimechError
from epimech.physics.energy import HEXAGON_FACTOR, EnergyDensity, cell_area, resolve_energy
from epimech.physics.tensors import shape_tensor

import ufl


class StabilityError(EpimechError, ValueError):
    """Parameters or an energy the stability analysis cannot handle; the message names the problem."""


#: Quantities of :meth:`EnergyLandscape.evaluate`: f = A F, F, and the derivatives of f.
QUANTITIES: tuple[str, ...] = ("f", "F", "f_A", "f_AA", "f_c", "f_cc", "f_Ac")

#: The coefficients of the energy (Eq. 5); K and A0 only in the compressible model.
ENERGY_COEFFICIENTS: tuple[str, ...] = ("K", "A0", "gamma0", "kappa0")

#: Ground-state regimes of the phase diagram (Fig. 2e), in the order of their integer codes.
REGIMES: tuple[str, ...] = ("homogeneous", "area-unstable", "elongated")

#: |relative margin| below which a scene is reported as near a threshold (see :class:`Margin`).
NEAR_DEFAULT = 0.1

#: Largest anisotropy the ground-state search explores (aspect ratio e^6 ~ 400); beyond it c* = inf.
C_MAX = 6.0

#: Perimeters with a closed form l(c) = L / sqrt(A) (:func:`perimeter_factor`).
CLOSED_FORM_ENERGIES: tuple[str, ...] = ("isotropic", "euler2", "exact")


class EnergyLandscape:
    """f(A, c) = A F(M) and its derivatives at M = (A/pi) e^{c Theta} (Theta = diag(1, -1)), by ufl.diff.

    ``area_term=False`` leaves K and A0 out (the incompressible model, where the area term is a
    pure pressure). The expression is compiled once (FFCx, cached on disk); an evaluation is one
    call of the compiled kernel (:class:`~epimech.discretisation.pointwise.PointwiseExpression`).
    """

    def __init__(
        self, energy: str | EnergyDensity = "isotropic", hexagon_factor: bool = False, area_term: bool = True
    ) -> None:
        self.name = energy if isinstance(energy, str) else getattr(energy, "__name__", "callable")
        self.hexagon_factor = bool(hexagon_factor)
        self.area_term = bool(area_term)
        self.energy = resolve_energy(energy, hexagon_factor)
        self.coefficients = ENERGY_COEFFICIENTS if area_term else ("gamma0", "kappa0")
        inputs = {name: () for name in ("A", "c", *self.coefficients)}
        self._expr = PointwiseExpression(self._build, inputs)

    def _build(self, x: Mapping[str, Any]) -> Any:
        A = ufl.variable(x["A"])
        c = ufl.variable(x["c"])
        M = shape_tensor(A / math.pi, c)
        F = self.energy(M, {k: x[k] for k in self.coefficients})
        f = cell_area(M) * F
        f_A = ufl.diff(f, A)
        f_c = ufl.diff(f, c)
        return ufl.as_vector([f, F, f_A, ufl.diff(f_A, A), f_c, ufl.diff(f_c, c), ufl.diff(f_A, c)])

    def evaluate(
        self, A: float, c: float = 0.0, *, K: float = 0.0, A0: float = 1.0, gamma0: float = 0.0, kappa0: float = 0.0
    ) -> dict[str, float]:
        """All :data:`QUANTITIES` at one (A, c); K and A0 are ignored without the area term."""
        if not A > 0.0:
            raise StabilityError(f"cell area A = {A!r} must be > 0")
        values = {"K": K, "A0": A0, "gamma0": gamma0, "kappa0": kappa0}
        out = self._expr(A=float(A), c=float(c), **{k: float(values[k]) for k in self.coefficients})
        return dict(zip(QUANTITIES, (float(v) for v in out), strict=True))

    def along(self, A: Sequence[float] | float, c: Sequence[float] | float, **coeffs: float) -> dict[str, np.ndarray]:
        """:meth:`evaluate` along arrays of A and c (broadcast against each other)."""
        AA, cc = np.broadcast_arrays(np.asarray(A, dtype=float), np.asarray(c, dtype=float))
        rows = [self.evaluate(a, x, **coeffs) for a, x in zip(AA.ravel(), cc.ravel(), strict=True)]
        return {q: np.array([r[q] for r in rows]).reshape(AA.shape) for q in QUANTITIES}

    def contributions(
        self,
        quantity: str,
        A: float,
        c: float,
        *,
        K: float = 0.0,
        A0: float = 1.0,
        gamma0: float = 0.0,
        kappa0: float = 0.0,
    ) -> dict[str, float]:
        """``quantity`` split into the area (K), line-tension (gamma0) and contractility (kappa0) terms.

        Each term is evaluated with the other coefficients set to zero (Eq. 5 is a sum of the three).
        """
        terms = {"gamma0": {"gamma0": gamma0}, "kappa0": {"kappa0": kappa0}}
        if self.area_term:
            terms = {"K": {"K": K, "A0": A0}, **terms}
        return {name: self.evaluate(A, c, **kw)[quantity] for name, kw in terms.items()}


# --- numerical thresholds ------------------------------------------------------------------------


def _gamma0_root(land: EnergyLandscape, quantity: str, A: float, c: float, coeffs: Mapping[str, float]) -> float:
    """The gamma0 at which ``quantity`` vanishes, the other coefficients fixed.

    Eq. 5 is affine in gamma0, so two evaluations give the root; a third checks the affinity (a user
    energy that is not affine in gamma0 is refused rather than mis-handled). inf: no root.
    """
    kw = {k: v for k, v in coeffs.items() if k != "gamma0"}
    q0 = land.evaluate(A, c, gamma0=0.0, **kw)[quantity]
    q1 = land.evaluate(A, c, gamma0=1.0, **kw)[quantity]
    slope = q1 - q0
    scale = max(abs(q0), abs(q1), 1e-300)
    if abs(slope) <= 1e-13 * scale:
        return math.inf
    root = -q0 / slope
    q_root = land.evaluate(A, c, gamma0=root, **kw)[quantity]
    if abs(q_root) > 1e-8 * (abs(q0) + abs(slope) * (1.0 + abs(root))):
        raise StabilityError(
            f"energy {land.name!r}: {quantity} is not affine in gamma0 "
            "(Eq. 5 form expected); cannot locate the threshold"
        )
    return root


def area_threshold(land: EnergyLandscape, A: float, c: float = 0.0, *, K: float, kappa0: float = 0.0) -> float:
    """gamma0 at which d^2 f / dA^2 (A, c) = 0 (numerical): the area is stable below it (K > 0)."""
    if not land.area_term:
        raise StabilityError("area stability needs the area term (compressible model, K > 0)")
    return _gamma0_root(land, "f_AA", A, c, {"K": K, "A0": 1.0, "kappa0": kappa0})


def shape_threshold(land: EnergyLandscape, A: float, *, kappa0: float) -> float:
    """gamma0 at which d^2 f / dc^2 (A, c = 0) = 0 (numerical): c = 0 is stable above it."""
    return _gamma0_root(land, "f_cc", A, 0.0, {"K": 0.0, "A0": 1.0, "kappa0": kappa0})


def reduced(A: float, K: float, gamma0: float = 0.0, kappa0: float = 0.0) -> tuple[float, float]:
    """(gamma0_bar, kappa0_bar) = (gamma0 / (K A^{3/2}), kappa0 / (K A)) (Fig. 2e, with the cell area A)."""
    if not K > 0.0:
        return (math.copysign(math.inf, gamma0) if gamma0 else 0.0, math.inf if kappa0 else 0.0)
    return gamma0 / (K * A**1.5), kappa0 / (K * A)


# --- closed forms (derived in docs/stability.md) -------------------------------------------------


def perimeter_factor(c: np.ndarray | float, energy: str = "isotropic", hexagon_factor: bool = False) -> np.ndarray:
    """l(c) = L / sqrt(A) of an ellipse of anisotropy c (closed forms).

    isotropic: 2 sqrt(pi cosh c); euler2: 2 c_h sqrt(pi cosh c) (1 - tanh^2 c / 16) (h = tanh c);
    exact: 4 e^{|c|/2} E(1 - e^{-2|c|}) / sqrt(pi) (semi-axes sqrt(A/pi) e^{+-c/2}, E the complete
    elliptic integral of the second kind, parameter m).
    """
    c = np.abs(np.asarray(c, dtype=float))
    if energy == "isotropic":
        return 2.0 * np.sqrt(math.pi * np.cosh(c))
    if energy == "euler2":
        ch = HEXAGON_FACTOR if hexagon_factor else 1.0
        return 2.0 * ch * np.sqrt(math.pi * np.cosh(c)) * (1.0 - np.tanh(c) ** 2 / 16.0)
    if energy == "exact":
        return 4.0 * np.exp(c / 2.0) * scipy.special.ellipe(-np.expm1(-2.0 * c)) / math.sqrt(math.pi)
    raise StabilityError(f"no closed-form perimeter for energy {energy!r} (one of {CLOSED_FORM_ENERGIES})")


def area_threshold_closed(
    c: np.ndarray | float = 0.0, energy: str = "isotropic", hexagon_factor: bool = False
) -> np.ndarray:
    """Area stability: gamma0_bar < 8 / l(c) (isotropic: 4 / sqrt(pi cosh c))."""
    return 8.0 / perimeter_factor(c, energy, hexagon_factor)


def area_threshold_printed(c: np.ndarray | float = 0.0) -> np.ndarray:
    """The paper's printed condition gamma0_bar < 4 / (sqrt(pi) cosh c) (Eq. A11): right at c = 0 only."""
    return 4.0 / (math.sqrt(math.pi) * np.cosh(np.asarray(c, dtype=float)))


def shape_threshold_closed(
    kappa0_bar: np.ndarray | float, energy: str = "isotropic", hexagon_factor: bool = False
) -> np.ndarray:
    """Shape stability: gamma0_bar > -2 l(0) kappa0_bar = -4 sqrt(pi) kappa0_bar (times c_h with the factor)."""
    return -2.0 * perimeter_factor(0.0, energy, hexagon_factor) * np.asarray(kappa0_bar, dtype=float)


def elongation_closed(
    gamma0_bar: float, kappa0_bar: float, energy: str = "isotropic", hexagon_factor: bool = False
) -> float:
    """Ground-state anisotropy c* >= 0 at fixed A: 0, or the root of l(c*) = -gamma0_bar / (2 kappa0_bar).

    isotropic: cosh c* = (gamma0_bar / (4 sqrt(pi) kappa0_bar))^2. inf when kappa0 = 0 < -gamma0.
    """
    l0 = float(perimeter_factor(0.0, energy, hexagon_factor))
    if kappa0_bar <= 0.0:
        return math.inf if gamma0_bar < 0.0 else 0.0
    target = -gamma0_bar / (2.0 * kappa0_bar)
    if target <= l0:
        return 0.0
    if energy == "isotropic":
        return math.acosh((target / l0) ** 2)
    hi = 1.0
    while float(perimeter_factor(hi, energy, hexagon_factor)) < target:
        hi *= 2.0
    return scipy.optimize.brentq(
        lambda x: float(perimeter_factor(x, energy, hexagon_factor)) - target, 0.0, hi, xtol=1e-14
    )


def regime_closed(gamma0_bar: float, kappa0_bar: float, energy: str = "isotropic", hexagon_factor: bool = False) -> str:
    """Ground-state regime from the closed forms (area stability evaluated at the ground state c*)."""
    c_star = elongation_closed(gamma0_bar, kappa0_bar, energy, hexagon_factor)
    c_area = 0.0 if math.isinf(c_star) else c_star
    if gamma0_bar > float(area_threshold_closed(c_area, energy, hexagon_factor)) and not math.isinf(c_star):
        return "area-unstable"
    return "elongated" if c_star > 0.0 else "homogeneous"


# --- ground state from the energy itself ---------------------------------------------------------


@dataclass(frozen=True)
class GroundState:
    """Minimum of F(c) at fixed A (numerical), and the curvatures that decide its stability."""

    regime: str
    c_star: float  # >= 0; inf if F decreases up to C_MAX
    F_star: float
    f_AA: float  # d^2 f / dA^2 at (A, c*) (nan without the area term)
    f_cc0: float  # d^2 f / dc^2 at (A, 0)


def ground_state(
    land: EnergyLandscape,
    A: float,
    *,
    K: float = 0.0,
    A0: float = 1.0,
    gamma0: float = 0.0,
    kappa0: float = 0.0,
    c_max: float = C_MAX,
    n_scan: int = 49,
) -> GroundState:
    """Minimise F(A, c) over c in [0, c_max] (scan, then bounded Brent), then test the area at c*."""
    kw = {"K": K, "A0": A0, "gamma0": gamma0, "kappa0": kappa0}
    cs = np.linspace(0.0, c_max, n_scan)
    Fs = np.array([land.evaluate(A, x, **kw)["F"] for x in cs])
    i = int(np.argmin(Fs))
    at0 = land.evaluate(A, 0.0, **kw)
    if i == n_scan - 1:
        c_star, F_star = math.inf, float(Fs[-1])
    else:
        lo, hi = float(cs[max(i - 1, 0)]), float(cs[i + 1])
        slope = lambda x: land.evaluate(A, x, **kw)["f_c"]  # noqa: E731  (df/dc = A dF/dc at fixed A)
        if lo > 0.0 and slope(lo) < 0.0 < slope(hi):
            c_star = scipy.optimize.brentq(slope, lo, hi, xtol=1e-14)
        else:  # minimum at or next to c = 0: F is even and flat there, use the bounded minimiser
            c_star = float(
                scipy.optimize.minimize_scalar(
                    lambda x: land.evaluate(A, x, **kw)["F"],
                    bounds=(lo, hi),
                    method="bounded",
                    options={"xatol": 1e-10},
                ).x
            )
        F_star = land.evaluate(A, c_star, **kw)["F"]
        if F_star > Fs[i]:
            c_star, F_star = float(cs[i]), float(Fs[i])
        if at0["f_cc"] >= 0.0 and F_star >= at0["F"] - 1e-14 * max(1.0, abs(at0["F"])):
            c_star, F_star = 0.0, at0["F"]
    c_area = 0.0 if math.isinf(c_star) else c_star
    f_AA = land.evaluate(A, c_area, **kw)["f_AA"] if land.area_term else math.nan
    if land.area_term and f_AA < 0.0 and not math.isinf(c_star):
        regime = "area-unstable"
    elif c_star > 0.0 or at0["f_cc"] < 0.0:
        regime = "elongated"
    else:
        regime = "homogeneous"
    return GroundState(regime, c_star, F_star, f_AA, at0["f_cc"])


def phase_diagram(
    gamma0_bar: Sequence[float], kappa0_bar: Sequence[float], land: EnergyLandscape | None = None, n_scan: int = 49
) -> np.ndarray:
    """Regime codes (index into :data:`REGIMES`) on the grid [kappa0_bar, gamma0_bar] (numerical).

    Evaluated at K = A = A0 = 1, so gamma0 = gamma0_bar and kappa0 = kappa0_bar: the regimes depend on
    the reduced parameters only (f / (K A^2) and its curvatures are functions of them; A0 enters f
    linearly in A and not at all in c).
    """
    land = land or EnergyLandscape("isotropic")
    if not land.area_term:
        raise StabilityError("the phase diagram needs the area term (compressible energy)")
    g = np.asarray(gamma0_bar, dtype=float)
    k = np.asarray(kappa0_bar, dtype=float)
    codes = np.empty((k.size, g.size), dtype=int)
    for i, kb in enumerate(k):
        for j, gb in enumerate(g):
            gs = ground_state(land, 1.0, K=1.0, A0=1.0, gamma0=float(gb), kappa0=float(kb), n_scan=n_scan)
            codes[i, j] = REGIMES.index(gs.regime)
    return codes


# --- stability of a scene's parameters -----------------------------------------------------------


@dataclass(frozen=True)
class Margin:
    """Distance of a parameter set to one threshold.

    ``curvature`` is the second derivative that must be positive (d^2 f/dA^2, or d^2 f/dc^2 at c = 0);
    ``relative`` is that curvature divided by the sum of the absolute values of its contributions
    (area, line-tension and contractility terms): in [-1, 1], 0 at the threshold, 1 when no term
    destabilises. For one destabilising term it is (1 - x) / (1 + x) with x = gamma0 / gamma0_crit, so
    |relative| < 0.1 means 0.82 < gamma0 / gamma0_crit < 1.22 ("near").
    """

    name: str
    condition: str
    applicable: bool
    gamma0_crit: float = math.nan  # numerical (ufl.diff)
    gamma0_crit_closed: float | None = None
    curvature: float = math.nan
    relative: float = math.nan
    note: str = ""

    @property
    def stable(self) -> bool:
        return self.applicable and self.curvature > 0.0

    def near(self, tol: float = NEAR_DEFAULT) -> bool:
        return self.applicable and abs(self.relative) < tol


def _relative(total: float, parts: Mapping[str, float]) -> float:
    denom = sum(abs(v) for v in parts.values())
    return total / denom if denom > 0.0 else 0.0


@dataclass
class StabilityReport:
    """Where a scene's [model] parameters sit in the phase diagram (Fig. 2e) and how far from its lines."""

    energy: str
    incompressible: bool
    A: float
    K: float
    A0: float
    gamma0: float
    kappa0: float
    gamma0_bar: float
    kappa0_bar: float
    regime: str
    c_star: float
    area: Margin
    shape: Margin
    near_tol: float = NEAR_DEFAULT
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        d = {
            k: getattr(self, k)
            for k in (
                "energy",
                "incompressible",
                "A",
                "K",
                "A0",
                "gamma0",
                "kappa0",
                "gamma0_bar",
                "kappa0_bar",
                "regime",
                "c_star",
                "near_tol",
                "warnings",
            )
        }
        for m in (self.area, self.shape):
            d[m.name] = {
                "condition": m.condition,
                "applicable": m.applicable,
                "stable": m.stable if m.applicable else None,
                "near": m.near(self.near_tol),
                "gamma0_crit": m.gamma0_crit,
                "gamma0_crit_closed": m.gamma0_crit_closed,
                "curvature": m.curvature,
                "relative_margin": m.relative,
                "note": m.note,
            }
        return d


def _number(model: Mapping[str, Any], key: str) -> float:
    v = model[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise StabilityError(f"model.{key} = {v!r}: the stability analysis needs a number")
    return float(v)


def analyse(model: Mapping[str, Any], near: float = NEAR_DEFAULT) -> StabilityReport:
    """Stability of the uniform isotropic state M = M0 I of a scene's [model] table (A = pi M0).

    In the incompressible model K is inert (the area term is a pressure), so only the shape threshold
    applies; in the compressible one both do. Thresholds are computed numerically (ufl.diff) and, for
    the named energies, also from the closed forms.
    """
    energy = model.get("energy", "isotropic")
    hexagon = bool(model.get("hexagon_factor", False))
    incompressible = bool(model.get("incompressible", True))
    A = math.pi * _number(model, "M0")
    K, A0, g, k = (_number(model, n) for n in ("K", "A0", "gamma0", "kappa0"))
    area_term = not incompressible
    try:
        land = EnergyLandscape(energy, hexagon, area_term=area_term)
    except ValueError as e:
        raise StabilityError(str(e)) from None
    closed = isinstance(energy, str) and energy in CLOSED_FORM_ENERGIES
    coeffs = {"K": K if area_term else 0.0, "A0": A0, "gamma0": g, "kappa0": k}
    gs = ground_state(land, A, K=coeffs["K"], A0=A0, gamma0=g, kappa0=k)
    at0 = land.evaluate(A, 0.0, **coeffs)

    scale = K * A**1.5 if K > 0.0 else math.nan
    if area_term:
        g_area = area_threshold(land, A, 0.0, K=K, kappa0=k)
        area = Margin(
            "area",
            "d2f/dA2 > 0 at c = 0",
            True,
            g_area,
            float(area_threshold_closed(0.0, energy, hexagon)) * scale if closed and K > 0.0 else None,
            at0["f_AA"],
            _relative(at0["f_AA"], land.contributions("f_AA", A, 0.0, **coeffs)),
        )
    else:
        area = Margin(
            "area",
            "d2f/dA2 > 0 at c = 0",
            False,
            note="not applicable: incompressible model (K inert, the area is held by the pressure p)",
        )
    g_shape = shape_threshold(land, A, kappa0=k)
    shape_closed = None
    if closed:
        shape_closed = float(shape_threshold_closed(1.0, energy, hexagon)) * k * math.sqrt(A)
    shape = Margin(
        "shape",
        "d2f/dc2 > 0 at c = 0",
        True,
        g_shape,
        shape_closed,
        at0["f_cc"],
        _relative(at0["f_cc"], land.contributions("f_cc", A, 0.0, **coeffs)),
    )
    gb, kb = reduced(A, K, g, k)
    rep = StabilityReport(land.name, incompressible, A, K, A0, g, k, gb, kb, gs.regime, gs.c_star, area, shape, near)
    for m in (area, shape):
        if m.near(near):
            rep.warnings.append(
                f"near the {m.name} threshold: relative margin {m.relative:+.3f} "
                f"(|margin| < {near:g}); gamma0 = {g:.6g}, threshold gamma0 = {m.gamma0_crit:.6g}"
            )
    if math.isinf(gs.c_star):
        rep.warnings.append(f"no elongated minimum up to c = {C_MAX:g}: F(c) keeps decreasing (kappa0 = {k:g})")
    return rep
