"""Model parameters: names, meaning, defaults and the physical constraints they must satisfy.

Defaults are the paper's Fig. 3 values in the reduced units used throughout epimech:
the cell area is 1 (M0 = 1/pi), the stress unit makes Gamma(0) = gamma0 / (2 sqrt(M0)) + 2 pi kappa0
= 0.1 + 0.4 = 0.5, and eta1 = 1 so that the rearrangement time tau_r = eta1 / (2 Gamma(0)) = 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from epimech.errors import EpimechError
from epimech.physics.tensors import Expr


class ParameterError(EpimechError, ValueError):
    """A parameter value that is not physical or not understood; the message names it."""


@dataclass(frozen=True)
class Parameter:
    name: str
    default: float
    doc: str
    check: Callable[[float], bool] | None = None
    requirement: str = ""


def _nonneg(x: float) -> bool:
    return x >= 0.0


def _pos(x: float) -> bool:
    return x > 0.0


def _pos_or_inf(x: float) -> bool:
    return x > 0.0  # math.inf allowed: removes the term


def _finite(x: float) -> bool:
    return math.isfinite(x)


M0_DEFAULT = 1.0 / math.pi

#: Every scalar coefficient of the model (paper Eqs. 3, 5, 15, 16, 22, 23), in the order of the docs.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("K", 10.0, "area elasticity modulus K (Eq. 3); compressible model only", _nonneg, ">= 0"),
    Parameter("A0", 1.0, "preferred cell area A0 (Eq. 3)", _pos, "> 0"),
    Parameter(
        "gamma0",
        0.2 * math.sqrt(M0_DEFAULT),
        "junction line tension gamma0 (Eq. 3); may be negative",
        _finite,
        "finite",
    ),
    Parameter("kappa0", 0.4 / (2.0 * math.pi), "perimeter contractility kappa0 (Eq. 3)", _nonneg, ">= 0"),
    Parameter("M0", M0_DEFAULT, "initial isotropic shape M = M0 I (cell area pi M0)", _pos, "> 0"),
    Parameter("eta", 5.0, "shear viscosity eta (Eq. 15)", _nonneg, ">= 0 (Onsager)"),
    Parameter("eta_bulk", 0.0, "bulk viscosity eta' (Eq. 15); compressible model only", _nonneg, ">= 0 (Onsager)"),
    Parameter("mu", 0.0, "anisotropic viscosity mu (Eq. 15)", _finite, "finite"),
    Parameter("mu1", 0.0, "anisotropic viscosity mu' (Eq. 15)", _finite, "finite"),
    Parameter("mu2", 0.0, "anisotropic viscosity mu'' (Eq. 15)", _finite, "finite"),
    Parameter("nu1", 0.1, "flow-rearrangement coupling nu1 (Eqs. 15-16)", _finite, "finite"),
    Parameter("nu2", 0.0, "flow-rearrangement coupling nu2 (Eqs. 15-16)", _finite, "finite"),
    Parameter("nu3", 0.0, "flow-rearrangement coupling nu3 (Eqs. 15-16)", _finite, "finite"),
    Parameter(
        "eta1", 1.0, "rearrangement viscosity eta1 (Eq. 16); inf removes the term", _pos_or_inf, "> 0 (inf allowed)"
    ),
    Parameter(
        "eta2",
        math.inf,
        "rearrangement viscosity eta2 (Eq. 16); inf removes the term",
        lambda x: x != 0.0,
        "non-zero (inf allowed)",
    ),
    Parameter("zeta1", 0.0, "isotropic active stress zeta1 (Eq. 15)", _finite, "finite"),
    Parameter("zeta2", 0.0, "shape-aligned active stress zeta2 (Eq. 15)", _finite, "finite"),
    Parameter("beta2", 0.0, "shape-aligned active rearrangement beta2 (Eq. 16)", _finite, "finite"),
    Parameter("zetaQ", 0.0, "signal-oriented active stress zetaQ (Eq. 22)", _finite, "finite"),
    Parameter("betaQ", 0.0, "signal-oriented active rearrangement betaQ (Eq. 23)", _finite, "finite"),
    Parameter(
        "xi", 0.0, "substrate friction xi: external force f_ex = -xi v in the force balance (Eq. 17)", _nonneg, ">= 0"
    ),
    Parameter("dmu", 0.0, "chemical potential difference Delta mu driving all active terms", _finite, "finite"),
)

PARAMETER_NAMES: tuple[str, ...] = tuple(p.name for p in PARAMETERS)
DEFAULTS: dict[str, float] = {p.name: p.default for p in PARAMETERS}
PARAMETER_BY_NAME: dict[str, Parameter] = {p.name: p for p in PARAMETERS}

#: Viscosities that enter through their inverse: inf (or absent) removes the term.
INVERSE_COEFFICIENTS = ("eta1", "eta2")

#: Active coefficients; each term is (coefficient * dmu).
ACTIVE_COEFFICIENTS = ("zeta1", "zeta2", "beta2", "zetaQ", "betaQ")


#: Coefficients that Onsager reciprocity makes equal. chi^ss (SI Eq. B11) couples sigma_p to D, a
#: flux to its own force, so chi^ss_ijkl = chi^ss_klij (main text below Eqs. 12-13); its terms
#: mu' M'_ij delta_kl and mu'' M'_lk delta_ij are each other's transposes, so mu' = mu''.
RECIPROCAL_PAIRS: tuple[tuple[str, str], ...] = (("mu1", "mu2"),)


def check_reciprocity(values: Mapping[str, Any], where: str = "model") -> None:
    """Each pair of :data:`RECIPROCAL_PAIRS` has one value (numbers equal, or the same expression or
    region table); a :class:`ParameterError` naming both keys and the reason otherwise."""
    for a, b in RECIPROCAL_PAIRS:
        va, vb = values[a], values[b]
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (va, vb))
        if (float(va) == float(vb)) if numbers else (va == vb):
            continue
        raise ParameterError(
            f"'{where}.{a}' = {va!r} != '{where}.{b}' = {vb!r}: Onsager reciprocity of chi^ss "
            f"(chi^ss_ijkl = chi^ss_klij, SI Eq. B11) needs mu' = mu'' (docs/model.md); set both to one value"
        )


def check_parameter(name: str, value: Any, where: str = "model") -> float:
    """Return ``value`` as float, or raise :class:`ParameterError` naming ``where.name``."""
    if name not in PARAMETER_BY_NAME:
        raise ParameterError(f"unknown parameter '{where}.{name}'")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"'{where}.{name}' must be a number, got {value!r}")
    try:
        x = float(value)
    except OverflowError:
        raise ParameterError(f"'{where}.{name}' = {value}: too large for a floating-point number") from None
    if math.isnan(x):
        raise ParameterError(f"'{where}.{name}' is NaN")
    if math.isinf(x) and name not in INVERSE_COEFFICIENTS:
        raise ParameterError(f"'{where}.{name}' = {x!r}: must be finite (inf is a value of eta1 and eta2 only)")
    p = PARAMETER_BY_NAME[name]
    if p.check is not None and not p.check(x):
        raise ParameterError(f"'{where}.{name}' = {x!r} is not physical: {p.doc} must be {p.requirement}")
    return x


def is_active(name: str, value: float) -> bool:
    """Whether a scalar coefficient contributes a term (0, or inf for inverse viscosities, does not)."""
    if name in INVERSE_COEFFICIENTS:
        return math.isfinite(value)
    return value != 0.0


def junction_strength(c: float, p: Mapping[str, float]) -> float:
    """Gamma(c) = gamma0 / (2 sqrt(M0 cosh c)) + 2 pi kappa0 (Eq. 18 as derived; printed ambiguously).

    sigma_e' = Gamma(c) sinh(c) Theta for the isotropic energy (Eq. 8 with M = M0 e^{c Theta}).
    """
    return p["gamma0"] / (2.0 * math.sqrt(p["M0"] * math.cosh(c))) + 2.0 * math.pi * p["kappa0"]


def relaxation_time(p: Mapping[str, float]) -> float:
    """tau_r = eta1 / (2 Gamma(0)) (Eq. 21: Eq. 18 linearised about c = 0)."""
    return p["eta1"] / (2.0 * junction_strength(0.0, p))


#: (coefficient, partner): a term with the coefficient also needs the partner (Eqs. 3, 15-16, 22-23).
PARTNERS: tuple[tuple[str, str], ...] = (
    ("K", "A0"),
    *((a, "dmu") for a in ACTIVE_COEFFICIENTS),
    ("zetaQ", "Q"),
    ("betaQ", "Q"),
)


@dataclass(frozen=True, kw_only=True)
class Coefficients:
    """The UFL coefficients of the model's terms: None is a term that is not assembled.

    One field per parameter of :data:`PARAMETERS` except M0 (an initial condition), plus the signal
    tensor Q (Eqs. 22-23). Which terms are active is decided in one place,
    :func:`epimech.physics.model.coefficients`; a coefficient whose term needs a partner it did not
    get (K without A0, an active coefficient without dmu, zetaQ/betaQ without Q) is an error.
    """

    K: Expr | None = None
    A0: Expr | None = None
    gamma0: Expr | None = None
    kappa0: Expr | None = None
    eta: Expr | None = None
    eta_bulk: Expr | None = None
    mu: Expr | None = None
    mu1: Expr | None = None
    mu2: Expr | None = None
    nu1: Expr | None = None
    nu2: Expr | None = None
    nu3: Expr | None = None
    eta1: Expr | None = None
    eta2: Expr | None = None
    zeta1: Expr | None = None
    zeta2: Expr | None = None
    beta2: Expr | None = None
    zetaQ: Expr | None = None
    betaQ: Expr | None = None
    xi: Expr | None = None
    dmu: Expr | None = None
    Q: Expr | None = None

    def __post_init__(self) -> None:
        for name, partner in PARTNERS:
            if getattr(self, name) is not None and getattr(self, partner) is None:
                raise ParameterError(
                    f"coefficient '{name}' is given but its term also needs '{partner}', "
                    f"which is absent (a term is never dropped silently)"
                )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Expr]) -> Coefficients:
        """From name -> UFL scalar (e.g. symbols of a pointwise evaluation); unknown names are an error."""
        unknown = sorted(set(values) - set(COEFFICIENT_NAMES) - {"Q"})
        if unknown:
            raise ParameterError(f"unknown model coefficient(s): {unknown}")
        return cls(**values)

    def names(self) -> tuple[str, ...]:
        """The coefficients that are set (their terms are assembled), in the order of PARAMETERS."""
        return tuple(n for n in COEFFICIENT_NAMES if getattr(self, n) is not None)

    def active(self, name: str) -> Expr | None:
        """coefficient * dmu of an active term (Eqs. 15-16, 22-23), None where the term is absent."""
        a = getattr(self, name)
        return None if a is None else a * self.dmu

    # -- read-only mapping access (name -> coefficient of a set term), e.g. for user energies --------
    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and getattr(self, name, None) is not None

    def __getitem__(self, name: str) -> Expr:
        value = getattr(self, name, None) if isinstance(name, str) else None
        if value is None:
            raise KeyError(name)
        return value

    def get(self, name: str, default: Expr | None = None) -> Expr | None:
        value = getattr(self, name, None)
        return default if value is None else value


#: The coefficient fields of :class:`Coefficients` (the parameters without M0).
COEFFICIENT_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Coefficients) if f.name != "Q")


def as_coefficients(c: Coefficients | Mapping[str, Expr]) -> Coefficients:
    """``c`` as :class:`Coefficients` (a mapping name -> UFL scalar is converted)."""
    return c if isinstance(c, Coefficients) else Coefficients.from_mapping(c)
