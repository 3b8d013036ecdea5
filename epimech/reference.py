"""Closed-form and reduced-equation reference solutions, derived by hand in docs/model.md.

These are the independent references the tests and figure demos compare the PDE against; they
are not used by the solvers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.integrate import solve_ivp

from .parameters import junction_strength


def stretch_rate(t: float, rate: float, ratio: float) -> float:
    """d_x v_x of the stretch experiment: `rate` until L_x = ratio L0 (t = ln(ratio)/rate), then 0."""
    return rate if t < math.log(ratio) / rate else 0.0


def stretch_c(t: np.ndarray, p: Mapping[str, float], rate: float, ratio: float) -> np.ndarray:
    """c(t) of the uniform stretch-relaxation (incompressible, isotropic energy, theta = 0):

        dc/dt = 2 (1 - nu1) lambda(t) - (2 / eta1) Gamma(c) sinh c        (Eq. 23, derived)

    integrated in two pieces at the stop time so the kink is resolved exactly.
    """
    t = np.asarray(t, dtype=float)
    t_stop = math.log(ratio) / rate
    inv_eta1 = 0.0 if math.isinf(p["eta1"]) else 1.0 / p["eta1"]

    def rhs(lam: float):
        return lambda _t, y: [2.0 * (1.0 - p["nu1"]) * lam - 2.0 * inv_eta1 * junction_strength(y[0], p) * math.sinh(y[0])]

    out = np.empty_like(t)
    opts = dict(rtol=1e-12, atol=1e-13, method="DOP853", dense_output=True)
    s1 = solve_ivp(rhs(rate), (0.0, min(t_stop, t.max(initial=0.0)) or 1e-300), [0.0], **opts)
    c_stop = s1.y[0, -1]
    first = t <= t_stop
    out[first] = s1.sol(t[first])[0] if first.any() else []
    if (~first).any():
        s2 = solve_ivp(rhs(0.0), (t_stop, t.max()), [c_stop], **opts)
        out[~first] = s2.sol(t[~first])[0]
    return out

