"""The log-conformation formulation: closed-form exp/log of 2x2 tensors and the log-space Eq. 2."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, logm

from epimech.discretisation.forms.formulations import log_spd_components
from epimech.discretisation.pointwise import PointwiseExpression
from epimech.physics.kinematics import log_shape_rate, shape_rate
from epimech.physics.tensors import expm_sym

RNG = np.random.default_rng(6)


def random_sym(scale: float) -> np.ndarray:
    a = RNG.normal(size=(2, 2)) * scale
    return 0.5 * (a + a.T)


def expm_eigh(A: np.ndarray) -> np.ndarray:
    """exp of a symmetric matrix by its eigen-decomposition (scipy's expm is ~1e-13 off for these)."""
    w, V = np.linalg.eigh(A)
    return V @ np.diag(np.exp(w)) @ V.T


def comps(A: np.ndarray) -> np.ndarray:
    return np.array([A[0, 0], A[0, 1], A[1, 1]])


EXP = PointwiseExpression(lambda k: expm_sym(k["psi"]), {"psi": (2, 2)})
RATE = PointwiseExpression(
    lambda k: {"log": log_shape_rate(k["psi"], k["L"], k["Dr"]), "M": shape_rate(expm_sym(k["psi"]), k["L"], k["Dr"])},
    {"psi": (2, 2), "L": (2, 2), "Dr": (2, 2)},
)


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-3, 0.05, 0.3, 2.0, 6.0])
def test_expm_sym_matches_eigendecomposition(scale):
    """exp(psi) = e^{tr psi/2} (cosh r I + sinh r / r psi') on both sides of the series switch (r^2 = 1e-2)."""
    for _ in range(5):
        psi = random_sym(scale) + RNG.normal() * np.eye(2)
        E = expm_eigh(psi)
        assert np.abs(expm(psi) - E).max() < 1e-12 * np.abs(E).max()
        assert np.abs(EXP(psi=psi) - E).max() < 1e-13 * np.abs(E).max()
        assert np.allclose(log_spd_components(comps(E)), comps(psi), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("scale", [0.0, 1e-4, 0.08, 0.5, 3.0])
def test_log_shape_rate_is_eq2_for_log_m(scale):
    """d/dt exp(psi(t)) along psi_dot = G(psi, L, Dr) equals (L - Dr) M + M (L - Dr)^T (central differences)."""
    for _ in range(4):
        psi = random_sym(scale) + 0.3 * RNG.normal() * np.eye(2)
        L = RNG.normal(size=(2, 2))
        Dr = random_sym(1.0)
        Dr -= 0.5 * np.trace(Dr) * np.eye(2)
        out = RATE(psi=psi, L=L, Dr=Dr)
        G, f = out["log"], out["M"]
        assert np.allclose(G, G.T, atol=1e-14)
        h = 1e-5
        dM = (expm(psi + h * G) - expm(psi - h * G)) / (2 * h)
        assert np.allclose(dM, f, rtol=1e-8, atol=1e-9 * np.abs(f).max())
        # d ln det M / dt = tr(psi_dot) = 2 tr(L - Dr)
        assert np.trace(G) == pytest.approx(2 * np.trace(L - Dr), abs=1e-12)


def test_log_of_scipy_logm():
    for _ in range(5):
        psi = random_sym(1.5)
        M = expm(psi)
        assert np.allclose(log_spd_components(comps(M)), comps(np.real(logm(M))), atol=1e-11)
    with pytest.raises(ValueError, match="positive-definite"):
        log_spd_components(np.array([1.0, 2.0, 1.0]))
