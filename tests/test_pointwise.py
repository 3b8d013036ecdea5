"""Pointwise evaluation (epimech.discretisation.pointwise) against closed forms: the compiled FFCx kernel
called directly, its constants packed in the kernel's order, without a dolfinx mesh."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from epimech.discretisation.pointwise import PointwiseExpression
from epimech.physics.energy import energy_isotropic
from epimech.physics.stress import elastic_stress

import ufl

COEFFS = ("K", "A0", "gamma0", "kappa0")


def rotation(theta: float) -> np.ndarray:
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


def sigma_e_eq8(m: float, c: float, theta: float, K: float, A0: float, gamma0: float, kappa0: float) -> np.ndarray:
    """Eq. 8 at M = m R(theta) diag(e^c, e^-c) R(theta)^T: |M|^1/2 = m, tr M = 2 m cosh c."""
    shape = rotation(theta) @ np.diag([math.exp(c), math.exp(-c)]) @ rotation(theta).T  # M / |M|^1/2
    return (
        K * (math.pi * m - A0) * np.eye(2) + (gamma0 / math.sqrt(4.0 * m * math.cosh(c)) + 2 * math.pi * kappa0) * shape
    )


@pytest.fixture(scope="module")
def sigma_e() -> PointwiseExpression:
    def build(k):
        return elastic_stress(energy_isotropic, k["M"], {n: k[n] for n in COEFFS})

    return PointwiseExpression(build, {"M": (2, 2), **{n: () for n in COEFFS}})


def test_elastic_stress_is_eq8_at_rotated_anisotropic_shapes(sigma_e, capsys):
    """ufl.diff of Eq. 7 (sigma_e = F I + 2 dF/dM M, Eq. A3) evaluated by the kernel = Eq. 8 to 1e-12.
    Also prints the time per evaluation (for the record; not asserted, the machine varies)."""
    coeffs = {"K": 3.0, "A0": 0.8, "gamma0": -0.37, "kappa0": 0.05}
    for m, c, theta in [(0.31, 0.0, 0.0), (0.31, 0.4, 0.7), (1.2, 1.3, -2.1), (0.05, 2.2, 1.0)]:
        M = m * rotation(theta) @ np.diag([math.exp(c), math.exp(-c)]) @ rotation(theta).T
        got = sigma_e(M=M, **coeffs)
        want = sigma_e_eq8(m, c, theta, **coeffs)
        assert got.shape == (2, 2)
        assert np.abs(got - want).max() <= 1e-12 * max(1.0, np.abs(want).max())
    n, t0 = 1000, time.perf_counter()
    for _ in range(n):
        sigma_e(M=M, **coeffs)
    with capsys.disabled():
        print(f"\n  pointwise sigma_e (5 inputs): {(time.perf_counter() - t0) / n * 1e6:.1f} us per evaluation")


def test_constants_of_every_shape_are_packed_in_the_kernels_order():
    """Several inputs of different shapes, used in an order unlike their declaration, one of them
    unused, in two expressions that share them: each entry equals its numpy value."""

    def build(k):
        a, v, M, w = k["a"], k["v"], k["M"], k["w"]
        return {"mixed": ufl.outer(w, v) + a * M * M, "scalar": ufl.dot(v, ufl.dot(M, w)) - a, "v": 2.0 * v}

    ev = PointwiseExpression(build, {"M": (2, 2), "unused": (), "w": (2,), "a": (), "v": (2,)})
    rng = np.random.default_rng(7)
    for _ in range(3):
        M, v, w, a = rng.normal(size=(2, 2)), rng.normal(size=2), rng.normal(size=2), float(rng.normal())
        got = ev(M=M, v=v, w=w, a=a, unused=5.0)
        assert np.allclose(got["mixed"], np.outer(w, v) + a * M @ M, rtol=1e-14, atol=1e-14)
        assert got["scalar"] == pytest.approx(v @ M @ w - a, rel=1e-14, abs=1e-14)
        assert np.array_equal(got["v"], 2.0 * v)
    ev.set(a=0.0)  # set() keeps the other inputs
    assert np.allclose(ev.evaluate()["mixed"], np.outer(w, v), rtol=1e-14, atol=1e-14)
    with pytest.raises(KeyError, match="not an input"):
        ev.set(b=1.0)


def test_map_evaluates_a_batch_row_by_row(sigma_e):
    ms, cs = np.array([0.2, 0.3, 0.5]), np.array([0.0, 0.5, 1.0])
    Ms = np.array([m * np.diag([math.exp(c), math.exp(-c)]) for m, c in zip(ms, cs, strict=True)])
    n = len(ms)
    out = sigma_e.map(M=Ms, K=np.full(n, 2.0), A0=np.ones(n), gamma0=np.full(n, 0.1), kappa0=np.full(n, 0.02))
    assert out.shape == (n, 2, 2)
    for i in range(n):
        assert np.allclose(out[i], sigma_e_eq8(ms[i], cs[i], 0.0, 2.0, 1.0, 0.1, 0.02), rtol=1e-12, atol=1e-12)


def test_map_keeps_the_inputs_given_to_set(sigma_e):
    """map() over a batch of M with the coefficients given once by set(): Eq. 8 at every point (the
    coefficients are not reset to zero for the batch)."""
    coeffs = {"K": 0.7, "A0": 1.1, "gamma0": 0.4, "kappa0": 0.05}
    sigma_e.set(**coeffs)
    rng = np.random.default_rng(3)
    m, c, theta = rng.uniform(0.2, 1.0, 5), rng.uniform(0.0, 1.5, 5), rng.uniform(-1.5, 1.5, 5)
    M = np.array(
        [
            mi * rotation(t) @ np.diag([math.exp(ci), math.exp(-ci)]) @ rotation(t).T
            for mi, ci, t in zip(m, c, theta, strict=True)
        ]
    )
    got = sigma_e.map(M=M).reshape(5, 2, 2)
    want = [sigma_e_eq8(mi, ci, t, **coeffs) for mi, ci, t in zip(m, c, theta, strict=True)]
    assert np.allclose(got, want, rtol=1e-12, atol=1e-13)
