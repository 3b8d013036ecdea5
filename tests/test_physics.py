"""The physics layer against closed forms and invariants (paper Eqs. 5-8, 15-16, 22-23, A3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ellipe

from epimech.discretisation.pointwise import PointwiseExpression
from epimech.physics.energy import perimeter_euler2, perimeter_exact, perimeter_isotropic
from epimech.physics.model import TissueModel
from epimech.physics.parameters import DEFAULTS

import ufl

RNG = np.random.default_rng(20170101)


def random_spd(n: int = 8) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        q, _ = np.linalg.qr(RNG.normal(size=(2, 2)))
        lam = np.exp(RNG.uniform(-1.5, 1.5, size=2)) * 0.3
        out.append(q @ np.diag(lam) @ q.T)
    return out


def model_evaluator(energy: str, incompressible: bool = False, **values: float) -> PointwiseExpression:
    vals = {**DEFAULTS, **values}

    def build(k):
        m = TissueModel.from_values(vals, lambda n, v: v, energy=energy, incompressible=incompressible, Q=None)
        f = m.fluxes(k["L"], k["M"])
        return {
            "se": f.sigma_e,
            "sp": f.sigma_p,
            "Dr": f.Dr,
            "rate": m.shape_rate(k["L"], k["M"]),
            "ts": m.entropy_production(k["L"], k["M"]),
        }

    return PointwiseExpression(build, {"M": (2, 2), "L": (2, 2)})


def closed_form_sigma_e(M: np.ndarray, p: dict) -> np.ndarray:
    """Eq. 8: K (pi |M|^1/2 - A0) I + (gamma0 / sqrt(2 tr M) + 2 pi kappa0) M / |M|^1/2."""
    d = np.linalg.det(M)
    return p["K"] * (math.pi * math.sqrt(d) - p["A0"]) * np.eye(2) + (
        p["gamma0"] / math.sqrt(2 * np.trace(M)) + 2 * math.pi * p["kappa0"]
    ) * M / math.sqrt(d)


def test_elastic_stress_by_ufl_diff_equals_eq8():
    p = {**DEFAULTS, "gamma0": 0.37, "kappa0": 0.05, "K": 3.0, "A0": 0.8}
    ev = model_evaluator("isotropic", **p)
    for M in random_spd():
        se = ev(M=M, L=np.zeros((2, 2)))["se"]
        assert np.allclose(se, closed_form_sigma_e(M, p), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("energy", ["isotropic", "euler2", "exact"])
def test_elastic_stress_symmetric_and_commutes_with_M(energy):
    ev = model_evaluator(energy, gamma0=-0.2, kappa0=0.1, K=2.0)
    for M in random_spd():
        se = ev(M=M, L=np.zeros((2, 2)))["se"]
        scale = np.abs(se).max()
        assert np.abs(se - se.T).max() <= 1e-13 * scale
        assert np.abs(se @ M - M @ se).max() <= 1e-13 * scale * np.abs(M).max()


def test_exact_perimeter_matches_complete_elliptic_integral():
    P = PointwiseExpression(lambda k: perimeter_exact(k["M"]), {"M": (2, 2)})
    for ratio in [1.0, 1.0 + 1e-7, 1.3, 2.0, 5.0, 13.0, 50.0, 80.0]:
        for angle in [0.0, 0.7]:
            a, b = 1.7, 1.7 / ratio
            R = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
            M = R @ np.diag([a * a, b * b]) @ R.T
            exact = 4 * a * ellipe(1 - (b / a) ** 2)
            assert abs(float(P(M=M)) - exact) <= 1e-10 * exact


def test_euler_perimeters_limits():
    """Zero order: pi sqrt(2(a^2+b^2)); second order adds (1 - h^2/16); both exact for a circle."""
    P0 = PointwiseExpression(lambda k: perimeter_isotropic(k["M"]), {"M": (2, 2)})
    P2 = PointwiseExpression(lambda k: perimeter_euler2(k["M"]), {"M": (2, 2)})
    r = 0.9
    assert abs(float(P0(M=r * r * np.eye(2))) - 2 * math.pi * r) < 1e-13
    assert abs(float(P2(M=r * r * np.eye(2))) - 2 * math.pi * r) < 1e-13
    a, b = 1.0, 0.5
    h2 = ((a * a - b * b) / (a * a + b * b)) ** 2
    L0 = math.pi * math.sqrt(2 * (a * a + b * b))
    assert abs(float(P2(M=np.diag([a * a, b * b]))) - L0 * (1 - h2 / 16)) < 1e-13


def test_rearrangement_rate_is_traceless_and_entropy_independent_of_cross_couplings():
    """tr D_r = 0 (Eqs. 16, B4); the nu1..3 cross terms cancel in T s_dot (Onsager reciprocity, Eqs. 11, B14)."""
    base = dict(gamma0=0.3, kappa0=0.07, K=2.0, eta=1.3, eta_bulk=0.4, mu=0.2, mu1=-0.1, mu2=0.05, eta1=0.8, eta2=2.5)
    with_nu = model_evaluator("isotropic", **base, nu1=0.3, nu2=-0.4, nu3=0.25)
    without = model_evaluator("isotropic", **base, nu1=0.0, nu2=0.0, nu3=0.0)
    for M in random_spd(5):
        L = RNG.normal(size=(2, 2))
        a, b = with_nu(M=M, L=L), without(M=M, L=L)
        assert abs(np.trace(a["Dr"])) < 1e-13 * np.abs(a["Dr"]).max()
        assert abs(float(a["ts"]) - float(b["ts"])) < 1e-12 * abs(float(b["ts"]))


def test_2d_identity_eta2_term_vanishes():
    """For 2x2 traceless symmetric A, B: AB + BA = (A:B) I, so the eta2 term of Eq. 16 is zero in 2D."""
    a = model_evaluator("isotropic", gamma0=0.3, kappa0=0.07, eta2=0.01)
    b = model_evaluator("isotropic", gamma0=0.3, kappa0=0.07)
    for M in random_spd(4):
        L = RNG.normal(size=(2, 2))
        assert np.allclose(a(M=M, L=L)["Dr"], b(M=M, L=L)["Dr"], atol=1e-14)


def test_shape_rate_of_uniform_stretch_is_reduced_equation():
    """M = M0 diag(e^c, e^-c), L = diag(lam, -lam): dc/dt = 2(1-nu1) lam - 2 Gamma(c) sinh(c) / eta1."""
    from epimech.physics.parameters import junction_strength

    p = dict(DEFAULTS)
    ev = model_evaluator("isotropic", incompressible=True)
    for c in [0.0, 0.3, 1.1, 2.0]:
        for lam in [0.0, 0.7, -1.3]:
            M = p["M0"] * np.diag([math.exp(c), math.exp(-c)])
            rate = ev(M=M, L=np.diag([lam, -lam]))["rate"]
            dc = rate[0, 0] / M[0, 0]  # d/dt (M0 e^c) = M0 e^c dc/dt
            expect = 2 * (1 - p["nu1"]) * lam - 2 * junction_strength(c, p) * math.sinh(c) / p["eta1"]
            assert abs(dc - expect) < 1e-12
            assert abs(rate[1, 1] / M[1, 1] + dc) < 1e-12  # det M constant
            assert abs(rate[0, 1]) < 1e-14


# --- typed coefficients -------------------------------------------------------------------------


def test_coefficients_have_one_field_per_parameter():
    """Coefficients: every parameter but M0 (an initial condition), plus the signal tensor Q."""
    import dataclasses

    from epimech.physics.parameters import PARAMETER_NAMES, Coefficients

    names = [f.name for f in dataclasses.fields(Coefficients)]
    assert names == [n for n in PARAMETER_NAMES if n != "M0"] + ["Q"]


@pytest.mark.parametrize(
    "given,missing",
    [
        ({"K": 1.0}, "A0"),
        ({"zetaQ": 1.0, "Q": ufl.Identity(2)}, "dmu"),
        ({"zetaQ": 1.0, "dmu": 1.0}, "Q"),
        ({"betaQ": 1.0, "dmu": 1.0}, "Q"),
        ({"zeta2": 1.0}, "dmu"),
    ],
)
def test_a_term_without_its_partner_is_an_error(given, missing):
    from epimech.physics.parameters import Coefficients, ParameterError

    with pytest.raises(ParameterError, match=rf"'{next(iter(given))}' is given but its term also needs '{missing}'"):
        Coefficients(**{k: ufl.as_ufl(v) if isinstance(v, float) else v for k, v in given.items()})


def test_active_signal_term_without_a_signal_is_an_error():
    """zetaQ with dmu != 0 but no Q: an error, not a silently dropped term."""
    with pytest.raises(ValueError, match="no signal direction"):
        TissueModel.from_values({**DEFAULTS, "zetaQ": 1.0, "dmu": 1.0}, lambda n, v: v, Q=None)


def test_zero_coefficients_are_not_assembled_and_partners_follow():
    from epimech.physics.model import model_coefficients

    c = model_coefficients({**DEFAULTS, "zetaQ": 1.0, "K": 2.0}, lambda n, v: v, incompressible=False)
    assert c.zetaQ is None and c.dmu is None  # dmu = 0: no active term, no Q needed
    assert c.K == 2.0 and DEFAULTS["A0"] == c.A0 and c.eta2 is None  # eta2 = inf removes its term
    assert c.mu is None and "mu" not in c.names() and "eta" in c
    inc = model_coefficients({**DEFAULTS, "K": 2.0, "eta_bulk": 1.0}, lambda n, v: v, incompressible=True)
    assert inc.K is None and inc.A0 is None and inc.eta_bulk is None
    # an energy that reads the coefficients by name sees the same terms
    assert c["gamma0"] == DEFAULTS["gamma0"] and c.get("mu") is None
    with pytest.raises(KeyError):
        c["mu"]
