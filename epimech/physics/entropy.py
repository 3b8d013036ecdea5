"""When the entropy production T s_dot (Eqs. 11, 14) is non-negative: the Onsager positivity conditions.

T s_dot = sigma_p : D + sigma_e' : D_r (:func:`epimech.physics.couplings.entropy_production`). Inserting the
passive fluxes (Eqs. 15-16, dmu = 0) and using, for traceless symmetric 2x2 tensors A, B,

    A B + B A = (A : B) I,    A^2 = (A : A / 2) I,

every term reduces to (derivation in docs/robustness.md; d = tr D, m = |M'| = (M' : M')^(1/2))

    T s_dot = eta D':D' + eta' d^2 + (2 mu + mu' + mu'') d (D' : M') + sigma_e':sigma_e' / eta1.

- The nu1, nu2, nu3 terms cancel between sigma_p : D and sigma_e' : D_r (Onsager reciprocity,
  chi^sr_ijkl = chi^rs_klij): they are reactive, not dissipative.
- The eta2 term of D_r is identically zero in 2D: se' M' + M' se' - tr(se' M') I = 0.
- The mu terms act only through d (D' : M'); in the incompressible model d = 0 and they do no work.

So T s_dot >= 0 for every flow and stress iff eta >= 0, eta1 > 0 and, where d can be non-zero
(compressible model), eta' >= 0 and the quadratic form in (|D'|, d) is non-negative:

    |2 mu + mu' + mu''| |M'| <= 2 sqrt(eta eta'),

which holds for every shape iff 2 mu + mu' + mu'' = 0, and otherwise only up to the anisotropy
|M'| = sqrt(2) sqrt(det M) sinh c <= m_max = 2 sqrt(eta eta') / |2 mu + mu' + mu''|.
The active terms (zeta, beta with dmu) are not sign-definite; Eq. 14 adds r dmu to balance them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from epimech.physics.parameters import ACTIVE_COEFFICIENTS


@dataclass
class OnsagerCheck:
    """Which positivity conditions hold for a parameter set."""

    violated: list[str] = field(default_factory=list)  # T s_dot < 0 is possible for some flow
    max_anisotropy: float = math.inf  # |M'| up to which T s_dot >= 0 (compressible, mu terms)
    active: bool = False  # dmu and an active coefficient: T s_dot has no sign

    @property
    def unconditional(self) -> bool:
        return not self.violated and math.isinf(self.max_anisotropy) and not self.active

    def describe(self) -> str:
        parts = list(self.violated)
        if math.isfinite(self.max_anisotropy):
            parts.append(
                f"T s_dot >= 0 only while |M'| <= 2 sqrt(eta eta') / |2 mu + mu1 + mu2| = {self.max_anisotropy:.4g}"
            )
        if self.active:
            parts.append("active terms (dmu != 0) make T s_dot sign-indefinite")
        return "; ".join(parts) if parts else "T s_dot >= 0 for every flow (Onsager conditions hold)"


def _finite_inverse(x: float) -> float:
    return 0.0 if math.isinf(x) else 1.0 / x


def onsager_check(values: Mapping[str, object], incompressible: bool) -> OnsagerCheck:
    """The positivity conditions of the passive entropy production for the parameters ``values``.

    A coefficient that is not a number (a field or an expression) is not checked here; the run's
    pointwise minimum of T s_dot still is (:class:`EntropyMonitor`).
    """
    out = OnsagerCheck()
    p = {k: float(v) for k, v in values.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    unchecked = sorted(k for k in ("eta", "eta_bulk", "eta1", "mu", "mu1", "mu2") if k in values and k not in p)
    if unchecked:
        out.violated.append(f"not checked (not numbers): {', '.join(unchecked)}")
        return out
    if p["eta"] < 0:
        out.violated.append(f"eta = {p['eta']:g} < 0")
    if not _finite_inverse(p["eta1"]) >= 0:
        out.violated.append(f"eta1 = {p['eta1']:g} < 0")
    if not incompressible:
        eb = p["eta_bulk"]
        if eb < 0:
            out.violated.append(f"eta_bulk = {eb:g} < 0")
        b = 2.0 * p["mu"] + p["mu1"] + p["mu2"]
        if b != 0.0:
            prod = max(p["eta"], 0.0) * max(eb, 0.0)
            out.max_anisotropy = 2.0 * math.sqrt(prod) / abs(b)
            if out.max_anisotropy == 0.0:
                out.violated.append(f"2 mu + mu1 + mu2 = {b:g} != 0 with eta eta_bulk = 0")
    out.active = p.get("dmu", 0.0) != 0.0 and any(p.get(a, 0.0) != 0.0 for a in ACTIVE_COEFFICIENTS)
    return out


class EntropyMonitor:
    """Warns (once) when a passive run produces T s_dot < 0 somewhere: an Onsager condition is violated."""

    def __init__(self, check: OnsagerCheck, rtol: float = 1e-10) -> None:
        self.check = check
        self.rtol = rtol
        self.warned = False

    def observe(self, t: float, minimum: float, where: Iterable[float], average: float) -> str | None:
        """The warning text for this step's pointwise minimum, or None."""
        if self.warned or self.check.active or not math.isfinite(minimum):
            return None
        if minimum >= -self.rtol * max(1.0, abs(average)):
            return None
        self.warned = True
        x = ", ".join(f"{c:.4g}" for c in where)
        return (
            f"entropy production T s_dot = {minimum:.3e} < 0 at t = {t:.6g}, x = ({x}) in a passive run: "
            f"the Onsager positivity conditions are violated ({self.check.describe()})"
        )
