"""Closed-form and reduced-equation reference solutions, derived by hand in docs/model.md and
docs/applications.md (contraction-elongation, shear flow).

These are the independent references the tests and figure demos compare the PDE against; they
are not used by the solvers. The application laws hold for the incompressible model with the
isotropic energy (Eq. 7) and the couplings eta, nu1, eta1, zeta2, beta2, zetaQ, betaQ (mu = nu2 = 0,
eta2 = inf), as in the paper's Sec. III. Notation: M = M0 exp(c Theta), s = sinh c, t = tanh c,
Gamma(c) = :func:`epimech.physics.parameters.junction_strength`, sigma_e' = Gamma(c) s Theta.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, fsolve

from epimech.physics.parameters import junction_strength


def stretch_c(t: np.ndarray, p: Mapping[str, float], rate: float, ratio: float) -> np.ndarray:
    """c(t) of the uniform stretch-relaxation (incompressible, isotropic energy, theta = 0):

        dc/dt = 2 (1 - nu1) lambda(t) - (2 / eta1) Gamma(c) sinh c        (Eq. 18)

    integrated in two pieces at the stop time so the kink is resolved exactly.
    """
    t = np.asarray(t, dtype=float)
    t_stop = math.log(ratio) / rate
    inv_eta1 = 0.0 if math.isinf(p["eta1"]) else 1.0 / p["eta1"]

    def rhs(lam: float):
        return lambda _t, y: [
            2.0 * (1.0 - p["nu1"]) * lam - 2.0 * inv_eta1 * junction_strength(y[0], p) * math.sinh(y[0])
        ]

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


def _wrap_angle(theta: float) -> float:
    """theta in (-pi/2, pi/2]."""
    t = (theta + math.pi / 2) % math.pi - math.pi / 2
    return math.pi / 2 if math.isclose(t, -math.pi / 2, abs_tol=1e-15) else t


def rotation(alpha: float) -> np.ndarray:
    return np.array([[math.cos(alpha), -math.sin(alpha)], [math.sin(alpha), math.cos(alpha)]])


# --- active contraction-elongation (Eqs. 24-28; SI Sec. C.1) ---------------------------------------


def ce_steady(p: Mapping[str, float], phi: float = math.pi / 2) -> dict[str, float | np.ndarray]:
    """Steady state of a traction-free tissue with a uniform signal n = (cos phi, sin phi).

    For n = (0, 1) and theta = 0 (the paper's signed c), with D = eta1 (1 - nu1)^2 + eta:

        Gamma(c) s = eta1 [-(1-nu1) zetaQ - eta betaQ + 2 ((1-nu1) zeta2 + eta beta2) M0 s] dmu / (2 D)
        d_x v_x    = [-zetaQ + (1-nu1) eta1 betaQ + 2 (zeta2 - (1-nu1) eta1 beta2) M0 s] dmu / (2 D)

    (Eqs. C5-C6; the main text's Eqs. 27-28 are the case zeta2 = beta2 = 0).
    The first is solved for c (the root nearest 0). Another phi rotates the solution by phi - pi/2.
    Returns the signed ``c_signed``, epimech's ``c`` >= 0 and ``theta``, ``dxvx`` (along n-perp)
    and the lab-frame ``grad_v``.
    """
    nu1, eta1, eta, dmu, M0 = p["nu1"], p["eta1"], p["eta"], p["dmu"], p["M0"]
    D = eta1 * (1.0 - nu1) ** 2 + eta
    a = -(1.0 - nu1) * p["zetaQ"] - eta * p["betaQ"]
    b = 2.0 * ((1.0 - nu1) * p["zeta2"] + eta * p["beta2"]) * M0

    def f(c: float) -> float:
        s = math.sinh(c)
        return junction_strength(c, p) * s - eta1 * (a + b * s) * dmu / (2.0 * D)

    c_s = _root_nearest_zero(f)
    s = math.sinh(c_s)
    g = (
        (-p["zetaQ"] + (1.0 - nu1) * eta1 * p["betaQ"] + 2.0 * (p["zeta2"] - (1.0 - nu1) * eta1 * p["beta2"]) * M0 * s)
        * dmu
        / (2.0 * D)
    )
    alpha = phi - math.pi / 2
    theta = (0.0 if c_s >= 0 else math.pi / 2) + alpha
    R = rotation(alpha)
    return {
        "c_signed": c_s,
        "c": abs(c_s),
        "theta": _wrap_angle(theta),
        "dxvx": g,
        "grad_v": R @ np.diag([g, -g]) @ R.T,
    }


def _root_nearest_zero(f, c_max: float = 12.0, n: int = 2400) -> float:
    if f(0.0) == 0.0:
        return 0.0
    best = None
    for side in (1.0, -1.0):
        xs = np.linspace(0.0, side * c_max, n // 2)
        fs = np.array([f(x) for x in xs])
        k = np.flatnonzero(np.sign(fs[:-1]) * np.sign(fs[1:]) <= 0)
        if len(k):
            r = brentq(f, min(xs[k[0]], xs[k[0] + 1]), max(xs[k[0]], xs[k[0] + 1]), xtol=1e-15, rtol=1e-15)
            if best is None or abs(r) < abs(best):
                best = r
    if best is None:
        raise ValueError("no steady contraction-elongation state for these parameters")
    return best


def ce_flow_line_slopes(p: Mapping[str, float]) -> dict[str, float]:
    """Lines of the phase diagram (Fig. 4b) in the plane (-zetaQ dmu, betaQ dmu), zeta2 = beta2 = 0:
    c = 0 on betaQ = (1 - nu1)/eta (-zetaQ) (the paper's green line); d_x v_x = 0 on
    betaQ = -(-zetaQ) / ((1 - nu1) eta1)."""
    return {"c_zero": (1.0 - p["nu1"]) / p["eta"], "flow_zero": -1.0 / ((1.0 - p["nu1"]) * p["eta1"])}


# --- shear flow (Eqs. 29-30; SI Sec. C.2) -----------------------------------------------------------


def shear_passive(c: float | np.ndarray, p: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Steady plane Couette flow without activity (dmu = 0), parametrised by c in [0, c_inf).

    From the two independent steady shape equations with w = eta1 gamma_dot / (2 Gamma s):

        cos 2theta = tanh c / (1 - nu1),   sin 2theta = sqrt((1 - nu1)^2 - tanh^2 c) / (1 - nu1),
        gamma_dot  = 2 Gamma(c) sinh c / (eta1 sqrt((1 - nu1)^2 - tanh^2 c)),
        eta_eff    = 2 sigma_b / gamma_dot = eta + eta1 ((1 - nu1)^2 - tanh^2 c),

    so c < c_inf, tanh c_inf = 1 - nu1, and eta_eff - eta = 4 Gamma(c)^2 sinh^2 c / (eta1 gamma_dot^2).
    """
    c = np.asarray(c, dtype=float)
    nu1, eta1, eta = p["nu1"], p["eta1"], p["eta"]
    th = np.tanh(c)
    root = np.sqrt((1.0 - nu1) ** 2 - th**2)
    G = np.vectorize(lambda x: junction_strength(float(x), p))(c) * np.sinh(c)
    gdot = 2.0 * G / (eta1 * root)
    eta_eff = eta + eta1 * root**2
    theta = 0.5 * np.arctan2(root, th)
    return {"c": c, "theta": theta, "gamma_dot": gdot, "eta_eff": eta_eff, "sigma_b": 0.5 * eta_eff * gdot}


def c_infinity(p: Mapping[str, float]) -> float:
    """tanh c_inf = 1 - nu1 (Eq. C28; needs 0 < nu1 < 1)."""
    return math.atanh(1.0 - p["nu1"])


def shear_passive_at(sigma_b: float, p: Mapping[str, float]) -> dict[str, float]:
    """:func:`shear_passive` at a given boundary stress sigma_b > 0 (sigma_b(c) is increasing)."""
    cinf = c_infinity(p)
    c = brentq(
        lambda x: float(shear_passive(x, p)["sigma_b"]) - sigma_b, 1e-14, cinf * (1 - 1e-15), xtol=1e-15, rtol=1e-15
    )
    return {k: float(v) for k, v in shear_passive(c, p).items()}


def eta_eff_asymptote(p: Mapping[str, float]) -> float:
    """A in eta_eff - eta ~ A gamma_dot^-2 for gamma_dot -> inf: A = 4 Gamma(c_inf)^2 sinh^2 c_inf / eta1."""
    ci = c_infinity(p)
    return 4.0 * (junction_strength(ci, p) * math.sinh(ci)) ** 2 / p["eta1"]


def shear_equations(x: np.ndarray, p: Mapping[str, float], sigma_b: float, phi: float) -> np.ndarray:
    """Residuals of the steady uniform shear state (c, theta, gamma_dot), with activity:

        2K sin 2theta - betaQ dmu sin 2phi = (1 - nu1 - t cos 2theta) gamma_dot     (Eq. C20)
        2K cos 2theta - betaQ dmu cos 2phi = t sin 2theta gamma_dot                  (Eq. C21)
        sigma_b + zetaQ dmu sin 2phi / 2 = eta gamma_dot / 2 + ((1 - nu1) Gamma - zeta2 dmu M0) s sin 2theta  (C23)

    with K = (Gamma / eta1 - beta2 dmu M0) s.
    """
    c, th2, gd = x[0], 2.0 * x[1], x[2]
    nu1, eta1, eta, dmu, M0 = p["nu1"], p["eta1"], p["eta"], p["dmu"], p["M0"]
    s, t = math.sinh(c), math.tanh(c)
    G = junction_strength(c, p)
    K = (G / eta1 - p["beta2"] * dmu * M0) * s
    bq, zq = p["betaQ"] * dmu, p["zetaQ"] * dmu
    return np.array(
        [
            2 * K * math.sin(th2) - bq * math.sin(2 * phi) - (1 - nu1 - t * math.cos(th2)) * gd,
            2 * K * math.cos(th2) - bq * math.cos(2 * phi) - t * math.sin(th2) * gd,
            eta * gd / 2
            + ((1 - nu1) * G - p["zeta2"] * dmu * M0) * s * math.sin(th2)
            - sigma_b
            - zq * math.sin(2 * phi) / 2,
        ]
    )


def shear_rate_formula(c: float, theta: float, p: Mapping[str, float], sigma_b: float, phi: float) -> float:
    """The corrected Eq. C24 (gamma_dot):

    gamma_dot = 2 [sigma_b + dmu ((zetaQ - (1-nu1) eta1 betaQ) sin 2phi / 2
                                  + (zeta2 - (1-nu1) eta1 beta2) M0 sinh c sin 2theta)]
                / [eta + (1-nu1) eta1 (1 - nu1 - tanh c cos 2theta)]
    """
    nu1, eta1, eta, dmu, M0 = p["nu1"], p["eta1"], p["eta"], p["dmu"], p["M0"]
    num = sigma_b + dmu * (
        (p["zetaQ"] - (1 - nu1) * eta1 * p["betaQ"]) * math.sin(2 * phi) / 2
        + (p["zeta2"] - (1 - nu1) * eta1 * p["beta2"]) * M0 * math.sinh(c) * math.sin(2 * theta)
    )
    return 2 * num / (eta + (1 - nu1) * eta1 * (1 - nu1 - math.tanh(c) * math.cos(2 * theta)))


def shear_steady(
    p: Mapping[str, float], sigma_b: float, phi: float = math.pi / 2, guess: tuple[float, float, float] | None = None
) -> dict[str, float]:
    """Solve :func:`shear_equations` (c >= 0, theta in (-pi/2, pi/2])."""
    guesses = [guess] if guess else []
    guesses += [(0.3, 0.4, 0.1), (0.3, -0.4, -0.1), (0.8, 0.2, 1.0), (0.8, -0.2, -1.0), (0.1, 0.7, 0.01)]
    for g in guesses:
        x, *_ = fsolve(shear_equations, np.array(g, float), args=(p, sigma_b, phi), xtol=1e-15, full_output=True)
        if np.max(np.abs(shear_equations(x, p, sigma_b, phi))) < 1e-13:
            c, theta, gd = x
            if c < 0:
                c, theta = -c, theta + math.pi / 2
            return {"c": float(c), "theta": _wrap_angle(float(theta)), "gamma_dot": float(gd)}
    raise ValueError("no steady shear state found")
