"""Onsager force-flux relations: dissipative stress and rearrangement rate (paper Eqs. 15-16, 22-23).

Fluxes (sigma_p, D_r) are linear in the forces (D, sigma_e') with coefficients that depend on M'
(Eqs. 12-13, 15-16); active terms are proportional to Delta mu (Eqs. 15-16 for zeta1, zeta2, beta2;
Eqs. 22-23 for the signal tensor Q with zetaQ, betaQ).

``c`` is a :class:`epimech.physics.parameters.Coefficients`; a coefficient that is None is a term
that is not assembled (decided in :func:`epimech.physics.model.model_coefficients`). Inverse
viscosities enter as ``1/eta1``, ``1/eta2``.
"""

from __future__ import annotations

from collections.abc import Iterable

from epimech.physics.parameters import Coefficients
from epimech.physics.tensors import I2, Expr, anticommutator, ddot, dev, tr

import ufl


def _sum(terms: Iterable[Expr]) -> Expr:
    total: Expr = ufl.zero(2, 2)
    for t in terms:
        total = total + t
    return total


def dissipative_stress(D: Expr, M: Expr, sigma_e: Expr, c: Coefficients) -> Expr:
    """sigma_p (Eq. 15) with the signal-oriented active stress -zetaQ dmu Q (Eq. 22).

    sigma_p = eta D' + eta' (tr D) I + mu (D M' + M' D) + mu' (tr D) M' + mu'' tr(D M') I
              - nu1 se' - nu2 (se' M' + M' se') - nu3 (se' : M') I
              - zeta1 dmu I - zeta2 dmu M' - zetaQ dmu Q
    """
    Mp, se = dev(M), dev(sigma_e)
    terms = (
        (c.eta, lambda k: k * dev(D)),
        (c.eta_bulk, lambda k: k * tr(D) * I2),
        (c.mu, lambda k: k * anticommutator(D, Mp)),
        (c.mu1, lambda k: k * tr(D) * Mp),
        (c.mu2, lambda k: k * tr(D * Mp) * I2),
        (c.nu1, lambda k: -k * se),
        (c.nu2, lambda k: -k * anticommutator(se, Mp)),
        (c.nu3, lambda k: -k * ddot(se, Mp) * I2),
        (c.active("zeta1"), lambda a: -a * I2),
        (c.active("zeta2"), lambda a: -a * Mp),
        (c.active("zetaQ"), lambda a: -a * c.Q),
    )
    return _sum(term(k) for k, term in terms if k is not None)


def rearrangement_rate(D: Expr, M: Expr, sigma_e: Expr, c: Coefficients) -> Expr:
    """D_r (Eq. 16) with the signal-oriented active rearrangement -betaQ dmu Q (Eq. 23).

    D_r = nu1 D' + nu2 (D M' + M' D - tr(D M') I) + nu3 (tr D) M'
          + se'/eta1 + (se' M' + M' se' - tr(se' M') I)/eta2 - beta2 dmu M' - betaQ dmu Q

    Every term is traceless, so tr D_r = 0 (no division or death, Eq. B4).
    """
    Mp, se = dev(M), dev(sigma_e)
    terms = (
        (c.nu1, lambda k: k * dev(D)),
        (c.nu2, lambda k: k * (anticommutator(D, Mp) - tr(D * Mp) * I2)),
        (c.nu3, lambda k: k * tr(D) * Mp),
        (c.eta1, lambda k: se / k),
        (c.eta2, lambda k: (anticommutator(se, Mp) - tr(se * Mp) * I2) / k),
        (c.active("beta2"), lambda a: -a * Mp),
        (c.active("betaQ"), lambda a: -a * c.Q),
    )
    return _sum(term(k) for k, term in terms if k is not None)


def entropy_production(D: Expr, sigma_p: Expr, sigma_e: Expr, Dr: Expr) -> Expr:
    """T s_dot = sigma_p : D + sigma_e' : D_r (Eq. 11), the mechanical part of Eq. 14."""
    return ddot(sigma_p, D) + ddot(dev(sigma_e), Dr)
