"""Onsager force-flux relations: dissipative stress and rearrangement rate (paper Eqs. 15-16, 24-25).

Fluxes (sigma_p, D_r) are linear in the forces (D, sigma_e') with coefficients that depend on M'
(Eqs. 13-16); active terms are proportional to Delta mu (Eqs. 15-16 for zeta1, zeta2, beta2;
Eqs. 24-25 for the signal tensor Q with zetaQ, betaQ).

``c`` maps coefficient names to UFL scalars; a name that is absent is a term that is not
assembled (see :mod:`epimech.discretisation.coefficients`). Inverse viscosities enter as ``1/eta1``, ``1/eta2``.
``c['Q']`` is the signal tensor where a Q-term is active.
"""

from __future__ import annotations

from collections.abc import Iterable

import ufl

from epimech.physics.energy import Coeffs
from epimech.physics.tensors import I2, Expr, anticommutator, ddot, dev, tr


def _sum(terms: Iterable[Expr]) -> Expr:
    total: Expr = ufl.zero(2, 2)
    for t in terms:
        total = total + t
    return total


def _active(c: Coeffs, name: str) -> Expr | None:
    """coefficient * dmu, or None where either is absent."""
    if c.get(name) is None or c.get("dmu") is None:
        return None
    return c[name] * c["dmu"]


def dissipative_stress(D: Expr, M: Expr, sigma_e: Expr, c: Coeffs) -> Expr:
    """sigma_p (Eq. 15) with the signal-oriented active stress -zetaQ dmu Q (Eq. 24).

    sigma_p = eta D' + eta' (tr D) I + mu (D M' + M' D) + mu' (tr D) M' + mu'' tr(D M') I
              - nu1 se' - nu2 (se' M' + M' se') - nu3 (se' : M') I
              - zeta1 dmu I - zeta2 dmu M' - zetaQ dmu Q
    """
    Mp, se = dev(M), dev(sigma_e)
    t: list[Expr] = []
    g = c.get
    if g("eta") is not None:
        t.append(c["eta"] * dev(D))
    if g("eta_bulk") is not None:
        t.append(c["eta_bulk"] * tr(D) * I2)
    if g("mu") is not None:
        t.append(c["mu"] * anticommutator(D, Mp))
    if g("mu1") is not None:
        t.append(c["mu1"] * tr(D) * Mp)
    if g("mu2") is not None:
        t.append(c["mu2"] * tr(D * Mp) * I2)
    if g("nu1") is not None:
        t.append(-c["nu1"] * se)
    if g("nu2") is not None:
        t.append(-c["nu2"] * anticommutator(se, Mp))
    if g("nu3") is not None:
        t.append(-c["nu3"] * ddot(se, Mp) * I2)
    if (a := _active(c, "zeta1")) is not None:
        t.append(-a * I2)
    if (a := _active(c, "zeta2")) is not None:
        t.append(-a * Mp)
    if (a := _active(c, "zetaQ")) is not None:
        t.append(-a * c["Q"])
    return _sum(t)


def rearrangement_rate(D: Expr, M: Expr, sigma_e: Expr, c: Coeffs) -> Expr:
    """D_r (Eq. 16) with the signal-oriented active rearrangement -betaQ dmu Q (Eq. 25).

    D_r = nu1 D' + nu2 (D M' + M' D - tr(D M') I) + nu3 (tr D) M'
          + se'/eta1 + (se' M' + M' se' - tr(se' M') I)/eta2 - beta2 dmu M' - betaQ dmu Q

    Every term is traceless, so tr D_r = 0 (no division or death, Eq. S15).
    """
    Mp, se = dev(M), dev(sigma_e)
    t: list[Expr] = []
    g = c.get
    if g("nu1") is not None:
        t.append(c["nu1"] * dev(D))
    if g("nu2") is not None:
        t.append(c["nu2"] * (anticommutator(D, Mp) - tr(D * Mp) * I2))
    if g("nu3") is not None:
        t.append(c["nu3"] * tr(D) * Mp)
    if g("eta1") is not None:
        t.append(se / c["eta1"])
    if g("eta2") is not None:
        t.append((anticommutator(se, Mp) - tr(se * Mp) * I2) / c["eta2"])
    if (a := _active(c, "beta2")) is not None:
        t.append(-a * Mp)
    if (a := _active(c, "betaQ")) is not None:
        t.append(-a * c["Q"])
    return _sum(t)


def entropy_production(D: Expr, sigma_p: Expr, sigma_e: Expr, Dr: Expr) -> Expr:
    """T s_dot = sigma_p : D + sigma_e' : D_r (Eq. 12), the mechanical part of Eq. 14."""
    return ddot(sigma_p, D) + ddot(dev(sigma_e), Dr)
