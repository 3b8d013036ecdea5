"""Profile likelihood: which fitted parameters the data determine (Raue et al. 2009).

The profile of parameter k is chi2_PL(v) = min over the other parameters of chi2(x) with x_k = v
(the weights fixed at the best fit's). From the best value it is followed to each bound on a
grid of steps of its standard error (0.5, 1, ..., 6 SE, where the quadratic approximation puts
Delta chi2 = 1, 4, ..., 36) and of fractions of the way to the bound (geometric where the best value
and the bound are > 0 and a factor > 3 apart), warm-starting each point from the previous one. With the threshold
Delta = chi2_1(0.95) = 3.84:

- ``identifiable`` is false when chi2_PL - chi2_min stays below Delta over the whole range between
  the bounds (a flat profile: e.g. gamma0 and eta1 separately from a passive relaxation, where
  only tau_r = eta1 / (2 Gamma(0)) enters), or reaches it only where another parameter has been
  pushed onto one of its bounds (that rise is the bound's doing, not the data's: with gamma0 in
  [a, b], eta1's profile rises where gamma0 can no longer keep tau_r);
- ``interval`` is the 95 % profile-likelihood confidence interval, its end None on a side where the
  profile does not reach Delta before the bound, or reaches it only so (not identifiable on that
  side).

A parameter without a finite standard error (:func:`epimech.experiments.fit.uncertainty`: the
Jacobian's rank) is reported not identifiable whatever its profile
(:func:`epimech.experiments.fit_report.identifiability`); its profile has no standard-error steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import chi2 as chi2_distribution

from epimech.experiments.fit import FitResult, Residuals, RunEvaluator, solve
from epimech.experiments.fit_file import FitSpec

#: Delta chi2 of a 95 % confidence interval of one parameter.
THRESHOLD = float(chi2_distribution.ppf(0.95, 1))

#: Where the profile is evaluated on each side: steps in standard errors, and fractions of the way
#: from the best value to the bound (the bound itself included).
SE_STEPS = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
FRACTIONS = (0.25, 0.5, 0.75, 1.0)

#: A side of the profile stops once Delta chi2 exceeds this many thresholds (the interval is found).
STOP_FACTOR = 4.0


@dataclass
class Profile:
    """Profile of one parameter: values, Delta chi2 there, the 95 % interval and the verdict."""

    key: str
    values: np.ndarray
    delta_chi2: np.ndarray
    pinned: np.ndarray  # bool: another parameter pushed onto one of its bounds there
    interval: tuple[float | None, float | None]
    identifiable: bool

    @property
    def verdict(self) -> str:
        if self.identifiable:
            return "identifiable"
        if np.max(self.delta_chi2) < THRESHOLD:
            return "not identifiable: flat profile"
        return "not identifiable: rises only where another parameter is at a bound"

    def to_dict(self) -> dict[str, Any]:
        return {
            "values": self.values.tolist(),
            "delta_chi2": self.delta_chi2.tolist(),
            "other_at_bound": self.pinned.tolist(),
            "threshold": THRESHOLD,
            "interval": list(self.interval),
            "identifiable": self.identifiable,
            "verdict": self.verdict,
        }


def side_values(best: float, bound: float, se: float) -> list[float]:
    """The profile's points from ``best`` (excluded) towards ``bound`` (included), nearest first."""
    if best == bound:
        return []
    if best > 0 and bound > 0 and max(best, bound) / min(best, bound) > 3.0:
        far = [best * (bound / best) ** f for f in FRACTIONS[:-1]]
    else:
        far = [best + f * (bound - best) for f in FRACTIONS[:-1]]
    far.append(bound)  # exactly: the profile reaches the bound
    sign = 1.0 if bound > best else -1.0
    near = [best + sign * m * se for m in SE_STEPS] if np.isfinite(se) and se > 0 else []
    points = sorted({v for v in [*near, *far] if sign * (bound - v) >= 0}, key=lambda v: abs(v - best))
    gap = 1e-4 * abs(bound - best)  # a step point on top of a fraction point adds nothing
    return [v for i, v in enumerate(points) if i + 1 == len(points) or abs(points[i + 1] - v) > gap]


def _crossing(values: list[float], delta: list[float], pinned: list[bool], best: float) -> float | None:
    """Where Delta chi2 first reaches the threshold going out from the best value (linear between
    points); None if it does not, or does where another parameter was pushed onto a bound."""
    v0, d0 = best, 0.0
    for v, d, p in zip(values, delta, pinned, strict=True):
        if d >= THRESHOLD:
            if p:
                return None
            return v0 + (THRESHOLD - d0) / (d - d0) * (v - v0) if d > d0 else v
        v0, d0 = v, d
    return None


def _on_bound(z: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    tol = 1e-6 * (ub - lb)
    return (z - lb <= tol) | (ub - z <= tol)


def profile(spec: FitSpec, ev: RunEvaluator, best: FitResult, k: int) -> Profile:
    """The profile of parameter ``k`` about the best fit ``best``."""
    p = spec.parameters[k]
    free = [i for i in range(len(spec.parameters)) if i != k]
    lb = np.array([spec.parameters[i].min for i in free])
    ub = np.array([spec.parameters[i].max for i in free])
    xb = best.x[k]
    sides: list[tuple[list[float], list[float], list[bool]]] = []
    at_best = _on_bound(best.x[free], lb, ub)
    for bound in (p.min, p.max):
        values, delta, pinned = [], [], []
        z = best.x[free]
        for v in side_values(xb, bound, float(best.standard_errors[k])):
            x = best.x.copy()
            x[k] = v
            res = Residuals(ev, best.weights.sigma, free, x)
            if free:
                z = solve(res, z, lb, ub, max_nfev=30, tol=1e-8).x
            r = res(z)
            values.append(v)
            delta.append(float(r @ r) - best.chi2)
            pinned.append(bool(np.any(_on_bound(z, lb, ub) & ~at_best)))
            if delta[-1] > STOP_FACTOR * THRESHOLD:
                break
        sides.append((values, delta, pinned))
    (lo_v, lo_d, lo_p), (hi_v, hi_d, hi_p) = sides
    all_v = np.array([*reversed(lo_v), xb, *hi_v])
    all_d = np.array([*reversed(lo_d), 0.0, *hi_d])
    all_p = np.array([*reversed(lo_p), False, *hi_p])
    lo, hi = _crossing(lo_v, lo_d, lo_p, xb), _crossing(hi_v, hi_d, hi_p, xb)
    crossed = [d >= THRESHOLD and not q for d, q in zip([*lo_d, *hi_d], [*lo_p, *hi_p], strict=True)]
    return Profile(p.key, all_v, all_d, all_p, (lo, hi), any(crossed))


def profiles(spec: FitSpec, ev: RunEvaluator, best: FitResult) -> dict[str, Profile]:
    return {p.key: profile(spec, ev, best, k) for k, p in enumerate(spec.parameters)}
