"""Entropy production T s_dot (Eqs. 11, 14): the reduced form, the Onsager conditions, runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from runs import read_series, run_raw, stretch_scene

from epimech.discretisation.pointwise import PointwiseExpression
from epimech.physics.entropy import onsager_check
from epimech.physics.model import TissueModel
from epimech.physics.parameters import DEFAULTS, junction_strength

RNG = np.random.default_rng(12)


def evaluator(incompressible: bool, **values: float) -> PointwiseExpression:
    vals = {**DEFAULTS, **values}

    def build(k):
        m = TissueModel.from_values(vals, lambda n, v: v, incompressible=incompressible)
        f = m.fluxes(k["L"], k["M"])
        return {"ts": m.entropy_production(k["L"], k["M"]), "se": f.sigma_e, "Dr": f.Dr, "D": f.D}

    return PointwiseExpression(build, {"M": (2, 2), "L": (2, 2)})


def random_state(aniso: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    q, _ = np.linalg.qr(RNG.normal(size=(2, 2)))
    M = q @ np.diag(np.exp(RNG.uniform(-aniso, aniso, 2))) @ q.T * 0.3
    return M, RNG.normal(size=(2, 2))


def dev(A):
    return A - 0.5 * np.trace(A) * np.eye(2)


# mu1 = mu2: Onsager reciprocity of chi^ss (docs/model.md)
PASSIVE = dict(eta=0.7, eta_bulk=0.4, mu=0.3, mu1=-0.3, mu2=-0.3, nu1=0.9, nu2=-0.6, nu3=0.5, eta1=0.8, eta2=1.5)


def test_entropy_production_reduces_to_quadratic_form():
    """sigma_p:D + se':D_r = eta D':D' + eta' d^2 + (2mu + mu' + mu'') d D':M' + se':se'/eta1 (nu, eta2 drop out)."""
    p = {**DEFAULTS, **PASSIVE, "mu2": 1.7}
    ev = evaluator(False, **p)
    for _ in range(10):
        M, L = random_state()
        r = ev(M=M, L=L)
        D = 0.5 * (L + L.T)
        d, Dp, Mp, se = np.trace(D), dev(D), dev(M), dev(r["se"])
        b = 2 * p["mu"] + p["mu1"] + p["mu2"]
        expect = (
            p["eta"] * np.sum(Dp * Dp) + p["eta_bulk"] * d * d + b * d * np.sum(Dp * Mp) + np.sum(se * se) / p["eta1"]
        )
        assert float(r["ts"]) == pytest.approx(expect, rel=1e-12, abs=1e-13)


def test_eta2_term_vanishes_in_2d():
    """se' M' + M' se' - tr(se' M') I = 0 for traceless symmetric 2x2: D_r does not depend on eta2."""
    a, b = evaluator(False, eta2=0.37), evaluator(False, eta2=math.inf)
    for _ in range(5):
        M, L = random_state()
        assert np.allclose(a(M=M, L=L)["Dr"], b(M=M, L=L)["Dr"], atol=1e-14)


@pytest.mark.parametrize("incompressible", [True, False])
def test_onsager_conditions_give_nonnegative_entropy_production(incompressible):
    """Conditions met (2 mu + mu' + mu'' = 0 when compressible): T s_dot >= 0 for random flows and shapes,
    although the two parts sigma_p:D and se':D_r each take both signs (large nu1)."""
    p = {**DEFAULTS, **PASSIVE}
    assert onsager_check(p, incompressible).unconditional
    ev = evaluator(incompressible, **p)
    ts = np.array([float(ev(M=M, L=L)["ts"]) for M, L in (random_state(2.0) for _ in range(200))])
    assert ts.min() >= -1e-13
    assert ts.max() > 0


def test_violated_condition_gives_negative_entropy_production():
    """|2mu + mu' + mu''| |M'| > 2 sqrt(eta eta'): some flow has T s_dot < 0; onsager_check says up to which |M'|."""
    p = {**DEFAULTS, "eta": 0.5, "eta_bulk": 0.5, "mu2": -10.0}
    chk = onsager_check(p, incompressible=False)
    assert chk.max_anisotropy == pytest.approx(0.1)
    ev = evaluator(False, **p)
    M = np.diag([0.5, 0.2])  # |M'| = 0.15 * sqrt(2) > 0.1
    L = np.diag([1.0, 0.0])  # d > 0, D':M' > 0, b < 0
    assert float(ev(M=M, L=L)["ts"]) < 0
    M_small = np.diag([0.32, 0.30])  # |M'| = 0.0141 < 0.1: non-negative for every flow
    assert all(float(ev(M=M_small, L=RNG.normal(size=(2, 2)))["ts"]) >= 0 for _ in range(50))


def test_series_entropy_production_of_the_stretch(tmp_path):
    """Uniform stretch (BE: rates at t_{n+1}): T s_dot = 2 eta lam^2 + 2 Gamma(c)^2 sinh^2 c / eta1, any nu1."""
    out = tmp_path / "s"
    raw = stretch_scene(nx=1, dt=0.05, t_end=2.0, scheme="backward_euler", nu1=0.4, eta2=2.0)
    run_raw(raw, out)
    s = read_series(out)
    p = {**DEFAULTS, "nu1": 0.4}
    for i in range(1, len(s["t"])):
        M = s["M"][i]
        M0 = math.sqrt(np.linalg.det(M))
        c = math.asinh(math.hypot(0.5 * (M[0, 0] - M[1, 1]), M[0, 1]) / M0)
        lam = s["grad_v"][i][0, 0]
        G = junction_strength(c, {**p, "M0": M0})
        expect = 2 * p["eta"] * lam**2 + 2 * (G * math.sinh(c)) ** 2 / p["eta1"]
        assert s["entropy_production"][i] == pytest.approx(expect, rel=1e-8)
        assert s["entropy_production_min"][i] == pytest.approx(expect, rel=1e-8)  # uniform field
    assert abs(s["grad_v"][-1][0, 0]) < 1e-12 and s["entropy_production"][-1] > 0  # relaxation dissipates too


def clamped(incompressible: bool, **model) -> dict:
    return {
        "geometry": {"nx": 3, "ny": 3},
        "model": {"incompressible": incompressible, **model},
        "boundary": [
            {"name": "left", "type": "velocity", "value": [0.0, 0.0]},
            {"name": "right", "type": "velocity", "value": ["1.0 * x", 0.0]},
        ],
        "time": {"t_end": 0.6, "dt": 0.1},
        "output": {"interval": 0},
    }


@pytest.mark.mpi
@pytest.mark.parametrize("incompressible", [True, False])
def test_passive_runs_have_nonnegative_entropy_production(shared_tmp, incompressible):
    """Clamped stretch (non-uniform flow), Onsager conditions met: min over all quadrature points >= 0."""
    out = shared_tmp / f"clamped-{incompressible}"
    run_raw(clamped(incompressible, **PASSIVE), out)
    s = read_series(out)
    assert np.all(s["entropy_production_min"][1:] >= -1e-12)
    assert np.all(s["entropy_production"][1:] > 0)
    assert np.ptp(s["entropy_production_min"][1:] - s["entropy_production"][1:]) > 0  # non-uniform


def test_negative_entropy_production_is_warned(tmp_path):
    """Compressible uniaxial extension with |2mu + mu' + mu''| |M'| > 2 sqrt(eta eta'): T s_dot < 0, warned."""
    raw = {
        "geometry": {"nx": 1, "ny": 1},
        "model": {"incompressible": False, "eta": 0.5, "eta_bulk": 0.5, "mu1": -5.0, "mu2": -5.0},  # mu' = mu''
        "boundary": [
            {"name": n, "type": "velocity", "value": ["1.0 * x", 0.0]} for n in ("left", "right", "bottom", "top")
        ],
        "time": {"t_end": 0.6, "dt": 0.05},
        "output": {"interval": 0},
    }
    run_raw(raw, tmp_path / "neg")
    s = read_series(tmp_path / "neg")
    assert s["entropy_production"][1] > 0 and s["entropy_production"][-1] < 0
    text = (tmp_path / "neg" / "run.log").read_text()
    assert "only while |M'| <= 2 sqrt(eta eta') / |2 mu + mu1 + mu2| = 0.1" in text
    assert "Onsager positivity conditions are violated" in text
